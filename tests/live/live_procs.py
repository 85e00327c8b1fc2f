"""The live tests' processes: `Proc` (a ``python -m wbc.live.cli`` subprocess) and the `procs` fixture (import
`procs_fixture`; it is named ``procs``), one robot per parameter (G1, TALOS)."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


class Proc:
    """A `python -m wbc.live.cli ...` subprocess; stdout lines are collected, stderr goes to a file."""

    def __init__(self, args: list[str], log: Path) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        self.stderr_path = log
        self._err = open(log, "w")  # noqa: SIM115 - closed in kill()
        self.p = subprocess.Popen(
            [sys.executable, "-m", "wbc.live.cli", *args],
            stdout=subprocess.PIPE,
            stderr=self._err,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
            cwd=str(REPO),
        )
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line)
            self._q.put(line)

    def wait_line(self, pattern: str, timeout: float = 60.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._q.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(
                    f"no line matching {pattern!r} within {timeout} s; rc={self.p.poll()}; "
                    f"stdout={''.join(self.lines)!r}; stderr={self.stderr()!r}"
                ) from None
            m = re.search(pattern, line)
            if m:
                return m

    def stderr(self) -> str:
        self._err.flush()
        return self.stderr_path.read_text()

    def wait(self, timeout: float) -> int:
        return self.p.wait(timeout=timeout)

    def interrupt(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        try:
            self.p.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        self._err.close()


@pytest.fixture(name="procs", params=["g1", "talos"])
def procs_fixture(request, tmp_path):
    started: list[Proc] = []

    def start(name: str, *args: str) -> Proc:
        p = Proc(list(args), tmp_path / f"{name}.stderr")
        started.append(p)
        return p

    start.robot = request.param  # type: ignore[attr-defined]
    try:
        yield start
    finally:
        for p in reversed(started):
            p.interrupt()
        deadline = time.monotonic() + 5.0
        for p in reversed(started):
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            p.kill()
