"""Command line of the live pipeline: ``wbc live``, ``wbc stream-replay`` and ``wbc sim-robot``.

`add_parsers(subparsers)` registers the three commands on the `wbc` parser; ``python -m wbc.live.cli``
runs them on their own (`main`).

Exit codes of ``wbc live``: 0 completed or interrupted (Ctrl-C: ramp to hold, then stop), 1 the robot fell,
2 bad arguments or set-up error, 3 robot link fault (commanding stopped: the robot process is gone, no
state for --state-lost-seconds, or a sequence gap), 130 a second Ctrl-C stopped it at once. A robot state
older than --state-timeout-periods is not a fault: the loop holds the last command until it is fresh again.
The logs are written in every case once the loop has started.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from wbc import argtypes
from wbc.errors import ConfigError, WbcError
from wbc.jsonio import dumps
from wbc.realtime import normal_priority, raise_priority

log = logging.getLogger(__name__)


class _Signals:
    """SIGINT/SIGTERM handlers for the duration of a command: the first sets `first`, later ones `again`.

    The handler only writes a byte to a pipe; a thread sets the events. Python runs a handler in the main
    thread between two bytecodes, possibly inside `Event.wait` while it holds the event's lock, and an
    `Event.set` there waits for that lock forever (a stream-replay hung so after its SIGINT;
    `test_a_signal_during_an_event_wait_stops_the_command`)."""

    def __init__(self) -> None:
        self.first = threading.Event()
        self.again = threading.Event()
        self._old: dict[int, Any] = {}
        self._pipe: tuple[int, int] | None = None
        self._watcher: threading.Thread | None = None

    def _handle(self, signum: int, frame: object) -> None:
        if self._pipe is not None:
            os.write(self._pipe[1], b"s")

    def _watch(self, fd: int) -> None:
        while os.read(fd, 1):  # (b"": the write end closed by __exit__)
            if self.first.is_set():
                self.again.set()
            self.first.set()

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            self._pipe = os.pipe()
            self._watcher = threading.Thread(target=self._watch, args=(self._pipe[0],), daemon=True)
            self._watcher.start()
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        if self._pipe is not None:
            r, w = self._pipe
            self._pipe = None
            os.close(w)
            if self._watcher is not None:
                self._watcher.join()
            os.close(r)


def _print_json(obj: dict) -> None:
    print(dumps(obj, indent=2), flush=True)


# ------------------------------------------------------------------------------------------ wbc live
def _cmd_live(args: argparse.Namespace) -> int:
    from wbc.live.loop import LIVE_METRIC_KEYS, LiveConfig, MocapInput, parse_udp_url, run_live, save_live
    from wbc.metrics import METRIC_KEYS
    from wbc.model import RobotModel

    cfg = LiveConfig(
        source=args.source,
        rate=args.rate,
        seconds=args.seconds,
        controller=args.controller,
        mocap_timeout=args.mocap_timeout,
        blend_seconds=args.blend_seconds,
        stop_seconds=args.stop_seconds,
        state_timeout_periods=args.state_timeout_periods,
        state_lost_seconds=args.state_lost_seconds
        if args.state_lost_seconds is not None
        else (0.2 if args.robot_link.startswith("dds:") else 0.25),
        max_lost_states=args.max_lost_states,
        max_extrapolation=args.max_extrapolation,
        reference_smoothing=args.reference_smoothing,
        calibrate_seconds=args.calibrate_seconds,
        lookahead=args.lookahead,
        filter=args.filter,
        mirror=args.mirror,
        spin_us=args.spin_us,
        connect_timeout=args.connect_timeout,
    )
    link_url = args.robot_link
    dds_link = None
    if link_url.startswith("dds:"):
        dds_link = _dds_link(link_url)
    elif link_url != "inproc":
        link_host, link_port = parse_udp_url(link_url, "--robot-link")
    if args.dry_run and dds_link is None:
        raise ConfigError(
            "--dry-run reads a robot over --robot-link dds://IFACE?domain=N; other links have no bring-up"
        )
    out = Path(args.out)
    robot = RobotModel(args.robot)
    if dds_link is not None and args.dry_run:
        return _dry_run(robot, dds_link, cfg.connect_timeout)
    mocap = MocapInput(robot, cfg, fifo=10 if args.realtime else None)
    mocap.launch()
    link: Any = None
    priority = "normal"
    start: dict[str, Any] = {}
    try:
        if link_url == "inproc":
            from wbc.live.inproc import InProcessRobot
            from wbc.live.loop import plant_timestep
            from wbc.sim import Plant

            plant = Plant(robot, timestep=plant_timestep(cfg.rate))
            link = InProcessRobot(plant, cfg.dt, accelerations=args.zmp_source == "torques")
        elif dds_link is not None:
            from wbc.live.unitree import UnitreeG1

            link = UnitreeG1(robot, dds_link)
        else:
            from wbc.live.udp_robot import UdpRobot

            link = UdpRobot(link_host, link_port, robot.joint_names, local_port=args.local_port)
        zmp_source = args.zmp_source or ("sensors" if getattr(link, "has_sole_sensors", True) else "torques")
        if zmp_source == "torques" and not getattr(link, "reports_torques", False):
            raise ConfigError(
                f"--zmp-source torques: the robot link {link_url} reports no joint torques; use sensors"
            )
        cfg = dataclasses.replace(cfg, zmp_source=zmp_source)
        mocap.wait_ready(cfg.source_timeout)
        priority = raise_priority() if args.realtime else "normal"  # after the worker started: not inherited
        local = getattr(link, "local_address", None)
        print(
            f"wbc live: {robot.config.name} at {cfg.rate:g} Hz; mocap source {mocap.url}; robot link "
            f"{link_url}"
            + (f" (local udp://{local[0]}:{local[1]})" if local else "")
            + f"; ZMP from {zmp_source}; logs to {out}",
            flush=True,
        )
        with _Signals() as sig:

            def start_up() -> bool:  # (a DDS robot: connect, check, ramp, right before the loop)
                start.update(_start_up(robot, link, cfg, args, sig.first))
                return bool(start["started"])

            result = run_live(
                robot, link, cfg, mocap, interrupt=sig.first, abort=sig.again,
                start_up=start_up if dds_link is not None else None,
            )  # fmt: skip
            if dds_link is not None:  # whatever ended the loop: damping, then exit
                start["robot_clock_at_stop_s"] = link.read_state().t
                t0 = time.monotonic()
                start["damping_commands"] = link.damp(args.damp_seconds, cfg.rate)
                start["damping_seconds"] = time.monotonic() - t0
    finally:
        if priority != "normal":
            normal_priority()
        mocap.stop()
        if link is not None:
            link.close()
    if result is None:
        print(
            "wbc live: interrupted during the start-up ramp; damped and stopped", file=sys.stderr, flush=True
        )
        return 0
    if start:
        result.metrics["start_up"] = start
    result.metrics["mocap"] = mocap.stats()
    result.metrics["priority"] = priority
    if mocap.calibration is not None:
        result.metrics["mocap_calibration"] = mocap.calibration
    save_live(out, robot, result, cfg)
    keys = ("stop_reason", "message", *LIVE_METRIC_KEYS, *METRIC_KEYS, "hold_entries", "mocap_samples")
    _print_json({k: result.metrics.get(k) for k in keys})
    if result.error is not None and not isinstance(result.error, WbcError):
        raise result.error
    if result.exit_code != 0:
        print(f"wbc live: error: {result.message}; logs written to {out}", file=sys.stderr, flush=True)
    return result.exit_code


def _dds_link(url: str) -> Any:
    try:
        from wbc.live.dds import DdsLink
    except ImportError as exc:
        raise ConfigError(str(exc)) from None
    return DdsLink.parse(url)


def _dry_run(robot: Any, link: Any, timeout: float) -> int:
    """`wbc live --dry-run`: connect, print the robot's state, send nothing."""
    from wbc.live.unitree import UnitreeG1

    g1 = UnitreeG1(robot, link)
    try:
        state = g1.connect(timeout)
        print(g1.describe(state), flush=True)
        try:
            g1.check_start(state)
            print(
                "start-up checks: passed (joints inside their limits, base upright); nothing was sent",
                flush=True,
            )
        except WbcError as exc:
            print(f"start-up checks: {exc}; nothing was sent", flush=True)
    finally:
        g1.close()
    return 0


