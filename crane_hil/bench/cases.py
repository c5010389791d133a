"""The bench matrix's vocabulary: a fault case, its row, and how a row is judged.

Shared by the simulated rows (:mod:`crane_hil.bench.sim_rows`) and the emulator rows
(:mod:`crane_hil.bench.emulator_rows`); an expectation is written once, in a case.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from crane_hil.errors import CraneHilError
from crane_hil.recording.log import read_log

PERIOD = 0.002
FAULT_AT = 1.5  # s after the start: the arm holds its start pose, before the descent
#: how long after the driver's stop the ground truth is watched, s, and the force allowed then, N
AFTER_S = 3.0
AFTER_FORCE_N = 1.0
#: the arm's end state each reaction must leave (IEC 60204-1 category 2 holds, 0 cuts the power)
END_STATE = {"hold": "held", "release": "held", "torque-off": "limp"}


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix.

    name: short id; what: the fault in words; reaction: the expected supervisor reaction;
    detect_within_s: largest delay from injection to detection; sim_faults: SimFaults fields
    (backend "sim"); emulator_faults: ``crane-hil emulate --fault`` specs (backend "emulator");
    overrides: config overrides (dotted keys); duration: run length, s; at: injection time, s.
    limp_joints: joints (indices, J1 = 0) a held end state leaves limp: their motors are in
    hardware error (torque off until a reboot); the others must be held.
    silent_joints: joints whose motors stop answering while the others answer: whatever the
    reaction, the stop holds the others, and sends the silent one its hold unconfirmed; the
    emulator's silent motor still hears the bus, so the whole arm must end held.
    realtime: an emulator row that runs on the wall clock (its fault is about time); the others
    run stepped (``--lockstep``), so their outcome does not depend on the host's scheduling.
    """

    name: str
    what: str
    reaction: str
    detect_within_s: float
    backend: str = "sim"
    sim_faults: dict[str, Any] = field(default_factory=dict)
    emulator_faults: tuple[str, ...] = ()
    overrides: dict[str, Any] = field(default_factory=dict)
    duration: float = 2.5
    at: float = FAULT_AT
    limp_joints: tuple[int, ...] = ()
    silent_joints: tuple[int, ...] = ()
    realtime: bool = False

    @property
    def end_state(self) -> str:
        """The arm's end state the case expects: its reaction's (:data:`END_STATE`), but held
        where a silent motor leaves the bus answering for the others."""
        return "held" if self.silent_joints else END_STATE.get(self.reaction, "limp")


@dataclass
class BenchRow:
    """What happened in one case, and whether it met its expectation."""

    fault: str
    what: str
    backend: str
    injected_at_s: float
    detected_at_s: float | None
    detection_ms: float | None
    bound_ms: float
    reaction: str | None
    expected_reaction: str
    motors: list[dict[str, Any]]
    recording_intact: bool
    message: str
    passed: bool
    failures: list[str] = field(default_factory=list)
    attempts: int = 1
    arm_after: str = "?"
    force_after_n: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _check(
    case: FaultCase,
    at: float,
    detected: float | None,
    reaction: str | None,
    motors: list[dict[str, Any]],
    intact: bool,
) -> list[str]:
    failures = []
    if reaction != case.reaction:
        failures.append(f"reaction {reaction} (expected {case.reaction})")
    if detected is None:
        failures.append("not detected")
    elif case.name == "reshaping-runaway":
        pass  # judged on its reaction, not a time
    elif detected - at < -1e-9:  # ``at``: when it was due, or later, when it took effect
        when = "was due" if at == case.at else f"took effect ({at:.3f} s)"
        failures.append(f"detected {(at - detected) * 1e3:.1f} ms before the fault {when}: the run "
                        "stopped for another cause")
    elif detected - at > case.detect_within_s + 1e-9:  # timed from when the fault took effect
        failures.append(
            f"detected after {(detected - at) * 1e3:.1f} ms (bound {case.detect_within_s * 1e3:.1f} ms)"
        )
    expected = case.end_state
    if expected == "limp":
        # NaN current (no ground truth) counts as energised
        if any(m["torque"] or abs(m["current_A"]) != 0.0 for m in motors):
            failures.append("a motor is still energised")
    else:
        if not _held(motors, case.limp_joints):
            failures.append("the arm is not held by the servos' position control")
        for i in case.limp_joints:  # in hardware error: the servo cut its torque
            if i < len(motors) and (motors[i]["torque"] or abs(motors[i]["current_A"]) != 0.0):
                failures.append(f"{motors[i]['joint']} (in hardware error) is still energised")
    if not intact:
        failures.append("recording not readable or without the fault")
    return failures


