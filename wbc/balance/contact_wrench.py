"""A ZMP without sole sensors: each foot's contact wrench from the leg joints' torques and the model.

For a robot that reports joint torques (the G1's ``tau_est``) but no foot force. The joint rows of the
floating-base dynamics read

    M_j(q) a + h_j(q, v) = τ_j − d_j q̇_j − I_a,j q̈_j + Σ_feet J_foot,jᵀ W_foot,

τ the motor torques, d and I_a the joints' damping and armature (the robot config's servos), W_foot the
ground's wrench on the foot in the sole frame and J_foot the sole frame's local Jacobian. The left side is
the RNEA of the measured state: the base orientation (IMU), its angular velocity (gyro) and angular
acceleration (the gyro differentiated), its linear acceleration (the accelerometer's specific force plus
gravity), the joint angles, rates and accelerations; the base's linear velocity, which no IMU gives, is
taken as zero (it enters only through Coriolis terms of the legs). Without rates and accelerations it is
the static g_j(q). A leg's joints move only its own foot, so its 6 joints give that foot's 6-D wrench:
W = J_legᵀ⁻¹ (RNEA_leg − τ_leg + d q̇ + I_a q̈) (a damped least squares near a straight knee). The foot's CoP in its sole plane is (−m_y / f_z, m_x / f_z), and the foot's normal force
is spread over its four sensor points with weights whose centroid is that CoP, so that the loop's ZMP
(paper Eq. 1), measured polygon and support decision run unchanged on these "virtual sensors".
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wbc.config import SIDES
from wbc.errors import ConfigError
from wbc.model import RobotModel

LOCAL = pin.ReferenceFrame.LOCAL


def _pair_weights(sensors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sensor indices of the heel pair and the toe pair (each sorted by y, higher first)."""
    order = np.argsort(sensors[:, 0], kind="stable")
    heel, toe = order[:2], order[2:]
    heel = heel[np.argsort(-sensors[heel, 1], kind="stable")]
    toe = toe[np.argsort(-sensors[toe, 1], kind="stable")]
    return heel, toe


def spread_force(sensors: np.ndarray, f_z: float, cop: np.ndarray) -> np.ndarray:
    """Forces (4,) [N] at the four sensor points (4, 2|3) of a sole frame whose sum is `f_z` and whose
    centroid is the CoP (2,) [m], clipped into the sensors' quadrilateral (a heel pair and a toe pair).

    The weights are the inverse of the bilinear map of the quadrilateral whose heel and toe edges are
    each one pair: u from heel to toe, v across, the same v on both edges."""
    if f_z <= 0.0:
        return np.zeros(4)
    heel, toe = _pair_weights(sensors)
    x_heel = sensors[heel, 0].mean()
    x_toe = sensors[toe, 0].mean()
    u = float(np.clip((cop[0] - x_heel) / (x_toe - x_heel), 0.0, 1.0))
    y_hi = (1.0 - u) * sensors[heel[0], 1] + u * sensors[toe[0], 1]
    y_lo = (1.0 - u) * sensors[heel[1], 1] + u * sensors[toe[1], 1]
    v = float(np.clip((cop[1] - y_lo) / (y_hi - y_lo), 0.0, 1.0))
    f = np.empty(4)
    f[heel[0]], f[heel[1]] = (1.0 - u) * v, (1.0 - u) * (1.0 - v)
    f[toe[0]], f[toe[1]] = u * v, u * (1.0 - v)
    return f_z * f


