"""Stepping in closed loop (issue #6): the support plan, the weight shift, lift and touch-down on the G1."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from conftest import mocap_file

from wbc import jit
from wbc.balance import AnkleDamping, BalanceReference, CoGStabilizer, stabilizers
from wbc.balance import reference as balance_reference
from wbc.closed_loop import ImitationConfig, with_options
from wbc.errors import ConfigError
from wbc.metrics import foot_lifts
from wbc.mocap.prepare import load_reference
from wbc.pipeline import run_imitation


def _runs(phase: np.ndarray) -> list[tuple[int, int]]:
    """(code, length in samples) of the runs of equal codes."""
    edges = np.flatnonzero(np.diff(phase)) + 1
    bounds = np.r_[0, edges, len(phase)]
    return [(int(phase[a]), int(b - a)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def test_support_phases_do_not_depend_on_the_time_scale(robot):
    """Played 3x slower, walk1_subject1 keeps its 3 single supports, 3x longer (they were inferred on the
    slowed clock, where the swinging feet fell under the speed thresholds: 1 single support was left)."""
    r1 = load_reference(robot, mocap_file("walk1_subject1.bvh"), 500.0)
    r3 = load_reference(robot, mocap_file("walk1_subject1.bvh"), 500.0, time_scale=3.0)
    a, b = _runs(np.asarray(r1.phase)), _runs(np.asarray(r3.phase))
    assert [c for c, _ in a] == [c for c, _ in b] == [0, 1, 0, 2, 0, 1, 0]
    for (_, n1), (_, n3) in zip(a, b, strict=True):
        assert abs(n3 - 3 * n1) <= 3


def test_load_reference_cuts_a_part_of_the_recording(robot):
    full = load_reference(robot, mocap_file("131_01.bvh"), 500.0, time_scale=2.0)
    part = load_reference(robot, mocap_file("131_01.bvh"), 500.0, time_scale=2.0, start=4.13, stop=6.9)
    assert part.t[0] == pytest.approx(full.t[0] + 2 * 4.13, abs=2e-3)
    assert part.t[-1] - part.t[0] == pytest.approx(2 * (6.9 - 4.13), abs=2e-3)
    i = int(np.searchsorted(full.t, part.t[0]))
    np.testing.assert_array_equal(part.theta[:10], full.theta[i : i + 10])


def test_load_reference_plays_the_recording_laps_times(robot):
    """`laps`: the recording's frames again after its last one (a frame period later), retargeted as one clip:
    twice the motion samples; the second lap's joint angles the first's (within the resampling of a lap that is
    not a whole number of control ticks) once the seam's rate-limited jump is over, the same supports."""
    one = load_reference(robot, mocap_file("131_01.bvh"), 500.0)
    two = load_reference(robot, mocap_file("131_01.bvh"), 500.0, laps=2)
    assert len(two.t_mocap) == 2 * len(one.t_mocap)
    period = one.t_mocap[-1] - one.t_mocap[0] + float(np.median(np.diff(one.t_mocap)))
    assert two.t[-1] - two.t[0] == pytest.approx(period + one.t[-1] - one.t[0], abs=2e-3)
    i = int(np.searchsorted(two.t, two.t[0] + period - 1e-9))
    n = min(len(one.t), len(two.t) - i)
    settled = slice(1000, n)  # 2 s after the seam
    assert np.abs(two.theta[i:][settled] - one.theta[settled]).max() < 0.05
    assert np.mean(two.phase[i:][settled] == one.phase[settled]) > 0.99
    assert two.source == one.source + " x2"
    with pytest.raises(
        ConfigError, match=r"laps must be a whole number >= 1 \(1 plays the recording once\), got 0"
    ):
        load_reference(robot, mocap_file("131_01.bvh"), 500.0, laps=0)


def _on_the_spot(robot) -> SimpleNamespace:
    """The nominal pose, 2 s on the left foot, then 2 s on the right (10 s at 500 Hz)."""
    rate = 500.0
    t = np.arange(0.0, 10.0, 1.0 / rate)
    th = np.tile(robot.q_nominal[7:], (len(t), 1))
    phase = np.zeros(len(t), dtype=int)
    phase[(t >= 2.0) & (t < 4.0)] = 1
    phase[(t >= 6.0) & (t < 8.0)] = 2
    return SimpleNamespace(
        t=t, theta=th, theta_dot=np.zeros_like(th), phase=phase, t_mocap=t[::16], theta_mocap=th[::16]
    )


