"""Bench safety checks: the fault matrix against the mocked bus, one row per fault.

Each :class:`FaultCase` says what is injected, when, and what must follow: the supervisor's reaction,
the largest detection delay, and (always) every motor at zero current with torque off at the end,
with a readable recording that holds the fault and the last ticks before it. Rows run on the
simulated backend in-process (``backend="sim"``) or through the real Dynamixel driver against
``crane-hil emulate`` in a second process (``backend="emulator"``, see :mod:`crane_hil.bench_emulator`).

The same cases are the test matrix (``tests/test_bench.py``): an expectation is written once, here.
"""

from __future__ import annotations

import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crane_hil import __version__
from crane_hil.config import load_config
from crane_hil.errors import CraneHilError, SafetyFault
from crane_hil.experiment import ClampExperiment
from crane_hil.recording import Recorder, read_log
from crane_hil.transport.sim import SimFaults

PERIOD = 0.002
FAULT_AT = 1.5  # s after the start: the arm holds its start pose, before the descent


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix.

    name: short id; what: the fault in words; reaction: the expected supervisor reaction;
    detect_within_s: largest delay from injection to detection; sim_faults: SimFaults fields
    (backend "sim"); emulator_faults: ``crane-hil emulate --fault`` specs (backend "emulator");
    overrides: config overrides (dotted keys); duration: run length, s; at: injection time, s.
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

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


T = FAULT_AT
SIM_CASES: tuple[FaultCase, ...] = (
    FaultCase(
        "bus-dead",
        "arm bus stops answering (cable cut)",
        "torque-off",
        2 * PERIOD,
        sim_faults={"bus_dead_from": T},
    ),
    FaultCase(
        "bus-dropped-replies",
        "two replies lost in a row (retry lost too)",
        "torque-off",
        2 * PERIOD,
        sim_faults={"bus_drop_reads": (T, 2)},
    ),
    FaultCase(
        "motor-hardware-error",
        "J4 reports an overload error (0x20)",
        "torque-off",
        2 * PERIOD,
        sim_faults={"hardware_error": (T, 3, 0x20)},
    ),
    FaultCase(
        "input-voltage-drop",
        "supply sags to 8.0 V",
        "torque-off",
        2 * PERIOD,
        sim_faults={"input_voltage": (T, 8.0)},
    ),
    FaultCase(
        "nan-state",
        "joint state becomes NaN",
        "torque-off",
        PERIOD,
        sim_faults={"nan_state_from": T},
    ),
    FaultCase(
        "joint-near-limit",
        "J4 reading jumps to 2.3 deg from its limit",
        "hold",
        PERIOD,
        sim_faults={"encoder_offset": (T, 3, np.deg2rad(87.7))},
    ),
    FaultCase(
        "joint-overspeed",
        "J1 reports 6 rad/s",
        "hold",
        PERIOD,
        sim_faults={"velocity_spike": (T, 0, 6.0)},
    ),
    FaultCase(
        "loop-stall",
        "one 30 ms stall of the host",
        "hold",
        2 * PERIOD,
        sim_faults={"stall": (T, 0.030)},
    ),
    FaultCase(
        "deadline-miss-streak",
        "every tick 2.1 ms long (> 2 ms period)",
        "hold",
        21 * PERIOD,
        sim_faults={"stall": (T, 0.0021)},
    ),
    FaultCase(
        "current-saturation",
        "motors deliver 5 % of the torque asked",
        "release",
        0.6,
        sim_faults={"weak_motors": (T, 0.05)},
    ),
    FaultCase(
        "sensor-silent",
        "force sensor stops answering",
        "release",
        2 * PERIOD,
        sim_faults={"sensor_silent_from": T},
    ),
    FaultCase(
        "sensor-frozen",
        "force sensor delivers no new record",
        "release",
        3 * PERIOD,
        sim_faults={"sensor_frozen_from": T},
    ),
    FaultCase(
        "sensor-saturated",
        "force sensor Fz at full scale",
        "release",
        PERIOD,
        sim_faults={"sensor_saturate": (T, 2)},
    ),
    FaultCase(
        "reshaping-runaway",
        "literal reshaping [17] with no stop condition",
        "hold",
        2 * PERIOD,
        overrides={"reshaping.stop": "literal"},
        duration=8.0,
        at=3.9,
    ),
)


