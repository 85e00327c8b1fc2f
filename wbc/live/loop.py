"""The live loop: a live mocap stream retargeted causally, the balance controller at a fixed rate, a robot.

Process layout::

    mocap sender ──UDP JSON──► mocap worker process ──pipe──► control loop ──RobotInterface──► robot
                               (UdpSkeletonSource, part         (fixed rate,       (InProcessRobot, or
                                frames, causal Retargeter,       absolute           UdpRobot ─UDP─► sim-robot
                                θ̇ and CoG height per frame)      deadlines)         or real hardware)

The mocap worker is a separate process so that retargeting (about 0.25 ms per frame with the decoding;
`benchmarks/live_frame.py`) never delays a control tick. Per frame it computes the Skeleton part frames
(`part_orientations_frame`), `Retargeter.step` (causal filter, no look-ahead), θ̇ as the low-passed finite
difference of the filtered θ over the sender's time stamps, and the CoG height target: the CoG height of the
robot standing at that θ (`wbc.mocap.prepare.StandingHeight`). The
first `calibrate_seconds` of frames calibrate the retargeter (flat-foot pitch, scales; the subject should
stand still); `calibrate_seconds = 0` uses the neutral calibration.

Each control tick (period 1/rate, absolute deadlines, sleep then spin):

1. read the robot state; the robot watchdogs (below) stop commanding, or hold;
2. take the new mocap samples; θ_K, θ̇_K at the tick time: the newest sample extrapolated to first order
   with its θ̇ for at most `max_extrapolation` s, then held (θ̇_K = 0); where a new sample does not continue
   the reference, the step is blended out over `reference_smoothing` s (C¹, `LiveReference`);
3. mocap older than `mocap_timeout` (or none yet, or a stop request) blends smoothly (C¹ cosine ramp over
   `blend_seconds`) to holding the current commanded posture, balance still active; fresh frames blend back
   (with `lookahead`: once the frames in hand have run out for `mocap_timeout`);
4. support phase: double support (the feet stay where they are, the legs imitate in the null space of the
   foot and balance tasks), unless `lookahead` > 0: then the stream is played `lookahead` behind its
   newest frame on the support plan its frames give (`_Lookahead`), and the stepper steps as offline;
5. measured ZMP (Eq. 1) from the sole pressure forces at the sensor positions of the model FK of the
   commanded configuration q_cmd; the controller runs on q_cmd (`wbc.closed_loop.ClosedLoop`, as in `wbc.pipeline.run_imitation`); its θ̇
   is integrated into q_cmd; the joint targets are clamped to the position limits, to a step of v_max·dt
   and the velocity targets to ±v_max, and sent.

Robot watchdogs. Silence alone cannot tell a stalled robot (or a VM that did not schedule its process for
30 ms) from a dead one, so a dead robot is detected positively and silence is handled in two tiers. The
state's age counts only the robot's share: time this process itself was held up since that state came is
not counted (a stall of the whole computer delays both).

* gone: the link reports the robot gone (`RobotInterface.fault`; `UdpRobot`: the ICMP port unreachable
  that answers the first COMMAND sent to the closed port of an ended robot process, taken in within a
  period) → stop commanding, exit 3 (``robot_gone``). The port closes only when the kernel has torn the
  process down: Linux frees a dying process's memory before it closes its files, 2-11 ms after a SIGKILL of
  the ~250 MB sim-robot on a 2-core VM (`tests/live/test_live_processes.py` prints it), so the stale hold
  below has begun by then. A sequence gap of more than `max_lost_states` states (0: a
  dedicated link loses none) → the same (``robot_seq_gap``).
* stale: state older than `state_timeout_periods` periods (6 ms at 500 Hz) → hold: steps 2-5 compute
  nothing (mocap is still taken in), and the last position targets are sent again with zero velocity
  targets. Why re-send rather than go quiet, and why zero velocity: the targets stay exactly where the
  robot was last sent, a position servo stands still there, and the zero feed-forward makes the servo's D
  term pure damping (the last tick's feed-forward would keep pushing along the last motion); a robot-side
  command watchdog (hardware goes to damping when commands stop, which drops a standing humanoid) is not
  tripped by a stall of the robot's own state; a stalled peer that wakes up applies the newest of its queued
  commands, which is the same hold; and the re-sent commands are what elicits the ICMP port unreachable
  from a dead robot's host (silence would leave only the lost limit). Nothing is computed from the stale
  state (its ZMP is old). When fresh
  state returns the loop resumes from q_cmd as held; the reference, which the live mocap moved on meanwhile,
  is eased from the held one (θ̇_K = 0: the robot stood still) to the live one with the C¹ ramp of step 3
  over min(`blend_seconds`, 4 × the stall), so that the catch-up is gentle and a short stall costs a short
  ease. Holds are counted (metrics ``robot_stale_events``, ``robot_stale_ticks``, the first 100 in
  ``robot_stalls`` with their time and length) and ``robot_state_gap_ms_max`` is the longest time between
  two robot states (less this process's own hold-ups), stale or not.
* lost: no state for `state_lost_seconds` (default 0.25 s: 20 times the longest stall of the sim-robot
  process alone in 60-s runs on a shared 2-core VM, 13 ms, and above the whole-VM stalls of up to 140 ms
  seen there, which are not counted anyway; the robot holds its last targets meanwhile, as it does on its
  own when commands stop) → the link is down: stop commanding, exit 3 (``robot_state_lost``). This is how a dead robot is found where no
  positive sign comes (its host is down, ICMP filtered, a backend without `fault`).

Timing figures (`live_metrics`, in metrics.json): `deadline_miss_fraction` (ticks whose command went out
after the next deadline, plus skipped deadlines, over all deadlines), `period_jitter_us_p99`
(|t_start[k] − t_start[k−1] − 1/rate|), `latency_ms_p50/p99` (a mocap frame's arrival in the source to the
first command computed after its sample reached the loop: retargeting plus up to one control period, plus
a robot-state hold it fell into), and the worker's share `retarget_ms_p50/p99`.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlparse

import numpy as np

from wbc.balance.stepper import SteppingConfig
from wbc.balance.support import LivePlan
from wbc.closed_loop import CONTROLLERS, ClosedLoop, CommandLimiter, ImitationConfig, MotionSample
from wbc.errors import ConfigError, StreamError, WbcError
from wbc.jsonio import dumps
from wbc.live.interface import RobotInterface, RobotState, Ticker
from wbc.metrics import METRIC_KEYS, RunLog, compute_metrics
from wbc.mocap.prepare import StandingHeight
from wbc.model import RobotModel
from wbc.outputs import config_dict, save_run
from wbc.realtime import QuietGc

log = logging.getLogger(__name__)

GRAVITY = 9.81

#: Exit codes of `wbc live` by stop reason.
EXIT_CODES = {
    "completed": 0,
    "interrupted": 0,
    "fell": 1,
    "error": 2,
    "robot_gone": 3,
    "robot_state_lost": 3,
    "robot_seq_gap": 3,
    "aborted": 130,
}

LIVE_METRIC_KEYS = (
    "period_jitter_us_p99",
    "deadline_miss_fraction",
    "latency_ms_p50",
    "latency_ms_p99",
    "robot_stale_events",
    "robot_state_gap_ms_max",
)


def parse_udp_url(url: str, what: str) -> tuple[str, int]:
    """(host, port) of ``udp://HOST:PORT``; raises ConfigError otherwise."""
    u = urlparse(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != "udp" or not u.hostname or port is None:
        raise ConfigError(f"{what}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:9870), got {url!r}")
    return u.hostname, port


@dataclass
class LiveConfig:
    """Options of the live loop (times in s, rates in Hz)."""

    source: str = "udp://127.0.0.1:9870"  # mocap stream (wbc.mocap.stream schema)
    rate: float = 500.0  # control rate
    seconds: float | None = (
        None  # stop after this long, its last stop_seconds + 0.1 s a ramp to hold (None: until Ctrl-C)
    )
    controller: str = "qp"
    mocap_timeout: float = 0.2  # older mocap → blend to hold
    blend_seconds: float = 0.5  # hold ↔ live blend duration
    stop_seconds: float = (
        0.5  # Ctrl-C: ramp to hold over this long, then exit (the end of `seconds`: to rest)
    )
    state_timeout_periods: float = 3.0  # robot state older than this many periods → hold
    state_lost_seconds: float = 0.25  # no robot state for this long → the link is down: stop commanding
    max_lost_states: int = 0  # more robot states lost in a gap → stop commanding
    max_extrapolation: float = 0.05  # first-order extrapolation of the newest sample, then hold
    reference_smoothing: float = 0.02  # a new sample's step in θ_K blended out over this long (C¹) [s]
    velocity_cutoff: float = 10.0  # low-pass of the finite-difference θ̇ [Hz]
    calibrate_seconds: float = 1.0  # first frames used to calibrate the retargeter (0: neutral)
    filter: str | None = None  # retarget filter (default: the robot config's)
    mirror: bool = False
    spin_us: float = 200.0  # busy-wait this long before each deadline [µs]
    connect_timeout: float = 5.0  # wait for the first robot state
    source_timeout: float = 60.0  # wait for the mocap worker to start
    fall_height_fraction: float = 0.6
    fall_tilt_deg: float = 45.0
    stop_on_fall: bool = True
    unloaded_fall_seconds: float = 0.5  # without base height: both feet unloaded this long = fell
    zmp_source: str = "sensors"  # or "torques" (`ImitationConfig.zmp_source`)
    lookahead: float = 0.0  # play the stream this far behind its newest frame, stepping on its plan (0: off)
    support_lag: float = (
        0.3  # the support phases of a frame are decided this long after it (`StreamingSupport`)
    )

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}")
        if not (math.isfinite(self.rate) and 10.0 <= self.rate <= 5000.0):
            raise ConfigError(f"live: rate must be in 10..5000 Hz, got {self.rate}")
        for name in (
            "mocap_timeout",
            "blend_seconds",
            "stop_seconds",
            "state_timeout_periods",
            "state_lost_seconds",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"live: {name} must be a positive number, got {v}")
        if self.state_lost_seconds <= self.state_timeout_periods / self.rate:
            raise ConfigError(
                f"live: state_lost_seconds ({self.state_lost_seconds:g} s) must exceed the stale limit "
                f"state_timeout_periods / rate = {self.state_timeout_periods / self.rate:g} s"
            )
        if not (isinstance(self.max_lost_states, int) and self.max_lost_states >= 0):
            raise ConfigError(f"live: max_lost_states must be an integer >= 0, got {self.max_lost_states!r}")
        for name in ("max_extrapolation", "reference_smoothing", "calibrate_seconds", "spin_us"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"live: {name} must be >= 0, got {v}")
        if not (math.isfinite(self.support_lag) and self.support_lag > 0):
            raise ConfigError(f"live: support_lag must be a positive number [s], got {self.support_lag}")
        min_single = SteppingConfig().min_single_support
        need = self.support_lag + min_single
        if not (math.isfinite(self.lookahead) and (self.lookahead == 0.0 or self.lookahead >= need)):
            raise ConfigError(
                f"live: lookahead must be 0 (off: double support throughout) or >= {need:g} s (the support "
                f"phases' decision lag {self.support_lag:g} s plus the shortest single support stepped, "
                f"{min_single:g} s, so that a step is planned before it begins), "
                f"got {self.lookahead}"
            )
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"live: seconds must be positive, got {self.seconds}")
        parse_udp_url(self.source, "--source")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    def imitation_config(self) -> ImitationConfig:
        """The `ImitationConfig` equivalent (controller, rate) with this config in `extra`."""
        return ImitationConfig(
            controller=self.controller,
            rate=self.rate,
            physics_dt=plant_timestep(self.rate),
            seconds=self.seconds,
            fall_height_fraction=self.fall_height_fraction,
            fall_tilt_deg=self.fall_tilt_deg,
            stop_on_fall=self.stop_on_fall,
            zmp_source=self.zmp_source,
            extra={"live": asdict(self)},
        )


