"""Run recordings: one MCAP file per run, JSON messages, one channel per topic.

The loop calls :class:`Recorder` once per topic per tick; :func:`read_log` reads a file back, also
one whose writer was killed before it wrote the footer. The schema (topics, fields, units) is
:data:`TOPICS`, documented for users in ``docs/recording.md``.

File layout: MCAP profile ``""`` (no ROS), message encoding ``"json"``, one ``"jsonschema"`` schema
per topic, log_time = publish_time = ``int(t * 1e9)`` ns with ``t`` the loop's time in s (simulated,
or monotonic from the run start). Messages are written unchunked (no compression, no per-tick
chunk finalisation, so no periodic latency spike in the loop); the file is flushed to the operating
system at least every ``flush_interval`` s of wall time, on every event and on close, so a killed
run loses at most its last ``flush_interval`` of data. ``close`` writes the summary section
(schemas, channels, statistics) and the footer.

Number precision. :meth:`Recorder.write` writes every float at full precision (shortest repr, as
``json`` does). :meth:`Recorder.write_tick`, the loop's path for the per-tick topics, writes them
with 9 significant digits (``t`` exact): one bytes ``%``-format per message instead of ``json`` and
``repr``, about twice as fast, and finer than any sensor or model in the loop (9 digits of a
0.3 m position are 1 nm); numbers keep their decimal point, so they read back as floats.
"""

from __future__ import annotations

import datetime
import io
import json
import math
import os
import struct
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from crane_hil import __version__
from crane_hil.control.params import PATTERNS
from crane_hil.errors import CraneHilError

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

#: MCAP file magic (8 bytes) at both ends of a finished file
_MAGIC = b"\x89MCAP0\r\n"
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, record length


def _number() -> dict:
    return {"type": "number"}


def _vector(n: int, item: str = "number") -> dict:
    return {"type": "array", "items": {"type": item}, "minItems": n, "maxItems": n}


def _per_tick(title: str, fields: dict[str, dict]) -> dict:
    properties = {
        "t": {"type": "number", "description": "loop time, s"},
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
            "saturated": _vector(7, "boolean")
            | {"description": "current command clipped at its limit"},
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


class RecordingError(CraneHilError):
    """A recording cannot be created or written (exit code 1)."""


class LogReadError(CraneHilError):
    """A recording cannot be read: missing, not an MCAP file, or damaged."""


def _json_default(value: Any) -> Any:
    """Turn the numpy values a loop naturally hands over into JSON types."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, set, frozenset)):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot record a value of type {type(value).__name__}: {value!r}")


def _finite_or_none(value: Any) -> Any:
    """Replace NaN and infinities (not JSON) with ``None``, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return _finite_or_none(value.tolist())
    if isinstance(value, np.generic):
        return _finite_or_none(value.item())
    if isinstance(value, Mapping):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(item) for item in value]
    return value


_encoder = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)


def encode_message(message: Mapping[str, Any]) -> bytes:
    """JSON bytes of one message; numpy arrays/scalars become lists/numbers, NaN/inf become null."""
    try:
        return _encoder.encode(message).encode()
    except ValueError:  # a NaN or infinity somewhere: strict JSON has no token for it
        return _encoder.encode(_finite_or_none(message)).encode()


_JSON_BOOL = {True: b"true", False: b"false"}
#: 9 significant digits; ``#`` keeps the decimal point, so a number reads back as a float
_NUMBER_FORMAT, _INTEGER_FORMAT, _BOOLEAN_FORMAT = b"%#.9g", b"%d", b"%s"


class _TickTemplate:
    """The JSON text of one per-tick topic's messages by a single bytes ``%``-format.

    Built from the topic's schema in :data:`TOPICS`: the fields in schema order, vectors with their
    fixed length. ``t`` is written with ``repr`` (exact, it equals log_time), other numbers with
    9 significant digits, integers as integers, booleans as ``true``/``false``. :meth:`encode`
    returns None when a message does not fit the template (a missing or extra field, a vector of
    another length, a non-finite number): the caller then takes the general path.
    """

    def __init__(self, schema: Mapping[str, Any]) -> None:
        pieces: list[bytes] = []
        fields: list[tuple[str, str, int]] = []  # (name, item type, length; 0 = scalar)
        for name, prop in schema["properties"].items():
            kind = prop["type"]
            length = 0
            if kind == "array":
                kind, length = prop["items"]["type"], prop["minItems"]
                if prop["maxItems"] != length:
                    raise ValueError(f"{schema['title']}.{name}: a template needs a fixed length")
            if name == "t":
                item = b"%r"
            else:
                item = {"number": _NUMBER_FORMAT, "integer": _INTEGER_FORMAT,
                        "boolean": _BOOLEAN_FORMAT}[kind]
            text = item if length == 0 else b"[" + b",".join([item] * length) + b"]"
            pieces.append(json.dumps(name).encode() + b":" + text)
            fields.append((name, kind, length))
        self.format = b"{" + b",".join(pieces) + b"}"
        static = self.format.replace(b"%r", b"").replace(_NUMBER_FORMAT, b"")
        # a non-finite number prints as nan/inf: the check in encode needs the rest free of both
        if b"nan" in static or b"inf" in static:
            raise ValueError(f"{schema['title']}: field names must not contain 'nan' or 'inf'")
        self.fields = tuple(fields)

    def encode(self, t: float, message: Mapping[str, Any]) -> bytes | None:
        if len(message) != len(self.fields) - ("t" not in message):
            return None
        values: list[Any] = []
        try:
            for name, kind, length in self.fields:
                value = t if name == "t" else message[name]
                if length:
                    if type(value) is np.ndarray:
                        value = value.tolist()
                    if len(value) != length:
                        return None
                    values += map(_JSON_BOOL.__getitem__, value) if kind == "boolean" else value
                elif kind == "boolean":
                    values.append(_JSON_BOOL[value])
                else:
                    values.append(float(value) if name == "t" else value)
            data = self.format % tuple(values)
        except (KeyError, TypeError, ValueError):
            return None
        if b"nan" in data or b"inf" in data:
            return None
        return data


