"""One live mocap frame through the mocap worker's stages, timed stage by stage on one core.

    PYTHONPATH=. python benchmarks/live_frame.py [--clip ../shared/mocap/cmu-13_26.bvh] [--robot g1]
                                                 [--frames 600] [--json OUT.json]

For each of the clip's first ``--frames`` frames, as `wbc live`'s worker does it: receive and decode the
JSON datagram (`UdpSkeletonSource.poll` on a datagram already in the socket buffer), the Skeleton part
frames of that one frame (`part_orientations_frame`; also the batched `part_orientations` on a batch of
one, for comparison), `Retargeter.step` (calibrated on the clip), the standing CoG height and the sample's
packing.  Prints the median and p99 per stage [µs] and the total of the worker's path.  Runs against an
older tree too (stages it lacks are skipped), so the same command gives before/after figures.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import socket  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import wbc.mocap.skeleton as skeleton_mod  # noqa: E402
from wbc.live.loop import MocapSample  # noqa: E402
from wbc.mocap import load_motion  # noqa: E402
from wbc.mocap.prepare import StandingHeight  # noqa: E402
from wbc.mocap.retarget import Retargeter  # noqa: E402
from wbc.mocap.stream import UdpSkeletonSource, encode_frame  # noqa: E402
from wbc.model import RobotModel  # noqa: E402


def _times(fn: Callable[[int], object], n: int) -> np.ndarray:
    out = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        out[k] = time.perf_counter() - t0
    return out * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clip", type=Path, default=REPO.parent / "shared" / "mocap" / "cmu-13_26.bvh")
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.ERROR)
    if not args.clip.is_file():
        print(f"benchmarks/live_frame.py: clip {args.clip} not found (give --clip)", file=sys.stderr)
        return 2
    sk = load_motion(args.clip)
    n = min(args.frames, sk.n_frames)
    robot = RobotModel(args.robot)
    retargeter = Retargeter(robot)
    cal = retargeter.calibrate(sk)
    height = StandingHeight(robot)
    pos, names = sk.joint_positions[:n], sk.joint_names
    stages: dict[str, np.ndarray] = {}

    # receive + decode: the datagram is in the socket buffer before the clock starts
    datagrams = [
        encode_frame(k, float(sk.times[k]), pos[k], names if k % 30 == 0 else None, sk.confidence[k])
        for k in range(n)
    ]
    with UdpSkeletonSource(0) as src, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        recv = np.empty(n)
        for k in range(n):
            tx.sendto(datagrams[k], ("127.0.0.1", src.port))
            time.sleep(0.0002)
            t0 = time.perf_counter()
            frame = src.poll()
            recv[k] = (time.perf_counter() - t0) * 1e6
            if frame is None or frame.seq != k:
                print(f"frame {k} was not received", file=sys.stderr)
                return 1
        stages["receive + decode"] = recv

    stages["part frames, batched on 1 frame"] = _times(
        lambda k: skeleton_mod.part_orientations(pos[k][None], names), n
    )
    one_frame = getattr(skeleton_mod, "part_orientations_frame", None)
    if one_frame is not None:
        stages["part frames, one-frame path"] = _times(lambda k: one_frame(pos[k], names), n)
    parts = sk.part_orientations[:n]
    retargeter.reset(calibration=cal)
    stages["Retargeter.step"] = _times(lambda k: retargeter.step(float(sk.times[k]), parts[k]), n)
    theta = [retargeter.nominal + 0.01 * k for k in range(n)]
    stages["standing CoG height"] = _times(lambda k: height(theta[k]), n)
    sample = MocapSample(0.0, 0.0, 0.0, 0, theta[0], theta[0], 0.7)
    stages["pack the sample"] = _times(lambda k: sample.pack(), n)
    part = "part frames, one-frame path" if one_frame is not None else "part frames, batched on 1 frame"
    worker = (
        stages["receive + decode"]
        + stages[part]
        + stages["Retargeter.step"]
        + stages["standing CoG height"]
        + stages["pack the sample"]
    )
    stages[f"worker total (with {part.split(', ')[1]})"] = worker

    print(f"{args.clip.name}, {n} frames, robot {args.robot}, one core")
    print(f"{'stage':44s} {'median µs':>10s} {'p99 µs':>10s}")
    rows = {}
    for name, t in stages.items():
        rows[name] = {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99))}
        print(f"{name:44s} {rows[name]['median_us']:10.1f} {rows[name]['p99_us']:10.1f}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"clip": args.clip.name, "frames": n, "stages": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