def _start_up(
    robot: Any, link: Any, cfg: Any, args: argparse.Namespace, stop: threading.Event
) -> dict[str, Any]:
    """Connect, check, ramp to the nominal pose (a DDS robot); what happened, for metrics.json."""
    state = link.connect(cfg.connect_timeout)
    link.check_start(state, max_tilt_deg=args.max_start_tilt)
    print(
        f"wbc live: ramping from the measured pose to the nominal pose over {args.ramp_seconds:g} s",
        flush=True,
    )
    t0 = time.monotonic()
    done = link.ramp(robot.q_nominal[7:], args.ramp_seconds, cfg.rate, stop, cfg.state_lost_seconds)
    return {"started": done, "ramp_seconds": time.monotonic() - t0, "mode_machine": link.mode_machine}


# ------------------------------------------------------------------------------------ wbc stream-replay
def pausing_clock(
    pause_at: float | None, pause_for: float, base: Callable[[], float] = time.monotonic
) -> Callable[[], float]:
    """A clock that stops for `pause_for` [s] once `pause_at` [s] have passed since it was made (the replay
    then sends nothing during the pause and resumes where it stopped)."""
    t0 = base()
    if pause_at is None or pause_for <= 0:
        return base

    def clock() -> float:
        e = base() - t0
        if e >= pause_at + pause_for:
            e -= pause_for
        elif e >= pause_at:
            e = pause_at
        return t0 + e

    return clock


