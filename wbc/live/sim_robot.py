"""`wbc sim-robot`: a MuJoCo robot in its own process, stepping in real time and answering over UDP.

It stands in for real hardware behind the protocol of `wbc.live.protocol`: it binds 127.0.0.1:PORT,
takes the address of the last HELLO as its client, and every period (1/rate s, a whole number of physics
steps) it applies the newest COMMAND from that client (servo position targets; the velocity targets are
ignored by MuJoCo's position servos), advances the physics by one period (and by the periods it missed, if
the process was held up, so that simulated time keeps up with real time) and sends a STATE to the client.
Without commands it holds the last targets (at start: the nominal standing pose). Malformed and foreign
datagrams are dropped and counted. `summary()` reports the physics truth (lowest base height, largest
tilt, fell) and the timing (late and skipped periods, the longest time between two period starts: how long
this process was stalled at most).
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections.abc import Callable

import numpy as np

from wbc.config import SIDES
from wbc.errors import ConfigError, StreamError
from wbc.live.interface import Ticker
from wbc.live.protocol import (
    DROP_REASONS,
    FLAG_BASE_POSITION,
    MessageType,
    PacketError,
    StateLayout,
    decode,
    encode,
    message_size,
    seq_newer,
)
from wbc.model import RobotModel
from wbc.realtime import QuietGc
from wbc.sim import Plant

log = logging.getLogger(__name__)


class SimRobotServer:
    """A simulated robot behind UDP.

    Args:
        robot: the robot model.
        port: UDP port to bind on `host` (0: an ephemeral one; read `port`).
        host: bind address (default 127.0.0.1).
        rate: state rate and command rate [Hz].
        timestep: physics step [s] (default min(0.002, 1/rate)); 1/rate must be a whole number of steps.
        fall_height_fraction, fall_tilt_deg: the fall criterion of `summary()` (as in `wbc imitate`).
        clock: time source (default time.monotonic).
    """

    def __init__(
        self,
        robot: RobotModel,
        port: int = 0,
        host: str = "127.0.0.1",
        rate: float = 500.0,
        timestep: float | None = None,
        *,
        fall_height_fraction: float = 0.6,
        fall_tilt_deg: float = 45.0,
        spin: float = 200e-6,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._setup(robot, rate, timestep, fall_height_fraction, fall_tilt_deg, spin, clock)
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise StreamError(f"sim-robot: cannot create a UDP socket: {exc}") from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
            sock.bind((host, int(port)))
        except (OSError, OverflowError) as exc:
            sock.close()
            raise StreamError(f"sim-robot: cannot bind UDP {host}:{port}: {exc}") from exc
        sock.setblocking(False)
        self._sock = sock
        self.host, self.port = sock.getsockname()[:2]
        self.layout = StateLayout(self.nj)
        self._buf = bytearray(max(message_size(MessageType.COMMAND, self.nj) + 1, 2048))
        self._view = memoryview(self._buf)
        self._accept = (MessageType.HELLO, MessageType.COMMAND, MessageType.BYE)
        self.client: tuple[str, int] | None = None
        self._last_cmd_seq: int | None = None
        self._seq = 0
        self._payload = np.full(self.layout.size, np.nan)
        self.stats.update({"received": 0, "commands": 0, "hellos": 0, "byes": 0, "states_sent": 0})
        self.stats.update({r: 0 for r in DROP_REASONS})
        self._last_ack = 0

    def _setup(
        self,
        robot: RobotModel,
        rate: float,
        timestep: float | None,
        fall_height_fraction: float,
        fall_tilt_deg: float,
        spin: float,
        clock: Callable[[], float],
        motor_law: bool = False,
    ) -> None:
        """The physics, the schedule and the truth of any transport."""
        if not (math.isfinite(rate) and 1.0 <= rate <= 10000.0):
            raise ConfigError(f"sim-robot: rate must be in 1..10000 Hz, got {rate}")
        dt = 1.0 / rate
        timestep = min(0.002, dt) if timestep is None else float(timestep)
        n = round(dt / timestep)
        if n < 1 or abs(n * timestep - dt) > 1e-9:
            raise ConfigError(
                f"sim-robot: the period 1/{rate:g} s must be a whole number of physics steps of {timestep} s"
            )
        self.robot = robot
        self.rate = float(rate)
        self.dt = dt
        self.n_sub = n
        self.spin = spin
        self.clock = clock
        self.plant = Plant(robot, timestep=timestep, motor_law=motor_law)
        self.nj = robot.nj
        self.fall_height_fraction = fall_height_fraction
        self.fall_tilt_deg = fall_tilt_deg
        self.stats: dict[str, int] = {"send_errors": 0, "periods": 0, "late_periods": 0, "skipped_periods": 0}
        self.z0 = self.plant.base_height()
        self.min_height = self.z0
        self.max_tilt = 0.0
        self.fall_time: float | None = None
        self.max_period_gap = 0.0  # longest time between two period starts [s]

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"

    def _receive(self) -> None:
        newest: np.ndarray | None = None
        while True:
            try:
                n, raw_addr = self._sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue
            self.stats["received"] += 1
            addr: tuple[str, int] = (str(raw_addr[0]), int(raw_addr[1]))
            try:
                msg = decode(self._view[:n], self.nj, self._accept)
            except PacketError as e:
                self.stats[e.reason] += 1
                continue
            if msg.kind == MessageType.HELLO:
                self.stats["hellos"] += 1
                if addr != self.client:
                    log.info("sim-robot: client %s:%d", addr[0], addr[1])
                    self.client = addr
                    self._last_cmd_seq = None
                continue
            if addr != self.client:
                self.stats["foreign_sender"] += 1
                continue
            if msg.kind == MessageType.BYE:
                self.stats["byes"] += 1
                log.info("sim-robot: client %s:%d left; holding the last targets", addr[0], addr[1])
                self.client = None
                continue
            if not seq_newer(msg.seq, self._last_cmd_seq):
                self.stats["stale"] += 1
                continue
            self._last_cmd_seq = msg.seq
            self._last_ack = msg.seq
            newest = msg.payload[: self.nj]
            self.stats["commands"] += 1
        if newest is not None:
            self.plant.set_targets(np.clip(newest, self.robot.q_lower, self.robot.q_upper))

    def _send_state(self, now: float) -> None:
        if self.client is None:
            return
        p, L, plant = self._payload, self.layout, self.plant
        v = plant.v()
        p[L.t_robot] = plant.time
        p[L.theta] = plant.q()[7:]
        p[L.theta_dot] = v[6:]
        p[L.quat] = plant.data.qpos[3:7]
        p[L.gyro] = v[3:6]
        p[L.forces] = np.concatenate([plant.data.sensordata[plant.sensor_adr[s]] for s in SIDES])
        p[L.base] = plant.data.qpos[:3]
        data = encode(
            MessageType.STATE, self.nj, self._seq, now, p, ack=self._last_ack, flags=FLAG_BASE_POSITION
        )
        try:
            self._sock.sendto(data, self.client)
            self.stats["states_sent"] += 1
        except OSError:
            self.stats["send_errors"] += 1
        self._seq += 1

    def _watch(self) -> None:
        h = self.plant.base_height()
        w, x, y, _ = self.plant.data.qpos[3:7]
        tilt = float(np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))))
        self.min_height = min(self.min_height, h)
        self.max_tilt = max(self.max_tilt, tilt)
        if self.fall_time is None and (h < self.fall_height_fraction * self.z0 or tilt > self.fall_tilt_deg):
            self.fall_time = self.plant.time
            log.warning("sim-robot: the robot fell at t = %.2f s", self.plant.time)

    def run(self, seconds: float | None = None, stop: threading.Event | None = None) -> dict:
        """Step in real time until `seconds` [s] passed or `stop` is set; returns `summary()`."""
        n_periods = None if seconds is None else int(round(seconds * self.rate))
        k = 0
        with QuietGc(every=int(self.rate), min_budget=0.5 * self.dt) as quiet:

            def idle(budget: float) -> None:
                if not quiet.idle(budget):
                    time.sleep(budget)

            ticker = Ticker(self.dt, spin=self.spin, clock=self.clock)
            skipped = 0
            prev: float | None = None
            while n_periods is None or k < n_periods:
                if stop is not None and stop.is_set():
                    break
                deadline = ticker.wait(idle)
                now = self.clock()
                if now - deadline > 0.5 * self.dt:
                    self.stats["late_periods"] += 1
                if prev is not None:
                    self.max_period_gap = max(self.max_period_gap, now - prev)
                prev = now
                self._receive()
                # physics does not pause when this process is held up: step the skipped periods too
                behind = min(ticker.skipped - skipped, 50)
                skipped = ticker.skipped
                self.plant.step(self.n_sub * (1 + behind))
                self._send_state(self.clock())
                self._watch()
                self.stats["periods"] += 1
                quiet.tick()
                k += 1
        self.stats["skipped_periods"] = ticker.skipped
        return self.summary()

    def summary(self) -> dict:
        """Truth and counters: fell, fall_time_s, min_base_height_m, max_tilt_deg, simulated_s,
        max_period_gap_ms, stats."""
        return {
            "robot": self.robot.config.name,
            "url": self.url,
            "rate_hz": self.rate,
            "fell": self.fall_time is not None,
            "fall_time_s": self.fall_time,
            "start_base_height_m": self.z0,
            "min_base_height_m": self.min_height,
            "max_tilt_deg": self.max_tilt,
            "simulated_s": self.plant.time,
            "max_period_gap_ms": self.max_period_gap * 1e3,
            "stats": dict(self.stats),
        }

    def close(self) -> None:
        self._sock.close()
