"""Motion preparation for a closed-loop run: a recording (or the embedded default) loaded, retargeted,
its support phases inferred, rate-limited and cut; the standing CoG heights that the height regulator
follows."""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from typing import Protocol

import numpy as np
import pinocchio as pin

from wbc.errors import ConfigError
from wbc.model import RobotModel

log = logging.getLogger(__name__)


class MotionLike(Protocol):
    """A motion reference as the closed loop plays it (`MotionReference`, or a live run's record)."""

    t: np.ndarray  # (N,) control times [s]
    theta: np.ndarray  # (N, nj) θ_K [rad]
    theta_dot: np.ndarray  # (N, nj) θ̇_K [rad/s]
    phase: np.ndarray  # (N,) support phase codes
    t_mocap: np.ndarray  # (T,) mocap sample times [s]
    theta_mocap: np.ndarray  # (T, nj) θ_K at the mocap sample times [rad]


class StandingHeight:
    """CoG height [m] of the robot standing with its lower sole on z = 0 at joint angles θ (nj,): the height
    regulator's target, so that the robot squats when the human does. On a private pinocchio data (safe
    between a controller's kinematic updates, and in the live mocap worker)."""

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self.data = robot.model.createData()

    def __call__(self, theta: np.ndarray) -> float:
        q = self.robot.standing(theta)
        return float(pin.centerOfMass(self.robot.model, self.data, q, False)[2])


def cog_heights(robot: RobotModel, theta: np.ndarray, every: int = 10) -> np.ndarray:
    """`StandingHeight` at each θ_K (N, nj), computed every `every` samples and interpolated (N,) [m]."""
    height = StandingHeight(robot)
    idx = np.unique(np.r_[np.arange(0, len(theta), every), len(theta) - 1])
    z = np.array([height(theta[i]) for i in idx])
    return np.interp(np.arange(len(theta)), idx, z)


def limit_rate(theta: np.ndarray, dt: float, max_rate: float) -> tuple[np.ndarray, int]:
    """θ (N, nj) with no sample-to-sample change faster than `max_rate` [rad/s] (causal); returns the
    limited trajectory and the number of limited samples. Retargeting can jump by up to π where a limb passes
    a gimbal lock of its joint chain (e.g. Boxing_Toes, right shoulder, t ≈ 14.3 s); played as it is, such a
    jump throws the arm and the robot over."""
    out = np.array(theta, dtype=float)
    step = max_rate * dt
    limited = 0
    for i in range(1, len(out)):
        d = out[i] - out[i - 1]
        over = np.abs(d) > step
        if over.any():
            limited += 1
            out[i, over] = out[i - 1, over] + np.sign(d[over]) * step
    return out, limited


def repeat_skeleton(skeleton, laps: int):
    """The skeleton's frames `laps` times in a row (a `wbc.mocap.skeleton.Skeleton`), each lap one frame
    period [s] (the median) after the last frame of the one before; the skeleton itself when `laps` is 1."""
    if laps == 1:
        return skeleton
    t = np.asarray(skeleton.times, dtype=float)
    period = (t[-1] - t[0]) + (float(np.median(np.diff(t))) if len(t) > 1 else 1.0)
    tile = lambda a: None if a is None else np.concatenate([a] * laps)  # noqa: E731
    return dataclasses.replace(
        skeleton,
        joint_positions=tile(skeleton.joint_positions),
        times=np.concatenate([t + k * period for k in range(laps)]),
        valid=tile(skeleton.valid),
        confidence=tile(skeleton.confidence),
        part_orientations=tile(skeleton.part_orientations),
        source=f"{skeleton.source} x{laps}",
        meta={**skeleton.meta, "laps": laps},
    )


ROBOT_MOTION_SUFFIXES = (".pkl", ".pickle", ".csv")


def is_robot_motion(path: str | Path) -> bool:
    """Whether `path` holds a robot-space motion (`wbc.mocap.robot_motion`: GMR pickle, CSV, or an NPZ with
    GMR's ``dof_pos``) rather than a human skeleton."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in ROBOT_MOTION_SUFFIXES:
        return True
    if suffix == ".npz" and p.is_file():
        try:
            with np.load(p, allow_pickle=False) as z:
                return "dof_pos" in z.files
        except (OSError, ValueError):
            return False  # (the skeleton reader says what is wrong with it)
    return False


def robot_frames(robot: RobotModel, motion) -> np.ndarray:
    """q (T, nq) of a robot-space motion: its root pose and its joint angles in the robot's joint order."""
    theta = motion.in_robot_order(robot.joint_names)
    q = np.empty((len(theta), robot.nq))
    q[:, :3] = motion.p_world_root
    q[:, 3:7] = motion.quat_world_root_xyzw  # (pinocchio's free flyer is x, y, z, w too)
    q[:, 7:] = theta
    return q


