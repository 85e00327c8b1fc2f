"""The compiled kernels' helpers (`wbc.jit`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbc import jit
from wbc.jit import njit, py_hypot


@njit
def _hypots(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = py_hypot(x[i], y[i])
    return out


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_py_hypot_is_pythons_math_hypot_bit_for_bit():
    """On random pairs at every scale (subnormal to 1e300, zeros and signs) and the special values; the C
    library's hypot, which numba's `math.hypot` calls, differs on ~0.5 % of such pairs."""
    rng = np.random.default_rng(7)
    xs, ys = [], []
    for scale in (1e-318, 1e-309, 1e-300, 1e-6, 1e-2, 1.0, 1e3, 1e300):
        x = rng.normal(size=40_000) * scale
        y = rng.normal(size=40_000) * scale * rng.uniform(0.0, 3.0, 40_000)
        x[:50], y[50:100] = 0.0, -0.0
        xs.append(x)
        ys.append(y)
    special = [math.inf, -math.inf, math.nan, 0.0, -0.0, 1.0, 5e-324, 1.7976931348623157e308]
    x = np.concatenate([*xs, np.repeat(special, len(special))])
    y = np.concatenate([*ys, np.tile(special, len(special))])
    want = np.array([math.hypot(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
    got = _hypots(x, y)
    np.testing.assert_array_equal(got, want)
    assert np.signbit(got).sum() == 0