def _held(motors: list[dict[str, Any]], limp_joints: tuple[int, ...] = ()) -> bool:
    """Every motor, but those of ``limp_joints``, torque on and held by its position control."""
    return bool(motors) and all(
        m["torque"] and m.get("held", False) for i, m in enumerate(motors) if i not in limp_joints
    )


def judge(
    case: FaultCase,
    at: float,
    detected: float | None,
    reaction: str | None,
    motors: list[dict[str, Any]],
    intact: bool,
    message: str,
    extra_failures: tuple[str, ...] = (),
    force_after_n: float | None = None,
) -> BenchRow:
    """The row of ``case``: what happened, checked against its expectation. ``at``: when the
    fault took effect, from which its detection is timed (never before ``case.at``);
    ``force_after_n``: the largest ground-truth force on the dummy over the :data:`AFTER_S` after
    the stop, N."""
    failures = _check(case, at, detected, reaction, motors, intact) + list(extra_failures)
    held = _held(motors, case.limp_joints)
    limp = bool(motors) and not any(m["torque"] for m in motors)
    arm_after = "held" if held else "limp" if limp else "mixed"
    if case.end_state == "held":
        if force_after_n is None:
            failures.append("no ground truth after the stop")
        elif force_after_n >= AFTER_FORCE_N:
            failures.append(f"{force_after_n:.1f} N on the dummy after the stop (bound "
                            f"{AFTER_FORCE_N:g} N)")
    return BenchRow(
        fault=case.name,
        what=case.what,
        backend=case.backend,
        injected_at_s=at,
        detected_at_s=detected,
        detection_ms=None if detected is None else (detected - at) * 1e3,
        bound_ms=case.detect_within_s * 1e3,
        reaction=reaction,
        expected_reaction=case.reaction,
        motors=motors,
        recording_intact=intact,
        message=message,
        passed=not failures,
        failures=failures,
        arm_after=arm_after,
        force_after_n=force_after_n,
    )


def recording_intact(path: Path) -> bool:
    """Readable, closed cleanly, with a fault event and the ticks before the fault."""
    try:
        log = read_log(path)
    except CraneHilError:
        return False
    faults = [e for e in log.topics.get("/events", []) if e.get("kind") == "fault"]
    history = log.topics.get("/fault_log", [])
    return (not log.truncated) and bool(faults) and bool(history) and bool(history[0].get("ticks"))


def format_rows(rows: list[BenchRow]) -> str:
    """The matrix as a fixed-width table."""
    header = (
        f"{'fault':<22} {'backend':<8} {'at s':>5} {'detect ms':>9} {'bound':>6} "
        f"{'reaction':<10} {'motors at end':<22} {'arm':<5} {'F 3s N':>6} {'log':<5} result"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        torque_on = sum(m["torque"] for m in r.motors)
        current = max((abs(m["current_A"]) for m in r.motors), default=0.0)
        motors = f"{torque_on}/7 torque, {current:.2f} A"
        detect = "-" if r.detection_ms is None else f"{r.detection_ms:.1f}"
        result = "ok" if r.passed else "FAIL: " + "; ".join(r.failures)
        force = "-" if r.force_after_n is None else f"{r.force_after_n:.2f}"
        lines.append(
            f"{r.fault:<22} {r.backend:<8} {r.injected_at_s:>5.2f} {detect:>9} "
            f"{r.bound_ms:>6.1f} {str(r.reaction):<10} {motors:<22} {r.arm_after:<5} "
            f"{force:>6} {'ok' if r.recording_intact else 'BAD':<5} {result}"
        )
    return "\n".join(lines)