def _cmd_stream_replay(args: argparse.Namespace) -> int:
    from wbc.errors import ConfigError
    from wbc.mocap import load_motion
    from wbc.mocap.stream import replay

    if (args.pause_at is None) != (args.pause_for is None):
        raise ConfigError("stream-replay: give --pause-at and --pause-for together")
    if args.pause_at is not None and not (args.pause_at >= 0 and args.pause_for > 0):
        raise ConfigError(
            f"stream-replay: --pause-at must be >= 0 and --pause-for > 0 s, got {args.pause_at}, {args.pause_for}"
        )
    if args.file == "default":
        from wbc.mocap.default_motion import default_motion

        sk = default_motion()
    else:
        sk = load_motion(args.file, format=args.format, scale=args.scale)
    print(
        f"wbc stream-replay: {args.file} ({sk.n_frames} frames, {sk.rate:.4g} Hz, {sk.duration:.2f} s) "
        f"to udp://{args.host}:{args.port}" + (" looping" if args.loop else ""),
        flush=True,
    )
    with _Signals() as sig:  # Ctrl-C / SIGTERM set sig.first, which stops the replay
        clock = pausing_clock(args.pause_at, args.pause_for or 0.0)
        sent = replay(
            sk,
            args.port,
            args.host,
            rate_scale=args.rate_scale,
            loop=args.loop,
            stop_event=sig.first,
            clock=clock,
        )
    print(f"wbc stream-replay: sent {sent} frames", flush=True)
    return 0


# ------------------------------------------------------------------------------------------ wbc sim-robot
def _cmd_sim_robot(args: argparse.Namespace) -> int:
    from wbc.live.sim_robot import SimRobotServer
    from wbc.model import RobotModel

    robot = RobotModel(args.robot)
    server: Any
    if args.link == "dds":
        link = _dds_link(f"dds://{args.interface}?domain={args.domain}")
        from wbc.live.unitree_sim import DdsSimRobotServer

        server = DdsSimRobotServer(robot, link, rate=args.rate, timestep=args.timestep)
    else:
        if args.port is None:
            raise ConfigError("sim-robot: --port is required with --link udp")
        server = SimRobotServer(robot, port=args.port, host=args.host, rate=args.rate, timestep=args.timestep)
    priority = raise_priority() if args.realtime else "normal"
    print(
        f"wbc sim-robot: {robot.config.name} listening on {server.url} at {server.rate:g} Hz "
        f"({server.n_sub} physics step(s) of {server.plant.dt:g} s per period; priority {priority})",
        flush=True,
    )
    try:
        with _Signals() as sig:
            summary = server.run(seconds=args.seconds, stop=sig.first)
    finally:
        server.close()
    if args.summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(dumps(summary, indent=2))
    _print_json(summary)
    return 0


