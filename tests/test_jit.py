"""The compiled kernels' helpers (`wbc.jit`)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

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


_CALLEE = "from wbc.jit import njit\n\n\n@njit\ndef g(x):\n    return x + {add}\n"
_CALLER = "from wbc.jit import njit\nfrom callee import g\n\n\n@njit\ndef f(x):\n    return 2.0 * g(x)\n"
_NUMBA_CALLEE = "import numba\n\n\n@numba.njit(cache=True)\ndef g(x):\n    return x + {add}\n"
_NUMBA_CALLER = (
    "import numba\nfrom callee import g\n\n\n@numba.njit(cache=True)\ndef f(x):\n    return 2.0 * g(x)\n"
)
_RUN = "import caller; print(caller.f(1.0), sum(caller.f.stats.cache_hits.values()))"


def _run_caller(folder) -> tuple[float, int]:
    """caller.f(1.0) in a new process, and how many of f's signatures came from numba's cache."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), *sys.path])}
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", _RUN], cwd=folder, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    value, hits = out.stdout.split()
    return float(value), int(hits)


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("decorator", ["wbc.jit", "numba"])
def test_a_kernel_recompiles_when_a_kernel_it_calls_from_another_file_changes(tmp_path, decorator):
    """Two files, a caller and its callee, each cached on disk: after an edit of the callee only, a new process
    runs the new callee with `wbc.jit.njit`. With numba's own `cache=True` it runs the old one, loaded from
    the caller's cache (the trap `KernelCache` removes; if this case starts to fail, numba has removed it)."""
    callee, caller = (_CALLEE, _CALLER) if decorator == "wbc.jit" else (_NUMBA_CALLEE, _NUMBA_CALLER)
    (tmp_path / "caller.py").write_text(caller)
    (tmp_path / "callee.py").write_text(callee.format(add="1.0"))
    assert _run_caller(tmp_path) == (4.0, 0)  # compiled, and written to the cache
    assert _run_caller(tmp_path) == (4.0, 1)  # loaded from it
    (tmp_path / "callee.py").write_text(callee.format(add="2.0"))
    if decorator == "wbc.jit":
        assert _run_caller(tmp_path) == (6.0, 0)  # recompiled
        assert _run_caller(tmp_path) == (6.0, 1)  # and cached again
    else:
        assert _run_caller(tmp_path) == (4.0, 1)  # numba: the stale machine code


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_the_kernels_caches_reach_the_kernels_they_call():
    """`kernel_sources` of the fused QP's kernel: the files of the row program, its task kernels and the
    joint-rate bounds it calls, and no file without a kernel."""
    from wbc import fastqp

    assert isinstance(fastqp.solve_program._cache, jit.KernelCache)
    names = {
        Path(f).relative_to(Path(fastqp.__file__).parents[1]).as_posix()
        for f in jit.kernel_sources(fastqp.solve_program.py_func)
    }
    assert names == {"wbc/fastqp.py", "tasks/program.py", "tasks/kernels.py", "tasks/limits.py"}
