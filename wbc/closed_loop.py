"""The closed loop: one control tick shared by imitation runs, the live loop and learning.

`ClosedLoop.tick(robot_state, sample) -> Command` runs, in this order:

1. kinematics of the commanded configuration q_cmd (the controller works on it, as on a position-controlled
   robot; `KinematicState.update` is the tick's one pinocchio pass);
2. measure: the ZMP of Eq. 1 from the sole pressure sensors (at the sensor points the robot state reports,
   a simulator's; else at those of the commanded kinematics), the measured support polygon of the loaded
   soles, the CoG;
3. support decision (`wbc.balance.Stepper`, only for a motion with planned single supports);
4. balance: the landed sole's new hold, the stabilizer's CoG correction (`wbc.balance.stabilizers`) and, in
   double support, both holds after soles that slid together on the floor (`wbc.balance.SoleFollower`);
5. controller (`QPController`, `AnalyticController`, or none: `direct` copies θ_K), its θ̇ integrated into
   q_cmd;
6. command limits: joint position limits (the live loop adds the step and velocity limits), then the
   servo-target offsets of the stabilizers, which the commanded model does not see.

The tick logs one `RunLog` record; the robot state of the next tick completes it with the measured q and
CoG that the command produced (`finish` completes the last one).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from wbc.balance import (
    PHASES,
    AnkleDamping,
    CoGStabilizer,
    MeasuredPolygon,
    ServoDeflection,
    SoleFollower,
    StabilizerConfig,
    Stepper,
    SteppingConfig,
    SupportPreview,
)
from wbc.balance import polygon as polygon_kernels
from wbc.balance.contact_wrench import TorqueWrenchEstimator
from wbc.balance.preview import human_swing, kick_supports
from wbc.balance.support import LivePlan, runs_bounds
from wbc.choices import CONTROLLERS
from wbc.config import SIDES
from wbc.controller import QPConfig, QPController
from wbc.errors import ConfigError
from wbc.metrics import RunLog
from wbc.model import RobotModel
from wbc.reference import AnalyticConfig, AnalyticController, Reference
from wbc.state import FootReading, KinematicState, RobotState

log = logging.getLogger(__name__)

GRAVITY = 9.81
_NAN2 = np.full(2, np.nan)
_NAN3 = np.full(3, np.nan)
ZMP_SOURCES = ("sensors", "torques")
_ZERO3 = np.zeros(3)


@dataclass
class ImitationConfig:
    """Options of a closed-loop run. Times [s], rates [Hz]; why each default is what it is, with the
    measurements: CHANGELOG and `benchmarks/walking.py`.

    `pelvis_upright`: an upright-pelvis task (base roll and pitch at zero) at the balance level of both
    controllers (not in the paper: without it the legs' null-space imitation tilts the pelvis and fast arm
    motions tip the robot over). `upper_cog_rows`: Eq. 14's upper-body CoG rows, horizontal only (2) in
    closed loop (with all 3 the arms chase the height regulator). `analytic_damping`: the analytic
    controller's pseudoinverse damping μ (its legs' J̃ is square with the pelvis rows and turns singular as
    a knee straightens). `qp_stack`: the QP controllers' stack when `qp` is not given: "eq19" (the λ level
    of Eqs. 14 and 19) or "eq13" (Section II alone: imitation in the null space of balance); None (the
    default, `resolved_qp_stack`) takes eq19 under `qp` and eq13 under `qp-strict`, whose strict hierarchy falls
    with the λ level (TALOS on the default motion, the G1 on cmu-13_26.bvh at 9.38 s: see the CHANGELOG).
    `swing_leg_weight`: the QP's swing-leg imitation weight, below the upright pelvis.
    `min_cog_height`: the CoG height target's floor, a fraction of the nominal pose's.
    `end_hold_seconds`: after the motion the controller holds its last frame this long (not logged), and a
    fall then is a fall of the run. `zmp_source`: the measured ZMP from the sole pressure sensors
    ("sensors") or from the joint torques and the model ("torques", `wbc.balance.contact_wrench`, for a
    robot without sole sensors: the state must carry `tau`).
    """

    controller: str = "qp"
    rate: float = 500.0
    physics_dt: float = 0.002
    seconds: float | None = None  # truncate the motion
    settle_seconds: float = 0.5  # blend from the nominal pose to the first θ_K before the motion starts
    # [rad/s] the blend's peak joint rate at most: a first frame far from the nominal pose takes longer
    # (`settle_ticks`); inf: `settle_seconds` whatever the distance
    settle_rate: float = 2.5
    fall_height_fraction: float = 0.6  # fell when the base is below this fraction of its start height
    fall_tilt_deg: float = 45.0  # or the base tilts more than this [deg]
    stop_on_fall: bool = True
    end_hold_seconds: float = 1.0
    video: bool = False
    video_fps: int = 25
    video_size: tuple[int, int] = (1280, 720)
    video_overlays: bool = True  # the ZMP, the support polygon, the human skeleton and the text
    # the robot's meshes in the video, decimated to this fraction of their faces (software OpenGL's cost)
    video_mesh_fraction: float = 0.1
    video_samples: int = 0  # the video's multisampling (software OpenGL rasterizes every sample)
    qp: QPConfig | None = None
    analytic: AnalyticConfig | None = None
    pelvis_upright: bool = True
    upper_cog_rows: int = 2
    analytic_damping: float = 0.02
    qp_stack: str | None = None
    swing_leg_weight: float = 1.0
    min_cog_height: float = 0.7
    stepping: SteppingConfig = field(default_factory=SteppingConfig)
    stabilizer: StabilizerConfig = field(default_factory=StabilizerConfig)
    zmp_source: str = "sensors"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0.0):
            raise ConfigError(
                f"seconds must be a finite number > 0 (or None for the whole motion), got {self.seconds}"
            )
        if not (math.isfinite(self.settle_seconds) and self.settle_seconds >= 0.0):
            raise ConfigError(f"settle_seconds must be a finite number >= 0, got {self.settle_seconds}")
        if not (self.settle_rate > 0.0):  # (inf allowed: no bound)
            raise ConfigError(f"settle_rate must be > 0 [rad/s] (inf: no bound), got {self.settle_rate}")
        if self.zmp_source not in ZMP_SOURCES:
            raise ConfigError(f"unknown zmp_source {self.zmp_source!r}; valid: {', '.join(ZMP_SOURCES)}")
        if self.qp_stack not in (None, "eq19", "eq13"):
            raise ConfigError(
                f"unknown qp_stack {self.qp_stack!r}; valid: eq19, eq13 (or None: per controller)"
            )
        steps = round(1.0 / (self.rate * self.physics_dt))
        if steps < 1 or abs(steps * self.physics_dt * self.rate - 1.0) > 1e-9:
            raise ConfigError(
                f"the control period 1/{self.rate} s must be a whole number of physics steps of {self.physics_dt} s"
            )

    @property
    def resolved_qp_stack(self) -> str:
        """The QP stack the run uses: `qp_stack`, or by default eq13 under qp-strict and eq19 otherwise."""
        if self.qp_stack is not None:
            return self.qp_stack
        return "eq13" if self.controller == "qp-strict" else "eq19"


def settle_ticks(cfg: ImitationConfig, theta_from: np.ndarray, theta_to: np.ndarray) -> int:
    """The settle's length in control ticks: `settle_seconds`, or longer so that the cosine blend from
    `theta_from` to `theta_to` (nj,) [rad] moves no joint faster than `settle_rate` (its peak rate is
    π/2 · |Δθ| / T)."""
    reach = float(np.max(np.abs(np.asarray(theta_to) - np.asarray(theta_from)), initial=0.0))
    seconds = max(cfg.settle_seconds, 0.5 * math.pi * reach / cfg.settle_rate)
    return math.ceil(seconds * cfg.rate - 1e-9)


def with_options(cfg: ImitationConfig, options: dict[str, Any]) -> ImitationConfig:
    """A copy of `cfg` with `options` set: field names of `ImitationConfig`, or dotted names of its nested
    configs (``stepping.swing_height``, ``stabilizer.zmp_admittance``)."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    fields = {f.name for f in dataclasses.fields(ImitationConfig)}
    for key, value in options.items():
        head, _, rest = key.partition(".")
        if head not in fields:
            raise ConfigError(
                f"unknown option {key!r}; valid: {', '.join(sorted(fields))} (nested: stepping.*, stabilizer.*)"
            )
        if rest:
            sub = _nested_config(cfg, head)
            if not dataclasses.is_dataclass(sub) or rest not in {f.name for f in dataclasses.fields(sub)}:
                valid = (
                    sorted(f.name for f in dataclasses.fields(sub)) if dataclasses.is_dataclass(sub) else []
                )
                raise ConfigError(f"unknown option {key!r}; valid {head}.*: {', '.join(valid) or 'none'}")
            nested.setdefault(head, {})[rest] = value
        else:
            top[key] = value
    cfg = dataclasses.replace(cfg, **top)  # first: a nested config left unset follows them (`qp_stack`)
    replaced = {
        head: dataclasses.replace(_nested_config(cfg, head), **values) for head, values in nested.items()
    }
    return dataclasses.replace(cfg, **replaced)


