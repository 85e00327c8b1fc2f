"""Imitation runs: a motion reference (θ_K, θ̇_K, support phases) played on the MuJoCo plant through a
controller, closing the paper's loop: observed motion → controller → robot → measured ZMP (pressure
sensors, Eq. 1) → λ and the balance reference → controller.

Each control tick: read the plant (joint angles, base, sole sensors); the controller works on the commanded
kinematic configuration q_cmd (as on a position-controlled robot), with the measured ZMP driving the
balance reference (Eqs. 6-7) and λ (Eq. 16); its θ̇ is integrated to q_cmd, whose joint angles are the servo
targets; the physics advances by one control period.

Stepping (`Stepper`): where the human's support plan has a single support, the motion sample is held while
the robot shifts its weight and again until the swing sole is down, so `RunLog.t` is the run clock and
`RunLog.t_motion` the motion time played (Eq. 26 is evaluated on the latter).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from robots import SIDES
from wbc.balance import MeasuredPolygon, SupportPolygon
from wbc.controller import QPConfig, QPController
from wbc.errors import ConfigError
from wbc.jsonio import dumps
from wbc.live.interface import QuietGc
from wbc.model import RobotModel
from wbc.reference import AnalyticConfig, AnalyticController, Reference
from wbc.sim import Plant
from wbc.state import KinematicState

log = logging.getLogger(__name__)
_NAN3 = np.full(3, np.nan)
_ZERO3 = np.zeros(3)

CONTROLLERS = ("qp", "qp-strict", "analytic", "analytic-eq19", "direct")
PHASES = {
    0: "double",
    1: "left",
    2: "right",
}  # codes of wbc.mocap.support: DOUBLE, LEFT (left foot supports), RIGHT


class MotionLike(Protocol):
    t: np.ndarray  # (N,) control times [s]
    theta: np.ndarray  # (N, nj) θ_K [rad]
    theta_dot: np.ndarray  # (N, nj) θ̇_K [rad/s]
    phase: np.ndarray  # (N,) support phase codes
    t_mocap: np.ndarray  # (T,) mocap sample times [s]
    theta_mocap: np.ndarray  # (T, nj) θ_K at the mocap sample times [rad]


@dataclass
class ImitationConfig:
    controller: str = "qp"
    rate: float = 500.0  # [Hz] control rate
    physics_dt: float = 0.002  # [s]
    seconds: float | None = None  # truncate the motion
    settle_seconds: float = 0.5  # blend from the nominal pose to the first θ_K before the motion starts
    fall_height_fraction: float = 0.6  # fell when the base is below this fraction of its start height
    fall_tilt_deg: float = 45.0  # or the base tilts more than this
    stop_on_fall: bool = True
    # after the motion, the controller holds its last frame this long [s] (not logged): a fall then (a robot
    # tipping as the clip ends) is a fall of the run, at its time on the run clock
    end_hold_seconds: float = 1.0
    video: bool = False
    video_fps: int = 25
    video_size: tuple[int, int] = (480, 360)
    qp: QPConfig | None = None
    analytic: AnalyticConfig | None = None
    # An upright-pelvis task (base roll and pitch at zero) at the balance level for both controllers. Not in
    # the paper: without it the legs' null-space imitation tilts the pelvis by up to 20° on real clips, and
    # fast arm motions then tip the robot over (measured on cmu-13_26 and Boxing_Toes).
    pelvis_upright: bool = True
    # Eq. 14's upper-body CoG rows, horizontal only in closed loop (see wbc.reference): with all 3 the arms
    # chase the height regulator's vertical CoG velocity and reach their limits (measured on the default motion)
    upper_cog_rows: int = 2
    # The analytic controller's pseudoinverses, damped in closed loop (μ, reported in metrics.json): with the
    # upright-pelvis rows its legs' J̃ is square and turns singular as a knee straightens (measured: exact
    # pseudoinverses blow up within 2 s on Boxing_Toes). AnalyticController itself stays exact by default.
    analytic_damping: float = 0.02
    # The QP controllers' stack (`QPConfig.stack`, used when `qp` is not given): "eq19", the λ level of Eqs. 14
    # and 19 between balance and imitation, or "eq13", the paper's Section II alone (imitation in the null space
    # of balance, no λ). Measured on full clips (G1): qp-strict with eq19 fell on cmu-13_26 at 9.4 s and on
    # Boxing_Toes at 22.9 s (its λ level hands the CoG velocity between torso and legs as the measured ZMP
    # moves λ between 1 and ~0.25 within 80 ms: 5 rad/s jumps at the knees), with eq13 it stood on both (Δ_KIN
    # 0.556 and 1.119 rad²). Stepping (benchmarks/walking.py, since the swing leg's θ_K left the strict level 1:
    # see QPController.step): eq13 takes every step of walk1_subject1 and 131_01 at x2-x6 without a fall; eq19
    # still falls (walk1 1/3 steps, 131_01 1-2/4): its λ level fixes the upper body's rates before the legs,
    # which then move the CoG over the stance sole alone and straighten the unloaded knee (q ≈ 0 rad) in the
    # weight shift: 20 rad/s at the knee before the lift on test_steps_on_the_spot's motion.
    qp_stack: str = "eq19"
    min_cog_height: float = 0.7  # the CoG height target's floor, as a fraction of the nominal pose's
    # -- stepping (see `Stepper`; measured on walk1_subject1 and 131_01 played 2-6 times slower)
    # [s] shorter human single-support phases stay double support. At 0.25 the walking clips are stepped at
    # their recorded speed (walk1_subject1 3/3 steps, the 131_01 walk 4/4, no fall, the motion waiting 6.5 and
    # 10.7 s for the weight shifts), but the boxer's footwork falls (Boxing_Toes at 12.1 s, 2 of 10 steps) and
    # so does the whole 131_01 (6.2 s), measured
    min_single_support: float = 0.5
    weight_shift_seconds: float = 0.6  # [s] of double support to move the CoG over the stance foot
    # the ZMP, the CoG and the capture point must be this far inside the stance sole before a lift [m]
    lift_margin: float = 0.01
    # ... measured as a robot does (the stabilizer's CoG, capture point and ZMP from encoders, IMU orientation
    # and sole sensors, on the commanded stance sole) rather than the simulator's CoG
    lift_measured: bool = True
    lift_timeout: float = 4.0  # [s] the motion waits at most this long for the weight shift, else no step
    # [m] apex of the swing sole (QP controllers). Measured on benchmarks/walking.py (qp, x1-x6): 5 cm scuffed the
    # floor mid-swing and 131_01 x3 fell on its last step; 5.5-8 cm all steps of both clips without a fall
    swing_height: float = 0.07
    # the swing sole rises without moving forwards or turning until its lowest sensor is this high above the
    # stance sole's (at most the first half of the single support; 0: off)
    swing_clear_height: float = 0.015
    swing_release_seconds: float = 0.3  # [s] then x and yaw are handed over to θ_K
    # The QP's swing-leg imitation weight, below the upright pelvis (w_pelvis = 30): at the QP's own 100 the
    # swing leg's θ_K and the flat swing sole were met by pitching the pelvis (commanded −15° at the lift on
    # walk1_subject1 ×3), and the stance sole slid 4.6 cm and spun about its toe.
    swing_leg_weight: float = 1.0
    land_force: float = 0.05  # touch-down when the swing sole carries this fraction of the weight
    land_max_tilt: float = 6.0  # [deg] and is tilted less than this from the horizontal
    land_speed: float = 0.1  # [m/s] the swing sole's descent below the floor while the motion waits (QP)
    land_timeout: float = 0.5  # [s] the motion waits at most this long at the end of a single support
    recentre_seconds: float = 1.5  # [s] after a touch-down the weight goes back between the feet
    level_speed: float = 0.02  # [m/s] the landed sole's hold moves to the floor (flat) at this speed
    level_share: float = 0.2  # while the landed sole carries 50 % ± this of the weight
    # servo load deflection compensated on these leg joints (name substrings; empty: none) while stepping (a
    # weight shift onto one sole, the single support, the recentring): the stance hip roll deflects 3.5-4° in
    # single support (kp 600 N·m/rad), which puts the real CoG 2-4 cm outside the commanded one and the ZMP on
    # the sole's edge within 0.3 s (see `ServoDeflection`). Compensated all the time, Boxing_Toes fell at 12 s.
    deflection_joints: tuple[str, ...] = ("hip_roll",)
    # The stabilizer while stepping (`CoGStabilizer`): DCM tracking (capture point ξ = c + ċ/ω, Eqs. 3-5)
    # with CoM admittance on the ZMP measured by the sole sensors (Eq. 1), all from encoders, the IMU's base
    # orientation and the pressure sensors. `zmp_admittance` A [1/s] (0: off), `dcm_gain` k_ξ [1/s], the
    # offset's bound [m] and its decay [1/s] once disengaged, the measured ZMP's filter [s], and when it is
    # engaged: "stepping" (a weight shift, a single support, the recentring; as `deflection_joints`) or
    # "always". Measured on the walking clips (benchmarks/walking.py): without it the real CoG drifted 2-5 cm
    # from the commanded one in a weight shift and the robot tipped over at the third (walk1_subject1 x2);
    # A = 20 /s oscillated, and a 30-60 ms ZMP filter lost steps on 131_01.
    zmp_admittance: float = 5.0
    dcm_gain: float = 2.0
    dcm_max_offset: float = 0.05
    dcm_leak: float = 0.5
    dcm_zmp_cutoff: float = 0.01
    dcm_when: str = "stepping"
    # Foot damping while stepping (`AnkleDamping`): the gain [rad/(s·m)] (0: off) and the dead band (a fraction
    # of the sole's half length/width). Measured (benchmarks/walking.py, 131_01 walk): without it x2 fell at
    # 10.7 s after 2 of 4 steps, with 2 or 5 all 4 steps and no fall; at 10 x6 fell
    ankle_damping: float = 5.0
    ankle_deadband: float = 0.5
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0.0):
            raise ConfigError(
                f"seconds must be a finite number > 0 (or None for the whole motion), got {self.seconds}"
            )
        if not self.min_single_support > 0.0:
            raise ConfigError(f"min_single_support must be > 0 [s], got {self.min_single_support}")
        if self.qp_stack not in ("eq19", "eq13"):
            raise ConfigError(f"unknown qp_stack {self.qp_stack!r}; valid: eq19, eq13")
        if self.dcm_when not in ("stepping", "always"):
            raise ConfigError(f"dcm_when must be 'stepping' or 'always', got {self.dcm_when!r}")
        steps = round(1.0 / (self.rate * self.physics_dt))
        if steps < 1 or abs(steps * self.physics_dt * self.rate - 1.0) > 1e-9:
            raise ConfigError(
                f"the control period 1/{self.rate} s must be a whole number of physics steps of {self.physics_dt} s"
            )


def make_controller(robot: RobotModel, cfg: ImitationConfig):
    dt = 1.0 / cfg.rate
    if cfg.controller in ("qp", "qp-strict"):
        qp = cfg.qp or QPConfig()
        qp.mode = "strict" if cfg.controller == "qp-strict" else "weighted"
        qp.dt = dt
        qp.pelvis_upright = cfg.pelvis_upright
        qp.upper_cog_rows = cfg.upper_cog_rows
        qp.w_swing = cfg.swing_leg_weight
        if cfg.qp is None:
            qp.stack = cfg.qp_stack
        return QPController(robot, qp)
    if cfg.controller in ("analytic", "analytic-eq19"):
        an = cfg.analytic or AnalyticConfig()
        an.mode = "eq19" if cfg.controller == "analytic-eq19" else "eq15"
        an.dt = dt
        an.pelvis_upright = cfg.pelvis_upright
        an.upper_cog_rows = cfg.upper_cog_rows
        if cfg.analytic is None:
            an.damping = cfg.analytic_damping
        return AnalyticController(robot, an)
    return None  # direct


@dataclass
class RunLog:
    t: list = field(default_factory=list)  # run time [s] (from the motion's first sample time)
    q: list = field(default_factory=list)  # measured
    q_cmd: list = field(default_factory=list)
    theta_K: list = field(default_factory=list)
    zmp: list = field(default_factory=list)  # measured (NaN in flight)
    cog: list = field(default_factory=list)  # measured
    cog_ref: list = field(default_factory=list)  # the balance reference's CoG (before a stabilizer's offset)
    cog_offset: list = field(default_factory=list)  # the stabilizer's offset (`CoGStabilizer`) [m]
    cog_error: list = field(default_factory=list)  # its estimate of the model error e = c_m − c_cmd [m]
    lam: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    margin: list = field(default_factory=list)  # ZMP distance to the measured support polygon [m]
    centre: list = field(default_factory=list)  # x_P of the measured support polygon
    polygon: list = field(default_factory=list)
    foot_height: list = field(default_factory=list)  # sole heights (2,) [m]
    foot_tilt: list = field(default_factory=list)  # sole tilts from the horizontal (2,) [deg]
    tick_us: list = field(default_factory=list)
    t_motion: list = field(default_factory=list)  # the motion time played (held while the robot waits) [s]
    steps: list = field(default_factory=list)  # one dict per planned single support reached (`step_report`)
    steps_planned: int = 0  # single supports in the support plan


class ServoDeflection:
    """Static load deflection of the position servos, added to their targets.

    A servo of stiffness kp holds its joint at θ = θ_target − τ/kp under the load torque τ. With the robot
    static, τ = g(q) − Σ_f J_fᵀ w_f over the soles: g the generalized gravity at the measured q, w_f a sole's
    wrench (world axes, about the sole frame) from its pressure sensors (their normal forces, as in Eq. 1).
    Commanding θ_cmd + τ/kp makes the joint reach θ_cmd. Only on `joints` (each offset bounded by
    `max_offset` [rad]): compensating the ankles too made the feet rigid and they rolled onto their edges
    (measured), and in double support the normal forces do not determine the legs' pitch torques.
    """

    def __init__(self, robot: RobotModel, joints: tuple[str, ...], max_offset: float = 0.15):
        self.robot = robot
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


def _sole_cop(f: list[float], points: list[list[float]], load: float) -> tuple[float, float, float]:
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
    """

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
    ):
        self.robot = robot
        self.data = robot.model.createData()  # its own: the controller's data holds the commanded robot
        self.frames = [robot.sole_frame_id[s] for s in SIDES]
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
            px, py, pz = _sole_cop(f, pts, load)  # placed on the commanded sole
            r0, r1, _ = T.rotation.tolist()
            zx += w * (tx + r0[0] * px + r0[1] * py + r0[2] * pz)
            zy += w * (ty + r1[0] * px + r1[1] * py + r1[2] * pz)
        self.error = np.array((ex, ey, ez))
        return np.array((qx + ex, qy + ey, qz + ez)), (zx, zy)

    def update(self, q_meas, state: KinematicState, feet, controller, dt: float, engaged: bool = True):
        """The offset (3,) [m] and its rate (3,) [m/s] for this tick (`controller`: its balance reference
        and support polygon are read)."""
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
        balance = controller.balance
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
            polygon = getattr(controller, "_polygon", None)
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


