"""The robot's support plan from the human's support phases (wbc.mocap.support codes)."""

from __future__ import annotations

import numpy as np

#: Support phase codes of wbc.mocap.support: DOUBLE, LEFT (the left foot supports), RIGHT.
PHASES = {0: "double", 1: "left", 2: "right"}


def runs_bounds(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last index (N,) of the run of equal values each sample of x (N,) belongs to."""
    first = np.zeros(len(x), dtype=int)
    last = np.zeros(len(x), dtype=int)
    for i in range(1, len(x)):
        first[i] = first[i - 1] if x[i] == x[i - 1] else i
    for i in range(len(x) - 1, -1, -1):
        last[i] = last[i + 1] if i + 1 < len(x) and x[i + 1] == x[i] else i
    return first, last


def plan_support(phase: np.ndarray, rate: float, min_single: float = 0.5, pre_shift: float = 0.6):
    """The robot's support plan from the human's phases (N,) at the control rate.

    Single-support phases shorter than `min_single` [s] (a human's shuffle while turning) stay double support;
    for the others the weight shifts over the stance foot during `pre_shift` [s] of double support before
    the lift. Returns (planned (N,) phase codes, shift (N,) stance-foot codes for the weight shift, 0 none).
    """
    planned = np.zeros(len(phase), dtype=int)
    shift = np.zeros(len(phase), dtype=int)
    n_min, n_pre = int(round(min_single * rate)), int(round(pre_shift * rate))
    i = 0
    while i < len(phase):
        j = i
        while j < len(phase) and phase[j] == phase[i]:
            j += 1
        if phase[i] != 0 and j - i >= n_min:
            planned[i:j] = phase[i]
            # the double support just before, back to `pre_shift` or the previous single support's end (a window
            # reaching over that single support overwrote the shift before it with this one's stance)
            lo, k = max(i - n_pre, 0), i
            while k > lo and planned[k - 1] == 0:
                k -= 1
            shift[k:i] = phase[i]
        i = j
    return planned, shift


class LivePlan:
    """`plan_support` and the stepper's run bounds built as the human's phases come in (a live stream with
    a look-ahead): `extend` appends the next samples' phases at the control rate.

    The arrays `planned`, `shift` (as `plan_support` returns them), `first`, `last` (the run bounds of
    `runs_bounds(planned)` inside the planned single supports; elsewhere a sample's own index) and `times`
    (the run clock a sample was first played at [s], NaN before; filled by the driver) hold `n` known
    samples. A single support is planned once `min_single` of it is known, so that its weight shift begins
    before it; a run still open has `last` at the newest sample, moved on as it grows. Over closed runs the
    arrays equal `plan_support`'s on the same phases (`tests/test_balance.py`). The arrays grow by doubling
    (`on_grow` callbacks re-point their users)."""

    phase: np.ndarray
    planned: np.ndarray
    shift: np.ndarray
    first: np.ndarray
    last: np.ndarray
    times: np.ndarray

    def __init__(self, rate: float, min_single: float = 0.5, pre_shift: float = 0.6, capacity: int = 4096):
        self.rate = rate
        self.n_min, self.n_pre = max(1, int(round(min_single * rate))), int(round(pre_shift * rate))
        self.n = 0
        self.on_grow: list = []
        self._alloc(max(int(capacity), 16))
        self._code, self._start, self._planned_run = 0, 0, False

    def _alloc(self, cap: int) -> None:
        old = self.n
        arrays = {
            "phase": np.zeros(cap, dtype=np.int8),
            "planned": np.zeros(cap, dtype=int),
            "shift": np.zeros(cap, dtype=int),
            "first": np.arange(cap),
            "last": np.arange(cap),
            "times": np.full(cap, np.nan),
        }
        for name, arr in arrays.items():
            if old:
                arr[:old] = getattr(self, name)[:old]
            setattr(self, name, arr)
        for callback in self.on_grow:
            callback(self)

    def extend(self, phases: np.ndarray) -> None:
        """Append the phases (m,) (DOUBLE / LEFT / RIGHT codes) of the next m samples."""
        ph = np.asarray(phases, dtype=np.int8).ravel()
        m = ph.size
        if not m:
            return
        a = self.n
        if a + m > len(self.phase):
            self._alloc(max(2 * len(self.phase), a + m))
        self.phase[a : a + m] = ph
        self.n = a + m
        if not a:
            self._code = int(ph[0])
        prev = self.phase[a - 1] if a else ph[0]
        changes = np.flatnonzero(np.diff(np.r_[prev, ph]) != 0)
        for c in changes:
            self._mark(a + int(c))  # (the run before ends there)
            self._code, self._start, self._planned_run = int(ph[c]), a + int(c), False
        self._mark(self.n)

    def _mark(self, end: int) -> None:
        """The current run, [start, end) known: planned once min_single of it is known."""
        code, start = self._code, self._start
        if code == 0 or end - start < self.n_min:
            return
        if not self._planned_run:
            self._planned_run = True
            lo = max(start - self.n_pre, 0)
            nz = np.flatnonzero(self.planned[lo:start])
            k = lo + int(nz[-1]) + 1 if nz.size else lo
            self.shift[k:start] = code
        self.planned[start:end] = code
        self.first[start:end] = start
        self.last[start:end] = end - 1
