"""The live commands' signal handling (`wbc.live.cli._Signals`): a Ctrl-C or SIGTERM always reaches the command."""

from __future__ import annotations

import subprocess
import sys

#: The race of a signal with `Event.wait`, made certain: Python runs a handler between two bytecodes of the main
#: thread, which may be inside `Event.wait` holding the event's lock (`Event._cond`, CPython's). A handler that
#: set the event there waited for that lock forever: a stream-replay hung after its SIGINT so, once in 6 runs of
#: `benchmarks/live.py`. Then two real signals: the first sets `first`, the second `again`.
_RACE = """
import os, signal, time
from wbc.live.cli import _Signals

with _Signals() as sig:
    with sig.first._cond:  # (the main thread inside Event.wait, its lock held)
        sig._handle(signal.SIGINT, None)
    assert sig.first.wait(5.0), "the handler did not set first"
    assert not sig.again.is_set()
with _Signals() as sig:
    os.kill(os.getpid(), signal.SIGTERM)
    assert sig.first.wait(5.0)
    os.kill(os.getpid(), signal.SIGINT)
    assert sig.again.wait(5.0)
print("ok")
"""


def test_a_signal_during_an_event_wait_stops_the_command() -> None:
    try:
        out = subprocess.run([sys.executable, "-c", _RACE], capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired as exc:
        raise AssertionError("the signal handler deadlocked with Event.wait (the process hung)") from exc
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_signals_leave_no_thread_or_handler_behind() -> None:
    """After the command, the handlers are the ones before and the thread that set the events is gone."""
    code = """
import signal, threading
from wbc.live.cli import _Signals

before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM), threading.active_count())
for _ in range(3):
    with _Signals():
        assert signal.getsignal(signal.SIGINT) is not before[0]
print((signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM), threading.active_count()) == before)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "True", out.stderr
