"""The run log and the metrics every closed loop reports (imitation, live, learning): `compute_metrics`,
`METRIC_KEYS`, foot lifts and step records."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tasks.limits import GravityTorqueLimits
from wbc.state import base_tilt_deg, sole_tilts_deg


@dataclass
class RunLog:
    """What a closed loop logs per tick (one entry per tick after the settling; `finish` completes it)."""

    t: list = field(default_factory=list)  # run time [s] (from the motion's first sample time)
    q: list = field(default_factory=list)  # measured
    q_cmd: list = field(default_factory=list)
    theta_K: list = field(default_factory=list)
    theta_dot_K: list = field(default_factory=list)
    zmp: list = field(default_factory=list)  # measured (NaN in flight)
    # with zmp_source "torques" on a simulator: the sole sensors' ZMP beside the estimate (else empty)
    zmp_sensors: list = field(default_factory=list)
    cog: list = field(default_factory=list)  # measured
    cog_ref: list = field(default_factory=list)  # the balance reference's CoG (before a stabilizer's offset)
    cog_offset: list = field(default_factory=list)  # the stabilizer's offset (`CoGStabilizer`) [m]
    cog_error: list = field(default_factory=list)  # its estimate of the model error e = c_m − c_cmd [m]
    lam: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    margin: list = field(default_factory=list)  # ZMP distance to the measured support polygon [m]
    centre: list = field(default_factory=list)  # x_P of the measured support polygon
    polygon: list = field(default_factory=list)
    sole_points: list = field(default_factory=list)  # the sensor points (2, 4, 3) the ZMP was measured at [m]
    foot_height: list = field(default_factory=list)  # sole heights (2,) [m], from sole_points by `finish`
    foot_tilt: list = field(default_factory=list)  # sole tilts from the horizontal (2,) [deg], by `finish`
    tick_us: list = field(default_factory=list)
    t_motion: list = field(default_factory=list)  # the motion time played (held while the robot waits) [s]
    steps: list = field(default_factory=list)  # one dict per planned single support reached (`step_report`)
    steps_planned: int = 0  # single supports in the support plan

    def finish(self, rate: float) -> None:
        """After the run: the soles' heights (each sole's lowest sensor point) and tilts from the logged
        sensor points, in one go, and the step records (`step_report`)."""
        if self.sole_points:
            points = np.asarray(self.sole_points)
            self.foot_height = points[..., 2].min(axis=2).tolist()
            self.foot_tilt = sole_tilts_deg(points).tolist()
        step_report(self, rate)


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
        **balance_margin_metrics(runlog),
        "tempo_ratio": tempo_ratio(runlog),
        "human_single_supports": human_single_supports(motion),
        **swing_apex_metrics(robot, motion, runlog),
        **static_effort_metrics(robot, q),
    }


def static_effort_metrics(robot, q: np.ndarray) -> dict:
    """``static_effort_ratio_max``: the largest static torque (gravity, `GravityTorqueLimits.torques`) over
    the URDF effort limit of a joint that carries no foot, over the measured postures `q` (T, nq);
    ``static_effort_over_fraction``: the share of ticks with such a joint beyond its limit. Above 1 the
    posture cannot be held: the joint sags whatever the controller commands. Null without postures."""
    if not len(q) or getattr(robot, "model", None) is None:
        return {"static_effort_ratio_max": None, "static_effort_over_fraction": None}
    lim = GravityTorqueLimits(robot, dt=1.0, ratio=1.0)
    ratio = (
        np.array([np.max(np.abs(lim.torques(qk)) / lim.bound) for qk in q]) if len(lim.cols) else np.zeros(1)
    )
    return {
        "static_effort_ratio_max": float(ratio.max()),
        "static_effort_over_fraction": float(np.mean(ratio > 1.0)),
    }


#: The measured ZMP this close to the support polygon's boundary is at the edge: a sole about to roll [m].
EDGE_MARGIN = 0.005


def balance_margin_metrics(runlog: RunLog) -> dict:
    """``zmp_edge_fraction``: the share of ticks whose measured ZMP is less than `EDGE_MARGIN` from the
    boundary of the measured support polygon, ticks with no measured ZMP included; per support phase
    (``_double``, ``_single``; null without such ticks); ``zmp_margin_p05_m``: the 5th percentile of the margin
    over the ticks with a ZMP [m]."""
    margin = np.asarray(runlog.margin, dtype=float)
    phase = np.asarray(getattr(runlog, "phase", ()))
    edge = ~(margin >= EDGE_MARGIN)  # (-inf, no ZMP: at the edge)
    has = np.isfinite(margin)

    def share(sel: np.ndarray) -> float | None:
        return float(np.mean(edge[sel])) if sel.any() else None

    every = np.ones(len(margin), dtype=bool)
    return {
        "zmp_edge_fraction": share(every),
        "zmp_edge_fraction_double": share(phase == 0) if len(phase) == len(margin) else None,
        "zmp_edge_fraction_single": share(phase != 0) if len(phase) == len(margin) else None,
        "zmp_margin_p05_m": float(np.percentile(margin[has], 5)) if has.any() else None,
    }


def tempo_ratio(runlog: RunLog) -> float | None:
    """The run clock's length of the motion (waits included) over the motion time it played; 1.0 is the
    human's pace (the played length is the recording's `(stop - start) / time_scale` when the run ends it)."""
    # (other run records, e.g. a learning rollout's, have no motion clock)
    t, tm = np.asarray(runlog.t, dtype=float), np.asarray(getattr(runlog, "t_motion", ()), dtype=float)
    if len(t) < 2 or len(tm) != len(t) or tm[-1] <= tm[0]:
        return None
    return float((t[-1] - t[0]) / (tm[-1] - tm[0]))


def human_single_supports(motion) -> int:
    """Single-support phases in the human's (the motion's) support phases."""
    phase = np.asarray(getattr(motion, "phase", ()))
    if not len(phase):
        return 0
    single = (phase != 0).astype(int)
    starts = np.diff(np.r_[0, single]) == 1
    changes = np.r_[False, (phase[1:] != phase[:-1]) & (phase[1:] != 0) & (phase[:-1] != 0)]
    return int(np.count_nonzero(starts | changes))


def swing_apex_metrics(robot, motion, runlog: RunLog) -> dict:
    """``swing_apex_ratio`` (the minimum over the run's lifted steps) and ``swing_apex_ratio_median``: per
    lifted planned single support, the swing sole's highest point above the stance sole in the run (the soles'
    sensor centres, world heights) over the same in the retargeted reference (forward kinematics of θ_K over
    the planned single support, in the stance sole's frame; live with a look-ahead, the ticks that played it:
    `motion.t_played`); null without a lifted step."""
    steps = [st for st in getattr(runlog, "steps", []) if st.get("lifted") and "lift_tick" in st]
    pts = getattr(runlog, "sole_points", [])
    theta = np.asarray(getattr(motion, "theta", ()))
    times = np.asarray(getattr(motion, "t", ()))
    played = getattr(motion, "t_played", None)  # a live look-ahead's motion time per tick (θ per tick)
    if not steps or not pts or not len(theta):
        return {"swing_apex_ratio": None, "swing_apex_ratio_median": None}
    import pinocchio as pin

    centre = np.asarray(pts).mean(axis=2)[..., 2]  # (N, 2) sole centre heights [m]
    phase = np.asarray(getattr(runlog, "phase", ()))
    data = robot.model.createData()
    q = pin.neutral(robot.model)
    ratios = []
    for st in steps:
        stance = 0 if st["stance"] == "left" else 1
        a = int(st["lift_tick"])
        down = np.flatnonzero(phase[a:] == 0)
        b = a + int(down[0]) if len(down) else len(phase)
        run_apex = float((centre[a:b, 1 - stance] - centre[a:b, stance]).max()) if b > a else 0.0
        if played is None:
            lo, hi = np.searchsorted(times, [st["t_plan"], st["t_plan"] + st["planned_s"]])
        else:  # the motion stood still while the lift waited: the single support is where it was played
            t0 = played[min(int(np.searchsorted(times, st["t_plan"])), len(played) - 1)]
            lo, hi = np.searchsorted(played, [t0, t0 + st["planned_s"]])
        apex = 0.0
        f_st = robot.sole_frame_id["left" if stance == 0 else "right"]
        f_sw = robot.sole_frame_id["right" if stance == 0 else "left"]
        for i in range(int(lo), int(max(hi, lo + 1)), 5):
            q[7:] = theta[min(i, len(theta) - 1)]
            pin.framesForwardKinematics(robot.model, data, q)
            rel = data.oMf[f_st].actInv(data.oMf[f_sw]).translation
            apex = max(apex, float(rel[2]))
        if apex > 1e-3:
            ratios.append(run_apex / apex)
    if not ratios:
        return {"swing_apex_ratio": None, "swing_apex_ratio_median": None}
    return {"swing_apex_ratio": float(min(ratios)), "swing_apex_ratio_median": float(np.median(ratios))}


METRIC_KEYS = (
    "fell",
    "fall_time_s",
    "zmp_edge_fraction",
    "zmp_margin_p05_m",
    "min_zmp_margin_m",
    "zmp_inside_fraction",
    "delta_zmp",
    "delta_kin",
    "tempo_ratio",
    "steps_lifted",
    "swing_apex_ratio",
    "lambda_one_fraction",
    "tick_us_median",
    "tick_us_p99",
    "fallback_count",
    "real_time_factor",
)