class AnkleDamping:
    """Foot damping (after Kajita et al. 2010, "Biped walking stabilization based on linear inverted pendulum
    tracking"): ankle pitch/roll servo-target offsets that move a loaded sole's CoP (its 4 pressure sensors,
    Eq. 1, in the sole frame) back from the sole's edges, so that the sole does not roll onto an edge. Per
    sole, with e the CoP's excess beyond `deadband` (a fraction of the half length/width, from the sole's
    centre): θ̇_pitch = −k e_x, θ̇_roll = +k e_y (on the G1 a positive ankle pitch puts the toe down, a
    positive roll lifts the sole's left edge), minus `leak`·θ, |θ| ≤ `max_offset` [rad]. Pressing the toe
    less moves the CoP back. The commanded model does not see these offsets (as `ServoDeflection`'s)."""

    def __init__(
        self,
        robot: RobotModel,
        gain: float,
        deadband: float = 0.5,
        leak: float = 2.0,
        max_offset: float = 0.1,
    ):
        self.robot, self.gain, self.deadband, self.leak = robot, gain, deadband, leak
        self.max_offset = max_offset
        self.joints = [robot.indices((f"{s}_ankle_pitch_joint", f"{s}_ankle_roll_joint")) for s in SIDES]
        # on Python floats (a handful of numbers per sole, where numpy's per-call cost dominates)
        self.points = [np.asarray(robot.config.soles[s].sensors, dtype=float).tolist() for s in SIDES]
        rect = [robot.config.soles[s].rectangle for s in SIDES]
        self.centre = [((r[0] + r[1]) / 2, (r[2] + r[3]) / 2) for r in rect]
        self.band = [(deadband * (r[1] - r[0]) / 2, deadband * (r[3] - r[2]) / 2) for r in rect]
        self.theta = [[0.0, 0.0], [0.0, 0.0]]  # per sole: (pitch, roll) [rad]
        self.active = False  # some offset is not zero (still decaying)
        self.out = np.zeros(robot.nj)

    def offsets(self, feet, dt: float, engaged: bool) -> np.ndarray:
        """The servo-target offsets (nj,) [rad] for this tick (zero but for the ankles' pitch and roll)."""
        m, decay = self.max_offset, 1.0 - self.leak * dt
        for k, foot in enumerate(feet):
            th = self.theta[k]
            pitch, roll = th[0] * decay, th[1] * decay
            f = foot.forces.tolist()
            load = f[0] + f[1] + f[2] + f[3]
            if engaged and load > 1e-3:
                pts, (cx, cy), (bx, by) = self.points[k], self.centre[k], self.band[k]
                px, py, _ = _sole_cop(f, pts, load)
                ex, ey = px - cx, py - cy
                ex = max(ex - bx, 0.0) + min(ex + bx, 0.0)  # the excess beyond the dead band
                ey = max(ey - by, 0.0) + min(ey + by, 0.0)
                pitch -= self.gain * ex * dt
                roll += self.gain * ey * dt
            if abs(pitch) < 1e-9 and abs(roll) < 1e-9:
                pitch = roll = 0.0
            th[0], th[1] = min(max(pitch, -m), m), min(max(roll, -m), m)
            self.out[self.joints[k]] = th
        self.active = any(v != 0.0 for th in self.theta for v in th)
        return self.out


