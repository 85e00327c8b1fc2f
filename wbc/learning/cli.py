"""Command line of the learning stage: ``wbc learn`` (PoWER over a DMP) and ``wbc play`` (replay a DMP).

``add_parsers(subparsers)`` registers both sub-commands on the ``wbc`` parser; ``main(argv)`` runs them
stand-alone (``python -m wbc.learning.cli learn ...``). Exit codes: 0 success, 1 a learning/input error
or a replay that fell, 130 interrupted (SIGINT; the last checkpoint is kept).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from typing import Any

from wbc.errors import WbcError

__all__ = ["add_parsers", "build_parser", "main"]

EXIT_INTERRUPTED = 130


def _cmd_learn(args: argparse.Namespace) -> int:
    from wbc.learning.learn import LearningInterrupted, learn

    try:
        doc = _learn(args, learn)
    except LearningInterrupted as exc:  # handled here so that any `main` exits with 130
        print(f"wbc learn: {exc}", file=sys.stderr)
        return EXIT_INTERRUPTED
    summary = {
        "before": doc["before"],
        "after": doc["after"],
        "reduction_percent": doc["reduction_percent"],
        "learned_iteration": doc["learned_iteration"],
        "discarded_total": doc["discarded_total"],
        "rollouts_total": doc["rollouts_total"],
        "out": args.out,
    }
    print(json.dumps(summary, indent=2))
    return 0


def _learn(args: argparse.Namespace, learn: Any) -> dict[str, Any]:
    return learn(
        args.run,
        iterations=args.iterations,
        rollouts=args.rollouts,
        gamma=args.gamma,
        out=args.out,
        workers=args.workers,
        backend=args.backend,
        seed=args.seed,
        resume=args.resume,
        dofs=args.dofs,
        n_basis=args.n_basis,
        sigma=args.sigma,
        progress=not args.no_progress,
        n_best=args.n_best,
        sigma_decay=args.sigma_decay,
        scales=args.scales,
        robot=args.robot,
        min_margin=args.min_margin,
        regression=args.regression,
        segment_seconds=args.segment_seconds,
    )


def _cmd_play(args: argparse.Namespace) -> int:
    from wbc.learning.learn import play

    metrics = play(args.dmp, args.robot, args.out, run_dir=args.run)
    print(json.dumps(metrics, indent=2, default=str))
    return 1 if metrics["fell"] else 0


def add_parsers(subparsers: Any) -> None:
    """Register ``learn`` and ``play`` on an ``argparse`` sub-parser collection."""
    from wbc.choices import BACKENDS, DEFAULT_REGRESSION, DEFAULT_SIGMA, REGRESSION_CHOICES, SCALES

    p = subparsers.add_parser(
        "learn",
        help="refine an imitation run with a DMP and PoWER reinforcement learning (paper Section IV)",
        description="Fit a DMP (Eqs. 20-23) to the stabilized trajectory of a `wbc imitate` run and improve "
        "it with PoWER on the simulator, rewarding fidelity to the human and a ZMP near the support-polygon "
        "centre (Eqs. 24-26). Writes learning.json, dmp.json, timings.json, checkpoint.json and figures.",
    )
    p.add_argument("--run", required=True, help="run directory written by `wbc imitate --out DIR`")
    p.add_argument(
        "--iterations", type=int, required=True, help="PoWER iterations (total, also with --resume)"
    )
    p.add_argument("--rollouts", type=int, required=True, help="candidate rollouts per iteration")
    p.add_argument(
        "--gamma",
        type=float,
        required=True,
        help="weight of stability in Eq. 24, in [0, 1] (1 - gamma: fidelity)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=1, help="parallel rollout workers (default 1)")
    p.add_argument("--backend", choices=BACKENDS, default="process", help="how rollouts run in parallel")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.json")
    p.add_argument("--seed", type=int, default=0, help="seed of the exploration noise (default 0)")
    p.add_argument(
        "--dofs",
        default="upper",
        help="learned joints: upper, all, a config group, or a comma list of joints",
    )
    p.add_argument(
        "--n-basis", type=int, default=30, help="basis functions per DoF, M of Eq. 22 (default 30)"
    )
    p.add_argument(
        "--sigma",
        type=float,
        default=DEFAULT_SIGMA,
        help=f"exploration std as a fraction of each joint's range, shrunk for DoFs moving the CoG "
        f"(default {DEFAULT_SIGMA})",
    )
    p.add_argument(
        "--n-best", type=int, default=None, help="rollouts kept for importance sampling (default: --rollouts)"
    )
    p.add_argument(
        "--sigma-decay", type=float, default=1.0, help="exploration decay per iteration (default 1)"
    )
    p.add_argument(
        "--regression",
        choices=REGRESSION_CHOICES,
        default=DEFAULT_REGRESSION,
        help=f"how the initial DMP's weights are fitted to the run (default {DEFAULT_REGRESSION}): trajectory "
        "(least squares on the DMP's integrated output), lwr (the paper's locally weighted regression on the "
        "forcing term), ls (least squares on the forcing term)",
    )
    p.add_argument(
        "--segment-seconds",
        type=float,
        default=None,
        metavar="S",
        help="encode the run as a chain of DMPs of at most S seconds, --n-basis functions each (a long run "
        "needs it: one M = 30 DMP cannot follow 25 s of waving; S = 1 reproduces it to 0.0035 rad RMS); "
        "default: one DMP over the whole run",
    )
    p.add_argument("--scales", choices=SCALES, default="initial", help="how a, b of Eq. 24 are chosen")
    p.add_argument("--robot", default=None, help="robot name or config path (default: the run's robot)")
    p.add_argument(
        "--min-margin",
        type=float,
        default=1e-9,
        help="[m] a rollout whose ZMP comes closer than this to the support-polygon edge is discarded "
        "(default 1e-9: the feet tip); negative: discard only falls and flight",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_learn)

    p = subparsers.add_parser(
        "play",
        help="replay a learned DMP in the simulator and write the metrics of `wbc imitate`",
        description="Play a DMP (dmp.json of `wbc learn`) on the MuJoCo plant; the joints it does not drive "
        "follow the run's commanded trajectory. Writes metrics.json (the keys of `wbc imitate`), "
        "trajectories.npz and plots.",
    )
    p.add_argument("--dmp", required=True, help="DMP or DMP-sequence file (.json or .npz)")
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument(
        "--run", default=None, help="run directory for the other joints and Δ_KIN (default: the DMP's)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_play)


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone parser with only ``learn`` and ``play``."""
    parser = argparse.ArgumentParser(prog="wbc", description="DMP + PoWER refinement of imitation runs.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``learn`` or ``play``; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s"
    )
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print(f"wbc {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except WbcError as exc:
        print(f"wbc {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
