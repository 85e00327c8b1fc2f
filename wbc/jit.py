"""The compiled kernels' decorator: numba's `njit` where numba is available, else the plain function."""

from __future__ import annotations

import logging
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


__all__ = ["AVAILABLE", "njit"]
