"""The recording's topics and their JSON schemas: one definition, used by the recorder, the row
layout (:mod:`crane_hil.recording.rows`), the reader, the export and ``docs/recording.md``."""

from __future__ import annotations

from crane_hil import __version__
from crane_hil.control.params import PATTERNS

PROFILE = ""
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
LIBRARY = f"crane-hil {__version__}"

BACKENDS = ("sim", "dynamixel", "emulator-truth")

META = "/meta"
JOINT_STATE = "/joint_state"
COMMAND = "/command"
TASK = "/task"
OBSERVER = "/observer"
RESHAPING = "/reshaping"
SENSOR = "/sensor"
LOOP = "/loop"
EVENTS = "/events"
FAULT_LOG = "/fault_log"


#: a measured or computed float: a non-finite one (NaN, inf) is written as null, so the tick
#: where a value went bad (the one a fault stops on) still validates against its schema
_FLOAT = ["number", "null"]


def _number() -> dict:
    return {"type": _FLOAT}


def _vector(n: int, item: str = "number") -> dict:
    kind = _FLOAT if item == "number" else item
    return {"type": "array", "items": {"type": kind}, "minItems": n, "maxItems": n}


def _per_tick(title: str, fields: dict[str, dict]) -> dict:
    properties = {
        "t": {"type": "number", "description": "run time, s (0 at the run start)"},
        "tick": {"type": "integer", "description": "tick index k (deadline t0 + k*period)"},
    }
    properties.update(fields)
    return {
        "title": title,
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


#: topic -> JSON schema of its messages (numbers in SI units; arrays in the order given)
TOPICS: dict[str, dict] = {
    META: {
        "title": "crane_hil.Meta",
        "description": "Written once, first: what ran, with which configuration.",
        "type": "object",
        "properties": {
            "crane_hil_version": {"type": "string"},
            "backend": {"type": "string", "enum": list(BACKENDS)},
            "pattern": {"type": ["string", "null"], "enum": [*PATTERNS, None]},
            "period": {"type": "number", "description": "control period, s"},
            "config": {"type": "object", "description": "the full configuration of the run"},
            "started_at": {"type": "string", "description": "ISO-8601 wall time of the start"},
            "log_time_zero_ns": {
                "type": "integer",
                "description": "MCAP log_time of run time t = 0: ns since the Unix epoch, host clock",
            },
            "command_line": {"type": "array", "items": {"type": "string"}},
        },
        "required": ["crane_hil_version", "backend", "period", "started_at"],
    },
    JOINT_STATE: _per_tick(
        "crane_hil.JointState",
        {
            "q": _vector(7) | {"description": "joint angles, rad"},
            "dq": _vector(7) | {"description": "joint velocities, rad/s"},
            "current": _vector(7) | {"description": "measured motor currents, A"},
            "hardware_error": _vector(7, "integer")
            | {"description": "Hardware Error Status register per motor (0: none)"},
        },
    ),
    COMMAND: _per_tick(
        "crane_hil.Command",
        {
            "tau": _vector(7) | {"description": "commanded joint torques, N*m"},
            "current": _vector(7) | {"description": "commanded motor currents, A"},
            "saturated": _vector(7, "boolean") | {"description": "current command clipped at its limit"},
        },
    ),
    TASK: _per_tick(
        "crane_hil.Task",
        {
            "x": _vector(3) | {"description": "TCP position, base frame, m"},
            "rotation": _vector(9) | {"description": "TCP rotation matrix, row-major"},
            "x_cmd": _vector(3) | {"description": "commanded TCP position, m"},
            "x_rsp": _vector(3) | {"description": "reshaped command [17], m"},
            "e": _vector(6)
            | {
                "description": "e = x_rsp - x: position (m), then orientation as a rotation "
                "vector in the base frame (rad)"
            },
        },
    ),
    OBSERVER: _per_tick(
        "crane_hil.Observer",
        {
            "L_ref": _vector(6) | {"description": "momentum reference [10], N*s (N*m*s)"},
            "L_hat": _vector(6) | {"description": "estimated external momentum [15], N*s"},
            "F_hat": _vector(6) | {"description": "estimated external wrench [14], N (N*m)"},
        },
    ),
    RESHAPING: _per_tick(
        "crane_hil.Reshaping",
        {
            "L_adj": _vector(6) | {"description": "momentum excess over L_index [16], N*s"},
            "active": {"type": "boolean", "description": "any axis of L_adj is non-zero"},
            "gate": _vector(6, "boolean") | {"description": "per-axis stop-condition gate"},
        },
    ),
    SENSOR: _per_tick(
        "crane_hil.Sensor",
        {
            "F": _vector(3)
            | {
                "description": "tared force the robot exerts on the environment, base frame, N "
                "(pressing down is negative z)"
            },
            "M": _vector(3) | {"description": "tared moment, base frame, N*m"},
            "L": _vector(3) | {"description": "running time integral of F from t = 0, N*s"},
            "saturated": _vector(6, "boolean") | {"description": "channel at its range limit"},
        },
    ),
    LOOP: _per_tick(
        "crane_hil.Loop",
        {
            "compute_s": _number() | {"description": "wall seconds the tick's compute took"},
            "lateness_s": _number()
            | {"description": "how late the tick started against its absolute deadline, s"},
            "overrun": {"type": "boolean"},
        },
    ),
    EVENTS: {
        "title": "crane_hil.Event",
        "type": "object",
        "properties": {
            "t": {"type": "number"},
            "kind": {"type": "string", "description": "start, stop, fault, reshaping-started, ..."},
            "message": {"type": "string"},
            "data": {"type": "object"},
        },
        "required": ["t", "kind", "message", "data"],
    },
    FAULT_LOG: {
        "title": "crane_hil.FaultLog",
        "type": "object",
        "description": "the last ticks before a fault, as the safety supervisor kept them",
        "properties": {
            "t": {"type": "number"},
            "fault": {"type": "string"},
            "ticks": {"type": "array", "items": {"type": "object"}},
        },
        "required": ["t", "fault", "ticks"],
    },
}

#: the emulator's ground truth (backend "emulator-truth", crane_hil/emulator/truth.py) carries in
#: /joint_state what only the emulated motors know; its schema declares them
TRUTH_TOPICS: dict[str, dict] = {
    JOINT_STATE: _per_tick(
        "crane_hil.TruthJointState",
        {
            **{k: v for k, v in TOPICS[JOINT_STATE]["properties"].items() if k not in ("t", "tick")},
            "goal_current": _vector(7) | {"description": "Goal Current register, A"},
            "torque_enabled": _vector(7, "boolean") | {"description": "Torque Enable register"},
            "watchdog_tripped": _vector(7, "boolean")
            | {"description": "Bus Watchdog tripped (the register reads -1)"},
            "operating_mode": _vector(7, "integer")
            | {"description": "Operating Mode register: 0 current, 3 position, 5 current-based position"},
        },
    ),
}
