"""The servos' own position modes: the law against its closed form, what a mode change resets,
the Bus Watchdog per mode, and the driver's hand-over burst against the byte-level emulator in
lock-step (the plant moves only when the test steps it: nothing here depends on scheduling)."""

from __future__ import annotations

import numpy as np
import pytest
from waits import REPLY_WAIT_MS, REPLY_WAIT_S

from crane_hil.config import load_config
from crane_hil.emulator.dxl_bus import DynamixelBusEmulator
from crane_hil.emulator.dxl_motor import DxlMotor
from crane_hil.errors import TransportError
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import load_arm_profile, load_motor_profile
from crane_hil.runtime.stopping import hold_for
from crane_hil.sim.servo import FULL_PWM, Drive, PositionRegisters, PositionServo
from crane_hil.transport.dynamixel.bus import DynamixelArmBus

ARM = load_arm_profile("crane_x7")
#: the emulator answers from a thread of this process: every transaction waits as long as a late
#: reply can take (tests/waits.py), and the period holds the driver's two read attempts
WAITS = {"timeout_margin_ms": REPLY_WAIT_MS, "config_timeout_ms": REPLY_WAIT_MS,
         "period": 2.4 * REPLY_WAIT_S}
#: against the emulator in lock-step, whose Realtime Tick runs on plant time: no reply is judged
STEPPED = {**WAITS, "check_replies": False}
XM430 = load_motor_profile("xm430_w350")


def _regs(mode=5, goal=2148.0, p=800, i=0, d=0, current=1193, pwm=885, speed=0):
    return PositionRegisters(
        mode=mode,
        goal_position=goal,
        p_gain=p,
        i_gain=i,
        d_gain=d,
        goal_current=current,
        goal_pwm=pwm,
        profile_velocity=speed,
    )


def test_current_based_position_law_is_p_over_128_current_lsb_per_pulse_and_goal_current_limits():
    servo = PositionServo(Drive.of(XM430))
    servo.start(2048.0)
    tau = servo.torque(_regs(goal=2148.0), 2048.0, 0.0)  # 100 pulses of error, P = 800
    assert tau == pytest.approx(800 / 128 * 100 * 0.00269 * 1.783)
    servo.start(2048.0)
    assert servo.torque(_regs(goal=2148.0, current=100), 2048.0, 0.0) == pytest.approx(
        100 * 0.00269 * 1.783
    )  # 625 LSB asked, Goal Current 100 allows 100
    # the stiffness the profile states is the same law
    assert XM430.position_stiffness(800) == pytest.approx(800 / 128 * 0.00269 * 1.783 * 4096 / (2 * np.pi))


def test_position_mode_law_is_a_pwm_duty_on_a_dc_motor_limited_by_goal_pwm():
    servo = PositionServo(Drive.of(XM430))
    servo.start(2048.0)
    w0 = 46 * 2 * np.pi / 60
    tau = servo.torque(_regs(mode=3, goal=2148.0, pwm=300), 2048.0, 1.0)  # duty 625 -> 300
    assert tau == pytest.approx(4.1 * (300 / FULL_PWM - 1.0 / w0))


def test_profile_velocity_moves_the_trajectory_at_its_speed():
    servo = PositionServo(Drive.of(XM430))
    servo.start(2048.0)
    speed = 10  # LSB of 0.229 rpm
    for _ in range(100):  # 0.1 s at 1 ms
        servo.torque(_regs(goal=4000.0, speed=speed), 2048.0, 0.0)
    expected = speed * XM430.velocity_unit_rad_s / XM430.position_unit_rad * 0.1
    assert servo.trajectory - 2048.0 == pytest.approx(expected)


def test_a_mode_change_resets_profile_gains_and_goal_current_and_pwm():
    motor = DxlMotor(XM430, 2, drive=Drive.of(XM430))
    regs = XM430.registers
    for name, value in (
        ("profile_velocity", 50),
        ("profile_acceleration", 20),
        ("position_p_gain", 100),
        ("position_d_gain", 40),
        ("goal_current", 200),
        ("goal_pwm", 300),
    ):
        address = regs[name].address
        assert motor.write(address, value.to_bytes(regs[name].size, "little")) == 0
    assert motor.write(regs["operating_mode"].address, bytes((5,))) == 0
    assert motor.value("profile_velocity") == motor.value("profile_acceleration") == 0
    assert motor.value("position_p_gain") == 800 and motor.value("position_d_gain") == 0
    assert motor.value("goal_current") == 1193 and motor.value("goal_pwm") == 885


