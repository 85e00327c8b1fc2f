"""The support phases inferred from each shared recording, swing by swing, and the robot's plan (issue #5).

    PYTHONPATH=. python benchmarks/support_phases.py [--json OUT.json] [--min-single-support 0.5]
        [--robot g1] [FILE ...]

For every recording (``../shared/mocap`` or ``$WBC_MOCAP_DIR``, or the files given): frames, rate, and each
single support `infer_support` finds, with its start [s], duration [s] (frames x period) and the swing
foot's clearance [cm]: the highest point over the single support of the foot's lowest joint (ankle or
toe) above the recording's floor (the 5th percentile of those joints' heights, as `infer_support` takes
it). Then the robot's support plan (`wbc.balance.plan_support` at 500 Hz, single supports shorter than
``--min-single-support`` stay double support): the single supports it keeps.

Printed per file; a summary line compares the clearance and duration ranges of the walks' swings with
those of the other clips' single supports, i.e. whether a height or duration threshold could tell them apart.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import wbc  # noqa: E402,F401  (before mujoco)
from wbc.mocap import DOUBLE, LEFT, infer_support, load_motion  # noqa: E402
from wbc.mocap.skeleton import Skeleton  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
SUFFIXES = (".bvh", ".skeleton", ".txt", ".npz")
WALKS = ("walk1_subject1.bvh", "131_01.bvh")


def foot_clearance(skeleton: Skeleton) -> dict[str, np.ndarray]:
    """Per side (T,) height [m] of the foot's lowest joint (ankle, toe if present) above the floor."""
    kinds = ["ankle"] + (["toe"] if "left_toe" in skeleton.joint_names else [])
    out = {}
    for side in ("left", "right"):
        heights = []
        for kind in kinds:
            pooled = np.concatenate(
                [skeleton.joint(f"left_{kind}")[:, 2], skeleton.joint(f"right_{kind}")[:, 2]]
            )
            heights.append(skeleton.joint(f"{side}_{kind}")[:, 2] - np.percentile(pooled, 5.0))
        out[side] = np.min(heights, axis=0)
    return out


def report(path: Path, min_single: float, robot) -> dict:
    """One recording's single supports (human) and the robot plan's (see the module doc)."""
    from wbc.balance import plan_support
    from wbc.mocap.prepare import load_reference

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (header quirks are reported by `wbc retarget`)
        skeleton = load_motion(path)
    phases = infer_support(skeleton)
    period = float(np.median(np.diff(phases.times))) if phases.times.size > 1 else 0.0
    clear = foot_clearance(skeleton)
    singles = []
    for code, a, b in phases.segments():
        if code == DOUBLE:
            continue
        swing = "right" if code == LEFT else "left"
        singles.append(
            {
                "stance": "left" if code == LEFT else "right",
                "start_s": float(phases.times[a] - phases.times[0]),
                "duration_s": (b - a) * period,
                "clearance_cm": 100.0 * float(clear[swing][a:b].max()),
            }
        )
    planned = None
    if robot is not None:
        ref = load_reference(robot, path, 500.0)
        plan, _ = plan_support(np.asarray(ref.phase), 500.0, min_single)
        edges = np.flatnonzero(np.diff(np.r_[0, (plan != 0).astype(int), 0]))
        planned = [
            {
                "stance": "left" if plan[a] == LEFT else "right",
                "start_s": float(ref.t[a] - ref.t[0]),
                "duration_s": (b - a) / 500.0,
            }
            for a, b in zip(edges[::2], edges[1::2], strict=True)
        ]
    return {
        "file": path.name,
        "frames": skeleton.n_frames,
        "rate_hz": skeleton.rate,
        "single_supports": singles,
        "planned_single_supports": planned,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="*", type=Path, help=f"recordings (default: every file in {DEFAULT_DIR})")
    ap.add_argument("--min-single-support", type=float, default=0.5, help="the robot plan's minimum [s]")
    ap.add_argument("--robot", default="g1", help="robot for the plan (retargeting); 'none' skips the plan")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    files = args.files or sorted(
        p for p in DEFAULT_DIR.iterdir() if p.suffix in SUFFIXES and p.name != "actionLabel.txt"
    )
    if not files:
        print(f"no recordings in {DEFAULT_DIR}", file=sys.stderr)
        return 2
    robot = None
    if args.robot != "none":
        from wbc.model import RobotModel

        robot = RobotModel(args.robot)
    results = [report(p, args.min_single_support, robot) for p in files]
    for r in results:
        s = r["single_supports"]
        print(
            f"{r['file']}: {r['frames']} frames at {r['rate_hz']:.4g} Hz, {len(s)} single supports (stance, start s, duration s, swing clearance cm)"
        )
        for x in s:
            print(
                f"   {x['stance'][0].upper()} {x['start_s']:6.2f} {x['duration_s']:5.2f} {x['clearance_cm']:5.1f}"
            )
        if r["planned_single_supports"] is not None:
            p = r["planned_single_supports"]
            kept = ", ".join(f"{x['stance'][0].upper()} {x['start_s']:.2f}+{x['duration_s']:.2f}" for x in p)
            print(
                f"   robot plan (min {args.min_single_support} s): {len(p)} single supports{': ' + kept if p else ', all double support'}"
            )

    def span(rows, key):
        v = [x[key] for r in rows for x in r["single_supports"]]
        return (min(v), max(v)) if v else (float("nan"), float("nan"))

    walks = [r for r in results if r["file"] in WALKS]
    others = [r for r in results if r["file"] not in WALKS]
    if walks and others:
        for key, unit in (("clearance_cm", "cm"), ("duration_s", "s")):
            (a, b), (c, d) = span(walks, key), span(others, key)
            print(f"{key}: walks {a:.2f}-{b:.2f} {unit}, other clips {c:.2f}-{d:.2f} {unit}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
