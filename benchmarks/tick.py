"""The control tick on the reference G1 workload: our QP controller (each backend, weighted and strict,
feet hard and soft) and placo, in the same process, interleaved.

Usage::

    python benchmarks/tick.py [--ticks 2000] [--rounds 3] [--warmup 200] [--configs a,b,...] [--breakdown]
        --json OUT

Workload (`g1_workload.py`, from ../shared/benchmarks/g1_tick_workload.md): CoM cost 10, feet at cost 100
(soft) or as equalities (hard), posture over all 29 joints cost 1, damping 1e-6 on v, joint position and
velocity limits, dt = 2 ms; the elbow target passes its limit in ~14 % of the ticks. Our tasks use gain 1/dt,
so each step aims at the target like placo's (a step of dq = v·dt). Strict = 3 levels: feet (hard contacts, or
level 1 when soft), CoM, posture.

One tick = set targets + update kinematics + build the problem + solve + integrate q. Figures: median, p99,
min, max [µs] over rounds × ticks after the warm-up; `ratio_to_placo_hard` = median / placo-hard's median,
same run. Each configuration also reports its correctness on the timed ticks: the largest joint-limit
violation [rad], foot drift [m] and the CoM RMS error [m], and the share of ticks whose QP needed the
backend (a bound active) rather than the exact equality-only shortcut or the bound active set.
`-residuals` configurations build the rows task by task (`Task.residual`) instead of the compiled row program
(`tasks.program`), `-unfused` ones the row program, the joint-rate bounds and the QP as three compiled calls
instead of one (`wbc.fastqp.solve_program`): the same numbers, for the before/after in one run.

`--breakdown` times the stages of each of our configurations' tick in one more pass over the same ticks (not
interleaved; each stage wrapped, which adds ~0.3 µs per call): the targets, the kinematics update, the solver
(and inside it the contact rows, joint-rate bounds, task rows and the compiled QP), the integration; the mean
µs per timed tick of each, in `breakdown_us_per_tick`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import g1_workload as wl  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
from stages import timed_stages  # noqa: E402

from tasks.kinematic import CoGTask, FrameTask, PostureTask  # noqa: E402
from tasks.limits import JointPositionLimits, JointVelocityLimits  # noqa: E402
from wbc import fastqp  # noqa: E402
from wbc.model import RobotModel  # noqa: E402
from wbc.qp import QPSolver, TaskStack  # noqa: E402
from wbc.state import KinematicState  # noqa: E402


class OurG1:
    """The workload on our stack and solver; `tick(k)` is one whole tick."""

    def __init__(
        self,
        robot: RobotModel,
        tg: wl.Targets,
        mode: str,
        backend: str,
        hard: bool,
        shortcut=True,
        row_programs=True,
        fused=True,
    ):
        self.robot, self.tg = robot, tg
        gain = 1.0 / wl.DT
        self.state = KinematicState(robot)
        self.q = tg.q0.copy()
        self.com = CoGTask(gain=gain)
        self.feet = [FrameTask(robot, f, gain=gain, log_jacobian=False) for f in wl.FOOT_FRAMES]
        for task, T in zip(
            self.feet, (tg.T_world_left_ankle_roll_link, tg.T_world_right_ankle_roll_link), strict=True
        ):
            task.set_target(pin.SE3(T))
        self.posture = PostureTask(robot, gain=gain)
        stack = TaskStack(bounds=[JointPositionLimits(robot, wl.DT), JointVelocityLimits(robot)])
        strict = mode == "strict"
        if hard:
            stack.hard_contacts = list(self.feet)
        else:
            for task in self.feet:
                stack.add(task, level=1, weight=wl.COST_FOOT)
        stack.add(self.com, level=2 if strict else 1, weight=wl.COST_COM)
        stack.add(self.posture, level=3 if strict else 1, weight=wl.COST_POSTURE)
        self.solver = QPSolver(
            stack,
            mode=mode,
            backend=backend,
            damping=wl.DAMPING,
            shortcut=shortcut,
            tolerance=1e-9,
            row_programs=row_programs,
            fused=fused,
        )
        self.backend_ticks = 0
        self.active_set_ticks = 0
        self.log_q: list[np.ndarray] = []

    def tick(self, k: int) -> None:
        self.com.set_target(self.tg.p_world_com_target[k])
        self.posture.set_target(self.tg.q_posture_target[k])
        self.state.update(self.q)
        v = self.solver.solve(self.state)
        self.q = pin.integrate(self.robot.model, self.q, v * wl.DT)

    def timed_tick(self, k: int, spent: dict[str, list[float]]) -> None:
        """`tick(k)` with its four stages' durations [s] appended to `spent`."""
        t0 = time.perf_counter()
        self.com.set_target(self.tg.p_world_com_target[k])
        self.posture.set_target(self.tg.q_posture_target[k])
        t1 = time.perf_counter()
        self.state.update(self.q)
        t2 = time.perf_counter()
        v = self.solver.solve(self.state)
        t3 = time.perf_counter()
        self.q = pin.integrate(self.robot.model, self.q, v * wl.DT)
        t4 = time.perf_counter()
        for label, dt in (
            ("targets", t1 - t0),
            ("kinematics", t2 - t1),
            ("solver", t3 - t2),
            ("integrate", t4 - t3),
        ):
            spent[label].append(dt)

    def checked_tick(self, k: int) -> None:
        self.tick(k)
        self.backend_ticks += self.solver.info.backend_calls > 0
        self.active_set_ticks += self.solver.info.active_set_hits > 0
        self.log_q.append(self.q.copy())


