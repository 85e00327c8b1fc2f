"""The binary robot protocol: layout, round trips, every drop reason, sequence arithmetic."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from wbc.live.protocol import (
    DROP_REASONS,
    FLAG_BASE_POSITION,
    HEADER,
    MAGIC,
    TRAILER,
    VERSION,
    MessageType,
    PacketError,
    StateLayout,
    decode,
    encode,
    message_size,
    payload_doubles,
    seq_lost,
    seq_newer,
)

NJ = 29
ALL = tuple(MessageType)


def _state_payload(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(size=payload_doubles(MessageType.STATE, NJ))


def test_documented_sizes() -> None:
    assert HEADER.size == 28 and TRAILER.size == 4
    assert message_size(MessageType.HELLO, NJ) == 32
    assert message_size(MessageType.BYE, NJ) == 32
    assert message_size(MessageType.STATE, NJ) == 648
    assert message_size(MessageType.COMMAND, NJ) == 496
    L = StateLayout(NJ)
    assert L.size == payload_doubles(MessageType.STATE, NJ)
    assert (L.theta.start, L.theta_dot.start, L.quat.start, L.gyro.start, L.forces.start, L.base.start) == (
        1,
        30,
        59,
        63,
        66,
        74,
    )


def test_round_trip_every_type() -> None:
    rng = np.random.default_rng(0)
    p = _state_payload(rng)
    data = encode(MessageType.STATE, NJ, 7, 12.5, p, ack=3, flags=FLAG_BASE_POSITION)
    assert data[:4] == MAGIC and data[4] == VERSION and len(data) == message_size(MessageType.STATE, NJ)
    msg = decode(data, NJ, ALL)
    assert (msg.kind, msg.nj, msg.seq, msg.ack, msg.t_send, msg.flags) == (
        MessageType.STATE,
        NJ,
        7,
        3,
        12.5,
        1,
    )
    np.testing.assert_array_equal(msg.payload, p)
    cmd = rng.normal(size=2 * NJ)
    msg = decode(encode(MessageType.COMMAND, NJ, 2**32 + 5, 1.0, cmd), NJ, ALL)
    assert msg.seq == 5  # wraps at 2**32
    np.testing.assert_array_equal(msg.payload, cmd)
    for kind in (MessageType.HELLO, MessageType.BYE):
        assert decode(encode(kind, NJ, 1, 0.0), NJ, ALL).kind == kind


def test_a_decoded_payload_outlives_its_receive_buffer() -> None:
    """Receivers read every datagram into one reused buffer: the next datagram must not change a message
    decoded from the previous one."""
    cmd = np.random.default_rng(1).normal(size=2 * NJ)
    buf = bytearray(2048)
    data = encode(MessageType.COMMAND, NJ, 1, 0.0, cmd)
    buf[: len(data)] = data
    msg = decode(memoryview(buf)[: len(data)], NJ, ALL)
    buf[:600] = b"\x5a" * 600  # the next datagram, garbage
    np.testing.assert_array_equal(msg.payload, cmd)


def test_state_without_base_position_may_carry_nan_there() -> None:
    p = _state_payload(np.random.default_rng(1))
    p[-3:] = np.nan
    assert decode(encode(MessageType.STATE, NJ, 0, 0.0, p), NJ, ALL).flags == 0
    with pytest.raises(PacketError) as e:
        decode(encode(MessageType.STATE, NJ, 0, 0.0, p, flags=FLAG_BASE_POSITION), NJ, ALL)
    assert e.value.reason == "non_finite"


def _recrc(data: bytes) -> bytes:
    body = data[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def test_each_drop_reason() -> None:
    rng = np.random.default_rng(2)
    good = encode(MessageType.STATE, NJ, 1, 0.0, _state_payload(rng))
    bad_nan = _state_payload(rng)
    bad_nan[3] = np.inf
    cases = {
        "short": good[:20],
        "foreign": b"XXXX" + good[4:],
        "bad_version": _recrc(good[:4] + bytes([VERSION + 1]) + good[5:]),
        "bad_type": _recrc(good[:5] + bytes([9]) + good[6:]),
        "bad_size": _recrc(good[:-12] + good[-8:]),
        "bad_nj": encode(MessageType.STATE, NJ + 1, 1, 0.0, rng.normal(size=payload_doubles(2, NJ + 1))),
        "bad_crc": good[:-1] + bytes([good[-1] ^ 0xFF]),
        "non_finite": encode(MessageType.STATE, NJ, 1, 0.0, bad_nan),
    }
    for reason, data in cases.items():
        with pytest.raises(PacketError) as e:
            decode(data, NJ, ALL)
        assert e.value.reason == reason, reason
        assert reason in DROP_REASONS
    with pytest.raises(PacketError) as e:
        decode(good, NJ, (MessageType.COMMAND,))
    assert e.value.reason == "unexpected_type"
    # a payload-length field that disagrees with the type is a size error too
    head = bytearray(good)
    struct.pack_into("<H", head, 26, 8)
    with pytest.raises(PacketError) as e:
        decode(_recrc(bytes(head)), NJ, ALL)
    assert e.value.reason == "bad_size"


def test_random_garbage_never_raises_anything_else() -> None:
    rng = np.random.default_rng(3)
    good = encode(MessageType.COMMAND, NJ, 1, 0.0, rng.normal(size=2 * NJ))
    for n in range(300):
        if n % 2:
            data = bytearray(good)
            data[rng.integers(len(data))] ^= 1 << int(rng.integers(8))  # one bit flipped
        else:
            data = bytearray(rng.integers(0, 256, size=int(rng.integers(0, 700)), dtype=np.uint8).tobytes())
        try:
            decode(bytes(data), NJ, ALL)
        except PacketError as e:
            assert e.reason in DROP_REASONS


def test_payload_size_checked_on_encode() -> None:
    with pytest.raises(ValueError, match="must have 58 values"):
        encode(MessageType.COMMAND, NJ, 0, 0.0, np.zeros(3))


def test_sequence_arithmetic_wraps() -> None:
    assert seq_newer(5, None) and seq_newer(6, 5) and not seq_newer(5, 5) and not seq_newer(4, 5)
    assert seq_newer(0, 2**32 - 1) and not seq_newer(2**32 - 1, 0)
    assert (
        seq_lost(6, 5) == 0 and seq_lost(9, 5) == 3 and seq_lost(1, 2**32 - 1) == 1 and seq_lost(3, None) == 0
    )
