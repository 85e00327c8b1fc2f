"""The stepper: the support the robot is in, tick by tick, from the support plan and what the robot measures."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from wbc.balance.polygon import SupportPolygon
from wbc.balance.support import PHASES, plan_support, runs_bounds
from wbc.config import SIDES
from wbc.errors import ConfigError
from wbc.model import RobotModel
from wbc.state import KinematicState, sole_tilts_deg

log = logging.getLogger(__name__)

BALANCE_PLANS = ("preview", "reactive")


@dataclass
class SteppingConfig:
    """The support plan and the stepper's thresholds (see `Stepper`; how each was chosen, measured on the
    walking clips: CHANGELOG and `benchmarks/walking.py`). Times [s], distances [m], speeds [m/s].

    `min_single_support`: shorter human single supports stay double support; `weight_shift_seconds` of
    double support move the CoG over the stance sole (where the human's double support is that long: the weight
    shift's speed, `BalanceConfig.shift_speed`, takes ~1.2 s across half the G1's stance, and a 0.6-s shift
    held the motion 1.1-1.2 s at each G1 lift, measured); the lift waits until the ZMP, the CoG and the capture
    point are `lift_margin` inside the stance sole, measured as a robot does (`lift_measured`: the
    stabilizer's estimates on the commanded stance sole) rather than the simulator's CoG, for at most
    `lift_timeout`. `swing_height`: the swing sole's apex, or the human's sole height above the stance sole
    where that is higher (`swing_follow_human`, with the QP controllers; None: the robot's `[stepping]
    swing_follow_human` in its TOML, on for TALOS, off for the G1; the excess yields to balance by
    1 − λⁿ, Eq. 16, as the preview's swing does, and is at most `swing_follow_land_speed` [m/s] times the time
    left in the planned single support, so the sole is down at its end even where the human's is not: TALOS
    fell on 131_01, whose human sole is still 15 cm up when the plan lands it; the G1's soles roll with it,
    robots/g1.toml); it rises without
    moving forwards or turning until
    its lowest sensor is `swing_clear_height` above the stance sole's (0: off), then x and yaw go to θ_K over
    `swing_release_seconds`. Touch-down when the swing sole carries `land_force` of the weight, tilted less
    than `land_max_tilt` [deg]; not down at the end, it descends at `land_speed` for at most `land_timeout`.
    After it the weight goes back between the feet over `recentre_seconds`, and the landed sole's hold moves
    to the floor at `level_speed` once it carries 50 % ± `level_share` of the weight.

    `balance_plan`: "preview" moves the CoG by ZMP preview control over the plan (`wbc.balance.SupportPreview`,
    the reference ZMP's transitions `zmp_transition_seconds` long), ahead of each support change; "reactive"
    shifts the weight tick by tick when the plan asks (the weight shifts and recentring above, Eqs. 6-7).
    With "preview" the swing sole goes to its planned landing (the human's step, at most `max_step_length`
    forwards or backwards and `max_step_out` [m] further out to the side than it lifted) once it has cleared
    the floor, over the landing by `swing_reach` of the single support (`Stepper.swing_progress`).

    `single_support_pace`: the motion's pace (0, 1] from a planned single support's lift to its touch-down
    (the closed loop plays each sample 1/pace times, θ̇_K scaled by the pace; offline only: a stream cannot be
    played slower than it comes; with the "reactive" balance plan: the preview's ZMP reference runs on the
    human's clock). 1 is the human's pace. Imitation then yields in time, not only in posture.

    Kicks: a planned single support whose human swing sole rises above `swing_height` and lands (0.2 s after
    the single support) within `kick_max_step` of where it lifted, both in the stance sole's frame from θ_K, is
    a kick (or a leg raised in place), not a step: on the shared clips the walks' soles land 0.58-1.07 m from
    their lift, the kicks' 0.05-0.31 m (`kick_supports`). Offline only (a stream's single support is not known
    ahead). A kick's swing follows the human's with `kick_follow_human` (as every step's does with
    `swing_follow_human`), played at `kick_pace` (its share of the human's pace), with the QP's balance task
    weighted `kick_balance_weight` times from the previous single support (or the motion's start) to the end
    of the recentring after the kick, then back over 1 s (None: the robot's `[stepping]`; the G1 follows at a
    third of the pace, balance weighted 3x: at the human's pace its 5-cm sole rolls onto its inner edge as the
    kicking leg rises, CHANGELOG).
    """

    min_single_support: float = 0.5
    weight_shift_seconds: float = 1.6
    # 1.5 cm: on the G1's 5.5-cm sole a lift 1 cm inside the inner edge left the CoG 1.6 cm off the sole's centre,
    # the sole rolled ~1° onto that edge and the ZMP stayed there for most of the swing (CHANGELOG)
    lift_margin: float = 0.015
    lift_measured: bool = True
    lift_timeout: float = 4.0
    swing_height: float = 0.07
    swing_clear_height: float = 0.015
    swing_release_seconds: float = 0.3
    land_force: float = 0.05
    land_max_tilt: float = 6.0
    land_speed: float = 0.1
    land_timeout: float = 0.5
    recentre_seconds: float = 1.5
    level_speed: float = 0.02
    level_share: float = 0.2
    balance_plan: str = "reactive"
    zmp_transition_seconds: float = 0.3
    swing_reach: float = 0.8
    max_step_length: float = 0.3
    max_step_out: float = 0.1
    swing_follow_human: bool | None = None
    swing_follow_land_speed: float = 1.5
    single_support_pace: float = 1.0
    kick_max_step: float = 0.4
    kick_follow_human: bool | None = None
    kick_pace: float | None = None
    kick_balance_weight: float | None = None

    def follows_human(self, robot: RobotModel) -> bool:
        """`swing_follow_human`, None resolved to the robot's choice (its TOML's `[stepping]`)."""
        if self.swing_follow_human is None:
            return robot.config.swing_follow_human
        return bool(self.swing_follow_human)

    def kick_options(self, robot: RobotModel) -> tuple[bool, float, float]:
        """(follow the human's swing, pace, balance weight factor) in a kick, None resolved to the robot's
        `[stepping]`: a kick's swing follows where every step's does (`follows_human`); an explicit
        `swing_follow_human` holds for kicks too."""
        follow = self.kick_follow_human
        if follow is None:
            follow = (
                robot.config.kick_follow_human if self.swing_follow_human is None else self.swing_follow_human
            )
        follow = follow or self.follows_human(robot)
        pace = robot.config.kick_pace if self.kick_pace is None else self.kick_pace
        w = robot.config.kick_balance_weight if self.kick_balance_weight is None else self.kick_balance_weight
        return bool(follow), float(pace), float(w)

    def __post_init__(self) -> None:
        if self.kick_balance_weight is not None and not (
            math.isfinite(self.kick_balance_weight) and self.kick_balance_weight >= 1.0
        ):
            raise ConfigError(
                f"kick_balance_weight must be >= 1 (a factor on w_balance) or None, got {self.kick_balance_weight}"
            )
        if self.kick_pace is not None and not 0.0 < self.kick_pace <= 1.0:
            raise ConfigError(
                f"kick_pace must be in (0, 1] (1: the human's pace) or None, got {self.kick_pace}"
            )
        if not self.kick_max_step >= 0.0:
            raise ConfigError(f"kick_max_step must be >= 0 [m], got {self.kick_max_step}")
        if not self.min_single_support > 0.0:
            raise ConfigError(f"min_single_support must be > 0 [s], got {self.min_single_support}")
        if self.balance_plan not in BALANCE_PLANS:
            raise ConfigError(
                f"unknown balance_plan {self.balance_plan!r}; valid: {', '.join(BALANCE_PLANS)}"
            )
        if not self.swing_follow_land_speed > 0.0:
            raise ConfigError(
                f"swing_follow_land_speed must be > 0 [m/s], got {self.swing_follow_land_speed}"
            )
        if not 0.0 < self.single_support_pace <= 1.0:
            raise ConfigError(
                f"single_support_pace must be in (0, 1] (1: the human's pace), got {self.single_support_pace}"
            )
        if not self.zmp_transition_seconds > 0.0:
            raise ConfigError(f"zmp_transition_seconds must be > 0 [s], got {self.zmp_transition_seconds}")


class Stepper:
    """The support the robot is in, tick by tick, from the plan (`plan_support`) and the measurements.

    - Before a planned single support the weight shifts over the stance sole (`weight_shift_seconds`). The
      lift waits until the measured ZMP, CoG and capture point ξ = c + ċ/ω (Eqs. 3-5) are `lift_margin`
      inside the stance sole (with `balance_plan` "preview", the ZMP alone: the previewed CoG is on its way);
      the motion is held at its lift sample meanwhile (at most `lift_timeout`, then the step is not taken), so the swing leg follows the human's whole swing rather than joining it late.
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
        self,
        cfg: SteppingConfig,
        robot: RobotModel,
        phase: np.ndarray,
        times: np.ndarray,
        rate: float,
        waits_lift: bool = True,
        swing_task: bool = True,
    ):
        """`phase` (N,) the human's support phases at the control `rate` [Hz], `times` (N,) their times [s];
        `waits_lift`: a controller with balance to wait for (not `direct`); `swing_task`: the controller has a
        swing-sole height task (`swing_sole_task`: the QP controllers, the analytic one by default)."""
        self.cfg, self.robot, self.rate = cfg, robot, rate
        self.times = times
        self.planned, self.shift = plan_support(phase, rate, cfg.min_single_support, cfg.weight_shift_seconds)
        self.first, self.last = runs_bounds(self.planned)
        self.waits_lift = waits_lift
        self.swing_task = swing_task
        self.previewed = cfg.balance_plan == "preview" and waits_lift
        self.land_force = cfg.land_force * robot.mass * 9.81  # [N]
        self.dt = 1.0 / rate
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
        self.swing_progress = 0.0  # the swing sole's way to its planned landing, 0 to 1 (`swing_reach`)
        self.active = False  # stepping: a weight shift onto one sole, a single support, or the recentring

    def follow(self, plan: Any) -> None:
        """Take the support plan from a `wbc.balance.support.LivePlan`, which grows as a stream comes in
        (its arrays, re-pointed when they grow)."""
        self.planned, self.shift, self.first, self.last, self.times = (
            plan.planned,
            plan.shift,
            plan.first,
            plan.last,
            plan.times,
        )
        if self.follow not in plan.on_grow:
            plan.on_grow.append(self.follow)

    def _record(self, i: int, want: int, margin: float) -> dict[str, Any]:
        return {
            "stance": PHASES[want],
            "t_plan": float(self.times[self.first[i]]),
            "planned_s": float(self.last[i] - self.first[i] + 1) / self.rate,
            "lift_wait_s": self.wait,
            "zmp_margin_at_lift_m": float(margin),
        }

    def decide(self, i: int, feet, zmp, com, com_vel, state: KinematicState, n_log: int, measured=None):
        """(phase code, shift_to, swing height [m] or None, hold the motion sample) for motion sample i.
        `measured`: (CoG (3,), capture point (2,), ZMP (2,)) in the commanded model's frame, from the
        stabilizer (`CoGStabilizer`); the lift is then decided on them and the commanded stance sole."""
        cfg = self.cfg
        self.clearing = 0.0
        self.swing_progress = 0.0
        shift_to: str | None = None
        hold = False
        swing_height = None
        want = int(self.planned[i]) if i > self.skipped_until else 0
        if self.current != 0 and want != self.current:  # the planned single support is over: touch-down
            self.current = 0
        if want != 0 and self.current == 0:
            if measured is not None and self.cfg.lift_measured:
                com, xi, zmp = measured
                stance = SupportPolygon.from_points(state.sole_sensors_world(PHASES[want])[:, :2])
            else:
                stance = SupportPolygon.from_points(feet[want - 1].points[:, :2])
                xi = com[:2] + com_vel[:2] / math.sqrt(9.81 / max(float(com[2]), 1e-3))
            if zmp is None:
                margin = -np.inf
            elif self.previewed:
                # the previewed CoG sways towards the stance sole without reaching it (as in walking): the ZMP
                # on it, i.e. the swing sole unloaded, is what a lift needs
                margin = stance.distance(zmp)
            else:
                margin = min(stance.distance(zmp), stance.distance(xi), stance.distance(com[:2]))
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
                    s0 = float(step["clear_s"])
                    u = min(max((s - s0) / max(cfg.swing_reach - s0, 1e-3), 0.0), 1.0)
                    self.swing_progress = 0.5 - 0.5 * math.cos(math.pi * u)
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

    def level(self, feet, held: dict[str, pin.SE3]) -> tuple[str, pin.SE3] | None:
        """The landed sole's new hold (side, pose) for the controller's contact task this tick, moving it to
        the floor, flat (see the class doc); `held`: the contact tasks' current targets. None: no change."""
        side = self.level_side
        if side is None or self.current != 0 or self.touched or self.cfg.level_speed <= 0.0:
            return None  # (on the touch-down tick the controller first holds the sole where it landed)
        if self.level_goal is None:
            share = float(feet[SIDES.index(side)].forces.sum()) / max(
                float(sum(f.forces.sum() for f in feet)), 1e-9
            )
            if abs(share - 0.5) > self.cfg.level_share:
                return None
            T = held[side]
            yaw = float(np.arctan2(T.rotation[1, 0], T.rotation[0, 0]))
            self.level_goal = pin.SE3(
                pin.rpy.rpyToMatrix(0.0, 0.0, yaw), np.array([T.translation[0], T.translation[1], 0.0])
            )
        T = held[side]
        d = self.level_goal.translation - T.translation
        n_d = float(np.linalg.norm(d))
        w = pin.log3(T.rotation.T @ self.level_goal.rotation)
        ang = float(np.linalg.norm(w))
        step = self.cfg.level_speed * self.dt
        p = T.translation + d * min(1.0, step / max(n_d, 1e-12))
        R = T.rotation @ pin.exp3(w * min(1.0, 10.0 * step / max(ang, 1e-12)))  # 10 rad per m
        if n_d < 1e-6 and ang < 1e-5:
            self.level_side, self.level_goal = None, None
        return side, pin.SE3(R, p)