#: the solver's stages `--breakdown` wraps: (owner, attribute, label)
SOLVER_STAGES = (
    (fastqp, "solve_program", "  row program, joint-rate bounds and QP (one compiled call)"),
    (QPSolver, "_tick_program", "  row program (contact and task rows, compiled)"),
    (QPSolver, "_contact_rows", "  contact rows"),
    (QPSolver, "_joint_bounds", "  joint-rate bounds"),
    (QPSolver, "_task_rows", "  task rows"),
    (QPSolver, "_level_rows", "  task rows (strict, every level)"),
    (fastqp, "solve_tasks", "  compiled QP (fastqp.solve_tasks)"),
    (fastqp, "solve_levels", "  compiled QP (strict, every level)"),
)


def breakdown(robot: RobotModel, tg: wl.Targets, name: str, n_total: int, warmup: int) -> dict[str, float]:
    """Mean µs per timed tick of each stage of configuration `name`'s tick (a fresh object, the same ticks)."""
    o = our(robot, tg, name)
    for k in range(warmup):
        o.tick(k)
    with timed_stages(SOLVER_STAGES) as spent:
        for k in range(warmup, n_total):
            o.timed_tick(k, spent)
    n = n_total - warmup
    order = ["targets", "kinematics", "solver", *(label for _, _, label in SOLVER_STAGES), "integrate"]
    return {label: 1e6 * sum(spent[label]) / n for label in order if label in spent}


def correctness(robot: RobotModel, tg: wl.Targets, qs: np.ndarray, ks: np.ndarray) -> dict:
    model, data = robot.model, robot.data
    worst, drift, com_err = 0.0, 0.0, []
    feet = [model.getFrameId(f) for f in wl.FOOT_FRAMES]
    T0 = [tg.T_world_left_ankle_roll_link[:3, 3], tg.T_world_right_ankle_roll_link[:3, 3]]
    for q, k in zip(qs, ks, strict=True):
        worst = max(worst, float(np.max(robot.q_lower - q[7:])), float(np.max(q[7:] - robot.q_upper)))
        pin.framesForwardKinematics(model, data, q)
        drift = max(
            drift,
            *(float(np.linalg.norm(data.oMf[f].translation - p)) for f, p in zip(feet, T0, strict=True)),
        )
        com_err.append(np.linalg.norm(pin.centerOfMass(model, data, q) - tg.p_world_com_target[k]))
    return {
        "max_limit_violation_rad": max(worst, 0.0),
        "max_foot_drift_m": drift,
        "com_rms_m": float(np.sqrt(np.mean(np.square(com_err)))),
    }


def our(robot: RobotModel, tg: wl.Targets, name: str) -> OurG1:
    """Our configuration `name`: qp-MODE-BACKEND-FEET[-noshortcut][-residuals][-unfused] (`-residuals`: the task
    rows from each task's `residual`, not the compiled row program; `-unfused`: the row program, the bounds and
    the QP as three calls, not `fastqp.solve_program`'s one)."""
    _, mode, backend, feet, *rest = name.split("-")
    return OurG1(
        robot,
        tg,
        mode,
        backend,
        feet == "hard",
        shortcut="noshortcut" not in rest,
        row_programs="residuals" not in rest,
        fused="unfused" not in rest,
    )


