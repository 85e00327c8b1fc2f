"""The unitree_hg messages as bytes (`wbc.live.unitree_wire`, `wbc.live.dds`): the contract's CRC check values,
our CRC against a bit-by-bit one, our CDR bytes against cyclonedds' own serializer, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.errors import ConfigError
from wbc.live.unitree_wire import (
    LOW_CMD,
    LOW_CMD_LAYOUT,
    LOW_STATE,
    LOW_STATE_LAYOUT,
    crc32_words,
    message_crc,
)

dds = pytest.importorskip("wbc.live.dds")


def _crc_bitwise(words) -> int:
    """CRC-32/MPEG-2 over 32-bit words, most significant bit first, as the contract describes it."""
    crc = 0xFFFFFFFF
    for w in words:
        for bit in range(31, -1, -1):
            top = (crc >> 31) & 1
            crc = (crc << 1) & 0xFFFFFFFF
            if top ^ ((int(w) >> bit) & 1):
                crc ^= 0x04C11DB7
    return crc


def test_layouts_have_the_contract_sizes() -> None:
    assert LOW_CMD.itemsize == 1004 and LOW_STATE.itemsize == 2092
    assert LOW_CMD_LAYOUT.cdr_size == 1000 and LOW_STATE_LAYOUT.cdr_size == 2088


def test_crc_check_values_of_the_contract() -> None:
    cmd = np.zeros((), LOW_CMD)
    assert message_crc(cmd) == 0xFE172F9F
    cmd["mode_machine"] = 5
    motors = cmd["motor_cmd"]
    motors["mode"][:29] = 1
    motors["q"][:29] = (0.1 * np.arange(29)).astype(np.float32)
    motors["kp"][:29] = 60.0
    motors["kd"][:29] = 1.0
    assert message_crc(cmd) == 0xCC005D43


def test_crc_equals_the_bitwise_definition_on_random_words() -> None:
    rng = np.random.default_rng(7)
    for n in (1, 2, 7, 250):
        words = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
        assert crc32_words(words) == _crc_bitwise(words)


def _randomize(arr: np.ndarray, rng: np.random.Generator) -> None:
    """Random values in every field of a structured array (finite floats: a NaN's payload bits may change)."""
    for name in arr.dtype.names:
        field = arr[name]
        if field.dtype.names:
            _randomize(field, rng)
        elif field.dtype.kind == "f":
            field[...] = rng.normal(size=field.shape)
        else:
            info = np.iinfo(field.dtype)
            field[...] = rng.integers(info.min, info.max, size=field.shape, endpoint=True)


def _random_record(dtype: np.dtype, rng: np.random.Generator) -> np.ndarray:
    rec = np.zeros(1, dtype)
    _randomize(rec, rng)
    return rec[0]


def test_cdr_bytes_equal_cyclonedds_serializer_both_ways() -> None:
    rng = np.random.default_rng(3)
    for dtype, layout, idl in (
        (LOW_CMD, LOW_CMD_LAYOUT, dds.LowCmd_),
        (LOW_STATE, LOW_STATE_LAYOUT, dds.LowState_),
    ):
        for _ in range(3):
            rec = _random_record(dtype, rng)
            wire = layout.to_cdr(rec)
            msg = idl.deserialize(wire)
            assert msg.serialize() == wire
            back = layout.from_cdr(msg.serialize())
            assert layout.to_cdr(back) == wire  # every field survives (the C padding is not on the wire)
            assert back["crc"] == rec["crc"] and back["mode_machine"] == rec["mode_machine"]


def test_from_cdr_refuses_short_and_big_endian_data() -> None:
    wire = LOW_STATE_LAYOUT.to_cdr(np.zeros((), LOW_STATE))
    with pytest.raises(ValueError, match="2091 bytes, expected 2092"):
        LOW_STATE_LAYOUT.from_cdr(wire[:-1])
    with pytest.raises(ValueError, match="encapsulation 0000: expected little-endian CDR"):
        LOW_STATE_LAYOUT.from_cdr(b"\x00\x00" + wire[2:])


def test_dds_link_urls() -> None:
    link = dds.DdsLink.parse("dds://lo?domain=7")
    assert (link.interface, link.domain, link.url) == ("lo", 7, "dds://lo?domain=7")
    assert dds.DdsLink.parse("dds://").domain == 0
    with pytest.raises(ConfigError, match="expected dds://IFACE"):
        dds.DdsLink.parse("udp://lo")
    with pytest.raises(ConfigError, match="unknown option.*rate; valid: domain"):
        dds.DdsLink.parse("dds://lo?rate=5")
    with pytest.raises(ConfigError, match="domain 400 out of range; valid: 0..232"):
        dds.DdsLink.parse("dds://lo?domain=400")
    with pytest.raises(ConfigError, match="domain must be an integer"):
        dds.DdsLink.parse("dds://lo?domain=x")