def test_steps_on_the_spot(robot):
    """The nominal pose, 2 s on the left foot, then 2 s on the right (QP): each sole is lifted > 2 cm once and
    lands on measured contact, the stance sole stays flat, no fall; the stabilizer's CoG-error estimate within
    3 mm of MuJoCo's (TALOS was 4.2 mm off at an earlier stop and xfailed; it has passed in the CI runs since)."""
    metrics, log = run_imitation(robot, _on_the_spot(robot), ImitationConfig(controller="qp"))
    assert not metrics["fell"], metrics
    assert metrics["foot_lifts"] == [1, 1]
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 2
    assert metrics["zmp_inside_fraction"] >= 0.99
    for step in log.steps:
        assert step["touchdown"] == "contact"
        assert step["max_swing_clearance_m"] > 0.03
        assert step["max_stance_tilt_deg"] < 3.0
    # the stabilizer's estimate of the model error relative to the stance sole, e = (c − p_F) − (c − p_F)_cmd
    # (encoders, IMU orientation, sole loads; no base position), against MuJoCo's CoG in single support
    err = np.asarray(log.cog_error)
    idx = np.flatnonzero(np.asarray(log.phase) != 0)[::25]
    assert len(idx) > 40
    d = robot.model.createData()
    true_e = []
    for n in idx:
        F = robot.sole_frame_id["left" if log.phase[n] == 1 else "right"]
        c_cmd = pin.centerOfMass(robot.model, d, log.q_cmd[n]).copy()
        pin.updateFramePlacements(robot.model, d)
        p_cmd = d.oMf[F].translation.copy()
        pin.framesForwardKinematics(robot.model, d, log.q[n])
        true_e.append((log.cog[n] - d.oMf[F].translation) - (c_cmd - p_cmd))
    true_e = np.array(true_e)
    assert np.abs(true_e[:, :2]).max() > 0.01  # the commanded robot is not the real one
    assert np.abs(err[idx, :2] - true_e[:, :2]).max() < 0.003


def test_walk1_all_three_steps(robot):
    """walk1_subject1 played 2x slower, the whole clip (QP): the human's three single supports (left, right,
    left stance) are all stepped, each swing sole lifted > 2 cm and back on the floor, without a fall: the
    right foot twice, the left once, all the clip has. Without the stabilizer (`zmp_admittance=0`) the third
    weight shift tipped the robot over (measured: fall at 10.5 s)."""
    ref = load_reference(robot, mocap_file("walk1_subject1.bvh"), 500.0, time_scale=2.0)
    metrics, log = run_imitation(robot, ref, ImitationConfig(controller="qp"))
    assert not metrics["fell"], metrics
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 3
    assert [s["stance"] for s in log.steps] == ["left", "right", "left"]
    assert all(s["touchdown"] == "contact" for s in log.steps)
    lifts = foot_lifts(np.asarray(log.foot_height))
    assert [len(x) for x in lifts] == [1, 2]
    assert min(metrics["max_foot_clearance_m"]) > 0.02
    assert metrics["zmp_inside_fraction"] >= 0.99


@pytest.mark.parametrize("clip", ["walk1_subject1.bvh", "131_01.bvh"])
def test_walks_step_at_the_humans_pace_by_default(robot, clip):
    """The two walks at time scale 1, default options (QP, the reactive plan): every step the plan keeps is
    lifted and lands on contact, no fall, and the motion is held little for the weight shifts: tempo_ratio
    1.11 / 1.13 on G1, 1.04 / 1.06 on TALOS (with a 0.6-s weight shift: 1.39 / 1.30 and 1.13 / 1.11). TALOS's
    swing follows the human's: on 131_01 it fell at 8.1 s before the followed height was bounded by the time
    left in the single support (`swing_follow_land_speed`)."""
    ref = load_reference(robot, mocap_file(clip), 500.0)
    metrics, log = run_imitation(robot, ref, ImitationConfig(controller="qp"))
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["steps_planned"] >= 1
    assert metrics["steps_lifted"] == metrics["steps_planned"]
    assert all(s["touchdown"] == "contact" for s in log.steps)
    assert metrics["tempo_ratio"] <= 1.15


