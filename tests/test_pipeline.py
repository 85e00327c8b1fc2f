"""The imitation pipeline: outputs, metrics, plots and video on a generated joint-space motion."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import chain_joint, part_joint, role_joint

from wbc.closed_loop import ImitationConfig, settle_ticks
from wbc.errors import ConfigError
from wbc.metrics import METRIC_KEYS
from wbc.outputs import format_cell
from wbc.pipeline import COMPARE_COLUMNS, compare, imitate, run_imitation


def _wave(robot, seconds=2.0, rate=500.0):
    """The right arm waving, a gentle squat; double support."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    th = np.tile(robot.q_nominal[7:], (len(t), 1))
    th[:, chain_joint(robot, "right_shoulder")] = -1.0 * np.minimum(t, 1.0)
    th[:, chain_joint(robot, "right_elbow")] = 0.3 + 0.4 * np.sin(2 * np.pi * 0.8 * t)
    squat = 0.1 * (1 - np.cos(2 * np.pi * 0.25 * t))
    for s in ("left", "right"):
        th[:, role_joint(robot, s, "hip_flexion")] -= squat
        th[:, role_joint(robot, s, "knee")] += 2 * squat
        th[:, role_joint(robot, s, "ankle_flexion")] -= squat
    return _motion(t, th)


def _motion(t, th):
    """A reference in double support from joint angles th (N, nj) at times t (N,)."""
    return SimpleNamespace(
        t=t,
        theta=th,
        theta_dot=np.gradient(th, t, axis=0),
        phase=np.zeros(len(t), dtype=int),
        t_mocap=t[::16],
        theta_mocap=th[::16],
    )


def test_outputs_metrics_and_plots(robot, tmp_path):
    metrics = imitate(robot, _wave(robot), ImitationConfig(controller="qp"), tmp_path, progress=False)
    for key in METRIC_KEYS:
        assert key in metrics
    assert not metrics["fell"] and metrics["zmp_inside_fraction"] >= 0.99
    assert metrics["delta_kin"] is not None and metrics["delta_zmp"] is not None
    sizes = {
        "metrics.json": 200,
        "trajectories.npz": 10_000,
        "reference.npz": 10_000,
        "zmp.png": 5_000,
        "joints.png": 5_000,
        "lambda.png": 5_000,
    }
    for name, least in sizes.items():
        assert (tmp_path / name).stat().st_size > least, name
    data = np.load(tmp_path / "trajectories.npz")
    for key in ("time", "q", "theta_K", "zmp", "cog", "lam", "phase"):
        assert key in data
    assert data["q"].shape == (len(data["time"]), robot.nq)
    n = len(data["time"])
    assert data["t_motion"].shape == (n,) and np.all(np.diff(data["t_motion"]) >= 0.0)
    assert data["sole_tilt_deg"].shape == (n, 2) and data["base_tilt_deg"].shape == (n,)
    assert data["base_tilt_deg"].max() < 10.0  # standing upright while it waves


def test_video_is_rendered(robot, tmp_path):
    """The MP4 path with MuJoCo's offscreen renderer (EGL on a headless machine: see wbc.video)."""
    cfg = ImitationConfig(controller="qp", video=True, seconds=1.0, video_size=(320, 240))
    metrics = imitate(robot, _wave(robot, seconds=1.0), cfg, tmp_path, progress=False)
    assert "video_error" not in metrics, metrics.get("video_error")
    assert (tmp_path / "video.mp4").stat().st_size > 10_000


@pytest.mark.parametrize("controller", ["analytic", "analytic-eq19", "qp-strict", "direct"])
def test_every_controller_runs(robot, controller):
    metrics, log = run_imitation(robot, _wave(robot, seconds=1.0), ImitationConfig(controller=controller))
    assert len(log.t) > 400
    assert metrics["real_time_factor"] > 0


def test_unknown_controller_lists_the_valid_ones():
    with pytest.raises(
        ConfigError, match="unknown controller 'pid'; valid: qp, qp-strict, analytic, analytic-eq19, direct"
    ):
        ImitationConfig(controller="pid")


def test_rate_must_divide_the_physics_step():
    with pytest.raises(ConfigError, match="whole number of physics steps"):
        ImitationConfig(rate=300.0)


def test_settle_is_bounded_in_rate():
    """The blend to the first frame is `settle_seconds` long, or longer when the cosine blend would move a
    joint faster than `settle_rate` (its peak rate π/2 · Δθ / T)."""
    cfg = ImitationConfig()
    near, far = np.zeros(3), np.array([0.1, -1.5, 0.0])
    assert settle_ticks(cfg, near, near + 0.1) == round(cfg.settle_seconds * cfg.rate)
    n = settle_ticks(cfg, near, far)
    s = 0.5 - 0.5 * np.cos(np.pi * np.arange(n + 1) / n)
    peak = np.max(np.abs(np.diff(s)[:, None] * (far - near))) * cfg.rate
    assert cfg.settle_rate * 0.99 < peak <= cfg.settle_rate
    assert settle_ticks(ImitationConfig(settle_rate=float("inf")), near, far) == round(
        cfg.settle_seconds * cfg.rate
    )
    with pytest.raises(ConfigError, match=r"settle_rate must be > 0 \[rad/s\] \(inf: no bound\), got 0.0"):
        ImitationConfig(settle_rate=0.0)
    with pytest.raises(ConfigError, match="settle_seconds must be a finite number >= 0, got -1"):
        ImitationConfig(settle_seconds=-1)


