"""The compiled kernels' decorator: numba's `njit` where numba is available, else the plain function."""

from __future__ import annotations

import hashlib
import logging
import math
import os
import types
from typing import Any

log = logging.getLogger(__name__)

try:  # numba is a dependency; without it (e.g. an unsupported platform) the numpy path of wbc.qp is used
    if os.environ.get("WBC_NO_NUMBA"):
        raise ImportError("WBC_NO_NUMBA is set")
    import numba
    from numba.core.caching import FunctionCache, IndexDataCacheFile
    from numba.extending import is_jitted

    AVAILABLE = True
except ImportError as exc:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False
    log.info("numba unavailable (%s): the QP uses its numpy path", exc)

    def njit(fn):  # type: ignore[no-redef]
        return fn


_file_hashes: dict[tuple[str, int, int], str] = {}


def _file_hash(path: str) -> str:
    st = os.stat(path)
    key = (path, st.st_mtime_ns, st.st_size)
    digest = _file_hashes.get(key)
    if digest is None:
        with open(path, "rb") as f:
            digest = _file_hashes[key] = hashlib.sha256(f.read()).hexdigest()
    return digest


_jitted: dict[tuple[int, int], tuple[dict, list]] = {}


def _jitted_in(namespace: dict) -> list:
    """The compiled kernels among a namespace's values (kept per namespace and size: a module scanned once)."""
    key = (id(namespace), len(namespace))
    if key not in _jitted:  # (the namespace kept with its kernels: its id is not reused)
        _jitted[key] = (namespace, [v for v in list(namespace.values()) if is_jitted(v)])
    return _jitted[key][1]


def kernel_sources(py_func: Any) -> set[str]:
    """The source files of the compiled kernels `py_func` can call: those in its module's globals (as names or
    as a module's attributes) and theirs in turn, as far as they are defined when `py_func` is decorated."""
    files: set[str] = set()
    seen: set[int] = set()
    todo = [py_func]
    while todo:
        namespace = todo.pop().__globals__
        found = list(_jitted_in(namespace))
        for value in list(namespace.values()):
            if isinstance(value, types.ModuleType):
                found += _jitted_in(vars(value))
        for disp in found:
            if id(disp) not in seen:
                seen.add(id(disp))
                files.add(disp.py_func.__code__.co_filename)
                todo.append(disp.py_func)
    return {f for f in files if os.path.exists(f)}


if AVAILABLE:

    class KernelCache(FunctionCache):
        """numba's on-disk cache of a kernel, stamped with the source of every kernel it calls (`kernel_sources`)
        besides its own file's: numba's stamp is the function's file alone, so an edit of a callee in another
        file left the caller's stale machine code in use until its cache was deleted."""

        def __init__(self, py_func: Any) -> None:
            super().__init__(py_func)
            callees = tuple(sorted(_file_hash(f) for f in kernel_sources(py_func)))
            self._cache_file = IndexDataCacheFile(
                cache_path=self._cache_path,
                filename_base=self._impl.filename_base,
                source_stamp=(self._impl.locator.get_source_stamp(), callees),
            )

    _njit = numba.njit(nogil=True)

    def njit(fn):  # type: ignore[no-redef]
        """`numba.njit(cache=True, nogil=True)` with the cache of `KernelCache`."""
        disp = _njit(fn)
        if hasattr(disp, "_cache"):  # (what numba's enable_caching sets)
            disp._cache = KernelCache(disp.py_func)
        else:  # pragma: no cover - a numba whose dispatcher keeps its cache elsewhere
            disp.enable_caching()
        return disp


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


__all__ = ["AVAILABLE", "kernel_sources", "njit", "py_hypot"]
