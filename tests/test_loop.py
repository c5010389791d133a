"""The fixed-rate loop on an injected clock: absolute deadlines, no drift, overrun counting."""

import itertools

import pytest

from crane_hil.clock import SimulatedClock
from crane_hil.runtime.loop import FixedRateLoop


class StepWall:
    """A fake wall clock that each tick's step function advances by a chosen compute time."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_deadlines_are_absolute_and_do_not_drift():
    clock = SimulatedClock(start=5.0)
    loop = FixedRateLoop(0.002, clock)
    starts = []

    def step(tick, deadline):
        starts.append((tick, deadline, clock.now()))
        clock.advance(0.0007)  # each tick takes 0.7 ms of clock time
        return True

    loop.run(step, max_ticks=10_000)
    # tick k starts exactly at t0 + k*dt, after 10 000 ticks too (no accumulated error)
    for tick, deadline, started in starts:
        assert deadline == 5.0 + tick * 0.002
        assert started == deadline
    assert loop.stats.overruns == 0
    assert loop.stats.ticks == 10_000


def test_late_ticks_keep_their_schedule_and_are_counted():
    clock = SimulatedClock()
    loop = FixedRateLoop(0.002, clock)
    durations = {3: 0.0050, 4: 0.0001, 10: 0.0021}  # clock seconds the tick's work takes
    lateness = {}

    def step(tick, deadline):
        lateness[tick] = clock.now() - deadline
        clock.advance(durations.get(tick, 0.0005))
        return True

    stats = loop.run(step, max_ticks=20)
    # tick 3 ends at 6 ms + 5 ms = 11 ms: ticks 4 and 5 (deadlines 8 and 10 ms) start late, tick 6
    # (12 ms) is back on time because the schedule is absolute
    assert lateness[4] == pytest.approx(0.011 - 0.008)
    assert lateness[5] == pytest.approx(0.0111 - 0.010)
    assert lateness[6] == 0.0
    # overruns: tick 3 (ends 11 ms > 8 ms), tick 4 (ends 11.1 > 10), tick 10 (ends 22.1 > 22)
    assert stats.overruns == 3
    assert stats.longest_overrun_streak == 2


def test_simulated_time_overrun_uses_wall_compute_time():
    clock = SimulatedClock()
    wall = StepWall()
    loop = FixedRateLoop(0.002, clock, wall_clock=wall)
    compute = itertools.cycle([0.001, 0.003])  # every second tick would miss a real deadline

    def step(tick, deadline):
        wall.now += next(compute)
        return True

    stats = loop.run(step, max_ticks=10)
    assert stats.overruns == 5
    summary = stats.summary()
    assert summary["compute_median_ms"] == pytest.approx(2.0)
    assert summary["compute_max_ms"] == pytest.approx(3.0)


def test_step_returning_false_stops_the_loop():
    loop = FixedRateLoop(0.01, SimulatedClock())
    stats = loop.run(lambda tick, deadline: tick < 4)
    assert stats.ticks == 5


@pytest.mark.parametrize("period", [0.0, -0.002, float("nan"), float("inf")])
def test_period_must_be_positive(period):
    with pytest.raises(ValueError, match="period"):
        FixedRateLoop(period, SimulatedClock())