@pytest.mark.parametrize("clip", ["walk1_subject1.bvh", "a14_s01_e01_skeleton3D.txt"])
def test_analytic_controller_steps_the_walk_and_the_kick(robot, clip):
    """The analytic path (Eqs. 12-16) takes the step of walk1_subject1 and of the forward kick (a14) at time
    scale 1, whole clips: its swing leg tracks the swing sole (`AnalyticConfig.swing_sole`: flat, the stepper's
    height, imitation in the task's null space, Eq. 13 on the leg), which clears the floor (walk / kick: 4.6 /
    4.4 cm G1, 5.3 / 5.1 cm TALOS) and lands on contact; no fall; the walk's tempo_ratio 1.06 (G1) / 1.05
    (TALOS). With the swing leg copying θ̇_K (`swing_sole` False, the paper) the foot cleared 2.9 cm on the G1's
    walk and 0.4 cm on TALOS's kick, and the robot fell on every stepped clip (walk1: 3.5 s G1, 3.7 s TALOS);
    with the QP's ZMP admittance (5/s, now the default) and without the upper body's angular-momentum damping
    (`analytic.w_angular_momentum` 0) 4.2 % of the G1's kick's ticks had the measured ZMP at the edge (0 % with it)."""
    ref = load_reference(robot, mocap_file(clip), 500.0)
    metrics, log = run_imitation(robot, ref, ImitationConfig(controller="analytic"))
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["steps_planned"] >= 1
    assert metrics["steps_lifted"] == metrics["steps_planned"]
    assert all(s["touchdown"] == "contact" for s in log.steps), log.steps
    assert min(s["max_swing_clearance_m"] for s in log.steps) > 0.035
    if clip.startswith("walk"):
        assert metrics["tempo_ratio"] <= 1.15


@pytest.mark.parametrize("clip", ["a14_s01_e01_skeleton3D.txt", "a15_s01_e01_skeleton3D.txt"])
def test_kicks_follow_the_humans_swing(robot, clip):
    """The forward (a14) and side (a15) kicks by default, time scale 1 (issue #16): no fall, the kicking sole
    at ≥ 0.6 of the human's apex and the measured ZMP within 5 mm of the polygon's edge on ≤ 2 % of the ticks.
    TALOS's swing follows the human's at the human's pace (apex 0.70 / 0.68, 0 % at the edge); the G1's kick
    at a third of it (`[stepping] kick_pace`), balance weighted 3x around it (`kick_balance_weight`), its
    steps not (0.83 / 0.94, 0 / 1.3 %; at the human's pace it reached 0.56 with 5.3 % of the a14's ticks at the
    edge), the price being the pace: tempo_ratio 1.81 / 2.52. With `stepping.swing_follow_human` false the
    swing does not follow the human's (the stepper's 7-cm swing: 0.14 / 0.50 on TALOS, 0.14 / 0.17 on the G1)."""
    ref = load_reference(robot, mocap_file(clip), 500.0)
    assert ImitationConfig().stepping.follows_human(robot) is (robot.config.name == "talos")
    metrics, _ = run_imitation(robot, ref, ImitationConfig(controller="qp"))
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["steps_lifted"] == metrics["steps_planned"] == 1
    assert metrics["swing_apex_ratio"] >= 0.6
    assert metrics["zmp_edge_fraction"] <= 0.02
    if robot.config.name == "g1":
        assert metrics["tempo_ratio"] > 1.6  # (the kick at a third of the human's pace)
    cfg = with_options(ImitationConfig(controller="qp"), {"stepping.swing_follow_human": False})
    plain, _ = run_imitation(robot, ref, cfg)
    assert not plain["fell"], plain["fall_time_s"]
    assert plain["swing_apex_ratio"] < metrics["swing_apex_ratio"] - 0.1


