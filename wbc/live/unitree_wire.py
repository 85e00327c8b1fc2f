"""The Unitree G1 low-level messages (`unitree_hg`) as bytes: their C layout, their CDR wire form and the CRC.

Two layouts of the same fields matter:

* the **C layout** (little-endian, C alignment): what the CRC is computed over. `LOW_CMD` and `LOW_STATE` are
  numpy structured dtypes with exactly this layout (1004 and 2092 bytes; the last word is ``crc``).
* the **CDR wire form** that DDS carries: a 4-byte encapsulation header, then every primitive aligned to its
  own size (structs are not padded to their largest member, so the first motor's ``mode`` follows
  ``mode_machine`` directly). `Layout` maps one to the other by a precomputed byte index.

The CRC is CRC-32/MPEG-2 (polynomial 0x04C11DB7, initial 0xFFFFFFFF, no final XOR) over the C layout's
little-endian 32-bit words but the last, each word fed most significant bit first. `crc32_words` computes
it with zlib's reflected CRC-32 on bit-reversed bytes (a CRC over bit-reversed input is the bit-reversed
CRC), so that a 2-kB state costs microseconds, not a Python loop over its bits.
"""

from __future__ import annotations

import zlib

import numpy as np

#: Motor slots of the 29-DoF G1's messages (29 used, 6 unused).
NUM_MOTORS = 35

MOTOR_CMD = np.dtype(
    [
        ("mode", "u1"),
        ("q", "<f4"),
        ("dq", "<f4"),
        ("tau", "<f4"),
        ("kp", "<f4"),
        ("kd", "<f4"),
        ("reserve", "<u4"),
    ],
    align=True,
)
LOW_CMD = np.dtype(
    [
        ("mode_pr", "u1"),
        ("mode_machine", "u1"),
        ("motor_cmd", MOTOR_CMD, (NUM_MOTORS,)),
        ("reserve", "<u4", (4,)),
        ("crc", "<u4"),
    ],
    align=True,
)
IMU_STATE = np.dtype(
    [
        ("quaternion", "<f4", (4,)),
        ("gyroscope", "<f4", (3,)),
        ("accelerometer", "<f4", (3,)),
        ("rpy", "<f4", (3,)),
        ("temperature", "<i2"),
    ],
    align=True,
)
MOTOR_STATE = np.dtype(
    [
        ("mode", "u1"),
        ("q", "<f4"),
        ("dq", "<f4"),
        ("ddq", "<f4"),
        ("tau_est", "<f4"),
        ("temperature", "<i2", (2,)),
        ("vol", "<f4"),
        ("sensor", "<u4", (2,)),
        ("motorstate", "<u4"),
        ("reserve", "<u4", (4,)),
    ],
    align=True,
)
LOW_STATE = np.dtype(
    [
        ("version", "<u4", (2,)),
        ("mode_pr", "u1"),
        ("mode_machine", "u1"),
        ("tick", "<u4"),
        ("imu_state", IMU_STATE),
        ("motor_state", MOTOR_STATE, (NUM_MOTORS,)),
        ("wireless_remote", "u1", (40,)),
        ("reserve", "<u4", (4,)),
        ("crc", "<u4"),
    ],
    align=True,
)

#: CDR encapsulation identifiers (first two bytes, big-endian) this side reads: plain CDR and XCDR2,
#: little-endian. (For these types, without 8-byte members, both give the same body.)
CDR_LE = b"\x00\x01\x00\x00"
_READABLE_HEADERS = (CDR_LE[:2], b"\x00\x07")

_BITREV = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def crc32_words(words: np.ndarray) -> int:
    """CRC-32/MPEG-2 of little-endian uint32 `words`, each fed most significant bit first (the contract's CRC)."""
    be = np.ascontiguousarray(words, dtype=">u4").tobytes()
    reg = ~zlib.crc32(be.translate(_BITREV)) & 0xFFFFFFFF
    return int(f"{reg:032b}"[::-1], 2)


