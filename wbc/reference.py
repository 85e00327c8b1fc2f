"""The analytic reference controller: the paper's exact pseudoinverse / null-space formulation (Eqs. 8-19).

Variables are the joint rates θ̇ (nj,). The base is not actuated: it moves so that the main support foot F
stays still, v = S θ̇ + s₀ with S = [−A_b⁻¹ A_j; I] from the foot's 6-D contact rows J_F = [A_b, A_j]
(s₀ carries the foot's drift feedback). Mapping a task's rows through S gives exactly the paper's fixed-foot
Jacobians: the CoG rows become Eq. 9 and the other foot's rows Eq. 10 (`cog_jacobian_eq9` computes Eq. 9
literally from base coordinates; the tests check the two agree).

Lower body (legs in contact): Eq. 13, θ̇ = J̃⁺ x̃̇ + N θ̇_K, with J̃ = J_CoG (single support) or
[J_CoG; J_R] (double support, Eq. 12). Upper body: the smooth transition of Eq. 14 with λ from Eq. 16 and
N_λ from Eq. 15 (diag N) or Eq. 19 (I). The legs take what the upper body leaves of the desired CoG
velocity, x̃̇ − J̃_U θ̇_U, so balance stays strictly first. In single support the swing leg follows θ̇_K
and its columns are excluded from J̃ (the note after Eq. 13); its effect on the CoG is compensated by
the stance leg (a known term moved to the right-hand side). Mode "eq13" applies Eq. 13 to the whole body.
Eq. 14's J_CoG for the upper body has the 3 CoG rows (`upper_cog_rows=3`, the paper), or the horizontal ones
only (`upper_cog_rows=2`, used in closed loop by `wbc.closed_loop`): the upper body's share of balance is the
ZMP's (horizontal) one; the arms can barely move the CoG vertically, and J_U⁺ turns the height regulator's
vertical CoG velocity into large arm motions (measured on the shared clips). The legs keep the 3-D CoG task.
θ̇_K is feedback imitation, θ̇_K = K(θ_K − θ) + θ̇_K,ref (Section III).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv

from tasks.base import Task
from tasks.kinematic import AngularMomentumTask, CoGTask, FootContactTask, FrameTask, PostureTask
from wbc.balance import BalanceConfig, BalanceReference, SupportPolygon, ZMPLead, blend_lambda
from wbc.balance import polygon as polygon_kernels
from wbc.balance.polygon import lambda_tick
from wbc.errors import ConfigError, SolverError
from wbc.model import RobotModel
from wbc.state import KinematicState

SUPPORTS = ("double", "left", "right")
LAMBDA_LEAD = 0.15  # [s] the QP controllers' λ lead by default (see `wbc.controller.QPConfig.lambda_lead`)
MODES = ("eq15", "eq19", "eq13")
# the analytic swing sole's task rows after it cleared the floor (local axes: linear xyz, angular xyz): height,
# roll and pitch (all six before)
_Z_ROLL_PITCH = np.array([False, False, True, True, True, False])


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


def yaw_only(R: np.ndarray) -> np.ndarray:
    """The rotation about z with R's heading (a flat sole's orientation)."""
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(x: np.ndarray) -> np.ndarray:
    """Ω(x) of Eq. 9: the cross-product matrix, Ω(x) y = x × y."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def pinv(J: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """J⁺: exact Moore-Penrose (SVD) when damping = 0, else Jᵀ (J Jᵀ + μ² I)⁻¹ with μ = damping."""
    if damping == 0.0:
        return np.linalg.pinv(J, rcond=1e-10)
    m = J.shape[0]
    return J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(m), np.eye(m))


def cog_jacobian_base(state: KinematicState) -> np.ndarray:
    """⁰J_CoG (3, nj) of Eq. 8: CoG velocity in base coordinates per joint rate (base held fixed)."""
    return state.R_world_base.T @ state.J_com[:, 6:]


def cog_jacobian_eq9(state: KinematicState, side: str) -> np.ndarray:
    """J_CoG (3, nj) of Eq. 9: world CoG velocity per joint rate with the `side` sole fixed in the world.

    J_CoG = R (⁰J_CoG − ⁰J_F + Ω(⁰x_CoG − ⁰x_F) ⁰J_ωF), all in base coordinates.
    """
    R = state.R_world_base
    fid = state.robot.sole_frame_id[side]
    J_F = state.J_frame(fid)  # world axes, origin at the sole
    J0_F, J0_wF = R.T @ J_F[:3, 6:], R.T @ J_F[3:, 6:]
    x0_cog = R.T @ (state.p_world_com - state.p_world_base)
    x0_F = R.T @ (state.T_world_sole(side).translation - state.p_world_base)
    return R @ (cog_jacobian_base(state) - J0_F + skew(x0_cog - x0_F) @ J0_wF)


class SupportBasis:
    """v = S θ̇ + s₀ keeps the main support foot F still (with drift feedback); S (nv, nj), s₀ (nv,).

    Only the base block is stored: S = [S_b; I], s₀ = [s0_b; 0], with S_b = −A_b⁻¹ A_j and s0_b = A_b⁻¹ b
    from the contact rows [A_b, A_j] v = b.
    """

    __slots__ = ("side", "S_b", "s0_b", "nj")

    def __init__(self, side: str, S_b: np.ndarray, s0_b: np.ndarray):
        self.side, self.S_b, self.s0_b, self.nj = side, S_b, s0_b, S_b.shape[1]

    @classmethod
    def compute(cls, state: KinematicState, contact: Task) -> SupportBasis:
        A, b = contact.residual(state)
        rhs = np.empty((6, A.shape[1] - 5))
        rhs[:, :-1] = A[:, 6:]
        rhs[:, -1] = b
        _, _, sol, info = dgesv(A[:, :6], rhs)
        if info != 0:
            raise SolverError(f"the contact Jacobian of {contact.name} has a singular base block")
        return cls(getattr(contact, "side", contact.name), -sol[:, :-1], sol[:, -1])

    @property
    def S(self) -> np.ndarray:
        return np.vstack([self.S_b, np.eye(self.nj)])

    @property
    def s0(self) -> np.ndarray:
        return np.concatenate([self.s0_b, np.zeros(self.nj)])

    def reduce(self, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task rows over v → rows over θ̇: A v ≈ b becomes (A S) θ̇ ≈ b − A s₀."""
        A_b = A[:, :6]
        return A_b @ self.S_b + A[:, 6:], b - A_b @ self.s0_b

    def velocity(self, theta_dot: np.ndarray) -> np.ndarray:
        v = np.empty(6 + self.nj)
        v[:6] = self.S_b @ theta_dot + self.s0_b
        v[6:] = theta_dot
        return v