class Stepper:
    """The support the robot is in, tick by tick, from the plan (`plan_support`) and the measurements.

    - Before a planned single support the weight shifts over the stance sole (`weight_shift_seconds`). The
      lift waits until the measured ZMP, CoG and capture point ξ = c + ċ/ω (Eqs. 3-5) are `lift_margin`
      inside the stance sole; the motion is held at its lift sample meanwhile (at most `lift_timeout`, then
      the step is not taken), so the swing leg follows the human's whole swing rather than joining it late.
    - The swing sole rises from where it is and comes down flat: z = z₀ (1 − s) + h sin(π s), s from 0 to 1
      over the planned single support (the QP's swing-sole task). Until its lowest sensor is
      `swing_clear_height` above the stance sole's (at most half the single support) it keeps its lift
      position and yaw, then x and yaw are handed over to θ_K over `swing_release_seconds`: following the
      human's swing at once, it dragged on the floor, and the stance sole spun (131_01, measured). It touches
      down when it carries `land_force` of the weight in the second half, tilted less than `land_max_tilt`
      (a scuff on an edge was taken for a landing and the sole held in the air, 131_01 x3); the real sole lands before the commanded one does
      (1-1.3 cm above the floor, servo sag), and pushing the command on to the floor tipped the robot over the
      stance sole (measured). Not down at the end: the motion waits, the sole descends below the floor at
      `land_speed` (at most `land_timeout`).
    - After the touch-down the weight goes back between the feet (`recentre_seconds`), and once the landed
      sole carries 50 % ± `level_share` of the weight its hold moves to the floor, flat (`level_speed`): left
      where it landed, the feet stood on their edges and the next weight shift tipped the robot (measured).
    Every planned single support is recorded in `steps` (see `step_report`).
    """

    def __init__(
        self, cfg: ImitationConfig, robot: RobotModel, phase: np.ndarray, times: np.ndarray, controller
    ):
        self.cfg, self.robot, self.controller = cfg, robot, controller
        self.times = times
        self.planned, self.shift = plan_support(
            phase, cfg.rate, cfg.min_single_support, cfg.weight_shift_seconds
        )
        self.first, self.last = _runs_bounds(self.planned)
        self.waits_lift = controller is not None  # the direct controller has no balance to wait for
        self.swing_task = isinstance(controller, QPController)  # the one with a swing-sole height task
        self.land_force = cfg.land_force * robot.mass * 9.81  # [N]
        self.dt = 1.0 / cfg.rate
        self.current = 0  # the phase the robot is in
        self.skipped_until = -1  # a step not taken (or landed early) stays double support up to this sample
        self.wait = 0.0  # [s] the motion has been held at its current sample
        self.step: dict[str, Any] | None = None  # the step in progress
        self.steps: list[dict[str, Any]] = []
        self.recentre = 0.0
        self.level_side: str | None = None
        self.level_goal: pin.SE3 | None = None
        self.prev_code = 0
        self.touched = False
        self.clearing = 0.0  # 1: the swing sole has not cleared the floor yet (see `swing_clear_height`)
        self.active = False  # stepping: a weight shift onto one sole, a single support, or the recentring

    def _record(self, i: int, want: int, margin: float) -> dict[str, Any]:
        return {
            "stance": PHASES[want],
            "t_plan": float(self.times[self.first[i]]),
            "planned_s": float(self.last[i] - self.first[i] + 1) / self.cfg.rate,
            "lift_wait_s": self.wait,
            "zmp_margin_at_lift_m": float(margin),
        }

    def decide(self, i: int, feet, zmp, com, com_vel, state, n_log: int, measured=None):
        """(phase code, shift_to, swing height [m] or None, hold the motion sample) for motion sample i.
        `measured`: (CoG (3,), capture point (2,), ZMP (2,)) in the commanded model's frame, from the
        stabilizer (`CoGStabilizer`); the lift is then decided on them and the commanded stance sole."""
        cfg = self.cfg
        self.clearing = 0.0
        shift_to: str | None = None
        hold = False
        swing_height = None
        want = int(self.planned[i]) if i > self.skipped_until else 0
        if self.current != 0 and want != self.current:  # the planned single support is over: touch-down
            self.current = 0
        if want != 0 and self.current == 0:
            if measured is not None and self.cfg.lift_measured:
                com, xi, zmp = measured
                stance = SupportPolygon.from_points(self.robot.sole_sensors_world(PHASES[want])[:, :2])
            else:
                stance = SupportPolygon.from_points(feet[want - 1].points[:, :2])
                xi = com[:2] + com_vel[:2] / math.sqrt(9.81 / max(float(com[2]), 1e-3))
            margin = (
                min(stance.distance(zmp), stance.distance(xi), stance.distance(com[:2]))
                if zmp is not None
                else -np.inf
            )
            if margin >= cfg.lift_margin or not self.waits_lift:
                self.current = want
                z0 = float(state.T_world_sole(SIDES[2 - want]).translation[2]) if self.swing_task else 0.0
                self.step = {
                    **self._record(i, want, margin),
                    "lifted": True,
                    "lift_tick": n_log,
                    "z0": z0,
                    "land_wait_s": 0.0,
                    "touchdown": "plan",
                }
                self.steps.append(self.step)
            elif i == self.first[i] and self.wait < cfg.lift_timeout:
                hold = True  # the motion waits for the weight shift
                shift_to = PHASES[want]
            else:
                log.info(
                    "t = %.2f s: no lift onto %s (ZMP %.3f m inside)", self.times[i], PHASES[want], margin
                )
                self.steps.append({**self._record(i, want, margin), "lifted": False})
                self.skipped_until = int(self.last[i])
        elif want == 0 and self.shift[i] and i > self.skipped_until:
            shift_to = PHASES[int(self.shift[i])]
        elif want == 0 and self.current == 0 and self.recentre > 0.0:
            shift_to = "double"
        if self.current != 0 and self.step is not None:
            step = self.step
            span = max(int(self.last[i]) - int(self.first[i]), 1)
            s = min(max((i - int(self.first[i])) / span, 0.0), 1.0)
            swing_height = step["z0"] * (1.0 - s) + cfg.swing_height * float(np.sin(np.pi * s))
            swing = SIDES[2 - self.current]
            if cfg.swing_clear_height > 0.0:
                if not step.get("cleared"):
                    sw, st = feet[2 - self.current], feet[self.current - 1]
                    clear = float(sw.points[:, 2].min()) - float(st.points[:, 2].min())
                    if s >= 0.5 or (sw.total <= 0.0 and clear > cfg.swing_clear_height):
                        step["cleared"] = True
                        step["clear_s"] = s
                        step["release"] = 0.0
                    else:
                        self.clearing = 1.0
                if step.get("cleared"):
                    step["release"] += self.dt
                    self.clearing = max(0.0, 1.0 - step["release"] / max(cfg.swing_release_seconds, 1e-9))
            sw_foot = feet[2 - self.current]
            if (  # touch-down on measured contact, the sole flat (a scuff on an edge is no landing)
                s >= 0.5
                and sw_foot.total > self.land_force
                and float(sole_tilts_deg(sw_foot.points)) < cfg.land_max_tilt
            ):
                step["touchdown"] = "contact"
                if self.swing_task:
                    step["z_contact"] = float(state.T_world_sole(swing).translation[2])
                self.current = 0
                swing_height = None
                self.skipped_until = int(self.last[i])
            elif i == self.last[i] and self.swing_task and step["land_wait_s"] < cfg.land_timeout:
                hold = True  # not down at the end: the sole descends below the floor, the motion waits
                step["land_wait_s"] += self.dt
                step["touchdown"] = "timeout"
                swing_height = -cfg.land_speed * step["land_wait_s"]
        code = self.current
        self.touched = self.prev_code != 0 and code == 0
        if self.touched:
            self.level_side, self.level_goal = SIDES[2 - self.prev_code], None
            self.recentre = cfg.recentre_seconds
        self.recentre = max(self.recentre - self.dt, 0.0)
        self.prev_code = code
        self.active = code != 0 or shift_to in SIDES or self.recentre > 0.0
        return code, shift_to, swing_height, hold

    def level(self, feet) -> None:
        """Before the controller's step: move the landed sole's hold to the floor, flat (see the class doc)."""
        side = self.level_side
        if side is None or self.current != 0 or self.touched or self.cfg.level_speed <= 0.0:
            return  # (on the touch-down tick the controller first holds the sole where it landed)
        task = self.controller.contacts[side]
        if self.level_goal is None:
            share = float(feet[SIDES.index(side)].forces.sum()) / max(
                float(sum(f.forces.sum() for f in feet)), 1e-9
            )
            if abs(share - 0.5) > self.cfg.level_share:
                return
            T = task.T_des
            yaw = float(np.arctan2(T.rotation[1, 0], T.rotation[0, 0]))
            self.level_goal = pin.SE3(
                pin.rpy.rpyToMatrix(0.0, 0.0, yaw), np.array([T.translation[0], T.translation[1], 0.0])
            )
        T = task.T_des
        d = self.level_goal.translation - T.translation
        n_d = float(np.linalg.norm(d))
        w = pin.log3(T.rotation.T @ self.level_goal.rotation)
        ang = float(np.linalg.norm(w))
        step = self.cfg.level_speed * self.dt
        p = T.translation + d * min(1.0, step / max(n_d, 1e-12))
        R = T.rotation @ pin.exp3(w * min(1.0, 10.0 * step / max(ang, 1e-12)))  # 10 rad per m
        task.set_target(pin.SE3(R, p))
        if n_d < 1e-6 and ang < 1e-5:
            self.level_side, self.level_goal = None, None


