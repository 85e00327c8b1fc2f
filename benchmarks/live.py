"""The live pipeline end to end, as three processes: ``wbc stream-replay`` (a recording as the live stream,
looping), ``wbc sim-robot`` (MuJoCo in real time behind UDP) and ``wbc live`` (the controller, UDP robot
link), for 60 s at 500 Hz and at 1 kHz, on each robot.

Usage::

    python benchmarks/live.py [--seconds 60] [--rates 500,1000] [--robots g1,talos]
                              [--clip ../shared/mocap/cmu-13_26.bvh] [--once] [--lookaheads 0,2]
                              [--no-realtime] [--state-timeout-periods 3] [--state-lost-seconds 0.25]
                              [--out runs/bench_live] [--json OUT.json]

Figures per rate: deadline_miss_fraction (ticks whose command went out after the next deadline, plus
skipped deadlines), period_jitter_us_p99 (|period − 1/rate|), latency_ms_p50/p99 (mocap frame arrival in
the source → first command sent after its retargeted sample reached the loop), retarget_ms_p50 (the
worker's part of it), fell (controller's view) and sim_fell (the simulator's truth), zmp_inside_fraction, zmp_edge_fraction;
the robot-state holds of the watchdog (robot_stale_events, robot_stale_ticks; robot_state_gap_ms_max: the
longest time between two robot states as the controller saw it) and the robot process's own view of its
stalls (sim_max_period_gap_ms, sim_late_periods, sim_skipped_periods); the 1-minute load average before and
after each run (load_before, load_after). `--lookaheads` runs each robot and rate once per look-ahead
(`wbc live --lookahead S`, 0: off): then also the steps (human_single_supports, steps_planned,
steps_lifted, swing_apex_ratio) and the delay the look-ahead adds (motion_delay_ms_p50: the played time
behind the stream, the look-ahead plus the motion's waits for its steps; lookahead_hold_ticks). The robot and the controller run SCHED_FIFO where permitted
(--no-realtime: normal scheduling); the watchdogs are `wbc live`'s defaults unless given.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
KEYS = (
    "stop_reason",
    "ticks",
    "deadline_miss_fraction",
    "period_jitter_us_p99",
    "latency_ms_p50",
    "latency_ms_p99",
    "retarget_ms_p50",
    "loop_us_p99",
    "state_age_ms_p99",
    "fell",
    "sim_fell",
    "zmp_inside_fraction",
    "zmp_edge_fraction",
    "mocap_samples",
    "robot_stale_events",
    "robot_stale_ticks",
    "robot_state_gap_ms_max",
    "sim_max_period_gap_ms",
    "sim_late_periods",
    "sim_skipped_periods",
    "priority",
    "human_single_supports",
    "steps_planned",
    "steps_lifted",
    "swing_apex_ratio",
    "motion_delay_ms_p50",
    "lookahead_hold_ticks",
)


def _spawn(args: list[str], stdout=subprocess.PIPE, log: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    err = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115 - lives as long as the process
    return subprocess.Popen(
        [sys.executable, "-m", "wbc.live.cli", *args], stdout=stdout, stderr=err, text=True, env=env, cwd=REPO
    )


def _line(p: subprocess.Popen, pattern: str, timeout: float = 120.0) -> re.Match:
    deadline = time.monotonic() + timeout
    assert p.stdout is not None
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        if not line:
            raise RuntimeError(f"process ended before printing {pattern!r} (rc {p.poll()})")
        m = re.search(pattern, line)
        if m:
            return m
    raise RuntimeError(f"no {pattern!r} within {timeout} s")


def run(
    robot: str,
    rate: float,
    seconds: float,
    clip: Path,
    out: Path,
    realtime: bool,
    timeout_periods: float,
    lost: float,
    lookahead: float = 0.0,
    loop: bool = True,
) -> dict:
    """One 3-process run on `robot`; returns the figures."""
    load_before = os.getloadavg()[0]
    out.mkdir(parents=True, exist_ok=True)
    rt = ["--realtime"] if realtime else []
    procs: list[subprocess.Popen] = []
    try:
        sim = _spawn(
            [
                "sim-robot",
                "--robot",
                robot,
                "--port",
                "0",
                "--rate",
                f"{rate:g}",
                "--summary",
                str(out / "sim.json"),
                *rt,
            ],
            log=out / "sim.stderr",
        )
        procs.append(sim)
        robot_port = int(_line(sim, r"listening on udp://127\.0\.0\.1:(\d+)").group(1))
        live = _spawn(
            [
                "live", "--robot", robot, "--source", "udp://127.0.0.1:0",
                "--robot-link", f"udp://127.0.0.1:{robot_port}", "--rate", f"{rate:g}",
                "--seconds", f"{seconds:g}", "--out", str(out / "live"), *rt,
                "--state-timeout-periods", f"{timeout_periods:g}", "--state-lost-seconds", f"{lost:g}",
                "--lookahead", f"{lookahead:g}",
            ],
            log=out / "live.stderr",
        )  # fmt: skip
        procs.append(live)
        mocap_port = int(_line(live, r"mocap source udp://127\.0\.0\.1:(\d+)").group(1))
        replay = _spawn(
            ["stream-replay", str(clip), "--port", str(mocap_port), *(["--loop"] if loop else [])],
            stdout=subprocess.DEVNULL,
        )
        procs.append(replay)
        rc = live.wait(timeout=seconds + 120)
        for p in (replay, sim):
            p.send_signal(signal.SIGINT)
            p.wait(timeout=20)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    m = json.loads((out / "live" / "metrics.json").read_text())
    truth = json.loads((out / "sim.json").read_text()) if (out / "sim.json").is_file() else {}
    m["sim_fell"] = truth.get("fell")
    m["sim_max_period_gap_ms"] = truth.get("max_period_gap_ms")
    m["sim_late_periods"] = truth.get("stats", {}).get("late_periods")
    m["sim_skipped_periods"] = truth.get("stats", {}).get("skipped_periods")
    m["rc"] = rc
    row = {
        "robot": robot,
        "rate_hz": rate,
        "lookahead_s": lookahead,
        "seconds": seconds,
        "rc": rc,
        **{k: m.get(k) for k in KEYS},
    }
    row.update(
        {"load_before": load_before, "load_after": os.getloadavg()[0], "robot_stalls": m.get("robot_stalls")}
    )
    return row


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each run [s] (default 60)")
    ap.add_argument(
        "--rates", default="500,1000", help="control rates [Hz], comma-separated (default 500,1000)"
    )
    ap.add_argument("--robots", default="g1,talos", help="robots, comma-separated (default g1,talos)")
    ap.add_argument(
        "--clip",
        default=str(REPO.parent / "shared" / "mocap" / "cmu-13_26.bvh"),
        help="mocap recording replayed in a loop (default ../shared/mocap/cmu-13_26.bvh)",
    )
    ap.add_argument(
        "--no-realtime", action="store_true", help="normal scheduling for the robot and controller"
    )
    ap.add_argument(
        "--state-timeout-periods",
        type=float,
        default=3.0,
        help="robot state older than this many periods: `wbc live` holds the last command (default 3)",
    )
    ap.add_argument(
        "--state-lost-seconds",
        type=float,
        default=0.25,
        help="no robot state for this long [s]: `wbc live` stops commanding (default 0.25)",
    )
    ap.add_argument(
        "--out", default=str(REPO / "runs" / "bench_live"), help="logs of each run (default runs/bench_live)"
    )
    ap.add_argument(
        "--once", action="store_true", help="replay the clip once (then the loop holds), not in a loop"
    )
    ap.add_argument(
        "--lookaheads",
        default="0",
        help="`wbc live --lookahead` values [s], comma-separated, a run each (0: off; default 0)",
    )
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    clip = Path(args.clip)
    if not clip.is_file():
        print(f"benchmarks/live.py: clip {clip} not found (give --clip)", file=sys.stderr)
        return 2
    rows = []
    robots = [x.strip() for x in args.robots.split(",") if x.strip()]
    known = sorted(f.stem for f in (REPO / "robots").glob("*.toml"))
    unknown = [r for r in robots if r not in known]
    if unknown:
        print(f"benchmarks/live.py: unknown robot {unknown[0]!r}; valid: {', '.join(known)}", file=sys.stderr)
        return 2
    lookaheads = [float(x) for x in args.lookaheads.split(",") if x.strip()]
    for name in robots:
        for r in (float(x) for x in args.rates.split(",") if x.strip()):
            for look in lookaheads:
                print(f"live: {name}, {r:g} Hz, look-ahead {look:g} s for {args.seconds:g} s ...", flush=True)
                out = Path(args.out) / name / (f"{r:g}hz" + ("" if look == 0 else f"_lookahead{look:g}"))
                rows.append(
                    run(
                        name,
                        r,
                        args.seconds,
                        clip,
                        out,
                        not args.no_realtime,
                        args.state_timeout_periods,
                        args.state_lost_seconds,
                        look,
                        not args.once,
                    )
                )
    cols = ["robot", "rate_hz", "lookahead_s", "rc", *KEYS, "load_before", "load_after"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for row in rows:
        print("| " + " | ".join(_fmt(row.get(c)) for c in cols) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
