"""The fixed-rate loop on an injected clock: absolute deadlines, no drift, skipped deadlines."""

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


def test_a_late_start_skips_the_passed_deadlines_and_counts_them():
    clock = SimulatedClock()
    loop = FixedRateLoop(0.002, clock)
    durations = {3: 0.0050, 5: 0.0001, 10: 0.0021, 12: 0.0200}  # clock s the tick's work takes
    lateness, timings = {}, {}

    def step(tick, deadline):
        lateness[tick] = clock.now() - deadline
        clock.advance(durations.get(tick, 0.0005))
        return True

    stats = loop.run(step, max_ticks=30, on_timing=lambda t: timings.setdefault(t.tick, t))
    # tick 3 ends at 6 + 5 = 11 ms: the 8 ms deadline (tick 4) has passed by a whole period, so
    # the loop runs tick 5 (10 ms), 1 ms late, instead of bursting 4 and 5; tick 6 is on time
    assert 4 not in lateness and timings[5].missed == 1
    assert lateness[5] == pytest.approx(0.001)
    assert lateness[6] == 0.0
    # tick 10 ends 0.1 ms after tick 11's deadline: less than a period late, so 11 runs (late)
    assert lateness[11] == pytest.approx(0.0001) and timings[11].missed == 0
    # tick 12 (24 ms) freezes 20 ms, to 44 ms: ticks 13..21 are skipped, 22 runs on time
    assert timings[22].missed == 9 and lateness[22] == pytest.approx(0.0, abs=1e-12)
    assert stats.missed_ticks == 10 and stats.longest_miss == 9
    assert stats.ticks == 20  # 30 deadlines, 10 of them missed
    # overruns (on the clock): ticks 3, 10 and 12 ended after their next deadline
    assert stats.overruns == 3
    assert stats.summary()["missed_ticks"] == 10


def test_skipped_deadlines_count_towards_the_run_length():
    clock = SimulatedClock()
    loop = FixedRateLoop(0.002, clock)
    ran = []

    def step(tick, deadline):
        ran.append(tick)
        if tick == 7:
            clock.advance(0.1)  # past the end of the run
        return True

    stats = loop.run(step, max_ticks=10)
    assert ran == list(range(8)) and stats.missed_ticks == 2


def test_simulated_time_never_overruns_on_the_wall_clock():
    """A slow host makes wall compute long; simulated time has no deadline to miss. The compute
    is still measured and reported."""
    clock = SimulatedClock()
    wall = StepWall()
    loop = FixedRateLoop(0.002, clock, wall_clock=wall)
    compute = itertools.cycle([0.001, 0.003])  # every second tick would miss a real deadline

    def step(tick, deadline):
        wall.now += next(compute)
        return True

    stats = loop.run(step, max_ticks=10)
    assert stats.overruns == 0 and stats.missed_ticks == 0 and stats.ticks == 10
    assert stats.compute_overruns == 5
    summary = stats.summary()
    assert summary["compute_median_ms"] == pytest.approx(2.0)
    assert summary["compute_max_ms"] == pytest.approx(3.0)
    assert summary["compute_overruns"] == 5


def test_step_returning_false_stops_the_loop():
    loop = FixedRateLoop(0.01, SimulatedClock())
    stats = loop.run(lambda tick, deadline: tick < 4)
    assert stats.ticks == 5


@pytest.mark.parametrize("period", [0.0, -0.002, float("nan"), float("inf")])
def test_period_must_be_positive(period):
    with pytest.raises(ValueError, match="period"):
        FixedRateLoop(period, SimulatedClock())
