"""The stops of issue #10 as a user meets them, two processes: ``crane-hil emulate`` and
``crane-hil run --port``. After every stop whose bus still works the emulator's ground truth must
show the arm held: over the 3 s after the driver exited J2 and J4 move less than 2 deg and the
force on the dummy stays under 1 N; a second run starts against the same emulator.

Stepped (``--lockstep`` on both sides) where the test is functional: the outcome does not depend
on how the host schedules the processes. After the driver has gone the stepped emulator steps its
plant once per idle period while the servos hold the arm, so the test waits for 3 s of plant time
in the ground truth. Ctrl-C is wall-clock behaviour: marked ``realtime``, like the other signal
tests."""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest
from test_e2e_emulator import Emulator, _run_args, _start_run, _wait_for_ticks

from crane_hil.recording.log import read_log

AFTER_S = 3.0


def _held_after_exit(truth, exited_at: float) -> tuple[float, float, list]:
    """(J2/J4 travel in deg, largest |F| in N) over the AFTER_S after ``exited_at`` (truth time),
    and the truth's last /joint_state."""
    states = [s for s in truth.messages("/joint_state") if exited_at <= s["t"] <= exited_at + AFTER_S]
    forces = [
        np.linalg.norm(s["F"])
        for s in truth.messages("/sensor")
        if exited_at <= s["t"] <= exited_at + AFTER_S
    ]
    assert states and states[-1]["t"] - states[0]["t"] > AFTER_S - 0.1
    q = np.array([s["q"] for s in states])
    travel = np.rad2deg(np.ptp(q[:, [1, 3]], axis=0)).max()
    return float(travel), float(max(forces)), states[-1]


def _exit_time(truth) -> float:
    """Truth time at which the driver stopped talking: the Bus Watchdog trip minus its 100 ms."""
    trips = [e for e in truth.messages("/events") if e["kind"] == "watchdog"]
    assert trips, "the driver never went silent"
    return trips[0]["data"]["last_instruction_t"]


def _wait_for_truth(path, seconds: float, timeout: float = 120.0) -> None:
    """Wait until the (growing, flushed every 100 ms) ground truth reaches ``seconds`` of plant
    time after the driver exited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(1.0)
        truth = read_log(path)
        states = truth.messages("/joint_state")
        trips = [e for e in truth.messages("/events") if e["kind"] == "watchdog"]
        if trips and states and states[-1]["t"] >= _exit_time(truth) + seconds + 0.1:
            return
    raise AssertionError(f"the ground truth did not reach {seconds} s after the driver's exit")


def _stepped_run_then_truth(truth_path, run_path, *faults: str, run_options: tuple[str, ...] = ()):
    """``crane-hil emulate --lockstep`` with ``faults`` (``--fault`` specs), one stepped
    ``crane-hil run`` against it, and the ground truth until AFTER_S after the driver's exit;
    returns the run's CompletedProcess."""
    emu = Emulator("--lockstep", "--log", str(truth_path), *[a for f in faults for a in ("--fault", f)])
    try:
        run = subprocess.run(_run_args(emu, run_path, "--lockstep", *run_options),
                             capture_output=True, text=True, timeout=120)
        _wait_for_truth(truth_path, AFTER_S)
    finally:
        emu.stop()
    return run


def _assert_held(state) -> None:
    assert state["torque_enabled"] == [True] * 7 and state["operating_mode"] == [5] * 7


def test_completed_run_leaves_the_arm_held_and_a_second_run_starts(tmp_path):
    truth_path = tmp_path / "truth.mcap"
    emu = Emulator("--lockstep", "--log", str(truth_path))
    try:
        first = subprocess.run(
            _run_args(emu, tmp_path / "run1.mcap", "--lockstep"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        _wait_for_truth(truth_path, AFTER_S)
        second = subprocess.run(
            _run_args(emu, tmp_path / "run2.mcap", "--duration", "3", "--lockstep"),
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        emu.stop()
    assert first.returncode == 0, first.stderr
    assert "arm held by the servos' position control" in first.stderr
    truth = read_log(truth_path)
    travel, force, last = _held_after_exit(truth, _exit_time(truth))
    assert travel < 2.0 and force < 1.0
    assert second.returncode == 0, second.stderr  # the held arm was taken back, not dropped
    _assert_held(truth.messages("/joint_state")[-1])


@pytest.mark.realtime
def test_ctrl_c_at_4_5_s_exits_130_and_the_arm_stays_held(tmp_path):
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--log", str(truth_path))
    try:
        run = _start_run(emu, run_path)
        _wait_for_ticks(run, run_path, size=1)
        time.sleep(4.5)
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=60)
        time.sleep(AFTER_S + 0.3)
    finally:
        emu.stop()
    assert run.returncode == 130, err
    assert not read_log(run_path).truncated  # the recording is readable and closed
    truth = read_log(truth_path)
    travel, force, last = _held_after_exit(truth, _exit_time(truth))
    assert travel < 2.0 and force < 1.0
    _assert_held(last)  # every motor held in a position mode (none left in current mode)


def test_force_sensor_silent_at_3_s_exits_3_and_the_arm_is_held_off_the_dummy(tmp_path):
    truth_path = tmp_path / "truth.mcap"
    run = _stepped_run_then_truth(truth_path, tmp_path / "run.mcap", "ft-silent:at=3.0")
    assert run.returncode == 3, run.stderr
    assert "reaction: release" in run.stderr
    truth = read_log(truth_path)
    travel, force, last = _held_after_exit(truth, _exit_time(truth))
    assert travel < 2.0 and force < 1.0
    _assert_held(last)


@pytest.mark.realtime  # the delay is wall-clock; the stepped mode would wait it out
@pytest.mark.parametrize("fault", ["delay:ms=10,at=1.5,count=all", "delay:ms=5,id=4,at=1.5,count=all"])
def test_a_late_bus_stops_the_run_with_its_cause_and_the_arm_is_held_not_dropped(tmp_path, fault):
    """Every reply late from 1.5 s on (the U2D2's latency timer at 16 ms would do it): the loop
    must not take a late reply for the present one, the run must stop on the state age naming
    the cause, and the stop must hold the arm on the slow bus; torque off would drop it."""
    truth_path = tmp_path / "truth.mcap"
    emu = Emulator("--log", str(truth_path), "--fault", fault)
    try:
        run = subprocess.run(_run_args(emu, tmp_path / "run.mcap", "--duration", "4"),
                             capture_output=True, text=True, timeout=120)
        time.sleep(AFTER_S + 0.3)
    finally:
        emu.stop()
    assert run.returncode == 3, run.stderr
    assert "the bus answers too late to control" in run.stderr
    assert "latency timer" in run.stderr
    assert "arm held by the servos' position control" in run.stderr
    assert "torque off" not in run.stderr
    truth = read_log(truth_path)
    travel, force, last = _held_after_exit(truth, _exit_time(truth))
    assert travel < 2.0 and force < 1.0
    _assert_held(last)
    states = truth.messages("/joint_state")
    assert max(np.abs(s["dq"]).max() for s in states) < 1.0  # no instability before the stop