def plant_timestep(rate: float, max_step: float = 0.002) -> float:
    """The largest physics step [s] <= `max_step` that divides the control period 1/rate."""
    dt = 1.0 / rate
    n = max(1, math.ceil(dt / max_step - 1e-9))
    return dt / n


# ---------------------------------------------------------------------------------------------- samples
_SAMPLE_HEAD = struct.Struct("<ddddq")  # recv_time, t_sender, done_time, height, seq


@dataclass
class MocapSample:
    """One retargeted frame: arrival time in the source [s] (time.monotonic), sender time [s], time the
    worker finished it [s], frame seq, θ_K and θ̇_K (nj,) [rad, rad/s], CoG height target [m]."""

    recv_time: float
    t: float
    done_time: float
    seq: int
    theta: np.ndarray
    theta_dot: np.ndarray
    height: float

    def pack(self) -> bytes:
        return (
            b"S"
            + _SAMPLE_HEAD.pack(self.recv_time, self.t, self.done_time, self.height, self.seq)
            + np.ascontiguousarray(self.theta, dtype="<f8").tobytes()
            + np.ascontiguousarray(self.theta_dot, dtype="<f8").tobytes()
        )

    @classmethod
    def unpack(cls, data: bytes, nj: int) -> MocapSample:
        recv, t, done, h, seq = _SAMPLE_HEAD.unpack_from(data, 1)
        arr = np.frombuffer(data, dtype="<f8", count=2 * nj, offset=1 + _SAMPLE_HEAD.size)
        return cls(recv, t, done, seq, arr[:nj].copy(), arr[nj:].copy(), h)


class MocapFeed(Protocol):
    """What the loop needs from a live mocap input (`MocapInput`, or a test double)."""

    def poll(self) -> list[MocapSample]: ...

    def alive(self) -> bool: ...

    def stats(self) -> dict[str, Any]: ...


# ---------------------------------------------------------------------------------------------- worker
def _robot_spec(robot: RobotModel) -> str:
    src = Path(str(robot.config.source))
    return str(src) if src.is_file() else robot.config.name


def _send(sock: socket.socket, data: bytes) -> None:
    try:
        sock.send(data)
    except (BlockingIOError, InterruptedError):
        pass  # the parent is not reading: drop (it will see the mocap as stale)
    except OSError:
        pass


def _send_json(sock: socket.socket, kind: str, **payload: Any) -> None:
    _send(sock, b"J" + json.dumps({"kind": kind, **payload}, default=str).encode())