@dataclass
class Reference:
    """What the controller is asked to do this tick.

    `theta_K`, `theta_dot_K` (nj,) [rad, rad/s]: observed (retargeted) joint angles and rates.
    `support`: "double", "left" or "right" (the foot on the ground in single support).
    `main_foot`: F of Eq. 9 in double support (default "left").
    `p_com_des`, `v_com_des` (3,): a CoG target; when None the balance reference (Eqs. 3-7) gives it.
    `zmp` (2,) [m]: the measured ZMP (pressure sensors, Eq. 1); when None the CoG ground projection.
    `lam`: force λ(x_ZMP) (e.g. 0 or 1); when None it is computed from Eq. 16.
    `height`: CoG height target for the height regulator [m]; when None the height at reset.
    `shift_to`: in double support, balance over this foot alone ("left"/"right"): the balance reference uses
    its polygon, so the CoG moves over it before the other foot lifts (both feet stay held).
    """

    theta_K: np.ndarray
    theta_dot_K: np.ndarray | None = None
    support: str = "double"
    main_foot: str = "left"
    p_com_des: np.ndarray | None = None
    v_com_des: np.ndarray | None = None
    zmp: np.ndarray | None = None
    lam: float | None = None
    height: float | None = None
    shift_to: str | None = None
    swing_height: float | None = None  # [m] in single support: the swing sole's height target (QP controller)
    # 1: the swing sole keeps its lift position and yaw (rises only), until it clears the floor; 0: x and yaw
    # follow θ_K; in between the two swing-sole tasks are blended
    swing_clear: float = 0.0
    # (3,) [m] and (3,) [m/s]: added to the CoG task's target and its velocity (a stabilizer's correction of
    # the balance reference for the measured robot, `wbc.balance.CoGStabilizer`); None: none
    cog_offset: np.ndarray | None = None
    cog_offset_rate: np.ndarray | None = None
    # (side, pose): a new target for that sole's contact task (the stepper levelling a landed sole); None: none
    contact_target: tuple[str, pin.SE3] | None = None
    # ((side, pose), ...): new targets for held soles that slid or turned on the floor (`wbc.balance.SoleFollower`);
    # the held polygon moves with them. None: none
    sole_holds: tuple[tuple[str, pin.SE3], ...] | None = None
    # (·, 2) [m]: the planned reference ZMP at this sample and the next ones (`wbc.balance.SupportPreview`):
    # the balance reference previews it (`BalanceReference.step_preview`) instead of the weight shifts of
    # `shift_to`; None: the reactive reference of Eqs. 3-7
    zmp_preview: np.ndarray | None = None
    # in single support with a swing height: the swing sole's pose this tick along its planned swing
    # (`wbc.balance.SupportPreview.swing_target`; its height at least `swing_height`); None: x and yaw follow θ_K
    swing_target: pin.SE3 | None = None
    # in single support with a swing height, a reactive step: the human's swing sole height [m] (world z, from
    # the forward kinematics of θ_K with the stance sole held); the swing rises towards it as balance allows
    swing_human: float | None = None
    # a factor on the balance (CoG) task's weight this tick (QP controllers; `SteppingConfig.kick_balance_weight`)
    balance_weight: float = 1.0


