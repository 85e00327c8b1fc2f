"""Live skeleton source over UDP (localhost by default) and a real-time replayer.

Wire schema, version 1: one UDP datagram = one frame = one UTF-8 JSON object::

    {"v": 1,                       # schema version, int, must be 1
     "seq": 42,                    # frame counter, int >= 0, increasing
     "t": 1.4,                     # sender time stamp, s (float, finite)
     "names": ["pelvis", ...],     # J canonical joint names (wbc.mocap.JOINTS, all required
                                   #   ones); required until the receiver knows them, optional
                                   #   afterwards (a new list replaces the old one)
     "positions": [[x, y, z], ...],# J x 3 numbers, metres, Skeleton world frame (Z up, X forward)
     "confidence": [1.0, ...]}     # optional, J numbers in [0, 1]

Datagrams larger than ``max_packet_bytes`` are dropped, as are undecodable, non-JSON, foreign
(JSON without ``"v"``), wrong-version, malformed, non-finite (NaN/Infinity/1e999, or an integer
too large for a float), wrong joint-count, unknown-name and stale (``seq`` not newer than the last
good frame, unless it is lower by more than ``reset_gap``: a restarted sender) packets.  Every datagram is counted once:
``stats["received"] == stats["good"] + sum of the drop reasons`` (`DROP_REASONS`).
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from itertools import chain
from typing import Any, cast

import numpy as np

from wbc.errors import StreamError
from wbc.mocap.skeleton import JOINTS, REQUIRED_JOINTS, Skeleton

SCHEMA_VERSION = 1
DROP_REASONS: tuple[str, ...] = (
    "oversized",
    "not_utf8",
    "bad_json",
    "foreign",
    "bad_version",
    "bad_schema",
    "bad_names",
    "no_names",
    "bad_joint_count",
    "non_finite",
    "stale",
)
_JOINT_SET = frozenset(JOINTS)


class _Drop(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _reject_constant(name: str) -> float:
    raise _Drop("non_finite")


@dataclass
class StreamFrame:
    """One good frame: sequence number, sender time (s), local receive time (s, source clock: when the
    datagram was read from the socket, before it was decoded), joint names (J,), positions (J, 3)
    metres, confidence (J,)."""

    seq: int
    t: float
    recv_time: float
    names: tuple[str, ...]
    positions: np.ndarray
    confidence: np.ndarray

    def to_skeleton(self, source: str = "udp") -> Skeleton:
        """A one-frame Skeleton of this frame."""
        return Skeleton(
            self.names,
            self.positions[None],
            np.array([self.t]),
            source=source,
            confidence=self.confidence[None],
        )


class UdpSkeletonSource:
    """Non-blocking UDP receiver of skeleton frames (schema in the module docstring).

    Args:
        port: UDP port; 0 picks a free one (read `port` afterwards).
        host: address to bind, 127.0.0.1 by default (use "0.0.0.0" deliberately for remote senders).
        max_packet_bytes: larger datagrams are dropped ("oversized").
        max_joints: frames with more joints are dropped ("bad_joint_count").
        reset_gap: a seq lower than the last good one by more than this is a sender restart.
        rcvbuf: requested socket receive buffer, bytes.
        clock: time source for receive times and ages (default time.monotonic).
    """

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        max_packet_bytes: int = 16384,
        *,
        max_joints: int = 64,
        reset_gap: int = 1000,
        rcvbuf: int = 1 << 20,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 64 <= int(max_packet_bytes) <= 65507:
            raise StreamError(f"max_packet_bytes must be in 64..65507, got {max_packet_bytes}")
        self.max_packet_bytes = int(max_packet_bytes)
        self.max_joints = int(max_joints)
        self.reset_gap = int(reset_gap)
        self.clock = clock
        self._buf = bytearray(self.max_packet_bytes + 1)
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise StreamError(f"cannot create a UDP socket: {exc}") from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
            sock.bind((host, int(port)))
        except (OSError, OverflowError, TypeError) as exc:
            sock.close()
            raise StreamError(f"cannot bind UDP {host}:{port}: {exc}") from exc
        sock.setblocking(False)
        self._sock = sock
        self.host, self.port = sock.getsockname()[:2]
        self._names: tuple[str, ...] | None = None
        self._last_seq: int | None = None
        self.latest: StreamFrame | None = None
        self._stats: dict[str, int] = {"received": 0, "good": 0, "seq_gaps": 0, "seq_resets": 0}
        self._stats.update({r: 0 for r in DROP_REASONS})

    # ------------------------------------------------------------------ public
    @property
    def stats(self) -> dict[str, int]:
        """Counters: received, good, one per drop reason, plus seq_gaps / seq_resets (informational)."""
        return dict(self._stats)

    @property
    def dropped(self) -> int:
        """Total dropped datagrams."""
        return sum(self._stats[r] for r in DROP_REASONS)

    def poll(self, max_packets: int = 100_000) -> StreamFrame | None:
        """Drain pending datagrams (up to max_packets); the newest good frame among them, or None."""
        frames = self.poll_frames(max_packets)
        return frames[-1] if frames else None

    def poll_frames(self, max_packets: int = 100_000) -> list[StreamFrame]:
        """Drain pending datagrams (up to max_packets); every good frame among them, oldest first."""
        frames: list[StreamFrame] = []
        stats = self._stats
        for _ in range(max_packets):
            try:
                n = self._sock.recv_into(self._buf)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionResetError:  # ICMP port unreachable from an earlier send (Windows)
                continue
            except OSError as exc:
                raise StreamError(f"UDP {self.host}:{self.port}: receive failed: {exc}") from exc
            recv_time = self.clock()
            stats["received"] += 1
            try:
                frame = self._parse(n, recv_time)
            except _Drop as d:
                stats[d.reason] += 1
                continue
            stats["good"] += 1
            frames.append(frame)
            self.latest = frame
        return frames

    def age_of_last_frame(self, now: float | None = None) -> float:
        """Seconds since the last good frame arrived (source clock), inf if none yet."""
        if self.latest is None:
            return math.inf
        return (self.clock() if now is None else now) - self.latest.recv_time

    def fileno(self) -> int:
        """The socket's file descriptor, for `select` / `selectors` (-1 once closed)."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpSkeletonSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ validation
    def _parse(self, n: int, recv_time: float) -> StreamFrame:
        if n > self.max_packet_bytes:
            raise _Drop("oversized")
        try:
            text = self._buf[:n].decode("utf-8")
        except UnicodeDecodeError:
            raise _Drop("not_utf8") from None
        try:
            msg = json.loads(text, parse_constant=_reject_constant)
        except _Drop:
            raise
        except (ValueError, RecursionError):
            raise _Drop("bad_json") from None
        if not isinstance(msg, dict) or "v" not in msg:
            raise _Drop("foreign")
        if msg["v"] != SCHEMA_VERSION or isinstance(msg["v"], bool):
            raise _Drop("bad_version")
        seq, t, pos = msg.get("seq"), msg.get("t"), msg.get("positions")
        if not (isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0):
            raise _Drop("bad_schema")
        if not isinstance(t, int | float) or isinstance(t, bool) or not isinstance(pos, list):
            raise _Drop("bad_schema")
        if not _finite(t):
            raise _Drop("non_finite")
        names = self._names
        if "names" in msg:
            raw = msg["names"]
            if not isinstance(raw, list) or not all(isinstance(s, str) for s in raw):
                raise _Drop("bad_schema")
            cand = tuple(raw)
            if (
                not 0 < len(cand) <= self.max_joints
                or len(set(cand)) != len(cand)
                or not _JOINT_SET.issuperset(cand)
                or not set(cand).issuperset(REQUIRED_JOINTS)
            ):
                raise _Drop("bad_names")
            names = cand
        if names is None:
            raise _Drop("no_names")
        if len(pos) != len(names) or len(pos) > self.max_joints:
            raise _Drop("bad_joint_count")
        # every position a list of 3 numbers (json gives exact types: int, float, bool, str, ...)
        if set(map(type, pos)) != _LIST or set(map(len, pos)) != _THREE:
            raise _Drop("bad_schema")
        if not _NUMBER_TYPES.issuperset(map(type, chain.from_iterable(pos))):
            raise _Drop("bad_schema")
        arr = _finite_array(pos)
        conf_raw = msg.get("confidence")
        if conf_raw is None:
            conf = np.ones(len(names))
        else:
            if not (
                isinstance(conf_raw, list)
                and len(conf_raw) == len(names)
                and _NUMBER_TYPES.issuperset(map(type, conf_raw))
            ):
                raise _Drop("bad_schema")
            conf = _finite_array(conf_raw)
            if min(conf_raw) < 0 or max(conf_raw) > 1:
                raise _Drop("bad_schema")
        if self._last_seq is not None and seq <= self._last_seq:
            if self._last_seq - seq <= self.reset_gap:
                raise _Drop("stale")
            self._stats["seq_resets"] += 1
        elif self._last_seq is not None and seq > self._last_seq + 1:
            self._stats["seq_gaps"] += 1
        self._last_seq = seq
        self._names = names
        return StreamFrame(seq, float(t), recv_time, names, arr, conf)


