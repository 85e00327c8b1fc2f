"""Gains for the Unitree motor law (issue #17): `wbc live` over DDS against `wbc sim-robot --link dds`, per gain scale.

    PYTHONPATH=. python benchmarks/unitree_gains.py [--scales 1 2 3 4] [--clips default cmu-13_26.bvh]
        [--seconds 20] [--stiff] [--json OUT.json]

For each scale s, the live controller runs with a copy of robots/g1.toml whose [[unitree.gain]] kp are
s x Unitree's low-level example (legs 60/60/60/100/40/40, waist 60/40/40, arms 40) and kd s^0.5 x theirs
(1, knees 2): the gains every command carries, with the static feed-forward. The three processes
(sim-robot over DDS with the motor law, stream-replay, live) run as `wbc` does them, one run per clip
(`default`: the built-in default motion). `--stiff` adds the same clips over UDP against the stiff position
servos of `wbc sim-robot` (the reference). Printed per run: fell, fall time, Δ_KIN, ZMP inside and edge
fractions, deadline misses, latency p99.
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
KEYS = ("fell", "fall_time_s", "delta_kin", "zmp_inside_fraction", "zmp_edge_fraction",
        "deadline_miss_fraction", "latency_ms_p99")  # fmt: skip
EXAMPLE = {  # Unitree's low-level example: (kp, kd) per [[unitree.gain]] match of robots/g1.toml
    "*hip_roll*": (60, 1), "*hip*": (60, 1), "*knee*": (100, 2), "*ankle*": (40, 1), "waist_yaw*": (60, 1),
    "waist*": (40, 1), "*wrist_pitch*": (40, 1), "*wrist_yaw*": (40, 1), "*": (40, 1),
}  # fmt: skip


def scaled_toml(scale: float, folder: Path) -> Path:
    text = (REPO / "robots" / "g1.toml").read_text()

    def gain(m: re.Match) -> str:
        kp, kd = EXAMPLE[m.group(1)]
        return f'match = "{m.group(1)}"\nkp = {kp * scale:.3f}\nkd = {kd * scale**0.5:.3f}'

    out = re.sub(r'match = "([^"]+)"\nkp = [0-9.]+\nkd = [0-9.]+', lambda m: gain(m) if "[[unitree.gain]]" in
                 text[max(0, m.start() - 40):m.start()] else m.group(0), text)  # fmt: skip
    path = folder / f"g1_x{scale:g}.toml"
    path.write_text(out)
    return path


def _wbc(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "wbc.live.cli", *args], env=env, cwd=str(REPO), **kw)


def run(robot_arg: str, clip: str, seconds: float, folder: Path, dds: bool) -> dict:
    out = folder / f"run-{random.getrandbits(32):08x}"
    port = random.randint(20000, 40000)
    motion = clip if clip == "default" else str(MOCAP / clip)
    if dds:
        domain = random.randint(100, 230)
        sim = _wbc("sim-robot", "--robot", "g1", "--link", "dds", "--domain", str(domain), "--realtime",
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        link = f"dds://lo?domain={domain}"
    else:
        robot_port = random.randint(40001, 60000)
        sim = _wbc("sim-robot", "--robot", "g1", "--port", str(robot_port), "--realtime",
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        link = f"udp://127.0.0.1:{robot_port}"
    time.sleep(3.0)
    replay = _wbc("stream-replay", motion, "--port", str(port), "--loop",
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    live = _wbc("live", "--robot", robot_arg, "--robot-link", link, "--source", f"udp://127.0.0.1:{port}",
                "--seconds", str(seconds), "--ramp-seconds", "1", "--out", str(out), "--realtime",
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    rc = live.wait(timeout=seconds + 60)
    for p in (replay, sim):
        p.terminate()
        p.wait(timeout=10)
    m = json.loads((out / "metrics.json").read_text())
    return {"exit_code": rc, **{k: m.get(k) for k in KEYS}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 2.0, 3.0, 4.0])
    ap.add_argument("--clips", nargs="+", default=["default", "cmu-13_26.bvh"])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--stiff", action="store_true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cases = [(f"x{s:g}", str(scaled_toml(s, folder)), True) for s in args.scales]
        if args.stiff:
            cases.append(("stiff servos (UDP)", "g1", False))
        for name, robot_arg, dds in cases:
            for clip in args.clips:
                row = {"gains": name, "clip": clip, **run(robot_arg, clip, args.seconds, folder, dds)}
                rows.append(row)
                print(" | ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                      flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
