"""Per-tick state: the kinematics of the commanded configuration (computed once a tick, shared by every
task) and one sample of what a robot measures (`RobotState`), with the tilt functions every loop uses."""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from wbc.model import WORLD_ALIGNED, RobotModel


class KinematicState:
    """Kinematics of `robot` at q. `update(q)` is the only pinocchio pass of a tick.

    After `update`: `q` (nq,), `p_world_com` (3,) [m], `J_com` (3, nv) [m/rad] (world frame, free-flyer
    model), `J_world` (6, nv) (the joint Jacobians, world frame at its origin), `T_world_sole[side]` (pin.SE3),
    `R_world_base` (3, 3), `p_world_base` (3,). Frame Jacobians are computed on demand and cached until the next
    `update`.
    """

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()  # its own: no other helper's pinocchio pass can change it
        self.q = robot.q_nominal.copy()
        self._jac: dict[tuple[int, pin.ReferenceFrame], np.ndarray] = {}
        self.oMf = self.data.oMf  # the frame placements (a view into data, valid as long as it lives)
        self.J_world = self.data.J  # (6, nv) the joint Jacobians, world frame at its origin (a view, as oMf)
        self._frame_views: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # every frame's placement as one array (for compiled row programs, `tasks.program`), or None
        self.frame_poses = se3_rows(self.data.oMf)
        self.zmp_measured: np.ndarray | None = None  # (2,) [m], set by the plant interface when known
        self.tick = 0  # incremented by every update; tasks key their per-tick caches on it
        self._A_G_tick = -1
        self._A_G = np.zeros((6, robot.nv))
        self._com = self.data.com[0]  # (a view into data, current after every pinocchio pass, as oMf)
        self.update(self.q)

    def update(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=float)
        self.J_com = pin.jacobianCenterOfMass(self.model, self.data, self.q, False)  # also runs FK and CoM
        pin.updateFramePlacements(self.model, self.data)
        self.p_world_com = self._com
        self._jac.clear()
        self.tick += 1

    @property
    def A_G(self) -> np.ndarray:
        """The centroidal momentum matrix (6, nv), rows [linear; angular] about the CoG (`pin.computeCentroidalMap`,
        world-aligned); computed on first use per tick."""
        if self._A_G_tick != self.tick:
            self._A_G = pin.computeCentroidalMap(self.model, self.data, self.q)
            self._A_G_tick = self.tick
        return self._A_G

    @property
    def R_world_base(self) -> np.ndarray:
        return self.data.oMi[1].rotation

    @property
    def p_world_base(self) -> np.ndarray:
        return self.data.oMi[1].translation

    def T_world_frame(self, frame_id: int) -> pin.SE3:
        return self.oMf[frame_id]

    def frame_views(self, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_world_frame (3, 3), p_world_frame (3,)) [m]: views into the frame's placement, current after every
        `update` (for compiled kernels: no pinocchio object made per tick)."""
        views = self._frame_views.get(frame_id)
        if views is None:
            M = self.oMf[frame_id]
            views = self._frame_views[frame_id] = (M.rotation, M.translation)
        return views

    def T_world_sole(self, side: str) -> pin.SE3:
        return self.oMf[self.robot.sole_frame_id[side]]

    def sole_sensors_world(self, side: str) -> np.ndarray:
        """World positions (4, 3) [m] of a sole's pressure-sensor points at q."""
        T = self.oMf[self.robot.sole_frame_id[side]]
        return (T.rotation @ self.robot.config.soles[side].sensors.T).T + T.translation

    def J_frame(self, frame_id: int, reference: pin.ReferenceFrame = WORLD_ALIGNED) -> np.ndarray:
        """Frame Jacobian (6, nv), rows [linear; angular]; cached per tick."""
        key = (frame_id, reference)
        J = self._jac.get(key)
        if J is None:
            J = pin.getFrameJacobian(self.model, self.data, frame_id, reference)
            self._jac[key] = J
        return J


def se3_rows(vec) -> np.ndarray | None:
    """A read-only view (n, 12) of a pinocchio vector of SE3 (e.g. `data.oMf`), row k = placement k's rotation
    in column-major order then its translation [m], current whenever pinocchio updates the vector; None when its
    storage is not that contiguous layout (checked on every element's address)."""
    n = len(vec)
    if n == 0:
        return None
    base = vec[0].rotation.ctypes.data
    for k in range(n):
        M = vec[k]
        R = M.rotation
        if (
            R.ctypes.data != base + 96 * k
            or M.translation.ctypes.data != base + 96 * k + 72
            or not R.flags.f_contiguous
            or R.dtype != np.float64
        ):
            return None
    buffer = (ctypes.c_double * (12 * n)).from_address(base)
    buffer._owner = vec  # type: ignore[attr-defined]  # the view keeps pinocchio's vector alive
    view = np.frombuffer(memoryview(buffer), dtype=np.float64).reshape(n, 12)
    view.flags.writeable = False
    return view


