"""Reading mocap text files safely: size limit, binary detection, decoding, bulk number parsing."""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np

from wbc.errors import MocapFormatError

#: Files larger than this are refused (bytes).
MAX_FILE_BYTES = 1 << 30

_BINARY = re.compile(rb"[\x00-\x08\x0e-\x1f\x7f]")


class MocapWarning(UserWarning):
    """A mocap file was loaded but something in it was odd (extra lines, dropped frames, ...)."""


def warn(message: str) -> None:
    """Emit a MocapWarning attributed to the caller of the reader."""
    warnings.warn(message, MocapWarning, stacklevel=4)


def read_text(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> str:
    """The decoded text of a mocap file; MocapFormatError for missing/empty/binary/undecodable files."""
    p = Path(path)
    if not p.exists():
        raise MocapFormatError(f"{p}: file not found")
    if not p.is_file():
        raise MocapFormatError(f"{p}: not a regular file")
    size = p.stat().st_size
    if size == 0:
        raise MocapFormatError(f"{p.name}: empty file (0 bytes)")
    if size > max_bytes:
        raise MocapFormatError(f"{p.name}: file is {size} bytes, larger than the limit of {max_bytes} bytes")
    data = p.read_bytes()
    nul = data.find(b"\x00")
    m = _BINARY.search(data, 0, 1 << 20) if nul < 0 else _BINARY.search(data, 0, nul + 1)
    if m is not None:
        off = m.start()
        line = data.count(b"\n", 0, off) + 1
        raise MocapFormatError(
            f"{p.name}: line {line}: binary data (byte 0x{data[off]:02x} at offset {off}); "
            "expected a text mocap file"
        )
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        high = sum(1 for b in data if b >= 0x80)
        if high > max(16, len(data) // 1000):
            line = data.count(b"\n", 0, exc.start) + 1
            raise MocapFormatError(
                f"{p.name}: line {line}: undecodable text (byte 0x{data[exc.start]:02x} at offset "
                f"{exc.start} is not UTF-8); expected ASCII/UTF-8 text"
            ) from None
        text = data.decode("latin-1")
    if not text.strip():
        raise MocapFormatError(f"{p.name}: empty file (only whitespace)")
    return text


def parse_rows(
    name: str,
    lines: list[str],
    line_numbers: list[int] | np.ndarray,
    ncols: int,
    what: str,
) -> np.ndarray:
    """Parse text rows that must each hold `ncols` numbers into a (N, ncols) float64 array.

    Errors name the file and the 1-based line: wrong value count ("got N values, expected M"),
    a token that is not a number, or a NaN/inf value.
    """
    if lines:
        try:  # fast path: C parser; any problem falls through to the diagnosing path below
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                arr = np.loadtxt(io.StringIO("\n".join(lines)), dtype=np.float64, comments=None, ndmin=2)
            if arr.shape == (len(lines), ncols) and np.isfinite(arr).all():
                return arr
        except (ValueError, UserWarning):
            pass
    split = [ln.split() for ln in lines]
    counts = np.fromiter((len(s) for s in split), dtype=np.int64, count=len(split))
    bad = np.flatnonzero(counts != ncols)
    if bad.size:
        i = int(bad[0])
        raise MocapFormatError(
            f"{name}: line {line_numbers[i]}: got {counts[i]} values, expected {ncols} ({what})"
        )
    flat = [tok for row in split for tok in row]
    try:
        arr = np.array(flat, dtype=np.float64)
    except ValueError:
        for i, row in enumerate(split):
            for j, tok in enumerate(row):
                try:
                    float(tok)
                except ValueError:
                    raise MocapFormatError(
                        f"{name}: line {line_numbers[i]}: value {j + 1} {tok!r} is not a number ({what})"
                    ) from None
        raise  # pragma: no cover - numpy and float() disagree
    arr = arr.reshape(len(split), ncols)
    finite = np.isfinite(arr)
    if not finite.all():
        i, j = (int(v) for v in np.argwhere(~finite)[0])
        raise MocapFormatError(
            f"{name}: line {line_numbers[i]}: value {j + 1} is {split[i][j]!r} (non-finite; NaN/inf not allowed)"
        )
    return arr
