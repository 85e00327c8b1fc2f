"""The QP whole-body controller: the paper's hierarchy as weighted or strictly prioritized QP tasks.

The stack, from most to least important (levels of the strict hierarchy):

0. hard: the support feet (contacts, Eq. 10); the main foot F is eliminated exactly (Eq. 9).
1. the swing leg follows θ̇_K (single support; the note after Eq. 13). While the swing sole has a height
   target (stepping, `Reference.swing_height`), level 1 is the swing-sole task alone and the swing leg's θ̇_K
   joins the legs' imitation level (see `QPController.step`).
2. balance: the CoG task over all joints (Eqs. 8-9, 11-12), tracking the balance reference (Eqs. 3-7).
3. the λ level: the upper-body CoG task J_U θ̇_U = ẋ_CoG (3 rows, or 2 horizontal) with weight λⁿ, and the upper-body imitation
   θ̇_U = θ̇_K,U with weight 1 − λⁿ (λ from Eq. 16).
   Not in the paper, weighted mode only: the body's centroidal angular momentum damped (ω_G = 0) with
   weight λⁿ too (`QPConfig.w_angular_momentum`; 0 gives the paper's level).
4. imitation of the upper body, then 5. of the legs, θ̇ = θ̇_K = K(θ_K − θ) + θ̇_K,ref (the analytic path
   settles the upper body first and lets the legs take the rest of the balance task).

`stack="eq13"` is the paper's Section II alone: no λ level, and one imitation level over all free joints
(Eq. 13 minimizes the joint deviation jointly).

How this reproduces Eq. 14 with Eq. 19 in the unconstrained case (no bound active, strict mode):
λ → 0: level 3 is the upper-body imitation alone; with the legs able to realize any CoG velocity it is met
exactly, θ̇_U = θ̇_K,U (free imitation, N₀ = I), and the legs take x̃̇ − J̃_U θ̇_K,U with the least deviation
from θ̇_K,L: θ̇_L = J̃_L⁺(x̃̇ − J̃_U θ̇_U) + N_L θ̇_K,L. λ → 1: level 3 is the upper-body CoG task alone, so the
upper body produces ẋ_CoG itself and imitates only in the null space of J_U (level 4 gives
θ̇_U = J_U⁺ ẋ_CoG + (I − J_U⁺J_U) θ̇_K,U, Eq. 14 with N₁ = N), while the legs imitate in their own null space.
These are exactly the analytic controller's Eq. 19 solutions at λ = 0 and 1 (tested to 1e-8). Between,
the two level-3 costs are blended by λⁿ (a weighted form of the transition; it is not Eq. 15's diag(N)
scaling). In weighted mode the levels become weights w_swing ≫ w_balance ≫ w_upper ≫ w_posture, and the
solution converges to the strict one as the ratios grow. Unlike the pseudoinverse, every QP keeps the joint
position limits (as rate bounds over dt) and velocity limits.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from tasks.kinematic import CoGTask
from tasks.limits import CoGInPolygon, GravityTorqueLimits, JointPositionLimits, JointVelocityLimits
from wbc.balance import BalanceConfig, blend_lambda
from wbc.errors import ConfigError, SolverError
from wbc.model import RobotModel
from wbc.qp import MODES, QPSolver, TaskStack, check_backend
from wbc.reference import LAMBDA_LEAD, ControllerBase, Reference, check_lambda_lead, yaw_only
from wbc.state import KinematicState

log = logging.getLogger(__name__)


# the angular-momentum task's weight by default (QPConfig.w_angular_momentum; CHANGELOG: swept on the shared clips)
ANGULAR_MOMENTUM_WEIGHT = 300.0


@dataclass
class QPConfig:
    """Options of the QP controller. Gains [1/s], weights are costs on the residual (Hessian ∝ weight²)."""

    mode: str = "weighted"  # "weighted" or "strict"
    backend: str = "daqp"  # "daqp", "proxqp", "osqp" (through qpsolvers), or "placo" (weighted only)
    n: float = 3.0
    d_min: float = 0.02  # [m]
    # λ (Eq. 16) at the nearer of the measured ZMP and the ZMP this far ahead [s] (`wbc.balance.ZMPLead`, its
    # rate low-passed at lambda_lead_cutoff [Hz]): imitation yields while the ZMP heads for the edge, before a
    # sole rolls (0.15 s, under the LIPM's 0.25-0.3 s time constant; 0.05 and 0.1 s measured: CHANGELOG); 0: at
    # the measured ZMP (the paper). The swing height's yield keeps the measured ZMP's λ (it is low-passed).
    # None: LAMBDA_LEAD, and 0 under `stepping.balance_plan = "preview"` (`make_controller`: the G1's preview
    # side kick rose to an apex ratio of 0.28 with it, 0.54 without)
    lambda_lead: float | None = None
    lambda_lead_cutoff: float = 10.0
    posture_gain: float = 10.0
    cog_gain: float = 10.0
    foot_gain: float = 200.0
    dt: float = 0.002  # [s]
    damping: float = 1e-6  # on ‖v‖²
    tolerance: float = 1e-9  # passed to every backend
    shortcut: bool = True  # skip the backend when no bound is active (exact)
    # the contact and task rows by one compiled row program (tasks.program) instead of task by task (the same
    # numbers: off is for comparing)
    row_programs: bool = True
    # weighted mode: the row program, the joint-rate bounds and the QP in one compiled call (the same numbers)
    fused: bool = True
    joint_limits: bool = True
    velocity_limits: bool = True
    velocity_scale: float = 1.0
    cog_in_polygon: bool = False  # CoG ground projection kept `cog_margin` inside the polygon
    cog_margin: float = 0.01
    # the upper body's static joint torques within torque_ratio of the URDF effort limits (tasks.limits
    # .GravityTorqueLimits); not with the placo backend, which has no general inequalities
    torque_limits: bool = False
    torque_ratio: float = 0.7
    w_swing: float = 100.0
    w_swing_foot: float = 300.0
    # a planned swing's height above the clearance yields to balance as imitation does (Eq. 16), by 1 − λⁿ
    # low-passed over this time [s] (λ changes tick by tick: a goal that followed it would shake the leg); 0: never
    swing_yield_seconds: float = 0.15
    # the distance to the polygon's edge [m] at which the swing height's λ reaches 1 (its yield's Eq. 16);
    # None: the robot's `[stepping] swing_yield_d_min` (TALOS 0.015), else d_min, as imitation's
    swing_yield_d_min: float | None = None
    w_balance: float = 100.0
    w_upper: float = 10.0
    w_posture: float = 1.0
    stack: str = "eq19"  # "eq19": Eq. 14 with Eq. 19 (λ level); "eq13": Section II only
    # an upright-pelvis (roll, pitch) task at the balance level (not in the paper)
    pelvis_upright: bool = False
    pelvis_gain: float = 10.0
    upper_cog_rows: int = 3  # CoG rows of the upper-body CoG task: 3 (the paper) or 2 (horizontal)
    w_pelvis: float = 30.0
    # the body's angular momentum damped at the λ level (tasks.kinematic.AngularMomentumTask, ω_G = 0), its weight
    # × √λⁿ as the upper-body CoG task's: near the polygon's edge the imitation may not spin the body (the ZMP's
    # L̇ term); weighted mode and eq19 stack only, not with placo; 0: not in the stack. None: ANGULAR_MOMENTUM_WEIGHT,
    # and 0 under `stepping.balance_plan = "preview"` (`make_controller`: the G1 fell on 131_01 with it there)
    w_angular_momentum: float | None = None
    balance: BalanceConfig = field(default_factory=BalanceConfig)

    def __post_init__(self) -> None:
        if self.stack not in ("eq19", "eq13"):
            raise ConfigError(f"unknown QP stack {self.stack!r}; valid: eq19, eq13")
        if self.mode not in MODES:
            raise ConfigError(f"unknown QP mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        check_backend(self.backend)
        w = self.w_angular_momentum
        if w is not None and not (isinstance(w, int | float) and math.isfinite(w) and w >= 0.0):
            raise ConfigError(f"w_angular_momentum must be a number >= 0 (or None: the default), got {w!r}")
        d = self.swing_yield_d_min
        if d is not None and not (isinstance(d, int | float) and math.isfinite(d) and d >= 0.0):
            raise ConfigError(f"swing_yield_d_min must be a number >= 0 [m] (or None: d_min), got {d!r}")
        if not (math.isfinite(self.torque_ratio) and 0.0 < self.torque_ratio <= 1.0):
            raise ConfigError(f"torque_ratio must be in (0, 1], got {self.torque_ratio}")
        check_lambda_lead(
            LAMBDA_LEAD if self.lambda_lead is None else self.lambda_lead, self.lambda_lead_cutoff
        )
        if self.backend == "placo" and self.mode != "weighted":
            raise ConfigError("the placo backend has no strict priorities; use mode='weighted'")


class QPController(ControllerBase):
    """`step(state, reference) -> v` (nv,), the same signature as `AnalyticController`.

    If a QP fails (infeasible, not converged, non-finite input), the step returns zero velocity (hold the
    current posture), logs the reason once per episode and counts it in `fallback_count`. A strict-mode
    tick whose lower levels could not be solved keeps the optimum of the levels above (every bound met);
    it is logged once per episode and counted in `truncated_count`.
    """

    uses_posture = False  # its posture rows are the upper- and lower-body tasks of the stack

    def __init__(self, robot: RobotModel, config: QPConfig | None = None):
        super().__init__(robot, config or QPConfig())
        cfg = self.config
        d = cfg.swing_yield_d_min
        self._swing_d_min = robot.config.swing_yield_d_min if d is None else d  # None: λ as imitation's
        # 3 CoG rows (the paper) or the horizontal ones, as in the analytic path (see wbc.reference)
        axes = (0, 1, 2)[: cfg.upper_cog_rows]
        self.upper_cog = CoGTask(gain=cfg.cog_gain, axes=axes, joints=self.idx_upper, name="upper_cog")
        from tasks.kinematic import PostureTask

        self.upper_posture = PostureTask(
            robot, robot.config.upper_body, gain=cfg.posture_gain, name="upper_posture"
        )
        self.swing_posture = {
            side: PostureTask(
                robot, robot.config.groups[f"{side}_leg"], gain=cfg.posture_gain, name=f"swing_{side}"
            )
            for side in ("left", "right")
        }
        self.stack = TaskStack()
        if cfg.joint_limits:
            self.stack.bounds.append(JointPositionLimits(robot, cfg.dt))
        if cfg.velocity_limits:
            self.stack.bounds.append(JointVelocityLimits(robot, cfg.velocity_scale))
        if cfg.torque_limits and cfg.backend != "placo":
            self.stack.inequalities.append(GravityTorqueLimits(robot, cfg.dt, cfg.torque_ratio))
        self._polygon_constraint: CoGInPolygon | None = None
        self.e_swing = {s: self.stack.add(t, level=1, weight=0.0) for s, t in self.swing_posture.items()}
        # the swing sole's height and flatness (walking: it lands flat at z = 0), with the swing leg's posture
        from tasks.kinematic import FootContactTask

        self.swing_foot = {}
        self.e_swing_foot = {}
        for side in ("left", "right"):
            task = FootContactTask(robot, side, gain=cfg.posture_gain, log_jacobian=True)
            task.name = f"swing_foot_{side}"
            # lateral y, height z, roll and pitch of the sole (local axes); x and yaw follow the leg's θ_K
            task.set_mask(np.array([False, True, True, True, True, False]))
            self.swing_foot[side] = task
            self.e_swing_foot[side] = self.stack.add(task, level=1, weight=0.0)
        # the same with x and yaw held where the sole was at the lift, until it has cleared the floor
        # (`Reference.swing_clear`)
        self.swing_foot_clear = {}
        self.e_swing_foot_clear = {}
        for side in ("left", "right"):
            task = FootContactTask(robot, side, gain=cfg.posture_gain, log_jacobian=True)
            task.name = f"swing_clear_{side}"
            self.swing_foot_clear[side] = task
            self.e_swing_foot_clear[side] = self.stack.add(task, level=1, weight=0.0)
        self._swing_lift: dict[str, pin.SE3] = {}
        self._swing_lateral: tuple[str, float] | None = None  # (swing side, offset from the stance sole [m])
        self._swing_share = 0.0  # the planned swing's share of the human's (1 − λⁿ, low-passed)
        self._swing_off = False  # every swing entry off (double support), as `step` left them
        # the stack's hard contacts per (support, main foot)
        self._hard_contacts: dict[tuple[str, str], list] = {}
        self.e_balance = self.stack.add(self.cog, level=2, weight=cfg.w_balance)
        if self.pelvis is not None:
            self.stack.add(self.pelvis, level=2, weight=cfg.w_pelvis)
        self.e_upper_cog = self.stack.add(self.upper_cog, level=3, weight=0.0)
        self.e_angular_momentum = None
        w_am = ANGULAR_MOMENTUM_WEIGHT if cfg.w_angular_momentum is None else cfg.w_angular_momentum
        self._w_angular_momentum = float(w_am)
        if w_am > 0.0 and cfg.mode == "weighted" and cfg.stack == "eq19" and cfg.backend != "placo":
            # (not in the strict hierarchy: its held rows would take the legs' last freedom below the λ level;
            # placo has no such task)
            from tasks.kinematic import AngularMomentumTask

            self.angular_momentum = AngularMomentumTask(robot)
            self.e_angular_momentum = self.stack.add(self.angular_momentum, level=3, weight=0.0)
        self.e_upper_posture = self.stack.add(self.upper_posture, level=3, weight=cfg.w_upper)
        eq13 = cfg.stack == "eq13"
        self.lower_posture = PostureTask(
            robot, robot.config.lower_body, gain=cfg.posture_gain, name="lower_posture"
        )
        self.upper_imitation = PostureTask(
            robot, robot.config.upper_body, gain=cfg.posture_gain, name="upper_imitation"
        )
        self.e_upper_imitation = self.stack.add(self.upper_imitation, level=4, weight=cfg.w_posture)
        self.e_lower = self.stack.add(self.lower_posture, level=4 if eq13 else 5, weight=cfg.w_posture)
        if cfg.backend == "placo":
            from wbc.placo_backend import PlacoSolver

            self.solver: QPSolver | PlacoSolver = PlacoSolver(
                robot, self.stack, dt=cfg.dt, damping=cfg.damping
            )
        else:
            self.solver = QPSolver(
                self.stack,
                mode=cfg.mode,
                backend=cfg.backend,
                damping=cfg.damping,
                tolerance=cfg.tolerance,
                shortcut=cfg.shortcut,
                row_programs=cfg.row_programs,
                fused=cfg.fused,
            )
        self.fallback_count = 0
        self._fallback_logged = False
        self.truncated_count = 0
        self._truncated_logged = False

    def reset(self) -> None:
        super().reset()
        self._fallback_logged = False
        self._truncated_logged = False

    def _swing_yield(self, lam: float) -> float:
        """The share of the human's swing height above the stepper's this tick: 1 − λⁿ (Eq. 16), low-passed
        over `swing_yield_seconds` from the lift on."""
        cfg = self.config
        if cfg.swing_yield_seconds <= 0.0:
            return 1.0
        a = min(cfg.dt / cfg.swing_yield_seconds, 1.0)
        self._swing_share += a * (1.0 - lam**cfg.n - self._swing_share)
        return self._swing_share

    def _lam_swing(self, polygon) -> float:
        """λ for the swing height's yield: at the measured ZMP, reaching 1 at `swing_yield_d_min` from the edge."""
        if self._swing_d_min is None or self.zmp_distance is None:
            return self.lam_measured
        return blend_lambda(self.zmp_distance, polygon.centre_depth, self._swing_d_min)

    def step(self, state: KinematicState, ref: Reference) -> np.ndarray:
        cfg = self.config
        try:
            if not math.isfinite(state.q.dot(state.q)):  # NaN, inf (or absurd: |q| > 1e154)
                raise SolverError("the robot state q is not finite")
            polygon, _, lam = self.prepare(state, ref)
            F = self.main_foot(ref)
            stack = self.stack
            contacts = self._hard_contacts.get((ref.support, F))
            if contacts is None:  # (the main foot's task first: it is eliminated)
                sides = [F, "right" if F == "left" else "left"] if ref.support == "double" else [ref.support]
                contacts = self._hard_contacts[(ref.support, F)] = [self.contacts[s] for s in sides]
            stack.hard_contacts = contacts
            if ref.support == "double":
                self._swing_lateral = None
            swing = None if ref.support == "double" else ("left" if ref.support == "right" else "right")
            # (in double support every swing entry is off; set once, on the first such tick)
            for side, entry in () if swing is None and self._swing_off else self.e_swing.items():
                entry.weight = cfg.w_swing if side == swing else 0.0
                # With a swing-sole task the swing leg's θ̇_K goes to the legs' imitation level (strict mode; the
                # weighted QP has no levels, and its w_swing = 1 already ranks it with the imitation). Both in
                # level 1, they ask 11-12 rows of the swing leg's 6 joints; the strict hierarchy met both exactly
                # by moving the pelvis with the stance leg, and held that below: level 1 fixed the swing leg's
                # rates and the sole's rows, i.e. 5-6 of the pelvis's 6 DOF, so balance had only the waist and
                # arms. Measured (test_steps_on_the_spot's motion, eq13, first 0.25 s after the lift): level 1's
                # residual 0 with the swing posture asking 2.2 rad/s, the upper body at its 37 rad/s bound, the
                # stance leg at 20 rad/s, level 2 truncated on 202 ticks, stance sole tilted 44°, fall at 4.7 s;
                # with the posture below, all rates < 1.2 rad/s, both steps landed, tilt < 1°, no truncation.
                entry.level = self.e_lower.level if side == swing and ref.swing_height is not None else 1
                if entry.weight:
                    self.swing_posture[side].set_target(ref.theta_K, ref.theta_dot_K)
                foot = self.e_swing_foot[side]
                foot.weight = 0.0
                self.e_swing_foot_clear[side].weight = 0.0
                if side == swing and ref.swing_height is not None:
                    T = state.T_world_sole(side)
                    R = yaw_only(T.rotation)
                    # the sole keeps the lateral offset from the stance sole it had at the lift: the G1's hips
                    # are wider than a human's, and the copied hip angles swing its foot under the body (to
                    # 1 cm from the stance sole's line on walk1_subject1, measured)
                    S = state.T_world_sole(ref.support)
                    y_s = np.array([-S.rotation[1, 0], S.rotation[0, 0], 0.0])
                    y_s /= max(float(np.linalg.norm(y_s)), 1e-9)
                    lateral = float((T.translation - S.translation) @ y_s)
                    if self._swing_lateral is None or self._swing_lateral[0] != side:
                        self._swing_lateral = (side, lateral)
                        self._swing_share = 0.0
                        self._swing_lift[side] = pin.SE3(R, T.translation.copy())
                    p = T.translation + (self._swing_lateral[1] - lateral) * y_s
                    p[2] = ref.swing_height
                    if ref.swing_target is None and ref.swing_human is not None:
                        # a reactive step: the sole rises towards the human's as far as balance allows (Eq. 16,
                        # as the planned swing's height below): a kick's foot goes up as the human's does
                        p[2] += self._swing_yield(self._lam_swing(polygon)) * max(
                            ref.swing_human - ref.swing_height, 0.0
                        )
                    if ref.swing_target is not None:  # a planned swing (stepping with the ZMP preview)
                        # the swing's height yields to balance as imitation does (Eq. 16): the human's far from
                        # the polygon's edge (λ = 0), the clearance at the edge (λ = 1); the step itself (x, y,
                        # yaw) does not, the CoG being already on its way to where the sole is planned to land
                        goal = ref.swing_target
                        share = self._swing_yield(self._lam_swing(polygon))
                        z = ref.swing_height + share * max(float(goal.translation[2]) - ref.swing_height, 0.0)
                        goal = pin.SE3(goal.rotation, np.r_[goal.translation[:2], z])
                        self.swing_foot_clear[side].set_target(goal)
                        self.e_swing_foot_clear[side].weight = cfg.w_swing_foot
                        continue
                    hold = float(ref.swing_clear) if side in self._swing_lift else 0.0
                    if hold > 0.0:  # x and yaw held where the sole was at the lift (rising only), blended
                        lift = self._swing_lift[side]
                        p_hold = lift.translation.copy()
                        p_hold[2] = ref.swing_height
                        self.swing_foot_clear[side].set_target(pin.SE3(lift.rotation, p_hold))
                        self.e_swing_foot_clear[side].weight = cfg.w_swing_foot * hold
                    if hold < 1.0:
                        self.swing_foot[side].set_target(pin.SE3(R, p))
                        foot.weight = cfg.w_swing_foot * (1.0 - hold)
            self._swing_off = swing is None
            lam_n = lam**cfg.n
            self.e_balance.weight = cfg.w_balance * ref.balance_weight
            self.upper_cog.follow(self.cog)
            on = cfg.stack == "eq19"
            self.e_upper_cog.weight = cfg.w_upper * math.sqrt(lam_n) * on  # cost ∝ λⁿ
            if self.e_angular_momentum is not None:
                self.e_angular_momentum.weight = self._w_angular_momentum * math.sqrt(lam_n)
            self.e_upper_posture.weight = cfg.w_upper * math.sqrt(1.0 - lam_n) * on  # cost ∝ 1 − λⁿ
            if cfg.mode == "weighted":  # the same rows as the upper-body imitation: one task, costs added
                self.e_upper_posture.weight = math.hypot(self.e_upper_posture.weight, cfg.w_posture)
                self.e_upper_imitation.weight = 0.0
            for task, entry in (
                (self.upper_posture, self.e_upper_posture),
                (self.upper_imitation, self.e_upper_imitation),
                (self.lower_posture, self.e_lower),
            ):
                if entry.weight > 0.0:  # (a task out of the stack this tick needs no target)
                    task.set_target(ref.theta_K, ref.theta_dot_K)
            if cfg.cog_in_polygon:
                if self._polygon_constraint is None:
                    self._polygon_constraint = CoGInPolygon(polygon, cfg.dt, cfg.cog_margin)
                    stack.inequalities.append(self._polygon_constraint)
                self._polygon_constraint.set_polygon(polygon)
            v = self.solver.solve(state)
            if not math.isfinite(v.dot(v)):
                raise SolverError("the QP returned a non-finite velocity")
        except SolverError as exc:
            return self._fallback(state, str(exc))
        self.info = {
            "lambda": lam,
            "lambda_n": lam_n,
            "support": ref.support,
            "main_foot": F,
            "p_com_des": self.cog.p_des.copy(),
            "v_com_des": self.cog.v_des.copy(),
            "fallback": False,
            "solver": self.solver.info,
        }
        status = getattr(self.solver.info, "status", "ok")
        if status.startswith("truncated"):
            self.truncated_count += 1
            if not self._truncated_logged:
                log.warning(
                    "strict QP %s (logged once per episode): the levels above are kept, the rest unoptimized",
                    status,
                )
                self._truncated_logged = True
        return v

    def _fallback(self, state: KinematicState, reason: str) -> np.ndarray:
        """Hold the current posture: zero velocity, bounded and finite whatever the input."""
        self.fallback_count += 1
        if not self._fallback_logged:
            log.warning(
                "QP controller fell back to holding the posture (logged once per episode): %s", reason
            )
            self._fallback_logged = True
        self.info = {"fallback": True, "reason": reason}
        return np.zeros(self.robot.nv)