class FootReading(NamedTuple):
    """Pressure-sensor read-out of one sole: normal forces [N] at the 4 sensors and their world points [m].
    (A named tuple: made twice a control tick, and a frozen dataclass costs ~1 µs to construct.)"""

    forces: np.ndarray  # (4,)
    points: np.ndarray  # (4, 3)

    @property
    def total(self) -> float:
        return float(self.forces.sum())

    def cop(self) -> np.ndarray | None:
        """CoP (Eq. 1) on the ground plane (2,) [m], or None if the foot carries no load."""
        f = self.total
        if f <= 1e-9:
            return None
        return self.forces @ self.points[:, :2] / f


def tilt_deg_wxyz(w: float, x: float, y: float, z: float) -> float:
    """Angle [deg] between a body's z axis and the world's, from its orientation quaternion (w, x, y, z)."""
    n = w * w + x * x + y * y + z * z
    zz = 1.0 - 2.0 * (x * x + y * y) / (n if n > 1e-12 else 1e-12)
    return math.degrees(math.acos(min(1.0, max(-1.0, zz))))


def base_tilt_deg(q: np.ndarray) -> np.ndarray:
    """Angle [deg] between the base's z axis and the world's for configurations q (N, nq) (pinocchio order)."""
    q = np.asarray(q, dtype=float)
    if not len(q):
        return np.zeros(0)
    x, y = q[:, 3], q[:, 4]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def sole_tilts_deg(points: np.ndarray) -> np.ndarray:
    """Angles [deg] of soles' planes from the horizontal, from their sensor points (..., 4, 3) (wbc.sim order:
    two heel points, then two toe points) -> (...)."""
    n = np.cross(points[..., 2, :] - points[..., 1, :], points[..., 0, :] - points[..., 1, :])
    norm = np.maximum(np.linalg.norm(n, axis=-1), 1e-12)
    return np.degrees(np.arccos(np.minimum(1.0, np.abs(n[..., 2]) / norm)))


@dataclass
class RobotState:
    """One robot sample: what the closed loop reads each tick.

    t: robot clock [s]. seq: sample counter (+1 per sample). recv_time: local `time.monotonic()` when
    it arrived [s]. theta, theta_dot: (nj,) joint positions [rad] and velocities [rad/s] (robot joint
    order). quat_wxyz: (4,) base orientation, world from base. gyro: (3,) base angular velocity in the
    base frame [rad/s]. forces: (2, 4) sole pressure-sensor forces [N], left then right, in the order of the
    robot config's ``sensors`` (zeros from a robot without sole sensors). lost: samples skipped since the
    previous read (0 normally). tau: (nj,) measured joint torques [N·m] where the robot reports them (the
    ``torques`` ZMP source, `wbc.balance.contact_wrench`), else None; theta_ddot (nj,) [rad/s²] and
    accel (3,) [m/s²] (the IMU's specific force in the base frame, −g at rest) where reported, which the
    torque ZMP uses for the dynamics of the legs.
    What only a simulator knows, else None: p_world_base (3,) [m] the base position (logging and fall
    detection); sensor_points (2, 4, 3) [m] the sensors' world positions (without them the loop places the
    forces at the sensor points of the commanded configuration's kinematics); p_world_com (3,) [m] the CoG.
    """

    t: float
    seq: int
    recv_time: float
    theta: np.ndarray
    theta_dot: np.ndarray
    quat_wxyz: np.ndarray
    gyro: np.ndarray
    forces: np.ndarray
    lost: int = 0
    p_world_base: np.ndarray | None = None
    sensor_points: np.ndarray | None = None
    p_world_com: np.ndarray | None = None
    tau: np.ndarray | None = None
    theta_ddot: np.ndarray | None = None
    accel: np.ndarray | None = None

    def tilt_deg(self) -> float:
        """Angle between the base z axis and the world z axis [deg]."""
        w, x, y, z = self.quat_wxyz.tolist()
        return tilt_deg_wxyz(w, x, y, z)
