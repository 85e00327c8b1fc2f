"""wbc.realtime: the garbage collector kept out of a real-time loop."""

from __future__ import annotations

import gc

from wbc.realtime import QuietGc


def test_quiet_gc_collects_young_objects_only_freezes_and_restores():
    collected: list[int] = []

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            collected.append(info["generation"])

    gc.enable()
    gc.callbacks.append(on_gc)
    try:
        with QuietGc(every=3, min_budget=1e-3) as quiet:
            entered = list(collected)
            collected.clear()
            assert not gc.isenabled()
            assert gc.get_freeze_count() > 0  # what existed at entry is out of every later collection
            cycles = []
            for _ in range(20_000):  # (enough containers for several automatic young collections)
                a: list = []
                a.append(a)
                cycles.append(a)
            assert collected == []  # none inside the loop
            for _ in range(3):
                quiet.tick()
            assert not quiet.idle(0.5e-3)  # due, but the budget is too short
            assert quiet.idle(2e-3)
            assert collected == [1]
        assert gc.isenabled()
        assert gc.get_freeze_count() == 0
    finally:
        gc.callbacks.remove(on_gc)
    # entry's collection: the young generations, not the full scan of every object of the process
    assert entered and max(entered) <= 1