def _nested_config(cfg: ImitationConfig, head: str) -> Any:
    """`cfg.<head>`; for `qp` and `analytic` when unset, the config the run would use (`make_controller`)."""
    sub = getattr(cfg, head)
    if sub is None and head == "qp":
        return QPConfig(stack=cfg.resolved_qp_stack)
    if sub is None and head == "analytic":
        return AnalyticConfig(damping=cfg.analytic_damping)
    return sub


def make_controller(robot: RobotModel, cfg: ImitationConfig) -> QPController | AnalyticController | None:
    """The controller `cfg.controller` names (None for `direct`), with the run's options applied to copies
    of `cfg.qp` / `cfg.analytic` (the caller's config is not changed)."""
    dt = 1.0 / cfg.rate
    if cfg.controller in ("qp", "qp-strict"):
        qp = dataclasses.replace(
            _nested_config(cfg, "qp"),
            mode="strict" if cfg.controller == "qp-strict" else "weighted",
            dt=dt,
            pelvis_upright=cfg.pelvis_upright,
            upper_cog_rows=cfg.upper_cog_rows,
            w_swing=cfg.swing_leg_weight,
        )
        if qp.w_angular_momentum is None and cfg.stepping.balance_plan == "preview":
            qp = dataclasses.replace(qp, w_angular_momentum=0.0)  # (see QPConfig.w_angular_momentum)
        if qp.lambda_lead is None and cfg.stepping.balance_plan == "preview":
            qp = dataclasses.replace(qp, lambda_lead=0.0)  # (see QPConfig.lambda_lead)
        return QPController(robot, qp)
    if cfg.controller in ("analytic", "analytic-eq19"):
        an = dataclasses.replace(
            _nested_config(cfg, "analytic"),
            mode="eq19" if cfg.controller == "analytic-eq19" else "eq15",
            dt=dt,
            pelvis_upright=cfg.pelvis_upright,
            upper_cog_rows=cfg.upper_cog_rows,
        )
        return AnalyticController(robot, an)
    return None