@pytest.mark.parametrize(("mode", "limp"), [(0, True), (5, False), (3, False)])
def test_watchdog_trip_makes_current_mode_limp_and_position_modes_brake(mode, limp):
    motor = DxlMotor(XM430, 2, drive=Drive.of(XM430))
    regs = XM430.registers
    motor.write(regs["operating_mode"].address, bytes((mode,)))
    motor.write(regs["goal_current"].address, (300).to_bytes(2, "little"))
    motor.write(regs["goal_position"].address, (2100).to_bytes(4, "little"))
    motor.write(regs["bus_watchdog"].address, bytes((5,)))  # 100 ms
    motor.heard_instruction(0.0)
    motor.write(regs["torque_enable"].address, bytes((1,)))
    motor.servo.trajectory = 2090.0  # the profile is on its way to 2100
    motor.update_clock(0.2)
    assert motor.watchdog_tripped and motor.torque_on
    if limp:
        assert motor.effective_goal_current() == 0
    else:
        assert motor.holds_position and motor.value("goal_position") == 2090  # stops there


@pytest.fixture
def lockstep():
    from crane_hil.sim.plant import MujocoClampPlant

    emu = DynamixelBusEmulator(MujocoClampPlant(), lockstep=True)
    emu.start()
    yield emu
    emu.stop()
    assert emu.error is None


def _step(emu, seconds: float):
    """Advance the plant ``seconds`` (the emulator's clock follows it, so its watchdogs run)."""
    plant = emu.plant
    for _ in range(int(round(seconds / 0.01))):
        with plant.lock:
            plant.advance_to(plant.time + 0.01)
        emu._idle()


def _gravity_hold(bus, model):
    state = bus.read_state()
    amps, _ = ARM.torque_to_current(model.terms(state.q, state.dq).gravity)
    bus.start_current_control(amps)
    return bus.read_state()


@pytest.mark.parametrize("every", [2, 3, 10])
def test_a_motor_that_misses_writes_gets_the_hand_over_again_and_holds(lockstep, every):
    """J3 answers but misses every ``every``-th write meant for it (a line that loses packets
    toward it): the read back finds it half switched, so it alone gets the whole burst again,
    each write three times, and holds; the stop does not cut the power of an arm the servos can
    hold for one lost packet."""
    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    emu.inject("deaf", dxl_id=4, every=every)
    bus.hold_position(hold_for(model, ARM, cfg.stop, state.q))
    assert emu.stats["writes_missed"] > 0 and bus.stats["hold_resends"] >= 1
    assert all(m.operating_mode == 5 and m.torque_on and m.holds_position for m in emu.motors.values())
    j3 = emu.motors[4]
    assert abs(j3.value("goal_position") - j3.value("present_position")) < 20
    bus.close()


@pytest.mark.parametrize("every", [2, 3])
def test_a_motor_that_misses_writes_gets_the_switch_back_to_current_again(lockstep, every):
    """The same line at the start of the next run: the held arm goes back to current control,
    and the motor the read back finds still in mode 5 (or torque off) gets the switch again."""
    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    bus.hold_position(hold_for(model, ARM, cfg.stop, state.q))
    emu.inject("deaf", dxl_id=4, every=every)
    amps, _ = ARM.torque_to_current(model.terms(state.q, state.dq).gravity)
    bus.start_current_control(amps)
    assert emu.stats["writes_missed"] > 0 and bus.stats["hold_resends"] >= 1
    assert all(m.operating_mode == 0 and m.torque_on for m in emu.motors.values())
    # its first goal too: the mode change had set Goal Current to Current Limit, full current
    assert [emu.motors[i].value("goal_current") for i in ARM.ids] == ARM.current_to_counts(amps).tolist()
    bus.close()


def test_a_held_motor_that_misses_its_new_goal_gets_it_again_without_letting_go(lockstep):
    """A held arm moved to a new goal (a back-off, park rest): J3 misses the goal write; the
    resend is the goal burst alone, without the mode change, so J3 holds throughout."""
    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    bus.hold_position(hold_for(model, ARM, cfg.stop, state.q))
    emu.inject("deaf", dxl_id=4, every=2)
    emu.write_log.clear()
    q_goal = np.array(state.q) + np.deg2rad([0, 0, 3, 0, 0, 0, 0])
    bus.hold_position(hold_for(model, ARM, cfg.stop, q_goal, speed_rad_s=0.2))
    assert bus.stats["hold_resends"] == 1
    torque = ARM.registers.torque_enable.address
    assert not [e for e in emu.write_log if e[2] == torque]  # no torque off, no torque on
    j3 = emu.motors[4]
    goal = ARM.q_to_counts(q_goal)[2]
    assert j3.operating_mode == 5 and j3.torque_on and abs(j3.value("goal_position") - goal) < 20
    bus.close()


