"""The fixed-rate loop: one tick every ``period`` on absolute deadlines ``t0 + k*period``.

The clock is injected. :class:`SimulatedClock` jumps to each deadline at once (simulated time, as
fast as the machine allows); :class:`MonotonicClock` sleeps to it on the wall clock. Deadlines are
never recomputed from "now", so the schedule does not drift however long a tick takes.

A tick that starts late but before the next deadline runs late. A tick that starts a whole period
late or more (the previous tick overran, or the host froze the process) does not run the deadlines
that have passed: the loop skips ahead to the newest one, counts the deadlines it skipped as missed
ticks and reports them (``TickTiming.missed``, ``LoopStats.missed_ticks``), as ros2_control does
after an overrun. It never bursts ticks to catch up. The tick function sees the tick index it runs
as, so ``(tick - previous tick) * period`` is the time the control blocks integrate over.

Overruns are judged on the loop's clock: in simulated time a tick takes no clock time, so a slow
host never makes a simulated run miss a deadline. Compute time is always measured on the wall clock
(``time.perf_counter``) and reported; ``compute_overruns`` counts ticks whose wall compute alone
exceeded a period, i.e. those that would have missed a real-time deadline.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from crane_hil.clock import Clock


class TickTiming(NamedTuple):
    """Timing of one tick.

    tick: index k; deadline: t0 + k*period (clock s); lateness_s: start - deadline (>= 0, less
    than a period); compute_s: wall seconds the tick's work took; overrun: the work did not finish
    before the next deadline, on the loop's clock; missed: deadlines skipped just before this tick.
    """

    tick: int
    deadline: float
    lateness_s: float
    compute_s: float
    overrun: bool
    missed: int = 0


@dataclass
class LoopStats:
    """Counters over a run; ``summary()`` gives the figures a run reports."""

    period: float
    ticks: int = 0
    overruns: int = 0
    longest_overrun_streak: int = 0
    missed_ticks: int = 0
    longest_miss: int = 0
    compute_overruns: int = 0
    _streak: int = 0
    _compute: list[float] = field(default_factory=list)
    _lateness: list[float] = field(default_factory=list)

    def add(self, timing: TickTiming) -> None:
        self.ticks += 1
        self._compute.append(timing.compute_s)
        self._lateness.append(timing.lateness_s)
        self.missed_ticks += timing.missed
        self.longest_miss = max(self.longest_miss, timing.missed)
        if timing.compute_s > self.period:
            self.compute_overruns += 1
        if timing.overrun:
            self.overruns += 1
            self._streak += 1
            self.longest_overrun_streak = max(self.longest_overrun_streak, self._streak)
        else:
            self._streak = 0

    def compute_times(self) -> np.ndarray:
        """Wall seconds of every tick's work, in tick order (a copy)."""
        return np.array(self._compute)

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
            "missed_ticks": self.missed_ticks,
            "longest_miss": self.longest_miss,
            "compute_overruns": self.compute_overruns,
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
        """Run until ``step`` returns False or the tick index reaches ``max_ticks`` (skipped
        deadlines count towards it: the run keeps its length in time)."""
        clock, period, wall_clock, stats = self.clock, self.period, self.wall_clock, self.stats
        self.t0 = t0 = clock.now()
        tick = 0
        while max_ticks is None or tick < max_ticks:
            deadline = t0 + tick * period  # self.deadline(tick)
            clock.sleep_until(deadline)
            started = clock.now()
            missed = int(math.floor((started - deadline) / period + 1e-9))
            if missed > 0:  # whole periods late: run as the newest deadline that has passed
                if max_ticks is not None and tick + missed >= max_ticks:
                    stats.missed_ticks += max_ticks - tick
                    break
                tick += missed
                deadline = t0 + tick * period
            else:
                missed = 0
            wall_start = wall_clock()
            keep_running = step(tick, deadline)
            compute = wall_clock() - wall_start
            late = started - deadline  # the lateness is max(0.0, late), without the call
            timing = TickTiming(tick, deadline, late if late > 0.0 else 0.0, compute,
                                clock.now() > deadline + period, missed)
            stats.add(timing)
            if on_timing is not None:
                on_timing(timing)
            tick += 1
            if not keep_running:
                break
        return self.stats
