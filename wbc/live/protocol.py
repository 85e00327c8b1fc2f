"""The binary UDP protocol between a controller (`UdpRobot`) and a robot process (`wbc sim-robot`).

One UDP datagram = one message. All fields little-endian; floats are IEEE-754 float64.

Header, 28 bytes (``struct`` format ``<4sBBHIIdHH``)::

    offset size type    field
     0      4   bytes   magic        b"WBCR"
     4      1   uint8   version      1 (`VERSION`)
     5      1   uint8   type         1 HELLO, 2 STATE, 3 COMMAND, 4 BYE (`MessageType`)
     6      2   uint16  nj           number of joints the payload is sized for
     8      4   uint32  seq          sender's sequence number, +1 per message of this type (wraps at 2**32)
    12      4   uint32  ack          STATE: seq of the last COMMAND applied; COMMAND: seq of the STATE it
                                     was computed from; otherwise 0
    16      8   float64 t_send       sender's clock when sent [s] (monotonic; not comparable across hosts)
    24      2   uint16  flags        STATE bit 0: `p_world_base` is valid (simulated ground truth)
    26      2   uint16  payload_len  payload size [bytes]; must equal the size the type and nj give

Payload (float64 arrays, robot joint order), then a trailer::

    HELLO    (none)                          controller -> robot: "send STATE to my address from now on"
    STATE    t_robot (1)                     robot clock at the sample [s]
             theta (nj)                      joint positions [rad]
             theta_dot (nj)                  joint velocities [rad/s]
             quat_wxyz (4)                   base orientation, world from base (as an IMU gives it)
             gyro (3)                        base angular velocity in the base frame [rad/s]
             forces (8)                      sole pressure sensors [N]: left 0..3, right 0..3
             p_world_base (3)                base position [m], only if flags bit 0 (NaN otherwise);
                                             a simulator's truth, used for logging and fall detection only
    COMMAND  theta_target (nj)               servo position targets [rad]
             theta_dot_target (nj)           joint velocity targets [rad/s] (feed-forward)
    BYE      (none)                          controller -> robot: stop sending STATE to me

    trailer  uint32 crc32                    zlib.crc32 of every byte before it

Sizes for nj joints: HELLO and BYE 32 bytes, STATE 32 + 8 (2 nj + 19), COMMAND 32 + 16 nj
(G1, nj = 29: STATE 648 bytes, COMMAND 496 bytes).

A receiver drops a datagram, and counts it under one reason of `DROP_REASONS`, when it is shorter than
a header and trailer ("short"), has another magic ("foreign"), another version ("bad_version"), an
unknown type ("bad_type"), a type the receiver does not take ("unexpected_type"), a length that is not
the one its type and nj give ("bad_size"), another joint count than the receiver's robot ("bad_nj"), a
wrong checksum ("bad_crc"), a non-finite number in the payload ("non_finite"), a seq not newer than the
last accepted one ("stale"), or (after the peer is known) another sender address ("foreign_sender").
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"WBCR"
VERSION = 1
HEADER = struct.Struct("<4sBBHIIdHH")
TRAILER = struct.Struct("<I")
FLAG_BASE_POSITION = 1
SEQ_MOD = 1 << 32

DROP_REASONS: tuple[str, ...] = (
    "short",
    "foreign",
    "bad_version",
    "bad_type",
    "unexpected_type",
    "bad_size",
    "bad_nj",
    "bad_crc",
    "non_finite",
    "stale",
    "foreign_sender",
)


class MessageType(enum.IntEnum):
    HELLO = 1
    STATE = 2
    COMMAND = 3
    BYE = 4


def payload_doubles(kind: int, nj: int) -> int:
    """Number of float64 values in the payload of a message type for nj joints."""
    if kind == MessageType.STATE:
        return 2 * nj + 19
    if kind == MessageType.COMMAND:
        return 2 * nj
    return 0


def message_size(kind: int, nj: int) -> int:
    """Datagram size [bytes] of a message type for nj joints."""
    return HEADER.size + 8 * payload_doubles(kind, nj) + TRAILER.size


class PacketError(Exception):
    """A datagram that is not a valid message; `reason` is one of `DROP_REASONS`."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass
