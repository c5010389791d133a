"""The supervisor's per-tick rules, each at its boundary: the quick 'all fine' path must pass
exactly what the detailed rules pass, and every rule must still trip with its reaction and its
message (including when several are broken at once: the first rule in order speaks)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from crane_hil.config import load_config
from crane_hil.config.schema import start_posture_rad
from crane_hil.errors import MotorHardwareError, PortError, SafetyFault
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.runtime.reactions import Reaction
from crane_hil.runtime.session import safety_config
from crane_hil.runtime.supervisor import Supervisor, TickSnapshot
from crane_hil.transport.base import ArmState, WrenchSample

CFG = load_config(None)
MODEL = RobotModel.from_mjcf()
ARM = load_arm_profile("crane_x7")
Q0 = start_posture_rad(CFG)


def supervisor() -> Supervisor:
    return Supervisor(safety_config(CFG), ARM, CFG.loop.period, MODEL)


def state(q=Q0, dq=None, current=None, hardware_error=(0,) * 7, voltage=12.0) -> ArmState:
    return ArmState(
        t=0.0,
        q=q,
        dq=np.zeros(7) if dq is None else dq,
        current=np.zeros(7) if current is None else current,
        hardware_error=hardware_error,
        input_voltage=np.full(7, voltage),
        temperature=np.full(7, 35.0),
    )


def trip(check) -> SafetyFault:
    with pytest.raises(SafetyFault) as caught:
        check()
    return caught.value


def test_a_state_at_the_limits_passes_and_one_ulp_beyond_trips():
    sup = supervisor()
    high, dq_max = sup._q_high.copy(), sup._dq_max.copy()
    q = Q0.copy()
    q[2] = high[2]
    dq = np.zeros(7)
    dq[4] = -dq_max[4]
    sup.check_state(0.0, state(q=q, dq=dq))  # exactly at both limits: fine
    q[2] = np.nextafter(high[2], np.inf)
    sup = supervisor()
    fault = trip(lambda: sup.check_state(0.0, state(q=q)))
    assert sup.reaction is Reaction.HOLD and "J3 at" in str(fault) and "of its limit" in str(fault)
    dq[4] = np.nextafter(-dq_max[4], -np.inf)
    sup = supervisor()
    fault = trip(lambda: sup.check_state(0.0, state(dq=dq)))
    assert sup.reaction is Reaction.HOLD and "J5 at" in str(fault) and "exceeds" in str(fault)


@pytest.mark.parametrize(
    "field, value", [("q", math.nan), ("dq", math.inf), ("current", -math.inf), ("current", math.nan)]
)
def test_a_non_finite_state_is_a_torque_off_before_any_other_rule(field, value):
    values = {"q": Q0.copy(), "dq": np.zeros(7), "current": np.zeros(7)}
    values[field][1] = value
    values["q"][5] = 10.0  # also far beyond a joint limit: the first rule in order speaks
    sup = supervisor()
    fault = trip(lambda: sup.check_state(0.0, state(**values)))
    assert sup.reaction is Reaction.TORQUE_OFF and "non-finite joint state" in str(fault)


def test_hardware_error_and_supply_voltage_trip_with_their_messages():
    # a servo that cut its own torque: the bus answers for the other six, which hold the arm
    sup = supervisor()
    fault = trip(lambda: sup.check_state(0.0, state(hardware_error=(0, 0, 0x20, 0, 0, 0, 0))))
    assert sup.reaction is Reaction.HOLD and "motor hardware error (J3: 0x20)" in str(fault)
    sup = supervisor()
    fault = trip(lambda: sup.check_state(0.0, state(voltage=9.0)))
    assert sup.reaction is Reaction.HOLD and "input voltage 9.0..9.0 V" in str(fault)


@pytest.mark.parametrize(
    ("error", "reaction", "words"),
    [
        (MotorHardwareError("ID 5: write torque_enable=1: hardware error (Alert)"), Reaction.HOLD,
         "motor hardware error (ID 5"),
        (PortError("port failed: gone"), Reaction.TORQUE_OFF, "arm bus failure"),
    ],
)
def test_a_hardware_error_from_the_bus_holds_but_a_port_gone_cuts_the_torque(error, reaction, words):
    sup = supervisor()
    snap = snapshot(1)._replace(sensor=None, error=error)
    fault = trip(lambda: sup.observe(snap))
    assert sup.reaction is reaction and words in str(fault)


def test_a_large_finite_current_is_not_mistaken_for_a_non_finite_one():
    # the quick check's sum of squares overflows; the entry-wise check decides
    sup = supervisor()
    sup.check_state(0.0, state(current=np.full(7, 1e200)))


def command(tau=None, current=None, x_rsp=(0.3, 0.0, 0.2), x_cmd=(0.3, 0.0, 0.2)):
    output = SimpleNamespace(
        tau=np.zeros(7) if tau is None else np.asarray(tau, dtype=float),
        x_rsp=np.asarray(x_rsp, dtype=float),
        x_cmd=np.asarray(x_cmd, dtype=float),
    )
    amps = np.zeros(7) if current is None else np.asarray(current, dtype=float)
    return output, amps


def check_command(sup: Supervisor, output, amps) -> None:
    sup.check_command(0.0, state(), output, amps, np.zeros(7, dtype=bool))


def test_commands_on_the_workspace_box_pass_and_beyond_it_hold():
    low, high = np.array(CFG.safety.workspace_min_m), np.array(CFG.safety.workspace_max_m)
    sup = supervisor()
    for corner in (low, high):
        check_command(sup, *command(x_rsp=corner, x_cmd=corner))
    beyond = high.copy()
    beyond[1] = np.nextafter(high[1], np.inf)
    sup = supervisor()
    fault = trip(lambda: check_command(sup, *command(x_rsp=beyond, x_cmd=beyond)))
    assert sup.reaction is Reaction.HOLD and "outside the workspace box" in str(fault)


def test_non_finite_commands_are_a_torque_off_and_a_far_retreat_a_hold():
    for kwargs, text in (
        ({"tau": [0, 0, math.nan, 0, 0, 0, 0]}, "non-finite command"),
        ({"current": [0, 0, 0, math.inf, 0, 0, 0]}, "non-finite command"),
        ({"x_rsp": (math.nan, 0.0, 0.2)}, "non-finite reshaped command"),
        ({"x_rsp": (0.3, math.inf, 0.2)}, "non-finite reshaped command"),
    ):
        sup = supervisor()
        fault = trip(lambda sup=sup, kw=kwargs: check_command(sup, *command(**kw)))
        assert sup.reaction is Reaction.TORQUE_OFF and text in str(fault), kwargs
    retreat = CFG.safety.max_retreat_m
    sup = supervisor()
    check_command(sup, *command(x_rsp=(0.3, 0.0, 0.2 + retreat * 0.999)))
    fault = trip(lambda: check_command(sup, *command(x_rsp=(0.3, 0.0, 0.2 + retreat * 1.01))))
    assert sup.reaction is Reaction.HOLD and "away from the command" in str(fault)


def snapshot(tick: int, force=(0.0, 0.0, -1.0), saturated=(False,) * 6, raw=None) -> TickSnapshot:
    sample = WrenchSample(
        t=tick * CFG.loop.period,
        force=np.asarray(force, dtype=float),
        torque=np.zeros(3),
        saturated=saturated,
        raw=tuple(range(tick, tick + 6)) if raw is None else raw,
    )
    return TickSnapshot(
        t=sample.t,
        tick=tick,
        state=None,
        output=None,
        current=None,
        saturated=None,
        sensor=sample,
        timing=None,
    )


def test_sensor_samples_non_finite_or_saturated_release():
    sup = supervisor()
    sup.observe(snapshot(1))
    with np.errstate(over="ignore"):  # |F| itself overflows to inf (a limit, not a trip)
        sup.observe(snapshot(2, force=(1e308, 1e308, 0.0)))  # finite; the quick sum overflows
    fault = trip(lambda: sup.observe(snapshot(3, force=(0.0, math.nan, 0.0))))
    assert sup.reaction is Reaction.RELEASE and "non-finite force sensor sample" in str(fault)
    sup = supervisor()
    fault = trip(lambda: sup.observe(snapshot(1, saturated=(False, False, True, False, False, True))))
    assert sup.reaction is Reaction.RELEASE and "saturated on Fz, Mz" in str(fault)


def test_a_non_finite_sensor_torque_releases_and_a_large_finite_one_does_not():
    def observe(sup, tick, torque):
        snap = snapshot(tick)
        sample = WrenchSample(
            t=snap.t, force=np.zeros(3), torque=np.asarray(torque, dtype=float), raw=snap.sensor.raw
        )
        sup.observe(snap._replace(sensor=sample))

    sup = supervisor()
    with np.errstate(over="ignore"):
        observe(sup, 1, (1e200, -1e200, 0.0))  # finite; its sum of squares overflows
    for torque in ((0.0, 0.0, math.inf), (math.nan, 0.0, 0.0)):
        sup = supervisor()
        fault = trip(lambda sup=sup, torque=torque: observe(sup, 1, torque))
        assert sup.reaction is Reaction.RELEASE and "non-finite force sensor sample" in str(fault)


def test_the_state_age_bound_uses_the_newest_sample_force_or_f_hat_without_a_sensor():
    sup = supervisor()
    sup.observe(snapshot(1, force=(0.0, 3.0, -4.0)))  # |F| = 5 N: 1 N*s / 5 N = 200 ms > 80 ms
    assert sup.present_force == 5.0
    sup.check_state_age(0.1, 0.079)
    sup.observe(snapshot(2, force=(0.0, 30.0, -40.0)))  # 50 N: the bound is 20 ms
    fault = trip(lambda: sup.check_state_age(0.1, 0.021, bus_answers=True))
    assert "limit 20.0 ms: 1 N*s at the present 50.0 N" in str(fault)
    assert sup.reaction is Reaction.RELEASE
    blind = Supervisor(safety_config(CFG), ARM, CFG.loop.period, MODEL, has_sensor=False)
    output = SimpleNamespace(tau=np.zeros(7), x=np.zeros(3), F_hat=np.array([0.0, 0.0, -25.0, 1.0, 1.0, 1.0]))
    blind.observe_tick(0.002, 1, None, output, None, None, None)
    assert blind.present_force == 25.0  # |F̂| of the force axes
    fault = trip(lambda: blind.check_state_age(0.1, 0.041))
    assert "limit 40.0 ms: 1 N*s at the present 25.0 N" in str(fault)
    assert blind.reaction is Reaction.TORQUE_OFF


def test_a_dead_arm_bus_is_not_blamed_on_the_force_sensor():
    """Ticks whose arm read fails never read the sensor: the run stops on the arm state's age
    (torque off: the bus does not answer), not on a 'stale force sensor' release."""
    from crane_hil.errors import BusTimeoutError

    sup = supervisor()
    period = CFG.loop.period
    sup.observe(snapshot(1))
    for tick in (2, 3, 4):  # the arm read fine; the sensor's next record not in yet
        sup.observe(snapshot(tick)._replace(sensor=None))
    last_good = 4 * period  # then the arm bus dies
    tick = 5
    with pytest.raises(SafetyFault) as caught:
        while tick < 200:
            t = tick * period
            sup.check_state_age(t, t - last_good)  # what the loop does when a read fails
            sup.observe(snapshot(tick)._replace(sensor=None, error=BusTimeoutError("no reply")))
            tick += 1
    assert "newest valid arm state is" in str(caught.value)
    assert sup.reaction is Reaction.TORQUE_OFF