def message_crc(record: np.ndarray) -> int:
    """The CRC of one C-layout record (a `LOW_CMD` or `LOW_STATE` scalar array): every word but the last."""
    words = np.frombuffer(record.tobytes(), dtype="<u4")
    return crc32_words(words[:-1])


def _leaves(dtype: np.dtype, base: int, out: list[tuple[int, int]]) -> None:
    """(C offset, size) of every primitive of `dtype` at `base`, in declaration (= CDR) order."""
    if dtype.fields is None:
        if dtype.subdtype is not None:
            sub, shape = dtype.subdtype
            for k in range(int(np.prod(shape))):
                _leaves(sub, base + k * sub.itemsize, out)
        else:
            out.append((base, dtype.itemsize))
        return
    for name in dtype.names or ():
        sub, offset = dtype.fields[name][:2]
        _leaves(sub, base + offset, out)


class Layout:
    """The byte map between a message's C layout (`dtype`) and its CDR body (no header)."""

    def __init__(self, dtype: np.dtype) -> None:
        leaves: list[tuple[int, int]] = []
        _leaves(dtype, 0, leaves)
        c_index: list[int] = []
        cdr_index: list[int] = []
        pos = 0
        for c_off, size in leaves:
            pos += -pos % size
            c_index.extend(range(c_off, c_off + size))
            cdr_index.extend(range(pos, pos + size))
            pos += size
        self.dtype = dtype
        self.cdr_size = pos
        self._c = np.asarray(c_index, dtype=np.intp)
        self._cdr = np.asarray(cdr_index, dtype=np.intp)
        self._body = np.zeros(pos, dtype=np.uint8)

    @property
    def wire_size(self) -> int:
        """Bytes on the wire: the header and the CDR body padded to a multiple of 4."""
        return 4 + self.cdr_size + (-self.cdr_size % 4)

    def to_cdr(self, record: np.ndarray) -> bytes:
        """The wire bytes (little-endian CDR, header included) of a C-layout record."""
        body = self._body
        body[self._cdr] = np.frombuffer(record.tobytes(), dtype=np.uint8)[self._c]
        return CDR_LE + body.tobytes() + b"\x00" * (-self.cdr_size % 4)

    def from_cdr(self, data: bytes) -> np.ndarray:
        """The C-layout record (a 0-d structured array) of wire bytes; raises ValueError on a foreign
        encapsulation or size."""
        if len(data) < 4 + self.cdr_size:
            raise ValueError(
                f"{len(data)} bytes, expected {4 + self.cdr_size} for {self.dtype.itemsize}-byte C layout"
            )
        if bytes(data[:2]) not in _READABLE_HEADERS:
            raise ValueError(
                f"encapsulation {bytes(data[:2]).hex()}: expected little-endian CDR (0001 or 0007)"
            )
        body = np.frombuffer(data, dtype=np.uint8, count=self.cdr_size, offset=4)
        c = np.zeros(self.dtype.itemsize, dtype=np.uint8)
        c[self._c] = body[self._cdr]
        return c.view(self.dtype)[0]


def received(layout: Layout, samples: list[bytes], stats: dict[str, int]) -> list[np.ndarray]:
    """The records of `samples` (wire bytes) that decode and carry a valid CRC; the others are counted in
    `stats` under ``malformed`` and ``bad_crc``, every sample under ``received``."""
    good = []
    for data in samples:
        stats["received"] += 1
        try:
            rec = layout.from_cdr(data)
        except ValueError:
            stats["malformed"] += 1
            continue
        if message_crc(rec) != int(rec["crc"]):
            stats["bad_crc"] += 1
            continue
        good.append(rec)
    return good


LOW_CMD_LAYOUT = Layout(LOW_CMD)
LOW_STATE_LAYOUT = Layout(LOW_STATE)