ALL = [
    f"qp-{m}-{b}-{f}"
    for m in ("weighted", "strict")
    for b in ("daqp", "proxqp", "osqp")
    for f in ("hard", "soft")
]
ALL += [
    "qp-weighted-daqp-hard-noshortcut",
    "qp-weighted-daqp-hard-residuals",
    "qp-weighted-daqp-hard-unfused",
    "qp-strict-daqp-hard-residuals",
]
ALL += ["placo-hard", "placo-soft"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ticks", type=int, default=wl.TICKS)
    p.add_argument("--rounds", type=int, default=wl.ROUNDS)
    p.add_argument("--warmup", type=int, default=wl.WARMUP)
    p.add_argument("--configs", default=",".join(ALL), help="comma-separated subset of: " + ", ".join(ALL))
    p.add_argument("--breakdown", action="store_true", help="time each stage of our configurations' ticks")
    p.add_argument("--json", required=True, help="output JSON path")
    args = p.parse_args(argv)
    names = [c for c in args.configs.split(",") if c]
    unknown = [c for c in names if c not in ALL]
    if unknown:
        p.error(f"unknown configurations {unknown}; valid: {ALL}")
    if "placo-hard" not in names:
        names.append("placo-hard")  # the ratio needs it

    from placo_tick import PlacoG1

    robot = RobotModel("g1")
    n_total = wl.total_ticks(args.ticks, args.rounds, args.warmup)
    tg = wl.make_targets(n_total)
    objs: dict[str, object] = {}
    for name in names:
        if name.startswith("placo"):
            objs[name] = PlacoG1(tg, hard=name.endswith("hard"))
        else:
            objs[name] = our(robot, tg, name)
    # correctness on an untimed pass of the same ticks (fresh objects)
    checks = {}
    ks = np.arange(args.warmup, n_total)
    for name in names:
        if name.startswith("placo"):
            continue
        o = our(robot, tg, name)
        for k in range(n_total):
            o.checked_tick(k)
        checks[name] = correctness(robot, tg, np.array(o.log_q)[args.warmup :], ks)
        checks[name]["backend_tick_fraction"] = o.backend_ticks / n_total
        checks[name]["active_set_tick_fraction"] = o.active_set_ticks / n_total
    times = wl.run_interleaved({n: o.tick for n, o in objs.items()}, args.ticks, args.rounds, args.warmup)
    placo_hard = float(np.median(times["placo-hard"]))
    out = {}
    for name in names:
        stats = wl.timing_stats(times[name])
        stats["ratio_to_placo_hard"] = stats["median_us"] / placo_hard
        stats.update(checks.get(name, {}))
        out[name] = stats
    print(
        f"{'configuration':<34} {'median':>8} {'p99':>8} {'min':>8} {'max':>8} {'/placo-hard':>11} "
        f"{'active-set%':>11} {'backend%':>9} {'limit viol':>10}"
    )
    for name, s in out.items():
        frac, act = s.get("backend_tick_fraction"), s.get("active_set_tick_fraction")
        viol = s.get("max_limit_violation_rad")
        print(
            f"{name:<34} {s['median_us']:8.1f} {s['p99_us']:8.1f} {s['min_us']:8.1f} {s['max_us']:8.1f} "
            f"{s['ratio_to_placo_hard']:11.2f} {'' if act is None else f'{100 * act:10.1f}%'} "
            f"{'' if frac is None else f'{100 * frac:8.1f}%'} {'' if viol is None else f'{viol:10.1e}'}"
        )
    if args.breakdown:
        print("stage µs per tick (one more pass, stages wrapped):")
        for name in names:
            if name.startswith("placo"):
                continue
            parts = out[name]["breakdown_us_per_tick"] = breakdown(robot, tg, name, n_total, args.warmup)
            print(
                f"  {name}: whole tick {sum(parts[k] for k in ('targets', 'kinematics', 'solver', 'integrate')):.1f}"
            )
            for label, us in parts.items():
                print(f"    {us:7.2f}  {label}")
    Path(args.json).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
