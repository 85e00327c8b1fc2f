"""wbc.balance.holds: the held soles follow the measured ones when both slide or turn on the floor."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from conftest import mocap_file

from wbc.balance import SoleFollower, StabilizerConfig
from wbc.balance.holds import _support_slip
from wbc.closed_loop import ImitationConfig, with_options
from wbc.errors import ConfigError
from wbc.mocap.prepare import load_reference
from wbc.pipeline import run_imitation

DT = 0.002


def _Rz(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _yaw(R: np.ndarray) -> float:
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def _follower(robot) -> SoleFollower:
    """A fast follow (τ = 50 ms) with dead bands of 2 mm and 0.2° (the tests' numbers assume them)."""
    return SoleFollower(robot, DT, tau=0.05, deadband=0.002, deadband_deg=0.2, period=DT)


def _holds():
    """Two held soles 20 cm apart, the left one turned out by 5°."""
    return [(_Rz(5.0), np.array([0.1, 0.1, 0.0])), (_Rz(0.0), np.array([0.1, -0.1, 0.0]))]


def _moved(holds, yaw_deg: float, shift, about=(0.1, 0.0)):
    """The holds moved rigidly: turned by yaw_deg about `about` (x, y), then shifted."""
    c = np.r_[about, 0.0]
    Rz = _Rz(yaw_deg)
    return [(Rz @ R, c + Rz @ (p - c) + np.r_[shift, 0.0]) for R, p in holds]


def _relative(holds):
    (Rl, pl), (Rr, pr) = holds
    return Rl.T @ Rr, Rl.T @ (pr - pl)


def test_both_soles_slid_together_the_holds_follow_rigidly_to_the_dead_band(robot):
    follower = _follower(robot)
    holds = _holds()
    assert (
        follower.update(None, holds, holds, (400.0, 350.0)) is None
    )  # (the first tick: the offsets taken, none)
    measured = _moved(holds, 12.0, (0.04, -0.03))
    rel0 = _relative(holds)
    for _ in range(2000):
        new = follower.update(None, measured, holds, (400.0, 350.0))
        if new is None:
            break
        assert [s for s, _ in new] == ["left", "right"]
        holds = [(T.rotation, T.translation) for _, T in new]
    assert new is None  # settled
    for (Rm, pm), (Rh, ph) in zip(measured, holds, strict=True):
        assert 0.2 <= abs(_yaw(Rm) - _yaw(Rh)) <= 0.22  # the dead band and a tenth of it, no more
        assert np.linalg.norm(pm[:2] - ph[:2]) <= 0.0022 + 0.0005  # (and the yaw band's arm: 0.22° at 11 cm)
        assert ph[2] == 0.0
    # the soles' pose relative to each other is the holds' own: the joints are left alone
    rel = _relative(holds)
    np.testing.assert_allclose(rel[0], rel0[0], atol=1e-9)
    np.testing.assert_allclose(rel[1], rel0[1], atol=1e-9)


def test_the_holds_move_every_period_by_period_over_tau_of_the_excess(robot):
    """Checked every tick until the offsets are taken, then every `period`: 10 ticks of 2 ms."""
    follower = SoleFollower(robot, DT, tau=0.5, deadband=0.0, deadband_deg=0.0)
    holds = _holds()
    assert follower.every == 10
    assert follower.update(None, holds, holds, (400.0, 400.0)) is None  # (the offsets taken)
    measured = _moved(holds, 0.0, (0.05, 0.0))
    calls = [follower.update(None, measured, holds, (400.0, 400.0)) for _ in range(20)]
    assert [k for k, new in enumerate(calls) if new is not None] == [9, 19]
    for (_, T), (_, p) in zip(calls[9], holds, strict=True):
        np.testing.assert_allclose(T.translation, p + np.array([0.05 * 10 * DT / 0.5, 0.0, 0.0]), atol=1e-15)


def test_the_first_tick_moves_dt_over_tau_of_the_excess(robot):
    follower = SoleFollower(robot, DT, tau=0.5, deadband=0.0, deadband_deg=0.0, period=DT)
    holds = _holds()
    follower.update(None, holds, holds, (400.0, 400.0))
    new = follower.update(None, _moved(holds, 0.0, (0.05, 0.0)), holds, (400.0, 400.0))
    assert new is not None
    for (_, T), (R, p) in zip(new, holds, strict=True):
        np.testing.assert_allclose(T.translation, p + np.array([0.05 * DT / 0.5, 0.0, 0.0]), atol=1e-15)
        np.testing.assert_allclose(T.rotation, R, atol=1e-15)


def test_a_sole_that_landed_off_its_hold_keeps_that_offset(robot):
    """Taken on the first tick of the double support, a landed sole's offset from its hold (3 cm, 8°) is no
    slip; both soles sliding 4 cm after, the holds follow that alone."""
    follower = _follower(robot)
    holds = _holds()
    landed = [holds[0], (_Rz(8.0) @ holds[1][0], holds[1][1] + np.array([0.03, 0.0, 0.0]))]
    assert follower.update(None, landed, holds, (400.0, 400.0)) is None
    assert follower.update(None, landed, holds, (400.0, 400.0)) is None
    measured = [(R, p + np.array([0.0, 0.04, 0.0])) for R, p in landed]
    for _ in range(2000):
        new = follower.update(None, measured, holds, (400.0, 400.0))
        if new is None:
            break
        holds = [(T.rotation, T.translation) for _, T in new]
    np.testing.assert_allclose(holds[0][1], _holds()[0][1] + np.array([0.0, 0.04 - 0.0022, 0.0]), atol=2e-4)
    np.testing.assert_allclose(holds[1][1], _holds()[1][1] + np.array([0.0, 0.04 - 0.0022, 0.0]), atol=2e-4)
    assert abs(_yaw(holds[1][0])) < 1e-9  # the landed sole's 8° stays its own


@pytest.mark.parametrize(
    "case", ["one sole slid", "opposite turns", "inside the dead bands", "one sole unloaded", "a sole tilted"]
)
def test_no_move_for_what_is_not_a_shared_slip(robot, case):
    follower = _follower(robot)
    holds = _holds()
    loads = (400.0, 400.0)
    follower.update(None, holds, holds, loads)
    if case == "one sole slid":
        measured = [holds[0], (_Rz(8.0), holds[1][1] + np.array([0.05, -0.02, 0.0]))]
    elif case == "opposite turns":
        measured = [(_Rz(9.0), holds[0][1]), (_Rz(-4.0), holds[1][1])]
    elif case == "inside the dead bands":
        measured = _moved(holds, 0.15, (0.0012, -0.001))
    elif case == "one sole unloaded":
        measured, loads = _moved(holds, 10.0, (0.03, 0.0)), (700.0, 100.0)
    else:
        measured = _moved(holds, 10.0, (0.03, 0.0))
        measured[1] = (measured[1][0] @ pin.rpy.rpyToMatrix(0.0, math.radians(4.0), 0.0), measured[1][1])
    assert follower.update(None, measured, holds, loads) is None
    assert follower.moves == 0


def test_the_compiled_kernel_is_its_python(robot):
    """The same decisions, and the same moves to rounding."""
    rng = np.random.default_rng(3)
    params = _follower(robot).params
    for _ in range(300):
        holds = [(_Rz(rng.uniform(-30, 30)), np.r_[rng.normal(0, 0.2, 2), 0.0]) for _ in range(2)]
        measured = _moved(holds, rng.normal(0, 5), rng.normal(0, 0.02, 2), about=rng.normal(0, 0.2, 2))
        if rng.random() < 0.3:  # and some soles off on their own
            measured[1] = (
                _Rz(rng.normal(0, 5)) @ measured[1][0],
                measured[1][1] + np.r_[rng.normal(0, 0.02, 2), 0],
            )
        loads = rng.uniform(0, 500, 2)
        args = [a for pair in measured + holds for a in pair]
        out_c, out_p = np.zeros(5), np.zeros(5)
        base = np.r_[float(rng.random() < 0.8), rng.normal(0, 0.05, 2), rng.normal(0, 0.01, 4)]
        base_c, base_p = base.copy(), base.copy()
        moved = _support_slip(*args, *loads, params, base_c, out_c)
        assert moved == _support_slip.py_func(*args, *loads, params, base_p, out_p)
        # (to rounding: LLVM's sin and cos are not the C library's to the last bit)
        np.testing.assert_allclose(out_c, out_p, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(base_c, base_p, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("sole_follow_tau", -1.0, "sole_follow_tau must be a finite number >= 0; got -1.0"),
        ("sole_follow_deadband", math.nan, "sole_follow_deadband must be a finite number >= 0; got nan"),
        ("sole_follow_share", 1.5, "sole_follow_share must be a share of the weight in [0, 1]; got 1.5"),
        ("sole_follow_tilt_deg", 90.0, "sole_follow_tilt_deg must be in (0, 90) [deg]; got 90.0"),
    ],
)
def test_bad_follow_options_are_refused(field, value, message):
    with pytest.raises(ConfigError) as err:
        StabilizerConfig(**{field: value})
    assert str(err.value) == message


def _turned_plant(t_turn: float, yaw_deg: float, shift):
    """A recorder factory that turns and shifts the simulated robot on the floor at t_turn (both feet at once,
    about the soles' centre): a yaw slip as TALOS's in cmu-13_26, all in one tick."""

    def factory(plant):
        done = [False]

        def frame(plant, t, runlog):
            if done[0] or t < t_turn:
                return
            done[0] = True
            d = plant.data
            c = d.site_xpos[np.r_[plant.sensor_site["left"], plant.sensor_site["right"]]].mean(axis=0)
            Rz = _Rz(yaw_deg)
            d.qpos[:3] = c + Rz @ (d.qpos[:3] - c) + np.r_[shift, 0.0]
            a = math.radians(yaw_deg)
            quat = np.empty(4)
            mujoco.mju_mulQuat(
                quat, np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]), d.qpos[3:7].copy()
            )
            d.qpos[3:7] = quat
            d.qvel[:3] = Rz @ d.qvel[:3]
            mujoco.mj_forward(plant.model, d)

        return frame

    return factory


