"""The timing policy, in physical time (README "Timing policy").

A run tolerates a host that is late now and then, as libfranka, ros2_control and ROBOTIS's driver
do, and stops only when what it knows about the arm is too old to act on:

* a failed or timed-out read is retried within the tick while the period allows (the Dynamixel
  driver); a tick that still has no fresh state writes nothing (the servos hold the last goal
  current, as they do anyway) and is counted;
* a reply that answers an earlier request (its Realtime Tick is older than the request), or that
  took longer than one period (at least 2 ms), is such a stale state too
  (:mod:`crane_hil.transport.dynamixel.freshness`): the bus answers, too late to control with;
  lasting ``max_state_age`` it stops the run with a release, not torque off;
* deadlines that passed while the host was frozen are skipped, counted and reported
  (:mod:`crane_hil.runtime.loop`); the control blocks integrate over the real interval;
* the run stops (torque off) when the newest valid arm state is older than
  ``safety.max_state_age``. Its default is derived from the Bus Watchdog and stays below it: one
  watchdog unit (20 ms) earlier, so the driver stops the motors itself before the watchdog has to;
* while in contact the age is also bounded by the impulse a blind interval can add at the present
  force: ``age <= safety.max_blind_impulse / |F|`` (1 N*s by default, 10 % of L_index);
* a watchdog trip the motors report is a safety stop of its own (the driver polls register 98).

What the arm can do blind for ``max_state_age`` (:func:`blind_figures`): at the approach speed of
0.25 m/s, 80 ms is 20 mm of travel; at the 57 N the arm can press a stiff hand with, 80 ms adds
4.6 N*s, which the contact bound cuts to 1 N*s (17.5 ms); on the default 0.7 N/mm dummy the peak
force is 7.5 N, so the bound stays at 80 ms (0.6 N*s).
"""

from __future__ import annotations

import math

from crane_hil.errors import ConfigError

#: the Bus Watchdog's unit (ROBOTIS e-manual, address 98), s
WATCHDOG_UNIT_S = 0.020
#: the driver's default Bus Watchdog, s (``run --watchdog-ms``)
DEFAULT_WATCHDOG_S = 0.100
#: the experiment's approach speed (``experiment.speed``), m/s, for the figures below
APPROACH_SPEED = 0.25


def default_max_state_age(watchdog_s: float) -> float:
    """``"auto"``: one watchdog unit below the watchdog time (80 ms at 100 ms), s. With the
    watchdog off (0) it is derived from the default watchdog."""
    watchdog = watchdog_s if watchdog_s > 0 else DEFAULT_WATCHDOG_S
    return watchdog - WATCHDOG_UNIT_S


def resolve_max_state_age(
    value: float | str, period: float, watchdog_s: float, where: str = "defaults"
) -> float:
    """``safety.max_state_age`` in s: ``"auto"`` or a number, validated to be more than two
    periods and less than the Bus Watchdog time (when the watchdog is on). ConfigError (one
    line naming ``where`` the value came from) otherwise."""
    age = default_max_state_age(watchdog_s) if value == "auto" else float(value)
    low = 2.0 * period
    high = watchdog_s if watchdog_s > 0 else math.inf
    if not (math.isfinite(age) and low < age < high):
        allowed = (
            f"more than 2 periods ({low:g} s) and less than the Bus Watchdog ({watchdog_s:g} s)"
            if watchdog_s > 0
            else f"more than 2 periods ({low:g} s)"
        )
        raise ConfigError(f'{where}: safety.max_state_age = {value!r} s: must be {allowed}, or "auto"')
    return age


def state_age_limit(max_state_age: float, max_blind_impulse: float, force_n: float) -> float:
    """The age the newest state may reach at a contact force of ``force_n`` (N), s."""
    if force_n > 0.0 and max_blind_impulse / force_n < max_state_age:
        return max_blind_impulse / force_n
    return max_state_age


def blind_figures(max_state_age: float, force_n: float, speed: float = APPROACH_SPEED) -> dict[str, float]:
    """What the arm can do blind for ``max_state_age`` s: distance at ``speed`` (m) and impulse at
    ``force_n`` (N*s)."""
    return {"distance_m": speed * max_state_age, "impulse_Ns": force_n * max_state_age}


__all__ = [
    "APPROACH_SPEED",
    "DEFAULT_WATCHDOG_S",
    "WATCHDOG_UNIT_S",
    "blind_figures",
    "default_max_state_age",
    "resolve_max_state_age",
    "state_age_limit",
]