@dataclass
class AnalyticConfig:
    """Gains [1/s] and options of the analytic controller."""

    mode: str = "eq15"  # "eq15" (Eq. 14 with Eq. 15), "eq19" (Eq. 14 with Eq. 19), "eq13" (whole body)
    n: float = 3.0  # exponent of λ (Eq. 15)
    d_min: float = 0.02  # [m] distance to the polygon edge below which λ = 1 (Eq. 16)
    # [s] λ also at the ZMP this far ahead (`QPConfig.lambda_lead`); 0: the paper's λ, exact. Before the
    # upper body's angular momentum was damped, 0.1 made TALOS fall on Boxing_Toes and cmu-13_26; with it, whole
    # clips, edge share at 0 → 0.1: TALOS cmu-13_26 2.41 → 1.65 %, G1 131_01 1.20 → 0.94 %; at 0.15 TALOS's bend
    # 2.10 % (CHANGELOG)
    lambda_lead: float = 0.1
    lambda_lead_cutoff: float = 10.0  # [Hz]
    posture_gain: float = 10.0  # K of θ̇_K = K(θ_K − θ) + θ̇_K,ref
    cog_gain: float = 10.0
    foot_gain: float = 200.0
    damping: float = 0.0  # pseudoinverse damping μ (0: exact)
    dt: float = 0.002  # [s] control period, used by the balance reference
    # add the base's roll/pitch = 0 rows to J̃ (not in the paper; see wbc.closed_loop.ImitationConfig)
    pelvis_upright: bool = False
    pelvis_gain: float = 10.0
    upper_cog_rows: int = 3  # CoG rows of Eq. 14's upper-body Jacobian: 3 (the paper) or 2 (horizontal)
    # Not in the paper (the QP's `w_angular_momentum`, `tasks.kinematic.AngularMomentumTask`): the upper body's
    # share of the centroidal angular momentum damped as imitation yields. Eq. 14's θ̇_U becomes the x minimizing
    # ‖x − θ̇_U‖² + w²·λ̄ⁿ‖A_U x‖² (A_U: ω_G's rows [rad/s] over the upper body through the support basis), λ̄ⁿ
    # the peak of λⁿ released over `angular_momentum_hold` [s]: λ at the measured ZMP changes tick by tick, and
    # damping by λⁿ itself, or released over 0.5 s, left more ticks at the edge (CHANGELOG). The legs still take
    # what θ̇_U leaves of the CoG rows, so balance stays strictly first (x − θ̇_U kept in the CoG rows' null
    # space instead: more ticks at the edge, and falls). eq15 and eq19 only. None: the robot's
    # `[analytic] w_angular_momentum`; 0: Eq. 14 exactly.
    w_angular_momentum: float | None = None
    angular_momentum_hold: float = 0.3  # [s]
    # in a step (a stepper's swing height): the swing leg tracks its sole (flat, the stepper's height, x and yaw
    # held until it clears the floor) with its θ̇_K in that task's null space (Eq. 13 on the leg); False: the
    # swing leg copies θ̇_K (the paper), and the swing foot drags and the robot falls on every stepped clip here
    swing_sole: bool = True
    balance: BalanceConfig = field(default_factory=BalanceConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"unknown analytic mode {self.mode!r}; valid: {', '.join(MODES)}")
        if self.damping < 0 or self.n <= 0 or self.dt <= 0:
            raise ConfigError("damping must be >= 0, n > 0 and dt > 0")
        check_lambda_lead(self.lambda_lead, self.lambda_lead_cutoff)
        w = self.w_angular_momentum
        if w is not None and (
            isinstance(w, bool) or not isinstance(w, int | float) or not (math.isfinite(w) and w >= 0)
        ):
            raise ConfigError(f"w_angular_momentum must be a number >= 0 (or None: the robot's), got {w!r}")
        h = self.angular_momentum_hold
        if isinstance(h, bool) or not isinstance(h, int | float) or not (math.isfinite(h) and h > 0):
            raise ConfigError(f"angular_momentum_hold must be a number > 0 [s], got {h!r}")


