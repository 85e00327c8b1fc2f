"""Timing wrappers for the benchmarks' `--breakdown`: each stage's calls timed while the block runs."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterable, Iterator
from contextlib import contextmanager


@contextmanager
def timed_stages(stages: Iterable[tuple[object, str, str]]) -> Iterator[dict[str, list[float]]]:
    """Replace each (owner, attribute, label) with a wrapper that appends every call's duration [s] to
    `spent[label]` (~0.3 µs a call of its own), and restore them on exit; yields `spent`."""
    spent: dict[str, list[float]] = defaultdict(list)
    saved = []
    for owner, attr, label in stages:
        fn = getattr(owner, attr)
        saved.append((owner, attr, fn))

        def wrapped(*a, _fn=fn, _label=label, **kw):
            t0 = time.perf_counter()
            out = _fn(*a, **kw)
            spent[_label].append(time.perf_counter() - t0)
            return out

        setattr(owner, attr, wrapped)
    try:
        yield spent
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)
