"""Two processes, as a user runs them: ``crane-hil emulate`` and ``crane-hil run --port``.

Each test starts the emulator as a subprocess, reads its JSON line, runs the driver as a second
subprocess, then SIGINTs the emulator. The emulator's ground-truth log (``emulate --log``) is the
reference: its time base is plant time since the first torque enable.

Functional tests run stepped (``emulate --lockstep`` + ``run --lockstep``): the plant steps one
period per Goal Current write and the driver's clock one period per tick, so their outcome does not
depend on how the host schedules the two processes, and driver time equals truth time. Tests of
wall-clock behaviour (signals, the watchdog, a killed emulator, stalls) are marked ``realtime``;
their bounds follow from the timing policy (README "Timing policy", crane_hil.runtime.timing).
There the driver's log counts from just after its last torque-enable write returned, a few ms
after the truth's t = 0 (7 unicast writes).
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from crane_hil.recording.log import read_log
from crane_hil.runtime.timing import default_max_state_age

CLI = [sys.executable, "-m", "crane_hil"]
PERIOD = 0.002
WATCHDOG_S = 0.100
MAX_STATE_AGE_S = default_max_state_age(WATCHDOG_S)  # 80 ms
PTY_TIMEOUT_S = 0.35e-3 + 2 * PERIOD  # Fast Sync Read wire time + the pty margin (2 periods)


class Emulator:
    """``crane-hil emulate`` in a subprocess; ``paths`` is its JSON line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(CLI + ["emulate", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.paths = json.loads(_readline(self.proc, timeout=60.0))

    def stop(self) -> str:
        """SIGINT; returns stderr; the emulator must exit 130 with one more stdout line, its
        reply latency (kept in ``self.latency``)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        out, err = self.proc.communicate(timeout=30)
        assert self.proc.returncode == 130, err
        (line,) = out.splitlines()
        stopped = json.loads(line)
        assert stopped["stopped"] is True and stopped["replies"] >= 0
        self.latency = stopped["reply_latency_us"]
        assert set(self.latency) == {"p50", "p99", "max"}
        return err

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=30)


def _readline(proc: subprocess.Popen, timeout: float) -> str:
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    if not selector.select(timeout):
        proc.kill()
        raise AssertionError(f"no JSON line within {timeout} s: {proc.communicate()[1]}")
    return proc.stdout.readline()


def _run_args(emu: Emulator, log, *extra: str) -> list[str]:
    return CLI + ["run", "--port", emu.paths["arm"], "--ft-port", emu.paths["ft"],
                  "--pattern", "III", "--log", str(log), *extra]


def _start_run(emu: Emulator, log, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(_run_args(emu, log, *extra), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for_ticks(run: subprocess.Popen, log, size: int = 300_000,
                    timeout: float = 60.0) -> None:
    """Wait until the driver's recording (flushed every 100 ms) has grown to ``size`` bytes,
    a few hundred ms of ticks. Watching the size costs nothing; parsing the log while it grows
    would take CPU from the two processes under test (2 cores)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert run.poll() is None, run.communicate()[1]
        if os.path.exists(log) and os.path.getsize(log) >= size:
            return
        time.sleep(0.02)
    raise AssertionError(f"the run did not record {size} bytes within {timeout} s")


def _series(log, topic: str, field: str) -> tuple[np.ndarray, np.ndarray]:
    messages = log.messages(topic)
    return (np.array([m["t"] for m in messages]), np.array([m[field] for m in messages]))


def _events(log, kind: str) -> list[dict]:
    return [e for e in log.messages("/events") if e["kind"] == kind]


def test_pattern_iii_end_to_end_against_the_ground_truth(tmp_path):
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--lockstep", "--log", str(truth_path))
    try:
        run = subprocess.run(_run_args(emu, run_path, "--lockstep"), capture_output=True,
                             text=True, timeout=300)
    finally:
        emu.stop()
    assert run.returncode == 0, run.stderr
    assert 0.0 < emu.latency["p50"] <= emu.latency["p99"] <= emu.latency["max"]
    truth, driver = read_log(truth_path), read_log(run_path)
    assert not truth.truncated and truth.meta["backend"] == "emulator-truth"
    assert truth.meta["period"] == PERIOD
    assert [e["kind"] for e in truth.messages("/events")][0] == "start"
    # both logs' log_time zero is the wall time of their t = 0 (torque on), not of when each
    # opened (the emulator seconds before the driver, which then tares): a viewer lines them up.
    # Apart by the driver's torque-enable burst, a few ms; 0.5 s leaves room for a host freeze
    assert abs(truth.meta["log_time_zero_ns"] - driver.meta["log_time_zero_ns"]) < 0.5e9

    t, impulse = _series(truth, "/sensor", "L")
    _, force = _series(truth, "/sensor", "F")
    t_end = driver.messages("/joint_state")[-1]["t"]
    assert 7.99 <= t_end <= 8.01
    in_run = t <= t_end + 0.01
    # the momentum limit holds in the true contact (article: <= 10 N*s; the observer's in-advance
    # estimate stops the reshaping a little late)
    assert np.max(np.abs(impulse[in_run, 2])) <= 11.0
    assert np.max(np.abs(impulse[in_run, 2])) >= 9.0              # the run did reach the limit
    last_2s = in_run & (t >= t_end - 2.0)
    assert np.max(np.linalg.norm(force[last_2s], axis=1)) < 0.2  # the arm let go
    # the driver's sensor against the truth: momentum within 0.3 N*s, peak force within 0.5 N
    # (measured: 0.04 N*s and 0.06 N; the sensor resolves 0.04 N, 1 count of noise). The truth
    # is the contact force at each 1 ms physics step; where the impactor leaves the dummy it
    # chatters in single steps of up to 11 N (0.01 N*s each) that the dummy's own mass filters
    # out before the sensor under it: its peak is taken over 10 ms (5 samples).
    t_d, impulse_d = _series(driver, "/sensor", "L")
    _, force_d = _series(driver, "/sensor", "F")
    delta = 0.0  # stepped: driver tick k reads the plant at truth time k * period
    true_at_driver = np.interp(t_d + delta, t, impulse[:, 2])
    assert np.max(np.abs(impulse_d[:, 2] - true_at_driver)) < 0.3
    true_peak = np.min(np.convolve(force[in_run, 2], np.ones(5) / 5, mode="same"))
    assert true_peak < -5.0                                       # it pressed (article: ~5 N)
    assert abs(np.min(force_d[:, 2]) - true_peak) < 0.5
    # the export of the truth: F_meas/L_meas are the true contact force and its integral
    csv_path = tmp_path / "truth.csv"
    export = subprocess.run(CLI + ["export", str(truth_path), "--csv", str(csv_path)],
                            capture_output=True, text=True, timeout=60)
    assert export.returncode == 0, export.stderr
    table = np.genfromtxt(csv_path, delimiter=",", names=True)
    assert table["L_meas_z"] == pytest.approx(impulse[:, 2], abs=1e-6)
    assert table["F_meas_z"] == pytest.approx(force[:, 2], abs=1e-6)
    # the truth log's motor fields: torque on during the run, no watchdog trip while it ran; at
    # the end the servos' own position control holds the arm (category-2 stop)
    states = truth.messages("/joint_state")
    during = [s for s in states if 0.1 < s["t"] < t_end - 0.1]
    assert all(all(s["torque_enabled"]) and s["operating_mode"] == [0] * 7 for s in during)
    assert not any(any(s["watchdog_tripped"]) for s in states if s["t"] < t_end)
    assert states[-1]["torque_enabled"] == [True] * 7 and states[-1]["operating_mode"] == [5] * 7


@pytest.mark.realtime
def test_ctrl_c_during_a_run_exits_130_with_the_arm_held(tmp_path):
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--log", str(truth_path))
    try:
        run = _start_run(emu, run_path, "--duration", "3")
        _wait_for_ticks(run, run_path)
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=60)
        time.sleep(0.05)
    finally:
        emu.stop()
    assert run.returncode == 130, err
    driver, truth = read_log(run_path), read_log(truth_path)
    assert not driver.truncated
    stop = _events(driver, "stop")[0]
    assert stop["message"] == "interrupted by signal"
    last_tick = driver.messages("/joint_state")[-1]["t"]
    assert last_tick > 0.1                                   # the loop was running
    assert stop["t"] - 0.1 <= last_tick <= stop["t"]        # data up to the signal
    last = truth.messages("/joint_state")[-1]
    assert last["torque_enabled"] == [True] * 7 and last["operating_mode"] == [5] * 7
    # and the servos took over right after the signal (truth time ~ driver time + a few ms)
    held = [s["t"] for s in truth.messages("/joint_state") if s["operating_mode"] == [5] * 7]
    assert held and stop["t"] - 0.05 <= held[0] and held[0] - last_tick < 0.2


@pytest.mark.realtime
def test_driver_killed_the_bus_watchdog_stops_the_motors(tmp_path):
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--log", str(truth_path))
    try:
        run = _start_run(emu, run_path, "--duration", "3")
        _wait_for_ticks(run, run_path)
        run.kill()
        run.communicate(timeout=30)
        time.sleep(0.3)                                  # > the 100 ms watchdog
    finally:
        emu.stop()
    truth = read_log(truth_path)
    trips = _events(truth, "watchdog")
    assert len(trips) == 1 and trips[0]["data"]["ids"] == [2, 3, 4, 5, 6, 7, 8]
    last_instruction = trips[0]["data"]["last_instruction_t"]
    silent = trips[0]["t"] - last_instruction
    assert WATCHDOG_S <= silent <= WATCHDOG_S + PERIOD
    # the driver was running right up to the kill (its log may miss its last 100 ms)
    driver = read_log(run_path)
    assert driver.truncated
    assert 0.0 <= last_instruction - driver.messages("/joint_state")[-1]["t"] < 0.2
    # the motors' own state: output 0 from the trip on, torque enable left on, watchdog -1
    states = truth.messages("/joint_state")
    after = [s for s in states if s["t"] >= trips[0]["t"]]
    before = [s for s in states if last_instruction - 0.05 < s["t"] < last_instruction]
    assert after[0]["t"] - trips[0]["t"] <= PERIOD
    assert all(s["current"] == [0.0] * 7 and s["goal_current"] == [0.0] * 7 for s in after)
    assert all(s["watchdog_tripped"] == [True] * 7 for s in after)
    assert all(s["torque_enabled"] == [True] * 7 for s in after)
    assert before and all(any(c != 0.0 for c in s["current"]) for s in before)


@pytest.mark.realtime
def test_emulator_killed_the_driver_stops_naming_the_port(tmp_path):
    run_path = tmp_path / "run.mcap"
    emu = Emulator()
    try:
        run = _start_run(emu, run_path, "--duration", "3")
        _wait_for_ticks(run, run_path)
        emu.proc.kill()
        killed = time.monotonic()
        _, err = run.communicate(timeout=60)
        exited = time.monotonic()
    finally:
        emu.kill()
    assert run.returncode != 0
    assert "Traceback" not in err
    assert emu.paths["arm"] in err or emu.paths["ft"] in err, err
    driver = read_log(run_path)
    faults = _events(driver, "fault")
    assert faults, driver.messages("/events")
    named = faults[0]["message"]
    assert emu.paths["arm"] in named or emu.paths["ft"] in named
    # a killed process closes its ptys only as it exits, so reads after the kill may time out
    # before one fails at once: the timing policy bounds it by the state age (80 ms), plus the
    # read in flight and the period of the last good tick
    last_tick = driver.messages("/joint_state")[-1]["t"]
    assert last_tick > 0.1
    assert faults[0]["t"] - last_tick <= MAX_STATE_AGE_S + PTY_TIMEOUT_S + PERIOD
    assert exited - killed < 10.0


def _freeze(run: subprocess.Popen, seconds: float) -> float:
    """SIGSTOP the driver for ``seconds`` (as a VM or the OS freezes a process), then SIGCONT;
    returns the time.monotonic() it ran again."""
    run.send_signal(signal.SIGSTOP)
    time.sleep(seconds)
    run.send_signal(signal.SIGCONT)
    return time.monotonic()


@pytest.mark.realtime
def test_a_20_ms_freeze_of_the_driver_is_ridden_out(tmp_path):
    """20 ms frozen in the press (a quarter of max_state_age): the run completes and releases;
    the deadlines it slept through are reported as missed ticks."""
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    summary_path = tmp_path / "run.json"
    emu = Emulator("--log", str(truth_path))
    try:
        run = _start_run(emu, run_path, "--summary", str(summary_path))
        _wait_for_ticks(run, run_path)
        time.sleep(3.5)                                   # into the press (contact at ~2.6 s)
        _freeze(run, 0.020)
        _, err = run.communicate(timeout=120)
    finally:
        emu.stop()
    assert run.returncode == 0, err
    loop = json.loads(summary_path.read_text())["loop"]
    assert loop["missed_ticks"] >= 5 and loop["longest_miss"] >= 5
    truth = read_log(truth_path)
    t, impulse = _series(truth, "/sensor", "L")
    _, force = _series(truth, "/sensor", "F")
    t_end = read_log(run_path).messages("/joint_state")[-1]["t"]
    in_run = t <= t_end
    assert np.max(np.abs(impulse[in_run, 2])) <= 11.0
    assert np.max(np.linalg.norm(force[in_run & (t >= 6.0)], axis=1)) < 0.2


@pytest.mark.realtime
def test_a_400_ms_freeze_of_the_driver_is_a_safety_stop(tmp_path):
    """400 ms frozen (longer than max_state_age and the 100 ms Bus Watchdog): once it runs again
    the driver sees the watchdog trip or that its newest state is too old and stops (exit 3)
    within 2 s, never commanding on in current control. The watchdog left the arm limp, but
    the bus answers: the stop hands it to the servos' position control, which hold it."""
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--log", str(truth_path))
    try:
        run = _start_run(emu, run_path, "--duration", "4")
        _wait_for_ticks(run, run_path)
        resumed = _freeze(run, 0.400)
        _, err = run.communicate(timeout=60)
        exited = time.monotonic()
        time.sleep(1.5)  # the arm after the driver: held, at rest
    finally:
        emu.stop()
    assert run.returncode == 3, err
    assert exited - resumed < 2.0
    # the first read after the freeze notices it: the motors report the watchdog trip (the
    # error poll is due), or the state is too old
    fault = _events(read_log(run_path), "fault")[0]
    if "Bus Watchdog tripped" in fault["message"]:
        assert "Bus Watchdog tripped" in err
    else:
        assert "newest valid arm state is" in err
        age_ms = float(fault["message"].split("state is ")[1].split(" ms")[0])
        assert age_ms >= 400.0
    truth = read_log(truth_path)
    trip = _events(truth, "watchdog")[0]["t"]
    states = truth.messages("/joint_state")
    after = [m for m in states if m["t"] > trip]
    # limp from the trip until the driver ran again, no goal acting; then a fresh goal (torque
    # off and on: no earlier goal came back), the hold reaction, and the hand-over
    limp = [m for m in after if m["t"] < trip + 0.25]
    assert all(m["goal_current"] == [0.0] * 7 and m["current"] == [0.0] * 7 for m in limp)
    held = [m for m in after if m["operating_mode"] == [5] * 7 and all(m["torque_enabled"])]
    assert held and held[-1] is states[-1]
    # handed over after the freeze (0.3 s left of it) and the 0.5 s hold reaction, + margin
    assert held[0]["t"] - trip < 0.3 + 0.5 + 0.5
    last_s = [m for m in held if m["t"] > held[-1]["t"] - 0.5]
    travel = np.rad2deg(np.ptp([m["q"] for m in last_s], axis=0))
    assert travel.max() < 1.0  # at rest, held


@pytest.mark.realtime
def test_a_200_ms_freeze_in_the_press_trips_the_watchdog_and_the_arm_is_caught_off_the_hand(tmp_path):
    """200 ms frozen while pressing the dummy: the Bus Watchdog trips after 100 ms and the arm
    goes limp onto the dummy. Once the driver runs again the bus answers: current control
    restarts, the hold reaction damps the arm, the stop backs it off the dummy and the servos
    hold it (exit 3). Judged by the ground truth after the driver exited: held, off the hand."""
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--log", str(truth_path))
    try:
        run = _start_run(emu, run_path)
        _wait_for_ticks(run, run_path)
        time.sleep(3.0)                                   # into the press (contact at ~2.6 s)
        _freeze(run, 0.200)
        _, err = run.communicate(timeout=60)
        time.sleep(1.5)  # the arm after the driver
    finally:
        emu.stop()
    assert run.returncode == 3, err
    truth = read_log(truth_path)
    trip = _events(truth, "watchdog")[0]["t"]
    states = truth.messages("/joint_state")
    q_trip = next(m["q"] for m in states if m["t"] >= trip)
    last = states[-1]
    assert last["operating_mode"] == [5] * 7 and all(last["torque_enabled"])
    # limp for the freeze's last 100 ms, then caught: the arm sank a little, it did not fall
    sank = np.rad2deg(np.abs(np.array(last["q"]) - q_trip))[[1, 3]].max()
    assert sank < 10.0
    forces = [np.linalg.norm(m["F"]) for m in truth.messages("/sensor") if m["t"] > last["t"] - 1.0]
    assert max(forces) < 1.0  # off the dummy: the hand is free


def test_a_1_khz_run_limits_the_impulse_and_releases_the_hand(tmp_path):
    """``--period 0.001`` stepped: the whole hardware path (Dynamixel driver, DynPick, emulator)
    at 1 kHz. Short: it ends 0.3 s after the release (the reshaping acts at ~3.9 s)."""
    truth_path, run_path = tmp_path / "truth.mcap", tmp_path / "run.mcap"
    emu = Emulator("--lockstep", "--period", "0.001", "--log", str(truth_path))
    try:
        run = subprocess.run(
            _run_args(emu, run_path, "--lockstep", "--period", "0.001", "--duration", "4.3"),
            capture_output=True, text=True, timeout=300)
    finally:
        emu.stop()
    assert run.returncode == 0, run.stderr
    truth, driver = read_log(truth_path), read_log(run_path)
    assert driver.meta["period"] == 0.001 and truth.meta["period"] == 0.001
    ticks = driver.messages("/joint_state")
    assert 4.29 <= ticks[-1]["t"] <= 4.31 and len(ticks) >= 4300
    t, impulse = _series(truth, "/sensor", "L")
    _, force = _series(truth, "/sensor", "F")
    in_run = t <= 4.31
    assert 9.0 <= np.max(np.abs(impulse[in_run, 2])) <= 11.0      # the limit acted, and held
    assert _events(driver, "reshaping-started")
    released = in_run & (t >= 4.1)
    assert np.max(np.linalg.norm(force[released], axis=1)) < 0.2  # the hand is free


@pytest.mark.parametrize("wait", ["block", "spin"])
def test_a_run_without_a_force_sensor_completes(tmp_path, wait):
    """``--ft-port`` is optional: without a sensor no record can be late (the force cap uses F̂),
    so the run goes past the 80 ms sensor-age limit and completes; the same with the driver
    polling for replies (``--bus-wait spin``), which the recording's configuration says."""
    run_path = tmp_path / "run.mcap"
    emu = Emulator("--lockstep", "--no-ft")
    try:
        run = subprocess.run(CLI + ["run", "--port", emu.paths["arm"], "--log", str(run_path),
                                    "--duration", "1", "--lockstep", "--bus-wait", wait],
                             capture_output=True, text=True, timeout=300)
    finally:
        emu.stop()
    assert run.returncode == 0, run.stderr
    driver = read_log(run_path)
    assert driver.meta["config"]["loop"]["bus_wait"] == wait
    # the summary carries the driver's counts: 1 s at 2 ms, one state read a tick
    bus = json.loads(run_path.with_suffix(".summary.json").read_text())["bus"]
    assert bus["reads"] >= 500 and bus["read_failures"] == 0 and bus["hold_resends"] == 0
    assert driver.messages("/joint_state")[-1]["t"] >= 0.99
    assert not _events(driver, "fault")


def test_fault_times_count_from_the_run_start(tmp_path):
    """``--fault voltage:v=9.0,at=1.0``: the driver sees 9 V about 1 s into its own run, however
    long the emulator had been waiting before (the supervisor stops it, torque off)."""
    run_path = tmp_path / "run.mcap"
    emu = Emulator("--lockstep", "--fault", "voltage:v=9.0,at=1.0")
    try:
        time.sleep(1.5)                               # the emulator's age must not matter
        run = subprocess.run(_run_args(emu, run_path, "--duration", "3", "--lockstep"),
                             capture_output=True, text=True, timeout=300)
    finally:
        emu.stop()
    assert run.returncode == 3, run.stderr
    assert "input voltage 9.0" in run.stderr
    fault = _events(read_log(run_path), "fault")[0]
    # voltage is polled every 4th error poll (20 ms each): seen within 0.1 s of the fault
    assert 1.0 <= fault["t"] <= 1.1, fault


@pytest.mark.parametrize("spec", ["voltage:v=x", "disconnect:at=-1", "ft-saturate:axis=9",
                                  "melt:at=1"])
def test_bad_fault_specs_are_one_line_listing_every_form(spec):
    result = subprocess.run(CLI + ["emulate", "--fault", spec], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1
    for form in ("voltage:v=9.0,at=T", "disconnect:at=T", "ft-silent:at=T", "ft-freeze:at=T",
                 "ft-saturate:axis=2,at=T", "since the first torque enable"):
        assert form in result.stderr