def test_a_motor_that_takes_no_write_fails_the_hand_over_naming_it(lockstep):
    """A motor that answers reads but takes none of the writes: after three bursts the hold
    gives up and names it (the stop then cuts the power: nothing else reaches that motor)."""
    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    emu.inject("deaf", dxl_id=4, every=1)
    with pytest.raises(TransportError, match="did not take on J3 after 3 bursts"):
        bus.hold_position(hold_for(model, ARM, cfg.stop, state.q))
    assert bus.stats["hold_resends"] == 2
    emu.clear_faults()
    bus.close()


def test_hand_over_is_one_burst_of_writes_and_the_arm_stays_held_after_the_driver(lockstep):
    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    q_before = emu.plant.joint_positions()
    emu.write_log.clear()
    bus.hold_position(hold_for(model, ARM, cfg.stop, state.q))
    log = list(emu.write_log)
    torque = ARM.joints[0].motor.registers["torque_enable"].address
    off = next(k for k, e in enumerate(log) if e[2] == torque and e[3] == b"\x00")
    on = next(k for k, e in enumerate(log) if e[2] == torque and e[3] == b"\x01")
    # between torque off and torque on only the burst's writes: the watchdog cleared (after
    # torque off: a tripped motor's last goal must not act again), mode, gains, profile, goals
    written = {e[2] for e in log[off:on]}
    names = {ARM.joints[0].motor.registers.at(a).name for a in written}
    assert names == {
        "torque_enable",
        "bus_watchdog",
        "operating_mode",
        "position_p_gain",
        "position_i_gain",
        "position_d_gain",
        "profile_acceleration",
        "profile_velocity",
        "goal_current",
        "goal_position",
    }
    assert np.rad2deg(np.abs(emu.plant.joint_positions() - q_before)).max() < 0.1
    assert all(m.operating_mode == 5 and m.torque_on for m in emu.motors.values())
    assert all(s.operating_mode == 5 and s.torque_enabled and s.watchdog == 5 for s in bus.status())
    bus.close()  # the driver goes away: the watchdog trips 100 ms later and the servos brake
    q_held = emu.plant.joint_positions()
    _step(emu, 3.0)
    assert all(m.watchdog_tripped and m.holds_position for m in emu.motors.values())
    travel = np.rad2deg(np.abs(emu.plant.joint_positions() - q_held))
    assert travel[[1, 3]].max() < 2.0
    assert np.linalg.norm(emu.plant.contact_force()) < 1.0

    # the next run finds the arm held and takes it back to current mode without a drop
    bus2 = DynamixelArmBus(emu.path, **STEPPED)
    bus2.open()
    assert bus2.held and all(m.torque_on for m in emu.motors.values())
    state = bus2.read_state()
    amps, _ = ARM.torque_to_current(model.terms(state.q, state.dq).gravity)
    emu.write_log.clear()
    bus2.start_current_control(amps)
    log = list(emu.write_log)
    goal = ARM.joints[0].motor.registers["goal_current"].address
    order = [e[2] for e in log]
    first_on = next(k for k, e in enumerate(log) if e[2] == torque and e[3] == b"\x01")
    assert goal in order[:first_on]  # the goal current is in place before torque comes back
    assert all(m.operating_mode == 0 and m.torque_on for m in emu.motors.values())
    bus2.disable_torque()
    bus2.close()


def test_a_hold_far_from_the_present_posture_needs_a_profile_velocity(lockstep):
    from crane_hil.errors import TransportError

    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    with pytest.raises(TransportError, match="without a profile velocity"):
        bus.hold_position(hold_for(model, ARM, cfg.stop, state.q + np.deg2rad(20.0)))
    bus.close()


