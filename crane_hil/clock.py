"""Time sources, shared by the transports and the runtime.

:class:`SimulatedClock` jumps to each deadline at once (simulated time, as fast as the machine
allows); :class:`MonotonicClock` sleeps to it on the wall clock. A room that is given a clock takes
all its time from it.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Time source of the loop, in seconds."""

    def now(self) -> float: ...

    def sleep_until(self, deadline: float) -> None: ...


class SimulatedClock:
    """Simulated time: ``sleep_until`` advances time to the deadline instantly."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        return self._now

    def sleep_until(self, deadline: float) -> None:
        if deadline > self._now:
            self._now = float(deadline)

    def advance(self, seconds: float) -> None:
        """Let time pass (tests use this to model a tick that takes clock time)."""
        self._now += float(seconds)


class MonotonicClock:
    """Wall time on ``time.monotonic``: sleep to just before the deadline, then spin.

    Sleeping all the way wakes 50-250 us late on a stock kernel; spinning all the way burns a core
    (and is throttled under SCHED_FIFO). The hybrid keeps the spin to ``spin_s`` (facts:
    safety-anchors.md section 5.2).
    """

    def __init__(self, spin_s: float = 200e-6) -> None:
        self.spin_s = float(spin_s)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.monotonic() < deadline:
            pass


__all__ = ["Clock", "MonotonicClock", "SimulatedClock"]
