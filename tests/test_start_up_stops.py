"""Stops in the start-up, while torque comes on, and a hardware error the end-of-run stop finds:
``crane-hil run --port`` against the emulator, judged by the emulator's ground truth after the
driver exited (torque, mode, whether the arm fell), the exit code and the driver's last words.

The signals land at one exact point of the start-up (``signal_in_start_up.py`` sends them from
inside the driver), not at a time that races the millisecond the torque-on takes. What these
tests assert does not depend on the host's timing: the start-up has no deadline, and a held arm
stays where it is however late it is looked at.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from emulator_process import EmulatorProcess
from test_e2e_emulator import Emulator, _run_args

from crane_hil.emulator.faults import Fault
from crane_hil.model.postures import START_POSTURE_DEG
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.recording.log import read_log

ARM = load_arm_profile("crane_x7")
HOOKED = [sys.executable, str(Path(__file__).with_name("signal_in_start_up.py"))]
TORQUE_ENABLE = ARM.registers.torque_enable.address
#: how long the ground truth is watched after the driver exited, s
AFTER_S = 1.5
#: a held joint moves less than this meanwhile, deg (a limp J2 falls tens of degrees in 0.3 s)
HELD_DEG = 2.0


def _run(emu: EmulatorProcess, log: Path, *extra: str, hooked: tuple[str, str] | None = None):
    args = ["--port", emu.path, "--pattern", "III", "--log", str(log), "--duration", "0.5", *extra]
    command = HOOKED + list(hooked) + args if hooked else [sys.executable, "-m", "crane_hil", "run", *args]
    # run in tmp_path: the driver imports crane_hil as the test does (PYTHONPATH), not the cwd's
    return subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=log.parent)


def _truth_after_exit(emu: EmulatorProcess) -> tuple[dict, float]:
    """The emulator's state AFTER_S after the driver exited, and the largest J2/J4 travel
    (deg) from where they were at the exit."""
    at_exit = emu.snapshot()
    time.sleep(AFTER_S)
    later = emu.snapshot()
    travel = np.rad2deg(np.abs(np.array(later["q"]) - np.array(at_exit["q"])))[[1, 3]]
    return later, float(travel.max())


def _torque_on_writes(snapshot: dict) -> list:
    return [w for w in snapshot["write_log"] if w[1] == TORQUE_ENABLE and w[2] == b"\x01"]


def test_a_signal_before_any_torque_leaves_a_limp_arm_untouched_and_says_so(tmp_path):
    with EmulatorProcess() as emu:
        run = _run(emu, tmp_path / "run.mcap", hooked=("INT", "before-torque"))
        truth, _ = _truth_after_exit(emu)
    assert run.returncode == 130, run.stderr
    assert "torque never came on: the arm is as the run found it" in run.stderr
    assert "falls" not in run.stderr and "Traceback" not in run.stderr
    assert truth["torque_on"] == [False] * 7 and not _torque_on_writes(truth)
    assert truth["run_time"] is None  # no torque ever came on: the emulator's run never started


@pytest.mark.parametrize(("sig", "code"), [("INT", 130), ("TERM", 143), ("HUP", 129)])
def test_a_signal_while_torque_comes_on_leaves_the_arm_held(sig, code, tmp_path):
    with EmulatorProcess() as emu:
        run = _run(emu, tmp_path / "run.mcap", hooked=(sig, "torque-sent"))
        truth, travel = _truth_after_exit(emu)
    assert run.returncode == code, run.stderr
    assert "arm held by the servos' position control" in run.stderr, run.stderr
    assert "falls" not in run.stderr and "Traceback" not in run.stderr
    assert truth["torque_on"] == [True] * 7 and truth["operating_mode"] == [5] * 7
    assert travel < HELD_DEG
    recording = read_log(tmp_path / "run.mcap")
    assert not recording.messages("/joint_state")  # the signal came in the start-up, no tick ran
    stop = [e for e in recording.messages("/events") if e["kind"] == "stop-category"]
    assert stop and stop[-1]["data"]["category"] == 2


def _j4_in_error_at_torque_on(emu, started: bool) -> None:
    if not started:
        emu.inject(Fault("hwerror", dxl_id=5, bits=0x20, at=0.0))  # as the first torque comes on


def test_a_hardware_error_at_torque_on_holds_the_six_healthy_joints_and_names_j4(tmp_path):
    with EmulatorProcess(_j4_in_error_at_torque_on) as emu:
        run = _run(emu, tmp_path / "run.mcap")
        truth, _ = _truth_after_exit(emu)
    assert run.returncode == 3, run.stderr
    assert "safety stop: start-up stopped while switching torque on" in run.stderr
    assert "hardware error on J4 (ID 5): 0x20" in run.stderr
    assert "arm held by the servos' position control except J4" in run.stderr
    assert truth["hardware_error"][3] == 0x20
    assert truth["torque_on"] == [True, True, True, False, True, True, True]
    assert truth["operating_mode"] == [5] * 7
    # J2 (the shoulder) holds; the faulted J4 sinks on its gears, as the policy accepts
    assert abs(np.rad2deg(truth["q"][1]) - START_POSTURE_DEG[1]) < 5.0


def _lost_replies_at_torque_on(emu, started: bool) -> None:
    if not started:  # the replies after the first Goal Current write: torque-on's read back
        emu.inject(Fault("drop", tick=1, count=2))
        emu.inject(Fault("corrupt", tick=1, count=2))


def test_lost_and_corrupt_replies_while_torque_comes_on_are_tried_again(tmp_path):
    with EmulatorProcess(_lost_replies_at_torque_on) as emu:
        run = _run(emu, tmp_path / "run.mcap")
        truth, travel = _truth_after_exit(emu)
    assert run.returncode == 0, run.stderr
    assert "arm held by the servos' position control" in run.stderr
    assert truth["torque_on"] == [True] * 7 and truth["operating_mode"] == [5] * 7
    assert travel < HELD_DEG


def test_a_hardware_error_found_by_the_end_of_run_stop_is_a_safety_stop(tmp_path):
    """Stepped: the fault fires on the first packet after the run's last Goal Current write
    (one at the start-up, one per tick: 1 + 0.5 s / 2 ms + 1), i.e. on the stop's first read,
    after the loop's last look at the motors."""
    truth_path = tmp_path / "truth.mcap"
    emu = Emulator("--lockstep", "--log", str(truth_path), "--fault", "hwerror:id=5,bits=0x20,tick=252")
    try:
        run = subprocess.run(_run_args(emu, tmp_path / "run.mcap", "--lockstep", "--duration", "0.5"),
                             capture_output=True, text=True, timeout=120)
        time.sleep(0.5)
    finally:
        emu.stop()
    assert run.returncode == 3, run.stderr
    assert "hardware error on J4 (ID(s) [5]) found by the end-of-run stop" in run.stderr
    assert "arm held by the servos' position control except J4" in run.stderr
    assert "faults                                  none" not in run.stdout
    last = read_log(truth_path).messages("/joint_state")[-1]
    assert last["hardware_error"][3] == 0x20
    assert last["torque_enabled"] == [True, True, True, False, True, True, True]
    assert last["operating_mode"] == [5] * 7
    summary = read_log(tmp_path / "run.mcap").messages("/events")
    assert any(e["kind"] == "fault" and "J4" in e["message"] for e in summary)

