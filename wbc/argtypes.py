"""argparse types shared by the `wbc` commands: a bad number is refused by the parser with the option's name,
what it got and what it expects (one line, exit code 2), before anything is loaded or simulated."""

from __future__ import annotations

import argparse
import math


def scale(text: str) -> float | str:
    """`--scale`: metres per file unit as a number, else a unit name (m, cm, mm, inch, cmu; checked by the
    reader, which knows the format)."""
    try:
        value = float(text)
    except ValueError:
        return text
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(
            f"expected a finite number > 0 (metres per file unit) or a unit, got {text!r}"
        )
    return value


def _number(text: str, zero_ok: bool) -> float:
    expected = f"expected a finite number {'>=' if zero_ok else '>'} 0, got {text!r}"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(expected) from None
    if not (math.isfinite(value) and (value >= 0.0 if zero_ok else value > 0.0)):
        raise argparse.ArgumentTypeError(expected)
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    return _number(text, zero_ok=False)


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    return _number(text, zero_ok=True)


def pace(text: str) -> float:
    """A pace: a number in (0, 1], 1 the human's."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1] (1: the human's pace), got {text!r}")
    return value


def option(text: str) -> tuple[str, object]:
    """``FIELD=VALUE``: an `ImitationConfig` field (nested ones dotted) and its value as JSON."""
    import json

    field, sep, value = text.partition("=")
    if not sep or not field:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE (e.g. qp.w_balance=300), got {text!r}")
    try:
        return field, json.loads(value)
    except json.JSONDecodeError:
        raise argparse.ArgumentTypeError(
            f'{field}: expected a JSON value (a number, true/false, null or a "string"), got {value!r}'
        ) from None


def add_set(parser: argparse.ArgumentParser) -> None:
    """`--set FIELD=VALUE` (repeatable; `option`): the `wbc` commands' and the benchmarks' way to any
    `ImitationConfig` option, collected as (field, value) pairs in `args.set`."""
    parser.add_argument(
        "--set",
        type=option,
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any ImitationConfig option, nested ones dotted, VALUE as JSON (e.g. qp.w_balance=300, "
        "stabilizer.dcm_gain=2.0); repeatable, applied after the other options",
    )


def port(text: str) -> int:
    """A UDP port, 1-65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1-65535, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1-65535, got {text!r}")
    return value


def video_size(text: str) -> tuple[int, int]:
    """``WxH`` in pixels, both even and in 16..4096 (the H.264 encoder needs even sizes)."""
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = (0, 0)
    if not sep or not all(16 <= v <= 4096 and v % 2 == 0 for v in size):
        raise argparse.ArgumentTypeError(
            f"expected WxH with even sizes in 16..4096 (e.g. 1280x720), got {text!r}"
        )
    return size
