"""Controlled stops on the simulated bus (simulated time: deterministic): every stop path ends in
its IEC 60204-1 category, the arm's end state is the one the README's "Stops" table states, and
the ground truth over the 3 s after the stop shows it (held: J2 and J4 move < 2 deg, < 1 N on the
dummy; limp: it falls)."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from crane_hil.config import load_config
from crane_hil.errors import SafetyFault, SensorTimeoutError
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.recording.sinks import RecordingError
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.reactions import STOP_CATEGORY
from crane_hil.runtime.session import sim_session
from crane_hil.runtime.stopping import hold_for
from crane_hil.transport.sim import SimFaults

PERIOD = 0.002


def _run(pattern: str, duration: float, **faults):
    cfg = load_config(None, env={}, overrides={"control.pattern": pattern, "experiment.duration": duration})
    session = sim_session(cfg, faults=SimFaults(**faults))
    experiment = ClampExperiment(session, duration)
    fault = None
    try:
        experiment.run()
    except SafetyFault as exc:
        fault = exc
    return session, experiment, fault


def _after(plant, seconds: float = 3.0):
    """Step the plant ``seconds`` on whatever the motors were left doing: (J2/J4 travel, deg;
    largest |F| on the dummy, N)."""
    q0, t0, largest = plant.joint_positions(), plant.time, 0.0
    for k in range(int(seconds / 0.001)):
        plant.advance_to(t0 + (k + 1) * 0.001)
        largest = max(largest, float(np.linalg.norm(plant.contact_force())))
    travel = np.rad2deg(np.abs(plant.joint_positions() - q0))
    return travel[[1, 3]], largest


def test_completed_pattern_iii_run_ends_held_off_the_dummy():
    session, experiment, fault = _run("III", 5.0)
    assert fault is None
    report = experiment.result.stop
    assert (report.category, report.end_state) == (2, "held")
    assert session.bus.held and session.bus.operating_mode == 5
    assert report.backoff_m == 0.0  # the reshaping's retreat left the contact already
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_pattern_i_end_backs_off_the_contact_before_the_hold():
    session, experiment, fault = _run("I", 3.5)  # still pressing the dummy at the end
    assert fault is None
    report = experiment.result.stop
    assert report.end_state == "held"
    assert report.backoff_m == pytest.approx(0.02, abs=0.003)  # stop.backoff_m, upwards
    assert session.plant.tcp_position()[2] > 0.075  # above the dummy's 70 mm top
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


@pytest.mark.parametrize(
    ("faults", "reaction"),
    [
        ({"sensor_silent_from": 3.0}, "release"),  # pressing the dummy when the sensor dies
        ({"velocity_spike": (3.0, 0, 6.0)}, "hold"),
        ({"input_voltage": (3.0, 8.0)}, "hold"),  # a brown-out is no reason to drop the arm
    ],
)
def test_reaction_lasts_its_time_without_the_sensor_then_holds(faults, reaction):
    session, experiment, fault = _run("III", 4.0, **faults)
    assert fault is not None and experiment.result.reaction == reaction
    assert STOP_CATEGORY[reaction] == 2
    # reaction_hold_s = 0.5 s at 2 ms: every tick of it ran (a failing sensor no longer ends it)
    assert experiment.reaction_ticks == round(0.5 / PERIOD)
    assert experiment.result.stop.end_state == "held"
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_the_reaction_stops_asking_a_sensor_that_did_not_answer():
    """A sensor read waits up to its timeout (a stepped run's request mode waits on every call):
    once one read in the release reaction has timed out, the reaction's other 249 ticks do
    without the sensor instead of waiting on it each tick."""
    cfg = load_config(None, env={}, overrides={"control.pattern": "III", "experiment.duration": 4.0})
    session = sim_session(cfg, faults=SimFaults(sensor_silent_from=3.0))
    experiment = ClampExperiment(session, 4.0)
    sensor, unanswered, phase = session.sensor, [], ["loop"]
    read, react = sensor.read, experiment._react

    def counted_read():
        try:
            return read()
        except SensorTimeoutError:
            unanswered.append(phase[0])
            raise

    def reacting(reaction):
        phase[0] = "reaction"
        return react(reaction)

    sensor.read, experiment._react = counted_read, reacting
    with pytest.raises(SafetyFault, match="force sensor stale or silent"):
        experiment.run()
    assert experiment.result.reaction == "release"
    assert experiment.reaction_ticks == round(0.5 / PERIOD)
    # the loop's stale ticks up to the trip (80 ms), then one read in the reaction
    assert unanswered.count("loop") >= 0.08 / PERIOD and unanswered.count("reaction") == 1


@pytest.mark.parametrize("faults", [{"bus_dead_from": 3.0}, {"nan_state_from": 3.0}])
def test_category_0_cuts_the_power_and_the_arm_falls(faults):
    session, experiment, fault = _run("III", 4.0, **faults)
    assert experiment.result.reaction == "torque-off" and STOP_CATEGORY["torque-off"] == 0
    assert experiment.result.stop.end_state == "limp"
    assert not any(session.bus.torque_enabled) and not session.bus.held
    travel, _ = _after(session.plant)
    assert travel.max() > 5.0  # what the README says plainly: the arm falls


@pytest.mark.parametrize("at", [3.0, 1.5])  # pressing the dummy; before the descent
def test_a_motor_hardware_error_holds_the_six_healthy_joints_and_names_the_faulted_one(at):
    """J5's servo cuts its own torque (overload): the bus answers for the other six, so the stop
    is the hold reaction's (category 2), the six are held and J5 is left torque-off for its
    reboot; the arm does not fall onto the dummy."""
    session, experiment, fault = _run("III", 4.0, hardware_error=(at, 4, 0x20))
    assert "motor hardware error (J5: 0x20)" in str(fault)
    assert experiment.result.reaction == "hold" and STOP_CATEGORY["hold"] == 2
    assert experiment.reaction_ticks == round(0.5 / PERIOD)
    report = experiment.result.stop
    assert (report.category, report.end_state, report.limp_joints) == (2, "held", ("J5",))
    bus = session.bus
    assert bus.held and bus.operating_mode == 5
    assert bus.torque_enabled == (True, True, True, True, False, True, True)
    assert bus.motor_currents[4] == 0.0
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_a_faulted_elbow_is_named_limp_while_the_others_hold():
    """J4's servo cuts its torque: it is the one joint gravity can move (the forearm sinks on
    the gears' friction), J2 is held, and the report says J4 is not."""
    session, experiment, fault = _run("III", 4.0, hardware_error=(3.0, 3, 0x20))
    assert experiment.result.reaction == "hold"
    assert experiment.result.stop.limp_joints == ("J4",)
    q0 = session.plant.joint_positions()
    travel, force = _after(session.plant)
    held = np.delete(np.rad2deg(np.abs(session.plant.joint_positions() - q0)), 3)
    assert travel[0] < 2.0 and held.max() < 2.0  # J2 and every other healthy joint
    assert travel[1] > 5.0  # J4 is limp: the report's word is true
    assert force < 1.0  # and not onto the dummy


def test_held_arm_yields_to_a_push_and_does_not_sag():
    """Held with Goal Current = 1.5 x gravity current + 0.2 A: a 15 N push at the tool moves it
    (the joints' current limits give way), and without it the posture stays."""
    cfg = load_config(None, env={})
    session = sim_session(cfg)
    bus, plant, model = session.bus, session.plant, RobotModel.from_mjcf()
    bus.open()
    q = bus.read_state().q
    bus.hold_position(hold_for(model, load_arm_profile(), cfg.stop, q))
    plant.advance_to(plant.time + 1.0)
    assert np.rad2deg(np.abs(plant.joint_positions() - q)).max() < 0.5  # droop compensated
    body = plant.model.body("impactor").id
    plant.data.xfrc_applied[body, :3] = (0.0, 15.0, 0.0)  # sideways, 15 N
    plant.advance_to(plant.time + 1.0)
    plant.data.xfrc_applied[body, :3] = 0.0
    assert np.rad2deg(np.abs(plant.joint_positions() - q)).max() > 5.0


def test_a_second_run_takes_over_the_held_arm_and_moves_it_to_the_start_first():
    session, experiment, fault = _run("III", 5.0)
    assert fault is None and session.bus.held
    q_start = np.deg2rad([0.0, -20.0, 0.0, -90.0, 0.0, -70.0, 0.0])
    off = np.rad2deg(np.abs(session.plant.joint_positions() - q_start)).max()
    assert 5.0 < off < 30.0  # held near the start, but outside the 5 deg start tolerance
    second = ClampExperiment(session, 1.0)
    second.run()  # no StartPostureError: the servos carried it there, then current mode
    assert second.result.fault is None and second.result.ticks > 0
    assert session.bus.operating_mode == 5  # and it ended held again


def test_when_the_host_cannot_back_off_in_time_the_servos_do(monkeypatch):
    """Replies too late for the host's own back-off (a loaded host): the arm is handed over where
    it is and the servos' position control backs it off the contact."""
    from crane_hil.errors import BusTimeoutError
    from crane_hil.runtime.stopping import ControlledStop

    def late(self, direction):
        raise BusTimeoutError("sim: no status packet (test)")

    monkeypatch.setattr(ControlledStop, "back_off", late)
    session, experiment, fault = _run("I", 3.5)  # still pressing the dummy at the end
    assert fault is None
    report = experiment.result.stop
    assert report.end_state == "held" and report.backoff_m > 0.015
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_a_signal_during_the_back_off_waits_until_the_arm_is_held(monkeypatch, tmp_path):
    """Ctrl-C while the stop backs off the contact (a second one, or the first at the end of a
    run): the back-off and the hand-over finish, the run's end is recorded, then the signal acts.
    Cutting the power there would drop the arm onto the hand it just released."""
    from crane_hil.recording.log import Recorder
    from crane_hil.runtime.stopping import ControlledStop

    back_off = ControlledStop.back_off

    def interrupted(self, direction):
        os.kill(os.getpid(), signal.SIGINT)  # handled in this (the main) thread at once
        return back_off(self, direction)

    monkeypatch.setattr(ControlledStop, "back_off", interrupted)
    cfg = load_config(None, env={}, overrides={"control.pattern": "I", "experiment.duration": 3.5})
    session = sim_session(cfg)  # still pressing the dummy at the end: the stop backs off
    session.recorder = Recorder(tmp_path / "run.mcap", {"backend": "sim", "period": PERIOD})
    experiment = ClampExperiment(session, 3.5)
    with pytest.raises(KeyboardInterrupt):
        experiment.run()
    session.recorder.close()
    report = experiment.result.stop
    assert report.end_state == "held" and report.backoff_m == pytest.approx(0.02, abs=0.003)
    assert session.bus.held and session.bus.operating_mode == 5
    kinds = [e["kind"] for e in session.recorder.events]
    assert "signal-held" in kinds and kinds[-1] == "stop"
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_a_watchdog_trip_the_hand_over_finds_makes_the_run_a_safety_stop(monkeypatch):
    """A host freeze after the loop's last tick (the Dynamixel driver's hand-over reads the
    watchdogs before it clears them): the run that looked complete is a safety stop, and says
    the arm was limp until the servos took it."""
    import dataclasses

    from crane_hil.runtime.stopping import ControlledStop

    stop = ControlledStop.run

    def found_a_trip(self, contact_force):
        return dataclasses.replace(stop(self, contact_force), watchdog_tripped=(2, 3))

    monkeypatch.setattr(ControlledStop, "run", found_a_trip)
    session, experiment, fault = _run("III", 5.0)
    assert fault is not None and "Bus Watchdog of ID(s) [2, 3] had tripped" in str(fault)
    assert experiment.result.fault == str(fault) and experiment.result.stop.end_state == "held"


def test_an_interrupted_move_to_the_start_leaves_the_arm_held_where_it_is_and_says_so(monkeypatch):
    """Ctrl-C while the servos carry a held arm to the start posture: the start-up never took
    the arm over, so nothing cuts its power (close() leaves a held arm held); its goal becomes
    where it is, the move stops, and the report says held, not limp."""
    from crane_hil.runtime import experiment as experiment_module

    session, experiment, fault = _run("III", 5.0)
    assert fault is None and session.bus.held
    moves = []

    def interrupted_move(bus, model, profile, clock, cfg, q_goal, speed_rad_s, poll_s=0.02):
        q0 = bus.read_state().q  # the servos set off toward the start posture, then Ctrl-C
        bus.hold_position(hold_for(model, profile, cfg, np.asarray(q_goal), path=np.array([q0, q_goal]),
                                   speed_rad_s=speed_rad_s))
        moves.append(q0)
        raise KeyboardInterrupt

    monkeypatch.setattr(experiment_module, "move_held", interrupted_move)
    second = ClampExperiment(session, 1.0)
    with pytest.raises(KeyboardInterrupt):
        second.run()
    assert moves and (second.stop_report.category, second.stop_report.end_state) == (2, "held")
    assert session.bus.held and session.bus.operating_mode == 5
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


@pytest.mark.parametrize("confirmed", [True, False])
def test_a_close_the_motors_do_not_confirm_is_not_reported_as_a_stop(confirmed):
    """A dead bus ends in torque off; when the close could not reach the motors either (a port
    gone), the run must not say they are at zero current: the Bus Watchdog is what stops them."""
    from crane_hil.cli.run_cmd import _motor_state

    cfg = load_config(None, env={}, overrides={"control.pattern": "III", "experiment.duration": 2.0})
    session = sim_session(cfg, faults=SimFaults(bus_dead_from=1.0))
    disconnect = session.bus._disconnect

    def unconfirmed():
        disconnect()
        session.bus.close_confirmed = confirmed

    session.bus._disconnect = unconfirmed
    experiment = ClampExperiment(session, 2.0)
    with pytest.raises(SafetyFault, match="reaction: torque-off"):
        experiment.run()
    assert experiment.stopped_cleanly is confirmed
    said = _motor_state(experiment, "dynamixel")
    assert said.startswith("motors at zero current" if confirmed else "the bus did not confirm")


def test_a_hardware_error_at_torque_on_holds_the_six_healthy_joints_and_is_a_safety_stop():
    """J4 reports a hardware error as the start-up switches torque on: the six healthy motors
    are on and carry the arm, so the start-up's stop holds them where they are (category 2) and
    leaves J4 limp, named; the run is a safety stop, not an error that cuts all seven."""
    session, experiment, fault = _run("III", 2.0, hardware_error=(0.0, 3, 0x20))
    assert fault is not None and "start-up stopped while switching torque on" in str(fault)
    assert "J4 (ID 5): 0x20" in str(fault) and not experiment.started
    report = experiment.result.stop
    assert (report.category, report.end_state, report.limp_joints) == (2, "held", ("J4",))
    assert session.bus.held and session.bus.torque_enabled == (True, True, True, False, True, True, True)
    travel, _ = _after(session.plant)
    # J2 holds (a limp one falls tens of degrees); the soft hold gives a little as J4, limp as
    # the policy accepts, folds from the horizontal forearm of the start posture
    assert travel[0] < 5.0 and travel[1] > 5.0


@pytest.mark.parametrize(("torque_sent", "end_state"), [(False, "untouched"), (True, "held")])
def test_ctrl_c_in_the_start_up_holds_the_arm_once_torque_may_be_on(monkeypatch, torque_sent, end_state):
    """Ctrl-C as the start-up switches torque on: before anything that powers the arm, the arm
    is as the run found it (limp: nothing to cut, nothing to claim); once the torque-on has been
    sent, the motors may carry the arm and the servos hold it where it is."""
    from crane_hil.cli.run_cmd import _motor_state
    from crane_hil.transport.sim import SimArmBus

    enable = SimArmBus.enable_torque

    def interrupted(self):
        if torque_sent:
            enable(self)
        raise KeyboardInterrupt

    monkeypatch.setattr(SimArmBus, "enable_torque", interrupted)
    cfg = load_config(None, env={}, overrides={"control.pattern": "III", "experiment.duration": 1.0})
    session = sim_session(cfg)
    experiment = ClampExperiment(session, 1.0)
    with pytest.raises(KeyboardInterrupt):
        experiment.run()
    assert experiment.result.interrupted and experiment.stop_report.end_state == end_state
    assert session.bus.held is torque_sent and any(session.bus.torque_enabled) is torque_sent
    said = _motor_state(experiment, "dynamixel")
    assert "falls" not in said
    assert said.startswith("arm held" if torque_sent else "torque never came on")
    if torque_sent:
        travel, force = _after(session.plant)
        assert travel.max() < 2.0 and force < 1.0


def test_a_hardware_error_the_end_of_run_stop_finds_makes_the_run_a_safety_stop(monkeypatch):
    """J4's servo cuts its torque after the loop's last look, during the stop: the hand-over
    holds the six and leaves J4 out; the run that looked complete is a safety stop naming J4."""
    from crane_hil.runtime.stopping import ControlledStop

    stop = ControlledStop.run

    def faulted_in_the_stop(self, contact_force):
        self.bus.faults.hardware_error = (0.0, 3, 0x20)  # the stop's first read finds it
        return stop(self, contact_force)

    monkeypatch.setattr(ControlledStop, "run", faulted_in_the_stop)
    session, experiment, fault = _run("III", 2.0)
    assert fault is not None and "hardware error on J4 (ID(s) [5]) found by the end-of-run stop" in str(fault)
    assert experiment.result.fault == str(fault)
    assert (experiment.result.stop.end_state, experiment.result.stop.limp_joints) == ("held", ("J4",))


@pytest.mark.parametrize("error", [RecordingError("disk full"), KeyError("a bug")])
def test_a_software_error_mid_run_holds_the_arm_the_bus_still_works(error):
    """A failing recorder or a bug in the loop says nothing about the bus: the controlled stop
    holds the arm (it used to cut the torque, and the arm fell)."""
    cfg = load_config(None, env={}, overrides={"control.pattern": "III", "experiment.duration": 4.0})
    session = sim_session(cfg)
    experiment = ClampExperiment(session, 4.0)
    calls = [0]

    def failing_after_a_second(timing):
        calls[0] += 1
        if calls[0] == 500:
            raise error

    experiment._on_timing = failing_after_a_second
    with pytest.raises(type(error)):
        experiment.run()
    report = experiment.result.stop
    assert (report.category, report.end_state) == (2, "held")
    assert session.bus.held and session.bus.operating_mode == 5
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0


def test_a_burst_of_lost_replies_longer_than_the_state_age_limit_ends_held_not_limp():
    """80 lost read attempts (about 80 ms without a state) trip the timing policy's torque-off,
    but the bus answers again at once: the stop asks it first, and the servos hold the arm (it
    used to cut the power: J2 fell 70 deg). A bus that stays dead still ends limp (above)."""
    session, experiment, fault = _run("III", 4.0, bus_drop_reads=(1.0, 80))
    assert fault is not None and experiment.result.reaction == "torque-off"
    assert "80.0 ms old" in str(fault)
    report = experiment.result.stop
    assert (report.category, report.end_state) == (2, "held")
    assert session.bus.held and session.bus.operating_mode == 5
    travel, force = _after(session.plant)
    assert travel.max() < 2.0 and force < 1.0
