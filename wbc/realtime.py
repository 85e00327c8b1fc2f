"""Real-time helpers shared by the offline and the live loop."""

from __future__ import annotations

import gc
import logging
import os
import threading

log = logging.getLogger(__name__)


class QuietGc:
    """Keeps Python's cyclic garbage collector out of a real-time loop: on entry the young generations are
    collected, everything allocated so far is frozen and automatic collection is disabled; `idle(budget)` runs
    a young-generation collection at most every `every` calls when the budget [s] exceeds `min_budget` [s].
    Restored on exit."""

    def __init__(self, every: int = 500, min_budget: float = 1e-3) -> None:
        self.every, self.min_budget = every, min_budget
        self._n = 0
        self._enabled = True

    def __enter__(self) -> QuietGc:
        self._enabled = gc.isenabled()
        # (not a full collection: it scans every object of the process, 60 ms in a run's process, and the
        # oldest generation's garbage frozen here is collected after the exit's unfreeze)
        gc.collect(1)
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


#: Threads of this process that carry the real-time loop's I/O (e.g. a DDS library's receive thread): they
#: get the loop's scheduling from `raise_priority`; otherwise a busy machine can starve them while the loop
#: runs real-time, and the loop sees its robot go silent.
_IO_THREADS: set[int] = set()
_PRIORITY: tuple[int, int] | None = None  # (policy, priority) or (-1, nice) once raised


def thread_ids() -> set[int]:
    """The ids of this process's threads (Linux; empty elsewhere)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def register_io_threads(tids: set[int]) -> None:
    """Threads that serve the real-time loop's I/O: `raise_priority` gives them the loop's scheduling (at
    once, if it was raised already)."""
    tids = set(tids) - {threading.get_native_id()}
    _IO_THREADS.update(tids)
    if _PRIORITY is not None:
        _apply(tids, *_PRIORITY)


def _apply(tids: set[int], policy: int, priority: int) -> None:
    for tid in tids:
        try:
            if policy == -1:
                os.setpriority(os.PRIO_PROCESS, tid, priority)
            else:
                os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except OSError:  # (a thread that ended)
            pass


def raise_priority(priority: int = 20) -> str:
    """Best effort: real-time scheduling for this thread and the registered I/O threads (SCHED_FIFO at
    `priority`, not inherited by child processes), else nice -10; returns what was obtained ("fifo:20",
    "nice:-10" or "normal", with a warning)."""
    global _PRIORITY
    try:
        os.sched_setscheduler(
            0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_param(priority)
        )
        _PRIORITY = (os.SCHED_FIFO, priority)
        _apply(_IO_THREADS, *_PRIORITY)
        return f"fifo:{priority}"
    except (AttributeError, OSError):
        pass
    try:
        os.nice(-10)  # (Linux: this thread only)
        _PRIORITY = (-1, os.getpriority(os.PRIO_PROCESS, 0))
        _apply(_IO_THREADS, *_PRIORITY)
        return "nice:-10"
    except (AttributeError, OSError):
        log.warning("--realtime: no permission to raise the scheduling priority; running at normal priority")
        return "normal"


def normal_priority() -> None:
    """Back to normal scheduling after `raise_priority`, for this thread and the I/O threads (best effort;
    nice stays)."""
    global _PRIORITY
    if _PRIORITY is not None and _PRIORITY[0] != -1:
        _apply(_IO_THREADS | {0}, os.SCHED_OTHER, 0)
    _PRIORITY = None
