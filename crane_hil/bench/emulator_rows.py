"""The emulator rows of the bench matrix: the real Dynamixel and DynPick drivers in one process,
``crane-hil emulate --fault SPEC --log TRUTH`` in another, as a user would run them.

Rows run stepped (``emulate --lockstep`` + ``run --lockstep``): the plant steps one period per Goal
Current write and the driver's clock one period per tick, so a row's outcome does not depend on the
host's scheduling, and driver time is the emulator's run clock (a fault's ``at`` counts from the
first torque enable). A row whose fault is about wall time (``realtime``: late replies) runs as a
user would, on the wall clock; its driver clock starts a few ms after the emulator's run clock
(its seven torque-enable writes), taken as 2 ms. "Detected" is when the driver handled the fault
(its fault event); a wall-clock row counts it from when the emulator fired the fault (its ground
truth), not from when the fault was due. Bus bounds follow the timing policy: replies that stop
coming are tolerated until the newest state is older than ``safety.max_state_age`` (80 ms). The
final motor state comes from the emulator's ground truth, not from the driver's word.
"""

from __future__ import annotations

import json
import math
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from crane_hil.bench.cases import AFTER_S
from crane_hil.bench.sim_rows import PERIOD, BenchRow, FaultCase, judge, recording_intact
from crane_hil.errors import CraneHilError
from crane_hil.recording.log import read_log
from crane_hil.runtime.timing import DEFAULT_WATCHDOG_S, default_max_state_age
from crane_hil.sim.servo import POSITION_MODES

CLI = [sys.executable, "-m", "crane_hil"]
START_OFFSET_S = 0.002  # wall-clock rows: driver t = emulator run time - this
TIMEOUT_S = 2 * PERIOD  # the driver's reply deadline on a pty (2 periods)
MAX_STATE_AGE_S = default_max_state_age(DEFAULT_WATCHDOG_S)  # 80 ms
T = 1.5

EMULATOR_CASES: tuple[FaultCase, ...] = (
    FaultCase(
        "emu-dropped-replies",
        "ID 4 (J3) stops replying",
        "torque-off",  # the state is too old; the stop finds the six that answer and holds them
        MAX_STATE_AGE_S + 2 * PERIOD,
        backend="emulator",
        emulator_faults=(f"drop:id=4,at={T},count=all",),
        silent_joints=(2,),
    ),
    FaultCase(
        "emu-corrupt-crc",
        "ID 5 (J4) replies with a bad CRC",
        "torque-off",
        MAX_STATE_AGE_S + 2 * PERIOD,
        backend="emulator",
        emulator_faults=(f"corrupt:id=5,at={T},count=all",),
        silent_joints=(3,),
    ),
    FaultCase(
        "emu-delayed-replies",
        "every reply 150 ms late (> max_state_age)",
        "torque-off",
        MAX_STATE_AGE_S + 2 * TIMEOUT_S + 2 * PERIOD,  # the read in flight and the next
        backend="emulator",
        emulator_faults=(f"delay:ms=150,at={T},count=all",),
        realtime=True,
    ),
    FaultCase(
        "emu-hardware-error",
        "ID 6 (J5) overload error 0x20",
        "hold",  # the bus answers: the other six hold the arm, J5's servo has cut its torque
        0.050,
        backend="emulator",
        emulator_faults=(f"hwerror:id=6,bits=0x20,at={T}",),
        limp_joints=(4,),
    ),
    FaultCase(
        "emu-voltage-drop",
        "supply reads 8.0 V",
        "hold",
        0.100,
        backend="emulator",
        emulator_faults=(f"voltage:v=8.0,at={T}",),
    ),
    FaultCase(
        "emu-disconnect",
        "the arm's port goes away",
        "torque-off",
        2 * PERIOD + TIMEOUT_S,
        backend="emulator",
        emulator_faults=(f"disconnect:at={T}",),
        realtime=True,  # only the Bus Watchdog (wall time) can stop motors whose port is gone
    ),
    FaultCase(
        "emu-ft-silent",
        "DynPick stops answering",
        "release",
        MAX_STATE_AGE_S + 2 * PERIOD,
        backend="emulator",
        emulator_faults=(f"ft-silent:at={T}",),
    ),
    FaultCase(
        "emu-ft-frozen",
        "DynPick repeats its last record",
        "release",
        28 * PERIOD,
        backend="emulator",
        emulator_faults=(f"ft-freeze:at={T}",),
    ),
    FaultCase(
        "emu-ft-saturated",
        "DynPick Fz at full scale",
        "release",
        2 * PERIOD,
        backend="emulator",
        emulator_faults=(f"ft-saturate:axis=2,at={T}",),
    ),
)


def _read_json_line(proc: subprocess.Popen, timeout: float) -> dict[str, str]:
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    if not selector.select(timeout):
        proc.kill()
        raise CraneHilError(
            f"crane-hil emulate printed nothing within {timeout:.0f} s: {proc.communicate()[1].strip()}"
        )
    return json.loads(proc.stdout.readline())