def test_a_slowed_single_support_plays_each_sample_three_times(robot):
    """`stepping.single_support_pace` 1/3: from each lift to its touch-down the motion clock advances one
    sample every third tick (the run 4 s longer for the two 2-s single supports, as played), at the human's
    pace before and after; both steps lifted and landed on contact, no fall."""
    motion = _on_the_spot(robot)
    fast, _ = run_imitation(robot, motion, ImitationConfig(controller="qp"))
    cfg = with_options(ImitationConfig(controller="qp"), {"stepping.single_support_pace": 1 / 3})
    metrics, log = run_imitation(robot, motion, cfg)
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 2
    assert all(s["touchdown"] == "contact" for s in log.steps), log.steps
    t_motion, phase = np.asarray(log.t_motion), np.asarray(log.phase)
    rate = np.diff(t_motion) * 500.0  # motion samples per tick
    single = (phase[1:] != 0) & (phase[:-1] != 0)
    assert single.sum() > 2 * 3 * 500  # (the slowed single supports' ticks)
    assert np.mean(rate[single]) == pytest.approx(1 / 3, abs=0.01)
    assert set(np.round(rate[single], 6)) <= {0.0, 1.0}  # (samples repeated, never skipped)
    assert np.mean(rate[~single & (rate > 0)]) == pytest.approx(1.0, abs=1e-6)
    slower = (metrics["tempo_ratio"] - fast["tempo_ratio"]) * 10.0  # [s] on the run clock
    assert slower == pytest.approx(2 * 2.0 * (3 - 1), abs=0.5), (metrics["tempo_ratio"], fast["tempo_ratio"])


def test_single_support_pace_is_checked():
    from wbc.balance import SteppingConfig
    from wbc.balance.support import LivePlan
    from wbc.closed_loop import ClosedLoop
    from wbc.errors import ConfigError
    from wbc.model import RobotModel

    for bad_w in (0.5, float("nan")):
        with pytest.raises(
            ConfigError, match=r"kick_balance_weight must be >= 1 \(a factor on w_balance\) or None"
        ):
            SteppingConfig(kick_balance_weight=bad_w)
    with pytest.raises(
        ConfigError, match=r"kick_pace must be in \(0, 1\] \(1: the human's pace\) or None, got 0"
    ):
        SteppingConfig(kick_pace=0.0)
    for bad in (0.0, -0.5, 1.5, float("nan")):
        with pytest.raises(
            ConfigError, match=r"single_support_pace must be in \(0, 1\] \(1: the human's pace\)"
        ):
            SteppingConfig(single_support_pace=bad)
    cfg = with_options(ImitationConfig(controller="qp"), {"stepping.single_support_pace": 0.5})
    with pytest.raises(ConfigError, match="plays the motion slower than it comes: a stream's plan"):
        ClosedLoop(RobotModel("g1"), cfg, plan=LivePlan(500.0))
    preview = with_options(cfg, {"stepping.balance_plan": "preview"})
    motion = _on_the_spot(RobotModel("g1"))
    with pytest.raises(ConfigError, match="< 1 takes the 'reactive' balance plan; the 'preview' plan's ZMP"):
        ClosedLoop(RobotModel("g1"), preview, motion.phase, motion.t, theta=motion.theta)


@pytest.mark.parametrize(
    ("clip", "kicks"),
    [("walk1_subject1.bvh", [False]), ("131_01.bvh", [False, False]), ("a14_s01_e01_skeleton3D.txt", [True]),
     ("a15_s01_e01_skeleton3D.txt", [True])],
)  # fmt: skip
def test_kicks_are_told_from_steps(robot, clip, kicks):
    """`kick_supports`: the kicks' soles rise above the 7-cm step and land back where they lifted (within
    0.05-0.31 m), the walks' land 0.58-1.07 m from their lift; the on-the-spot steps (soles not rising) are
    not kicks either."""
    from wbc.balance.preview import kick_supports
    from wbc.balance.support import plan_support

    cfg = ImitationConfig().stepping
    for motion, want in (
        (load_reference(robot, mocap_file(clip), 500.0), kicks),
        (_on_the_spot(robot), [False] * 2),
    ):
        planned, _ = plan_support(
            np.asarray(motion.phase), 500.0, cfg.min_single_support, cfg.weight_shift_seconds
        )
        kick = kick_supports(
            robot, planned, np.asarray(motion.theta), 500.0, cfg.swing_height, cfg.kick_max_step
        )
        starts = np.flatnonzero(np.diff(np.r_[0, (planned != 0).astype(int)]) == 1)
        assert kick[starts].tolist() == want
        assert not kick[planned == 0].any()