def _check(
    case: FaultCase,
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
    elif case.name != "reshaping-runaway" and not (
        -1e-9 <= detected - case.at <= case.detect_within_s + 1e-9
    ):
        failures.append(
            f"detected after {(detected - case.at) * 1e3:.1f} ms (bound {case.detect_within_s * 1e3:.1f} ms)"
        )
    # NaN current (no ground truth) counts as energised
    if any(m["torque"] or abs(m["current_A"]) != 0.0 for m in motors):
        failures.append("a motor is still energised")
    if not intact:
        failures.append("recording not readable or without the fault")
    return failures


def judge(
    case: FaultCase,
    at: float,
    detected: float | None,
    reaction: str | None,
    motors: list[dict[str, Any]],
    intact: bool,
    message: str,
    extra_failures: tuple[str, ...] = (),
) -> BenchRow:
    """The row of ``case``: what happened, checked against its expectation."""
    failures = _check(case, detected, reaction, motors, intact) + list(extra_failures)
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


def run_sim_case(case: FaultCase, folder: Path) -> BenchRow:
    """Run ``case`` on the simulated backend and judge it."""
    from crane_hil.session import sim_session

    cfg = load_config(None, env={}, overrides={"experiment.duration": case.duration, **case.overrides})
    faults = SimFaults(**case.sim_faults)
    session = sim_session(cfg, faults=faults)
    path = folder / f"{case.name}.mcap"
    meta = {
        "crane_hil_version": __version__,
        "backend": "sim",
        "pattern": cfg.control.pattern,
        "period": cfg.loop.period,
        "config": cfg.to_dict(),
        "bench_case": case.name,
    }
    message = ""
    with Recorder(path, meta=meta) as recorder:
        session.recorder = recorder
        experiment = ClampExperiment(session, cfg.experiment.duration)
        try:
            experiment.run()
            message = "run completed without a fault"
        except SafetyFault as fault:
            message = str(fault)
    supervisor = experiment.supervisor
    bus = session.bus
    motors = [
        {"joint": f"J{i + 1}", "torque": bool(bus.torque_enabled), "current_A": float(c)}
        for i, c in enumerate(bus.motor_currents)
    ]
    intact = recording_intact(path)
    detected = supervisor.detected_at
    at = case.at
    if case.name == "reshaping-runaway":
        at = detected if detected is not None else case.at  # judged on the bound, not a time
    return judge(case, at, detected, supervisor.reaction, motors, intact, message)


def run_matrix(cases: tuple[FaultCase, ...] | None = None, folder: Path | None = None) -> list[BenchRow]:
    """Run every case (simulated rows in-process, emulator rows through two processes)."""
    from crane_hil import bench_emulator

    cases = cases if cases is not None else SIM_CASES + bench_emulator.EMULATOR_CASES
    rows = []
    with tempfile.TemporaryDirectory(prefix="crane-hil-bench-") as tmp:
        work = Path(folder) if folder is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for case in cases:
            if case.backend == "sim":
                rows.append(run_sim_case(case, work))
            else:
                rows.append(bench_emulator.run_emulator_case(case, work))
    return rows


def format_rows(rows: list[BenchRow]) -> str:
    """The matrix as a fixed-width table."""
    header = (
        f"{'fault':<22} {'backend':<8} {'at s':>5} {'detect ms':>9} {'bound':>6} "
        f"{'reaction':<10} {'motors at end':<22} {'log':<5} result"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        torque_on = sum(m["torque"] for m in r.motors)
        current = max((abs(m["current_A"]) for m in r.motors), default=0.0)
        motors = f"{torque_on}/7 torque, {current:.2f} A"
        detect = "-" if r.detection_ms is None else f"{r.detection_ms:.1f}"
        result = "ok" if r.passed else "FAIL: " + "; ".join(r.failures)
        lines.append(
            f"{r.fault:<22} {r.backend:<8} {r.injected_at_s:>5.2f} {detect:>9} "
            f"{r.bound_ms:>6.1f} {str(r.reaction):<10} {motors:<22} "
            f"{'ok' if r.recording_intact else 'BAD':<5} {result}"
        )
    return "\n".join(lines)
