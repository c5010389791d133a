"""The timing policy in physical time (crane_hil.runtime.timing), on the simulated bus and clock:
skipped deadlines leave the experiment's outcome unchanged, short blind intervals are ridden out,
long ones stop the run, and safety.max_state_age is validated."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from crane_hil.clock import SimulatedClock
from crane_hil.config import load_config
from crane_hil.config.schema import SafetyConfig
from crane_hil.errors import ConfigError, SafetyFault
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.session import sim_session
from crane_hil.runtime.supervisor import Supervisor
from crane_hil.runtime.timing import resolve_max_state_age, state_age_limit
from crane_hil.transport.sim import SimFaults

CLI = [sys.executable, "-m", "crane_hil"]
PERIOD = 0.002


class SkippingClock(SimulatedClock):
    """Simulated time that wakes ``late`` s after every ``every``-th deadline (a host that is late
    now and then), so the loop skips deadlines; the plant runs on through them."""

    def __init__(self, every: int, late: float) -> None:
        super().__init__()
        self.every, self.late, self.calls = every, late, 0

    def sleep_until(self, deadline: float) -> None:
        super().sleep_until(deadline)
        self.calls += 1
        if self.calls % self.every == 0:
            self.advance(self.late)


def _run(faults: SimFaults | None = None, clock: SimulatedClock | None = None, **overrides):
    cfg = load_config(None, env={}, overrides={"experiment.duration": 8.0, **overrides})
    session = sim_session(cfg, faults=faults)
    if clock is not None:
        session.clock = session.bus.clock = session.sensor.clock = clock
    experiment = ClampExperiment(session, cfg.experiment.duration)
    impulse, forces = [], []
    read = session.sensor.read

    def recording_read():
        impulse.append(experiment.L_meas[2])  # after the previous tick's integration
        sample = read()
        forces.append((session.clock.now(), float(np.linalg.norm(sample.force))))
        return sample

    session.sensor.read = recording_read
    experiment.run()
    forces = np.array(forces)
    # |F| over 6-8 s, averaged over 50 records (the sensor's one count of noise is 0.04 N)
    late = forces[forces[:, 0] >= 6.0, 1]
    released = np.convolve(late, np.ones(50) / 50, mode="valid")
    return experiment, float(np.max(np.abs(impulse))), float(np.max(released))


@pytest.fixture(scope="module")
def reference():
    return _run()


def test_skipped_ticks_give_the_same_impulse_and_release(reference):
    """Every 97th deadline the host wakes 9 ms late (4 deadlines skipped), about 40 times in 8 s,
    also during the press and the release. Tolerance: 0.2 N*s on the peak impulse (2 % of L_index;
    measured 0.04), and the arm lets go (|F| < 0.2 N over 6-8 s)."""
    _, impulse_ref, released_ref = reference
    experiment, impulse, released = _run(clock=SkippingClock(every=97, late=0.009))
    stats = experiment.result.loop_stats
    assert stats["missed_ticks"] >= 35 * 4 and stats["longest_miss"] == 4
    assert experiment.result.fault is None
    assert impulse == pytest.approx(impulse_ref, abs=0.2)
    assert 9.0 <= impulse <= 11.0
    assert released < 0.2 and released_ref < 0.2


def test_a_freeze_shorter_than_max_state_age_is_ridden_out(reference):
    """19.5 ms frozen in the middle of the press (4.2 s): the run completes and releases."""
    experiment, impulse, released = _run(SimFaults(freeze=(4.2, 0.0195)))
    assert experiment.result.fault is None
    assert experiment.result.loop_stats["longest_miss"] == 8  # deadlines 4.202..4.216 s
    assert impulse == pytest.approx(reference[1], abs=0.2) and released < 0.2


def test_a_few_lost_replies_write_nothing_and_are_counted():
    """10 lost reads (5 ticks with every retry lost, 10 ms): no stop; the ticks wrote nothing."""
    experiment, _, released = _run(SimFaults(bus_drop_reads=(1.5, 10)))
    assert experiment.result.fault is None
    assert experiment.result.loop_stats["stale_ticks"] == 5
    assert released < 0.2


def test_every_tick_longer_than_the_period_still_completes():
    """A host too slow for 2 ms (every read 2.1 ms from 1.5 s on) skips deadlines instead of
    stopping; the control blocks integrate over the real intervals and the arm still lets go."""
    experiment, impulse, released = _run(SimFaults(stall=(1.5, 0.0021)))
    assert experiment.result.fault is None
    assert experiment.result.loop_stats["missed_ticks"] > 100
    assert 9.0 <= impulse <= 11.0 and released < 0.2


def test_a_freeze_longer_than_max_state_age_stops_with_a_release():
    """The state is fresh again after the freeze, but the arm was blind too long (the watchdog
    may have tripped): a release, not commanding on. A bus that stops answering is torque-off
    (the bus-dead bench row)."""
    with pytest.raises(SafetyFault, match="state is 10[0-9].[0-9] ms old.*reaction: release"):
        _run(SimFaults(freeze=(1.5, 0.100)))


def test_in_contact_the_age_is_bounded_by_the_blind_impulse():
    # 1 N*s at 57 N (a stiff hand at the arm's current limits): 17.5 ms; at 7.5 N: 80 ms
    assert state_age_limit(0.080, 1.0, 57.0) == pytest.approx(1.0 / 57.0)
    assert state_age_limit(0.080, 1.0, 7.5) == 0.080
    assert state_age_limit(0.080, 1.0, 0.0) == 0.080
    supervisor = Supervisor(SafetyConfig(max_state_age=0.080, max_blind_impulse=1.0), None, PERIOD, _Limits())
    supervisor.check_state_age(1.0, 0.060, 7.5)  # no contact bound at 7.5 N
    with pytest.raises(SafetyFault, match=r"20.0 ms old \(limit 17.5 ms: 1 N\*s at the present 57.0 N"):
        supervisor.check_state_age(1.0, 0.020, 57.0)
    assert supervisor.reaction.value == "torque-off"


class _Limits:
    q_lower = np.full(7, -3.0)
    q_upper = np.full(7, 3.0)
    velocity_limit = np.full(7, 5.0)


def test_max_state_age_default_is_below_the_watchdog_and_validated():
    assert resolve_max_state_age("auto", PERIOD, 0.100) == pytest.approx(0.080)
    assert resolve_max_state_age("auto", PERIOD, 0.220) == pytest.approx(0.200)
    assert resolve_max_state_age(0.05, PERIOD, 0.100) == 0.05
    for bad in (0.004, 0.001, 0.1, 0.5):
        with pytest.raises(ConfigError, match="more than 2 periods .0.004 s. and less than the Bus"):
            resolve_max_state_age(bad, PERIOD, 0.100, "command line")


@pytest.mark.parametrize(
    "args, env, message",
    [
        (["--max-state-age", "0.001"], {}, "command line: safety.max_state_age = 0.001 s: must be"),
        (["--max-state-age", "0.1"], {}, "less than the Bus Watchdog (0.1 s)"),
        (["--max-state-age", "soon"], {}, "--max-state-age must be a finite number > 0, got 'soon'"),
        ([], {"CRANE_HIL_SAFETY_MAX_STATE_AGE": "-1"}, "safety.max_state_age"),
        ([], {"CRANE_HIL_SAFETY_OVERRUN_STREAK": "20"}, "overrun_streak"),
    ],
)
def test_a_bad_max_state_age_or_key_exits_2_with_one_line(args, env, message, tmp_path):
    import os

    done = subprocess.run(
        CLI + ["run", "--sim", "--duration", "0.1", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, **env},
    )
    assert done.returncode == 2, done.stderr
    assert message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def _baseline(strategy: str, clock: SimulatedClock | None = None):
    experiment, impulse, released = _run(
        clock=clock, **{"control.pattern": "II", "control.strategy": strategy})
    reaction = experiment.controller.reaction
    assert experiment.result.fault is None and reaction.detected
    return experiment, impulse, released, reaction.since_detection


def test_a_baseline_reflex_with_skipped_ticks_releases_as_without():
    """The baselines' residual and retreat integrate over the real intervals too: with the host
    late as above, the reflex detects the press within one skip (5 periods, 10 ms) of the steady
    run, retreats the same way and lets go. Tolerance on the impulse as above (0.2 N*s)."""
    _, impulse_ref, released_ref, reacting_ref = _baseline("residual-reflex")
    experiment, impulse, released, reacting = _baseline(
        "residual-reflex", SkippingClock(every=97, late=0.009))
    assert experiment.result.loop_stats["missed_ticks"] >= 35 * 4
    assert reacting == pytest.approx(reacting_ref, abs=0.010)
    assert impulse == pytest.approx(impulse_ref, abs=0.2)
    assert released < 0.2 and released_ref < 0.2


def test_a_baseline_stop_with_skipped_ticks_holds_as_without():
    """The stop holds the pose of detection and keeps pressing (its point: a stop keeps a clamped
    hand clamped), so its impulse grows with the held force for the rest of the run; compare what
    does not: the detection time, within one skip (10 ms), and the held force, within what the
    command travels in that time (2.5 mm at 0.25 m/s on the 0.7 N/mm dummy: 1.75 N)."""
    _, _, held_ref, reacting_ref = _baseline("residual-stop")
    experiment, _, held, reacting = _baseline("residual-stop", SkippingClock(every=97, late=0.009))
    assert experiment.result.loop_stats["missed_ticks"] >= 35 * 4
    assert reacting == pytest.approx(reacting_ref, abs=0.010)
    assert held_ref > 1.0 and held == pytest.approx(held_ref, abs=1.75)
