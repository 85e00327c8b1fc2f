"""The DDS link under real-time CPU load: `wbc live` over DDS while real-time busy loops take both cores.

    PYTHONPATH=. python benchmarks/dds_starvation.py [--robot g1] [--runs 3] [--hog-seconds 1] [--seconds 8]

Per run: `wbc sim-robot --link dds --realtime`, `wbc stream-replay` of cmu-13_26.bvh and `wbc live
--robot-link dds://lo?domain=N --realtime` (SCHED_FIFO 20 when permitted, e.g. as root); 2 s after the
start-up ramp, one SCHED_FIFO-15 busy loop per core runs for --hog-seconds: a stand-in for other real-time
work on the machine (below the loop's priority, above every normal thread). A thread of the loop's I/O left
at normal priority gets no CPU then (a DDS receive thread: the loop sees no robot state and stops with
``robot_state_lost``). Printed per run: the exit code, the stop reason, the longest robot-state gap the
loop saw and the sim-robot's longest period gap. Needs permission for SCHED_FIFO (without it the busy
loops are normal threads and nothing starves).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MOCAP = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
HOG = (
    "import os, time\n"
    "os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(15))\n"
    "end = time.monotonic() + {seconds}\n"
    "while time.monotonic() < end:\n"
    "    pass\n"
)


def _wbc(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "wbc.live.cli", *args], env=env, cwd=str(REPO), **kw)


def _wait_line(p: subprocess.Popen, pattern: str, timeout: float = 60.0) -> re.Match:
    deadline = time.monotonic() + timeout
    assert p.stdout is not None
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        m = re.search(pattern, line)
        if m:
            return m
        if not line and p.poll() is not None:
            break
    raise RuntimeError(f"no line matching {pattern!r} from {p.args}")


def run(robot: str, seconds: float, hog_seconds: float, folder: Path) -> dict:
    out = folder / f"run-{random.getrandbits(32):08x}"
    domain = random.randint(100, 230)
    sim = _wbc("sim-robot", "--robot", robot, "--link", "dds", "--domain", str(domain), "--realtime",
               "--summary", str(out / "sim.json"), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
               text=True)  # fmt: skip
    _wait_line(sim, r"listening on dds")
    live = _wbc("live", "--robot", robot, "--robot-link", f"dds://lo?domain={domain}", "--source",
                "udp://127.0.0.1:0", "--seconds", str(seconds), "--ramp-seconds", "1", "--connect-timeout", "20",
                "--out", str(out / "out"), "--realtime", stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                text=True)  # fmt: skip
    port = _wait_line(live, r"mocap source udp://127\.0\.0\.1:(\d+)").group(1)
    replay = _wbc("stream-replay", str(MOCAP / "cmu-13_26.bvh"), "--port", port,
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    _wait_line(live, r"ramping")
    time.sleep(1.0 + 2.0)
    hogs = [
        subprocess.Popen([sys.executable, "-c", HOG.format(seconds=hog_seconds)])
        for _ in range(os.cpu_count() or 2)
    ]
    for h in hogs:
        h.wait()
    rc = live.wait(timeout=seconds + 60)
    sim.send_signal(2)
    sim.wait(timeout=10)
    replay.kill()
    m = json.loads((out / "out" / "metrics.json").read_text())
    truth = json.loads((out / "sim.json").read_text())
    return {
        "exit_code": rc,
        "stop_reason": m["stop_reason"],
        "robot_gap_ms_max": m.get("robot_state_gap_ms_max"),
        "sim_period_gap_ms_max": truth["max_period_gap_ms"],
        "priority": m.get("priority"),
        "start_up_gap_ms": m.get("start_up_gap_ms"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--hog-seconds", type=float, default=1.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            row = run(args.robot, args.seconds, args.hog_seconds, Path(tmp))
            print(f"run {i + 1}: " + " | ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                for k, v in row.items()), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