def mocap_worker(fd: int, robot_spec: str, host: str, port: int, opts: dict[str, Any]) -> None:  # noqa: C901
    """The mocap worker process: receive frames, retarget each one causally, send `MocapSample`s to the
    parent over the SOCK_SEQPACKET socket `fd`; ends on b"stop" or when the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    conn = socket.socket(fileno=fd)
    fifo = opts.get("fifo")
    try:
        if fifo:  # below the control loop's real-time priority, above everything else
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo)))
        else:
            os.nice(int(opts.get("nice", 0)))
    except (AttributeError, OSError):
        pass
    try:
        from wbc.mocap.retarget import Retargeter
        from wbc.mocap.skeleton import Skeleton, part_orientations_frame
        from wbc.mocap.stream import UdpSkeletonSource

        source = UdpSkeletonSource(port, host)
        robot = RobotModel(robot_spec)
        retargeter = Retargeter(robot, mirror=bool(opts["mirror"]), filter=opts["filter"])
        retargeter.reset()
        height = StandingHeight(robot)
        support = None
        if float(opts.get("lookahead", 0.0)) > 0.0:
            from wbc.mocap.support import StreamingSupport

            support = StreamingSupport(lag=float(opts["support_lag"]))
    except WbcError as exc:
        _send_json(conn, "error", message=str(exc))
        return
    except Exception as exc:  # noqa: BLE001 - report anything to the parent, which raises it
        _send_json(conn, "error", message=f"{type(exc).__name__}: {exc}")
        return
    conn.setblocking(False)
    # the set-up objects (models, numpy, pinocchio) never become garbage: freezing them keeps a full cyclic
    # collection, which the per-frame allocations trigger now and then, at ~0.03 ms instead of ~20 ms
    gc.collect()
    gc.freeze()
    _send_json(conn, "ready", port=source.port, host=source.host)
    sock_fd = source.fileno()  # select() on the source's socket
    conn_fd = conn.fileno()
    nj = robot.nj
    cutoff = float(opts["velocity_cutoff"])
    calib_seconds = float(opts["calibrate_seconds"])
    calib: list[Any] = []
    calibrated = calib_seconds <= 0
    calibration: Any = None  # a wbc.mocap.retarget.Calibration once estimated
    prev_t: float | None = None
    prev_theta = np.zeros(nj)
    theta_dot = np.zeros(nj)
    counters = {
        "frames": 0,
        "samples": 0,
        "phases": 0,
        "support_errors": 0,
        "skipped_backlog": 0,
        "retarget_errors": 0,
        "restarts": 0,
    }
    last_stats = time.monotonic()

    def stats() -> dict[str, Any]:
        return {**counters, "source": source.stats, "dropped": source.dropped}

    feet_of: dict[tuple[str, ...], dict[str, dict[str, int]]] = {}

    def decide_support(frame: Any) -> None:
        """The support phases this frame decides (`StreamingSupport`), sent as a b"P" message."""
        names = frame.names
        idx = feet_of.get(names)
        if idx is None:
            kinds = ["ankle"] + (["toe"] if "left_toe" in names and "right_toe" in names else [])
            idx = {side: {k: names.index(f"{side}_{k}") for k in kinds} for side in ("left", "right")}
            feet_of[names] = idx
        pts = {side: {k: frame.positions[j] for k, j in kinds.items()} for side, kinds in idx.items()}
        try:
            decided = support.push(frame.t, pts)  # type: ignore[union-attr]
        except Exception as exc:  # noqa: BLE001 - the worker goes on; its frames are decided at the next push
            counters["support_errors"] += 1
            if counters["support_errors"] <= 3:
                _send_json(conn, "warning", message=f"frame {frame.seq}: no support phase: {exc}")
            return
        if decided:
            counters["phases"] += len(decided)
            _send(conn, b"P" + np.asarray(decided, dtype="<f8").tobytes())

    def process(frame: Any) -> None:
        nonlocal calibrated, calib, calibration, prev_t, prev_theta, theta_dot
        counters["frames"] += 1
        if not calibrated:
            if calib and calib[0].names != frame.names:
                calib = []
            calib.append(frame)
            if frame.t - calib[0].t >= calib_seconds and len(calib) >= 5:
                sk = Skeleton(
                    calib[0].names,
                    np.stack([f.positions for f in calib]),
                    np.array([f.t for f in calib]),
                    source="live calibration",
                    confidence=np.stack([f.confidence for f in calib]),
                )
                calibration = retargeter.calibrate(sk)
                retargeter.reset(calibration=calibration)
                calibrated = True
                _send_json(conn, "calibration", **calibration.as_dict())
            return
        parts = part_orientations_frame(frame.positions, frame.names)
        if prev_t is not None and frame.t <= prev_t:  # a restarted sender: start a new sequence
            retargeter.reset(calibration=calibration)
            prev_t = None
            counters["restarts"] += 1
        try:
            theta = retargeter.step(frame.t, parts)
        except WbcError as exc:
            counters["retarget_errors"] += 1
            if counters["retarget_errors"] <= 3:
                _send_json(conn, "warning", message=f"frame {frame.seq} dropped: {exc}")
            return
        if prev_t is None:
            theta_dot = np.zeros(nj)
        else:
            h = frame.t - prev_t
            raw = (theta - prev_theta) / h
            r = 2.0 * math.pi * cutoff * h
            theta_dot = theta_dot + (r / (r + 1.0)) * (raw - theta_dot)
        prev_t, prev_theta = frame.t, theta
        sample = MocapSample(
            frame.recv_time, frame.t, time.monotonic(), frame.seq, theta, theta_dot, height(theta)
        )
        counters["samples"] += 1
        _send(conn, sample.pack())

    def take(frame: Any) -> None:  # (the sample goes out before the support decision: its latency first)
        process(frame)
        if support is not None:
            decide_support(frame)

    try:
        while True:
            try:
                ready, _, _ = select.select([sock_fd, conn_fd], [], [], 0.25)
            except InterruptedError:
                continue
            if conn_fd in ready:
                try:
                    msg = conn.recv(64)
                except (BlockingIOError, InterruptedError):
                    msg = b"?"
                except OSError:
                    msg = b""
                if msg in (b"", b"stop"):  # stop, or the parent is gone (EOF)
                    break
            if sock_fd in ready:
                frames = source.poll_frames()  # every good frame is retargeted, oldest first
                if len(frames) > 3:  # far behind: keep the newest few (the filter copes with the gap)
                    counters["skipped_backlog"] += len(frames) - 3
                    frames = frames[-3:]
                for frame in frames:
                    take(frame)
            now = time.monotonic()
            if now - last_stats >= 1.0:
                last_stats = now
                _send_json(conn, "stats", stats=stats())
    finally:
        _send_json(conn, "stats", stats=stats(), final=True)
        source.close()
        conn.close()


class MocapInput:
    """The parent's handle on the mocap worker process (`MocapFeed`).

    The worker is ``python -m wbc.live.loop`` (a plain subprocess, single-threaded BLAS), connected by a
    SOCK_SEQPACKET socket pair. It runs at `nice` +10 so that it never delays a control tick at normal
    priority, or with `fifo` at that SCHED_FIFO priority (best effort; give one below the control loop's
    when that runs real-time). `start()` spawns it and waits until its UDP source is bound (`port` then
    holds the bound port, useful with port 0); `poll()` returns the samples that came since the last call;
    `stop()` ends it.
    """

    def __init__(self, robot: RobotModel, cfg: LiveConfig, nice: int = 10, fifo: int | None = None) -> None:
        self.host, self.port = parse_udp_url(cfg.source, "--source")
        self.nj = robot.nj
        self.cfg = cfg
        self._robot_spec = _robot_spec(robot)
        self._opts = {
            "mirror": cfg.mirror,
            "filter": cfg.filter,
            "velocity_cutoff": cfg.velocity_cutoff,
            "calibrate_seconds": cfg.calibrate_seconds,
            "lookahead": cfg.lookahead,
            "support_lag": cfg.support_lag,
            "nice": nice,
            "fifo": fifo,
        }
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._buf = bytearray(1 << 16)
        self._stats: dict[str, Any] = {}
        self.calibration: dict[str, Any] | None = None
        self.warnings: list[str] = []
        self._support: list[tuple[float, int]] = []

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"

    def start(self, timeout: float = 60.0) -> None:
        """Spawn the worker and wait until it is ready; raises StreamError if its source cannot start
        within `timeout` [s]."""
        self.launch()
        self.wait_ready(timeout)

    def launch(self) -> None:
        """Spawn the worker (returns at once; then `wait_ready`)."""
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        env = dict(os.environ)
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = "1"
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        args = [
            sys.executable,
            "-m",
            "wbc.live.loop",
            str(child.fileno()),
            self._robot_spec,
            self.host,
            str(self.port),
            json.dumps(self._opts),
        ]
        try:
            self._proc = subprocess.Popen(args, pass_fds=(child.fileno(),), env=env, stdin=subprocess.DEVNULL)
        except OSError as exc:
            parent.close()
            raise StreamError(f"mocap source {self.url}: cannot start the worker process: {exc}") from exc
        finally:
            child.close()
        parent.setblocking(False)
        self._sock = parent

    def _recv(self) -> bytes | None:
        if self._sock is None:
            return None
        try:
            n = self._sock.recv_into(self._buf)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None
        return bytes(self._buf[:n]) if n else None

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Wait until the worker's UDP source is bound; raises StreamError on failure or timeout [s]."""
        deadline = time.monotonic() + timeout
        while True:
            data = self._recv()
            if data is None:
                if not self.alive():
                    self.stop()
                    raise StreamError(f"mocap source {self.url}: the worker process ended at start")
                if time.monotonic() > deadline:
                    self.stop()
                    raise StreamError(
                        f"mocap source {self.url}: the worker did not start within {timeout:g} s"
                    )
                time.sleep(0.01)
                continue
            if data[:1] != b"J":
                continue
            msg = json.loads(data[1:])
            if msg["kind"] == "ready":
                self.host, self.port = msg["host"], int(msg["port"])
                return
            if msg["kind"] == "error":
                self.stop()
                raise StreamError(f"mocap source {self.url}: {msg['message']}")

    def poll(self) -> list[MocapSample]:
        out: list[MocapSample] = []
        while True:
            data = self._recv()
            if data is None:
                return out
            if data[:1] == b"S":
                out.append(MocapSample.unpack(data, self.nj))
            elif data[:1] == b"P":
                pairs = np.frombuffer(data, dtype="<f8", offset=1).reshape(-1, 2)
                self._support.extend((float(t), int(c)) for t, c in pairs)
            elif data[:1] == b"J":
                self._info(json.loads(data[1:]))

    def poll_support(self) -> list[tuple[float, int]]:
        """The support phases decided since the last call: (sender time [s], DOUBLE / LEFT / RIGHT code) of
        frames, oldest first (with `LiveConfig.lookahead`; call `poll` first)."""
        out, self._support = self._support, []
        return out

    def _info(self, msg: dict[str, Any]) -> None:
        kind = msg.get("kind")
        if kind == "stats":
            self._stats = msg["stats"]
        elif kind == "calibration":
            self.calibration = {k: v for k, v in msg.items() if k != "kind"}
            log.info("live: retargeter calibrated: %s", self.calibration)
        elif kind == "warning":
            self.warnings.append(str(msg.get("message")))
            log.warning("live mocap: %s", msg.get("message"))

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stats(self) -> dict[str, Any]:
        return dict(self._stats)

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the worker to stop, collect its final counters, and make sure it is gone (idempotent)."""
        proc, sock = self._proc, self._sock
        if proc is None or sock is None:
            return
        try:
            sock.send(b"stop")
        except OSError:
            pass
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            data = self._recv()
            if data is None:
                if proc.poll() is not None:
                    break
                time.sleep(0.005)
                continue
            if data[:1] == b"J":
                msg = json.loads(data[1:])
                self._info(msg)
                if msg.get("final"):
                    break
        try:
            proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=2.0)
        sock.close()
        self._proc = self._sock = None


# ---------------------------------------------------------------------------------------------- reference
def _hermite(p0, m0, p1, m1, h: float, u: float):
    """The cubic Hermite from (p0, rate m0) to (p1, rate m1) over an interval of length h [s] at u = t / h
    in [0, 1]: (value, rate)."""
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1.0, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    r00, r10, r01, r11 = 6 * u2 - 6 * u, 3 * u2 - 4 * u + 1.0, -6 * u2 + 6 * u, 3 * u2 - 2 * u
    return h00 * p0 + h10 * h * m0 + h01 * p1 + h11 * h * m1, (r00 * p0 + r01 * p1) / h + r10 * m0 + r11 * m1


class LiveReference:
    """θ_K, θ̇_K and the height target at any time from the newest mocap sample: first-order
    extrapolation with its θ̇ for at most `max_extrapolation` [s], then held with θ̇_K = 0.

    A new sample rarely lands where the extrapolation of the one before had got to, and switching to it at
    once steps θ_K (the posture task then asks a jump of the joints: measured on TALOS, cmu-13_26 at 120 Hz,
    θ_K's acceleration 1660 rad/s² RMS on the worst joint against 91 offline). With `smoothing` T > 0 [s] the
    difference (angle and rate) between the reference as it was and the new sample's is blended out over T by
    a cubic Hermite (C¹: the reference's angle and rate stay continuous), and the reference reaches the new
    sample's extrapolation T after it arrived."""

    def __init__(self, robot: RobotModel, max_extrapolation: float, smoothing: float = 0.0) -> None:
        self.lower, self.upper = robot.q_lower, robot.q_upper
        self.max_extrapolation = max_extrapolation
        self.smoothing = smoothing
        self.latest: MocapSample | None = None
        self._d: np.ndarray | None = None  # the angle difference to blend out [rad], since `_t_d`
        self._d_rate = np.zeros(0)  # the rate difference [rad/s]
        self._t_d = 0.0

    def add(self, sample: MocapSample) -> None:
        if self.latest is None or sample.recv_time >= self.latest.recv_time:
            if self.latest is not None and self.smoothing > 0.0:
                now = sample.recv_time
                theta, theta_dot = self._unclipped(now)
                theta_new, theta_dot_new = self._extrapolated(sample, now)
                self._d, self._d_rate, self._t_d = theta - theta_new, theta_dot - theta_dot_new, now
            self.latest = sample

    def age(self, now: float) -> float:
        """Seconds since the newest sample arrived (inf before the first)."""
        return math.inf if self.latest is None else now - self.latest.recv_time

    def _extrapolated(self, s: MocapSample, now: float) -> tuple[np.ndarray, np.ndarray]:
        h = now - s.recv_time
        if h <= self.max_extrapolation:
            return s.theta + s.theta_dot * max(h, 0.0), s.theta_dot
        return s.theta + s.theta_dot * self.max_extrapolation, np.zeros_like(s.theta_dot)

    def _unclipped(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        s = self.latest
        if s is None:
            raise StreamError("live reference: no mocap sample yet")
        theta, theta_dot = self._extrapolated(s, now)
        if self._d is not None:
            T = self.smoothing
            u = (now - self._t_d) / T
            if u >= 1.0:
                self._d = None
            elif u > 0.0:  # (the difference and its rate to 0 and 0)
                d, d_rate = _hermite(self._d, self._d_rate, 0.0, 0.0, T, u)
                theta, theta_dot = theta + d, theta_dot + d_rate
            else:
                theta, theta_dot = theta + self._d, theta_dot + self._d_rate
        return theta, theta_dot

    def at(self, now: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(θ_K (nj,) [rad], θ̇_K (nj,) [rad/s], height [m]) at time `now` [s]; needs a sample."""
        theta, theta_dot = self._unclipped(now)
        assert self.latest is not None
        return np.clip(theta, self.lower, self.upper), theta_dot, self.latest.height


class DelayedReference:
    """θ_K, θ̇_K and the height target at a time of the sender's clock [s] from the buffered mocap samples:
    the look-ahead's reference (`LiveConfig.lookahead`), which plays the stream behind its newest sample.

    Between two samples a cubic Hermite with the central-difference rates (Catmull-Rom: θ_K is C¹ across
    samples, which a linear interpolation's rate steps are not); before the first sample the first, after
    the newest the newest, held (θ̇_K = 0). Samples older than `keep` [s] behind the time played are
    dropped. A sender that restarts (its time goes back) starts a new buffer."""

    def __init__(self, robot: RobotModel, keep: float = 1.0) -> None:
        self.lower, self.upper = robot.q_lower, robot.q_upper
        self.keep = keep
        self._t: list[float] = []
        self._s: list[MocapSample] = []
        self._i = 0  # the interval [i, i + 1] the last query fell in

    def add(self, sample: MocapSample) -> None:
        if self._t and sample.t <= self._t[-1]:
            if sample.t < self._t[-1] - 1.0:  # (a restarted sender; a reordered datagram is dropped)
                self._t, self._s, self._i = [], [], 0
            else:
                return
        self._t.append(sample.t)
        self._s.append(sample)

    @property
    def newest(self) -> float:
        """The newest sample's sender time [s] (−inf before the first)."""
        return self._t[-1] if self._t else -math.inf

    @property
    def oldest(self) -> float:
        return self._t[0] if self._t else math.inf

    def _theta(self, k: int) -> np.ndarray:
        return self._s[min(max(k, 0), len(self._s) - 1)].theta

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(θ_K (nj,) [rad], θ̇_K (nj,) [rad/s], height [m]) at sender time `tau` [s]; needs a sample."""
        t, s = self._t, self._s
        if not t:
            raise StreamError("delayed reference: no mocap sample yet")
        if tau <= t[0] or len(t) == 1:
            a = s[0] if tau <= t[0] else s[-1]
            return np.clip(a.theta, self.lower, self.upper), np.zeros_like(a.theta), a.height
        if tau >= t[-1]:
            return np.clip(s[-1].theta, self.lower, self.upper), np.zeros_like(s[-1].theta), s[-1].height
        i = min(self._i, len(t) - 2)
        if t[i] > tau:
            i = 0
        while t[i + 1] < tau:
            i += 1
        self._i = i
        t0, t1 = t[i], t[i + 1]
        h = t1 - t0
        p0, p1 = s[i].theta, s[i + 1].theta
        m0 = (p1 - self._theta(i - 1)) / (t1 - t[max(i - 1, 0)]) if i > 0 else (p1 - p0) / h
        m1 = (self._theta(i + 2) - p0) / (t[min(i + 2, len(t) - 1)] - t0) if i + 2 < len(t) else (p1 - p0) / h
        u = (tau - t0) / h
        theta, theta_dot = _hermite(p0, m0, p1, m1, h, u)
        height = s[i].height + u * (s[i + 1].height - s[i].height)
        while len(t) > 2 and t[1] < tau - self.keep:  # (the buffer keeps `keep` s behind)
            del t[0], s[0]
            self._i = max(self._i - 1, 0)
        return np.clip(theta, self.lower, self.upper), theta_dot, height


class HoldBlend:
    """The hold weight w ∈ [0, 1] (0: follow the mocap, 1: hold): a linear ramp u moved towards its target
    at 1/seconds per second, w = (1 − cos πu)/2 (continuous rate). Starts at hold (u = 1)."""

    def __init__(self) -> None:
        self.u = 1.0

    def step(self, hold: bool, dt: float, seconds: float) -> tuple[float, float]:
        """Advance by dt [s]; returns (w, dw/dt [1/s])."""
        du = dt / seconds
        u_new = min(1.0, self.u + du) if hold else max(0.0, self.u - du)
        rate = (u_new - self.u) / dt
        self.u = u_new
        w = 0.5 - 0.5 * math.cos(math.pi * u_new)
        return w, 0.5 * math.pi * math.sin(math.pi * u_new) * rate


class _Lookahead:
    """The stream played `LiveConfig.lookahead` [s] behind, on the support plan its frames give.

    The mocap worker decides each frame's support phase `support_lag` after it (`StreamingSupport`); those
    phases, held between frames, fill the `LivePlan` at the control rate from the first frame on (plan
    sample i is sender time τ₀ + i/rate), and the stepper steps on it as it does offline. The played time
    follows the clock `lookahead` behind the newest frame (its arrival time on this clock: sender time plus
    the least arrival offset seen), so a single support is in the plan `lookahead − support_lag` before it
    is played. It stands still while the stepper holds the motion (a lift waiting for the weight shift, a
    sole not down), never runs past the plan (`starved_ticks`: the stream came late or ended; the motion
    delay, the played time behind the stream, is taken on the other ticks), and catches up at
    `CATCH_UP` × speed in double support with no single support planned within 0.1 s (a weight shift or
    recentring just runs faster). A sender that restarts (its time goes
    back) ends the playing: the loop holds the posture (logged)."""

    CATCH_UP = 1.25

    def __init__(
        self, robot: RobotModel, cfg: LiveConfig, icfg: ImitationConfig, n_ticks: int | None
    ) -> None:
        self.cfg, self.dt = cfg, cfg.dt
        st = icfg.stepping
        cap = n_ticks + 16 if n_ticks else 1 << 15
        self.plan = LivePlan(cfg.rate, st.min_single_support, st.weight_shift_seconds, capacity=cap)
        self.ref = DelayedReference(robot)
        self.offset = math.inf  # arrival (this clock) minus sender time, the least over the samples [s]
        self.tau0: float | None = None  # the sender time of plan sample 0 [s]
        self.tau = 0.0  # the sender time played [s]
        self.index = 0
        self.speed = 1.0
        self.playing = False
        self.restarted = False
        self._now = 0.0
        self._decided: list[tuple[float, int]] = []
        self._prev_code: int | None = None
        self._delay: list[float] = []
        self.hold_ticks = self.starved_ticks = self.catch_up_ticks = 0
        self.starved_seconds = 0.0  # [s] the plan has run out for, in a row
        self.n_decided = 0

    def take(self, samples: list[MocapSample], decided: list[tuple[float, int]], now: float) -> None:
        """This tick's new samples and decided phases; `now` [s] this clock."""
        self._now = now
        for s in samples:
            if s.t < self.ref.newest - 1.0 and not self.restarted:
                self.restarted = True
                log.error(
                    "live: the mocap sender restarted; the look-ahead's plan ends here: holding the posture"
                )
            self.ref.add(s)
            self.offset = min(self.offset, s.recv_time - s.t)
        if self.restarted:
            self.playing = False
            return
        self._decided.extend(decided)
        self.n_decided += len(decided)
        if self.tau0 is None:
            if not (self._decided and math.isfinite(self.offset)):
                return
            if now - self.offset - self.cfg.lookahead < self.ref.oldest:
                return
            self.tau0 = self.tau = max(self.ref.oldest, self._decided[0][0])
        plan, tau0 = self.plan, self.tau0
        for t_frame, code in self._decided:  # a frame's phase holds until the next frame
            if self._prev_code is not None:
                n_to = math.ceil((t_frame - tau0) / self.dt - 1e-9)
                if n_to > plan.n:
                    plan.extend(np.full(n_to - plan.n, self._prev_code, dtype=np.int8))
            self._prev_code = code
        self._decided.clear()
        self.playing = plan.n > 0

    @property
    def t_motion(self) -> float:
        """The motion time played [s] from the plan's first sample (0 before)."""
        return 0.0 if self.tau0 is None else self.tau - self.tau0

    def reference(self, t_run: float) -> tuple[np.ndarray, np.ndarray, float]:
        """θ_K, θ̇_K, height at the time played; `t_run` [s] the run clock (the plan's `times`)."""
        if math.isnan(self.plan.times[self.index]):
            self.plan.times[self.index] = t_run
        theta, theta_dot, height = self.ref.at(self.tau)
        return theta, theta_dot * self.speed, height

    def played_until(self) -> float:
        """The sender time played [s]."""
        return self.tau if self.playing else -math.inf

    def advance(self, hold: bool, stepper: Any) -> None:
        """To the next tick's time: unless the stepper holds the motion (`hold`)."""
        if not self.playing or self.tau0 is None:
            return
        delay = self._now - self.offset - self.tau
        if hold:
            self.hold_ticks += 1
            self._delay.append(delay)
            return
        plan, dt = self.plan, self.dt
        behind = self._now + dt - self.offset - self.cfg.lookahead - self.tau
        speed = 1.0
        if behind > 2.0 * dt and not (stepper is not None and stepper.current != 0):
            j = self.index
            k = min(j + int(round(0.1 * self.cfg.rate)), plan.n)
            if not plan.planned[j:k].any() and not plan.shift[j:k].any():
                speed = self.CATCH_UP
                self.catch_up_ticks += 1
        tau = self.tau + speed * dt
        index = int(round((tau - self.tau0) / dt))
        if index > plan.n - 1:  # (the frames in hand ran out: no delay of the look-ahead's making)
            self.starved_ticks += 1
            self.starved_seconds += dt
            index = plan.n - 1
            tau = self.tau0 + index * dt
        else:
            self.starved_seconds = 0.0
            self._delay.append(delay)
        self.tau, self.index, self.speed = tau, index, speed

    def phases(self, t_motion: np.ndarray) -> np.ndarray:
        """The plan's human phases at the motion times played (s, per logged tick)."""
        idx = np.clip(np.round(np.asarray(t_motion, dtype=float) * self.cfg.rate).astype(int), 0, None)
        out = np.zeros(len(idx), dtype=np.int8)
        ok = idx < self.plan.n
        out[ok] = self.plan.phase[idx[ok]]
        return out

    def steps_planned(self) -> int:
        planned = self.plan.planned[: self.index + 1] != 0
        return int(np.count_nonzero(np.diff(np.r_[0, planned].astype(int)) == 1))

    def metrics(self) -> dict[str, Any]:
        return {
            "lookahead_s": self.cfg.lookahead,
            "support_lag_s": self.cfg.support_lag,
            "motion_delay_ms_p50": _percentile(self._delay, 50, 1e3),
            "motion_delay_ms_max": float(np.max(self._delay) * 1e3) if self._delay else None,
            "lookahead_hold_ticks": self.hold_ticks,
            "lookahead_starved_ticks": self.starved_ticks,
            "lookahead_catch_up_ticks": self.catch_up_ticks,
            "lookahead_phases_decided": self.n_decided,
            "lookahead_restarted": self.restarted,
        }


# ---------------------------------------------------------------------------------------------- run
@dataclass
class LiveMotion:
    """What the run followed, in the `wbc.mocap.prepare.MotionLike` form (times on the run clock, s from the
    first tick): θ_K, θ̇_K per tick; the mocap samples' arrival times and θ_K."""

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    phase: np.ndarray
    t_mocap: np.ndarray
    theta_mocap: np.ndarray
    # with a look-ahead: the motion time each tick played [s] (held while the stepper holds the motion); the
    # plan's single supports are found in θ by it, not by the run clock (`wbc.metrics.swing_apex_metrics`)
    t_played: np.ndarray | None = None


@dataclass
class LiveResult:
    """metrics, the run log, per-tick timing arrays, the motion followed, why it stopped, the exit code
    and message, and an unexpected exception if one ended the run."""

    metrics: dict[str, Any]
    runlog: RunLog
    timing: dict[str, np.ndarray]
    motion: LiveMotion
    reason: str
    exit_code: int
    message: str
    error: BaseException | None = None


@dataclass
class _Timing:
    deadline: list = field(default_factory=list)
    start: list = field(default_factory=list)
    end: list = field(default_factory=list)
    state_age: list = field(default_factory=list)
    mocap_age: list = field(default_factory=list)
    hold: list = field(default_factory=list)
    new_samples: list = field(default_factory=list)
    stale: list = field(default_factory=list)
    robot_age: list = field(default_factory=list)


def _percentile(x: list | np.ndarray, q: float, scale: float = 1.0) -> float | None:
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q) * scale) if a.size else None


def run_live(  # noqa: C901
    robot: RobotModel,
    link: RobotInterface,
    cfg: LiveConfig,
    mocap: MocapFeed | None = None,
    *,
    interrupt: threading.Event | None = None,
    abort: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
    start_up: Callable[[], bool] | None = None,
) -> LiveResult | None:
    """Run the live loop until `cfg.seconds`, `interrupt` (ramp to hold, then stop), `abort` (stop now), a
    robot-link fault or a fall. `start_up` (e.g. a robot's start-up ramp) runs once the controller is built,
    right before the loop, so that no set-up time falls between them; if it returns False, so does nothing
    else and the result is None. Connects `link` first (waits for its first state; StreamError if none
    comes). Once the loop runs it never raises: the result says why it stopped (`reason`, `exit_code`,
    `message`; an unexpected exception is in `error`) and holds the logs."""
    dt = cfg.dt
    icfg = cfg.imitation_config()
    limiter = CommandLimiter(robot, dt)
    state_timeout = cfg.state_timeout_periods * dt
    n_ticks = None if cfg.seconds is None else int(round(cfg.seconds * cfg.rate))
    look = _Lookahead(robot, cfg, icfg, n_ticks) if cfg.lookahead > 0.0 else None
    loop = ClosedLoop(robot, icfg, limiter=limiter, plan=look.plan if look is not None else None)
    controller = loop.controller
    ref = LiveReference(robot, cfg.max_extrapolation, cfg.reference_smoothing)
    blend = HoldBlend()

    t_started: float | None = None
    if start_up is not None:
        gc.collect()
        gc.freeze()  # (so that QuietGc's collection before the first tick scans only what the start-up made)
        try:
            started = start_up()
        except BaseException:
            gc.unfreeze()
            raise
        if not started:
            gc.unfreeze()
            return None
        t_started = clock()
    state0 = link.connect(cfg.connect_timeout)
    theta0 = np.clip(state0.theta, robot.q_lower, robot.q_upper)
    loop.reset(robot.standing(theta0))
    h_hold = StandingHeight(robot)(theta0)
    h_current = h_hold
    theta_hold = theta0.copy()
    theta_rest, h_rest = theta0.copy(), h_hold  # where a timed run ends (the start posture)
    z0 = float(state0.p_world_base[2]) if state0.p_world_base is not None else None

    tim = _Timing()
    samples: list[MocapSample] = []
    pending: list[MocapSample] = []  # samples no command has been computed from yet (latency)
    latency: list[float] = []
    reason, message = "completed", ""
    error: BaseException | None = None
    fall_time: float | None = None
    fault: dict[str, Any] = {}
    stopping = interrupted = False
    ramp_tick: int | None = None  # the tick the stop ramp began (Ctrl-C, or the end of a timed run)
    stop_tick: int | None = None
    # a timed run ends back at its start posture, balanced: the robot keeps the last targets after the loop
    # exits, and a posture caught mid-motion can topple with no balance behind it (TALOS's arms held out
    # sideways need 87 % of the torso's effort limit and all the shoulders': it sagged and fell within 0.5 s)
    end_ramp_from = (
        None if n_ticks is None else max(0, n_ticks - int(round((cfg.stop_seconds + 0.1) * cfg.rate)))
    )
    hold_entries = 0
    was_live = False
    unloaded_since: float | None = None
    worker_dead_logged = False
    last_cmd_time = math.nan
    last_state_seq = state0.seq
    last_recv, held_up = state0.recv_time, 0.0
    prev_start: float | None = None
    # robot-state holds (stale state): events, ticks, the longest gap between two states
    stale_since: float | None = None  # run time the current hold began [s]
    stale_ticks = stale_events = 0
    stalls: list[dict[str, float]] = []
    gap_max = 0.0
    resume_seconds: float | None = None  # the ease back to the live reference after a hold [s]
    zero_rate = np.zeros(robot.nj)
    # what the previous tick computed (the first tick computes; a hold repeats them)
    theta_cmd = limiter.prev.copy() if limiter.prev is not None else theta0.copy()
    th_K, thd_K, w = theta_hold.copy(), np.zeros(robot.nj), 1.0

    quiet = QuietGc(every=max(1, int(round(cfg.rate))), min_budget=0.6 * dt)
    k = 0

    def idle(budget: float) -> None:
        if not quiet.idle(budget):
            link.wait_readable(budget)  # robot data is taken in as it arrives (accurate state age)

    quiet.__enter__()
    ticker = Ticker(dt, spin=cfg.spin_us * 1e-6, clock=clock)
    t0 = ticker.t0
    wall0 = clock()
    try:
        while n_ticks is None or k < n_ticks:
            if abort is not None and abort.is_set():
                reason, message = "aborted", "stopped at once by a second interrupt"
                break
            deadline = ticker.wait(idle)
            t_start = clock()
            state: RobotState = link.read_state()
            # -- robot watchdogs. The age the robot is answerable for excludes the time this process itself
            # was held up since that state came (a stall of the whole computer delays both; the robot then
            # answers within a period)
            age = clock() - state.recv_time
            late = max(0.0, t_start - prev_start - dt) if prev_start is not None else 0.0
            gap: float | None = None  # robot's share of the time since the previous state [s]
            if state.recv_time != last_recv:
                # this tick's lateness is this process's hold-up: after the new state came (it was taken in,
                # then this process stalled) as far as the state's age allows, the rest before it
                after = min(late, age)
                if prev_start is not None:  # (not from the connection: set-up time is no robot stall)
                    gap = max(0.0, state.recv_time - last_recv - held_up - (late - after))
                    gap_max = max(gap_max, gap)
                last_recv, held_up = state.recv_time, after
            else:
                held_up += late
            prev_start = t_start
            age_robot = age - held_up
            gone = link.fault()
            if gone is not None:  # positively gone (e.g. its port closed): no waiting for silence
                reason = "robot_gone"
                message = f"{gone}: the robot link is down; stopped commanding"
                fault = {"state_age_ms": age * 1e3, "seq": state.seq, "t": t_start - t0}
                break
            if state.lost > cfg.max_lost_states:
                reason = "robot_seq_gap"
                message = (
                    f"robot state sequence gap: {state.lost} state(s) lost before seq {state.seq} "
                    f"(allowed {cfg.max_lost_states}); stopped commanding"
                )
                fault = {"lost": state.lost, "seq": state.seq, "t": t_start - t0}
                break
            if age_robot > cfg.state_lost_seconds:
                reason = "robot_state_lost"
                message = (
                    f"no robot state for {age * 1e3:.0f} ms (limit state_lost_seconds = "
                    f"{cfg.state_lost_seconds * 1e3:.0f} ms; held the last command from "
                    f"{state_timeout * 1e3:.1f} ms on; last seq {state.seq}): the robot link is down; "
                    "stopped commanding"
                )
                fault = {
                    "state_age_ms": age * 1e3,
                    "controller_held_up_ms": held_up * 1e3,
                    "seq": state.seq,
                    "t": t_start - t0,
                }
                break
            stale = age_robot > state_timeout
            last_state_seq = state.seq
            # -- mocap (taken in on every tick, also while holding for the robot)
            new = mocap.poll() if mocap is not None else []
            for s in new:
                ref.add(s)
                samples.append(s)
            # (latency counts frames that came after the loop started: not those queued during a start-up ramp)
            pending.extend(s for s in new if s.recv_time >= t0)
            if look is not None:
                look.take(new, getattr(mocap, "poll_support", list)(), t_start)
            if mocap is not None and not worker_dead_logged and k % 100 == 0 and not mocap.alive():
                worker_dead_logged = True
                log.error("live: the mocap worker process died; holding the posture")
            if interrupt is not None and interrupt.is_set() and not interrupted:
                stopping = interrupted = True
                ramp_tick = k if ramp_tick is None else ramp_tick
                log.info("live: interrupt: ramping to hold over %.2f s", cfg.stop_seconds)
            elif end_ramp_from is not None and k >= end_ramp_from and not stopping:
                stopping = True
                ramp_tick = k
                log.info("live: the run's end: ramping to the start posture over %.2f s", cfg.stop_seconds)
            mocap_age = ref.age(t_start)
            if stale:
                # -- hold for the robot: nothing is computed from a stale state; the last position targets
                # again, with zero velocity targets (see the module docstring)
                if stale_since is None:
                    stale_since = t_start - t0
                    stale_events += 1
                stale_ticks += 1
                thd_K = zero_rate
                loop.repeat(state, t_start - t0)
                link.send_command(theta_cmd, zero_rate)
                t_end = clock()
            else:
                if stale_since is not None:  # fresh state again after a hold: resume from the held posture
                    stall = gap if gap is not None else age_robot
                    if len(stalls) < 100:  # the first 100 in metrics.json
                        stalls.append({"t_s": stale_since, "gap_ms": stall * 1e3})
                    log.warning(
                        "live: no robot state for %.1f ms (> %g periods): held the last command; resumed",
                        stall * 1e3,
                        cfg.state_timeout_periods,
                    )
                    stale_since = None
                    if blend.u < 1.0:  # ease from the reference held to the live one, which moved on
                        theta_hold, h_hold, blend.u = th_K.copy(), h_current, 1.0
                        resume_seconds = min(cfg.blend_seconds, 4.0 * max(stall, dt))
                if look is None:
                    stale_mocap = mocap_age > cfg.mocap_timeout
                else:  # (the frames in hand play on after the stream stops, until they run out)
                    stale_mocap = not look.playing or look.starved_seconds > cfg.mocap_timeout
                hold = stopping or stale_mocap
                if hold and blend.u == 0.0:  # leaving full tracking: hold the posture commanded now
                    ending = stopping and not interrupted
                    theta_hold = theta_rest if ending else loop.q_cmd[7:].copy()
                    h_hold = h_rest if ending else h_current
                    if was_live and not stopping:
                        hold_entries += 1
                        log.warning("live: mocap is %.0f ms old: holding the posture", mocap_age * 1e3)
                if hold or blend.u == 0.0:
                    resume_seconds = None
                ramp = cfg.stop_seconds if stopping else resume_seconds or cfg.blend_seconds
                w, w_dot = blend.step(hold, dt, ramp)
                if w == 0.0:
                    was_live = True
                index = None
                live = look.playing if look is not None else ref.latest is not None
                if live:
                    if look is not None:  # the stream played `lookahead` behind, on its support plan
                        th_live, thd_live, h_live = look.reference(t_start - t0)
                        index = look.index
                    else:
                        th_live, thd_live, h_live = ref.at(t_start)
                    d = theta_hold - th_live
                    th_K = th_live + w * d
                    thd_K = (1.0 - w) * thd_live + w_dot * d
                    h = h_live + w * (h_hold - h_live)
                else:
                    th_K, thd_K, h = theta_hold, np.zeros(robot.nj), h_hold
                h_current = h
                # -- the closed loop's tick on the commanded configuration (ZMP from the sole forces at the
                # sensor points of its kinematics: a robot reports no sensor positions)
                t_run = t_start - t0
                t_motion = t_run if look is None else look.t_motion
                sample = MotionSample(th_K, thd_K, h, index=index, t_run=t_run, t_motion=t_motion)
                cmd = loop.tick(state, sample)
                theta_cmd, theta_dot_cmd = cmd.theta, cmd.theta_dot
                link.send_command(theta_cmd, theta_dot_cmd)
                t_end = clock()
                loop.log_tick()
                if look is None:
                    for s in pending:
                        latency.append(t_end - s.recv_time)
                    pending.clear()
                else:  # a frame's latency ends with the first command that plays it
                    played = look.played_until()
                    n_played = 0
                    for s in pending:
                        if s.t > played:
                            break
                        latency.append(t_end - s.recv_time)
                        n_played += 1
                    del pending[:n_played]
                    look.advance(cmd.hold, loop.stepper)
            last_cmd_time = t_end
            # -- logs (the run log is the closed loop's)
            tim.deadline.append(deadline - t0)
            tim.start.append(t_start - t0)
            tim.end.append(t_end - t0)
            tim.state_age.append(age)
            tim.mocap_age.append(mocap_age)
            tim.hold.append(w)
            tim.new_samples.append(len(new))
            tim.stale.append(float(stale))
            tim.robot_age.append(age_robot)
            k += 1
            quiet.tick()
            # -- fall
            tilt = state.tilt_deg()
            if loop.total_force < loop.min_force:  # (the sole sensors', or the torque estimate's, load)
                unloaded_since = t_start if unloaded_since is None else unloaded_since
            else:
                unloaded_since = None
            fell = tilt > cfg.fall_tilt_deg
            if z0 is not None and state.p_world_base is not None:
                fell = fell or float(state.p_world_base[2]) < cfg.fall_height_fraction * z0
            elif unloaded_since is not None and t_start - unloaded_since > cfg.unloaded_fall_seconds:
                fell = True
            if fell and fall_time is None:
                fall_time = t_start - t0
                log.warning("live: the robot fell at t = %.2f s", fall_time)
                if cfg.stop_on_fall:
                    reason, message = "fell", f"the robot fell at t = {fall_time:.2f} s; stopped commanding"
                    break
            # -- the end of a stop ramp: hold 0.1 s more, then exit
            if interrupted and w >= 1.0:
                stop_tick = k if stop_tick is None else stop_tick
                if k - stop_tick >= int(0.1 * cfg.rate):
                    reason, message = "interrupted", "interrupted: ramped to hold and stopped"
                    break
    except KeyboardInterrupt:
        reason, message = "aborted", "interrupted (KeyboardInterrupt)"
    except WbcError as exc:
        reason, message, error = "error", f"{type(exc).__name__}: {exc}", exc
    except Exception as exc:  # noqa: BLE001 - logs are written, the caller re-raises
        reason, message, error = "error", f"unexpected {type(exc).__name__}: {exc}", exc
    finally:
        quiet.__exit__()
    wall = clock() - wall0
    if reason == "completed":
        message = f"completed {k} ticks ({k * dt:.2f} s)"
    if fault:
        fault["last_command_t"] = last_cmd_time - t0 if math.isfinite(last_cmd_time) else None
        fault["last_state_seq"] = last_state_seq
        fault["ticks_run"] = k

    try:  # the state the last command produced completes its record
        final: RobotState | None = link.read_state()
    except WbcError:
        final = None
    runlog = loop.finish(final)
    timing = {key: np.asarray(val, dtype=float) for key, val in asdict(tim).items()}
    t_ticks = np.asarray(runlog.t)
    in_run = [s for s in samples if s.recv_time - t0 >= 0.0]
    if look is not None:
        runlog.steps_planned = look.steps_planned()
    motion = LiveMotion(
        t=t_ticks,
        theta=np.asarray(runlog.theta_K).reshape(-1, robot.nj),
        theta_dot=np.asarray(runlog.theta_dot_K).reshape(-1, robot.nj),
        phase=look.phases(np.asarray(runlog.t_motion))
        if look is not None
        else np.zeros(len(t_ticks), dtype=np.int8),
        t_mocap=np.array([s.recv_time - t0 for s in in_run]),
        theta_mocap=np.asarray([s.theta for s in in_run]).reshape(-1, robot.nj),
        t_played=np.asarray(runlog.t_motion, dtype=float) if look is not None else None,
    )
    if k:
        metrics = compute_metrics(robot, motion, runlog, fall_time, wall, k * dt, controller)
    else:  # stopped before the first command
        metrics = {key: None for key in METRIC_KEYS}
        metrics.update({"fell": fall_time is not None, "simulated_seconds": 0.0, "motion_seconds": 0.0})
    metrics.update(
        live_metrics(timing, latency, dt, ticker.skipped, samples),
    )
    metrics.update(
        {
            "controller": cfg.controller,
            "robot": robot.config.name,
            "rate_hz": cfg.rate,
            "ticks": k,
            "stop_reason": reason,
            "exit_code": EXIT_CODES.get(reason, 2),
            "message": message,
            "fault": fault or None,
            "commands_clamped": dict(limiter.clamped),
            "hold_entries": hold_entries,
            # the share of ticks held (mocap late or lost) before the stop ramp, which holds by design
            "hold_fraction": float(np.mean(timing["hold"][: ramp_tick or k] >= 1.0)) if k else None,
            "mocap_samples": len(samples),
            "mocap_worker_died": worker_dead_logged,
            "mocap": mocap.stats() if mocap is not None else None,
            "robot_link": link.stats,
            "robot_stale_events": stale_events,
            "robot_stale_ticks": stale_ticks,
            "robot_state_gap_ms_max": gap_max * 1e3,
            "robot_stalls": stalls,
            # from the end of `start_up` to the first tick: the commands' pause between them [ms]
            "start_up_gap_ms": (t0 + timing["start"][0] - t_started) * 1e3
            if t_started is not None and k
            else None,
            **(look.metrics() if look is not None else {"lookahead_s": 0.0}),
        }
    )
    return LiveResult(metrics, runlog, timing, motion, reason, EXIT_CODES.get(reason, 2), message, error)


def live_metrics(
    timing: dict[str, np.ndarray], latency: list[float], dt: float, skipped: int, samples: list[MocapSample]
) -> dict[str, Any]:
    """The loop's timing figures.

    period_jitter_us_p99: p99 of |t_start[k] − t_start[k−1] − dt| [µs]. deadline_miss_fraction: ticks whose
    command went out after the next deadline, plus skipped deadlines, over all deadlines. latency_ms_*: from
    a mocap frame's arrival in the source to the first command computed (not a robot-state hold's repeat)
    after its sample reached the loop.
    """
    start, end, deadline = timing["start"], timing["end"], timing["deadline"]
    n = start.size
    periods = np.diff(start)
    jitter = np.abs(periods - dt) * 1e6
    misses = int(np.sum(end > deadline + dt)) if n else 0
    lateness = (start - deadline) * 1e6
    loop_us = (end - start) * 1e6
    retarget = [s.done_time - s.recv_time for s in samples]
    return {
        "period_jitter_us_p99": _percentile(jitter, 99),
        "period_jitter_us_max": float(jitter.max()) if jitter.size else None,
        "deadline_miss_fraction": (misses + skipped) / (n + skipped) if n + skipped else None,
        "deadline_misses": misses,
        "skipped_ticks": int(skipped),
        "start_lateness_us_p99": _percentile(lateness, 99),
        "loop_us_median": _percentile(loop_us, 50),
        "loop_us_p99": _percentile(loop_us, 99),
        "latency_ms_p50": _percentile(latency, 50, 1e3),
        "latency_ms_p99": _percentile(latency, 99, 1e3),
        "latency_ms_max": float(np.max(latency) * 1e3) if latency else None,
        "retarget_ms_p50": _percentile(retarget, 50, 1e3),
        "retarget_ms_p99": _percentile(retarget, 99, 1e3),
        "state_age_ms_p99": _percentile(timing["state_age"], 99, 1e3),
        "state_age_ms_max": float(timing["state_age"].max() * 1e3) if n else None,
    }


def save_live(out: Path, robot: RobotModel, result: LiveResult, cfg: LiveConfig) -> None:
    """The `wbc imitate` outputs (metrics.json with the live figures, trajectories.npz, reference.npz,
    plots) plus timing.npz (per tick [s from the first deadline]: deadline, start, end, state_age,
    mocap_age, hold weight, new_samples)."""
    out = Path(out)
    icfg = cfg.imitation_config()
    if result.runlog.t:
        save_run(out, robot, result.metrics, result.runlog, icfg, result.motion)
    else:  # nothing to plot: the metrics (why it stopped) only
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(dumps({**result.metrics, "config": config_dict(icfg)}, indent=2))
    arrays: dict[str, Any] = {**result.timing, "rate": np.array(cfg.rate)}
    np.savez(out / "timing.npz", **arrays)


if __name__ == "__main__":  # the mocap worker process (spawned by MocapInput)
    mocap_worker(int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4]), json.loads(sys.argv[5]))
