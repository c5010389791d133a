"""Run recordings: one MCAP file per run, JSON messages, one channel per topic.

The loop never encodes: each tick it fills one fixed-layout row of :attr:`Recorder.rows` (see
:mod:`crane_hil.recording.rows`) and calls :meth:`Recorder.commit`. The rows are encoded and
written beside the loop:

* in simulated time (no writer thread) in batches, whenever :data:`BATCH_ROWS` rows are waiting
  or ``flush_interval`` of wall time has passed: in the loop's process, or, with
  ``writer_process=True`` (``run --sim``), handed through a pipe to a writer process that encodes
  them on another core (:mod:`crane_hil.recording.writer_process`; it finishes the file even
  when the loop's process is SIGKILLed);
* on hardware (:meth:`Recorder.start_writer`) by a writer thread (SCHED_OTHER, whatever the
  loop's scheduling) that drains the rows while the loop sleeps: the loop says until when it is
  idle (``commit(idle_until=...)``, the next deadline minus a guard) and the writer stops before
  that, so it never holds the interpreter when the
  loop wakes (and the interpreter's switch interval is 0.2 ms meanwhile, so it would let go
  within that). If the rows wait more than half a flush interval for idle time, the writer
  drains anyway: durability comes first.

Either way the file is flushed to the operating system at least every ``flush_interval`` s of wall
time (0.1 s), on every event and on close, so Ctrl-C or a fault loses nothing (``close`` drains
every row) and SIGKILL loses at most the last ``flush_interval``. :func:`read_log` reads a file
back, also one whose writer was killed before it wrote the footer. The schemas are
:data:`~crane_hil.recording.topics.TOPICS`, documented for users in ``docs/recording.md``.

File layout: MCAP profile ``""`` (no ROS), message encoding ``"json"`` (orjson: numbers at full
precision, NaN and infinities as ``null``), one ``"jsonschema"`` schema per topic, messages
unchunked and uncompressed, written by foxglove-sdk's MCAP writer. ``log_time`` =
``publish_time`` = ns since the Unix epoch: the host's wall clock at t = 0 (``/meta``
``log_time_zero_ns``; see :meth:`Recorder.start_clock`) plus the run time ``t``, which every
message also carries (s, from 0; the start-up's events come before it).

Sinks. Every message goes to each :class:`RecordSink` of the recorder, on the writer side (never
from the loop's tick): the MCAP file is one (:class:`McapFileSink`); a live view is another::

    class RecordSink(Protocol):
        def add_channel(self, topic: str, schema_name: str, schema_json: bytes) -> None: ...
        def publish(self, topic: str, log_time_ns: int, data: bytes) -> None: ...
        def close(self) -> None: ...

``add_channel`` comes once per topic before its first ``publish``; ``data`` is the message's JSON;
a sink that raises is dropped with a warning on stderr (the recording goes on).
"""

from __future__ import annotations

import contextlib
import datetime
import io
import os
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader

from crane_hil import __version__
from crane_hil.errors import CraneHilError
from crane_hil.recording.held_signals import HeldSignals
from crane_hil.recording.message_checks import message_problem
from crane_hil.recording.rows import LAYOUT, TickRows
from crane_hil.recording.sinks import (  # noqa: F401 - re-exported: the recording's names
    McapFileSink,
    RecordingError,
    RecordSink,
    Sinks,
    time_ns,
)
from crane_hil.recording.topics import (  # noqa: F401 - re-exported: the recording's names
    BACKENDS,
    COMMAND,
    EVENTS,
    FAULT_LOG,
    JOINT_STATE,
    LIBRARY,
    LOOP,
    MESSAGE_ENCODING,
    META,
    OBSERVER,
    PATTERNS,
    PROFILE,
    RESHAPING,
    SCHEMA_ENCODING,
    SENSOR,
    TASK,
    TOPICS,
)
from crane_hil.recording.writer_process import WriterProcess

#: rows encoded per batch in simulated time
BATCH_ROWS = 256
#: rows the writer thread encodes per hold of the lock
_THREAD_BATCH = 2
#: the interpreter's thread switch interval while a writer thread runs, s
_SWITCH_INTERVAL_S = 2e-4

#: MCAP file magic (8 bytes) at both ends of a finished file
_MAGIC = b"\x89MCAP0\r\n"
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, record length


