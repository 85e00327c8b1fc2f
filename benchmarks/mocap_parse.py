"""Time `wbc.mocap.load_motion` on every shared recording and print frames per second.

    PYTHONPATH=. python benchmarks/mocap_parse.py [--dir ../shared/mocap] [--repeat 5]

For each file: the best and median wall time of `--repeat` full loads (parse + kinematics + world
frame + part orientations), frames/s from the best time, and for BVH files the split into
parsing, forward kinematics and the rest.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wbc.mocap import load_motion  # noqa: E402
from wbc.mocap.bvh import forward_kinematics, parse_bvh  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
SUFFIXES = (".bvh", ".skeleton", ".txt", ".npz")


def _best(fn, repeat: int) -> tuple[float, float, object]:
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="folder with the recordings")
    ap.add_argument("--repeat", type=int, default=5, help="loads per file (best is reported)")
    args = ap.parse_args(argv)
    files = sorted(
        p
        for p in args.dir.iterdir()
        if p.suffix.lower() in SUFFIXES and p.name not in ("README.md", "actionLabel.txt")
    )
    if not files:
        print(f"no recordings in {args.dir}", file=sys.stderr)
        return 1
    warnings.simplefilter("ignore")
    print(
        f"{'file':34s} {'format':8s} {'frames':>7s} {'best ms':>9s} {'median ms':>10s} {'frames/s':>10s}  detail"
    )
    total_frames = 0
    total_time = 0.0
    for p in files:
        best, med, sk = _best(lambda p=p: load_motion(p), args.repeat)
        n = sk.n_frames
        total_frames += n
        total_time += best
        detail = ""
        if sk.meta["format"] == "bvh":
            tp, _, data = _best(lambda p=p: parse_bvh(p), args.repeat)
            tk, _, _ = _best(lambda d=data: forward_kinematics(d), args.repeat)
            detail = (
                f"parse {tp * 1e3:.1f} ms, FK {tk * 1e3:.1f} ms, rest {max(best - tp - tk, 0) * 1e3:.1f} ms"
            )
        print(
            f"{p.name:34s} {sk.meta['format']:8s} {n:7d} {best * 1e3:9.1f} {med * 1e3:10.1f} {n / best:10.0f}  {detail}"
        )
    print(
        f"{'all':34s} {'':8s} {total_frames:7d} {total_time * 1e3:9.1f} {'':10s} {total_frames / total_time:10.0f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