#: after a kick, the balance weight returns to its own over this long [s] (`SteppingConfig.kick_balance_weight`)
KICK_WEIGHT_RELEASE_SECONDS = 1.0


@dataclass
class MotionSample:
    """What the loop imitates this tick: θ_K, θ̇_K (nj,) [rad, rad/s] and the CoG height target [m].

    `index`: the sample's index in the support plan (None: no support decision, double support). `settling`:
    the blend from the nominal pose before the motion (no decision, stabilizers idle, not logged). `tail`:
    the hold after the motion (the last support kept, zero rates, not logged). `t_run`, `t_motion`: the run
    clock and the motion time played [s], for the log."""

    theta_K: np.ndarray
    theta_dot_K: np.ndarray
    height: float | None
    index: int | None = None
    settling: bool = False
    tail: bool = False
    t_run: float = 0.0
    t_motion: float = 0.0


@dataclass
class Command:
    """The tick's output: servo position targets and velocity targets (nj,) [rad, rad/s]; `hold`: the motion
    sample must be played again (the robot waits for a weight shift or a touch-down); `phase` the support
    phase code the controller ran in (`wbc.balance.PHASES`)."""

    theta: np.ndarray
    theta_dot: np.ndarray
    hold: bool
    phase: int


class CommandLimiter:
    """Clamps every command: θ to [q_lower, q_upper], the step from the previous θ to ±v_max·dt, θ̇ to
    ±v_max (joints with no finite positive velocity limit are not rate-limited). Counts the clamped
    commands and logs the first one."""

    def __init__(self, robot: RobotModel, dt: float) -> None:
        self.lower, self.upper = robot.q_lower.copy(), robot.q_upper.copy()
        vmax = np.asarray(robot.v_max, dtype=float)
        self.v_max = np.where(np.isfinite(vmax) & (vmax > 0), vmax, np.inf)
        self.dt = dt
        self.prev: np.ndarray | None = None
        self.clamped = {"position": 0, "step": 0, "velocity": 0}
        self._warned = False
        self.names = robot.joint_names

    def reset(self, theta: np.ndarray) -> None:
        self.prev = np.clip(theta, self.lower, self.upper)

    def __call__(self, theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        th = np.clip(theta, self.lower, self.upper)
        hit_pos = bool(np.any(th != theta))
        hit_step = False
        if self.prev is not None:
            lim = self.v_max * self.dt
            stepped = np.clip(th, self.prev - lim, self.prev + lim)
            hit_step = bool(np.any(stepped != th))
            th = stepped
        thd = np.clip(theta_dot, -self.v_max, self.v_max)
        hit_vel = bool(np.any(thd != theta_dot))
        if hit_pos or hit_step or hit_vel:
            self.clamped["position"] += hit_pos
            self.clamped["step"] += hit_step
            self.clamped["velocity"] += hit_vel
            if not self._warned:
                self._warned = True
                bad = np.flatnonzero((th != theta) | (thd != theta_dot))
                log.warning(
                    "command clamped to the joint position/velocity limits (%s); counted in metrics "
                    "'commands_clamped'",
                    ", ".join(self.names[i] for i in bad[:6]),
                )
        self.prev = th
        return th, thd


class ClosedLoop:
    """One closed loop over a robot (see the module docstring for the tick's order).

    `phase`, `times` (N,): the human's support phases at the control rate and their times [s] (None: a
    motion without a plan, e.g. a live stream: double support throughout). `limiter`: the live loop's
    `CommandLimiter` (step and velocity limits too); without it θ is clamped to the position limits.
    `theta` (N, nj): the motion's θ_K at the same samples, for the preview of where the soles will land
    (`SteppingConfig.balance_plan` "preview"; without it the swing soles are assumed to land where they
    lifted). `plan`: a `wbc.balance.support.LivePlan` instead of `phase` and `times`, the plan of a stream
    that grows as it comes in (the live loop's look-ahead; the reactive balance plan). Built once;
    `reset(q_cmd)` starts it from a commanded configuration.
    """

    def __init__(
        self,
        robot: RobotModel,
        cfg: ImitationConfig,
        phase: np.ndarray | None = None,
        times: np.ndarray | None = None,
        limiter: CommandLimiter | None = None,
        theta: np.ndarray | None = None,
        plan: LivePlan | None = None,
    ) -> None:
        self.robot, self.cfg = robot, cfg
        self.dt = 1.0 / cfg.rate
        self.controller = make_controller(robot, cfg)
        self.kin = KinematicState(robot)
        self.limiter = limiter
        controller = self.controller
        self.stepper: Stepper | None = None
        if plan is not None and cfg.stepping.balance_plan == "preview":
            raise ConfigError(
                "a support plan that grows with a stream takes the 'reactive' balance plan; got "
                "stepping.balance_plan 'preview' (its preview needs the whole plan in advance)"
            )
        self._pace = cfg.stepping.single_support_pace
        self._pace_clock = 0.0  # the motion clock's fraction of a sample in a slowed single support
        if plan is not None and self._pace < 1.0:
            raise ConfigError(
                f"stepping.single_support_pace {self._pace} < 1 plays the motion slower than it comes: a stream's "
                "plan (the live loop) takes 1"
            )
        if self._pace < 1.0 and cfg.stepping.balance_plan == "preview":
            raise ConfigError(
                f"stepping.single_support_pace {self._pace} < 1 takes the 'reactive' balance plan; the 'preview' "
                "plan's ZMP reference runs on the human's clock"
            )
        if plan is not None or (phase is not None and times is not None):
            stepper = Stepper(
                cfg.stepping,
                robot,
                np.zeros(1, dtype=int) if plan is not None else np.asarray(phase),
                np.zeros(1) if plan is not None else np.asarray(times),
                cfg.rate,
                waits_lift=controller is not None,
                swing_task=controller is not None and controller.swing_sole_task,
            )
            if plan is not None:
                stepper.follow(plan)
                self.stepper = stepper
            elif np.any(stepper.planned):  # (no planned step: double support, no decision's cost)
                self.stepper = stepper
        stepping = self.stepper is not None
        self.preview: SupportPreview | None = None
        balance = getattr(controller, "balance", None)
        if self.stepper is not None and cfg.stepping.balance_plan == "preview" and balance is not None:
            self.preview = SupportPreview(
                robot,
                self.stepper.planned,
                np.zeros((0, robot.nj)) if theta is None else np.asarray(theta),
                cfg.rate,
                max(1, int(round(balance.config.preview_seconds * cfg.rate))),
                cfg.stepping.zmp_transition_seconds,
                cfg.stepping.max_step_length,
                cfg.stepping.max_step_out,
            )
        # reactive steps of a QP controller: the human's swing sole height above the stance sole, per sample of
        # the recording, or (a stream's plan: no θ_K ahead of time) from each single-support tick's θ_K
        self._swing_human: np.ndarray | None = None
        self._swing_data = None
        # kicks (`SteppingConfig`, offline): where the swing follows the human's, at what pace, balance weighted how
        self._kick: np.ndarray | None = None
        kick_follow, kick_pace, kick_weight = cfg.stepping.kick_options(robot)
        follows = cfg.stepping.follows_human(robot)
        planned = self.stepper.planned if self.stepper is not None else None
        reactive_qp = self.preview is None and isinstance(controller, QPController) and planned is not None
        swing = None  # the human's swing sole over the planned single supports (`human_swing`), once
        if reactive_qp and planned is not None and theta is not None and (follows or kick_follow):
            swing = human_swing(robot, planned, np.asarray(theta))
        if swing is not None and planned is not None and kick_follow:
            kick = kick_supports(
                robot,
                planned,
                np.asarray(theta),
                cfg.rate,
                cfg.stepping.swing_height,
                cfg.stepping.kick_max_step,
                swing=swing,
            )
            self._kick = kick if kick.any() else None
        if reactive_qp and follows:
            if swing is not None:
                self._swing_human = swing[:, 2]
            elif plan is not None:
                self._swing_data = robot.model.createData()
        elif swing is not None and self._kick is not None:  # only the kicks' swings follow the human's
            self._swing_human = np.where(self._kick, swing[:, 2], np.nan)
        self._kick_pace = kick_pace if self._kick is not None else 1.0
        # a kick's episode (the double support before it, from the previous single support or the motion's
        # start, and the kick): the balance weight times kick_balance_weight, to the end of the recentring after
        # it, then back to its own over KICK_WEIGHT_RELEASE_SECONDS
        self._kick_weight = kick_weight if self._kick is not None else 1.0
        self._kick_episode: np.ndarray | None = None
        if self._kick is not None and self._kick_weight != 1.0 and planned is not None:
            episode = self._kick.copy()
            first, _ = runs_bounds(planned)
            for a in np.flatnonzero(np.diff(np.r_[0, self._kick.astype(int)]) == 1).tolist():
                if a > 0 and planned[a - 1] == 0:
                    episode[first[a - 1] : a] = True
            self._kick_episode = episode
        self._kick_on = False
        self._balance_w = 1.0  # this tick's factor on the balance task's weight
        self._anchored = False
        self._swing_lift: tuple[str, Any] | None = None  # (side, pose) of the swing sole at its lift
        st = cfg.stabilizer
        self._dcm_always = st.dcm_always(cfg.controller)
        self._ankle_always = st.ankle_always(cfg.controller)
        self.deflection = (
            ServoDeflection(robot, st.deflection_roles)
            if st.deflection_roles and controller is not None
            else None
        )
        self.stabilizer = (
            CoGStabilizer(
                robot,
                st.dcm_gain,
                st.admittance(cfg.controller),
                st.dcm_max_offset,
                st.dcm_leak,
                zmp_cutoff=st.dcm_zmp_cutoff,
            )
            if st.zmp_admittance > 0.0 and controller is not None and (stepping or self._dcm_always)
            else None
        )
        self.follower = (
            SoleFollower(
                robot,
                self.dt,
                st.sole_follow_tau,
                st.sole_follow_share,
                st.sole_follow_tilt_deg,
                st.sole_follow_deadband,
                st.sole_follow_deadband_deg,
            )
            if st.sole_follow_tau > 0.0 and controller is not None
            else None
        )
        gain_step, gain_both = st.ankle_gain(True), st.ankle_gain(False)
        self.ankle = (
            AnkleDamping(robot, gain_step, st.ankle_deadband, gain_both_feet=gain_both)
            if max(gain_step, gain_both) > 0.0 and controller is not None and (stepping or self._ankle_always)
            else None
        )
        self.balance = getattr(controller, "balance", None)
        self.measured = MeasuredPolygon()
        if self.measured.compiled:
            polygon_kernels.warm_up()
        self.wrench = TorqueWrenchEstimator(robot) if cfg.zmp_source == "torques" else None
        self.min_force = 0.02 * robot.mass * GRAVITY
        self.total_force = robot.mass * GRAVITY  # the last tick's measured load on both soles [N]
        self._loads = (0.0, 0.0)  # the last tick's measured load on each sole [N]
        self.runlog = RunLog()
        if self.stepper is not None:
            self.runlog.steps = self.stepper.steps
            planned = self.stepper.planned != 0
            self.runlog.steps_planned = int(np.count_nonzero(np.diff(np.r_[0, planned].astype(int)) == 1))
        self.q_cmd = robot.q_nominal.copy()
        self.code = 0
        self.info: dict[str, Any] = {}
        self._com_prev: np.ndarray | None = None
        self._com_vel = np.zeros(3)
        self._pending = False  # the last record waits for the measured q and CoG
        self._unlogged: tuple | None = None  # the last tick's record, until `log_tick` writes it
        self._zero = np.zeros(robot.nj)
        self._cog_cmd = _NAN3
        self._zmp_sensors: np.ndarray | None = None  # zmp_source "torques" on a simulator

    # -- set-up ------------------------------------------------------------------------------------

    def reset(self, q_cmd: np.ndarray) -> None:
        """Start from the commanded configuration q_cmd (nq,)."""
        self.q_cmd = np.array(q_cmd, dtype=float)
        self._pace_clock = 0.0
        if self.limiter is not None:
            self.limiter.reset(self.q_cmd[7:])

    def measured_q(self, rs: RobotState) -> np.ndarray:
        """The measured configuration (nq,): encoders, the IMU's orientation and the base position where the
        robot knows it (else the commanded one)."""
        q = np.empty(self.robot.nq)
        q[:3] = self.q_cmd[:3] if rs.p_world_base is None else rs.p_world_base
        quat = rs.quat_wxyz
        q[3:6] = quat[1:4]
        q[6] = quat[0]
        q[7:] = rs.theta
        return q

    # -- the tick ------------------------------------------------------------------------------------

    def _measure(self, rs: RobotState) -> tuple[list[FootReading], np.ndarray | None, list[str], np.ndarray]:
        """Feet readings [left, right], the ZMP (Eq. 1) (2,) or None, the loaded sides, the points (2, 4, 3)."""
        if rs.sensor_points is not None:
            points = rs.sensor_points
        else:
            points = np.stack([self.kin.sole_sensors_world(s) for s in SIDES])
        if self.wrench is not None:
            if rs.tau is None:
                raise ConfigError(
                    "zmp_source 'torques': the robot state carries no joint torques (tau); this robot link "
                    "reports none, use zmp_source 'sensors'"
                )
            forces = self.wrench.estimate(
                rs.theta,
                rs.quat_wxyz,
                rs.tau,
                theta_dot=rs.theta_dot,
                gyro=rs.gyro,
                theta_ddot=rs.theta_ddot,
                accel=rs.accel,
                t=rs.t,
            ).reshape(8)
            if rs.sensor_points is not None:  # a simulator's sensors: their ZMP is logged beside the estimate
                f_s = rs.forces.reshape(8)
                total_s = float(f_s.sum())
                self._zmp_sensors = _NAN2 if total_s <= 1e-6 else f_s @ points.reshape(8, 3)[:, :2] / total_s
        else:
            forces = rs.forces.reshape(8)
        pts = points.reshape(8, 3)
        f = forces.tolist()
        loads = self._loads = (f[0] + f[1] + f[2] + f[3], f[4] + f[5] + f[6] + f[7])
        total = loads[0] + loads[1]
        self.total_force = total
        zmp = None if total <= 1e-6 else forces @ pts[:, :2] / total
        loaded = [s for s, load in zip(SIDES, loads, strict=True) if load > self.min_force]
        feet = [FootReading(forces[:4], pts[:4]), FootReading(forces[4:], pts[4:])]
        return feet, zmp, loaded, points

    def _complete(self, rs: RobotState, q_meas: np.ndarray | None = None) -> None:
        """The pending record's measured q and CoG: the state its command produced."""
        self.log_tick()
        if self._pending:
            log_ = self.runlog
            log_.q.append(self.measured_q(rs) if q_meas is None else q_meas)
            log_.cog.append(rs.p_world_com if rs.p_world_com is not None else self._cog_cmd)
            self._pending = False

    def tick(self, rs: RobotState, sample: MotionSample) -> Command:
        """One control tick on the robot state `rs` for the motion sample (see the module docstring)."""
        q_meas = self.measured_q(rs)
        self._complete(rs, q_meas)
        robot, controller, stepper = self.robot, self.controller, self.stepper
        dt = self.dt
        kin = self.kin
        t0 = time.perf_counter()
        if controller is not None or rs.sensor_points is None:
            kin.update(self.q_cmd)  # 1. kinematics of the commanded configuration
        t_kin = time.perf_counter() - t0
        # 2. measure
        feet, zmp, loaded, points = self._measure(rs)
        polygon = self.measured.update_sides(loaded, points, zmp)
        com = rs.p_world_com if rs.p_world_com is not None else kin.p_world_com.copy()
        if stepper is not None:  # (the CoG velocity is used only to decide a lift)
            prev = self._com_prev
            self._com_vel += (np.zeros(3) if prev is None else (com - prev) / dt - self._com_vel) * min(
                dt / 0.01, 1.0
            )
            self._com_prev = com
        # 3. support decision
        shift_to, swing_height, hold = None, None, sample.tail
        if not sample.tail:
            self.code = 0
        if stepper is not None and not sample.settling and not sample.tail and sample.index is not None:
            stab = self.stabilizer
            measured_cog = None
            if stab is not None and stab.running and stab.z_m is not None:
                measured_cog = (stab.c_m, stab.xi_m, stab.z_m)
            self.code, shift_to, swing_height, hold = stepper.decide(
                sample.index, feet, zmp, com, self._com_vel, kin, len(self.runlog.t), measured_cog
            )
        code = self.code
        active = stepper is not None and stepper.active
        # a slowed single support (`SteppingConfig.single_support_pace`): each sample played 1/pace times
        pace, pace_hold = 1.0, False
        kick = (
            self._kick is not None
            and code != 0
            and sample.index is not None
            and bool(self._kick[sample.index])
        )
        slow = min(self._pace, self._kick_pace) if kick else self._pace
        if slow < 1.0 and code != 0 and not hold and not sample.settling and not sample.tail:
            pace = slow
            self._pace_clock += pace
            if self._pace_clock < 1.0 - 1e-9:
                pace_hold = True
            else:
                self._pace_clock -= 1.0
        elif code == 0:
            self._pace_clock = 0.0
        if self._kick_episode is not None:
            at = 0 if sample.settling or sample.index is None else sample.index
            episode = bool(self._kick_episode[at]) and not sample.tail
            self._kick_on = episode or (self._kick_on and active)
            top = self._kick_weight
            self._balance_w = (
                top
                if self._kick_on
                else max(1.0, self._balance_w - (top - 1.0) * dt / KICK_WEIGHT_RELEASE_SECONDS)
            )
        t1 = time.perf_counter()
        q_cmd = self.q_cmd
        th_K, thd_K = sample.theta_K, sample.theta_dot_K
        if controller is None:  # direct: θ_K copied to the servos
            q_cmd[7:] = th_K
            theta_dot = np.asarray(thd_K, dtype=float)
        else:
            # 4. balance: the landed sole's new hold, the stabilizer's CoG correction
            contact = stepper.level(feet, controller.contact_targets()) if stepper is not None else None
            offset = rate = None
            stab = self.stabilizer
            measured = None  # the soles' placements at q_meas, when the stabilizer computed them this tick
            if stab is not None:
                engaged = not sample.settling and (self._dcm_always or active)
                if engaged or stab.running:  # (idle: no cost)
                    offset, rate = stab.update(
                        q_meas,
                        kin,
                        feet,
                        controller.balance,
                        controller.support_polygon,
                        dt,
                        engaged,
                    )
                    measured = stab.measured_soles()
            holds = None
            follower = self.follower
            if follower is not None:
                if code == 0 and contact is None and not sample.settling and rs.p_world_base is not None:
                    holds = follower.update(q_meas, measured, controller.hold_views(), self._loads)
                else:  # (out of double support, or a hold moved by the stepper: the offsets are taken anew)
                    follower.forget()
            zwin, swing_target = None, None
            pv = self.preview
            if pv is not None and sample.index is not None and not sample.settling:
                if not self._anchored or stepper.touched:  # type: ignore[union-attr]
                    pv.anchor(sample.index, {s: kin.T_world_sole(s) for s in SIDES})
                    self._anchored = True
                # the swing sole not down at the end of its single support: the plan waits with the motion
                zwin = (
                    pv.p_ref[sample.index : sample.index + 1]
                    if hold and code != 0
                    else pv.window(sample.index)
                )
                if code != 0 and swing_height is not None:
                    stance, swing = PHASES[code], SIDES[2 - code]
                    if self._swing_lift is None or self._swing_lift[0] != swing:
                        self._swing_lift = (swing, kin.T_world_sole(swing).copy())
                    swing_target = pv.swing_target(
                        sample.index,
                        controller.contact_targets()[stance],
                        self._swing_lift[1],
                        stepper.swing_progress,  # type: ignore[union-attr]
                    )
                    if swing_target is not None and hold:  # (not down at the end: it descends, see Stepper)
                        p_down = swing_target.translation.copy()
                        p_down[2] = swing_height
                        swing_target = pin.SE3(swing_target.rotation, p_down)
                else:
                    self._swing_lift = None
            swing_human = None
            if (
                (self._swing_human is not None or self._swing_data is not None)
                and stepper is not None
                and sample.index is not None
                and code != 0
                and swing_height is not None
                and not hold
            ):
                if self._swing_human is not None:
                    rel = float(self._swing_human[sample.index])  # (NaN: a step whose swing does not follow)
                else:
                    codes = np.array([code])
                    theta_now = np.asarray(th_K, dtype=float)[None]
                    rel = float(human_swing(robot, codes, theta_now, data=self._swing_data)[0, 2])
                left = (
                    (int(stepper.last[sample.index]) - sample.index) * stepper.dt / pace
                )  # [s] of the single support, on the run clock
                if math.isfinite(rel):
                    rel = min(rel, stepper.cfg.swing_follow_land_speed * max(left, 0.0))
                    stance_z = float(controller.contact_targets()[PHASES[code]].translation[2])
                    swing_human = stance_z + max(rel, 0.0)
            # 5. controller
            ref = Reference(
                theta_K=th_K,
                theta_dot_K=self._zero if hold else (thd_K if pace == 1.0 else pace * np.asarray(thd_K)),
                support=PHASES[code],
                zmp=zmp,
                height=sample.height,
                shift_to=shift_to,
                swing_height=swing_height,
                swing_clear=stepper.clearing if stepper is not None else 0.0,
                cog_offset=offset,
                cog_offset_rate=rate,
                contact_target=contact,
                sole_holds=holds,
                zmp_preview=zwin,
                swing_target=swing_target,
                swing_human=swing_human,
                balance_weight=self._balance_w,
            )
            v = controller.step(kin, ref)
            q_cmd = robot.integrate(q_cmd, v, dt)
            theta_dot = v[6:]
        tick_us = (t_kin + time.perf_counter() - t1) * 1e6
        # 6. command limits, then the stabilizers' servo offsets (the commanded model does not see them)
        if self.limiter is not None:
            q_cmd[7:], theta_dot = self.limiter(q_cmd[7:], theta_dot)
        else:  # (in place; np.clip costs more)
            theta_cmd = q_cmd[7:]
            np.minimum(np.maximum(theta_cmd, robot.q_lower, out=theta_cmd), robot.q_upper, out=theta_cmd)
        self.q_cmd = q_cmd
        target = q_cmd[7:]
        if self.deflection is not None and active:
            target = np.clip(target + self.deflection.offsets(q_meas, feet), robot.q_lower, robot.q_upper)
        if self.ankle is not None:
            engaged = active or (self._ankle_always and not sample.settling)
            if engaged or self.ankle.active:
                # (a new array: q_cmd is left alone)
                target = target + self.ankle.offsets(feet, dt, engaged, active)
                np.minimum(np.maximum(target, robot.q_lower, out=target), robot.q_upper, out=target)
        if stepper is not None and not sample.settling and not sample.tail:
            stepper.wait = stepper.wait + dt if hold else 0.0
        self.info = controller.info if controller is not None else {}
        if rs.p_world_com is None:  # (a robot that does not know its CoG: the record logs the commanded one)
            self._cog_cmd = kin.p_world_com.copy()
        if not sample.settling and not sample.tail:
            self._unlogged = (sample, zmp, polygon, points, code, tick_us)
        return Command(target, theta_dot, hold or pace_hold, code)

    def log_tick(self) -> None:
        """Write the last tick's record into the run log. A driver calls it after sending the command, so that
        logging does not delay the command; the next tick (or `finish`) does it otherwise."""
        if self._unlogged is not None:
            self._record(*self._unlogged)
            self._unlogged = None

    def _record(self, sample: MotionSample, zmp, polygon, points, code: int, tick_us: float) -> None:
        log_ = self.runlog
        balance, stab = self.balance, self.stabilizer
        log_.t.append(sample.t_run)
        log_.t_motion.append(sample.t_motion)
        log_.q_cmd.append(self.q_cmd.copy())
        log_.theta_K.append(np.array(sample.theta_K, dtype=float))
        log_.theta_dot_K.append(np.array(sample.theta_dot_K, dtype=float))
        log_.zmp.append(_NAN2 if zmp is None else zmp)
        if self._zmp_sensors is not None:
            log_.zmp_sensors.append(self._zmp_sensors)
        # (the balance reference's and the compiled stabilizer's arrays are written in place)
        log_.cog_ref.append(balance.p.copy() if balance is not None else _NAN3)
        log_.cog_offset.append(stab.offset.copy() if stab is not None else _ZERO3)
        log_.cog_error.append(stab.error.copy() if stab is not None else _ZERO3)
        log_.lam.append(float(self.info.get("lambda", np.nan)))
        log_.phase.append(code)
        log_.margin.append(polygon.distance(zmp) if polygon is not None and zmp is not None else -np.inf)
        log_.centre.append(polygon.centre if polygon is not None else _NAN2)
        log_.polygon.append(polygon.vertices if polygon is not None else None)
        log_.sole_points.append(points)
        log_.tick_us.append(tick_us)
        self._pending = True

    def repeat(self, rs: RobotState, t_run: float) -> None:
        """Log a tick that computed nothing (the live loop holding for a stale robot state): the last
        record's reference and measurements again, tick time 0."""
        self._complete(rs)
        log_ = self.runlog
        if not log_.t:
            return
        log_.t.append(t_run)
        log_.t_motion.append(t_run)
        log_.q_cmd.append(self.q_cmd.copy())
        log_.theta_K.append(log_.theta_K[-1])
        log_.theta_dot_K.append(self._zero)
        for name in ("zmp", "cog_ref", "cog_offset", "cog_error", "lam", "phase", "margin", "centre"):
            getattr(log_, name).append(getattr(log_, name)[-1])
        if log_.zmp_sensors:
            log_.zmp_sensors.append(log_.zmp_sensors[-1])
        log_.polygon.append(log_.polygon[-1])
        log_.sole_points.append(log_.sole_points[-1])
        log_.tick_us.append(0.0)
        self._cog_cmd = self.kin.p_world_com.copy()
        self._pending = True

    def finish(self, rs: RobotState | None) -> RunLog:
        """Complete the last record with the final robot state and the log's derived columns."""
        self.log_tick()
        if rs is not None:
            self._complete(rs)
        elif self._pending:  # no state after the last command: its record is dropped
            for name in (
                "t", "t_motion", "q_cmd", "theta_K", "theta_dot_K", "zmp", "cog_ref", "cog_offset",
                "cog_error", "lam", "phase", "margin", "centre", "polygon", "sole_points", "tick_us",
            ):  # fmt: skip
                getattr(self.runlog, name).pop()
            if len(self.runlog.zmp_sensors) > len(self.runlog.t):
                self.runlog.zmp_sensors.pop()
            self._pending = False
        self.runlog.finish(self.cfg.rate)
        return self.runlog


def hold_pose(robot: RobotModel, theta: np.ndarray) -> np.ndarray:
    """q (nq,) standing at joint angles θ (nj,) clamped into the joint range (the live loop's start)."""
    return robot.standing(np.clip(theta, robot.q_lower, robot.q_upper))


__all__ = [
    "CONTROLLERS",
    "ClosedLoop",
    "Command",
    "CommandLimiter",
    "ImitationConfig",
    "MotionSample",
    "hold_pose",
    "make_controller",
    "with_options",
]