#: per-tick topic -> its template for :meth:`Recorder.write_tick`
_TICK_TEMPLATES = {
    topic: _TickTemplate(schema) for topic, schema in TOPICS.items()
    if "tick" in schema.get("properties", {})
}


def time_ns(t: float) -> int:
    """MCAP timestamp of loop time ``t`` (s): ``int(t * 1e9)`` ns."""
    if not t >= 0.0 or math.isinf(t):
        raise ValueError(f"loop time must be finite and >= 0 s, got {t!r}")
    return int(t * 1e9)


class Recorder:
    """Writes one run to an MCAP file.

    ``meta`` becomes the first message (topic ``/meta``, ``t = 0``); ``crane_hil_version``,
    ``started_at`` (UTC, ISO-8601) and ``command_line`` (``sys.argv``) are filled in when missing.
    ``backend`` is required (one of :data:`BACKENDS`), and so is ``period`` (s).

    Not thread-safe: call it from the loop's thread only.
    """

    def __init__(
        self, path: str | os.PathLike, meta: Mapping[str, Any], flush_interval: float = 0.1
    ) -> None:
        if not flush_interval > 0:
            raise ValueError(f"flush_interval must be > 0 s, got {flush_interval!r}")
        meta = dict(meta)
        backend = meta.get("backend")
        if backend not in BACKENDS:
            allowed = ", ".join(BACKENDS)
            raise ValueError(f"meta['backend'] must be one of {allowed}; got {backend!r}")
        if meta.get("pattern") not in (*PATTERNS, None):
            raise ValueError(f"meta['pattern'] must be one of I, II, III; got {meta['pattern']!r}")
        if "period" not in meta:
            raise ValueError("meta['period'] (the control period, s) is required")
        meta.setdefault("crane_hil_version", __version__)
        meta.setdefault("pattern", None)
        meta.setdefault("config", {})
        meta.setdefault("started_at", datetime.datetime.now(datetime.UTC).isoformat())
        meta.setdefault("command_line", list(sys.argv))

        self.path = Path(path)
        self.flush_interval = float(flush_interval)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # a large buffer: the operating system sees the data at each flush, not every 8 kB
            self._file = open(self.path, "wb", buffering=1 << 20)  # noqa: SIM115 - see close()
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc.strerror}") from exc
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._closed = False
        self._last_flush = time.monotonic()
        self._write(META, 0.0, meta)
        self.flush()

    # lifecycle ---------------------------------------------------------------------------------

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the file (summary section, indexes, footer) and close it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        except OSError as exc:
            raise RecordingError(f"cannot finish recording {self.path}: {exc.strerror}") from exc
        finally:
            self._file.close()

    # writing -----------------------------------------------------------------------------------

    def write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        """Record ``message`` on ``topic`` at loop time ``t`` (s); its field ``"t"`` is set to t.

        ``topic`` is one of :data:`TOPICS` except ``/meta``; anything else raises ``ValueError``.
        """
        if topic not in TOPICS or topic == META:
            known = ", ".join(name for name in TOPICS if name != META)
            raise ValueError(f"unknown recording topic {topic!r}; topics are: {known}")
        message = {
            key: value.tolist() if type(value) is np.ndarray else value
            for key, value in message.items()
        }
        message["t"] = t
        self._write(topic, t, message)
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def write_tick(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        """:meth:`write` for the per-tick topics (those with a ``tick`` field), about 3x faster.

        Numbers are written with 9 significant digits (``t`` exactly); everything else is as in
        :meth:`write`. A message that does not match its schema's fields and vector lengths, or
        holds NaN or infinity, goes through :meth:`write` unchanged (NaN/inf become null).
        """
        template = _TICK_TEMPLATES.get(topic)
        data = template.encode(t, message) if template is not None else None
        if data is None:
            self.write(topic, t, message)
            return
        self._add(topic, t, data)
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def event(self, t: float, kind: str, message: str, **data: Any) -> None:
        """Record an event (start, stop, fault, reshaping-started, ...) and flush at once."""
        self._write(EVENTS, t, {"t": t, "kind": str(kind), "message": str(message), "data": data})
        self.flush()

    def flush(self) -> None:
        """Close the open chunk and push everything written so far to the operating system."""
        if self._closed:
            return
        try:
            self._writer.flush()
        except OSError as exc:
            raise RecordingError(f"cannot write recording {self.path}: {exc.strerror}") from exc
        self._last_flush = time.monotonic()

    def _write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        self._add(topic, t, encode_message(message))

    def _add(self, topic: str, t: float, data: bytes) -> None:
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed; cannot write {topic}")
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._register(topic)
        stamp = time_ns(t)
        sequence = self._sequence[topic] = self._sequence[topic] + 1
        try:
            self._writer.add_message(
                channel, log_time=stamp, data=data, publish_time=stamp,
                sequence=sequence,
            )
        except OSError as exc:
            raise RecordingError(f"cannot write recording {self.path}: {exc.strerror}") from exc

    def _register(self, topic: str) -> int:
        schema = self._writer.register_schema(
            name=TOPICS[topic]["title"],
            encoding=SCHEMA_ENCODING,
            data=json.dumps(TOPICS[topic], separators=(",", ":")).encode(),
        )
        channel = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema
        )
        self._channels[topic] = channel
        self._sequence[topic] = 0
        return channel


