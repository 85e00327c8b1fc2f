"""DMP + PoWER refinement at full scale (paper Section IV, Figs. 4-7) and rollout throughput.

Usage::

    python benchmarks/learn.py [--motion clips|synthetic] [--iterations 50] [--rollouts 10] [--seconds 5]
                               [--workers 2] [--regression trajectory|lwr|ls] [--out /tmp/wbc-learn-bench]
                               [--json OUT] [--skip-throughput | --throughput-only]

Learning runs (on G1, QP imitation, upper-body DoFs learned): cmu-13_26 (waving) with gamma large (0.9,
stability favoured) and small (0.1), Boxing_Toes with gamma small (fidelity favoured) and large; with
``--motion synthetic`` a synthetic arm wave instead of the clips. For each: Delta_ZMP and Delta_KIN before
and after and their reduction [%], whether the learned primitive falls when replayed (`play`), the
discarded rollouts and the plot paths. Target: >= 30 % reduction of the favoured error within 50
iterations, no fall of the final primitive.

Segments: the first ``--seconds`` of the clip; if the imitation of that segment falls or (with the default
``--min-margin``) its measured ZMP comes within 5 mm of the support-polygon edge (a tipping foot: not a
stable starting point), the longest stable prefix is used instead and reported as ``seconds``. With
``--min-margin -1`` tipping is accepted (only falls are discarded) and the whole segment is learned.

Throughput: rollouts per second of candidate batches (``16 * workers`` candidates) with 1 and 2 workers
(process backend) on a 5-s segment (the synthetic wave: it stands for 5 s whatever the clip imitation
does); one rollout = 0.5 s blend + the segment at 500 Hz.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import time  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402

from wbc.learning.dmp import REGRESSION_CHOICES  # noqa: E402
from wbc.learning.learn import (  # noqa: E402
    DEFAULT_REGRESSION,
    _make_evaluator,
    fit_initial_dmp,
    learn,
    play,
    resolve_dofs,
)
from wbc.learning.rollout import Rollout, RolloutSpec, load_run  # noqa: E402
from wbc.model import RobotModel  # noqa: E402
from wbc.pipeline import ImitationConfig, imitate, load_reference, run_imitation  # noqa: E402

MOCAP = Path(os.environ.get("WBC_MOCAP_DIR", Path(__file__).resolve().parents[2] / "shared" / "mocap"))
RUNS = (  # (name, clip, gamma, favoured error)
    ("waving-stability", "cmu-13_26.bvh", 0.9, "delta_zmp"),
    ("waving-fidelity", "cmu-13_26.bvh", 0.1, "delta_kin"),
    ("boxing-fidelity", "Boxing_Toes.bvh", 0.1, "delta_kin"),
    ("boxing-stability", "Boxing_Toes.bvh", 0.9, "delta_zmp"),
)


def waving(robot: RobotModel, seconds: float, rate: float = 500.0) -> SimpleNamespace:
    """Synthetic right-arm wave in double support, mocap at ~31 Hz."""
    t = np.arange(0.0, seconds + 1e-9, 1.0 / rate)
    th = np.tile(robot.q_nominal[7:], (t.size, 1))
    j = robot.joint_index
    th[:, j["right_shoulder_pitch_joint"]] = -1.2 * (1.0 - np.cos(np.pi * np.minimum(t, 2.0) / 2.0))
    th[:, j["right_shoulder_roll_joint"]] = -0.25 - 0.6 * np.sin(2.0 * np.pi * 0.8 * t)
    th[:, j["right_elbow_joint"]] = 0.3 + 0.6 * np.sin(2.0 * np.pi * 0.8 * t)
    return SimpleNamespace(
        t=t,
        theta=th,
        theta_dot=np.gradient(th, t, axis=0),
        phase=np.zeros(t.size, dtype=int),
        t_mocap=t[::16].copy(),
        theta_mocap=th[::16].copy(),
    )


def stable_run(robot: RobotModel, motion, seconds: float, out: Path, strict: bool = True) -> float:
    """Imitate the first `seconds` (or the longest stable prefix: no fall and, if `strict`, the ZMP 5 mm
    inside the polygon); returns the segment length [s]."""
    metrics, runlog = run_imitation(robot, motion, ImitationConfig(controller="qp", seconds=seconds))
    t, margin = np.asarray(runlog.t), np.asarray(runlog.margin)
    bad = np.flatnonzero(margin < 0.005) if strict else np.zeros(0, dtype=int)
    if bad.size or metrics["fell"]:
        end = float(t[bad[0]]) if bad.size else float(metrics["fall_time_s"])
        seconds = end - 0.1
        if seconds < 0.5:
            raise RuntimeError(f"the imitation is stable for only {end:.2f} s; nothing to learn from")
    metrics = imitate(
        robot, motion, ImitationConfig(controller="qp", seconds=seconds, video=False), out, progress=False
    )
    if metrics["fell"]:
        raise RuntimeError(f"the imitation of {seconds:.2f} s fell")
    return float(seconds)


def learning_runs(args: argparse.Namespace, robot: RobotModel, out: Path) -> list[dict]:
    rows = []
    motions: dict[str, object] = {}
    runs = RUNS
    if args.motion == "synthetic":
        runs = (
            ("synthetic-stability", "synthetic-wave", 0.9, "delta_zmp"),
            ("synthetic-fidelity", "synthetic-wave", 0.1, "delta_kin"),
        )
    for name, clip, gamma, favoured in runs:
        if clip not in motions:
            motions[clip] = (
                waving(robot, args.seconds)
                if clip == "synthetic-wave"
                else load_reference(robot, MOCAP / clip, 500.0)
            )
        strict = args.min_margin >= 0.0
        run_dir = out / f"run-{clip.split('.')[0]}-{'strict' if strict else 'tipping'}"
        if not (run_dir / "metrics.json").is_file():
            seconds = stable_run(robot, motions[clip], args.seconds, run_dir, strict)
            (run_dir / "segment.json").write_text(json.dumps({"seconds": seconds}))
        seconds = json.loads((run_dir / "segment.json").read_text())["seconds"]
        learn_dir = out / name
        shutil.rmtree(learn_dir, ignore_errors=True)
        t0 = time.perf_counter()
        doc = learn(
            run_dir,
            iterations=args.iterations,
            rollouts=args.rollouts,
            gamma=gamma,
            out=learn_dir,
            workers=args.workers,
            seed=args.seed,
            progress=not args.no_progress,
            min_margin=args.min_margin,
            regression=args.regression,
        )
        wall = time.perf_counter() - t0
        replay = play(learn_dir / "dmp.json", "g1", learn_dir / "play")
        red = doc["reduction_percent"]
        rows.append(
            {
                "name": name,
                "clip": clip,
                "seconds": seconds,
                "gamma": gamma,
                "regression": args.regression,
                "favoured": favoured,
                "before": {k: doc["before"][k] for k in ("delta_zmp", "delta_kin", "reward")},
                "after": {k: doc["after"][k] for k in ("delta_zmp", "delta_kin", "reward")},
                "reduction_percent": red,
                "target_met": bool(
                    red[favoured] is not None and red[favoured] >= 30.0 and not replay["fell"]
                ),
                "final_falls": bool(replay["fell"]),
                "replay_min_zmp_margin_m": replay["min_zmp_margin_m"],
                "learned_iteration": doc["learned_iteration"],
                "discarded": doc["discarded_total"],
                "rollouts": doc["rollouts_total"],
                "wall_s": wall,
                "figures": {k: str(learn_dir / v) for k, v in doc["figures"].items()},
            }
        )
        r = rows[-1]
        print(
            f"{name:18s} {clip:16s} {seconds:4.2f} s  γ={gamma}  Δ_ZMP {r['before']['delta_zmp']:.3e} → "
            f"{r['after']['delta_zmp']:.3e} m² ({red['delta_zmp']:+.1f} %)  Δ_KIN {r['before']['delta_kin']:.4f} → "
            f"{r['after']['delta_kin']:.4f} rad² ({red['delta_kin']:+.1f} %)  falls: {r['final_falls']}  "
            f"discarded {r['discarded']}/{r['rollouts']}  target: {'met' if r['target_met'] else 'NOT met'}  "
            f"[{wall:.0f} s]",
            flush=True,
        )
    return rows


def throughput(robot: RobotModel, out: Path, seconds: float = 5.0, workers=(1, 2)) -> dict:
    """Rollouts per second of candidate batches on a 5-s synthetic segment."""
    run_dir = out / "run-throughput"
    if not (run_dir / "metrics.json").is_file():
        stable_run(robot, waving(robot, seconds), seconds, run_dir)
    run = load_run(run_dir)
    dofs = resolve_dofs(robot, "upper")
    dmp = fit_initial_dmp(run, dofs, 30)
    spec = RolloutSpec(
        robot="g1",
        dmp=dmp.to_dict(),
        dofs=tuple(int(i) for i in dofs),
        t=run.t - run.t[0],
        reference=run.q_cmd,
        t_mocap=run.t_mocap,
        theta_mocap=run.theta_mocap,
    )
    main = Rollout(spec, robot)
    rng = np.random.default_rng(0)
    result = {"segment_s": run.duration, "rollout_sim_s": run.duration + 0.5}
    for w in workers:
        n = 16 * w
        cand = dmp.theta()[None, :] + rng.normal(0.0, 1.0, (n, dmp.theta().size))
        ev = _make_evaluator("serial" if w == 1 else "process", w, spec, main)
        try:
            ev.evaluate(cand[:w])  # warm-up (worker start-up)
            t0 = time.perf_counter()
            ev.evaluate(cand)
            dt = time.perf_counter() - t0
        finally:
            ev.close()
        result[f"workers_{w}_rollouts_per_s"] = n / dt
        print(
            f"throughput: {w} worker(s): {n / dt:.2f} rollouts/s ({run.duration:.1f}-s segment)", flush=True
        )
    return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--motion", choices=("clips", "synthetic"), default="clips")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--rollouts", type=int, default=10)
    p.add_argument("--seconds", type=float, default=5.0, help="segment length [s] (default 5)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--regression",
        choices=REGRESSION_CHOICES,
        default=DEFAULT_REGRESSION,
        help=f"how the initial DMP is fitted to the run (default {DEFAULT_REGRESSION}; lwr: the paper's)",
    )
    p.add_argument(
        "--min-margin",
        type=float,
        default=1e-9,
        help="[m] passed to learn (default 1e-9: tipping rollouts are discarded and segments end before the "
        "imitation's ZMP comes within 5 mm of the edge; negative: only falls discarded, full segments)",
    )
    p.add_argument("--out", default="/tmp/wbc-learn-bench")
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument(
        "--throughput-only", action="store_true", help="only the rollout throughput (no learning runs)"
    )
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = RobotModel("g1")
    if args.throughput_only and args.skip_throughput:
        p.error("--throughput-only and --skip-throughput leave nothing to run")
    results: dict = {"config": vars(args)}
    results["runs"] = [] if args.throughput_only else learning_runs(args, robot, out)
    if not args.skip_throughput:
        results["throughput"] = throughput(robot, out)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0 if all(r["target_met"] for r in results["runs"]) else 1


if __name__ == "__main__":
    sys.exit(main())
