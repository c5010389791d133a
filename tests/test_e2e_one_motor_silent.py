"""One motor goes silent in the press, as a user meets it: ``crane-hil emulate --lockstep --fault
drop:id=4,...,count=all`` (J3's status packets are lost from then on; the motor still hears the
bus) and ``crane-hil run --port --lockstep --pattern I`` (pressing the dummy from about 2.5 s on).
Every Fast Sync Read fails with it, the run stops on the state age, and the stop reads the motors
one by one: the six that answer are held, J3 is sent the same hold from the loop's last good
state, unconfirmed, and the six back off the dummy by their servos, J3 kept still. Judged, after
the driver has exited, by the emulator's ground truth (as tests/test_e2e_stops.py judges every
stop).

Stepped on both sides, so the outcome does not depend on how the host schedules the two
processes. The shorter state-age limit (20 ms) only shortens the blind interval the stepped run
waits through before its stop: each failed read waits out the stepped reply timeout (100 ms of
wall time), and 40 of them at the default 80 ms would cost 4 s instead of 1 s."""

from __future__ import annotations

import json

import numpy as np
from test_e2e_stops import AFTER_S, _exit_time, _held_after_exit, _stepped_run_then_truth

from crane_hil.recording.log import read_log

J3 = 2


def test_one_motor_silent_in_the_press_ends_with_the_hand_released_six_held_and_it_named(tmp_path):
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    run = _stepped_run_then_truth(truth_path, run_path, "drop:id=4,at=3.0,count=all", run_options=(
        "--pattern", "I", "--duration", "3.5", "--max-state-age", "0.02"))
    # a fault exit, whose last line names the silent joint, its ID, what was sent, what to do
    assert run.returncode == 3, run.stderr
    assert "J3 (ID 4) did not answer" in run.stderr
    assert "could not be confirmed" in run.stderr
    assert "the joints that answer backed the tool off" in run.stderr
    assert "cable and power" in run.stderr and "crane-hil park status" in run.stderr
    assert "torque off" not in run.stderr
    truth = read_log(truth_path)
    pressed = [np.linalg.norm(m["F"]) for m in truth.messages("/sensor") if 2.8 <= m["t"] <= 3.0]
    assert min(pressed) > 3.0  # the tool was on the dummy when J3 went silent
    exited_at = _exit_time(truth)
    travel, force, last = _held_after_exit(truth, exited_at)
    assert travel < 2.0 and force < 1.0
    # the six that answer: torque on, current-based position control, braking on their own
    # after the driver has gone (their Bus Watchdog tripped)
    six = [i for i in range(7) if i != J3]
    assert all(last["torque_enabled"][i] and last["operating_mode"][i] == 5 for i in six)
    assert all(last["watchdog_tripped"])
    # J3's hold was sent in the same Sync Writes: this motor still hears the bus, so it holds
    # too, and the whole arm is still
    assert last["torque_enabled"][J3] and last["operating_mode"][J3] == 5
    states = [s for s in truth.messages("/joint_state") if exited_at <= s["t"] <= exited_at + AFTER_S]
    q = np.array([s["q"] for s in states])
    assert np.rad2deg(np.ptp(q, axis=0)).max() < 2.0
    # the recording and the summary name it too
    stops = [e for e in read_log(run_path).messages("/events") if e["kind"] == "stop-category"]
    assert stops[-1]["data"]["category"] == 2 and stops[-1]["data"]["silent_joints"] == ["J3"]
    assert "the joints that answer backed the tool off" in stops[-1]["message"]
    assert 0.01 < stops[-1]["data"]["backoff_m"] < 0.03  # taken at arrival, within 1 deg a joint
    summary = json.loads(run_path.with_suffix(".summary.json").read_text())
    assert summary["stop"]["silent_joints"] == ["J3"] and summary["stop"]["left_alone"] == []
    assert summary["stop"]["backoff_m"] == stops[-1]["data"]["backoff_m"]
    assert summary["bus"]["read_failures"] > 0  # every read the silent J3 failed, counted
