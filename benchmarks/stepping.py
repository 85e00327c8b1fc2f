"""Support changes at the human's pace: walks, kicks, a bend and upper-body clips, per robot and controller.

    python benchmarks/stepping.py [--json OUT.json] [--robots g1,talos] [--controllers qp,qp-strict,analytic]
        [--clips 131_01.bvh,...] [--mocap DIR] [--set FIELD=VALUE ...] [--perturb K [--perturb-rad E]] [--laps N]

Each run is `wbc imitate`'s closed loop with default options at time scale 1 (qp-strict with its default, the
Section II stack `eq13`, the one that stands), whole clips. Per run: fell and the fall time, the balance
margin at the edge (`zmp_edge_fraction`: the share of ticks with the measured ZMP < 5 mm from the support
polygon's boundary), `tempo_ratio` (1.0: the human's pace), the human's single supports, the steps planned
and lifted, `swing_apex_ratio` (minimum over the steps of the swing sole's apex over the reference's), Δ_KIN and
Δ_ZMP (Eqs. 25-26), and the share of ticks with the upper body beyond its effort limits
(`static_effort_over_fraction`). The clips (``../shared/mocap`` or ``$WBC_MOCAP_DIR``): two walks (CMU 131_01,
LAFAN1 walk1_subject1), MSR Action3D bend and kicks (a13, a14, a15), the waving and boxing BVHs, the UTKinect take, the
MSR high arm wave (a01) and the NTU RGB+D take (S002): every recording in ``../shared/mocap``.

`--perturb K` runs each row K more times with the reference's joint angles θ_K moved by Gaussian noise of
`--perturb-rad` (default 1e-9 rad, seeds 0..K−1; clipped into the joint limits): the closed loop amplifies differences of that size (a
change of rounding moved TALOS's edge share on cmu-13_26 by 0.4 points), so a figure near its target is judged
by its spread. Each row then has `perturbed`: the runs, how many fell, and [min, median, max] of the edge share,
the apex ratio, the tempo ratio and Δ_KIN over the K runs; a second table prints them.

`--laps N` plays each recording N times in a row (`load_reference(..., laps=N)`: a long session on one clip, as
`wbc stream-replay --loop` streams it). TALOS's feet turn and slide on the floor in the first lap of cmu-13_26;
with `--set stabilizer.sole_follow_tau=0` (the held soles left where they were put) it falls in the second lap
under qp in 9 of 12 runs with `--laps 2 --perturb 11`, in none with the default follow (CHANGELOG).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before numpy is imported

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import wbc  # noqa: E402,F401  (before mujoco)
from wbc import argtypes  # noqa: E402
from wbc.closed_loop import ImitationConfig, with_options  # noqa: E402
from wbc.jsonio import dumps  # noqa: E402
from wbc.model import RobotModel  # noqa: E402
from wbc.outputs import format_cell  # noqa: E402
from wbc.pipeline import load_reference, run_imitation  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
CLIPS = (
    "131_01.bvh",
    "walk1_subject1.bvh",
    "a13_s01_e01_skeleton3D.txt",
    "a14_s01_e01_skeleton3D.txt",
    "a15_s01_e01_skeleton3D.txt",
    "cmu-13_26.bvh",
    "Boxing_Toes.bvh",
    "joints_s01_e01.txt",
    "a01_s01_e01_skeleton3D.txt",
    "S002C001P003R001A003.skeleton",
)
KEYS = (
    "fell",
    "fall_time_s",
    "zmp_edge_fraction",
    "tempo_ratio",
    "human_single_supports",
    "steps_planned",
    "steps_lifted",
    "swing_apex_ratio",
    "delta_kin",
    "delta_zmp",
    "static_effort_over_fraction",
)


PERTURBED = ("zmp_edge_fraction", "swing_apex_ratio", "tempo_ratio", "delta_kin")


def _fmt(v) -> str:
    return format_cell(v, 3)


def _spread(values: list) -> list | None:
    """[min, median, max] of the values that are not None, or None when none is."""
    v = sorted(x for x in values if x is not None)
    return [v[0], float(np.median(v)), v[-1]] if v else None


def perturbed(robot, ref, cfg, runs: int, rad: float) -> dict:
    """The row's metrics over `runs` runs with θ_K moved by N(0, rad²) (seeds 0..runs−1)."""
    out: dict[str, list] = {k: [] for k in ("fell", *PERTURBED)}
    for seed in range(runs):
        noise = np.random.default_rng(seed).normal(scale=rad, size=ref.theta.shape)
        # kept within the joint limits: a retargeted angle clamped to its limit stays there (pushed past it, the
        # joint's bound turns active in the QP, a change of path rather than of rounding)
        theta = np.clip(ref.theta + noise, robot.q_lower, robot.q_upper)
        metrics, _ = run_imitation(robot, dataclasses.replace(ref, theta=theta), cfg)
        for k in out:
            out[k].append(metrics.get(k))
    return {"runs": runs, "rad": rad, "fell": sum(bool(f) for f in out["fell"])} | {
        k: _spread(out[k]) for k in PERTURBED
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--robots", default="g1,talos")
    ap.add_argument("--controllers", default="qp,qp-strict,analytic")
    ap.add_argument("--clips", default=",".join(CLIPS))
    ap.add_argument("--mocap", type=Path, default=DEFAULT_DIR)
    argtypes.add_set(ap)
    ap.add_argument("--perturb", type=int, default=0, metavar="K", help="K more runs per row, θ_K perturbed")
    ap.add_argument("--perturb-rad", type=float, default=1e-9, metavar="E", help="the perturbation's σ [rad]")
    ap.add_argument("--laps", type=int, default=1, metavar="N", help="each recording N times in a row")
    args = ap.parse_args()
    if args.laps < 1:
        ap.error(f"--laps must be >= 1, got {args.laps}")
    if args.perturb < 0 or not args.perturb_rad > 0:
        ap.error(f"--perturb must be >= 0 and --perturb-rad > 0, got {args.perturb} and {args.perturb_rad}")
    overrides = dict(args.set)
    logging.basicConfig(level=logging.ERROR)
    warnings.simplefilter("ignore")
    rows = []
    for name in [r for r in args.robots.split(",") if r]:
        robot = RobotModel(name)
        print(f"\n## {name}\n")
        print("| controller | clip | " + " | ".join(KEYS) + " | wall [s] |")
        print("|---|---|" + "---:|" * (len(KEYS) + 1))
        for clip in [c for c in args.clips.split(",") if c]:
            ref = load_reference(robot, args.mocap / clip, 500.0, laps=args.laps)
            for controller in [c for c in args.controllers.split(",") if c]:
                cfg = with_options(ImitationConfig(controller=controller), overrides)
                t0 = time.perf_counter()
                metrics, _ = run_imitation(robot, ref, cfg)
                wall = time.perf_counter() - t0
                row = {
                    "robot": name,
                    "controller": controller,
                    "clip": clip,
                    "laps": args.laps,
                    "wall_s": wall,
                }
                row.update({k: metrics.get(k) for k in KEYS})
                if args.perturb:
                    row["perturbed"] = perturbed(robot, ref, cfg, args.perturb, args.perturb_rad)
                rows.append(row)
                print(
                    f"| {controller} | {clip} | "
                    + " | ".join(_fmt(row[k]) for k in KEYS)
                    + f" | {wall:.0f} |",
                    flush=True,
                )
    if args.perturb:
        print(
            f"\n## over {args.perturb} runs with θ_K perturbed by {args.perturb_rad:g} rad: fell, then [min, median, max]\n"
        )
        print("| robot | controller | clip | fell | " + " | ".join(PERTURBED) + " |")
        print("|---|---|---|---:|" + "---|" * len(PERTURBED))
        for row in rows:
            p = row["perturbed"]
            cells = ["–" if p[k] is None else " / ".join(_fmt(x) for x in p[k]) for k in PERTURBED]
            print(
                f"| {row['robot']} | {row['controller']} | {row['clip']} | {p['fell']} of {p['runs']} | "
                + " | ".join(cells)
                + " |"
            )
    if args.json:
        args.json.write_text(dumps(rows, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