def test_a_tripped_arm_is_restarted_or_handed_over_with_torque_off_before_the_trip_is_cleared(lockstep):
    """The host went silent past the watchdog in current control: the driver finds the trip
    (poll_watchdog), refuses goal writes, and both ways back clear the trip only with torque off,
    so no goal from before the trip acts again; the hand-over says what it found."""
    from crane_hil.errors import WatchdogTrippedError

    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, watchdog_ms=100, **STEPPED)
    bus.open()
    _gravity_hold(bus, model)
    _step(emu, 0.3)  # silent for 300 ms: every watchdog trips, the arm goes limp
    assert all(m.watchdog_tripped for m in emu.motors.values())
    assert bus.poll_watchdog() and bus.watchdog_tripped
    state = bus.read_state()  # the bus answers: the posture to hold is read
    with pytest.raises(WatchdogTrippedError):
        bus.write_currents(np.zeros(7))
    torque = ARM.joints[0].motor.registers["torque_enable"].address
    watchdog = ARM.joints[0].motor.registers["bus_watchdog"].address

    def cleared_only_with_torque_off(log):
        off = next(k for k, e in enumerate(log) if e[2] == torque and e[3] == b"\x00")
        clear = next(k for k, e in enumerate(log) if e[2] == watchdog and e[3] == b"\x00")
        return off < clear

    emu.write_log.clear()
    amps, _ = ARM.torque_to_current(model.terms(state.q, state.dq).gravity)
    bus.restart_current_control(amps)
    assert cleared_only_with_torque_off(list(emu.write_log))
    assert not bus.watchdog_tripped and not any(m.watchdog_tripped for m in emu.motors.values())
    bus.write_currents(amps)  # current control again, from this goal
    _step(emu, 0.3)  # and silent again: a trip the hand-over finds
    emu.write_log.clear()
    bus.hold_position(hold_for(model, ARM, cfg.stop, bus.read_state().q))
    assert cleared_only_with_torque_off(list(emu.write_log))
    assert bus.modes.tripped_at_hand_over == [j.dxl_id for j in ARM.joints]
    assert all(m.operating_mode == 5 and m.torque_on and not m.watchdog_tripped
               for m in emu.motors.values())
    bus.close()


def test_a_hand_over_with_one_motor_in_hardware_error_holds_the_other_six(lockstep):
    """ID 6 (J5) in shutdown (overload): the burst still goes to every ID, the faulted servo keeps
    its torque off (it refuses torque until a reboot), the other six hold, and the driver names
    J5 instead of failing the hand-over."""
    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    _gravity_hold(bus, model)
    emu.motors[6].raise_hardware_error(0x20)  # Shutdown has Overload: the servo cuts its torque
    state = bus.read_state()
    bus.hold_position(hold_for(model, ARM, cfg.stop, state.q))
    assert bus.held and bus.limp_joints == (4,)
    assert bus.torque_enabled == (True, True, True, True, False, True, True)
    healthy = [m for dxl_id, m in emu.motors.items() if dxl_id != 6]
    assert all(m.operating_mode == 5 and m.torque_on and m.holds_position for m in healthy)
    assert not emu.motors[6].torque_on and emu.motors[6].effective_goal_current() == 0
    assert [s.torque_enabled for s in bus.status()] == [True] * 4 + [False] + [True] * 2
    bus.close()  # held: the driver goes away, the six brake and hold, J5 stays as it was
    q_held = emu.plant.joint_positions()
    _step(emu, 3.0)
    travel = np.rad2deg(np.abs(emu.plant.joint_positions() - q_held))
    assert travel[[1, 3]].max() < 2.0
    assert np.linalg.norm(emu.plant.contact_force()) < 1.0
    assert all(m.torque_on for m in healthy) and not emu.motors[6].torque_on

    # the next run opens the bus: it refuses before any write (its safe start would switch the
    # six off), so the arm stays as the stop left it until J5 is rebooted
    from crane_hil.errors import MotorHardwareError

    emu.write_log.clear()
    with pytest.raises(MotorHardwareError, match=r"hardware error on J5 \(ID 6\): 0x20"):
        DynamixelArmBus(emu.path, **STEPPED).open()
    assert not emu.write_log
    assert all(m.operating_mode == 5 and m.torque_on for m in healthy)


def test_a_hand_over_where_a_healthy_motor_does_not_take_still_raises(lockstep, monkeypatch):
    """ID 6 (J5) in hardware error is left out of the read-back check, but ID 4 (J3), healthy,
    refusing torque is a failed hand-over: it says which joint."""
    from crane_hil.emulator import protocol2 as p2

    emu, model, cfg = lockstep, RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    _gravity_hold(bus, model)
    emu.motors[6].raise_hardware_error(0x20)
    stubborn = emu.motors[4]
    torque = ARM.joints[0].motor.registers["torque_enable"].address
    write = stubborn.write

    def refuses_torque(address, data):
        if address == torque and data[:1] == b"\x01":
            return stubborn.error_byte(p2.ERR_RESULT_FAIL)
        return write(address, data)

    monkeypatch.setattr(stubborn, "write", refuses_torque)
    with pytest.raises(TransportError, match=r"did not take on J3 after 3 bursts \(") as caught:
        bus.hold_position(hold_for(model, ARM, cfg.stop, bus.read_state().q))
    assert "J5" not in str(caught.value)
    bus.close()
