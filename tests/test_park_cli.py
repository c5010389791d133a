"""``crane-hil park status|rest|off|reboot --port P`` as a user runs it (subprocess), against the byte-level
emulator serving in a process of its own (tests/emulator_process.py: as ``crane-hil emulate`` serves,
so it answers whatever else the host does); the emulator's registers are the ground truth."""

from __future__ import annotations

import fcntl
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from emulator_process import EmulatorProcess

from crane_hil.profiles.motors import load_arm_profile

CLI = [sys.executable, "-m", "crane_hil", "park"]
ARM = load_arm_profile("crane_x7")


def _park(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def emulator():
    """The emulated arm as a finished run leaves it: held at the start posture."""
    emu = EmulatorProcess(_held_at_start)
    yield emu
    assert emu.stop()["error"] is None


def _held_at_start(emu, started: bool) -> None:
    """Leave the emulated arm as a finished run does: mode 5, torque on, goal = present."""
    if not started:
        return
    for motor in emu.motors.values():
        regs = motor.profile.registers
        motor.write(regs["operating_mode"].address, bytes((5,)))
        present = motor.value("present_position")
        motor.write(regs["goal_position"].address, present.to_bytes(4, "little", signed=True))
        motor.write(regs["torque_enable"].address, bytes((1,)))
    emu._start_run(emu.now())  # the physics runs from here
    emu._update_torques()


def test_status_prints_one_row_per_motor_and_changes_nothing(emulator):
    result = _park("status", "--port", emulator.path)
    assert result.returncode == 0, result.stderr
    rows = result.stdout.strip().splitlines()[1:]
    assert [r.split()[0] for r in rows] == [j.name for j in ARM.joints]
    assert all("current-pos" in r and " on " in r and r.endswith(" held") for r in rows)
    now = emulator.snapshot()
    assert all(now["torque_on"]) and now["operating_mode"] == [5] * 7


def _tripped_in_current_control(emu, started: bool) -> None:
    """As a driver killed mid-run leaves the arm: current control, torque on, every Bus Watchdog
    tripped (so each servo has stopped and, in current control, lets its joint fall)."""
    if not started:
        return
    for motor in emu.motors.values():
        regs = motor.profile.registers
        motor.write(regs["operating_mode"].address, bytes((0,)))
        motor.write(regs["torque_enable"].address, bytes((1,)))
        motor.mem[regs["bus_watchdog"].address] = 0xFF  # what a trip leaves: reads -1
    emu._start_run(emu.now())
    emu._update_torques()


def test_status_says_a_tripped_joint_in_current_control_is_limp_though_torque_reads_on():
    emu = EmulatorProcess(_tripped_in_current_control)
    try:
        result = _park("status", "--port", emu.path)
        assert result.returncode == 0, result.stderr
        rows = result.stdout.strip().splitlines()[1:]
        assert len(rows) == 7
        assert all(" on " in r and "TRIPPED" in r and r.endswith("limp (watchdog)") for r in rows)
    finally:
        assert emu.stop()["error"] is None


def test_off_needs_yes_and_then_leaves_every_motor_torque_off(emulator):
    refused = _park("off", "--port", emulator.path)
    assert refused.returncode == 2 and "falls" in refused.stderr and "--yes" in refused.stderr
    assert all(emulator.snapshot()["torque_on"])
    done = _park("off", "--yes", "--port", emulator.path)
    assert done.returncode == 0, done.stderr
    assert "falls" in done.stderr
    assert not any(emulator.snapshot()["torque_on"])
    assert _park("status", "--port", emulator.path).returncode == 0


@pytest.mark.realtime  # ~10 s of servo motion on the wall clock: a park process silent for longer
# than the Bus Watchdog (100 ms, README "Stops") stops the move by design, and so does a VM freeze
def test_rest_moves_slowly_to_the_rest_posture_and_holds_it_there(emulator):
    result = _park("rest", "--port", emulator.path, timeout=180.0)
    now = emulator.snapshot()
    assert result.returncode == 0, (result.stderr, now)
    assert np.rad2deg(np.abs(now["q"])).max() < 2.0  # the default rest posture: upright, all zeros
    assert all(now["torque_on"]) and now["operating_mode"] == [5] * 7
    assert "held by the servos' position control" in result.stderr and "park off --yes" in result.stderr
    # upright is a balance point: with torque off the emulated arm creeps off it within seconds
    # and falls; held, it is still there long after park has exited (its watchdog tripped: braking)
    time.sleep(5.0)
    later = emulator.snapshot()
    assert np.rad2deg(np.abs(np.asarray(later["q"]) - now["q"])).max() < 0.5, later["q"]
    assert all(later["torque_on"])
    # the servos carried it at the configured cap (10 deg/s): Profile Velocity was set to it
    speed = set(now["profile_velocity"])
    unit = ARM.joints[0].motor.velocity_unit_rad_s
    assert speed == {round(np.deg2rad(10.0) / unit)}


def test_no_arm_is_a_one_line_error():
    master, slave = os.openpty()
    try:
        result = _park("status", "--port", os.ttyname(slave))
    finally:
        os.close(master)
        os.close(slave)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "no arm" in result.stderr


def _j4_answers_as_15(emu, started: bool) -> None:
    if not started:
        emu.motors[15] = emu.motors.pop(5)  # J4's motor answers as ID 15, not 5
        emu._index[15] = emu._index.pop(5)


def test_wrong_ids_are_a_one_line_error():
    """J4's motor answers at another ID: at ID 5 it is silent, and status says which ID it
    expected there and how to find the IDs that answer."""
    with EmulatorProcess(_j4_answers_as_15) as emu:
        result = _park("status", "--port", emu.path)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "J4 (ID 5) does not answer" in result.stderr
    assert "J4=5" in result.stderr and "crane-hil scan" in result.stderr


def _held_with_j3_silent(emu, started: bool) -> None:
    """Held at the start posture (as a finished run leaves it), then ID 4 (J3) stops replying
    (its replies are lost; it still hears the bus)."""
    _held_at_start(emu, started)
    if started:
        emu.inject("drop", dxl_id=4, count=float("inf"))


def test_status_with_one_motor_silent_shows_the_six_and_names_the_silent_one():
    """The audit's case: one silent motor used to fail the whole status ("wrong motors"). Now
    the six that answer are shown with their state, J3's row says it does not answer, one
    line on stderr names it and what to check, the exit code is 1, and nothing is written."""
    with EmulatorProcess(_held_with_j3_silent) as emu:
        result = _park("status", "--port", emu.path)
        rest = _park("rest", "--port", emu.path)
        now = emu.snapshot()
    assert result.returncode == 1, result.stderr
    rows = result.stdout.strip().splitlines()[1:]
    assert [r.split()[0] for r in rows] == [j.name for j in ARM.joints]
    answering = [r for r in rows if not r.startswith("J3 ")]
    assert all("current-pos" in r and " on " in r and r.endswith(" held") for r in answering)
    assert "no answer" in rows[2] and rows[2].split()[1] == "4"
    assert result.stderr.count("\n") == 1, result.stderr
    assert "J3 (ID 4) does not answer" in result.stderr and "cable and power" in result.stderr
    assert "Traceback" not in result.stderr
    # rest refuses (the arm's state is not known in full), before any write
    assert rest.returncode == 1 and "park rest refuses" in rest.stderr, rest.stderr
    assert now["write_log"] == [] and all(now["torque_on"]) and now["operating_mode"] == [5] * 7


def test_off_with_one_motor_silent_switches_every_motor_off_and_says_one_is_unconfirmed():
    """Torque off needs no state: every motor gets it, past the silent J3 too (its write's reply
    is lost, but it hears the bus and takes it); the six that answer read back torque off, J3's
    row says it does not answer, one line says its torque off is not confirmed, exit 1."""
    with EmulatorProcess(_held_with_j3_silent) as emu:
        result = _park("off", "--yes", "--port", emu.path)
        now = emu.snapshot()
    assert result.returncode == 1, result.stderr
    assert not any(now["torque_on"])  # the emulator's truth: all seven, J3 and those after it
    rows = result.stdout.strip().splitlines()[1:]
    assert all(" off " in r for r in rows if not r.startswith("J3 ")) and "no answer" in rows[2]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and "the arm falls" in lines[0], result.stderr
    assert "J3 (ID 4) does not answer" in lines[1] and "torque off was sent to it too" in lines[1]
    assert "Traceback" not in result.stderr


def test_a_busy_port_is_a_one_line_error(emulator):
    fd = os.open(emulator.path, os.O_RDWR | os.O_NOCTTY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a running crane-hil holds
        result = _park("status", "--port", emulator.path)
    finally:
        os.close(fd)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "busy" in result.stderr


def _held_with_j5_in_error(emu, started: bool) -> None:
    """As a stop after a hardware error on ID 6 (J5) leaves the arm: six held, J5 torque off."""
    _held_at_start(emu, started)
    if started:
        emu.motors[6].raise_hardware_error(0x20)  # Overload is in Shutdown: torque off
        emu._update_torques()


@pytest.fixture
def faulted_emulator():
    emu = EmulatorProcess(_held_with_j5_in_error)
    yield emu
    assert emu.stop()["error"] is None


def test_rest_refuses_while_a_motor_reports_a_hardware_error_and_changes_nothing(faulted_emulator):
    emu = faulted_emulator
    status = _park("status", "--port", emu.path)
    assert status.returncode == 0, status.stderr
    j5 = status.stdout.strip().splitlines()[5]
    assert j5.split()[0] == "J5" and " off " in j5 and " 0x20 " in j5
    assert j5.endswith("limp (hardware error)")
    assert all(row.endswith(" held") for row in status.stdout.strip().splitlines()[1:] if row != j5)
    refused = _park("rest", "--port", emu.path)
    assert refused.returncode == 1 and len(refused.stderr.strip().splitlines()) == 1
    assert "hardware error on J5 (ID 6): 0x20" in refused.stderr and "park reboot" in refused.stderr
    now = emu.snapshot()
    assert now["torque_on"] == [True] * 4 + [False] + [True] * 2 and now["operating_mode"] == [5] * 7


def test_off_switches_every_motor_off_also_beside_one_in_hardware_error(faulted_emulator):
    """A torque-off write answered with the Alert bit (the motor in error) is no failure: every
    motor gets it, not only those before the faulted one."""
    done = _park("off", "--yes", "--port", faulted_emulator.path)
    assert done.returncode == 0, done.stderr
    assert not any(faulted_emulator.snapshot()["torque_on"])


def test_reboot_reboots_only_the_motor_in_error_and_writes_nothing_else(faulted_emulator):
    """J5 (ID 6) in overload, the six others held: one REBOOT of ID 6 and not one other write;
    its error is gone and the held joints are exactly as they were."""
    emu = faulted_emulator
    before = emu.snapshot()
    assert before["hardware_error"] == [0] * 4 + [0x20] + [0] * 2 and before["write_log"] == []
    result = _park("reboot", "--port", emu.path)
    assert result.returncode == 0, result.stderr
    now = emu.snapshot()
    assert now["write_log"] == [(6, -1, b"reboot")]
    assert now["hardware_error"] == [0] * 7
    assert now["torque_on"] == before["torque_on"] and now["operating_mode"] == before["operating_mode"]
    report = " ".join(result.stdout.split())
    assert "J5" in report and "ID 6" in report and "0x20" in report and "0x00" in report
    assert "torque off" in report and "park rest" in report and "Bus Watchdog" in report


def test_reboot_with_no_motor_in_error_writes_nothing(emulator):
    before = emulator.snapshot()
    result = _park("reboot", "--port", emulator.path)
    assert result.returncode == 0, result.stderr
    assert len(result.stdout.strip().splitlines()) == 1 and "no motor" in result.stdout
    now = emulator.snapshot()
    assert now["write_log"] == before["write_log"] == []
    assert all(now["torque_on"]) and now["operating_mode"] == [5] * 7


def _held_with_j5_still_too_hot(emu, started: bool) -> None:
    """J5 (ID 6) in Overheating Error whose cause stays: a reboot latches it again."""
    _held_at_start(emu, started)
    if started:
        emu.motors[6].raise_hardware_error(0x04, persist=True)
        emu._update_torques()


def test_reboot_fails_naming_the_joint_when_its_error_persists():
    with EmulatorProcess(_held_with_j5_still_too_hot) as emu:
        result = _park("reboot", "--port", emu.path)
        now = emu.snapshot()
    assert result.returncode == 1
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert "J5 (ID 6)" in result.stderr and "0x04" in result.stderr
    assert now["write_log"] == [(6, -1, b"reboot")] and now["hardware_error"][4] == 0x04
    assert now["torque_on"] == [True] * 4 + [False] + [True] * 2


def test_park_help_lists_reboot_and_bad_input_is_one_line():
    usage = subprocess.run(CLI + ["--help"], capture_output=True, text=True, timeout=120).stdout
    assert re.search(r"\{[a-z,]*\breboot\b[a-z,]*\}", usage), usage
    bad_baud = _park("reboot", "--port", "/dev/null", "--baud", "0")
    assert bad_baud.returncode == 2 and bad_baud.stderr.count("\n") == 1 and "baud" in bad_baud.stderr
    no_port = _park("reboot", "--port", "/dev/crane-hil-no-such-port")
    assert no_port.returncode == 1 and no_port.stderr.count("\n") == 1
    assert "cannot open port" in no_port.stderr


@pytest.mark.realtime  # park rest: ~10 s of servo motion on the wall clock (see the rest test above)
def test_after_a_reboot_rest_carries_all_seven_joints_to_rest_and_holds_them(faulted_emulator, tmp_path):
    """The whole recovery from a hardware error: rest refuses, reboot clears J5, and rest then
    takes every joint, the rebooted one included, into position control and to the rest posture,
    and holds it there (emulator's truth). At 40 deg/s (a --config file): the default speed's
    slow move is the test above's."""
    emu = faulted_emulator
    config = tmp_path / "fast_rest.toml"
    config.write_text("[stop]\nrest_speed_deg_s = 40.0\n")
    assert _park("rest", "--port", emu.path).returncode == 1
    rebooted = _park("reboot", "--port", emu.path)
    assert rebooted.returncode == 0, rebooted.stderr
    result = _park("rest", "--port", emu.path, "--config", str(config), timeout=180.0)
    now = emu.snapshot()
    assert result.returncode == 0, (result.stderr, now)
    assert np.rad2deg(np.abs(now["q"])).max() < 2.0
    assert all(now["torque_on"])
    assert now["hardware_error"] == [0] * 7
    writes = now["write_log"]
    after_reboot = writes[writes.index((6, -1, b"reboot")) + 1 :]
    torque_enable = ARM.registers.torque_enable.address
    assert (6, torque_enable, b"\x01") in after_reboot  # J5 had torque again for the move
