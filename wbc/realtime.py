"""Real-time helpers shared by the offline and the live loop."""

from __future__ import annotations

import gc


class QuietGc:
    """Keeps Python's cyclic garbage collector out of a real-time loop: on entry everything allocated so far
    is collected and frozen and automatic collection is disabled; `idle(budget)` runs a young-generation
    collection at most every `every` calls when the budget [s] exceeds `min_budget` [s]. Restored on exit."""

    def __init__(self, every: int = 500, min_budget: float = 1e-3) -> None:
        self.every, self.min_budget = every, min_budget
        self._n = 0
        self._enabled = True

    def __enter__(self) -> QuietGc:
        self._enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def tick(self) -> None:
        """Count one loop iteration."""
        self._n += 1

    def idle(self, budget: float) -> bool:
        """Collect if due and `budget` allows; True if it did."""
        if self._n >= self.every and budget > self.min_budget:
            self._n = 0
            gc.collect(1)
            return True
        return False

    def __exit__(self, *exc: object) -> None:
        if self._enabled:
            gc.enable()
        gc.unfreeze()
