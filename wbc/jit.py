"""The compiled kernels' decorator: numba's `njit` where numba is available, else the plain function."""

from __future__ import annotations

import logging
import math
import os

log = logging.getLogger(__name__)

try:  # numba is a dependency; without it (e.g. an unsupported platform) the numpy path of wbc.qp is used
    if os.environ.get("WBC_NO_NUMBA"):
        raise ImportError("WBC_NO_NUMBA is set")
    import numba

    AVAILABLE = True
    njit = numba.njit(cache=True, nogil=True)
except ImportError as exc:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False
    log.info("numba unavailable (%s): the QP uses its numpy path", exc)

    def njit(fn):  # type: ignore[no-redef]
        return fn


_SPLIT = 134217729.0  # 2**27 + 1: Veltkamp's split of a double into two halves


@njit
def _add_compensated(csum: float, x: float, frac: float) -> tuple[float, float]:
    """csum + x and the rounding error added to `frac` (Fast2Sum: |csum| >= |x|)."""
    s = csum + x
    return s, frac + ((csum - s) + x)


@njit
def py_hypot(x: float, y: float) -> float:
    """`math.hypot(x, y)` bit for bit as CPython 3.11 computes it (its `vector_norm`: the squares summed in
    extended precision after a lossless scaling, then one Newton correction of the root), for compiled kernels
    that must give the Python path's numbers: the C library's `hypot`, which numba calls, differs in the last
    bit on about 0.5 % of inputs."""
    ax, ay = abs(x), abs(y)
    if math.isinf(ax) or math.isinf(ay):
        return math.inf
    if math.isnan(ax) or math.isnan(ay):
        return math.nan
    top = ax if ax > ay else ay
    if top == 0.0:
        return 0.0
    _, e = math.frexp(top)
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    if e < -1023:  # 2**-e would overflow: divide by the largest instead
        for v in (ax, ay):
            v /= top
            csum, frac1 = _add_compensated(csum, v * v, frac1)
        return top * math.sqrt(csum - 1.0 + frac1)
    scale = math.ldexp(1.0, -e)
    for v in (ax * scale, ay * scale):
        t = v * _SPLIT
        hi = t - (t - v)
        lo = v - hi
        csum, frac1 = _add_compensated(csum, hi * hi, frac1)
        csum, frac2 = _add_compensated(csum, 2.0 * hi * lo, frac2)
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * _SPLIT
    hi = t - (t - h)
    lo = h - hi
    csum, frac1 = _add_compensated(csum, -hi * hi, frac1)
    csum, frac2 = _add_compensated(csum, -2.0 * hi * lo, frac2)
    csum, frac3 = _add_compensated(csum, -lo * lo, frac3)
    return (h + (csum - 1.0 + (frac1 + frac2 + frac3)) / (2.0 * h)) / scale


__all__ = ["AVAILABLE", "njit", "py_hypot"]