# reading ---------------------------------------------------------------------------------------


@dataclass
class Log:
    """A recording read back.

    meta: the ``/meta`` message ({} if absent); topics: topic -> messages (dicts) in log-time order;
    truncated: the file ended before its footer (writer killed) or in the middle of a record.
    """

    path: Path
    meta: dict
    topics: dict[str, list[dict]] = field(default_factory=dict)
    truncated: bool = False

    def messages(self, topic: str) -> list[dict]:
        """Messages of ``topic`` ([] if the log has none)."""
        return self.topics.get(topic, [])

    @property
    def config(self) -> dict:
        return self.meta.get("config") or {}


def _complete_length(data: bytes) -> tuple[int, bool]:
    """Length of the prefix of ``data`` made of whole records, and whether the file is finished.

    The mcap stream reader trusts record lengths; on a file cut inside a record it would hand out a
    shortened message. Walking the record framing first keeps a killed writer's last partial record
    out.
    """
    offset = len(_MAGIC)
    end = len(data)
    while offset + _RECORD_PREFIX.size <= end:
        opcode, length = _RECORD_PREFIX.unpack_from(data, offset)
        record_end = offset + _RECORD_PREFIX.size + length
        if record_end > end:
            break
        offset = record_end
        if opcode == Opcode.FOOTER:  # only the closing magic may follow
            finished = data[offset : offset + len(_MAGIC)] == _MAGIC
            return offset, finished
    return offset, False


def read_log(path: str | os.PathLike) -> Log:
    """Read a recording; tolerates a missing footer (``Log.truncated`` is then True).

    Raises :class:`LogReadError` for a missing or unreadable file, or one that is not MCAP.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise LogReadError(f"no such recording: {path}") from exc
    except IsADirectoryError as exc:
        raise LogReadError(f"{path} is a directory, not a recording") from exc
    except OSError as exc:
        raise LogReadError(f"cannot read recording {path}: {exc.strerror}") from exc
    if not data.startswith(_MAGIC):
        raise LogReadError(f"{path} is not an MCAP recording (no MCAP magic at its start)")

    usable, finished = _complete_length(data)
    channels: dict[int, str] = {}
    schemas: set[int] = set()
    topics: dict[str, list[tuple[int, dict]]] = {}
    truncated = not finished
    try:
        for record in StreamReader(io.BytesIO(data[:usable])).records:
            if isinstance(record, Schema):
                schemas.add(record.id)
            elif isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id)
                if topic is None:
                    raise LogReadError(
                        f"{path}: message on channel {record.channel_id} before its channel record"
                    )
                try:
                    message = json.loads(record.data)
                except ValueError as exc:
                    raise LogReadError(f"{path}: a {topic} message is not JSON: {exc}") from exc
                topics.setdefault(topic, []).append((record.log_time, message))
            elif isinstance(record, Footer):
                break
    except LogReadError:
        raise
    except EndOfFile:  # a file without footer ends at its last whole record
        truncated = True
    except McapError as exc:
        if not topics:
            raise LogReadError(f"{path}: damaged MCAP file: {exc}") from exc
        truncated = True
    except (struct.error, ValueError) as exc:  # a damaged chunk (bad zstd data, bad lengths)
        if not topics:
            raise LogReadError(f"{path}: damaged MCAP file: {exc}") from exc
        truncated = True

    ordered = {
        topic: [message for _, message in sorted(items, key=lambda item: item[0])]
        for topic, items in topics.items()
    }
    meta_messages = ordered.pop(META, [])
    meta = meta_messages[0] if meta_messages else {}
    return Log(path=path, meta=meta, topics=ordered, truncated=truncated)