def check_lambda_lead(lead: float, cutoff: float) -> None:
    """`lambda_lead` [s] ≥ 0 and `lambda_lead_cutoff` [Hz] > 0, finite; else `ConfigError`."""
    if not (math.isfinite(lead) and lead >= 0.0):
        raise ConfigError(
            f"lambda_lead must be a finite number >= 0 [s] (0: λ at the measured ZMP), got {lead}"
        )
    if not (math.isfinite(cutoff) and cutoff > 0.0):
        raise ConfigError(f"lambda_lead_cutoff must be a finite number > 0 [Hz], got {cutoff}")


class ControllerBase:
    """What the analytic and the QP controllers share: the tasks (CoG, contacts, posture), the balance
    reference, support switching and λ. `config` needs the gains, `n`, `d_min`, `dt` and `balance`."""

    #: whether `step` reads the all-joint `posture` task (θ̇_K of Eq. 13); `prepare` sets its target only then
    uses_posture = True
    #: whether `step` tracks the swing sole at `Reference.swing_height` in a step (the stepper then lifts from
    #: the sole's height, lands it on measured contact and lowers it until then)
    swing_sole_task = True

    def __init__(self, robot: RobotModel, config):
        self.robot = robot
        self.config = config
        cfg = config
        self.cog = CoGTask(gain=cfg.cog_gain)
        self.contacts = {s: FootContactTask(robot, s, gain=cfg.foot_gain) for s in ("left", "right")}
        self._hold_views = tuple(self.contacts[s].target_views() for s in ("left", "right"))
        self.posture = PostureTask(robot, gain=cfg.posture_gain)
        self.balance = BalanceReference(cfg.balance)
        self.pelvis: FrameTask | None = None
        if getattr(cfg, "pelvis_upright", False):
            # the base's roll and pitch held at zero (yaw free): an upright-pelvis task at the balance level
            self.pelvis = FrameTask(
                robot, robot.config.root_link, gain=cfg.pelvis_gain, name="pelvis_upright"
            )
            self.pelvis.set_mask(np.array([False, False, False, True, True, True]))
        self.idx_upper = robot.indices(robot.config.upper_body)
        self.idx_leg = {
            "left": robot.indices(robot.config.groups["left_leg"]),
            "right": robot.indices(robot.config.groups["right_leg"]),
        }
        self.info: dict = {}
        self._support: str | None = None
        self._polygon: SupportPolygon | None = None
        self._polygon_key: str | None = None
        self._target_polygon: SupportPolygon | None = None
        self.lam_measured = 0.0  # this tick's λ at the measured ZMP alone (`prepare`)
        self.zmp_distance: float | None = None  # [m] the measured ZMP's to the polygon's edge (None: λ given)
        lead = getattr(cfg, "lambda_lead", 0.0)
        if lead is None:  # (QPConfig: its default)
            lead = LAMBDA_LEAD
        self.zmp_lead = ZMPLead(lead, cfg.lambda_lead_cutoff, cfg.dt) if lead > 0.0 else None
        self._no_lead = np.zeros(5)  # (`lambda_tick`'s lead state when there is no lead: not read)
        if self.balance.compiled:
            polygon_kernels.warm_up()

    def reset(self) -> None:
        """Forget the support phase and the balance reference (the next step re-initializes both)."""
        self._support = None
        self._polygon_key = None
        self.balance.initialized = False
        if self.zmp_lead is not None:
            self.zmp_lead.forget()

    # -- per-tick pieces shared with the QP controller ---------------------------------------------

    def hold_feet(self, state: KinematicState) -> None:
        """Targets of both contact tasks = where the soles are now (call at start and on touch-down)."""
        for c in self.contacts.values():
            c.hold(state)

    def contact_targets(self) -> dict[str, pin.SE3]:
        """The contact tasks' current targets (where each sole is held), by side."""
        return {s: c.T_des for s, c in self.contacts.items()}

    def hold_views(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """The contact targets as arrays ((R (3, 3), p (3,) [m]) per side, [left, right]): views, current after
        every change of a target (for compiled kernels: no pinocchio object per tick)."""
        return self._hold_views

    @property
    def support_polygon(self) -> SupportPolygon | None:
        """The support polygon of the held soles (the commanded ZMP is clamped into it); None before the first
        tick."""
        return self._polygon

    def polygon(self, state: KinematicState, support: str) -> SupportPolygon:
        """The support polygon of the soles' sensor points where the commanded kinematics puts them."""
        return self._sole_polygon(support, state.T_world_sole)

    def held_polygon(self, support: str) -> SupportPolygon:
        """The support polygon of the soles' sensor points where the contact tasks hold them."""
        return self._sole_polygon(support, lambda s: self.contacts[s].T_des)

    def _sole_polygon(self, support: str, placement) -> SupportPolygon:
        sides = ("left", "right") if support == "double" else (support,)
        soles = self.robot.config.soles
        pts = []
        for s in sides:
            T = placement(s)
            pts.append((T.rotation @ soles[s].sensors.T).T[:, :2] + T.translation[:2])
        return SupportPolygon.from_points(np.vstack(pts))

    def prepare(self, state: KinematicState, ref: Reference) -> tuple[SupportPolygon, np.ndarray, float]:  # noqa: C901
        """Set the task targets for this tick; returns (polygon, ZMP, λ)."""
        if ref.support not in SUPPORTS:
            raise ConfigError(f"unknown support {ref.support!r}; valid: {', '.join(SUPPORTS)}")
        shift = ref.shift_to if (ref.support == "double" and ref.shift_to) else None
        if ref.contact_target is not None:
            side, T = ref.contact_target
            self.contacts[side].set_target(T)
        if ref.sole_holds:
            for side, T in ref.sole_holds:
                self.contacts[side].set_target(T)
        if ref.support != self._support:
            if self._support is None:
                self.hold_feet(state)
            elif ref.support == "double":
                # touch-down: the landing foot is held where it landed
                self.contacts["left" if self._support == "right" else "right"].hold(state)
            self._support = ref.support
            self._polygon = self.polygon(state, ref.support)  # the held feet do not move: computed on change
            if self.zmp_lead is not None:
                self.zmp_lead.forget()
        elif ref.sole_holds:  # held soles moved: the polygon of where they are held now
            self._polygon = self.held_polygon(ref.support)
            if shift is not None and shift == self._polygon_key:
                self._target_polygon = self.held_polygon(shift)
        if shift != self._polygon_key:  # the weight shift's goal: one foot's polygon
            self._target_polygon = None if shift is None else self.polygon(state, shift)
            self._polygon_key = shift
        polygon = self._polygon
        assert polygon is not None  # set on the first call  # noqa: S101
        zmp = state.p_world_com[:2].copy() if ref.zmp is None else np.asarray(ref.zmp, dtype=float)
        if not self.balance.initialized:
            self.balance.reset(state.p_world_com, zmp)
            if self.pelvis is not None:
                self.pelvis.set_target(pin.SE3(yaw_only(state.R_world_base), np.zeros(3)))
        if ref.height is not None:
            self.balance.height_target = ref.height
        if ref.p_com_des is None and ref.zmp_preview is not None:
            p_des, v_des = self.balance.step_preview(self.config.dt, ref.zmp_preview, zmp)
        elif ref.p_com_des is None:
            self.balance.advance(self.config.dt, polygon, zmp, self._target_polygon)
            p_des, v_des = self.balance.p, self.balance.v  # (views: the CoG task copies them)
        else:
            p_des = np.asarray(ref.p_com_des, dtype=float)
            v_des = np.zeros(3) if ref.v_com_des is None else np.asarray(ref.v_com_des, dtype=float)
        if ref.cog_offset is not None:
            p_des = p_des + ref.cog_offset
            if ref.cog_offset_rate is not None:
                v_des = v_des + ref.cog_offset_rate
        self.cog.set_target(p_des, v_des)
        if self.uses_posture:
            self.posture.set_target(ref.theta_K, ref.theta_dot_K)
        if ref.lam is None and self.balance.compiled and (ref.zmp is not None or self.zmp_lead is None):
            rows, segments = polygon.kernel_arrays()
            lead = self.zmp_lead
            d, self.lam_measured, lam = lambda_tick(
                zmp, rows, segments, polygon.centre_depth, self.config.d_min,
                *((0.0, 0.0, 1.0, self._no_lead) if lead is None else (lead.lead, lead.alpha, lead.dt, lead.state)),
            )  # fmt: skip
            self.zmp_distance = d
        elif ref.lam is None:
            depth, d_min = polygon.centre_depth, self.config.d_min
            self.zmp_distance = polygon.distance(zmp)
            lam = self.lam_measured = blend_lambda(self.zmp_distance, depth, d_min)
            if self.zmp_lead is not None:
                if ref.zmp is None:  # (no measured ZMP: the CoG stands in, and has no rate to lead by)
                    self.zmp_lead.forget()
                else:  # λ is non-increasing in d: the nearer of the two points gives the larger
                    lam = max(lam, blend_lambda(polygon.distance(self.zmp_lead.update(zmp)), depth, d_min))
        else:
            self.zmp_distance = None
            lam = self.lam_measured = float(np.clip(ref.lam, 0.0, 1.0))
        return polygon, zmp, lam

    def main_foot(self, ref: Reference) -> str:
        return ref.main_foot if ref.support == "double" else ref.support


class AnalyticController(ControllerBase):
    """`step(state, reference) -> v` (nv,): the base twist follows from the fixed support foot; the joint
    rates θ̇ are `v[6:]`. `info` reports λ, the damping used, the support, and the desired CoG."""

    def __init__(self, robot: RobotModel, config: AnalyticConfig | None = None):
        super().__init__(robot, config or AnalyticConfig())
        self.info = {"damping": self.config.damping}
        # per side: the swing sole while it clears the floor (all six rows), and after (`_Z_ROLL_PITCH`)
        self._swing_task: dict[tuple[str, bool], FootContactTask] = {}
        for side in ("left", "right"):
            for clearing in (True, False):
                task = FootContactTask(robot, side, gain=self.config.posture_gain, log_jacobian=True)
                if not clearing:
                    task.set_mask(_Z_ROLL_PITCH)
                self._swing_task[side, clearing] = task
        self._swing_lift: tuple[str, pin.SE3] | None = None  # (side, flat pose) of the swing sole at its lift
        self.swing_sole_task = self.config.swing_sole
        w = self.config.w_angular_momentum
        self._w_am = float(robot.config.analytic_w_angular_momentum if w is None else w)
        self._am = AngularMomentumTask(robot) if self._w_am > 0.0 and self.config.mode != "eq13" else None
        self._am_decay = math.exp(-self.config.dt / self.config.angular_momentum_hold)
        self._am_peak = 0.0  # λ̄ⁿ: λⁿ's peak, released over `angular_momentum_hold`

    def reset(self) -> None:
        super().reset()
        self._am_peak = 0.0

    def step(self, state: KinematicState, ref: Reference) -> np.ndarray:
        cfg = self.config
        _, _, lam = self.prepare(state, ref)
        F = self.main_foot(ref)
        basis = SupportBasis.compute(state, self.contacts[F])
        nj = self.robot.nj
        A_cog, b_cog = basis.reduce(*self.cog.residual(state))
        rows_A, rows_b = [A_cog], [b_cog]
        if ref.support == "double":
            other = "right" if F == "left" else "left"
            A_o, b_o = basis.reduce(*self.contacts[other].residual(state))
            rows_A.append(A_o)
            rows_b.append(b_o)
        if self.pelvis is not None:  # optional upright pelvis, with the balance rows
            A_p, b_p = basis.reduce(*self.pelvis.residual(state))
            rows_A.append(A_p)
            rows_b.append(b_p)
        J_t = np.vstack(rows_A)  # J̃ (Eq. 12)
        x_t = np.concatenate(rows_b)  # x̃̇
        _, theta_dot_K = self.posture.residual(state)  # θ̇_K = K(θ_K − θ) + θ̇_K,ref (all joints)
        damp = None
        if self._am is not None:
            self._am_peak = max(lam**cfg.n, self._am_peak * self._am_decay)
            if self._am_peak > 0.0:
                A_am, _ = basis.reduce(*self._am.residual(state))
                damp = (A_am[:, self.idx_upper], self._w_am**2 * self._am_peak)

        swing = None if ref.support == "double" else self.idx_leg[_other(ref.support)]
        theta_dot = self._balance(J_t, x_t, b_cog, theta_dot_K, swing, lam, damp=damp)
        sole = self._swing_sole_rows(state, ref, basis) if swing is not None else None
        if sole is None:
            self._swing_lift = None
        else:  # the swing leg on its sole's task, imitation in its null space (Eq. 13), then balance again
            A_s, b_s = sole
            stay = np.ones(nj, dtype=bool)
            stay[swing] = False
            A_leg = A_s[:, swing]
            P = pinv(A_leg, cfg.damping)
            r = b_s - A_s[:, stay] @ theta_dot[stay]
            th_leg = theta_dot_K[swing]
            theta_dot = self._balance(
                J_t, x_t, b_cog, theta_dot_K, swing, lam, P @ r + th_leg - P @ (A_leg @ th_leg), damp
            )
        lam_n = lam**cfg.n
        self.info = {
            "lambda": lam,
            "lambda_n": lam_n,
            "damping": cfg.damping,
            "support": ref.support,
            "main_foot": F,
            "p_com_des": self.cog.p_des.copy(),
            "v_com_des": self.cog.v_des.copy(),
            "angular_momentum_damping": 0.0 if damp is None else damp[1],
        }
        return basis.velocity(theta_dot)

    def _swing_sole_rows(self, state: KinematicState, ref: Reference, basis: SupportBasis):
        """The swing sole's rows over θ̇ (nj) (None: no swing height, or `swing_sole` off): flat at the stepper's
        height `ref.swing_height` [m], x, y and yaw held where it lifted while it clears the floor
        (`ref.swing_clear` > 0), then left to the leg's θ_K (the rows of z, roll and pitch only)."""
        if ref.swing_height is None or not self.config.swing_sole:
            return None
        side = _other(ref.support)
        T = state.T_world_sole(side)
        if self._swing_lift is None or self._swing_lift[0] != side:
            self._swing_lift = (side, pin.SE3(yaw_only(T.rotation), T.translation.copy()))
        clearing = ref.swing_clear > 0.0
        task = self._swing_task[side, clearing]
        if clearing:
            p = self._swing_lift[1].translation.copy()
            R = self._swing_lift[1].rotation
        else:
            p = T.translation.copy()
            R = yaw_only(T.rotation)
        p[2] = ref.swing_height
        task.set_target(pin.SE3(R, p))
        return basis.reduce(*task.residual(state))

    def _balance(
        self, J_t, x_t, x_cog, theta_dot_K, swing, lam, theta_dot_swing=None, damp=None
    ) -> np.ndarray:
        """θ̇ (nj,) from J̃ and x̃̇ (Eq. 12) by Eq. 13 or Eq. 14 (`mode`), the swing leg's joints (`swing`, None
        in double support) fixed at `theta_dot_swing` (default θ̇_K) and their share moved to the right-hand
        side; `x_cog` the CoG rows of x̃̇ before it; `damp` (A_U, c): Eq. 14's θ̇_U with its angular momentum
        damped (`AnalyticConfig.w_angular_momentum`)."""
        cfg = self.config
        nj = self.robot.nj
        theta_dot = np.zeros(nj)
        free = np.ones(nj, dtype=bool)
        if swing is not None:
            theta_dot[swing] = theta_dot_K[swing] if theta_dot_swing is None else theta_dot_swing
            free[swing] = False
            x_t = x_t - J_t[:, swing] @ theta_dot[swing]

        lam_n = lam**cfg.n
        if cfg.mode == "eq13":
            idx = np.flatnonzero(free)
            theta_dot[idx] = self._prioritized(J_t[:, idx], x_t, theta_dot_K[idx])
        else:
            U = self.idx_upper
            L = np.flatnonzero(free & ~np.isin(np.arange(nj), U))
            J_U = J_t[: cfg.upper_cog_rows, U]  # CoG rows over the upper body ("pelvis as the base link")
            J_U_pinv = pinv(J_U, cfg.damping)
            N = np.eye(len(U)) - J_U_pinv @ J_U
            if cfg.mode == "eq15":
                N_lam = (1.0 - lam_n) * np.diag(np.diag(N)) + lam_n * N  # Eq. 15
            else:
                N_lam = (1.0 - lam_n) * np.eye(len(U)) + lam_n * N  # Eq. 19
            theta_dot[U] = lam_n * J_U_pinv @ x_cog[: cfg.upper_cog_rows] + N_lam @ theta_dot_K[U]  # Eq. 14
            if damp is not None:  # argmin ‖x − θ̇_U‖² + c‖A x‖² = θ̇_U − Aᵀ(AAᵀ + I/c)⁻¹ A θ̇_U (3×3 solve)
                A, c = damp
                th = theta_dot[U]
                theta_dot[U] = th - A.T @ np.linalg.solve(A @ A.T + np.eye(A.shape[0]) / c, A @ th)
            theta_dot[L] = self._prioritized(J_t[:, L], x_t - J_t[:, U] @ theta_dot[U], theta_dot_K[L])
        return theta_dot

    def _prioritized(self, J: np.ndarray, x: np.ndarray, theta_dot_K: np.ndarray) -> np.ndarray:
        """Eq. 13: θ̇ = J⁺ x + (I − J⁺J) θ̇_K."""
        J_pinv = pinv(J, self.config.damping)
        return J_pinv @ x + theta_dot_K - J_pinv @ (J @ theta_dot_K)