_LIST = {list}
_THREE = {3}
_NUMBER_TYPES = frozenset({int, float})


def _finite(x: int | float) -> bool:
    """A finite number that fits a float (a JSON integer may not: 10**400)."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def _finite_array(values: list[Any]) -> np.ndarray:
    """float64 array of JSON numbers; drops ("non_finite") on inf (1e999) or integers beyond float range."""
    try:
        arr = np.array(values, dtype=np.float64)
    except OverflowError:
        raise _Drop("non_finite") from None
    if not np.isfinite(arr).all():
        raise _Drop("non_finite")
    return arr


def encode_frame(
    seq: int,
    t: float,
    positions: np.ndarray,
    names: tuple[str, ...] | None = None,
    confidence: np.ndarray | None = None,
) -> bytes:
    """One schema-v1 datagram for positions (J, 3) m; include `names` at least in the first frame."""
    msg: dict[str, Any] = {"v": SCHEMA_VERSION, "seq": int(seq), "t": float(t)}
    if names is not None:
        msg["names"] = list(names)
    msg["positions"] = np.round(np.asarray(positions, dtype=np.float64), 6).tolist()
    if confidence is not None:
        msg["confidence"] = np.round(np.asarray(confidence, dtype=np.float64), 4).tolist()
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8")


def replay(
    skeleton: Skeleton,
    port: int,
    host: str = "127.0.0.1",
    rate_scale: float = 1.0,
    loop: bool = False,
    stop_event: threading.Event | None = None,
    *,
    names_every: int = 30,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Send a Skeleton over UDP at its real rate (x `rate_scale`); returns the number of datagrams.

    Frame k is sent at the absolute deadline ``start + (times[k] - times[0]) / rate_scale`` (no drift
    accumulates; a late sender catches up).  With `loop`, the clip repeats with a period of its
    duration plus one median frame step, ``seq`` and ``t`` keep increasing.  Names go in the first
    datagram and every `names_every`-th.  `stop_event` (threading.Event) ends the replay early.
    """
    if not (math.isfinite(rate_scale) and rate_scale > 0):
        raise StreamError(f"replay: rate_scale must be a positive number, got {rate_scale}")
    times = skeleton.times - skeleton.times[0]
    step = float(np.median(np.diff(times))) if times.size > 1 else 0.0
    period = float(times[-1]) + step
    names = skeleton.joint_names
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    except OSError as exc:
        raise StreamError(f"replay: cannot create a UDP socket: {exc}") from exc
    sent = 0
    start = clock()
    lap = 0
    try:
        while True:
            for k in range(times.size):
                t_clip = lap * period + float(times[k])
                deadline = start + t_clip / rate_scale
                while True:
                    wait = deadline - clock()
                    if stop_event is not None and stop_event.is_set():
                        return sent
                    if wait <= 0:
                        break
                    if stop_event is not None:
                        stop_event.wait(min(wait, 0.05))
                    else:
                        time.sleep(min(wait, 0.05))
                data = encode_frame(
                    sent,
                    float(skeleton.times[0]) + t_clip,
                    skeleton.joint_positions[k],
                    names if sent % max(1, names_every) == 0 else None,
                    cast(np.ndarray, skeleton.confidence)[k],
                )
                try:
                    sock.sendto(data, (host, int(port)))
                except OSError as exc:
                    raise StreamError(f"replay: send to {host}:{port} failed: {exc}") from exc
                sent += 1
            if not loop or period <= 0:
                return sent
            lap += 1
    finally:
        sock.close()
