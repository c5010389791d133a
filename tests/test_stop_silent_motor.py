"""One motor silent while the others answer (a reply line damaged, a motor whose replies come
garbled or late): one missing reply fails every group read, so the stop reads the motors one by
one, holds those that answer where they are, and sends the silent one the same hold, unconfirmed,
at its posture in the loop's last good state while that is recent enough
(crane_hil.runtime.stopping). In-process and deterministic: the simulated bus in simulated time,
and the driver against the byte-level emulator in lock-step (the plant moves only when the test
steps it)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from test_servo_modes import STEPPED, _gravity_hold, _step, lockstep  # noqa: F401 - a fixture
from test_stopping import _after

from crane_hil.clock import SimulatedClock
from crane_hil.config import load_config
from crane_hil.errors import BusTimeoutError, SafetyFault
from crane_hil.model.robot import START_POSTURE, RobotModel
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.session import sim_session
from crane_hil.runtime.stopping import ControlledStop, backoff_step, read_each_motor, read_for_stop
from crane_hil.transport.base import PositionHold
from crane_hil.transport.dynamixel import modes
from crane_hil.transport.dynamixel.bus import DynamixelArmBus
from crane_hil.transport.dynamixel.modes import UNCONFIRMED_SENDS
from crane_hil.transport.sim import SimFaults

ARM = load_arm_profile("crane_x7")
J3, ID_J3 = 2, 4
SIX = [i for i in range(7) if i != J3]
#: the registers of the hand-over burst (test_servo_modes: one burst of Sync Writes)
BURST = {"torque_enable", "bus_watchdog", "operating_mode", "position_p_gain", "position_i_gain",
         "position_d_gain", "profile_acceleration", "profile_velocity", "goal_current",
         "goal_position"}


def _silent_from(pattern: str, at: float, duration: float):
    """A simulated run of ``pattern`` whose J3 stops answering at ``at`` s: it ends in the
    state-age safety stop. Returns (config, session, experiment)."""
    cfg = load_config(None, env={}, overrides={"control.pattern": pattern, "experiment.duration": duration})
    session = sim_session(cfg, faults=SimFaults(silent_motor=(at, J3)))
    experiment = ClampExperiment(session, duration)
    with pytest.raises(SafetyFault, match="newest valid arm state"):
        experiment.run()
    return cfg, session, experiment


def test_a_motor_silent_mid_run_ends_with_the_six_held_and_it_named():
    """J3's replies stop at 1.5 s (before the descent): the loop's state grows too old and the
    supervisor's reaction is torque off, but the stop finds the six that answer alone, so it is
    a category-2 stop: the arm is held (the simulated silent motor still hears the bus, so its
    hold takes too), and the report names J3. It used to cut the torque of all seven."""
    _, session, experiment = _silent_from("III", 1.5, 2.5)
    report = experiment.result.stop
    assert experiment.result.reaction == "torque-off"  # what the loop saw: no state at all
    assert (report.category, report.end_state) == (2, "held")
    assert (report.silent_joints, report.left_alone, report.limp_joints) == (("J3",), (), ())
    bus = session.bus
    assert bus.held and bus.operating_mode == 5 and bus.silent_joints == (J3,)
    assert all(bus.torque_enabled)
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_a_motor_that_goes_silent_in_the_end_of_run_stop_makes_the_run_a_safety_stop(monkeypatch):
    """The run completes, and J3 stops answering just as the stop reads the arm: the stop holds
    the six and sends J3 its hold, and the run, which the loop saw end cleanly, is a safety stop
    all the same (exit 3 on the command line) naming J3 and its ID."""
    stop = ControlledStop.run

    def silent_in_the_stop(self, contact_force):
        self.bus.faults.silent_motor = (0.0, J3)
        return stop(self, contact_force)

    monkeypatch.setattr(ControlledStop, "run", silent_in_the_stop)
    cfg = load_config(None, env={}, overrides={"control.pattern": "III", "experiment.duration": 2.0})
    session = sim_session(cfg)
    experiment = ClampExperiment(session, 2.0)
    with pytest.raises(SafetyFault, match=r"J3 \(ID 4\) did not answer the end-of-run stop "
                       r"\(its hold was sent, not confirmed\)"):
        experiment.run()
    assert experiment.result.stop.silent_joints == ("J3",) and experiment.result.stop.left_alone == ()
    assert session.bus.held and session.bus.silent_joints == (J3,)


def test_a_bus_where_no_motor_answers_is_still_silent():
    """Every motor silent (a dead bus): nothing answers alone either, the stop read raises, and
    the run's stop is torque off as before."""
    cfg = load_config(None, env={})
    session = sim_session(cfg, faults=SimFaults(bus_dead_from=0.0))
    with session.bus as bus, pytest.raises(BusTimeoutError):
        read_for_stop(bus)


