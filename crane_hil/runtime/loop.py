"""The fixed-rate loop: one tick every ``period`` on absolute deadlines ``t0 + k*period``.

The clock is injected. :class:`SimulatedClock` jumps to each deadline at once (simulated time, as
fast as the machine allows); :class:`MonotonicClock` sleeps to it on the wall clock. Deadlines are
never recomputed from "now", so the schedule does not drift however long a tick takes; a tick that
starts late is counted, reported and left to the safety supervisor: the loop itself never skips or
bursts ticks to catch up.

Compute time is always measured on the wall clock (``time.perf_counter``), also in simulated time,
so a simulated run reports whether its ticks would have met a real-time deadline.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from crane_hil.clock import Clock


@dataclass(frozen=True)
class TickTiming:
    """Timing of one tick.

    tick: index k; deadline: t0 + k*period (clock s); lateness_s: start - deadline (>= 0);
    compute_s: wall seconds the tick's work took; overrun: the work did not finish before the next
    deadline (on the clock, or on the wall clock in simulated time).
    """

    tick: int
    deadline: float
    lateness_s: float
    compute_s: float
    overrun: bool


@dataclass
class LoopStats:
    """Counters over a run; ``summary()`` gives the figures a run reports."""

    period: float
    ticks: int = 0
    overruns: int = 0
    longest_overrun_streak: int = 0
    _streak: int = 0
    _compute: list[float] = field(default_factory=list)
    _lateness: list[float] = field(default_factory=list)

    def add(self, timing: TickTiming) -> None:
        self.ticks += 1
        self._compute.append(timing.compute_s)
        self._lateness.append(timing.lateness_s)
        if timing.overrun:
            self.overruns += 1
            self._streak += 1
            self.longest_overrun_streak = max(self.longest_overrun_streak, self._streak)
        else:
            self._streak = 0

    @property
    def overrun_streak(self) -> int:
        """Consecutive overruns up to the latest tick."""
        return self._streak

    def summary(self) -> dict[str, float | int]:
        compute = np.asarray(self._compute) if self._compute else np.zeros(1)
        lateness = np.asarray(self._lateness) if self._lateness else np.zeros(1)
        return {
            "period_s": self.period,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "longest_overrun_streak": self.longest_overrun_streak,
            "compute_median_ms": float(np.median(compute) * 1e3),
            "compute_p99_ms": float(np.percentile(compute, 99) * 1e3),
            "compute_max_ms": float(compute.max() * 1e3),
            "lateness_p99_ms": float(np.percentile(lateness, 99) * 1e3),
            "lateness_max_ms": float(lateness.max() * 1e3),
        }


#: a tick's work: ``step(tick, deadline) -> keep_running``
TickFunction = Callable[[int, float], bool]


class FixedRateLoop:
    """Runs ``step`` once per period on absolute deadlines of ``clock``.

    ``on_timing(timing)`` (optional) sees each tick's timing right after it ran, e.g. to record it
    or to let a supervisor count overruns.
    """

    def __init__(
        self, period: float, clock: Clock, wall_clock: Callable[[], float] = time.perf_counter
    ) -> None:
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be a positive number of seconds, got {period!r}")
        self.period = float(period)
        self.clock = clock
        self.wall_clock = wall_clock
        self.stats = LoopStats(period=self.period)
        self.t0: float | None = None

    def deadline(self, tick: int) -> float:
        """Absolute deadline of tick ``tick``: t0 + tick*period (never accumulated)."""
        assert self.t0 is not None, "the loop has not started"
        return self.t0 + tick * self.period

    def run(
        self,
        step: TickFunction,
        max_ticks: int | None = None,
        on_timing: Callable[[TickTiming], None] | None = None,
    ) -> LoopStats:
        """Run until ``step`` returns False or ``max_ticks`` ticks have run."""
        self.t0 = self.clock.now()
        tick = 0
        while max_ticks is None or tick < max_ticks:
            deadline = self.deadline(tick)
            self.clock.sleep_until(deadline)
            started = self.clock.now()
            wall_start = self.wall_clock()
            keep_running = step(tick, deadline)
            compute = self.wall_clock() - wall_start
            finished = max(self.clock.now(), started + compute)
            timing = TickTiming(
                tick=tick,
                deadline=deadline,
                lateness_s=max(0.0, started - deadline),
                compute_s=compute,
                overrun=finished > deadline + self.period,
            )
            self.stats.add(timing)
            if on_timing is not None:
                on_timing(timing)
            tick += 1
            if not keep_running:
                break
        return self.stats