class LogReadError(CraneHilError):
    """A recording cannot be read: missing, not an MCAP file, or damaged."""


def _json_default(value: Any) -> Any:
    """The values orjson does not take natively (non-contiguous arrays, sets, paths)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (set, frozenset)):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot record a value of type {type(value).__name__}: {value!r}")


_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def encode_message(message: Mapping[str, Any]) -> bytes:
    """JSON bytes of one message; numpy arrays/scalars become lists/numbers, NaN/inf become null."""
    try:
        return orjson.dumps(message, default=_json_default, option=_OPTIONS)
    except orjson.JSONEncodeError as exc:
        raise TypeError(str(exc)) from exc


def unix_time_ns() -> int:
    """The host's wall clock, ns since the Unix epoch."""
    return time.time_ns()


class Recorder:
    """Writes one run to an MCAP file (and to any extra ``sinks``).

    ``meta`` becomes the first message (topic ``/meta``, ``t = 0``); ``crane_hil_version``,
    ``started_at`` (UTC, ISO-8601), ``log_time_zero_ns`` and ``command_line`` (``sys.argv``) are
    filled in when missing. ``backend`` is required (one of :data:`BACKENDS`), and so is
    ``period`` (s). ``reserve_ticks`` preallocates rows for a run of known length.
    ``writer_process``: the rows and messages are encoded and written by a writer process (see
    the module docstring; the file alone, no extra ``sinks``).

    The loop's thread fills :attr:`rows` and calls :meth:`commit`; :meth:`write` and
    :meth:`event` (any thread) record other messages at once. :attr:`faults` lists the fault
    names of the ``/fault_log`` messages recorded, :attr:`fault_events` the fault events'
    messages (the summary's ``faults``).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        meta: Mapping[str, Any],
        flush_interval: float = 0.1,
        sinks: Iterable[RecordSink] = (),
        reserve_ticks: int = 0,
        schemas: Mapping[str, dict] | None = None,
        writer_process: bool = False,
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
        meta.setdefault("log_time_zero_ns", unix_time_ns())
        meta.setdefault("command_line", list(sys.argv))
        self.meta = meta
        self.zero_ns = int(meta["log_time_zero_ns"])

        self.path = Path(path)
        #: topic -> JSON schema: TOPICS, with ``schemas`` (e.g. the truth's) in place of its own
        self._schemas = {**TOPICS, **(schemas or {})}
        self.flush_interval = float(flush_interval)
        sinks = tuple(sinks)
        self._out: Sinks | WriterProcess
        if writer_process:
            if sinks:
                raise ValueError("a writer process writes the file alone: a recording with extra "
                                 "sinks (a live view) needs writer_process=False")
            self._out = WriterProcess(self.path, self._schemas, self.zero_ns, self.flush_interval)
        else:
            self._out = Sinks(self.path, self._schemas, self.zero_ns, sinks)
        self._lock = threading.RLock()
        self._closed = False
        self._last_flush = time.monotonic()
        self.rows = TickRows(LAYOUT, reserve=reserve_ticks)
        self._encoded = 0  # rows written to the sinks
        self.faults: list[str] = []
        self.fault_events: list[str] = []
        self.events: list[dict[str, Any]] = []  # every event recorded (the summary's "ended")
        self._thread: threading.Thread | None = None
        self._wake = threading.Event()
        self._idle_until = float("inf")
        self._now: Callable[[], float] = time.monotonic
        self._stop_writer = False
        self._writer_error: BaseException | None = None
        self._add(META, 0.0, encode_message(meta))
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
        """Write every row, finish the file (summary section, footer) and close it. Idempotent."""
        if self._closed:
            return
        self._stop_thread()
        try:
            with self._lock:
                self._drain(self.rows.count)
        finally:
            self._closed = True
            self._out.close()

    # the loop's side ---------------------------------------------------------------------------

    def commit(self, idle_until: float | None = None) -> None:
        """Every row handed out so far is complete. ``idle_until`` (on the writer's clock, see
        :meth:`start_writer`): the loop sleeps until then, so the writer thread may work."""
        rows = self.rows
        rows.committed = rows.count
        if self._thread is not None:
            if idle_until is not None:
                self._idle_until = idle_until
            self._wake.set()
        elif (
            rows.committed - self._encoded >= BATCH_ROWS
            or time.monotonic() - self._last_flush >= self.flush_interval
        ):
            with self._lock:
                self._drain(rows.committed)
                self._flush_if_due()

    def start_writer(self, now: Callable[[], float], guard_s: float = 5e-4) -> None:
        """Encode and write the rows on a writer thread from now on (hardware runs).

        A recorder with a writer process has nothing to start: that process already does it.

        now: the clock of the ``idle_until`` values :meth:`commit` gets (the loop's clock).
        guard_s: the writer stops this long before ``idle_until``.
        """
        if self._thread is not None or isinstance(self._out, WriterProcess):
            return
        self._now = now
        self._guard = float(guard_s)
        self._stop_writer = False
        self._caught_up = time.monotonic()
        # the writer must let go of the interpreter within a fraction of a period when the loop
        # wakes (the default 5 ms switch interval is 2.5 periods); restored by close()
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, _SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._writer_loop, name="crane-hil-recorder", daemon=True)
        self._thread.start()

    def _writer_loop(self) -> None:
        rows, wake = self.rows, self._wake
        patience = self.flush_interval / 2
        # a thread inherits its creator's scheduling: under the loop's SCHED_FIFO (and CPU pin)
        # the writer would compete with the loop as its equal; as SCHED_OTHER on the loop's CPU
        # the kernel gives it that CPU only while the loop sleeps
        if hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        try:
            while True:
                wake.wait(self.flush_interval / 4)
                wake.clear()
                if self._stop_writer:
                    return
                while self._encoded < rows.committed:
                    idle = self._now() < self._idle_until - self._guard
                    overdue = time.monotonic() - self._caught_up >= patience
                    if not (idle or overdue):
                        break
                    with self._lock:
                        self._drain(min(rows.committed, self._encoded + _THREAD_BATCH))
                        if self._encoded >= rows.committed:
                            self._caught_up = time.monotonic()
                        self._flush_if_due()
                with self._lock:
                    if self._encoded >= rows.committed:
                        self._caught_up = time.monotonic()
                        self._flush_if_due()
        except BaseException as exc:  # surfaced by close(); the loop itself goes on
            self._writer_error = exc

    def _stop_thread(self) -> None:
        thread = self._thread
        if thread is None:
            return
        self._stop_writer = True
        self._wake.set()
        thread.join()
        self._thread = None
        sys.setswitchinterval(self._switch_interval)
        if self._writer_error is not None:
            error, self._writer_error = self._writer_error, None
            raise RecordingError(f"recording {self.path}: the writer failed: {error}") from error

    # writing -----------------------------------------------------------------------------------

    def start_clock(self, zero_ns: int) -> None:
        """The run's clock starts (t = 0) at Unix time ``zero_ns``: the MCAP time of every message
        from now on is ``zero_ns`` + its t, and ``/meta`` is written again with it as
        ``log_time_zero_ns`` (a reader takes the last ``/meta``). Before the first tick only: a
        recording opens before the run's start-up (tare, a move to the start posture), so its
        first zero is only the moment it opened."""
        with self._lock:
            if self.rows.count:
                raise RecordingError(
                    f"recording {self.path}: the run's clock must start before its first tick"
                )
            self.zero_ns = int(zero_ns)
            self.meta["log_time_zero_ns"] = self.zero_ns
            self._out.set_zero(self.zero_ns)
            self._add(META, 0.0, encode_message(self.meta))
            self.flush()

    def write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        """Record ``message`` on ``topic`` at run time ``t`` (s); its field ``"t"`` is set to t.

        ``topic`` is one of :data:`TOPICS` except ``/meta``; anything else raises ``ValueError``.
        """
        if topic not in TOPICS or topic == META:
            known = ", ".join(name for name in TOPICS if name != META)
            raise ValueError(f"unknown recording topic {topic!r}; topics are: {known}")
        message = dict(message)
        message["t"] = t
        if topic == FAULT_LOG:
            self.faults.append(str(message.get("fault", "")))
        with self._lock:
            self._add(topic, t, encode_message(message))
            self._flush_if_due()

    def event(self, t: float, kind: str, message: str, **data: Any) -> None:
        """Record an event (start, stop, fault, reshaping-started, ...) and flush at once.

        The rows committed before it are written first."""
        if kind == "fault":
            self.fault_events.append(str(message))
        payload = {"t": t, "kind": str(kind), "message": str(message), "data": data}
        self.events.append(payload)
        with self._lock:
            self._drain(self.rows.committed)
            self._add(EVENTS, t, encode_message(payload))
            self.flush()

    def flush(self) -> None:
        """Push everything written so far to the operating system (with a writer process: hand
        it over, and the process pushes it on at once)."""
        if self._closed:
            return
        with self._lock:
            self._out.flush()
            self._last_flush = time.monotonic()

    def _flush_if_due(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def _drain(self, stop: int) -> None:
        """Encode and write rows up to ``stop`` (the caller holds the lock)."""
        start = self._encoded
        if stop <= start:
            return
        # once taken, the rows are the writing end's; a signal waits until they are taken and
        # counted, and a write it cuts leaves their rest to the next: no row twice, none lost
        with HeldSignals():
            self._out.take_rows(self.rows.batch(start, stop))
            self._encoded = stop
            self._out.write_rows()

    def _add(self, topic: str, t: float, data: bytes) -> None:
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed; cannot write {topic}")
        self._out.publish(topic, time_ns(t, self.zero_ns), data)


# reading ---------------------------------------------------------------------------------------


@dataclass
class Log:
    """A recording read back.

    meta: the ``/meta`` message ({} if absent); topics: topic -> messages (dicts) in log-time order;
    truncated: the file ended before its footer (writer killed) or in the middle of a record;
    size: the file's length in bytes; readable: the length of its prefix of whole records (equal to
    ``size`` for a finished file).
    """

    path: Path
    meta: dict
    topics: dict[str, list[dict]] = field(default_factory=dict)
    truncated: bool = False
    size: int = 0
    readable: int = 0

    def messages(self, topic: str) -> list[dict]:
        """Messages of ``topic`` ([] if the log has none)."""
        return self.topics.get(topic, [])

    @property
    def config(self) -> dict:
        return self.meta.get("config") or {}

    @property
    def last_t(self) -> float | None:
        """The latest loop time (s) of any message after ``/meta``; None if there is none."""
        times = [m["t"] for messages in self.topics.values() for m in messages[-1:] if "t" in m]
        return float(max(times)) if times else None

    def describe_cut(self) -> str:
        """Where a truncated file was cut, in words (byte offset, last time)."""
        after = f", after t = {self.last_t:.3f} s" if self.last_t is not None else ", before any tick"
        return (f"{self.path} is cut at byte {self.readable} of {self.size}{after} (no footer: its "
                f"writer was stopped)")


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

    Raises :class:`LogReadError` for a missing or unreadable file, one that is not MCAP, or a
    message the readers cannot use (:func:`~crane_hil.recording.message_checks.message_problem`).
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
    if not data:
        raise LogReadError(f"{path} is empty (0 bytes): not a recording")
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
                    message = orjson.loads(record.data)
                except ValueError as exc:
                    raise LogReadError(f"{path}: a {topic} message is not JSON: {exc}") from exc
                messages = topics.setdefault(topic, [])
                if (problem := message_problem(topic, message)) is not None:
                    raise LogReadError(f"{path}: {topic} message {len(messages) + 1}: {problem}")
                messages.append((record.log_time, message))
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
    # the last: a run whose clock started wrote it again with the zero of that moment
    meta = meta_messages[-1] if meta_messages else {}
    return Log(path=path, meta=meta, topics=ordered, truncated=truncated, size=len(data),
               readable=usable)


def read_whole_log(path: str | os.PathLike, salvage: bool = False) -> Log:
    """:func:`read_log` for the commands that use a recording (export, plot).

    A truncated file raises :class:`LogReadError` saying where it was cut, unless ``salvage``: then
    what precedes the cut is returned (the caller says where it was cut, ``Log.describe_cut``).
    A file without a single tick raises too, salvage or not: there is nothing to use.
    """
    log = read_log(path)
    if log.truncated and not salvage:
        raise LogReadError(f"{log.describe_cut()}; --salvage reads what precedes the cut")
    if not any(log.messages(topic) for topic in TOPICS if "tick" in TOPICS[topic]["properties"]):
        cut = f"; {log.describe_cut()}" if log.truncated else ""
        raise LogReadError(f"{log.path} holds no ticks{cut}")
    return log

