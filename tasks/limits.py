"""Constraints: joint position limits (as rate bounds over dt), joint velocity limits, CoG in support polygon,
the upper body's static joint torques within the effort limits."""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pinocchio as pin

from tasks.base import Bounds, Inequality
from wbc.jit import AVAILABLE, njit
from wbc.model import RobotModel
from wbc.state import KinematicState


class PolygonEdges(Protocol):
    """A convex polygon as its inward edge normals (K, 2) and offsets (K,) [m] (`wbc.balance.SupportPolygon`)."""

    @property
    def normals(self) -> np.ndarray: ...

    @property
    def offsets(self) -> np.ndarray: ...


class JointPositionLimits(Bounds):
    """(q_lower − θ)/dt ≤ θ̇ ≤ (q_upper − θ)/dt, so that θ + θ̇·dt stays within the URDF limits [rad/s]."""

    name = "joint_position_limits"

    def __init__(self, robot: RobotModel, dt: float):
        self.q_lower, self.q_upper, self.dt = robot.q_lower, robot.q_upper, dt
        self._lower_rate, self._upper_rate = self.q_lower / dt, self.q_upper / dt

    def joint_rate_bounds(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        theta_rate = state.q[7:] / self.dt
        lb = self._lower_rate - theta_rate
        ub = self._upper_rate - theta_rate
        # A joint already outside a limit (e.g. after a disturbance) may return but not go further.
        np.minimum(lb, 0.0, out=lb)
        np.maximum(ub, 0.0, out=ub)
        return lb, ub


def combined_rate_bounds(bounds: list[Bounds], state: KinematicState) -> tuple[np.ndarray, np.ndarray] | None:
    """The joint-rate bounds of `bounds` intersected, in one compiled pass when they are the controllers' pair
    [JointPositionLimits, JointVelocityLimits] (the same numbers as each `joint_rate_bounds` then
    np.maximum/np.minimum); None for any other list (the caller intersects them)."""
    args = rate_bounds_args(bounds)
    if args is None:
        return None
    n = len(args[0])
    lb, ub = np.empty(n), np.empty(n)
    _rate_bounds(state.q, *args, lb, ub)
    return lb, ub


def rate_bounds_args(bounds: list[Bounds]) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None:
    """`_rate_bounds`' constant arguments (q_lower/dt, q_upper/dt [rad/s], dt [s], v_max [rad/s]) when `bounds`
    is the controllers' pair [JointPositionLimits, JointVelocityLimits] and numba is there, else None."""
    if (
        len(bounds) != 2
        or type(bounds[0]) is not JointPositionLimits
        or type(bounds[1]) is not JointVelocityLimits
        or not AVAILABLE
    ):
        return None
    pos, vel = bounds[0], bounds[1]
    return pos._lower_rate, pos._upper_rate, pos.dt, vel.v_max


class JointVelocityLimits(Bounds):
    """|θ̇| ≤ scale · v_max (URDF velocity limits) [rad/s]."""

    name = "joint_velocity_limits"

    def __init__(self, robot: RobotModel, scale: float = 1.0):
        self.v_max = scale * robot.v_max
        self._v_min = -self.v_max

    def joint_rate_bounds(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        return self._v_min, self.v_max


class CoGInPolygon(Inequality):
    """The CoG ground projection after one step stays `margin` [m] inside the support polygon:
    n_k · (c_xy + J_com,xy v dt − a_k) ≥ margin for every edge k (inward normal n_k, vertex a_k)."""

    name = "cog_in_polygon"

    def __init__(self, polygon: PolygonEdges, dt: float, margin: float = 0.01):
        self.dt, self.margin = dt, margin
        self.set_polygon(polygon)

    def set_polygon(self, polygon: PolygonEdges) -> None:
        self.normals, self.offsets = polygon.normals, polygon.offsets

    def rows(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        c = state.p_world_com[:2]
        G = -self.dt * self.normals @ state.J_com[:2]
        h = self.normals @ c - self.offsets - self.margin
        return G, h


class GravityTorqueLimits(Inequality):
    """|τ_g,j(q ⊕ v dt)| ≤ ratio · τ_max,j for every joint that carries no foot (its subtree holds no sole):
    its static torque is the weight of what it carries, whatever the feet push, so a posture above the
    effort limit sags on the robot and cannot be held when the controller lets go. Linearized,
    ±(τ_g + ∂τ_g/∂q v dt) ≤ ratio · τ_max [N·m]; rows only for the joints above `watch` of the bound
    (none while the upper body is far from its limits: the QP keeps its fast path). A joint already above
    the bound may not go further and returns at `recovery_gain` [1/s]."""

    name = "gravity_torque_limits"

    def __init__(
        self, robot: RobotModel, dt: float, ratio: float = 0.7, watch: float = 0.8, recovery_gain: float = 5.0
    ):
        model = robot.model
        carries_a_foot = set()
        for fid in robot.sole_frame_id.values():
            j = model.frames[fid].parentJoint
            while j > 0:
                carries_a_foot.add(j)
                j = model.parents[j]
        cols = [
            model.joints[j].idx_v
            for j in range(2, model.njoints)  # (1: the floating base)
            if j not in carries_a_foot and model.joints[j].nv == 1
        ]
        self.model, self.data = model, model.createData()
        self.cols = np.array(sorted(cols), dtype=int)  # indices into v
        tau_max = model.effortLimit[self.cols]
        self.cols = self.cols[np.isfinite(tau_max) & (tau_max > 0)]
        self.bound = ratio * model.effortLimit[self.cols]  # [N·m]
        self.watch, self.dt, self.recovery_gain = watch, dt, recovery_gain
        self._none = (np.zeros((0, model.nv)), np.zeros(0))

    def torques(self, q: np.ndarray) -> np.ndarray:
        """τ_g of the watched joints at q [N·m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q)[self.cols]

    def rows(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        tau = self.torques(state.q)
        near = np.abs(tau) > self.watch * self.bound
        if not near.any():
            return self._none
        D = pin.computeGeneralizedGravityDerivatives(self.model, self.data, state.q)[self.cols[near]]
        tau, bound = tau[near], self.bound[near]
        # slack to the bound on each side; a joint beyond it returns at recovery_gain (h < 0 within reach)
        up = np.maximum(bound - tau, -self.recovery_gain * self.dt * (tau - bound))
        down = np.maximum(bound + tau, -self.recovery_gain * self.dt * (-tau - bound))
        G = np.vstack([D * self.dt, -D * self.dt])
        return G, np.concatenate([up, down])


@njit
def _rate_bounds(q, lower_rate, upper_rate, dt, v_max, lb, ub):
    """The position limits as rates, (q_lower − θ)/dt ≤ θ̇ ≤ (q_upper − θ)/dt relaxed to 0 for a
    joint outside its range, intersected with |θ̇| ≤ v_max, in one pass over the joints; lb, ub (nj) written.
    The same operations as the numpy path (the same numbers, NaN kept)."""
    for j in range(lb.shape[0]):
        rate = q[7 + j] / dt
        lo = lower_rate[j] - rate
        hi = upper_rate[j] - rate
        if lo > 0.0:
            lo = 0.0
        if hi < 0.0:
            hi = 0.0
        vm = v_max[j]
        if -vm > lo:
            lo = -vm
        if vm < hi:
            hi = vm
        lb[j] = lo
        ub[j] = hi