def test_read_for_stop_finds_the_silent_motor_and_reads_the_others_alone(lockstep):  # noqa: F811
    emu, model = lockstep, RobotModel.from_mjcf()
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)  # the plant is still from here (no goal write steps it)
    emu.inject("drop", dxl_id=ID_J3, count=float("inf"))
    found = read_for_stop(bus, attempts=1)
    assert found.silent == (J3,) and found.answering == tuple(SIX)
    assert np.isnan(found.q[J3]) and np.isnan(found.dq[J3])
    # each motor read alone is converted exactly as the group read converts it
    assert np.array_equal(found.q[SIX], state.q[SIX])
    assert np.array_equal(found.dq[SIX], state.dq[SIX])
    emu.clear_faults()
    bus.close()


def _silent_j3_stop(emu, age_s: float):
    """The driver against ``emu`` holding the arm by gravity compensation, J3's replies lost from
    then on, and the controlled stop as the run makes it: what a read found, the loop's last good
    state ``age_s`` old. Returns (bus, model, config, that state, the stop)."""
    model, cfg = RobotModel.from_mjcf(), load_config(None, env={})
    bus = DynamixelArmBus(emu.path, **STEPPED)
    bus.open()
    state = _gravity_hold(bus, model)
    emu.inject("drop", dxl_id=ID_J3, count=float("inf"))
    found = read_each_motor(bus, attempts=1)
    clock = SimulatedClock()
    clock.sleep_until(1.0)
    stop = ControlledStop(bus, model, ARM, clock, 0.002, cfg.stop, last_state=state,
                          last_state_at=1.0 - age_s, silent_max_age=0.16, found=found)
    return bus, model, cfg, state, stop


@pytest.mark.parametrize(("age_s", "sent"), [(0.1, True), (0.3, False)])
def test_the_silent_motor_gets_the_hold_only_from_a_recent_posture(lockstep, age_s, sent):  # noqa: F811
    """The six are held either way. J3, silent, gets the whole hand-over burst in the same Sync
    Writes when the loop's last good state is within the stop's bound (here 0.16 s, twice an
    80 ms state-age limit): it holds, and keeps holding (braking) once the driver has gone.
    With an older state it gets no packet at all, no torque off either: it stays in current
    control on its last goal current, and goes limp only when its Bus Watchdog trips after the
    driver has gone."""
    emu = lockstep
    bus, model, cfg, state, stop = _silent_j3_stop(emu, age_s)
    silent = emu.motors[ID_J3]
    goal_current_before = silent.value("goal_current")  # the gravity hold's, in current control
    emu.write_log.clear()
    report = stop.run(None)
    assert (report.category, report.end_state, report.silent_joints) == (2, "held", ("J3",))
    assert report.left_alone == (() if sent else ("J3",))
    assert bus.held and bus.silent_joints == (J3,)
    held = [m for dxl_id, m in emu.motors.items() if dxl_id != ID_J3]
    assert all(m.operating_mode == 5 and m.torque_on and m.holds_position for m in held)
    names = {ARM.joints[0].motor.registers.at(address).name
             for _, dxl_id, address, _ in emu.write_log if dxl_id == ID_J3}
    if sent:
        assert names == BURST
        # nothing can be read back from J3: each write of its burst went out three times (a line
        # that loses some packets then rarely leaves it half switched), to every motor alike
        sends = Counter((dxl_id, address) for _, dxl_id, address, _ in emu.write_log)
        twice = {ARM.registers.torque_enable.address, ARM.registers.bus_watchdog.address}
        assert {n for (_, address), n in sends.items() if address not in twice} == {3}
        # torque off and on, the watchdog cleared and armed: three times each
        assert {sends[(i, address)] for i in ARM.ids for address in twice} == {6}
        assert silent.operating_mode == 5 and silent.torque_on and silent.holds_position
        # its goal: its posture in the last good state (the plant has not moved since), droop
        # compensated like the others'
        assert abs(silent.value("goal_position") - silent.value("present_position")) < 20
    else:
        assert names == set()
        assert silent.operating_mode == 0 and silent.torque_on
        assert silent.value("goal_current") == goal_current_before
    bus.close()  # the driver goes away: every Bus Watchdog trips 100 ms later
    q_held = emu.plant.joint_positions()
    _step(emu, 0.5)
    assert all(m.watchdog_tripped and m.holds_position for m in held)
    assert silent.watchdog_tripped
    if sent:  # braking in position control: the whole arm holds
        assert silent.holds_position
        assert np.rad2deg(np.abs(emu.plant.joint_positions() - q_held)).max() < 1.0
    else:  # stopped in current control: free
        assert silent.effective_goal_current() == 0


