"""What the default job's video costs against its closed loop, and how much of it is the H.264 encoding alone.

Usage::

    python benchmarks/video.py [--robots g1 talos] [--repeats 3] [--json OUT]

Per robot and repeat: the default job (`wbc imitate --robot R --controller qp --out DIR`, its default clip, video
1280×720 at 25 fps), from its metrics.json: `render_seconds` (rendering, reading back and encoding every frame),
`loop_seconds` (`simulated_seconds / real_time_factor`, the closed loop's wall time) and `video_frames`; then
`encode_seconds`: the job's decoded frames written again through the video's own encoder (`wbc.video.
_FrameWriter`, the same x264 settings), nothing rendered. Medians over the repeats; the issue's target is
`render_seconds <= loop_seconds`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from wbc.cli import main as wbc_main  # noqa: E402
from wbc.video import _FrameWriter  # noqa: E402


def encode_seconds(video: Path, fps: int) -> float:
    """Wall time [s] to encode the video's frames again with the video's encoder (frames prepared beforehand)."""
    import imageio.v2 as imageio

    frames = [np.asarray(f) for f in imageio.mimread(video, memtest=False)]
    height, width = frames[0].shape[:2]
    bgra = []
    for f in frames:  # the renderer's layout: BGRA, rows bottom-up
        b = np.full((height, width, 4), 255, np.uint8)
        b[::-1, :, 2::-1] = f
        bgra.append(b)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with _FrameWriter(Path(tmp) / "again.mp4", fps, width, height) as w:
            for b in bgra:
                w.write(b)
        return time.perf_counter() - t0


def one(robot: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "job"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            wbc_main(["imitate", "--robot", robot, "--controller", "qp", "--out", str(out)])
        m = json.loads((out / "metrics.json").read_text())
        return {
            "render_seconds": m["render_seconds"],
            "loop_seconds": m["simulated_seconds"] / m["real_time_factor"],
            "video_frames": m["video_frames"],
            "encode_seconds": encode_seconds(out / "video.mp4", 25),
            "video_mb": (out / "video.mp4").stat().st_size / 1e6,
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=["g1", "talos"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rows: dict[str, dict] = {}
    print("| robot | repeat | frames | render [s] | encode alone [s] | loop [s] | render / loop |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for robot in args.robots:
        runs = []
        for k in range(args.repeats):
            r = one(robot)
            runs.append(r)
            ratio = r["render_seconds"] / r["loop_seconds"]
            print(
                f"| {robot} | {k + 1} | {r['video_frames']} | {r['render_seconds']:.2f} | "
                f"{r['encode_seconds']:.2f} | {r['loop_seconds']:.2f} | {ratio:.2f} |",
                flush=True,
            )
        med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
        med["render_over_loop"] = statistics.median(r["render_seconds"] / r["loop_seconds"] for r in runs)
        rows[robot] = {"median": med, "runs": runs}
        print(
            f"| {robot} | median | {med['video_frames']:.0f} | {med['render_seconds']:.2f} | "
            f"{med['encode_seconds']:.2f} | {med['loop_seconds']:.2f} | {med['render_over_loop']:.2f} |",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
