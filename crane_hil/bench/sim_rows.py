"""The simulated rows of the bench matrix: faults injected into the simulated bus in-process."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crane_hil import __version__
from crane_hil.bench.cases import (
    AFTER_S,
    FAULT_AT,
    PERIOD,
    BenchRow,
    FaultCase,
    judge,
    recording_intact,
)
from crane_hil.config import load_config
from crane_hil.errors import SafetyFault
from crane_hil.recording.log import Recorder
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.timing import DEFAULT_WATCHDOG_S, default_max_state_age
from crane_hil.transport.sim import SimFaults

T = FAULT_AT
#: the timing policy's limit on the newest valid arm state (safety.max_state_age "auto"), s
MAX_STATE_AGE_S = default_max_state_age(DEFAULT_WATCHDOG_S)
SIM_CASES: tuple[FaultCase, ...] = (
    FaultCase(
        "bus-dead",
        "arm bus stops answering (cable cut)",
        "torque-off",
        MAX_STATE_AGE_S + 2 * PERIOD,
        sim_faults={"bus_dead_from": T},
    ),
    FaultCase(
        "bus-dropped-replies",
        # 82 attempts until the state is too old, 10 of the stop's group reads, 35 of its reads
        # of each motor alone: the bus is still silent when the stop asks
        "150 replies lost in a row, every retry too",
        "torque-off",
        MAX_STATE_AGE_S + 2 * PERIOD,
        sim_faults={"bus_drop_reads": (T, 150)},
    ),
    FaultCase(
        "motor-hardware-error",
        "J4 reports an overload error (0x20)",
        "hold",  # the bus answers: the other six hold the arm, J4's servo has cut its torque
        2 * PERIOD,
        sim_faults={"hardware_error": (T, 3, 0x20)},
        limp_joints=(3,),
    ),
    FaultCase(
        "input-voltage-drop",
        "supply sags to 8.0 V",
        "hold",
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
        "host-freeze",
        "the host freezes the driver for 0.1 s (> max_state_age)",
        "release",
        0.100 + 2 * PERIOD,
        sim_faults={"freeze": (T, 0.100)},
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
        MAX_STATE_AGE_S + 2 * PERIOD,
        sim_faults={"sensor_silent_from": T},
    ),
    FaultCase(
        "sensor-frozen",
        "force sensor delivers no new record",
        "release",
        26 * PERIOD,  # the frozen rule (25 identical records) acts before the age limit (80 ms)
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


def run_sim_case(case: FaultCase, folder: Path) -> BenchRow:
    """Run ``case`` on the simulated backend and judge it."""
    from crane_hil.runtime.session import sim_session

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
    force_after = _force_after(session.plant)  # then the motors as they are 3 s later
    motors = [
        {"joint": f"J{i + 1}", "torque": torque, "current_A": float(c),
         "held": bool(bus.held and torque)}
        for i, (torque, c) in enumerate(zip(bus.torque_enabled, bus.motor_currents, strict=True))
    ]
    intact = recording_intact(path)
    detected = supervisor.detected_at
    at = case.at
    if case.name == "reshaping-runaway":
        at = detected if detected is not None else case.at  # judged on the bound, not a time
    return judge(case, at, detected, supervisor.reaction, motors, intact, message,
                 force_after_n=force_after)


def _force_after(plant, step: float = 0.001) -> float:
    """Largest contact force on the dummy over the :data:`AFTER_S` after the run, N: the plant
    goes on with whatever the motors were left doing (held by the servos, or limp)."""
    t0, largest = plant.time, 0.0
    for k in range(int(round(AFTER_S / step))):
        with plant.lock:
            plant.advance_to(t0 + (k + 1) * step)
            largest = max(largest, float(np.linalg.norm(plant.contact_force())))
    return largest