def _final_motors(truth_path: Path) -> tuple[list[dict[str, Any]], float | None]:
    """Each motor's last state in the ground truth (torque register, present current, watchdog,
    operating mode), and the largest force on the dummy over its last :data:`AFTER_S` (the
    emulator is stopped that long after the driver exited), N."""
    log = read_log(truth_path)
    states = log.topics.get("/joint_state", [])
    if not states:
        nan = float("nan")
        return [{"joint": f"J{i + 1}", "torque": True, "current_A": nan} for i in range(7)], None
    last = states[-1]
    motors = []
    for i in range(7):
        tripped = bool(last.get("watchdog_tripped", [False] * 7)[i])
        torque = bool(last.get("torque_enabled", [True] * 7)[i])
        mode = int(last.get("operating_mode", [0] * 7)[i])
        held = torque and mode in POSITION_MODES  # a watchdog trip only brakes these
        motors.append(
            {
                "joint": f"J{i + 1}",
                "torque": held or (torque and not tripped),
                "current_A": float(last["current"][i]),
                "watchdog_tripped": tripped,
                "operating_mode": mode,
                "held": held,
            }
        )
    end = last["t"]
    forces = [math.hypot(*m["F"]) for m in log.topics.get("/sensor", []) if m["t"] > end - AFTER_S]
    return motors, (max(forces) if forces else None)


def run_emulator_case(case: FaultCase, folder: Path) -> BenchRow:
    """``case`` through two processes (stepped unless ``case.realtime``); judged like a simulated
    row. A wall-clock row whose run stopped before the emulator fired its fault (a host that
    stalled the emulator past the state-age limit first: the row tested nothing) runs once more,
    and says so; a second such run fails the row."""
    row = _run_once(case, folder)
    if not (case.realtime and _stopped_before_the_fault(row)):
        return row
    again = folder / "again"
    again.mkdir(exist_ok=True)
    row = _run_once(case, again)
    row.message += " (run twice: the first run stopped before the emulator fired the fault)"
    return row


def _stopped_before_the_fault(row: BenchRow) -> bool:
    return row.detected_at_s is not None and row.detected_at_s < row.injected_at_s - 1e-9


def _run_once(case: FaultCase, folder: Path) -> BenchRow:
    truth, driver_log = folder / f"{case.name}-truth.mcap", folder / f"{case.name}.mcap"
    stepped = [] if case.realtime else ["--lockstep"]
    args = ["emulate", "--log", str(truth), *stepped]
    for spec in case.emulator_faults:
        args += ["--fault", spec]
    emulator = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    message = ""
    try:
        ports = _read_json_line(emulator, timeout=60.0)
        run = subprocess.run(
            CLI
            + [
                "run",
                "--port",
                ports["arm"],
                "--ft-port",
                ports["ft"],
                "--duration",
                str(case.duration),
                "--log",
                str(driver_log),
                "--summary",
                str(folder / f"{case.name}.json"),
                *stepped,
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        message = run.stderr.strip().splitlines()[-1] if run.stderr.strip() else "no fault"
        time.sleep(AFTER_S + 0.2)  # the ground truth of what the arm does after the driver exits
    finally:
        if emulator.poll() is None:
            emulator.send_signal(signal.SIGINT)
        try:
            emulator.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            emulator.kill()
            emulator.communicate()
    detected = reaction = None
    if driver_log.exists():
        try:
            events = read_log(driver_log).topics.get("/events", [])
        except CraneHilError:
            events = []
        faults = [e for e in events if e.get("kind") == "fault" and "detected_at" in e.get("data", {})]
        offset = 0.0
        if case.realtime:
            # the emulator's run clock starts at the first torque-enable write, the driver's
            # after the last one: the driver says how long its seven writes took
            enabled = [e for e in events if e.get("kind") == "torque-on"]
            offset = enabled[0]["data"].get("enable_s", START_OFFSET_S) if enabled else START_OFFSET_S
        if faults:
            # the event's own time: when the fault was handled, after the read that timed out
            detected = faults[0]["t"] + offset
            reaction = faults[0]["data"].get("reaction")
    motors, force_after = _final_motors(truth) if truth.exists() else ([], None)
    intact = driver_log.exists() and recording_intact(driver_log)
    missing = () if motors else ("no ground truth from the emulator",)
    at = case.at
    if case.realtime:
        # on the wall clock the emulator fires the fault when its service loop gets to it, which
        # on a loaded host can be ms after ``at``: the driver's detection counts from then
        fired = _fault_fired_at(truth) if truth.exists() else None
        at = case.at if fired is None else max(case.at, fired)
    return judge(case, at, detected, reaction, motors, intact, message, missing,
                 force_after_n=force_after)


def _fault_fired_at(truth_path: Path) -> float | None:
    """When the emulator fired the first fault (its run clock, s), from its ground truth."""
    try:
        events = read_log(truth_path).topics.get("/events", [])
    except CraneHilError:
        return None
    return next((e["t"] for e in events if e.get("kind") == "fault"), None)