class TorqueWrenchEstimator:
    """Foot wrenches and virtual sole-sensor forces from joint torques (see the module docstring).

    `damping`: the damped least squares' λ² [N·m]² on a leg's 6×6 system (it acts only near a
    singular leg, a straight knee).
    """

    def __init__(self, robot: RobotModel, damping: float = 1e-6) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.damping = float(damping)
        self.q = robot.q_nominal.copy()
        self.legs: dict[str, np.ndarray] = {}  # per side: indices into the joint vector (nj)
        self.leg_v: dict[str, np.ndarray] = {}  # the same as velocity indices (nv)
        for side in SIDES:
            fid = robot.sole_frame_id[side]
            joint = self.model.frames[fid].parentJoint
            support = [j for j in self.model.supports[joint] if j > 1]  # 0: universe, 1: the free joint
            v_idx = np.array([self.model.joints[j].idx_v for j in support], dtype=int)
            if v_idx.size == 0:
                raise ConfigError(f"{robot.config.name}: the {side} sole's frame is on no actuated joint")
            self.leg_v[side] = v_idx
            self.legs[side] = v_idx - 6
        self.sensors = {s: robot.config.soles[s].sensors[:, :2].copy() for s in SIDES}
        servos = [robot.config.servos[name] for name in robot.joint_names]
        self.joint_damping = np.array([s.damping for s in servos])
        self.armature = np.array([s.armature for s in servos])
        self.wrenches = np.zeros((2, 6))  # the last estimate: [left, right], (f, m) in the sole frames
        self.v = np.zeros(self.model.nv)
        self.a = np.zeros(self.model.nv)
        self._gyro_prev: np.ndarray | None = None
        self._t_prev = 0.0
        self._gravity = np.array(self.model.gravity.linear)

    def reset(self) -> None:
        self._gyro_prev = None

    def estimate(
        self,
        theta: np.ndarray,
        quat_wxyz: np.ndarray,
        tau: np.ndarray,
        *,
        theta_dot: np.ndarray | None = None,
        gyro: np.ndarray | None = None,
        theta_ddot: np.ndarray | None = None,
        accel: np.ndarray | None = None,
        t: float | None = None,
    ) -> np.ndarray:
        """Virtual sensor forces (2, 4) [N] (left, right; the config's sensor order) from the joint angles
        (nj,) [rad], the base orientation (4,) (w, x, y, z, world from base), the motor torques (nj,) [N·m]
        and, where the robot reports them, the joint rates (nj,) [rad/s], the gyro (3,) [rad/s, base frame],
        the joint accelerations (nj,) [rad/s²], the accelerometer (3,) [m/s², base frame] and the sample
        time t [s] (for the gyro's derivative)."""
        q = self.q
        q[3:6] = quat_wxyz[1:4]
        q[6] = quat_wxyz[0]
        q[7:] = theta
        model, data = self.model, self.data
        tau_j = np.array(tau, dtype=float)
        if accel is None and theta_dot is None and theta_ddot is None:
            g = pin.computeGeneralizedGravity(model, data, q)  # static: also the joint placements
        else:
            v, a = self.v, self.a
            v[3:6] = 0.0 if gyro is None else gyro
            a[:] = 0.0
            if theta_dot is not None:
                v[6:] = theta_dot
                tau_j -= self.joint_damping * theta_dot
            if theta_ddot is not None:
                a[6:] = theta_ddot
                tau_j -= self.armature * theta_ddot
            if accel is not None:  # specific force + gravity in the base frame (linear velocity taken 0)
                R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
                a[:3] = accel + R.T @ self._gravity
            if gyro is not None and t is not None:
                if self._gyro_prev is not None and t > self._t_prev:
                    a[3:6] = (gyro - self._gyro_prev) / (t - self._t_prev)
                self._gyro_prev, self._t_prev = np.array(gyro, dtype=float), float(t)
            g = pin.rnea(model, data, q, v, a)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        forces = np.zeros((2, 4))
        for k, side in enumerate(SIDES):
            v_idx = self.leg_v[side]
            J = pin.getFrameJacobian(model, data, self.robot.sole_frame_id[side], LOCAL)[:, v_idx]  # (6, n)
            rhs = g[v_idx] - tau_j[self.legs[side]]  # = Jᵀ W
            A = J @ J.T + self.damping * np.eye(6)
            W = np.linalg.solve(A, J @ rhs)  # least squares of Jᵀ W = rhs
            self.wrenches[k] = W
            f_z = float(W[2])
            if f_z <= 1e-6:
                continue
            cop = np.array([-W[4] / f_z, W[3] / f_z])
            forces[k] = spread_force(self.sensors[side], f_z, cop)
        return forces


class StaticTorques:
    """Joint torques that hold a configuration on both feet against gravity (a soft motor law's feed-forward).

    The ground wrenches W = (W_left, W_right) (sole frames) closest to an even split of the weight at the
    sole centres that satisfy the base rows of the static dynamics, g_base(q) = Σ J_foot,baseᵀ W_foot
    (a minimum-norm correction); then τ = g_joints(q) − Σ J_foot,jointsᵀ W_foot.
    """

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.q = robot.q_nominal.copy()
        weight = robot.mass * float(np.linalg.norm(self.model.gravity.linear))
        self.W0 = np.zeros(12)
        self.W0[2] = self.W0[8] = 0.5 * weight

    def __call__(self, theta: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
        """τ (nj,) [N·m] for joint angles (nj,) [rad] and the base orientation (w, x, y, z)."""
        q = self.q
        q[3:6] = quat_wxyz[1:4]
        q[6] = quat_wxyz[0]
        q[7:] = theta
        model, data = self.model, self.data
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = np.vstack(
            [pin.getFrameJacobian(model, data, self.robot.sole_frame_id[s], LOCAL) for s in SIDES]
        )  # (12, nv)
        A = J[:, :6].T  # (6, 12): the wrenches' generalized force on the base
        W = self.W0 + A.T @ np.linalg.solve(A @ A.T, g[:6] - A @ self.W0)
        return g[6:] - J[:, 6:].T @ W