def _sole_offsets(robot, q_meas: np.ndarray, q_cmd: np.ndarray) -> tuple[float, float]:
    """The measured soles against the commanded ones (the holds): largest |yaw| [deg] and x, y [m]."""
    d_m, d_c = robot.model.createData(), robot.model.createData()
    pin.framesForwardKinematics(robot.model, d_m, q_meas)
    pin.framesForwardKinematics(robot.model, d_c, q_cmd)
    yaw = xy = 0.0
    for side in ("left", "right"):
        fid = robot.sole_frame_id[side]
        M, C = d_m.oMf[fid], d_c.oMf[fid]
        yaw = max(yaw, abs(_yaw(M.rotation) - _yaw(C.rotation)))
        xy = max(xy, float(np.linalg.norm(M.translation[:2] - C.translation[:2])))
    return yaw, xy


def test_a_robot_turned_on_the_floor_is_followed_by_its_holds(robot):
    """The robot turned by 12° and shifted 4 cm at 1 s while waving (cmu-13_26): its holds follow, after 6 s
    (4 τ) within the dead bands (1°, 1 cm, and the 1°'s arm to the soles' midpoint) of the measured soles, no
    fall; with the follow off they stay where they were, the soles 12° and 6 cm away."""
    ref = load_reference(robot, mocap_file("cmu-13_26.bvh"), 500.0)
    base = ImitationConfig(controller="qp", seconds=7.0, video=False)
    offsets = {}
    for tau in (1.5, 0.0):
        cfg = with_options(base, {"stabilizer.sole_follow_tau": tau})
        metrics, log = run_imitation(
            robot, ref, cfg, recorder_factory=_turned_plant(1.0, 12.0, (0.03, -0.025))
        )
        assert not metrics["fell"], (tau, metrics)
        offsets[tau] = _sole_offsets(robot, np.asarray(log.q)[-1], np.asarray(log.q_cmd)[-1])
    assert offsets[1.5][0] < 1.3 and offsets[1.5][1] < 0.018, offsets
    assert offsets[0.0][0] > 10.0 and offsets[0.0][1] > 0.03, offsets


@pytest.mark.parametrize("seed", [1, 2])
def test_two_laps_of_a_wave_stand(robot, seed):
    """cmu-13_26 played twice in a row (the long session of `wbc stream-replay --loop`), θ_K moved by 1e-9 rad
    (`benchmarks/stepping.py --perturb`'s seeds): TALOS's feet turn and slide on the floor in the first lap.
    With its holds fixed it fell in the second lap with seeds 1-5 (30.3-38.5 s; seed 0 stood), with the
    follow none of them does (edge share 1.2-1.6 %)."""
    ref = load_reference(robot, mocap_file("cmu-13_26.bvh"), 500.0, laps=2)
    noise = np.random.default_rng(seed).normal(scale=1e-9, size=ref.theta.shape)
    ref = dataclasses.replace(ref, theta=np.clip(ref.theta + noise, robot.q_lower, robot.q_upper))
    metrics, _ = run_imitation(robot, ref, ImitationConfig(controller="qp", video=False))
    assert not metrics["fell"], metrics
    assert metrics["zmp_edge_fraction"] < 0.03
