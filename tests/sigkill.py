"""Shared by the SIGKILL durability tests: a writer script in a child process, killed mid-run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

#: the durability the recorder promises: what was handed over this long before a SIGKILL is in
#: the file; plus 20 ms for the child's own scheduling
PROMISE_S = 0.1
SCHEDULING_S = 0.02


def kill_and_collect(script: str, path: Path, run_s: float = 0.5) -> list[int]:
    """Run ``script`` (argv[1] = ``path``; it prints ``start`` once, then ``<tick> <monotonic>``
    per record it handed over), SIGKILL it after ``run_s``; returns the ticks that were handed over
    at least :data:`PROMISE_S` (+ scheduling) before the kill."""
    child = subprocess.Popen([sys.executable, "-c", script, str(path)], stdout=subprocess.PIPE,
                             text=True)
    handed: list[tuple[int, float]] = []
    started = threading.Event()

    def collect() -> None:
        for line in child.stdout:
            first, second = line.split()
            if first == "start":
                started.set()
            else:
                handed.append((int(first), float(second)))

    reader = threading.Thread(target=collect, daemon=True)
    reader.start()
    try:
        assert started.wait(30), "the writer subprocess did not start"
        time.sleep(run_s)
        killed_at = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(10)
    reader.join(5)
    assert child.returncode == -signal.SIGKILL
    due = [k for k, at in handed if at <= killed_at - PROMISE_S - SCHEDULING_S]
    assert due, f"the writer handed over nothing in {run_s} s"
    return due