def test_strict_qp_steps_on_the_spot(robot):
    """The strictly prioritized QP (Section II stack) on the same motion: both soles lifted once and landed on
    contact, the stance sole flat, no fall, every tick solved to the last level. With the swing leg's θ_K in
    level 1 beside the swing-sole task, the hierarchy moved the pelvis with the stance leg to meet both, the
    arms hit their rate bounds and the robot fell at 4.7 s, stance sole tilted 44° (measured)."""
    metrics, log = run_imitation(
        robot, _on_the_spot(robot), ImitationConfig(controller="qp-strict", qp_stack="eq13")
    )
    assert not metrics["fell"], metrics
    assert metrics["foot_lifts"] == [1, 1]
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 2
    assert metrics["zmp_inside_fraction"] >= 0.99
    assert metrics["truncated_count"] == metrics["fallback_count"] == 0
    for step in log.steps:
        assert step["touchdown"] == "contact"
        assert step["max_swing_clearance_m"] > 0.03
        assert step["max_stance_tilt_deg"] < 3.0


def test_strict_qp_walk1_all_three_steps(robot):
    """walk1_subject1 x2 with the strictly prioritized QP (Section II stack): all three single supports stepped
    and landed on contact, the right foot lifted twice and the left once, no fall (before the swing leg's θ_K
    left level 1: 1 of 3 steps, fall at 4.6 s)."""
    ref = load_reference(robot, mocap_file("walk1_subject1.bvh"), 500.0, time_scale=2.0)
    metrics, log = run_imitation(robot, ref, ImitationConfig(controller="qp-strict", qp_stack="eq13"))
    assert not metrics["fell"], metrics
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 3
    assert [s["stance"] for s in log.steps] == ["left", "right", "left"]
    assert all(s["touchdown"] == "contact" for s in log.steps)
    assert metrics["foot_lifts"] == [1, 2]
    assert min(metrics["max_foot_clearance_m"]) > 0.02


@pytest.mark.parametrize("scale", [2.0, 3.0, 4.0])
def test_131_01_walk_four_steps(robot, scale):
    """The walking part of 131_01 (4.13-6.9 s of the recording) played 2-4x slower (QP): its four single
    supports (right, left, right, left stance) are all stepped and landed on contact, each foot lifted > 2 cm
    twice, no fall over the whole part. (x2 fell after 2 steps without the foot damping, x3 on its last step
    with a 5-cm swing apex; TALOS x2 fell at 16.42 s when its swing first followed the human's, and at 18.37 s
    when λ was first taken ahead of the ZMP; it stands on main since e8d3615 at least.)"""
    ref = load_reference(robot, mocap_file("131_01.bvh"), 500.0, time_scale=scale, start=4.13, stop=6.9)
    metrics, log = run_imitation(robot, ref, ImitationConfig(controller="qp"))
    assert not metrics["fell"], metrics
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 4
    assert [s["stance"] for s in log.steps] == ["right", "left", "right", "left"]
    assert all(s["touchdown"] == "contact" and s["max_swing_clearance_m"] > 0.02 for s in log.steps)
    assert metrics["foot_lifts"] == [2, 2]
    assert log.t_motion[-1] == pytest.approx(float(ref.t[-1]))


