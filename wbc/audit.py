"""Motion-quality audit of a robot motion, kinematic and dynamic, before or after the controller.

`audit_frames(robot, times, q)` measures a trajectory of configurations q (T, nq) at times (T,) [s]; the
keys (`AUDIT_KEYS`, thresholds in `AuditThresholds`) are:

- ``joint_limit_violation_fraction``: frames with a joint outside its URDF range (by more than 1e-6 rad);
  ``joint_limit_violation_max_rad``: the worst excess.
- ``foot_floating_fraction``: frames where no sole's lowest sensor point is within `contact_height` (1 cm)
  of the floor (z = 0). A humanoid motion implies support on every frame (no shared clip has a flight
  phase), so every such frame is a floating foot.
- ``ground_penetration_fraction``: frames with a sole sensor point more than `penetration_tolerance` (1 mm)
  below the floor; ``ground_penetration_max_m``: the deepest point.
- ``foot_skating_speed_mean_mps``, ``foot_skating_speed_p95_mps``: the horizontal speed of a supporting sole
  (its lowest point within `contact_height` of the floor) [m/s], mean and 95th percentile over the frames
  and soles in support; a sole on the floor should not move.
- ``joint_velocity_spike_fraction``: frames with a joint faster than its URDF velocity limit;
  ``joint_acceleration_p95_rad_s2``: the 95th percentile over frames of the largest |θ̈| (jitter).
- ``kinematic_zmp_inside_fraction``, ``kinematic_zmp_min_margin_m``: the ZMP of the motion from its CoM
  trajectory (cart-table model, Eqs. 3-5: x_ZMP = x_c − z_c ẍ_c / (z̈_c + g)) against the support polygon of
  the soles in support (all sensor points of the lower sole when none is).

`wbc.pipeline.audit_motion(robot, path)` loads a motion (a robot-space file, or a mocap file retargeted; a
retargeted skeleton has no root trajectory, so the robot stands on its lower sole at every frame) and adds
``direct_fell`` / ``direct_fall_time_s``: its joint angles played on the MuJoCo plant by the `direct`
controller (no balance control). `wbc imitate` reports the same keys for the stabilized run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from wbc.balance.polygon import SupportPolygon
from wbc.model import RobotModel

GRAVITY = 9.81

AUDIT_KEYS = (
    "joint_limit_violation_fraction",
    "joint_limit_violation_max_rad",
    "foot_floating_fraction",
    "ground_penetration_fraction",
    "ground_penetration_max_m",
    "foot_skating_speed_mean_mps",
    "foot_skating_speed_p95_mps",
    "joint_velocity_spike_fraction",
    "joint_acceleration_p95_rad_s2",
    "kinematic_zmp_inside_fraction",
    "kinematic_zmp_min_margin_m",
)


@dataclass(frozen=True)
class AuditThresholds:
    """[m]: a sole within `contact_height` of the floor supports; deeper than `penetration_tolerance`
    below it penetrates. [rad]: `limit_tolerance` past a joint limit violates it."""

    contact_height: float = 0.01
    penetration_tolerance: float = 0.001
    limit_tolerance: float = 1e-6


def _sole_points(robot: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sensor points (T, 2, 4, 3) and CoM (T, 3) [m] at configurations q (T, nq)."""
    from wbc.config import SIDES

    data = robot.model.createData()
    pts = np.empty((len(q), 2, 4, 3))
    com = np.empty((len(q), 3))
    for i, qi in enumerate(q):
        com[i] = pin.centerOfMass(robot.model, data, qi, False)
        pin.updateFramePlacements(robot.model, data)
        for k, side in enumerate(SIDES):
            T = data.oMf[robot.sole_frame_id[side]]
            pts[i, k] = (T.rotation @ robot.config.soles[side].sensors.T).T + T.translation
    return pts, com


def _p(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def audit_frames(
    robot: RobotModel, times: np.ndarray, q: np.ndarray, thresholds: AuditThresholds | None = None
) -> dict[str, Any]:
    """The audit metrics (`AUDIT_KEYS`, see the module doc) of configurations q (T, nq) at times (T,) [s]."""
    th = thresholds or AuditThresholds()
    t = np.asarray(times, dtype=float)
    q = np.asarray(q, dtype=float)
    n = len(t)
    if n < 3 or q.shape != (n, robot.nq):
        raise ValueError(f"audit: need at least 3 frames of q (T, {robot.nq}), got {q.shape} at {n} times")
    theta = q[:, 7:]
    over = np.maximum(theta - robot.q_upper, robot.q_lower - theta)  # > 0 outside the range
    worst = over.max(axis=1)
    pts, com = _sole_points(robot, q)
    low = pts[..., 2].min(axis=2)  # (T, 2) each sole's lowest point [m]
    support = low <= th.contact_height
    centre = pts.mean(axis=2)  # (T, 2, 3)
    v_sole = np.linalg.norm(np.gradient(centre[..., :2], t, axis=0), axis=-1)  # (T, 2) horizontal [m/s]
    skating = v_sole[support]
    theta_dot = np.gradient(theta, t, axis=0)
    theta_ddot = np.gradient(theta_dot, t, axis=0)
    vmax = np.where(np.isfinite(robot.v_max) & (robot.v_max > 0), robot.v_max, np.inf)
    a = np.gradient(np.gradient(com, t, axis=0), t, axis=0)
    zmp = com[:, :2] - com[:, 2:3] * a[:, :2] / (a[:, 2:3] + GRAVITY)
    margins = np.empty(n)
    for i in range(n):
        sides = [k for k in range(2) if support[i, k]] or [int(np.argmin(low[i]))]
        poly = SupportPolygon.from_points(np.concatenate([pts[i, k, :, :2] for k in sides]))
        margins[i] = poly.distance(zmp[i])
    depth = -pts[..., 2].min(axis=(1, 2))
    return {
        "joint_limit_violation_fraction": float(np.mean(worst > th.limit_tolerance)),
        "joint_limit_violation_max_rad": float(max(worst.max(), 0.0)),
        "foot_floating_fraction": float(np.mean(~support.any(axis=1))),
        "ground_penetration_fraction": float(np.mean(depth > th.penetration_tolerance)),
        "ground_penetration_max_m": float(max(depth.max(), 0.0)),
        "foot_skating_speed_mean_mps": float(skating.mean()) if skating.size else None,
        "foot_skating_speed_p95_mps": _p(skating, 95),
        "joint_velocity_spike_fraction": float(np.mean((np.abs(theta_dot) > vmax).any(axis=1))),
        "joint_acceleration_p95_rad_s2": float(np.percentile(np.abs(theta_ddot).max(axis=1), 95)),
        "kinematic_zmp_inside_fraction": float(np.mean(margins >= 0.0)),
        "kinematic_zmp_min_margin_m": float(margins.min()),
    }
