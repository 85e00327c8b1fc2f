"""Offline retargeting throughput on one core, and the round-trip error per joint.

    PYTHONPATH=. python benchmarks/retarget.py [--robot g1] [--json OUT.json] [--repeat 5] [--round-trip]

For every shared recording (``../shared/mocap`` or ``$WBC_MOCAP_DIR``) and the built-in default motion:
frames/s of `Retargeter.retarget` (calibration, decomposition, clamping, one-euro filter; best of
``--repeat``), the same without the filter, and the live `Retargeter.step` latency per frame.  Target:
>= 20,000 frames/s offline for G1.  With ``--round-trip``: smooth random joint trajectories -> the
robot's FK -> a Skeleton -> retarget -> max error per joint [rad], for the "chain" fixture (bones
turned with the robot's links; exact) and the "links" fixture (human joints fixed in robot links,
which the robots' non-intersecting axes make inexact); see tests/mocap/test_retarget.py.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wbc.mocap import JOINTS, Skeleton, load_motion  # noqa: E402
from wbc.mocap.default_motion import default_motion  # noqa: E402
from wbc.mocap.retarget import BONES, Retargeter  # noqa: E402
from wbc.model import RobotModel  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
SUFFIXES = (".bvh", ".skeleton", ".txt", ".npz")
TARGET = 20_000.0


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _trajectory(r: Retargeter, rng: np.random.Generator, times: np.ndarray, ranges: dict) -> np.ndarray:
    th = np.tile(r.nominal, (times.size, 1))
    for i, name in enumerate(r.joint_names):
        if not r.observed_mask[i]:
            continue
        lo, hi = r.lower[i] + 0.1 * (r.upper[i] - r.lower[i]), r.upper[i] - 0.1 * (r.upper[i] - r.lower[i])
        for key, (a, b) in ranges.items():
            if key in name:
                lo, hi = max(lo, a), min(hi, b)
        s = sum(
            np.sin(2 * np.pi * rng.uniform(0.1, 0.6) * times + rng.uniform(0, 2 * np.pi)) for _ in range(3)
        )
        th[:, i] = lo + (hi - lo) * (s / 3 + 1) / 2
    return th


def round_trip(r: Retargeter, seed: int = 7) -> dict[str, dict[str, float]]:
    """Max |error| per observed joint [rad] for the "chain" and "links" fixtures (frames whose limb bends
    fold onto the Skeleton's reference are not excluded here, the test does that; the ranges below keep
    them rare)."""
    import pinocchio as pin

    sys.path.insert(0, str(REPO / "tests" / "mocap"))
    from test_retarget import CONDITIONS, fold_margin  # the test's documented ranges

    times = np.arange(300) / 50.0
    theta = _trajectory(r, np.random.default_rng(seed), times, CONDITIONS[r.robot.config.name])
    model = r.robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    links = set(r.part_links.values())
    w0 = {k: data.oMi[k].rotation.copy() for k in links}
    o0 = {k: data.oMi[k].translation.copy() for k in links}
    zp = r.zero_points
    out: dict[str, dict[str, float]] = {}
    for mode in ("chain", "links"):
        pos = np.zeros((times.size, len(JOINTS), 3))
        for k in range(times.size):
            q = pin.neutral(model)
            q[7:] = theta[k]
            pin.forwardKinematics(model, data, q)
            p = {"pelvis": data.oMi[1].translation + data.oMi[1].rotation @ zp["pelvis"]}
            for j in JOINTS[1:]:
                parent, part = BONES[j]
                link = r.part_links[part]
                rot = data.oMi[link].rotation @ w0[link].T
                if mode == "chain":
                    p[j] = p[parent] + rot @ (zp[j] - zp[parent])
                else:
                    p[j] = data.oMi[link].translation + rot @ (zp[j] - o0[link])
            pos[k] = [p[j] for j in JOINTS]
        sk = Skeleton(JOINTS, pos, times, source=f"fk-{mode}")
        usable = fold_margin(sk) > 0.02
        res = r.retarget(sk, calibration=r.neutral_calibration())
        err = np.abs(res.theta - theta)[usable].max(axis=0)
        out[mode] = {n: float(e) for n, e, o in zip(r.joint_names, err, r.observed_mask, strict=True) if o}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default="g1", help="robot name (default g1)")
    ap.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="folder with the recordings")
    ap.add_argument("--repeat", type=int, default=5, help="runs per clip (best is reported)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument("--round-trip", action="store_true", help="also measure the round-trip error per joint")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.ERROR)
    robot = RobotModel(args.robot)
    full = Retargeter(robot)
    bare = Retargeter(robot, filter="none")
    clips: list[tuple[str, Skeleton]] = [("default_motion", default_motion())]
    if args.dir.is_dir():
        for p in sorted(args.dir.iterdir()):
            if p.suffix.lower() in SUFFIXES and p.name not in ("README.md", "actionLabel.txt"):
                clips.append((p.name, load_motion(p)))
    else:
        print(f"note: {args.dir} not found; only the default motion is timed", file=sys.stderr)
    rows = []
    print(f"robot {args.robot}, one core; target {TARGET:,.0f} frames/s offline")
    print(f"{'clip':34s} {'frames':>7s} {'frames/s':>10s} {'no filter':>10s} {'step µs':>8s} {'clamped':>8s}")
    for name, sk in clips:
        cal = full.calibrate(sk)
        t_full = _best(lambda sk=sk: full.retarget(sk), args.repeat)  # includes the calibration
        t_bare = _best(lambda sk=sk, cal=cal: bare.retarget(sk, calibration=cal), args.repeat)
        n_live = min(sk.n_frames, 300)
        full.reset(calibration=cal)
        t0 = time.perf_counter()
        for t, parts in zip(sk.times[:n_live], sk.part_orientations[:n_live], strict=True):
            full.step(float(t), parts)
        step_us = (time.perf_counter() - t0) / n_live * 1e6
        clamped = sum(full.retarget(sk).clamped_counts.values())
        row = {
            "clip": name,
            "frames": sk.n_frames,
            "frames_per_s": sk.n_frames / t_full,
            "frames_per_s_no_filter": sk.n_frames / t_bare,
            "step_us": step_us,
            "clamped_samples": clamped,
        }
        rows.append(row)
        print(
            f"{name:34s} {sk.n_frames:7d} {row['frames_per_s']:10,.0f} {row['frames_per_s_no_filter']:10,.0f} "
            f"{step_us:8.1f} {clamped:8d}"
        )
    frames = sum(r["frames"] for r in rows)
    total = frames / sum(r["frames"] / r["frames_per_s"] for r in rows)
    print(
        f"{'all clips':34s} {frames:7d} {total:10,.0f}   ({'meets' if total >= TARGET else 'BELOW'} the target)"
    )
    result = {"robot": args.robot, "target_frames_per_s": TARGET, "all_frames_per_s": total, "clips": rows}
    if args.round_trip:
        rt = round_trip(bare)
        result["round_trip_max_error_rad"] = rt
        print("\nround trip, max |error| per observed joint [rad] (chain fixture / links fixture):")
        for j in rt["chain"]:
            print(f"  {j:30s} {rt['chain'][j]:9.1e} {rt['links'][j]:9.1e}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
