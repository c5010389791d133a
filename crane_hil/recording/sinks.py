"""Where a recording's messages go: the MCAP file and any extra sinks (a live view).

:class:`Sinks` is the writing end of a :class:`~crane_hil.recording.log.Recorder`. It registers a
topic's channel on first use, encodes batches of tick rows into their messages and hands every
message to each sink. It runs wherever the recorder writes: in the loop's process (in batches, or
on the writer thread) or in the writer process (:mod:`crane_hil.recording.writer_process`).
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Protocol

import foxglove
import numpy as np
import orjson
from foxglove.mcap import MCAPWriteOptions

from crane_hil.errors import CraneHilError
from crane_hil.recording.rows import encode_rows
from crane_hil.recording.topics import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING


class RecordingError(CraneHilError):
    """A recording cannot be created or written (exit code 1)."""


class RecordSink(Protocol):
    """Where recorded messages go, called from the writer side (see the module docstring)."""

    def add_channel(self, topic: str, schema_name: str, schema_json: bytes) -> None: ...

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None: ...

    def close(self) -> None: ...


def time_ns(t: float, zero_ns: int = 0) -> int:
    """MCAP timestamp of run time ``t`` (s): ``zero_ns + int(t * 1e9)`` ns. ``t`` may be negative
    (the start-up's events come before t = 0), not before the zero's own epoch."""
    if not math.isfinite(t) or t * 1e9 < -zero_ns:
        raise ValueError(f"run time must be finite and not before the log's epoch, got {t!r} s")
    return zero_ns + int(t * 1e9)


#: what the file's writer raises when the file cannot be written: foxglove-sdk reports I/O errors
#: (a full disk) as RuntimeError "FoxgloveError: MCAP error: ..."
_FILE_ERRORS = (OSError, RuntimeError)


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    return str(exc).removeprefix("FoxgloveError: ")


class McapFileSink:
    """The MCAP file: foxglove-sdk's writer (Rust) on a private context, unchunked, uncompressed.

    ``flush`` pushes everything written to the operating system; ``abandon`` lets go of a file that
    cannot be written (a writer left to the interpreter's exit panics there).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._context = foxglove.Context()
        options = MCAPWriteOptions(compression=None, use_chunks=False, profile=PROFILE)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = foxglove.open_mcap(
                path, allow_overwrite=True, context=self._context, writer_options=options
            )
        except _FILE_ERRORS as exc:
            raise RecordingError(f"cannot create recording {path}: {_reason(exc)}") from exc
        self._log: dict[str, Callable[[bytes, int], None]] = {}

    def add_channel(self, topic: str, schema_name: str, schema_json: bytes) -> None:
        schema = foxglove.Schema(name=schema_name, encoding=SCHEMA_ENCODING, data=schema_json)
        channel = foxglove.Channel(
            topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=self._context
        )
        self._log[topic] = channel.base.log

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self._log[topic](data, log_time_ns)

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()

    def abandon(self) -> None:
        with contextlib.suppress(*_FILE_ERRORS):
            self.close()
        self._writer = None


class Sinks:
    """The file at ``path`` and the extra ``sinks`` of one recording.

    schemas: topic -> JSON schema, for each topic's channel; zero_ns: the MCAP time of run time 0.
    The file's trouble raises :class:`RecordingError`; an extra sink that raises is dropped with a
    warning on stderr (the recording goes on).
    """

    def __init__(
        self, path: Path, schemas: Mapping[str, dict], zero_ns: int, sinks: Iterable[RecordSink] = ()
    ) -> None:
        self.path = path
        self.zero_ns = int(zero_ns)
        self._schemas = schemas
        self._file = McapFileSink(path)
        self._sinks: list[RecordSink] = [self._file, *sinks]
        self._channels: set[str] = set()
        #: the messages of the last batch of rows, and how many of them are written: a signal's
        #: exception (Ctrl-C) may cut a batch, and the next hand-over writes its rest first
        self._batch: list[tuple[str, float, bytes]] = []
        self._written = 0
        self._failed: RecordingError | None = None  # the file's error, once it had one

    def set_zero(self, zero_ns: int) -> None:
        """Stamp the rows from now on with ``zero_ns`` as the MCAP time of run time 0."""
        self._write_batch()  # the rows taken before keep the zero they were taken with
        self.zero_ns = int(zero_ns)

    def publish(self, topic: str, stamp: int, data: bytes) -> None:
        """One message (``data``: its JSON) on ``topic`` at MCAP time ``stamp`` (ns)."""
        self._write_batch()  # the rest of a batch a signal cut, first
        self._publish(topic, stamp, data)

    def publish_rows(self, batch: np.ndarray) -> None:
        """Every message of a batch of tick rows (of the recording's row layout), row by row."""
        self.take_rows(batch)
        self.write_rows()

    def take_rows(self, batch: np.ndarray) -> None:
        """Encode a batch of rows: from now on this object owns their messages (a signal that
        cuts this call leaves the batch not taken)."""
        messages = list(encode_rows(batch))
        self._write_batch()
        self._batch, self._written = messages, 0

    def write_rows(self) -> None:
        """Write the messages taken and not yet written (cut by a signal: the next call, or any
        other write, goes on from the first one not written)."""
        self._write_batch()

    def _publish(self, topic: str, stamp: int, data: bytes) -> None:
        if self._failed is not None:
            raise self._failed
        if topic not in self._channels:
            self._register(topic)
        if len(self._sinks) == 1:  # the file alone (the common case): no loop, one handler
            try:
                self._file.publish(topic, stamp, data)
            except _FILE_ERRORS as exc:
                raise self._write_error(exc) from exc
            return
        for sink in self._sinks:
            try:
                sink.publish(topic, stamp, data)
            except _FILE_ERRORS as exc:
                if sink is self._file:
                    raise self._write_error(exc) from exc
                self._drop(sink, exc)
            except Exception as exc:
                if sink is self._file:
                    raise
                self._drop(sink, exc)

    def _write_batch(self) -> None:
        """The messages of :attr:`_batch` from :attr:`_written` on."""
        messages, zero_ns = self._batch, self.zero_ns
        if self._written >= len(messages):
            return
        if self._failed is not None:
            raise self._failed
        last_t, stamp = None, 0
        first = i = self._written
        try:
            if len(self._sinks) == 1:
                # the file alone (the common case): straight to its writer, _publish's checks once
                channels, register, publish = self._channels, self._register, self._file.publish
                try:
                    for i in range(first, len(messages)):
                        topic, t, data = messages[i]
                        if t != last_t:  # a row's messages share its time
                            last_t, stamp = t, time_ns(t, zero_ns)
                        if topic not in channels:
                            register(topic)
                        publish(topic, stamp, data)
                except _FILE_ERRORS as exc:
                    raise self._write_error(exc) from exc
            else:
                publish = self._publish
                for i in range(first, len(messages)):
                    topic, t, data = messages[i]
                    if t != last_t:
                        last_t, stamp = t, time_ns(t, zero_ns)
                    publish(topic, stamp, data)
            i = len(messages)
        finally:  # cut short (a signal, an error): message i is the first not written
            if i >= len(messages):  # all written: let go of the batch (~2 MB of messages)
                self._batch, self._written = [], 0
            else:
                self._written = i

    def flush(self) -> None:
        """Push everything written so far to the operating system."""
        self._write_batch()
        if self._failed is not None:
            raise self._failed
        try:
            self._file.flush()
        except _FILE_ERRORS as exc:
            raise self._write_error(exc) from exc

    def close(self) -> None:
        """Finish the file (summary section, footer) and close every sink."""
        try:
            self._write_batch()
        finally:
            self._close_sinks()

    def _close_sinks(self) -> None:
        for sink in self._sinks:
            try:
                sink.close()
            except _FILE_ERRORS as exc:
                if sink is self._file:
                    self._file.abandon()
                    raise RecordingError(f"cannot finish recording {self.path}: {_reason(exc)}") from exc
                print(f"crane-hil: recording sink {sink!r} failed on close: {exc}", file=sys.stderr)
            except Exception as exc:  # another sink's trouble does not lose the file
                print(f"crane-hil: recording sink {sink!r} failed on close: {exc}", file=sys.stderr)

    def _write_error(self, exc: BaseException) -> RecordingError:
        """The file cannot be written: let go of it (what is on disk stays readable); every
        later write raises the same error."""
        self._file.abandon()
        self._failed = RecordingError(f"cannot write recording {self.path}: {_reason(exc)}")
        return self._failed

    def _register(self, topic: str) -> None:
        schema = self._schemas[topic]
        data = orjson.dumps(schema)
        for sink in list(self._sinks):
            try:
                sink.add_channel(topic, schema["title"], data)
            except Exception as exc:
                if sink is self._file:
                    raise
                self._drop(sink, exc)
        self._channels.add(topic)

    def _drop(self, sink: RecordSink, exc: BaseException) -> None:
        print(f"crane-hil: recording sink {sink!r} failed and is dropped: {exc}", file=sys.stderr)
        self._sinks.remove(sink)
        with contextlib.suppress(Exception):  # it failed already; the recording goes on
            sink.close()