# ------------------------------------------------------------------------------------------ parsers
def add_parsers(subparsers: Any) -> None:
    """Register ``live``, ``stream-replay`` and ``sim-robot`` on the `wbc` sub-command parsers."""
    from wbc.choices import CONTROLLERS

    p = subparsers.add_parser(
        "live",
        help="track a live mocap stream on a robot at a fixed control rate, with watchdogs",
        description="Retarget a live UDP skeleton stream causally and run the balance controller at a fixed "
        "rate against a robot (in-process MuJoCo, or a robot process over UDP such as `wbc sim-robot`). "
        "Mocap older than --mocap-timeout blends to holding the posture (balance active). Robot watchdogs: a "
        "robot process that has ended (its UDP port closed: ICMP port unreachable), no robot state for "
        "--state-lost-seconds, or a state sequence gap stops commanding (exit 3); a robot state older than "
        "--state-timeout-periods periods holds the last command (zero velocity) until fresh state returns. "
        "Ctrl-C ramps to hold and exits. Writes the `wbc imitate` outputs plus timing.npz into --out.",
    )
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument(
        "--source",
        default="udp://127.0.0.1:9870",
        help="mocap stream to listen on, udp://HOST:PORT (port 0: any)",
    )
    p.add_argument(
        "--robot-link",
        default="inproc",
        help="`inproc` (MuJoCo in this process), udp://HOST:PORT of a robot process (`wbc sim-robot`), or "
        "dds://IFACE?domain=N: a Unitree G1 over its low-level DDS messages (the robot: its wired interface, "
        "domain 0; `wbc sim-robot --link dds`: lo, domain 1) (default inproc)",
    )
    p.add_argument(
        "--zmp-source",
        choices=("sensors", "torques"),
        default=None,
        help="the measured ZMP from the sole sensors or from the joint torques and the model (default: "
        "sensors where the link reports sole forces, else torques)",
    )
    p.add_argument(
        "--ramp-seconds",
        type=argtypes.non_negative,
        default=3.0,
        help="dds link: ramp from the measured pose to the nominal pose over this long before imitating "
        "(default 3)",
    )
    p.add_argument(
        "--damp-seconds",
        type=argtypes.non_negative,
        default=1.0,
        help="dds link: after the loop ends (any reason), send damping commands (kp 0) this long (default 1)",
    )
    p.add_argument(
        "--max-start-tilt",
        type=argtypes.positive,
        default=15.0,
        help="dds link: refuse to start with the base tilted more than this [deg] (default 15)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="dds link: connect, print the robot's state and the start-up checks, send nothing (bring-up)",
    )
    p.add_argument("--rate", type=float, default=500.0, help="control rate [Hz] (default 500)")
    p.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="stop after S seconds, the last --stop-seconds + 0.1 s of them a ramp back to the start posture "
        "(default: run until Ctrl-C)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--controller", default="qp", choices=CONTROLLERS, help="controller (default qp)")
    p.add_argument(
        "--mocap-timeout", type=float, default=0.2, help="mocap older than this [s] → hold (default 0.2)"
    )
    p.add_argument(
        "--blend-seconds", type=float, default=0.5, help="hold ↔ live blend time [s] (default 0.5)"
    )
    p.add_argument(
        "--stop-seconds",
        type=float,
        default=0.5,
        help="Ctrl-C's ramp to hold, and the end of --seconds' ramp to the start posture [s] (default 0.5)",
    )
    p.add_argument(
        "--state-timeout-periods",
        type=float,
        default=3.0,
        help="robot state older than this many control periods: hold the last command until it is fresh "
        "(default 3)",
    )
    p.add_argument(
        "--state-lost-seconds",
        type=float,
        default=None,
        help="no robot state for this long [s]: the link is down, stop commanding and exit 3 (default 0.25; "
        "0.2 on a dds link, so that its damping starts within 0.25 s of the robot's last state)",
    )
    p.add_argument(
        "--max-lost-states",
        type=int,
        default=0,
        help="more robot states lost in one sequence gap stop commanding (exit 3; default 0)",
    )
    p.add_argument(
        "--max-extrapolation",
        type=float,
        default=0.05,
        help="extrapolate the newest mocap sample for at most this long [s], then hold (0: hold; default 0.05)",
    )
    p.add_argument(
        "--reference-smoothing",
        type=float,
        default=0.02,
        help="blend a new mocap sample's step in θ_K out over this long [s] (C¹; 0: switch at once; default 0.02)",
    )
    p.add_argument(
        "--calibrate-seconds",
        type=float,
        default=1.0,
        help="calibrate the retargeter on the first S s of frames (stand still; 0: neutral; default 1)",
    )
    p.add_argument(
        "--filter", default=None, help="retarget filter: one_euro, lowpass, none (default: config)"
    )
    p.add_argument("--mirror", action="store_true", help="mirror the human (left ↔ right)")
    p.add_argument(
        "--lookahead",
        type=float,
        default=0.0,
        metavar="S",
        help="play the stream S s behind its newest frame and step when the human steps, on the support "
        "phases of the frames S s ahead (>= 0.8 s; the delay is in the latency; 0: off, double support "
        "throughout; default 0)",
    )
    p.add_argument(
        "--local-port", type=int, default=0, help="local UDP port of the robot link (default: any)"
    )
    p.add_argument(
        "--spin-us", type=float, default=200.0, help="busy-wait before each deadline [µs] (default 200)"
    )
    p.add_argument(
        "--connect-timeout", type=float, default=5.0, help="wait this long for the first robot state [s]"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="real-time scheduling: the control loop and its DDS threads SCHED_FIFO 20 (else nice -10), the mocap "
        "worker SCHED_FIFO 10 (best effort)",
    )
    p.set_defaults(func=_cmd_live)

    p = subparsers.add_parser(
        "stream-replay",
        help="send a mocap recording over UDP in real time (the live stream schema)",
        description="Replay any mocap file (BVH, NTU, UTKinect, MSR, NPZ) as a live UDP skeleton stream at its "
        "own rate (x --rate-scale), optionally looping and pausing once (a dropout).",
    )
    p.add_argument(
        "file", help="mocap file, or `default` for the built-in default motion (waving while squatting)"
    )
    p.add_argument("--port", type=argtypes.port, required=True, help="destination UDP port (1-65535)")
    p.add_argument("--host", default="127.0.0.1", help="destination host (default 127.0.0.1)")
    p.add_argument("--loop", action="store_true", help="repeat the clip")
    p.add_argument(
        "--rate-scale", type=argtypes.positive, default=1.0, help="playback speed factor (default 1)"
    )
    p.add_argument(
        "--pause-at", type=argtypes.non_negative, default=None, help="pause after T seconds of sending"
    )
    p.add_argument(
        "--pause-for", type=argtypes.non_negative, default=None, help="pause for D seconds (with --pause-at)"
    )
    p.add_argument("--format", default=None, help="file format when the extension does not tell")
    p.add_argument(
        "--scale", type=argtypes.scale, default=None, help="metres per file unit, or m/cm/mm/inch/cmu for BVH"
    )
    p.set_defaults(func=_cmd_stream_replay)

    p = subparsers.add_parser(
        "sim-robot",
        help="a MuJoCo robot in its own process, in real time, behind the UDP robot protocol",
        description="Simulate the robot in MuJoCo in real time and serve it over UDP (wbc.live.protocol): "
        "STATE messages at --rate to the last client that said HELLO, COMMAND messages applied each period.",
    )
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument(
        "--link",
        choices=("udp", "dds"),
        default="udp",
        help="udp: the wbc UDP protocol (default); dds: a Unitree G1's low-level DDS topics and types, with the "
        "robot's motor law (the config's [unitree] table)",
    )
    p.add_argument("--port", type=int, default=None, help="udp: port to listen on (0: any; printed)")
    p.add_argument("--host", default="127.0.0.1", help="udp: address to bind (default 127.0.0.1)")
    p.add_argument("--domain", type=int, default=1, help="dds: DDS domain (default 1, as unitree_mujoco)")
    p.add_argument("--interface", default="lo", help="dds: network interface (default lo)")
    p.add_argument(
        "--rate", type=argtypes.positive, default=500.0, help="state/command rate [Hz] (default 500)"
    )
    p.add_argument(
        "--timestep",
        type=argtypes.positive,
        default=None,
        help="physics step [s] (default min(0.002, 1/rate))",
    )
    p.add_argument(
        "--seconds", type=argtypes.positive, default=None, help="stop after S seconds (default: until Ctrl-C)"
    )
    p.add_argument("--summary", default=None, help="write the summary JSON (truth: fell, heights) here")
    p.add_argument(
        "--realtime",
        action="store_true",
        help="real-time scheduling (SCHED_FIFO 20, else nice -10; best effort)",
    )
    p.set_defaults(func=_cmd_sim_robot)


def main(argv: list[str] | None = None) -> int:
    """``python -m wbc.live.cli {live,stream-replay,sim-robot} ...``"""
    parser = argparse.ArgumentParser(prog="wbc", description="Live mocap → robot commands.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    add_parsers(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except WbcError as exc:
        print(f"wbc: error: {exc}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