def _tilt_deg(plant: Plant) -> float:
    """Angle [deg] between the base's z axis and the world's z axis."""
    w, x, y, z = plant.data.qpos[3:7].tolist()
    zz = 1.0 - 2.0 * (x * x + y * y)
    return math.degrees(math.acos(min(1.0, max(-1.0, zz))))


def _runs_bounds(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last index (N,) of the run of equal values each sample of x (N,) belongs to."""
    first = np.zeros(len(x), dtype=int)
    last = np.zeros(len(x), dtype=int)
    for i in range(1, len(x)):
        first[i] = first[i - 1] if x[i] == x[i - 1] else i
    for i in range(len(x) - 1, -1, -1):
        last[i] = last[i + 1] if i + 1 < len(x) and x[i + 1] == x[i] else i
    return first, last


def sole_tilts_deg(points: np.ndarray) -> np.ndarray:
    """Angles [deg] of soles' planes from the horizontal, from their sensor points (..., 4, 3) (wbc.sim order:
    two heel points, then two toe points) -> (...)."""
    n = np.cross(points[..., 2, :] - points[..., 1, :], points[..., 0, :] - points[..., 1, :])
    norm = np.maximum(np.linalg.norm(n, axis=-1), 1e-12)
    return np.degrees(np.arccos(np.minimum(1.0, np.abs(n[..., 2]) / norm)))


def plan_support(phase: np.ndarray, rate: float, min_single: float = 0.5, pre_shift: float = 0.6):
    """The robot's support plan from the human's phases (N,) at the control rate.

    Single-support phases shorter than `min_single` [s] (a human's shuffle while turning) stay double support;
    for the others the weight shifts over the stance foot during `pre_shift` [s] of double support before
    the lift. Returns (planned (N,) phase codes, shift (N,) stance-foot codes for the weight shift, 0 none).
    """
    planned = np.zeros(len(phase), dtype=int)
    shift = np.zeros(len(phase), dtype=int)
    n_min, n_pre = int(round(min_single * rate)), int(round(pre_shift * rate))
    i = 0
    while i < len(phase):
        j = i
        while j < len(phase) and phase[j] == phase[i]:
            j += 1
        if phase[i] != 0 and j - i >= n_min:
            planned[i:j] = phase[i]
            lo = i - n_pre
            while lo > 0 and planned[lo - 1] != 0:  # stay clear of the previous single support
                lo += 1
            shift[max(lo, 0) : i] = phase[i]
        i = j
    return planned, shift


def cog_heights(robot: RobotModel, theta: np.ndarray, every: int = 10) -> np.ndarray:
    """CoG height [m] of the robot standing (soles on the floor) at each θ_K (N, nj): the height regulator's
    target, so that the robot squats when the human does. Computed every `every` samples, interpolated."""
    import pinocchio as pin

    idx = np.unique(np.r_[np.arange(0, len(theta), every), len(theta) - 1])
    z = np.empty(len(idx))
    for n, i in enumerate(idx):
        q = robot.standing(theta[i])
        z[n] = pin.centerOfMass(robot.model, robot.data, q)[2]
    return np.interp(np.arange(len(theta)), idx, z)


def run_imitation(
    robot: RobotModel,
    motion: MotionLike,
    cfg: ImitationConfig,
    progress: bool = False,
    recorder_factory=None,
) -> tuple[dict, RunLog]:
    """Run one imitation; returns (metrics, log). `recorder_factory(plant)` may return a callable
    `frame(plant, t)`, called at the video rate."""
    plant = Plant(robot, visual=cfg.video, timestep=cfg.physics_dt)
    frame_callback = recorder_factory(plant) if recorder_factory is not None else None
    controller = make_controller(robot, cfg)
    state = KinematicState(robot)
    dt = 1.0 / cfg.rate
    n_sub = round(dt / cfg.physics_dt)
    n_motion = len(motion.t)
    if cfg.seconds is not None:
        n_motion = min(n_motion, int(round(cfg.seconds * cfg.rate)) + 1)
    n_settle = int(round(cfg.settle_seconds * cfg.rate))
    theta0 = robot.q_nominal[7:]
    z0 = plant.base_height()
    heights = cog_heights(robot, motion.theta[:n_motion])
    # the robot crouches with the human, but not to the floor (Boxing_Toes goes down to the canvas)
    z_nominal = float(pin.centerOfMass(robot.model, robot.data, robot.q_nominal)[2])
    heights = np.clip(heights, cfg.min_cog_height * z_nominal, 1.05 * z_nominal)
    stepper = Stepper(cfg, robot, np.asarray(motion.phase[:n_motion]), np.asarray(motion.t), controller)
    deflection = (
        ServoDeflection(
            robot, tuple(n for n in robot.config.lower_body if any(p in n for p in cfg.deflection_joints))
        )
        if cfg.deflection_joints and controller is not None
        else None
    )
    stepping = bool(np.any(stepper.planned))  # (the stabilizers are made only for a run with steps)
    stabilizer = (
        CoGStabilizer(
            robot,
            cfg.dcm_gain,
            cfg.zmp_admittance,
            cfg.dcm_max_offset,
            cfg.dcm_leak,
            zmp_cutoff=cfg.dcm_zmp_cutoff,
        )
        if cfg.zmp_admittance > 0.0 and controller is not None and (stepping or cfg.dcm_when == "always")
        else None
    )
    balance = getattr(controller, "balance", None)
    ankle = (
        AnkleDamping(robot, cfg.ankle_damping, cfg.ankle_deadband)
        if cfg.ankle_damping > 0.0 and controller is not None and stepping
        else None
    )
    q_cmd = plant.q()
    runlog = RunLog()
    runlog.steps = stepper.steps
    runlog.steps_planned = int(np.count_nonzero(np.diff(np.r_[0, stepper.planned != 0].astype(int)) == 1))
    measured = MeasuredPolygon()
    fall_time = None
    video_every = max(1, int(round(cfg.rate / cfg.video_fps)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_settle + n_motion, desc=f"imitate ({cfg.controller})", unit="tick", leave=False)
    t_start = float(motion.t[0]) if n_motion else 0.0
    com_prev, com_vel = None, np.zeros(3)
    # no cyclic collection inside the loop (the ticks make no cyclic garbage; a full collection over the growing
    # log took 27-40 ms, measured on cmu-13_26 10 s)
    with QuietGc():
        wall0 = time.perf_counter()
        k, i = 0, 0  # the tick, and the motion sample it plays (held while the robot waits: see Stepper)
        n_tail, tail = int(round(cfg.end_hold_seconds * cfg.rate)), 0  # the hold after the motion
        code = 0
        while True:
            if i >= n_motion:  # the motion is over: hold its last frame, watching for a fall
                if n_motion == 0 or tail >= n_tail or fall_time is not None:
                    break
                tail += 1
                i = n_motion - 1
            if k < n_settle:  # blend nominal → first frame, holding still in double support
                s = 0.5 - 0.5 * np.cos(np.pi * k / max(n_settle, 1))
                th_K = (1 - s) * theta0 + s * motion.theta[0]
                thd_K = np.zeros(robot.nj)
                t_motion = t_start
            else:
                th_K, thd_K = motion.theta[i], motion.theta_dot[i]
                t_motion = float(motion.t[i])
            height = heights[0] if k < n_settle else heights[i]
            # measured ZMP from the sole sensors (Eq. 1), the measured support polygon, CoG and its velocity
            feet, zmp, loaded = plant.read_soles()
            pts = [f.points for s, f in zip(SIDES, feet, strict=True) if s in loaded]
            polygon = measured.update(tuple(loaded), np.concatenate(pts) if pts else np.zeros((0, 3)), zmp)
            com = plant.p_world_com()
            if stepping:  # (the CoG velocity is used only to decide a lift)
                com_vel += (np.zeros(3) if com_prev is None else (com - com_prev) / dt - com_vel) * min(
                    dt / 0.01, 1.0
                )
                com_prev = com
            shift_to, swing_height, hold = None, None, bool(tail)
            if not tail:
                code = 0
            if k >= n_settle and not tail and stepping:  # (no planned step: double support, no weight shift)
                measured_cog = None
                if stabilizer is not None and stabilizer.running and stabilizer.z_m is not None:
                    measured_cog = (stabilizer.c_m, stabilizer.xi_m, stabilizer.z_m)
                code, shift_to, swing_height, hold = stepper.decide(
                    i, feet, zmp, com, com_vel, state, len(runlog.t), measured_cog
                )
            support = PHASES[code]
            t0 = time.perf_counter()
            if controller is None:
                q_cmd[7:] = th_K
            else:
                state.update(q_cmd)
                stepper.level(feet)
                offset = rate = None
                if stabilizer is not None:
                    engaged = k >= n_settle and (cfg.dcm_when == "always" or stepper.active)
                    if engaged or stabilizer.running:  # (idle: no cost)
                        offset, rate = stabilizer.update(plant.q(), state, feet, controller, dt, engaged)
                ref = Reference(
                    theta_K=th_K,
                    theta_dot_K=np.zeros(robot.nj) if hold else thd_K,
                    support=support,
                    zmp=zmp,
                    height=height,
                    shift_to=shift_to,
                    swing_height=swing_height,
                    swing_clear=stepper.clearing,
                    cog_offset=offset,
                    cog_offset_rate=rate,
                )
                v = controller.step(state, ref)
                q_cmd = robot.integrate(q_cmd, v, dt)
            tick = (time.perf_counter() - t0) * 1e6
            theta_cmd = q_cmd[7:]  # servo targets within the joint range (in place; np.clip costs more)
            np.minimum(np.maximum(theta_cmd, robot.q_lower, out=theta_cmd), robot.q_upper, out=theta_cmd)
            target = theta_cmd
            if deflection is not None and stepper.active:
                target = np.clip(target + deflection.offsets(plant.q(), feet), robot.q_lower, robot.q_upper)
            if ankle is not None and (stepper.active or ankle.active):
                target = np.clip(
                    target + ankle.offsets(feet, dt, stepper.active), robot.q_lower, robot.q_upper
                )
            plant.set_targets(target)
            plant.step(n_sub)
            t_run = t_start + max(k - n_settle, 0) * dt
            if tail:
                i = n_motion
            elif k >= n_settle:
                info = getattr(controller, "info", {}) if controller is not None else {}
                runlog.t.append(t_run)
                runlog.t_motion.append(t_motion)
                runlog.q.append(plant.data.qpos.copy())  # MuJoCo's; converted to q in one go after the run
                runlog.q_cmd.append(q_cmd.copy())
                runlog.theta_K.append(np.asarray(th_K).copy())
                runlog.zmp.append(np.full(2, np.nan) if zmp is None else zmp)
                runlog.cog.append(plant.p_world_com())
                # (no copies: the balance reference and the stabilizer make new arrays when these change)
                runlog.cog_ref.append(balance.p if balance is not None else _NAN3)
                runlog.cog_offset.append(stabilizer.offset if stabilizer is not None else _ZERO3)
                runlog.cog_error.append(stabilizer.error if stabilizer is not None else _ZERO3)
                runlog.lam.append(float(info.get("lambda", np.nan)))
                runlog.phase.append(code)
                runlog.margin.append(
                    polygon.distance(zmp) if polygon is not None and zmp is not None else -np.inf
                )
                runlog.centre.append(polygon.centre if polygon is not None else np.full(2, np.nan))
                runlog.polygon.append(polygon.vertices if polygon is not None else None)
                runlog.foot_tilt.append(
                    (feet[0].points, feet[1].points)
                )  # heights, tilts computed after the run
                runlog.tick_us.append(tick)
                if frame_callback is not None and (k - n_settle) % video_every == 0:
                    frame_callback(plant, t_run)
                if hold:
                    stepper.wait += dt
                else:
                    stepper.wait = 0.0
                    i += 1
                    if bar is not None:
                        bar.update(1)
            elif bar is not None:
                bar.update(1)
            k += 1
            if fall_time is None and (
                plant.base_height() < cfg.fall_height_fraction * z0 or _tilt_deg(plant) > cfg.fall_tilt_deg
            ):
                fall_time = t_run
                log.info("fell at t = %.2f s", t_run)
                if cfg.stop_on_fall:
                    break
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    if runlog.q:
        runlog.q = list(plant.map.q_from_qpos(np.asarray(runlog.q)))
    if runlog.foot_tilt:  # the soles' sensor points (N, 2, 4, 3): their heights and tilts, in one go
        points = np.asarray(runlog.foot_tilt)
        runlog.foot_height = points[..., 2].min(axis=2).tolist()  # each sole's lowest point [m]
        runlog.foot_tilt = sole_tilts_deg(points).tolist()
    step_report(runlog, cfg.rate)
    metrics = compute_metrics(robot, motion, runlog, fall_time, wall, k * dt, controller)
    metrics["controller"] = cfg.controller
    metrics["robot"] = robot.config.name
    return metrics, runlog


def foot_lifts(
    foot_height: np.ndarray,
    tilt_deg: np.ndarray | None = None,
    up: float = 0.02,
    down: float = 0.005,
    max_tilt: float = 15.0,
) -> list[list[tuple[int, int]]]:
    """Per foot, the lifts [start, end) tick index pairs in a run's `foot_height` (N, 2) [m]: the sole's
    lowest sensor point rises more than `up` [m] above its height at the first tick, and comes back below
    `down` [m], with the base tilted less than `max_tilt` [deg] throughout (`tilt_deg` (N,), if given: a
    foot thrown up and down in a fall is no step). A lift that never comes down is not counted."""
    h = np.asarray(foot_height, dtype=float)
    out: list[list[tuple[int, int]]] = [[], []]
    if not len(h):
        return out
    h = h - h[0]
    upright = np.ones(len(h), dtype=bool) if tilt_deg is None else np.asarray(tilt_deg) < max_tilt
    for f in range(h.shape[1]):
        start = None
        for n, z in enumerate(h[:, f]):
            if start is None and z > up:
                start = n
            elif start is not None and z < down:
                if upright[start : n + 1].all():
                    out[f].append((start, n))
                start = None
    return out


def base_tilt_deg(q: np.ndarray) -> np.ndarray:
    """Angle [deg] between the base's z axis and the world's for configurations q (N, nq) (pinocchio order)."""
    q = np.asarray(q, dtype=float)
    if not len(q):
        return np.zeros(0)
    x, y = q[:, 3], q[:, 4]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def step_report(runlog: RunLog, rate: float) -> None:
    """Completes `runlog.steps` (one dict per planned single support) from the run's log: the executed single
    support [s], the swing sole's highest clearance [m] and the stance sole's largest tilt [deg] during it."""
    phase = np.asarray(runlog.phase)
    h = np.asarray(runlog.foot_height, dtype=float)
    tilt = np.asarray(runlog.foot_tilt, dtype=float)
    for st in runlog.steps:
        if not st.get("lifted") or "lift_tick" not in st:
            continue
        a = int(st["lift_tick"])
        down = np.flatnonzero(phase[a:] == 0)
        b = a + int(down[0]) if len(down) else len(phase)
        stance = 0 if st["stance"] == "left" else 1
        st["t_lift"] = float(runlog.t[a]) if a < len(runlog.t) else None
        st["single_support_s"] = (b - a) / rate
        st["landed"] = bool(len(down))
        st["max_swing_clearance_m"] = float((h[a:b, 1 - stance] - h[0, 1 - stance]).max()) if b > a else 0.0
        st["max_stance_tilt_deg"] = float(tilt[a:b, stance].max()) if b > a else 0.0


def compute_metrics(
    robot, motion, runlog: RunLog, fall_time, wall: float, sim_seconds: float, controller
) -> dict:
    """The run's metrics (see `METRIC_KEYS`)."""
    t = np.asarray(runlog.t)
    zmp = np.asarray(runlog.zmp)
    centre = np.asarray(runlog.centre)
    margin = np.asarray(runlog.margin)
    has_zmp = np.isfinite(margin)  # (-inf: no sole loaded, no measured ZMP)
    q = np.asarray(runlog.q)
    lam = np.asarray(runlog.lam)
    ok = np.isfinite(zmp).all(axis=1) & np.isfinite(centre).all(axis=1)
    delta_zmp = float(np.mean(np.sum((zmp[ok] - centre[ok]) ** 2, axis=1))) if ok.any() else None  # Eq. 25
    # Eq. 26 at the mocap sample times (within the run), on the motion's clock: where the playback held a
    # sample (the robot waiting for a weight shift or a touch-down), the last tick that played it
    delta_kin = None
    t_motion = getattr(runlog, "t_motion", ())  # (other run records, e.g. a learning rollout's, have none)
    t_m = np.asarray(t_motion) if len(t_motion) == len(t) else t
    last = np.r_[t_m[1:] > t_m[:-1], True] if len(t_m) else np.zeros(0, dtype=bool)
    t_m, q_m = t_m[last], q[last] if len(q) else q
    if len(t_m) > 1:
        tm = np.asarray(motion.t_mocap)
        sel = (tm >= t_m[0]) & (tm <= t_m[-1])
        if sel.any():
            q_at = np.stack([np.interp(tm[sel], t_m, q_m[:, 7 + j]) for j in range(robot.nj)], axis=1)
            delta_kin = float(np.mean(np.sum((q_at - np.asarray(motion.theta_mocap)[sel]) ** 2, axis=1)))
    ticks = np.asarray(runlog.tick_us)
    lifts = (
        foot_lifts(np.asarray(runlog.foot_height), base_tilt_deg(q)) if len(runlog.foot_height) else [[], []]
    )
    h = np.asarray(runlog.foot_height, dtype=float)
    all_steps = getattr(runlog, "steps", [])
    steps = [st for st in all_steps if st.get("lifted")]
    return {
        "fell": fall_time is not None,
        "fall_time_s": fall_time,
        "delta_zmp": delta_zmp,
        "delta_kin": delta_kin,
        "zmp_inside_fraction": float(np.mean(margin >= 0.0)) if len(margin) else None,
        # over the ticks with a measured ZMP (no sole loaded: no ZMP, counted in zmp_missing_ticks and as
        # outside in zmp_inside_fraction); null if there is none
        "min_zmp_margin_m": float(np.min(margin[has_zmp])) if has_zmp.any() else None,
        "zmp_missing_ticks": int(np.count_nonzero(~has_zmp)),
        "lambda_one_fraction": float(np.mean(lam >= 1.0 - 1e-12)) if np.isfinite(lam).any() else None,
        "tick_us_median": float(np.median(ticks)) if len(ticks) else None,
        "tick_us_p99": float(np.percentile(ticks, 99)) if len(ticks) else None,
        "fallback_count": int(getattr(controller, "fallback_count", 0)),
        # strict QP ticks that kept the levels above a failed lower level (QPController.truncated_count)
        "truncated_count": int(getattr(controller, "truncated_count", 0)),
        "real_time_factor": float(sim_seconds / wall) if wall > 0 else None,
        "simulated_seconds": float(sim_seconds),
        "motion_seconds": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        # stepping: lifts of each sole by > 2 cm that come down again, upright ([left, right]; `foot_lifts`),
        # the highest clearance [m], single supports planned, reached and lifted, and how long the motion was
        # held for the robot [s]
        "foot_lifts": [len(x) for x in lifts],
        "max_foot_clearance_m": [float(x) for x in (h - h[0]).max(axis=0)] if len(h) else None,
        "steps_planned": int(getattr(runlog, "steps_planned", 0)),
        "steps_reached": len(all_steps),
        "steps_lifted": len(steps),
        "wait_seconds": float((len(t) - len(t_m)) * (t[-1] - t[0]) / (len(t) - 1)) if len(t) > 1 else 0.0,
    }


METRIC_KEYS = (
    "fell",
    "fall_time_s",
    "delta_zmp",
    "delta_kin",
    "zmp_inside_fraction",
    "min_zmp_margin_m",
    "lambda_one_fraction",
    "tick_us_median",
    "tick_us_p99",
    "fallback_count",
    "real_time_factor",
)


def save_reference(path: Path, motion: MotionLike, robot: RobotModel) -> None:
    """The motion reference the run followed (θ_K at the control rate and at the mocap sample times)."""
    np.savez(
        path,
        time=np.asarray(motion.t),
        theta_K=np.asarray(motion.theta),
        theta_dot_K=np.asarray(motion.theta_dot),
        phase=np.asarray(motion.phase),
        t_mocap=np.asarray(motion.t_mocap),
        theta_mocap=np.asarray(motion.theta_mocap),
        joint_names=np.array(robot.joint_names),
    )


def save_run(
    out: Path,
    robot: RobotModel,
    metrics: dict,
    runlog: RunLog,
    cfg: ImitationConfig,
    motion: MotionLike | None = None,
) -> None:
    """metrics.json, trajectories.npz, reference.npz (the motion reference) and the plots."""
    out.mkdir(parents=True, exist_ok=True)
    cfg_dict = {k: v for k, v in asdict(cfg).items() if k not in ("qp", "analytic")}
    (out / "metrics.json").write_text(dumps({**metrics, "config": cfg_dict}, indent=2))
    n = len(runlog.t)
    extra: dict[
        str, Any
    ] = {}  # per tick, where the run logged them: the motion clock, the soles' and the base's tilt [deg]
    if len(runlog.t_motion) == n:
        extra["t_motion"] = np.asarray(runlog.t_motion)
    if n and len(runlog.foot_tilt) == n:
        extra["sole_tilt_deg"] = np.asarray(runlog.foot_tilt, dtype=float)
    q = np.asarray(runlog.q)
    if n and q.ndim == 2 and len(q) == n:
        extra["base_tilt_deg"] = base_tilt_deg(q)
    np.savez(
        out / "trajectories.npz",
        time=np.asarray(runlog.t),
        q=np.asarray(runlog.q),
        q_cmd=np.asarray(runlog.q_cmd),
        theta_K=np.asarray(runlog.theta_K),
        zmp=np.asarray(runlog.zmp),
        cog=np.asarray(runlog.cog),
        lam=np.asarray(runlog.lam),
        phase=np.asarray(runlog.phase),
        margin=np.asarray(runlog.margin),
        centre=np.asarray(runlog.centre),
        foot_height=np.asarray(runlog.foot_height),
        joint_names=np.array(robot.joint_names),
        **extra,
    )
    if motion is not None:
        save_reference(out / "reference.npz", motion, robot)
    from wbc.plots import plot_run

    plot_run(out, robot, runlog)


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
):
    """The motion reference at the control rate: a mocap file retargeted to the robot, with support phases
    inferred from the human's feet; without a file, the embedded default (waving while squatting). Joint
    rates are limited to `max_rate` [rad/s] (see `limit_rate`; a warning says how many samples).
    `time_scale` > 1 plays the motion that many times slower. `start`, `stop` [s of the recording, from its
    first frame] keep a part of it (e.g. the walk in 131_01.bvh), cut after retargeting and support inference
    so that both see the whole recording."""
    from wbc.mocap import infer_support, load_motion
    from wbc.mocap.default_motion import default_motion
    from wbc.mocap.retarget import Retargeter, make_reference

    if not (start >= 0.0 and (stop is None or stop > start)):  # also refuses NaN
        raise ConfigError(
            f"start={start} s, stop={stop} s: expected 0 <= start < stop (seconds of the recording from its "
            "first frame; stop None for its end)"
        )
    skeleton = default_motion() if motion is None else load_motion(motion, format=fmt, scale=scale)
    result = Retargeter(robot, mirror=mirror).retarget(skeleton)
    if not (math.isfinite(time_scale) and time_scale > 0):
        raise ConfigError(
            f"time_scale must be a finite number > 0 (1 plays the motion as recorded), got {time_scale}"
        )
    # support phases on the recording's own clock: infer_support's thresholds are a human's foot speeds
    # [m/s], and a slowed-down swing falls under them (walk1_subject1 at time_scale 3: 1 single support
    # of 3); the phases are then stretched with the motion
    support = infer_support(skeleton)
    if time_scale != 1.0:  # the paper's demonstrator walked slowly for the robot; this plays a clip slower
        result.times = np.asarray(result.times) * time_scale
        support.times = np.asarray(support.times) * time_scale
    ref = make_reference(result, support, rate=rate)
    if max_rate and max_rate > 0:
        theta, n = limit_rate(ref.theta, 1.0 / rate, max_rate)
        if n:
            log.warning(
                "%s: %d reference samples exceeded %.1f rad/s and were rate-limited",
                skeleton.source,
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
            raise ConfigError(f"start={start} s, stop={stop} s leave no motion of {skeleton.source}")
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


def imitate(robot: RobotModel, motion, cfg: ImitationConfig, out: Path, progress: bool = True) -> dict:
    """One run with outputs: metrics.json, trajectories.npz, PNG plots and (with cfg.video) video.mp4."""
    from wbc.video import VideoRecorder, VideoUnavailable

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)  # (before the run: a path that cannot be a folder fails at once)
    recorder: dict[str, VideoRecorder] = {}
    video_error = None

    def make_recorder(plant):
        nonlocal video_error
        try:
            recorder["r"] = VideoRecorder(
                plant, out / "video.mp4", fps=cfg.video_fps, size=cfg.video_size, progress=progress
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
    if video_error:
        metrics["video_error"] = video_error
    save_run(out, robot, metrics, runlog, cfg, motion)
    return metrics


def compare(
    robot: RobotModel,
    motion,
    controllers: list[str],
    out: Path,
    config: ImitationConfig | None = None,
    source: str = "",
) -> str:
    """Run each controller on the same motion; writes compare.md, compare.json and compare.png; returns the
    table. `config` (default `ImitationConfig()`) sets every run's options; its `controller` is replaced."""
    out = Path(out)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise ConfigError(f"unknown controllers {unknown}; valid: {', '.join(CONTROLLERS)}")
    if not controllers:
        raise ConfigError(f"no controller to compare; give one or more of: {', '.join(CONTROLLERS)}")
    out.mkdir(parents=True, exist_ok=True)
    base = config or ImitationConfig()
    rows = {}
    for c in controllers:
        rows[c] = imitate(robot, motion, dataclasses.replace(base, controller=c), out / c, progress=True)
    cols = [
        "fell",
        "fall_time_s",
        "zmp_inside_fraction",
        "min_zmp_margin_m",
        "delta_zmp",
        "delta_kin",
        "lambda_one_fraction",
        "tick_us_median",
        "tick_us_p99",
        "fallback_count",
        "real_time_factor",
    ]

    def fmt(v):
        if v is None:
            return "–"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = [
        f"# Controller comparison: {robot.config.name}, {source}",
        "",
        "| controller | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for c, m in rows.items():
        lines.append(f"| {c} | " + " | ".join(fmt(m.get(k)) for k in cols) + " |")
    out.mkdir(parents=True, exist_ok=True)
    from wbc.plots import plot_compare

    plot_compare(out, {c: out / c for c in rows}, {c: m.get("fall_time_s") for c, m in rows.items()})
    lines += ["", "![ZMP margin, base tilt and tracking error per controller](compare.png)"]
    table = "\n".join(lines) + "\n"
    (out / "compare.md").write_text(table)
    (out / "compare.json").write_text(
        dumps({c: {k: m.get(k) for k in METRIC_KEYS} for c, m in rows.items()}, indent=2)
    )
    return table