def sole_points(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """The soles' pressure-sensor points (T, 2, 4, 3) [m] in the world at configurations q (T, nq)."""
    from wbc.config import SIDES

    data = robot.model.createData()
    out = np.empty((len(q), 2, 4, 3))
    for i, qi in enumerate(q):
        pin.framesForwardKinematics(robot.model, data, qi)
        for k, side in enumerate(SIDES):
            T = data.oMf[robot.sole_frame_id[side]]
            out[i, k] = (T.rotation @ robot.config.soles[side].sensors.T).T + T.translation
    return out


def robot_support(robot: RobotModel, motion, q: np.ndarray | None = None):
    """Support phases of a robot-space motion from its own soles (forward kinematics): each sole's heel and
    toe (the mean of its two heel and two toe sensor points) as the feet points of `support_from_points`."""
    from wbc.mocap.support import support_from_points

    pts = sole_points(robot, robot_frames(robot, motion) if q is None else q)
    feet = {
        side: {"ankle": pts[:, k, :2].mean(axis=1), "toe": pts[:, k, 2:].mean(axis=1)}
        for k, side in enumerate(("left", "right"))
    }
    return support_from_points(np.asarray(motion.times, dtype=float), feet, motion.source)


def robot_reference(robot: RobotModel, motion, rate: float, time_scale: float = 1.0):
    """The motion reference of a robot-space motion: its joint angles at the control rate, support phases
    from its own soles (`robot_support`, on the motion's own clock), no retargeting."""
    from wbc.mocap.retarget import reference_from_samples

    times = np.asarray(motion.times, dtype=float)
    theta = motion.in_robot_order(robot.joint_names)
    support = robot_support(robot, motion)
    t = (times - times[0]) * time_scale
    return reference_from_samples(t, theta, support, robot.joint_names, motion.source, rate)


def load_reference(
    robot: RobotModel,
    motion: str | Path | None,
    rate: float,
    fmt: str | None = None,
    scale: float | str | None = None,
    mirror: bool = False,
    max_rate: float = 10.0,
    time_scale: float = 1.0,
    start: float = 0.0,
    stop: float | None = None,
    laps: int = 1,
):
    """The motion reference at the control rate: a mocap file retargeted to the robot, with support phases
    inferred from the human's feet, or a robot-space motion (`is_robot_motion`: a GMR pickle, its NPZ form, a
    robot CSV) with support phases from its own soles; without a file, the embedded default (waving while
    squatting). Joint
    rates are limited to `max_rate` [rad/s] (see `limit_rate`; a warning says how many samples).
    `time_scale` > 1 plays the motion that many times slower. `start`, `stop` [s of the recording, from its
    first frame] keep a part of it (e.g. the walk in 131_01.bvh), cut after retargeting and support inference
    so that both see the whole recording. `laps` > 1 plays a recording's frames that many times in a row
    (`repeat_skeleton`: a long session on one clip, as `wbc stream-replay --loop` streams it), before all else."""
    from wbc.mocap import infer_support, load_motion
    from wbc.mocap.default_motion import default_motion
    from wbc.mocap.retarget import Retargeter, make_reference

    if not (start >= 0.0 and (stop is None or stop > start)):  # also refuses NaN
        raise ConfigError(
            f"start={start} s, stop={stop} s: expected 0 <= start < stop (seconds of the recording from its "
            "first frame; stop None for its end)"
        )
    if isinstance(laps, bool) or not isinstance(laps, int) or laps < 1:
        raise ConfigError(f"laps must be a whole number >= 1 (1 plays the recording once), got {laps!r}")
    if not (math.isfinite(time_scale) and time_scale > 0):
        raise ConfigError(
            f"time_scale must be a finite number > 0 (1 plays the motion as recorded), got {time_scale}"
        )
    if motion is not None and is_robot_motion(motion):  # a robot-space motion: no retargeting
        from wbc.mocap.robot_motion import load_robot_motion

        if laps != 1:
            raise ConfigError(
                f"laps={laps}: only a human recording can be repeated, and {motion} is a robot motion"
            )

        robot_motion = load_robot_motion(motion)
        source = robot_motion.source
        ref = robot_reference(robot, robot_motion, rate, time_scale)
    else:
        skeleton = default_motion() if motion is None else load_motion(motion, format=fmt, scale=scale)
        skeleton = repeat_skeleton(skeleton, laps)
        source = skeleton.source
        result = Retargeter(robot, mirror=mirror).retarget(skeleton)
        # support phases on the recording's own clock: infer_support's thresholds are a human's foot speeds
        # [m/s], and a slowed-down swing falls under them (walk1_subject1 at time_scale 3: 1 single support
        # of 3); the phases are then stretched with the motion
        support = infer_support(skeleton)
        if (
            time_scale != 1.0
        ):  # the paper's demonstrator walked slowly for the robot; this plays a clip slower
            result.times = np.asarray(result.times) * time_scale
            support.times = np.asarray(support.times) * time_scale
        ref = make_reference(result, support, rate=rate)
        ref.skeleton_t = np.asarray(skeleton.times, dtype=float) * time_scale
        ref.skeleton_points = np.asarray(skeleton.joint_positions, dtype=float)
        ref.skeleton_names = tuple(skeleton.joint_names)
    if max_rate and max_rate > 0:
        theta, n = limit_rate(ref.theta, 1.0 / rate, max_rate)
        if n:
            log.warning(
                "%s: %d reference samples exceeded %.1f rad/s and were rate-limited",
                source,
                n,
                max_rate,
            )
            ref.theta = theta
            ref.theta_dot = np.gradient(theta, np.asarray(ref.t), axis=0)
    if start > 0.0 or stop is not None:
        t = np.asarray(ref.t)
        lo = t[0] + start * time_scale
        hi = t[-1] if stop is None else t[0] + stop * time_scale
        keep, keep_m = (t >= lo) & (t <= hi), (ref.t_mocap >= lo) & (ref.t_mocap <= hi)
        if keep.sum() < 2:
            raise ConfigError(f"start={start} s, stop={stop} s leave no motion of {source}")
        ref = dataclasses.replace(
            ref,
            t=t[keep],
            theta=ref.theta[keep],
            theta_dot=ref.theta_dot[keep],
            phase=ref.phase[keep],
            main_foot=ref.main_foot[keep],
            t_mocap=ref.t_mocap[keep_m],
            theta_mocap=ref.theta_mocap[keep_m],
        )
    return ref