def test_stabilizer_law():
    """CoGStabilizer's sign and rest point on a stub: a measured ZMP ahead of the desired one moves the CoG
    target forwards (to bring the ZMP back); at rest (ZMP under the CoG) a real CoG ahead of the reference moves
    it back, and disengaged the offset decays to zero and the stabilizer goes idle."""
    stab = CoGStabilizer.__new__(CoGStabilizer)
    stab.gain, stab.admittance, stab.max_offset, stab.leak = 2.0, 5.0, 0.05, 0.5
    stab.tau, stab.tau_z, stab.g = 0.02, 0.01, 9.81
    stab.offset, stab.rate, stab.error = np.zeros(3), np.zeros(3), np.zeros(3)
    stab.c_m, stab.v_m, stab.z_m, stab.running = None, np.zeros(3), None, False
    c_ref = np.array([0.0, 0.0, 0.7])
    balance = BalanceReference()
    balance.reset(c_ref)  # at rest at c_ref, its commanded ZMP under it

    def measure(c, z):
        stab.measure = lambda *_: (np.asarray(c, dtype=float), np.asarray(z, dtype=float))

    measure(c_ref, [0.02, 0.0])  # the ZMP 2 cm ahead of the plan, the CoG on it
    stab.update(None, None, None, balance, None, 0.002)
    assert stab.rate[0] > 0.0 and abs(stab.rate[1]) < 1e-12
    stab.offset[:], stab.c_m, stab.z_m = 0.0, None, None
    measure(c_ref + [0.01, 0.0, 0.0], [0.01, 0.0])  # static: the real CoG 1 cm ahead, the ZMP under it
    for _ in range(50):
        stab.update(None, None, None, balance, None, 0.002)
    assert stab.offset[0] < -1e-4
    for _ in range(5000):
        stab.update(None, None, None, balance, None, 0.002, engaged=False)
    assert not stab.running and not stab.offset.any()


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_compiled_stabilizers_equal_the_python_path(robot, monkeypatch):
    """The CoG stabilizer and the foot damping as compiled calls give the Python path's numbers: a closed
    run through a weight shift, a lift and a single support (131_01's first 3 s) on both paths."""
    ref = load_reference(robot, mocap_file("131_01.bvh"), 500.0)
    cfg = ImitationConfig(controller="qp", seconds=3.0)
    made = []
    for cls in (CoGStabilizer, AnkleDamping):

        def spy(self, *a, _init=cls.__init__, **k):
            _init(self, *a, **k)
            made.append(self)

        monkeypatch.setattr(cls, "__init__", spy)
    _, fast = run_imitation(robot, ref, cfg)
    monkeypatch.setattr(stabilizers, "AVAILABLE", False)
    _, slow = run_imitation(robot, ref, cfg)
    assert [type(s).__name__ for s in made] == ["CoGStabilizer", "AnkleDamping"] * 2
    assert [s.compiled for s in made] == [True, True, False, False]
    assert fast.steps and fast.steps[0]["lifted"]  # (the run has a single support)
    # loaded at construction for the types the tick passes (with and without a polygon): no tick compiles
    assert len(stabilizers._stabilizer_tick.signatures) == len(stabilizers._ankle_tick.signatures) == 1
    assert len(fast.t) == len(slow.t)
    for name in ("q", "cog_offset", "cog_error", "zmp"):
        np.testing.assert_allclose(
            np.array(getattr(fast, name)), np.array(getattr(slow, name)), rtol=0, atol=1e-12, err_msg=name
        )


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_compiled_balance_reference_and_lambda_equal_the_python_path(robot, monkeypatch):
    """The balance reference (Eqs. 3-7) and λ with its ZMP lead (Eq. 16) as compiled calls give a closed run
    the Python path's numbers bit for bit: 131_01's first 3 s, through a weight shift, a lift and a single
    support."""
    ref = load_reference(robot, mocap_file("131_01.bvh"), 500.0)
    cfg = ImitationConfig(controller="qp", seconds=3.0)
    _, fast = run_imitation(robot, ref, cfg)
    monkeypatch.setattr(balance_reference, "AVAILABLE", False)
    _, slow = run_imitation(robot, ref, cfg)
    assert fast.steps and fast.steps[0]["lifted"]  # (the run has a single support)
    assert len(fast.t) == len(slow.t)
    for name in ("q", "cog_ref", "lam", "zmp", "margin"):
        np.testing.assert_array_equal(
            np.array(getattr(fast, name)), np.array(getattr(slow, name)), err_msg=name
        )