def test_a_hold_needs_one_motor_that_answers():
    with pytest.raises(ValueError, match="one joint at least must answer"):
        PositionHold(q=np.zeros(7), current_limit=np.ones(7), p_gain=800, i_gain=0, d_gain=0,
                     unconfirmed=(0, 1, 2), left_alone=(3, 4, 5, 6))
    with pytest.raises(ValueError, match="must not share"):
        PositionHold(q=np.zeros(7), current_limit=np.ones(7), p_gain=800, i_gain=0, d_gain=0,
                     unconfirmed=(2,), left_alone=(2,))


def test_a_motor_silent_in_the_press_leaves_the_others_backing_off_the_hand():
    """Pattern I presses the dummy from about 2.5 s on; J3's replies stop at 5 s, in the press.
    The six that answer are held, J3 gets its hold unconfirmed, and the six then back off by
    their servos alone, J3 kept at its goal: the hand is released, not left pressed under the
    held tool (7.5 N on the dummy when the stop only held)."""
    cfg, session, experiment = _silent_from("I", 5.0, 5.5)
    report = experiment.result.stop
    assert (report.category, report.end_state, report.silent_joints, report.left_alone) == (
        2, "held", ("J3",), ())
    assert cfg.stop.backoff_m * 0.75 < report.backoff_m < cfg.stop.backoff_m * 1.25
    bus = session.bus
    assert bus.held and bus.silent_joints == (J3,) and all(bus.torque_enabled)
    q_last = experiment._last_state.q
    q = session.plant.joint_positions()
    assert abs(np.rad2deg(q[J3] - q_last[J3])) < 1.0  # kept at its goal while the others moved
    assert np.rad2deg(np.abs(q - q_last)).max() > 1.0
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


