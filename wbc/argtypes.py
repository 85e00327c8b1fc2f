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


def port(text: str) -> int:
    """A UDP port, 1-65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1-65535, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1-65535, got {text!r}")
    return value
