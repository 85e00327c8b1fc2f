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
