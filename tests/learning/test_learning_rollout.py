"""Rollouts of a DMP on the MuJoCo plant (paper Section IV): superposition, determinism, falls, run loading."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import chain_joint, part_joint, xfail_on_talos

from wbc.errors import LearningError
from wbc.learning.dmp import DMP
from wbc.learning.learn import default_exploration, exploration_profile, fit_initial_dmp, resolve_dofs
from wbc.learning.rollout import Rollout, RolloutSpec, load_run
from wbc.model import RobotModel


def waving_motion(robot: RobotModel, seconds: float = 2.0, rate: float = 500.0) -> SimpleNamespace:
    """A synthetic right-arm wave in double support (any object with these attributes is a motion)."""
    t = np.arange(0.0, seconds + 1e-9, 1.0 / rate)
    th = np.tile(robot.q_nominal[7:], (t.size, 1))
    th[:, chain_joint(robot, "right_shoulder", 0)] = -1.2 * (1.0 - np.cos(np.pi * np.minimum(t, 2.0) / 2.0))
    th[:, chain_joint(robot, "right_shoulder", 1)] = -0.25 - 0.6 * np.sin(2.0 * np.pi * 0.8 * t)
    th[:, chain_joint(robot, "right_elbow")] = 0.3 + 0.6 * np.sin(2.0 * np.pi * 0.8 * t)
    return SimpleNamespace(
        t=t,
        theta=th,
        theta_dot=np.gradient(th, t, axis=0),
        phase=np.zeros(t.size, dtype=int),
        t_mocap=t[::16].copy(),  # ~31 Hz, like a Kinect
        theta_mocap=th[::16].copy(),
    )


def make_synthetic_run(robot: RobotModel, out: Path, seconds: float = 2.0) -> Path:
    """A `wbc imitate` run directory (QP controller) of :func:`waving_motion`."""
    from wbc.pipeline import ImitationConfig, imitate

    metrics = imitate(
        robot,
        waving_motion(robot, seconds),
        ImitationConfig(controller="qp", seconds=seconds, video=False),
        out,
        progress=False,
    )
    if metrics["fell"]:
        raise RuntimeError("the synthetic imitation run fell; the learning tests need a stable run")
    return out


@pytest.fixture(scope="module")
def run_dir(robot: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_run(robot, tmp_path_factory.mktemp("learning") / "run", seconds=1.5)


def make_rollout(robot: RobotModel, run_dir: Path, dofs: str = "upper") -> tuple[Rollout, DMP]:
    run = load_run(run_dir)
    idx = resolve_dofs(robot, dofs)
    dmp = fit_initial_dmp(run, idx, n_basis=20)
    spec = RolloutSpec(
        robot=robot.config.name,
        dmp=dmp.to_dict(),
        dofs=tuple(int(i) for i in idx),
        t=run.t - run.t[0],
        reference=run.q_cmd,
        t_mocap=run.t_mocap,
        theta_mocap=run.theta_mocap,
    )
    return Rollout(spec, robot), dmp


@pytest.fixture(scope="module")
def rollout(robot: RobotModel, run_dir: Path) -> tuple[Rollout, DMP]:
    return make_rollout(robot, run_dir)


def test_fit_encodes_the_commanded_trajectory_and_human_goal(robot: RobotModel, run_dir: Path) -> None:
    run = load_run(run_dir)
    idx = resolve_dofs(robot, "upper")
    dmp = fit_initial_dmp(run, idx, n_basis=30)
    assert dmp.tau == pytest.approx(run.duration)
    np.testing.assert_allclose(dmp.goal, run.theta_mocap[-1, idx], atol=1e-12)  # clip end = segment end
    _, y, _, _ = dmp.rollout(run.dt, t_end=run.duration)
    err = np.abs(y[: run.t.size] - run.q_cmd[:, idx])
    assert err.max() < 0.03, f"LWR reproduction error {err.max():.4f} rad"


def test_superposition_equals_dmp_rollout(rollout: tuple[Rollout, DMP]) -> None:
    ro, dmp = rollout
    rng = np.random.default_rng(3)
    for theta in (dmp.theta(), dmp.theta() + rng.normal(0.0, 5.0, dmp.theta().size)):
        _, y, _, _ = dmp.rollout(ro.dt, weights=theta, t_end=float(ro.t[-1]))
        np.testing.assert_allclose(ro.trajectory(theta), y[: ro.t.size], rtol=0, atol=1e-12)


def test_rollout_is_deterministic_and_independent_of_history(
    robot: RobotModel, run_dir: Path, rollout: tuple[Rollout, DMP]
) -> None:
    ro, dmp = rollout
    theta0 = dmp.theta()
    first = ro.evaluate(theta0)
    other = ro.evaluate(theta0 + np.random.default_rng(0).normal(0.0, 20.0, theta0.size))
    again = ro.evaluate(theta0)
    assert first == again  # bit-identical floats
    assert other != first
    fresh, _ = make_rollout(robot, run_dir)
    assert fresh.evaluate(theta0) == first


def test_initial_primitive_is_stable_and_scored(request, robot, rollout: tuple[Rollout, DMP]) -> None:
    xfail_on_talos(request, robot, "Δ_KIN of the initial primitive 0.78 rad² (the bound, 0.5, is G1's)")
    ro, dmp = rollout
    res = ro.evaluate(dmp.theta())
    assert res.valid and not res.fell and not res.left_polygon
    assert res.min_margin > 0.02  # [m] well inside the double-support polygon
    assert 0.0 < res.delta_zmp < 0.01  # [m²]; ZMP within ~10 cm of x_P
    assert 0.0 < res.delta_kin < 0.5  # [rad²]
    assert 0.0 < res.reward <= 1.0
    assert 0.05 < res.d_center < 0.2  # [m] G1 double support


def test_unstable_candidate_is_flagged(rollout: tuple[Rollout, DMP]) -> None:
    ro, dmp = rollout
    theta = dmp.theta() + np.random.default_rng(1).normal(0.0, 3000.0, dmp.theta().size)
    res = ro.evaluate(theta)
    assert not res.valid
    assert res.fell or res.left_polygon


def _names(robot: RobotModel) -> tuple[str, str, str]:
    """The waist pitch, left shoulder's first and left elbow joint names of `robot` (from its config)."""
    n = robot.joint_names
    return (
        n[part_joint(robot, "torso", "y")],
        n[chain_joint(robot, "left_shoulder", 0)],
        n[chain_joint(robot, "left_elbow")],
    )