class Message:
    """A decoded message: header fields and the payload as a float64 array (read-only view)."""

    kind: MessageType
    nj: int
    seq: int
    ack: int
    t_send: float
    flags: int
    payload: np.ndarray


def seq_newer(seq: int, last: int | None) -> bool:
    """True when uint32 `seq` comes after `last` (serial-number arithmetic; None: anything is newer)."""
    if last is None:
        return True
    d = (seq - last) % SEQ_MOD
    return 0 < d < SEQ_MOD // 2


def seq_lost(seq: int, last: int | None) -> int:
    """Messages skipped between `last` and a newer `seq` (0 when consecutive)."""
    if last is None:
        return 0
    return max(0, (seq - last) % SEQ_MOD - 1)


def encode(
    kind: MessageType,
    nj: int,
    seq: int,
    t_send: float,
    payload: np.ndarray | None = None,
    ack: int = 0,
    flags: int = 0,
) -> bytes:
    """One datagram; `payload` (payload_doubles(kind, nj),) float64 or None for HELLO/BYE."""
    n = payload_doubles(kind, nj)
    body = b"" if n == 0 else np.ascontiguousarray(payload, dtype="<f8").tobytes()
    if len(body) != 8 * n:
        raise ValueError(f"{kind.name} payload for nj={nj} must have {n} values, got {len(body) // 8}")
    head = HEADER.pack(MAGIC, VERSION, int(kind), nj, seq % SEQ_MOD, ack % SEQ_MOD, t_send, flags, len(body))
    data = head + body
    return data + TRAILER.pack(zlib.crc32(data))


def decode(data: bytes | memoryview, nj: int, accept: tuple[MessageType, ...]) -> Message:
    """Validate and decode one datagram for a robot with nj joints; raises PacketError(reason). The message's
    payload is its own (not a view of `data`)."""
    n = len(data)
    if n < HEADER.size + TRAILER.size:
        raise PacketError("short")
    magic, version, kind, nj_msg, seq, ack, t_send, flags, plen = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise PacketError("foreign")
    if version != VERSION:
        raise PacketError("bad_version")
    try:
        mtype = MessageType(kind)
    except ValueError:
        raise PacketError("bad_type") from None
    if mtype not in accept:
        raise PacketError("unexpected_type")
    if n != message_size(mtype, nj_msg) or plen != 8 * payload_doubles(mtype, nj_msg):
        raise PacketError("bad_size")
    if nj_msg != nj:
        raise PacketError("bad_nj")
    (crc,) = TRAILER.unpack_from(data, n - TRAILER.size)
    if zlib.crc32(memoryview(data)[: n - TRAILER.size]) != crc:
        raise PacketError("bad_crc")
    # a copy: receivers read every datagram into one reused buffer, and a view would take the bytes of the next
    # (a sim-robot command followed by garbage in the same period applied the garbage's bytes as targets)
    payload = np.frombuffer(data, dtype="<f8", count=plen // 8, offset=HEADER.size).copy()
    if mtype == MessageType.STATE:
        core = payload[:-3] if not flags & FLAG_BASE_POSITION else payload
        if not np.isfinite(core).all():
            raise PacketError("non_finite")
    elif not np.isfinite(payload).all():
        raise PacketError("non_finite")
    if not np.isfinite(t_send):
        raise PacketError("non_finite")
    return Message(mtype, nj_msg, seq, ack, t_send, flags, payload)


class StateLayout:
    """Slices of a STATE payload for nj joints (see the module docstring)."""

    def __init__(self, nj: int) -> None:
        self.nj = nj
        self.t_robot = 0
        self.theta = slice(1, 1 + nj)
        self.theta_dot = slice(1 + nj, 1 + 2 * nj)
        o = 1 + 2 * nj
        self.quat = slice(o, o + 4)
        self.gyro = slice(o + 4, o + 7)
        self.forces = slice(o + 7, o + 15)
        self.base = slice(o + 15, o + 18)
        self.size = o + 18