@pytest.mark.parametrize(("age_s", "backs_off"), [(0.1, True), (0.3, False)])
def test_the_back_off_without_a_silent_motor_moves_only_the_others(lockstep, age_s, backs_off):  # noqa: F811
    """Against the emulator, J3 silent, the tool last pressing down (10 N): the stop holds the
    six, sends J3 its hold, and the six carry the tool 20 mm up by their servos (read one by one
    on the way), J3 where it was. With J3's last posture too old to hold it at, it may still be
    moving, so there is no back-off: the six are only held."""
    emu = lockstep
    bus, model, cfg, state, stop = _silent_j3_stop(emu, age_s)
    x0 = model.fk(emu.plant.joint_positions())[0]
    report = stop.run(np.array([0.0, 0.0, -10.0]))
    assert (report.category, report.end_state, report.silent_joints) == (2, "held", ("J3",))
    _step(emu, 0.5)  # the servos finish the last degree (the stop counts it arrived within 1 deg)
    q = emu.plant.joint_positions()
    lift = model.fk(q)[0] - x0
    if backs_off:
        # the report's figure is taken when the servos count as arrived (within 1 deg a joint:
        # a few mm of the tool either way), the lift once they have settled
        assert cfg.stop.backoff_m * 0.5 < report.backoff_m < cfg.stop.backoff_m * 1.5
        assert lift[2] == pytest.approx(cfg.stop.backoff_m, abs=0.003)
        assert np.hypot(lift[0], lift[1]) < 0.005
        assert abs(np.rad2deg(q[J3] - state.q[J3])) < 1.0
    else:
        assert report.backoff_m == 0.0 and np.linalg.norm(lift) < 0.002
    held = [m for dxl_id, m in emu.motors.items() if dxl_id != ID_J3]
    assert all(m.operating_mode == 5 and m.torque_on and m.holds_position for m in held)
    bus.close()


def test_backoff_step_keeps_the_silent_joints_still_or_gives_up():
    """The step of the joints that answer: exact where they can make the whole twist; the
    translation alone where they cannot keep the orientation too; None where they cannot move
    the tool that way, or only by a large swing."""
    model = RobotModel.from_mjcf()
    jacobian = model.jacobian(START_POSTURE)
    twist = np.array([0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    assert np.array_equal(backoff_step(jacobian, twist), np.linalg.pinv(jacobian) @ twist)
    step = backoff_step(jacobian, twist, still=[J3])
    assert step[J3] == 0.0
    np.testing.assert_allclose(jacobian @ step, twist, atol=1e-9)  # six joints, six directions
    # two joints: the orientation is given up, the translation is made
    two = np.zeros((6, 7))
    two[:, 0] = [0.0, 0.0, 0.3, 1.0, 0.0, 0.0]
    two[:, 1] = [0.3, 0.0, 0.0, 0.0, 1.0, 0.0]
    step = backoff_step(two, np.array([0.01, 0.0, 0.01, 0.0, 0.0, 0.0]), still=[2, 3, 4, 5, 6])
    np.testing.assert_allclose(two[:3] @ step, [0.01, 0.0, 0.01], atol=1e-12)
    assert not np.any(step[2:])
    # no joint left that moves the tool along z; one that does, but 100 mm per 10 rad
    assert backoff_step(two, twist, still=[0, 2, 3, 4, 5, 6]) is None
    weak = np.zeros((6, 7))
    weak[2, 0] = 0.002
    assert backoff_step(weak, twist, still=[1, 2, 3, 4, 5, 6]) is None


@pytest.mark.parametrize("sends", [1, UNCONFIRMED_SENDS])
def test_a_silent_motor_that_misses_every_second_write_still_takes_its_hold(
        lockstep, monkeypatch, sends):  # noqa: F811
    """J3's replies are lost and it misses every second write meant for it (a line that loses
    packets both ways). Sent once, its hand-over burst leaves it half switched; sent three times
    (what a hold with an unconfirmed motor does), it takes every register and holds. Which writes
    it misses follows from the burst's order, so the outcome is the same on every run."""
    monkeypatch.setattr(modes, "UNCONFIRMED_SENDS", sends)
    emu = lockstep
    bus, _, _, _, stop = _silent_j3_stop(emu, 0.05)
    emu.inject("deaf", dxl_id=ID_J3, every=2)
    report = stop.run(None)
    assert report.silent_joints == ("J3",) and report.left_alone == ()
    silent = emu.motors[ID_J3]
    assert emu.stats["writes_missed"] > 0
    goal_off = abs(silent.value("goal_position") - silent.value("present_position"))
    assert silent.operating_mode == 5 and silent.torque_on
    if sends == 1:  # its Goal Position write was among those missed: it would drive to the old goal
        assert goal_off > 1000
    else:
        assert silent.holds_position and goal_off < 20
    bus.close()
