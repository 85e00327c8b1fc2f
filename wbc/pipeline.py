"""Imitation runs: a motion reference (θ_K, θ̇_K, support phases) played through the closed loop
(`wbc.closed_loop.ClosedLoop`) on the MuJoCo plant, an in-process robot: observed motion → controller →
robot → measured ZMP (pressure sensors, Eq. 1) → λ and the balance reference → controller.

Each control tick the loop reads the plant (joint angles, base, sole sensors), computes the command, and the
physics advances by one control period. Where the support plan has a single support the loop may hold the
motion sample while the robot shifts its weight or sets its swing sole down (`wbc.balance.Stepper`), so
`RunLog.t` is the run clock and `RunLog.t_motion` the motion time played (Eq. 26 is evaluated on the latter).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbc.closed_loop import CONTROLLERS, ClosedLoop, ImitationConfig, MotionSample, settle_ticks
from wbc.errors import ConfigError
from wbc.jsonio import dumps
from wbc.live.inproc import InProcessRobot
from wbc.metrics import METRIC_KEYS, RunLog, compute_metrics
from wbc.mocap.prepare import MotionLike, cog_heights, load_reference
from wbc.model import RobotModel
from wbc.outputs import format_cell, save_run
from wbc.realtime import QuietGc
from wbc.sim import Plant

log = logging.getLogger(__name__)

# the offline entry points, with the config and the motion preparation they take
__all__ = [
    "CONTROLLERS",
    "ImitationConfig",
    "audit_motion",
    "compare",
    "imitate",
    "load_reference",
    "run_imitation",
]


def run_imitation(
    robot: RobotModel,
    motion: MotionLike,
    cfg: ImitationConfig,
    progress: bool = False,
    recorder_factory=None,
) -> tuple[dict, RunLog]:
    """Run one imitation; returns (metrics, log). `recorder_factory(plant)` may return a callable
    `frame(plant, t, runlog)`, called at the video rate after the tick's record is logged."""
    plant = Plant(robot, visual=cfg.video, timestep=cfg.physics_dt, mesh_fraction=cfg.video_mesh_fraction)
    frame_callback = recorder_factory(plant) if recorder_factory is not None else None
    dt = 1.0 / cfg.rate
    link = InProcessRobot(plant, dt, accelerations=cfg.zmp_source == "torques")
    n_motion = len(motion.t)
    if cfg.seconds is not None:
        n_motion = min(n_motion, int(round(cfg.seconds * cfg.rate)) + 1)
    theta0 = robot.q_nominal[7:]
    n_settle = settle_ticks(cfg, theta0, motion.theta[0]) if n_motion else 0
    z0 = plant.base_height()
    heights = cog_heights(robot, motion.theta[:n_motion])
    # the robot crouches with the human, but not to the floor (Boxing_Toes goes down to the canvas)
    z_nominal = float(pin.centerOfMass(robot.model, robot.model.createData(), robot.q_nominal)[2])
    heights = np.clip(heights, cfg.min_cog_height * z_nominal, 1.05 * z_nominal)
    loop = ClosedLoop(
        robot, cfg, np.asarray(motion.phase[:n_motion]), np.asarray(motion.t), theta=motion.theta[:n_motion]
    )
    rs = link.read_state()
    loop.reset(plant.q())
    fall_time = None
    video_every = max(1, int(round(cfg.rate / cfg.video_fps)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_settle + n_motion, desc=f"imitate ({cfg.controller})", unit="tick", leave=False)
    t_start = float(motion.t[0]) if n_motion else 0.0
    zero = np.zeros(robot.nj)
    # no cyclic collection inside the loop (the ticks make no cyclic garbage; a full collection over the growing
    # log costs tens of ms: CHANGELOG)
    with QuietGc():
        wall0 = time.perf_counter()
        k, i = 0, 0  # the tick, and the motion sample it plays (held while the robot waits: see Stepper)
        n_tail, tail = int(round(cfg.end_hold_seconds * cfg.rate)), 0  # the hold after the motion
        while True:
            if i >= n_motion:  # the motion is over: hold its last frame, watching for a fall
                if n_motion == 0 or tail >= n_tail or fall_time is not None:
                    break
                tail += 1
                i = n_motion - 1
            settling = k < n_settle
            t_run = t_start + max(k - n_settle, 0) * dt
            if settling:  # blend nominal → first frame, holding still in double support
                s = 0.5 - 0.5 * np.cos(np.pi * k / max(n_settle, 1))
                sample = MotionSample(
                    (1 - s) * theta0 + s * motion.theta[0],
                    zero,
                    heights[0],
                    None,
                    True,
                    False,
                    t_run,
                    t_start,
                )
            else:
                sample = MotionSample(
                    motion.theta[i],
                    motion.theta_dot[i],
                    heights[i],
                    i,
                    False,
                    bool(tail),
                    t_run,
                    float(motion.t[i]),
                )
            cmd = loop.tick(rs, sample)
            link.send_command(cmd.theta, cmd.theta_dot)
            loop.log_tick()
            rs = link.read_state()
            if tail:
                i = n_motion
            elif not settling:
                if frame_callback is not None and (k - n_settle) % video_every == 0:
                    frame_callback(plant, t_run, loop.runlog)
                if not cmd.hold:
                    i += 1
                    if bar is not None:
                        bar.update(1)
            elif bar is not None:
                bar.update(1)
            k += 1
            base = rs.p_world_base
            if fall_time is None and (
                (base is not None and float(base[2]) < cfg.fall_height_fraction * z0)
                or rs.tilt_deg() > cfg.fall_tilt_deg
            ):
                fall_time = t_run
                log.info("fell at t = %.2f s", t_run)
                if cfg.stop_on_fall:
                    break
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    runlog = loop.finish(rs)
    metrics = compute_metrics(robot, motion, runlog, fall_time, wall, k * dt, loop.controller)
    metrics["controller"] = cfg.controller
    metrics["robot"] = robot.config.name
    return metrics, runlog


def stabilized_motion(robot: RobotModel, runlog: RunLog, fps: float, source: str = ""):
    """What the robot did as a robot-space motion (`wbc.mocap.robot_motion.RobotMotion`) at `fps` [Hz] on the
    run clock: the measured root position (the simulator's), orientation and joint angles interpolated
    linearly between the control ticks (the quaternion renormalised)."""
    from wbc.mocap.robot_motion import RobotMotion

    t = np.asarray(runlog.t, dtype=float)
    q = np.asarray(runlog.q, dtype=float)
    if len(t) < 2:
        raise ConfigError("the run is too short to export (fewer than 2 ticks)")
    times = np.arange(int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1) / fps
    frames = np.stack([np.interp(times, t - t[0], q[:, j]) for j in range(q.shape[1])], axis=1)
    quat = frames[:, 3:7] / np.linalg.norm(frames[:, 3:7], axis=1, keepdims=True)
    return RobotMotion(
        times=times,
        p_world_root=frames[:, :3],
        quat_world_root_xyzw=quat,
        joint_names=tuple(robot.joint_names),
        joint_angles=frames[:, 7:],
        source=source,
        frame_rate_hz=float(fps),
    )


def motion_fps(motion) -> float:
    """The frame rate [Hz] of a motion's own samples (its mocap or robot-motion frames)."""
    tm = np.asarray(getattr(motion, "t_mocap", ()), dtype=float)
    dt = float(np.median(np.diff(tm))) if tm.size > 2 else 0.0
    return 1.0 / dt if dt > 0 else 50.0


def imitate(
    robot: RobotModel,
    motion,
    cfg: ImitationConfig,
    out: Path,
    progress: bool = True,
    export: Path | None = None,
    record: Path | None = None,
    overwrite: bool = False,
) -> dict:
    """One run with outputs: metrics.json (with the audit of what the robot did, `wbc.audit`, at the motion's
    own frame rate), trajectories.npz, PNG plots and (with cfg.video) video.mp4; with `export`, the stabilized
    motion as a robot-space file (.npz, .csv or .pkl: `wbc.mocap.robot_motion`) at that frame rate; with
    `record`, a rerun recording (`wbc.record`). A folder holding a previous run's outputs is refused, or with
    `overwrite` cleared of them first (`wbc.outputs.prepare_output`)."""
    from wbc.outputs import prepare_output, write_manifest
    from wbc.video import VideoRecorder, VideoUnavailable

    out = Path(out)
    before = prepare_output(out, overwrite)  # (before the run: a path that cannot be a folder fails at once)
    recorder: dict[str, VideoRecorder] = {}
    video_error = None

    def make_recorder(plant):
        nonlocal video_error
        try:
            recorder["r"] = VideoRecorder(
                plant,
                out / "video.mp4",
                fps=cfg.video_fps,
                size=cfg.video_size,
                progress=progress,
                overlays=cfg.video_overlays,
                motion=motion,
                samples=cfg.video_samples,
            )
            return recorder["r"]
        except VideoUnavailable as exc:
            video_error = str(exc)
            log.warning("%s; writing everything else", exc)
            return None

    metrics, runlog = run_imitation(
        robot, motion, cfg, progress=progress, recorder_factory=make_recorder if cfg.video else None
    )
    video = None
    if "r" in recorder:
        try:
            video = recorder["r"].close()
        except VideoUnavailable as exc:
            video_error = str(exc)
            log.warning("%s", exc)
    metrics["video"] = str(video) if video else None
    if video:
        metrics["render_seconds"] = recorder["r"].render_seconds  # (beside the loop's own wall time)
        metrics["video_frames"] = len(recorder["r"].qpos)
    if video_error:
        metrics["video_error"] = video_error
    if record is not None:
        from wbc.record import write_recording

        metrics["record"] = str(write_recording(Path(record), robot, runlog, motion))
    if len(runlog.t) >= 3:
        from wbc.audit import audit_frames

        done = stabilized_motion(robot, runlog, motion_fps(motion), source=str(getattr(motion, "source", "")))
        if len(done.times) >= 3:
            q = np.concatenate([done.p_world_root, done.quat_world_root_xyzw, done.joint_angles], axis=1)
            metrics.update(audit_frames(robot, done.times, q))
        if export is not None:
            from wbc.mocap.robot_motion import save_robot_motion

            save_robot_motion(done, Path(export))
            metrics["export"] = str(export)
    save_run(out, robot, metrics, runlog, cfg, motion)
    write_manifest(out, before)
    return metrics


#: The columns of compare.md: every metric of `METRIC_KEYS` (compare.json has them all) but `zmp_inside_fraction`.
#: Balance is judged by the margin: a CoP from sole sensors never leaves the loaded sensors' polygon, so the
#: inside fraction is 1 on nearly every run.
COMPARE_COLUMNS = tuple(k for k in METRIC_KEYS if k != "zmp_inside_fraction")


def compare(
    robot: RobotModel,
    motion,
    controllers: list[str],
    out: Path,
    config: ImitationConfig | None = None,
    source: str = "",
    overwrite: bool = False,
) -> str:
    """Run each controller on the same motion; writes compare.md, compare.json and compare.png; returns the
    table. `config` (default `ImitationConfig()`) sets every run's options; its `controller` is replaced."""
    out = Path(out)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise ConfigError(f"unknown controllers {unknown}; valid: {', '.join(CONTROLLERS)}")
    if not controllers:
        raise ConfigError(f"no controller to compare; give one or more of: {', '.join(CONTROLLERS)}")
    from wbc.outputs import prepare_output, write_manifest

    before = prepare_output(out, overwrite)
    base = config or ImitationConfig()
    rows = {}
    for c in controllers:
        cfg = dataclasses.replace(base, controller=c)
        rows[c] = imitate(robot, motion, cfg, out / c, progress=True, overwrite=True)
    cols = COMPARE_COLUMNS

    lines = [
        f"# Controller comparison: {robot.config.name}, {source}",
        "",
        "| controller | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for c, m in rows.items():
        lines.append(f"| {c} | " + " | ".join(format_cell(m.get(k)) for k in cols) + " |")
    out.mkdir(parents=True, exist_ok=True)
    from wbc.plots import plot_compare

    plot_compare(out, {c: out / c for c in rows}, {c: m.get("fall_time_s") for c, m in rows.items()})
    lines += ["", "![ZMP margin, base tilt and tracking error per controller](compare.png)"]
    table = "\n".join(lines) + "\n"
    (out / "compare.md").write_text(table)
    (out / "compare.json").write_text(
        dumps({c: {k: m.get(k) for k in METRIC_KEYS} for c, m in rows.items()}, indent=2)
    )
    videos = {c: Path(m["video"]) for c, m in rows.items() if m.get("video")}
    if videos:
        from wbc.video import side_by_side

        side_by_side(videos, out / "compare.mp4", fps=base.video_fps, size=base.video_size)
    write_manifest(out, before)
    return table


def motion_frames(
    robot: RobotModel, path: str | Path | None, **load: Any
) -> tuple[np.ndarray, np.ndarray, Any]:
    """(times (T,), q (T, nq), the motion reference) of a motion file at its own frames: a robot-space motion
    with its root trajectory; a mocap file retargeted, standing on the lower sole at each frame."""
    from wbc.mocap.prepare import is_robot_motion, load_reference, robot_frames

    ref = load_reference(robot, path, 500.0, max_rate=0.0, **load)
    if path is not None and is_robot_motion(path):
        from wbc.mocap.robot_motion import load_robot_motion

        motion = load_robot_motion(path)
        t = np.asarray(motion.times, dtype=float)
        return t - t[0], robot_frames(robot, motion), ref
    t = np.asarray(ref.t_mocap, dtype=float)
    q = np.array([robot.standing(th) for th in ref.theta_mocap])
    return t, q, ref


def audit_motion(
    robot: RobotModel, path: str | Path | None, direct: bool = True, **load: Any
) -> dict[str, Any]:
    """The audit of a motion file (`wbc.audit`), with its `direct` playback in MuJoCo."""
    from wbc.audit import audit_frames

    times, q, ref = motion_frames(robot, path, **load)
    out: dict[str, Any] = {
        "robot": robot.config.name,
        "motion": str(path) if path is not None else "default",
        "frames": int(len(times)),
        "seconds": float(times[-1] - times[0]),
        **audit_frames(robot, times, q),
    }
    if direct:
        metrics, _ = run_imitation(robot, ref, ImitationConfig(controller="direct"))
        out["direct_fell"] = bool(metrics["fell"])
        fall = metrics["fall_time_s"]
        out["direct_fall_time_s"] = None if fall is None or not math.isfinite(fall) else float(fall)
    return out