def test_huge_waist_motion_falls(request, robot: RobotModel, run_dir: Path) -> None:
    xfail_on_talos(
        request, robot, "the waist at its limit does not topple it: the ZMP leaves the polygon at 1.42 s"
    )
    ro, dmp = make_rollout(robot, run_dir, dofs=_names(robot)[0])
    theta = np.full(dmp.theta().size, 4000.0)  # drives the waist pitch to its limit: the robot topples
    res = ro.evaluate(theta)
    assert res.fell and not res.valid
    assert res.fall_time is not None and res.fall_time < ro.t[-1]


def test_exploration_noise_per_dof(request, robot: RobotModel, rollout: tuple[Rollout, DMP]) -> None:
    xfail_on_talos(
        request, robot, "waist/shoulder exploration ratio 0.66 (the waist moves the CoG less than on G1)"
    )
    ro, dmp = rollout
    idx = resolve_dofs(robot, list(_names(robot)))
    sig = default_exploration(robot, idx, 0.01)
    span = (robot.q_upper - robot.q_lower)[idx]
    frac = sig / (0.01 * span)
    assert frac[0] < 0.5 * frac[1] < frac[2]  # the waist moves the CoG most, the elbow least
    # the per-basis profile gives a joint-space deviation of 1 rad RMS per unit sigma (linear response)
    p = exploration_profile(dmp, ro.dt, float(ro.t[-1]))
    rng = np.random.default_rng(0)
    dev = []
    for _ in range(200):
        eps = rng.standard_normal(dmp.n_basis) * p * 0.01  # one DoF, sigma_d = 0.01 rad
        theta = dmp.theta().reshape(dmp.n_dofs, dmp.n_basis)
        theta[0] += eps
        dev.append(ro.trajectory(theta.ravel())[:, 0] - ro.trajectory(dmp.theta())[:, 0])
    rms = float(np.sqrt(np.mean(np.square(dev))))
    assert rms == pytest.approx(0.01, rel=0.15)


def test_load_run_errors(tmp_path: Path, run_dir: Path) -> None:
    with pytest.raises(LearningError, match="does not exist"):
        load_run(tmp_path / "nope")
    bad = tmp_path / "fell"
    shutil.copytree(run_dir, bad)
    metrics = json.loads((bad / "metrics.json").read_text())
    metrics.update(fell=True, fall_time_s=0.7)
    (bad / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(LearningError, match="fell at t = 0.7 s"):
        load_run(bad)
    (bad / "reference.npz").unlink()
    with pytest.raises(LearningError, match=r"reference\.npz is missing"):
        load_run(bad)


def test_bad_dofs_are_rejected(robot: RobotModel, rollout: tuple[Rollout, DMP]) -> None:
    with pytest.raises(LearningError, match="unknown joint"):
        resolve_dofs(robot, "upper_arm_of_nobody")
    with pytest.raises(LearningError, match="twice"):
        elbow = _names(robot)[2]
        resolve_dofs(robot, f"{elbow},{elbow}")
    ro, dmp = rollout
    spec = ro.spec
    with pytest.raises(LearningError, match="DoFs"):
        Rollout(RolloutSpec(**{**spec.__dict__, "dofs": spec.dofs[:-1]}), robot)
    with pytest.raises(LearningError, match="non-finite"):
        ro.evaluate(np.full(dmp.theta().size, math.nan))
