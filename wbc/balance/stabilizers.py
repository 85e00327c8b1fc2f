"""Stabilizers of the measured robot around the kinematic controller: servo-deflection compensation, DCM
tracking with CoM admittance, foot damping. Each is given what a robot measures (encoders, IMU orientation,
sole pressure sensors) and the controller's balance reference, and returns targets the loop passes on."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wbc.balance.polygon import SupportPolygon
from wbc.balance.reference import BalanceReference
from wbc.config import SIDES
from wbc.jit import AVAILABLE, njit
from wbc.model import RobotModel
from wbc.state import KinematicState

_WARM: set[str] = set()  # the kernels loaded in this process

DCM_WHEN = ("auto", "stepping", "always")


@dataclass
class StabilizerConfig:
    """The stabilizers of a run with planned steps (measured values: CHANGELOG, `benchmarks/walking.py`).

    `zmp_admittance` A [1/s] (0: no `CoGStabilizer`), `dcm_gain` k_ξ [1/s], the offset's bound [m], its decay
    [1/s] once disengaged, the measured ZMP's filter [s], and when it is engaged: "stepping" (a weight shift,
    a single support, the recentring), "always", or "auto" (default: "always" under every controller with
    balance; it meant "stepping" under the analytic ones until their admittance was scaled down,
    `analytic_admittance_scale`). Engaged on both feet too, it keeps the soles flat on upper-body motion:
    `python benchmarks/stepping.py` (whole clips, qp) on `cmu-13_26.bvh` took the share of ticks with the
    measured ZMP < 5 mm from the polygon's edge from 18.9 to 0.5 % (G1) and TALOS from a fall at 2.6 s to
    none (6.0 %); `Boxing_Toes.bvh` 14.3 → 1.1 % (G1), a fall at 7.8 s → none (0.8 %, TALOS); the MSR bend
    `a13` from a fall at 2.7 s to none on the G1. Under the analytic controller at the QP's admittance it made
    two G1 runs that stood fall (cmu-13_26 at 7.2 s, Boxing_Toes at 30.2 s); at 0.4 of it, both stabilizers on
    both feet too (analytic, whole clips, "stepping" → "auto"): G1 edge share cmu-13_26 13.8 → 2.4 %, Boxing_Toes
    5.5 → 0.8 %, a13 20.3 → 9.2 %; TALOS cmu-13_26 a fall at 3.2 s → 12.8 s, Boxing_Toes a fall at 7.6 s → none
    (2.2 %), a13 a fall at 3.1 s → none (15.1 %), a01 56.6 → 4.8 % (CHANGELOG). `ankle_damping` [rad/(s·m)] (0: no `AnkleDamping`) and
    its dead band (a fraction of the sole's half length/width); `ankle_when` as `dcm_when` (default "auto":
    on both feet too; whole clips, qp, share of edge ticks "stepping" → "auto": G1
    cmu-13_26 0.49 → 0.20 %, Boxing_Toes 1.06 → 0.68 %, a13 13.3 → 10.5 %, 131_01 6.4 → 4.2 %, a14 2.2 → 2.3 %;
    TALOS 6.0 → 5.0 %, 0.83 → 0.09 %, 6.5 → 3.8 %, 2.2 → 2.2 %, 1.5 → 1.4 %; CHANGELOG). `deflection_roles`: the joint roles
    (`wbc.config.ROLES`) whose servo load deflection is compensated while stepping (empty: none).
    """

    zmp_admittance: float = 5.0
    # A's factor under the analytic controllers. It was 0.4 while the analytic path did not damp the upper
    # body's angular momentum (then at A = 5 the G1 rocked toe to heel at ~5 Hz after its landings and fell on
    # 131_01 and a14); with that damping (`AnalyticConfig.w_angular_momentum`) the QP's A keeps more soles flat:
    # whole clips, analytic, edge share at 0.4 → 1: G1 131_01 4.64 → 1.80 %, TALOS cmu-13_26 3.59 → 3.23 % (CHANGELOG)
    analytic_admittance_scale: float = 1.0
    dcm_gain: float = 2.0
    dcm_max_offset: float = 0.05
    dcm_leak: float = 0.5
    dcm_zmp_cutoff: float = 0.01
    dcm_when: str = "auto"
    ankle_damping: float = 5.0
    # [rad/(s·m)] the foot damping on both feet with no step under way (upper-body motion); in a step
    # `ankle_damping`. Whole clips, qp, edge share at 5 → 11: G1 131_01 1.05 → 0.69 %, TALOS cmu-13_26 2.25 →
    # 1.46 %; at 11 in a step too, the 131_01 walk played 2-4x slower fell (G1 x4, TALOS x2 and x3). Under the
    # analytic controllers (5 before their angular-momentum damping): TALOS cmu-13_26 3.23 → 2.41 %, G1 131_01
    # 1.80 → 1.20 % (CHANGELOG)
    ankle_damping_both_feet: float = 11.0
    ankle_deadband: float = 0.5
    ankle_when: str = "auto"
    deflection_roles: tuple[str, ...] = ("hip_abduction",)
    # [s] in double support, the held soles follow the measured ones when both slide or turn on the floor together
    # (`wbc.balance.SoleFollower`; 0: never, the holds stay where the soles were put), while each carries at
    # least `sole_follow_share` of the weight and is tilted at most `sole_follow_tilt_deg`, beyond the dead
    # bands [m, deg]. TALOS qp, two laps of cmu-13_26 (`benchmarks/stepping.py --laps 2 --perturb 11`): 9 falls
    # in 12 runs → none; the whole clips' table unchanged in falls, 41 of its 60 rows identical (CHANGELOG)
    sole_follow_tau: float = 1.5
    sole_follow_share: float = 0.2
    sole_follow_tilt_deg: float = 1.0
    sole_follow_deadband: float = 0.01
    sole_follow_deadband_deg: float = 1.0

    def __post_init__(self) -> None:
        from wbc.config import ROLES
        from wbc.errors import ConfigError

        for name in ("dcm_when", "ankle_when"):
            if getattr(self, name) not in DCM_WHEN:
                raise ConfigError(f"{name} must be one of {', '.join(DCM_WHEN)}; got {getattr(self, name)!r}")
        if not (self.analytic_admittance_scale >= 0.0 and math.isfinite(self.analytic_admittance_scale)):
            raise ConfigError(
                f"analytic_admittance_scale must be a finite number >= 0; got {self.analytic_admittance_scale!r}"
            )
        for name in ("ankle_damping", "ankle_damping_both_feet"):
            if not (getattr(self, name) >= 0.0 and math.isfinite(getattr(self, name))):
                raise ConfigError(
                    f"{name} must be a finite number >= 0 [rad/(s·m)]; got {getattr(self, name)!r}"
                )
        for name in ("sole_follow_tau", "sole_follow_deadband", "sole_follow_deadband_deg"):
            if not (getattr(self, name) >= 0.0 and math.isfinite(getattr(self, name))):
                raise ConfigError(f"{name} must be a finite number >= 0; got {getattr(self, name)!r}")
        if not 0.0 <= self.sole_follow_share <= 1.0:
            raise ConfigError(
                f"sole_follow_share must be a share of the weight in [0, 1]; got {self.sole_follow_share!r}"
            )
        if not 0.0 < self.sole_follow_tilt_deg < 90.0:
            raise ConfigError(
                f"sole_follow_tilt_deg must be in (0, 90) [deg]; got {self.sole_follow_tilt_deg!r}"
            )
        unknown = [r for r in self.deflection_roles if r not in ROLES]
        if unknown:
            raise ConfigError(f"unknown deflection_roles {unknown}; valid: {', '.join(ROLES)}")

    def dcm_always(self, controller: str) -> bool:
        """Whether the CoG stabilizer is engaged on both feet too, under `controller` (an `ImitationConfig
        .controller`; "auto" and "always" engage it under every one)."""
        return _always(self.dcm_when)

    def admittance(self, controller: str) -> float:
        """A [1/s] under `controller` (`zmp_admittance`, times `analytic_admittance_scale` under the analytic
        controllers)."""
        return self.zmp_admittance * (1.0 if controller in _QP else self.analytic_admittance_scale)

    def ankle_gain(self, stepping: bool) -> float:
        """The foot damping's gain [rad/(s·m)] in a step (`ankle_damping`) or not (`ankle_damping_both_feet`),
        under every controller with balance."""
        return self.ankle_damping if stepping else self.ankle_damping_both_feet

    def ankle_always(self, controller: str) -> bool:
        """Whether the foot damping is engaged on both feet too (`ankle_when`, as `dcm_when`)."""
        return _always(self.ankle_when)


_QP = ("qp", "qp-strict")


def _always(when: str) -> bool:
    return when in ("always", "auto")


def _sole_axis_signs(robot: RobotModel, side: str, idx: np.ndarray) -> tuple[float, float]:
    """Signs of the (pitch, roll) joints' rotation about the sole's y and x axes at the nominal pose."""
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, robot.q_nominal)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, robot.sole_frame_id[side], pin.LOCAL)
    pitch, roll = (float(J[4, 6 + int(idx[0])]), float(J[3, 6 + int(idx[1])]))
    return (1.0 if pitch >= 0.0 else -1.0, 1.0 if roll >= 0.0 else -1.0)


class ServoDeflection:
    """Static load deflection of the position servos, added to their targets.

    A servo of stiffness kp holds its joint at θ = θ_target − τ/kp under the load torque τ. With the robot
    static, τ = g(q) − Σ_f J_fᵀ w_f over the soles: g the generalized gravity at the measured q, w_f a sole's
    wrench (world axes, about the sole frame) from its pressure sensors (their normal forces, as in Eq. 1).
    Commanding θ_cmd + τ/kp makes the joint reach θ_cmd. Only on the joints of `roles` of both legs
    (`wbc.config.ROLES`, named per robot in its TOML; each offset bounded by
    `max_offset` [rad]): compensating the ankles too made the feet rigid and they rolled onto their edges
    (measured), and in double support the normal forces do not determine the legs' pitch torques.
    """

    def __init__(self, robot: RobotModel, roles: tuple[str, ...], max_offset: float = 0.15):
        self.robot = robot
        joints = tuple(robot.config.role(side, r) for side in SIDES for r in roles)
        self.data = robot.model.createData()  # its own: the controller's data is left alone
        kp = np.array([robot.config.servos[n].kp for n in robot.joint_names])
        self.gain = np.zeros(robot.nj)  # [rad/(N·m)]
        idx = robot.indices(joints)
        self.gain[idx] = 1.0 / kp[idx]
        self.max_offset = max_offset
        self.frames = [robot.sole_frame_id[s] for s in SIDES]

    def offsets(self, q: np.ndarray, feet) -> np.ndarray:
        """Target offsets (nj,) [rad] at the measured q (nq,) and sole readings `feet` ([left, right])."""
        model, data = self.robot.model, self.data
        tau = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        w = np.zeros(6)
        for fid, foot in zip(self.frames, feet, strict=True):
            f = foot.forces
            total = float(f.sum())
            if total <= 0.0:
                continue
            r = foot.points[:, :2] - data.oMf[fid].translation[:2]
            w[2] = total
            w[3] = float(r[:, 1] @ f)  # moment of the normal forces about the sole origin: r × (0, 0, F)
            w[4] = -float(r[:, 0] @ f)
            tau -= pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED).T @ w
        return np.clip(tau[6:] * self.gain, -self.max_offset, self.max_offset)


def sole_cop(f: list[float], points: list[list[float]], load: float) -> tuple[float, float, float]:
    """A sole's CoP (Eq. 1) in its frame [m] from its 4 sensors' normal forces f [N] (sum `load`) at `points`
    (sensor positions in the sole frame). On Python floats: a tick's few numbers, where numpy's per-call cost
    dominates."""
    x = (f[0] * points[0][0] + f[1] * points[1][0] + f[2] * points[2][0] + f[3] * points[3][0]) / load
    y = (f[0] * points[0][1] + f[1] * points[1][1] + f[2] * points[2][1] + f[3] * points[3][1]) / load
    z = (f[0] * points[0][2] + f[1] * points[1][2] + f[2] * points[2][2] + f[3] * points[3][2]) / load
    return x, y, z


class CoGStabilizer:
    """DCM tracking with CoM admittance, from what a robot measures: a correction o of the CoG task's target.

    The kinematic controller integrates its joint rates into servo targets (q_cmd), so its CoG is the commanded
    robot's; under load the real one is elsewhere (servo sag, soles rolling onto an edge: 2-5 cm in a weight
    shift or on one foot on the G1, measured), and a fast CoG motion of the real robot goes unseen.

    Measured CoG: forward kinematics at the measured joint angles (encoders) and base orientation (IMU) gives
    the CoG relative to each sole, c − p_f (world axes; no base position needed); the commanded model gives the
    same vector, and their difference, weighted by the soles' loads (the pressure sensors' normal forces), is
    the model error e. The measured CoG in the controller's frame is c_m = c_cmd + e (anchored at the soles: a
    sole on the floor is where the commanded model holds it), ċ_m its low-passed derivative and
    ξ_m = c_m + ċ_m/ω the measured capture point (Eqs. 3-5, ω² = g/z_CoG). Measured ZMP: each sole's CoP from
    its 4 sensors in the sole frame (Eq. 1), placed on the commanded sole, weighted by the loads.

    Law (as on position-controlled HRP-4: Englsberger's DCM tracking, Caron's CoM admittance): the desired ZMP
    is z_d = z_ref + (1 + k_ξ/ω)(ξ_m − ξ_ref), with the balance reference's commanded ZMP z_ref and capture
    point ξ_ref = p_ref + v_ref/ω (its pendulum, Eqs. 3-4: z_ref = ξ_ref − ξ̇_ref/ω), clamped into the support
    polygon; the CoG target moves by ȯ = A (z_m − z_d) − leak·o (|o| ≤ `max_offset`): a measured ZMP ahead
    of the desired one means the real CoG accelerates backwards more than planned, and a forward acceleration
    of the commanded CoG moves the ZMP back. At rest this is integral action on the CoG error,
    ȯ ≈ −(A k_ξ/ω)(c_m − p_ref).

    `compiled` (with numba): `update` in one compiled call after pinocchio's CoG and sole placements at the
    measured q; the Python path is the reference it is tested against (`tests/test_balance.py`).
    """

    compiled = False

    def __init__(
        self,
        robot: RobotModel,
        gain: float,
        admittance: float,
        max_offset: float = 0.05,
        leak: float = 0.5,
        velocity_cutoff: float = 0.02,
        zmp_cutoff: float = 0.01,
        g: float = 9.81,
        compiled: bool = True,
    ):
        self.robot = robot
        self.data = robot.model.createData()  # its own: the controller's data holds the commanded robot
        self.frames = [robot.sole_frame_id[s] for s in SIDES]
        self._soles = [(self.data.oMf[f].rotation, self.data.oMf[f].translation) for f in self.frames]
        self._points = [np.asarray(robot.config.soles[s].sensors, dtype=float).tolist() for s in SIDES]
        self.gain, self.admittance, self.max_offset, self.leak = gain, admittance, max_offset, leak
        self.tau, self.tau_z, self.g = velocity_cutoff, zmp_cutoff, g
        self.offset = np.zeros(3)
        self.rate = np.zeros(3)
        self.error = np.zeros(3)  # e = c_m − c_cmd [m]
        self.c_m: np.ndarray | None = None
        self.v_m = np.zeros(3)
        self.xi_m = np.zeros(2)
        self.z_m: np.ndarray | None = None
        self.z_d = np.zeros(2)
        self.running = False  # engaged, or its offset still decaying
        self.compiled = compiled and AVAILABLE
        if self.compiled:
            # the kernel's state: c_m (3), v_m (3), xi_m (2), z_m (2), z_d (2), offset (3), rate (3), error (3);
            # flags: c_m known, z_m known, running
            self._buf = np.zeros(21)
            cuts = (0, 3, 6, 8, 10, 12, 15, 18, 21)
            self._outputs = tuple(self._buf[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True))
            self._flags = np.zeros(3, dtype=np.int64)
            self._sensor_points = np.array(self._points)  # (2, 4, 3) in the sole frames
            self._limits = np.array(
                (self.gain, self.admittance, self.max_offset, self.leak, self.tau, self.tau_z, self.g)
            )
            self._views: tuple | None = None
            # no polygon: arrays laid out as a polygon's (column views of one (K, 3) array), so that the
            # kernel has one compiled signature; the kernel does not read them
            rows = np.zeros((2, 3))
            self._no_rows = (rows[:, :2], rows[:, 2], np.zeros(2))
            self._warm_up()

    def measure(
        self, q_meas: np.ndarray, state: KinematicState, feet
    ) -> tuple[np.ndarray, tuple[float, float] | None]:
        """(c_m (3,), z_m (x, y) or None in flight), in the commanded model's frame, from the measured q (nq,)
        (its base position unused), the commanded kinematic state and the soles' readings ([left, right]).
        (On Python floats: 2- and 3-vectors, where numpy's per-call cost dominates.)"""
        model, data = self.robot.model, self.data
        cx, cy, cz = pin.centerOfMass(model, data, q_meas, False).tolist()
        forces = (feet[0].forces.tolist(), feet[1].forces.tolist())
        loads = (sum(forces[0]), sum(forces[1]))
        total = loads[0] + loads[1]
        c_cmd = state.p_world_com
        if total <= 1e-6:
            return c_cmd + self.error, None
        qx, qy, qz = c_cmd.tolist()
        ex = ey = ez = zx = zy = 0.0
        for fid, load, f, pts in zip(self.frames, loads, forces, self._points, strict=True):
            if load <= 0.0:
                continue
            w = load / total
            mx, my, mz = pin.updateFramePlacement(model, data, fid).translation.tolist()
            T = state.oMf[fid]
            tx, ty, tz = T.translation.tolist()
            ex += w * ((cx - mx) - (qx - tx))
            ey += w * ((cy - my) - (qy - ty))
            ez += w * ((cz - mz) - (qz - tz))
            px, py, pz = sole_cop(f, pts, load)  # placed on the commanded sole
            r0, r1, _ = T.rotation.tolist()
            zx += w * (tx + r0[0] * px + r0[1] * py + r0[2] * pz)
            zy += w * (ty + r1[0] * px + r1[1] * py + r1[2] * pz)
        for fid, load in zip(self.frames, loads, strict=True):  # (both placed: `measured_soles`)
            if load <= 0.0:
                pin.updateFramePlacement(model, data, fid)
        self.error = np.array((ex, ey, ez))
        return np.array((qx + ex, qy + ey, qz + ez)), (zx, zy)

    def measured_soles(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The soles' placements (R (3, 3), p (3,) [m]) at the measured configuration of the last `update`
        (or `measure` with the soles loaded), [left, right]: views into this stabilizer's pinocchio data."""
        return self._soles

    def update(
        self,
        q_meas: np.ndarray,
        state: KinematicState,
        feet,
        balance: BalanceReference,
        polygon: SupportPolygon | None,
        dt: float,
        engaged: bool = True,
    ):
        """The offset (3,) [m] and its rate (3,) [m/s] for this tick, from the measured q (nq,), the commanded
        kinematic state, the soles' readings, the controller's balance reference (its pendulum and commanded
        ZMP) and the support polygon the commanded ZMP is clamped into."""
        if self.compiled:
            return self._update_compiled(q_meas, state, feet, balance, polygon, dt, engaged)
        c_m, z_m = self.measure(q_meas, state, feet)
        cx, cy, cz = c_m.tolist()
        if self.c_m is None:
            vx = vy = vz = 0.0
        else:
            a = min(dt / self.tau, 1.0)
            px, py, pz = self.c_m.tolist()
            vx, vy, vz = self.v_m.tolist()
            vx += ((cx - px) / dt - vx) * a
            vy += ((cy - py) / dt - vy) * a
            vz += ((cz - pz) / dt - vz) * a
        self.v_m = np.array((vx, vy, vz))
        self.c_m = c_m
        if z_m is not None:
            if self.z_m is None:
                self.z_m = np.array(z_m)
            else:
                a = min(dt / self.tau_z, 1.0)
                zx, zy = self.z_m.tolist()
                self.z_m = np.array((zx + (z_m[0] - zx) * a, zy + (z_m[1] - zy) * a))
        omega = math.sqrt(self.g / max(cz, 1e-3))
        xx, xy = cx + vx / omega, cy + vy / omega
        self.xi_m = np.array((xx, xy))
        ox, oy, oz = self.offset.tolist()
        rx, ry = -self.leak * ox, -self.leak * oy
        if engaged and balance.initialized and self.z_m is not None:
            bx, by, _ = balance.p.tolist()
            bvx, bvy, _ = balance.v.tolist()
            k = 1.0 + self.gain / omega
            zc = balance.z_cmd
            z_d = np.array(
                (float(zc[0]) + k * (xx - bx - bvx / omega), float(zc[1]) + k * (xy - by - bvy / omega))
            )
            self.z_d = polygon.clamp(z_d) if polygon is not None else z_d
            zmx, zmy = self.z_m.tolist()
            zdx, zdy = self.z_d.tolist()
            rx += self.admittance * (zmx - zdx)
            ry += self.admittance * (zmy - zdy)
        nx, ny = ox + rx * dt, oy + ry * dt
        n = math.hypot(nx, ny)
        if n > self.max_offset:
            nx, ny = nx * self.max_offset / n, ny * self.max_offset / n
        self.rate = np.array(((nx - ox) / dt, (ny - oy) / dt, 0.0))
        self.offset = np.array((nx, ny, oz))
        if not engaged and n < 1e-4:  # decayed: idle until engaged again, the estimate restarted then
            self.offset = np.zeros(3)
            self.rate = np.zeros(3)
            self.c_m = self.z_m = None
            self.running = False
        else:
            self.running = True
        return self.offset, self.rate

    def _warm_up(self) -> None:
        """Load `_stabilizer_tick` from numba's cache (~0.15 s; compiled on a machine's first run) for the
        argument types `update` passes, on scratch arrays, so that no control tick pays for it."""
        if "stabilizer" in _WARM:
            return
        model, data = self.robot.model, self.data  # (`update` recomputes all it reads from data)
        q = self.robot.q_nominal
        pin.centerOfMass(model, data, q, False)
        pin.framesForwardKinematics(model, data, q)
        (RL, pL), (RR, pR) = ((data.oMf[f].rotation, data.oMf[f].translation) for f in self.frames)
        z3, z4 = np.zeros(3), np.zeros(4)
        normals, offsets, centre = self._no_rows
        _stabilizer_tick(
            data.com[0], pL, pR, z3, RL, pL, RR, pR, z4, z4, self._sensor_points, self._limits, 0.002, True,
            True, z3, z3, np.zeros(2), normals, offsets, centre, False, np.zeros(21), np.zeros(3, dtype=np.int64),
        )  # fmt: skip
        _WARM.add("stabilizer")

    def _update_compiled(self, q_meas, state, feet, balance, polygon, dt, engaged):
        """`update` as one compiled call (`_stabilizer_tick`): the same arithmetic in the same order."""
        model, data = self.robot.model, self.data
        pin.centerOfMass(model, data, q_meas, False)
        for fid in self.frames:
            pin.updateFramePlacement(model, data, fid)
        views = self._views
        if views is None or views[0] is not state:
            # views into pinocchio's data, current after each call above (measured) and each state.update
            # (commanded): no pinocchio object per tick
            mL, mR = (data.oMf[f].translation for f in self.frames)
            (RL, pL), (RR, pR) = (state.frame_views(f) for f in self.frames)
            views = self._views = (state, data.com[0], mL, mR, RL, pL, RR, pR)
        _, c_meas, mL, mR, RL, pL, RR, pR = views
        if polygon is None:
            normals, offsets, centre = self._no_rows
            has_polygon = False
        else:
            normals, offsets, centre = polygon.normals, polygon.offsets, polygon.centre
            has_polygon = True
        buf, flags = self._buf, self._flags
        _stabilizer_tick(
            c_meas, mL, mR, state.p_world_com, RL, pL, RR, pR, feet[0].forces, feet[1].forces,
            self._sensor_points, self._limits, dt, engaged, balance.initialized, balance.p, balance.v,
            balance.z_cmd, normals, offsets, centre, has_polygon, buf, flags,
        )  # fmt: skip
        # (views of the kernel's state, current until the next update: a caller that keeps one copies it)
        c_m, self.v_m, self.xi_m, z_m, self.z_d, self.offset, self.rate, self.error = self._outputs
        self.c_m = c_m if flags[0] else None
        self.z_m = z_m if flags[1] else None
        self.running = bool(flags[2])
        return self.offset, self.rate


@njit
def _clamp_xy(x0, x1, normals, offsets, centre):
    """`SupportPolygon.clamp_xy` with margin 0 on the polygon's arrays."""
    inside = True
    for k in range(normals.shape[0]):
        if not normals[k, 0] * x0 + normals[k, 1] * x1 - offsets[k] - 0.0 >= 0.0:
            inside = False
            break
    if inside:
        return x0, x1
    c0, c1 = centre[0], centre[1]
    d0, d1 = x0 - c0, x1 - c1
    reach = 1.0
    for k in range(normals.shape[0]):
        slack = normals[k, 0] * c0 + normals[k, 1] * c1 - offsets[k] - 0.0
        if slack <= 0.0:
            return c0, c1
        rate = normals[k, 0] * d0 + normals[k, 1] * d1
        if rate < 0.0:
            reach = min(reach, slack / -rate)
    return c0 + reach * d0, c1 + reach * d1


@njit
def _sole_cop(f, pts):
    """`sole_cop` of one sole: f (4,) [N], pts (4, 3) [m] -> (x, y, z) [m]."""
    load = 0.0 + f[0] + f[1] + f[2] + f[3]
    x = (f[0] * pts[0, 0] + f[1] * pts[1, 0] + f[2] * pts[2, 0] + f[3] * pts[3, 0]) / load
    y = (f[0] * pts[0, 1] + f[1] * pts[1, 1] + f[2] * pts[2, 1] + f[3] * pts[3, 1]) / load
    z = (f[0] * pts[0, 2] + f[1] * pts[1, 2] + f[2] * pts[2, 2] + f[3] * pts[3, 2]) / load
    return x, y, z


@njit
def _stabilizer_tick(
    c_meas, mL, mR, c_cmd, RL, pL, RR, pR, fL, fR, pts, limits, dt, engaged, initialized, bp, bv, zc,
    normals, offsets, centre, has_polygon, buf, flags,
):  # fmt: skip
    """`CoGStabilizer.measure` then `update` on arrays; the state in `buf` and `flags` (see `__init__`)."""
    gain, admittance, max_offset, leak, tau, tau_z, g = (
        limits[0], limits[1], limits[2], limits[3], limits[4], limits[5], limits[6],
    )  # fmt: skip
    # measure: c_m and z_m in the commanded model's frame
    cx, cy, cz = c_meas[0], c_meas[1], c_meas[2]
    loadL = 0.0 + fL[0] + fL[1] + fL[2] + fL[3]
    loadR = 0.0 + fR[0] + fR[1] + fR[2] + fR[3]
    total = loadL + loadR
    qx, qy, qz = c_cmd[0], c_cmd[1], c_cmd[2]
    has_z = total > 1e-6
    zmx = zmy = 0.0
    if has_z:
        ex = ey = ez = zx = zy = 0.0
        for k in range(2):
            load = loadL if k == 0 else loadR
            if load <= 0.0:
                continue
            w = load / total
            m = mL if k == 0 else mR
            R = RL if k == 0 else RR
            t = pL if k == 0 else pR
            tx, ty, tz = t[0], t[1], t[2]
            ex += w * ((cx - m[0]) - (qx - tx))
            ey += w * ((cy - m[1]) - (qy - ty))
            ez += w * ((cz - m[2]) - (qz - tz))
            px, py, pz = _sole_cop(fL if k == 0 else fR, pts[k])
            zx += w * (tx + R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz)
            zy += w * (ty + R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz)
        buf[18], buf[19], buf[20] = ex, ey, ez
        zmx, zmy = zx, zy
    cx, cy, cz = qx + buf[18], qy + buf[19], qz + buf[20]
    # update
    if flags[0] == 0:
        vx = vy = vz = 0.0
    else:
        a = min(dt / tau, 1.0)
        vx, vy, vz = buf[3], buf[4], buf[5]
        vx += ((cx - buf[0]) / dt - vx) * a
        vy += ((cy - buf[1]) / dt - vy) * a
        vz += ((cz - buf[2]) / dt - vz) * a
    buf[3], buf[4], buf[5] = vx, vy, vz
    buf[0], buf[1], buf[2] = cx, cy, cz
    flags[0] = 1
    if has_z:
        if flags[1] == 0:
            buf[8], buf[9] = zmx, zmy
            flags[1] = 1
        else:
            a = min(dt / tau_z, 1.0)
            zx, zy = buf[8], buf[9]
            buf[8], buf[9] = zx + (zmx - zx) * a, zy + (zmy - zy) * a
    omega = math.sqrt(g / max(cz, 1e-3))
    xx, xy = cx + vx / omega, cy + vy / omega
    buf[6], buf[7] = xx, xy
    ox, oy, oz = buf[12], buf[13], buf[14]
    rx, ry = -leak * ox, -leak * oy
    if engaged and initialized and flags[1] != 0:
        k = 1.0 + gain / omega
        zdx = zc[0] + k * (xx - bp[0] - bv[0] / omega)
        zdy = zc[1] + k * (xy - bp[1] - bv[1] / omega)
        if has_polygon:
            zdx, zdy = _clamp_xy(zdx, zdy, normals, offsets, centre)
        buf[10], buf[11] = zdx, zdy
        rx += admittance * (buf[8] - zdx)
        ry += admittance * (buf[9] - zdy)
    nx, ny = ox + rx * dt, oy + ry * dt
    n = math.hypot(nx, ny)
    if n > max_offset:
        nx, ny = nx * max_offset / n, ny * max_offset / n
    buf[15], buf[16], buf[17] = (nx - ox) / dt, (ny - oy) / dt, 0.0
    buf[12], buf[13], buf[14] = nx, ny, oz
    if not engaged and n < 1e-4:
        buf[12:18] = 0.0
        flags[0] = flags[1] = flags[2] = 0
    else:
        flags[2] = 1


class AnkleDamping:
    """Foot damping (after Kajita et al. 2010, "Biped walking stabilization based on linear inverted pendulum
    tracking"): ankle pitch/roll servo-target offsets that move a loaded sole's CoP (its 4 pressure sensors,
    Eq. 1, in the sole frame) back from the sole's edges, so that the sole does not roll onto an edge. Per
    sole, with e the CoP's excess beyond `deadband` (a fraction of the half length/width, from the sole's
    centre): θ̇_pitch = −k e_x, θ̇_roll = +k e_y (on the G1 a positive ankle pitch puts the toe down, a
    positive roll lifts the sole's left edge), minus `leak`·θ, |θ| ≤ `max_offset` [rad]. Pressing the toe
    less moves the CoP back. k is `gain` in a step and `gain_both_feet` (default `gain`) with no step under
    way. The commanded model does not see these offsets (as `ServoDeflection`'s)."""

    def __init__(
        self,
        robot: RobotModel,
        gain: float,
        deadband: float = 0.5,
        leak: float = 2.0,
        max_offset: float = 0.1,
        compiled: bool = True,
        gain_both_feet: float | None = None,
    ):
        self.robot, self.gain, self.deadband, self.leak = robot, gain, deadband, leak
        self.gain_both_feet = gain if gain_both_feet is None else gain_both_feet
        self.max_offset = max_offset
        cfg = robot.config
        self.joints = [
            robot.indices((cfg.role(s, "ankle_flexion"), cfg.role(s, "ankle_inversion"))) for s in SIDES
        ]
        self.signs = [_sole_axis_signs(robot, s, idx) for s, idx in zip(SIDES, self.joints, strict=True)]
        # on Python floats (a handful of numbers per sole, where numpy's per-call cost dominates)
        self.points = [np.asarray(robot.config.soles[s].sensors, dtype=float).tolist() for s in SIDES]
        rect = [robot.config.soles[s].rectangle for s in SIDES]
        self.centre = [((r[0] + r[1]) / 2, (r[2] + r[3]) / 2) for r in rect]
        self.band = [(deadband * (r[1] - r[0]) / 2, deadband * (r[3] - r[2]) / 2) for r in rect]
        self.theta = [[0.0, 0.0], [0.0, 0.0]]  # per sole: (pitch, roll) [rad]
        self.active = False  # some offset is not zero (still decaying)
        self.out = np.zeros(robot.nj)
        self.compiled = compiled and AVAILABLE
        if self.compiled:  # the same per-sole numbers as arrays, and θ as one (2, 2) array
            self._arrays = (
                np.array(self.points), np.array(self.centre), np.array(self.band), np.array(self.signs),
                np.array(self.joints, dtype=np.int64),
            )  # fmt: skip
            self._theta = np.zeros((2, 2))
            if "ankle" not in _WARM:  # (loaded from numba's cache now, not in a control tick)
                _ankle_tick(
                    np.zeros(4), np.zeros(4), *self._arrays, np.zeros((2, 2)), np.zeros(robot.nj),
                    gain, 1.0, max_offset, 0.002, True,
                )  # fmt: skip
                _WARM.add("ankle")

    def offsets(self, feet, dt: float, engaged: bool, stepping: bool = True) -> np.ndarray:
        """The servo-target offsets (nj,) [rad] for this tick (zero but for the ankles' pitch and roll);
        `stepping`: a step is under way (the gain `gain`, else `gain_both_feet`)."""
        gain = self.gain if stepping else self.gain_both_feet
        if self.compiled:  # (one compiled call, the same arithmetic: `_ankle_tick`)
            pts, centre, band, signs, joints = self._arrays
            theta = self._theta
            self.active = _ankle_tick(
                feet[0].forces, feet[1].forces, pts, centre, band, signs, joints, theta, self.out,
                gain, 1.0 - self.leak * dt, self.max_offset, dt, engaged,
            )  # fmt: skip
            self.theta = theta.tolist()
            return self.out
        m, decay = self.max_offset, 1.0 - self.leak * dt
        for k, foot in enumerate(feet):
            th = self.theta[k]
            pitch, roll = th[0] * decay, th[1] * decay
            f = foot.forces.tolist()
            load = f[0] + f[1] + f[2] + f[3]
            if engaged and load > 1e-3:
                pts, (cx, cy), (bx, by) = self.points[k], self.centre[k], self.band[k]
                px, py, _ = sole_cop(f, pts, load)
                ex, ey = px - cx, py - cy
                ex = max(ex - bx, 0.0) + min(ex + bx, 0.0)  # the excess beyond the dead band
                ey = max(ey - by, 0.0) + min(ey + by, 0.0)
                sp, sr = self.signs[k]
                pitch -= sp * gain * ex * dt
                roll += sr * gain * ey * dt
            if abs(pitch) < 1e-9 and abs(roll) < 1e-9:
                pitch = roll = 0.0
            th[0], th[1] = min(max(pitch, -m), m), min(max(roll, -m), m)
            self.out[self.joints[k]] = th
        self.active = any(v != 0.0 for th in self.theta for v in th)
        return self.out


@njit
def _ankle_tick(fL, fR, pts, centre, band, signs, joints, theta, out, gain, decay, m, dt, engaged):
    """`AnkleDamping.offsets` on arrays: θ (2, 2) and `out` (nj,) updated in place; whether some offset is not 0."""
    active = False
    for k in range(2):
        f = fL if k == 0 else fR
        pitch, roll = theta[k, 0] * decay, theta[k, 1] * decay
        load = f[0] + f[1] + f[2] + f[3]
        if engaged and load > 1e-3:
            px, py, _ = _sole_cop(f, pts[k])
            ex, ey = px - centre[k, 0], py - centre[k, 1]
            bx, by = band[k, 0], band[k, 1]
            ex = max(ex - bx, 0.0) + min(ex + bx, 0.0)
            ey = max(ey - by, 0.0) + min(ey + by, 0.0)
            pitch -= signs[k, 0] * gain * ex * dt
            roll += signs[k, 1] * gain * ey * dt
        if abs(pitch) < 1e-9 and abs(roll) < 1e-9:
            pitch = roll = 0.0
        theta[k, 0], theta[k, 1] = min(max(pitch, -m), m), min(max(roll, -m), m)
        out[joints[k, 0]], out[joints[k, 1]] = theta[k, 0], theta[k, 1]
        active = active or theta[k, 0] != 0.0 or theta[k, 1] != 0.0
    return active
