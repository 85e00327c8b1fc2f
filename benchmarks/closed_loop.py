"""The closed loop's real-time factor (issue #6): `wbc imitate`'s loop on the G1, one core, repeated.

    PYTHONPATH=. python benchmarks/closed_loop.py [--motion cmu-13_26.bvh] [--seconds 10] [--controller qp]
        [--repeat 5] [--breakdown] [--json OUT.json] [--set FIELD=VALUE ...]

Each repeat is one `run_imitation` (the loop `wbc imitate` runs: sole sensors, measured polygon, controller,
servo targets, MuJoCo, fall check, log) in this process, after one warm-up run. Printed per repeat and
summarised (median, min, max): `real_time_factor` (simulated seconds over the loop's wall time) and
the controller tick's median [µs]; `loop_us_per_tick` (the loop's wall time per control tick, median over the
repeats) and `physics_us_per_tick` (the MuJoCo steps of one control tick, timed in the same runs by a wrapper
of `Plant.step` that costs ~0.2 µs a tick), and the glue between them, `loop − physics`, in physics steps. The VM this runs on drifts by ±10 % between runs: compare two trees by
interleaving them, not by one run each.

`--breakdown` times the loop's stages in one extra run by wrapping them (each wrapper adds ~0.3 µs per call,
so the stages sum to more than an unwrapped tick): µs per tick for the controller and its parts, MuJoCo's
step, the sole sensors and the measured polygon.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stages import timed_stages  # noqa: E402

import wbc  # noqa: E402,F401  (before mujoco)
from wbc import argtypes, balance, closed_loop, controller, fastqp, qp, sim, state  # noqa: E402
from wbc.balance import stabilizers, stepper  # noqa: E402
from wbc.closed_loop import with_options  # noqa: E402
from wbc.live import inproc  # noqa: E402
from wbc.model import RobotModel  # noqa: E402
from wbc.pipeline import ImitationConfig, load_reference, run_imitation  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))

STAGES = (  # (owner, attribute, label)
    (controller.QPController, "step", "controller.step (all of the QP controller)"),
    (controller.QPController, "prepare", "  prepare: balance reference, λ (Eqs. 3-7, 16)"),
    (fastqp, "solve_program", "  row program, joint-rate bounds and QP (one compiled call)"),
    (qp.QPSolver, "_tick_program", "  row program (contact and task rows, compiled)"),
    (qp.QPSolver, "_task_rows", "  task rows"),
    (qp.QPSolver, "_level_rows", "  task rows (strict, every level)"),
    (qp.QPSolver, "_contact_rows", "  contact rows"),
    (qp.QPSolver, "_joint_bounds", "  joint-rate bounds"),
    (fastqp, "solve_tasks", "  compiled QP (wbc.fastqp)"),
    (fastqp, "solve_levels", "  compiled QP (strict, every level)"),
    (state.KinematicState, "update", "kinematics (pinocchio)"),
    (sim.Plant, "step", "MuJoCo step"),
    (inproc.InProcessRobot, "_sample", "robot state (in-process read of the plant)"),
    (closed_loop.ClosedLoop, "_measure", "measure: sole sensors, ZMP (Eq. 1)"),
    (balance.MeasuredPolygon, "update_sides", "measured support polygon"),
    (stabilizers.CoGStabilizer, "update", "CoG stabilizer (measured CoG, DCM, admittance)"),
    (stabilizers.AnkleDamping, "offsets", "foot damping (ankle offsets)"),
    (stabilizers.ServoDeflection, "offsets", "servo deflection (while stepping)"),
    (stepper.Stepper, "decide", "support decision (stepper)"),
    (sim.Plant, "set_targets", "servo targets to the plant"),
    (closed_loop.ClosedLoop, "log_tick", "run log (one tick's record)"),
)


def _breakdown(robot, ref, cfg) -> dict[str, float]:
    """µs per tick of each stage in one run with wrapped stages (see the module doc)."""
    with timed_stages(STAGES) as spent:
        _, log = run_imitation(robot, ref, cfg)
    settle = closed_loop.settle_ticks(cfg, robot.q_nominal[7:], ref.theta[0])
    ticks = len(log.t) + settle + round(cfg.end_hold_seconds * cfg.rate)
    out = {}
    for _, _, label in STAGES:
        times = sorted(spent.get(label, []))
        times = times[: max(len(times) - 3, 0)]  # the first calls (a cache load) are no tick cost
        out[label] = 1e6 * sum(times) / max(ticks, 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--motion", default="cmu-13_26.bvh", help="a file in the shared mocap folder, or a path")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--controller", default="qp")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--breakdown", action="store_true")
    ap.add_argument("--json", type=Path)
    argtypes.add_set(ap)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    path = Path(args.motion)
    if not path.exists():
        path = DEFAULT_DIR / args.motion
    robot = RobotModel(args.robot)
    cfg = ImitationConfig(controller=args.controller, seconds=args.seconds)
    cfg = with_options(cfg, dict(args.set))
    ref = load_reference(robot, str(path), cfg.rate)
    run_imitation(robot, ref, cfg)  # warm-up (caches, compiled code)
    runs = []
    for k in range(args.repeat):
        physics = [0.0]
        step = sim.Plant.step

        def timed(self, n=1, _step=step, _acc=physics):
            t0 = time.perf_counter()
            _step(self, n)
            _acc[0] += time.perf_counter() - t0

        sim.Plant.step = timed  # type: ignore[method-assign]
        try:
            metrics, _ = run_imitation(robot, ref, cfg)
        finally:
            sim.Plant.step = step  # type: ignore[method-assign]
        ticks = round(metrics["simulated_seconds"] * cfg.rate)
        run = {key: metrics[key] for key in ("real_time_factor", "tick_us_median", "tick_us_p99", "fell")}
        run["loop_us_per_tick"] = 1e6 * metrics["simulated_seconds"] / metrics["real_time_factor"] / ticks
        run["physics_us_per_tick"] = 1e6 * physics[0] / ticks
        runs.append(run)
        print(
            f"run {k + 1}/{args.repeat}: real-time factor {metrics['real_time_factor']:.2f}, "
            f"controller tick median {metrics['tick_us_median']:.1f} µs, p99 {metrics['tick_us_p99']:.1f} µs, "
            f"loop {run['loop_us_per_tick']:.1f} µs/tick of which physics {run['physics_us_per_tick']:.1f}"
        )
    rtf = [r["real_time_factor"] for r in runs]
    summary = {
        "robot": args.robot,
        "motion": path.name,
        "seconds": args.seconds,
        "controller": args.controller,
        "real_time_factor_median": statistics.median(rtf),
        "real_time_factor_min": min(rtf),
        "real_time_factor_max": max(rtf),
        "tick_us_median": statistics.median(r["tick_us_median"] for r in runs),
        "loop_us_per_tick": statistics.median(r["loop_us_per_tick"] for r in runs),
        "physics_us_per_tick": statistics.median(r["physics_us_per_tick"] for r in runs),
        "runs": runs,
    }
    loop_us, phys_us = summary["loop_us_per_tick"], summary["physics_us_per_tick"]
    summary["glue_over_physics"] = (loop_us - phys_us) / phys_us
    print(
        f"{path.name}, {args.seconds:g} s, {args.controller}: real-time factor median "
        f"{summary['real_time_factor_median']:.2f} (min {min(rtf):.2f}, max {max(rtf):.2f}) over {len(rtf)} runs"
    )
    print(
        f"loop {loop_us:.1f} µs per control tick, physics {phys_us:.1f}: the rest is "
        f"{summary['glue_over_physics']:.2f}x the physics (target ≤ 1)"
    )
    if args.breakdown:
        summary["breakdown_us_per_tick"] = parts = _breakdown(robot, ref, cfg)
        print("stage µs per tick (wrapped run):")
        for label, us in parts.items():
            print(f"  {us:7.1f}  {label}")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