def test_a_far_first_frame_settles_longer(robot):
    """A run whose first frame is 1.2 rad from the nominal pose at one joint settles for π/2 · 1.2 / 2.5 s
    (0.75 s, not 0.5): the simulated time counts it."""
    motion = _wave(robot, seconds=0.4)
    elbow = chain_joint(robot, "right_elbow")
    motion.theta[:, elbow] = robot.q_nominal[7 + elbow] + 1.2
    motion.theta_dot[:] = 0.0
    cfg = ImitationConfig(controller="direct")
    metrics, log = run_imitation(robot, motion, cfg)
    assert not metrics["fell"]
    settle = settle_ticks(cfg, robot.q_nominal[7:], motion.theta[0])
    assert settle == math.ceil(0.5 * np.pi * 1.2 / 2.5 * cfg.rate)
    ticks = settle + len(log.t) + round(cfg.end_hold_seconds * cfg.rate)
    assert metrics["simulated_seconds"] == pytest.approx(ticks / cfg.rate)


def test_a_fall_after_the_clip_ends_is_a_fall(robot):
    """The ankles pitch 0.4 rad in the last 0.1 s (direct controller): the robot tips as the motion ends.
    Without the hold after the motion the run reads as no fall; with it (the default), a fall after the end."""
    rate = 500.0
    t = np.arange(0.0, 1.0, 1 / rate)
    th = np.tile(robot.q_nominal[7:], (len(t), 1))
    for side in ("left", "right"):
        th[t > 0.9, role_joint(robot, side, "ankle_flexion")] += 0.4
    motion = _motion(t, th)
    cut, _ = run_imitation(robot, motion, ImitationConfig(controller="direct", end_hold_seconds=0.0))
    assert not cut["fell"] and cut["simulated_seconds"] == pytest.approx(1.5, abs=0.003)
    assert ImitationConfig().end_hold_seconds == 1.0
    held, log = run_imitation(robot, motion, ImitationConfig(controller="direct"))
    assert held["fell"] and t[-1] < held["fall_time_s"] < t[-1] + 1.0
    assert len(log.t) == len(t)  # the hold is not logged


def _lean(robot, seconds=2.0, rate=500.0):
    """Bending forward at the waist and hips with both arms raised forward, within 0.5 s; double support."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    th = np.tile(robot.q_nominal[7:], (len(t), 1))
    s = np.minimum(t / 0.5, 1.0)
    th[:, part_joint(robot, "torso", "y")] = 0.5 * s
    for side in ("left", "right"):
        th[:, chain_joint(robot, f"{side}_shoulder")] = -1.5 * s
        th[:, role_joint(robot, side, "hip_flexion")] -= 0.6 * s
    return _motion(t, th)


def test_compare_table_json_and_plot(robot, tmp_path):
    """`compare`: one row per controller in compare.md and compare.json (the table's metrics and more), each run's outputs in
    its folder, and compare.png; on the lean, θ_K copied to the servos falls and the QP does not."""
    table = compare(robot, _lean(robot), ["direct", "qp"], tmp_path, source="lean")
    rows = [line for line in table.splitlines() if line.startswith("| direct |") or line.startswith("| qp |")]
    assert len(rows) == 2 and "![" in table
    assert (tmp_path / "compare.md").read_text() == table
    data = json.loads((tmp_path / "compare.json").read_text())
    assert sorted(data) == ["direct", "qp"] and all(set(METRIC_KEYS) <= set(m) for m in data.values())
    assert set(COMPARE_COLUMNS) <= set(METRIC_KEYS)
    assert data["direct"]["fell"] and not data["qp"]["fell"]
    # balance judged by the margin (a sensor CoP never leaves the polygon), the cells the runs' metrics
    lines = table.splitlines()
    assert "| controller | " + " | ".join(COMPARE_COLUMNS) + " |" in lines
    assert "zmp_edge_fraction" in COMPARE_COLUMNS and "zmp_inside_fraction" not in COMPARE_COLUMNS
    for c, row in zip(("direct", "qp"), rows, strict=True):
        assert row == f"| {c} | " + " | ".join(format_cell(data[c][k]) for k in COMPARE_COLUMNS) + " |"
    assert (tmp_path / "compare.png").stat().st_size > 20_000
    for c in ("direct", "qp"):
        assert (tmp_path / c / "metrics.json").exists() and (tmp_path / c / "trajectories.npz").exists()
    with pytest.raises(ConfigError, match=r"unknown controllers \['pid'\]; valid: qp, qp-strict, analytic"):
        compare(robot, _lean(robot), ["qp", "pid"], tmp_path / "bad")
