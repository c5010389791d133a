"""The recording's writer process: encodes the tick rows and writes the MCAP file on another core.

A simulated run computes as fast as it can, so encoding in its own process (in batches between
ticks) stretches the run by about a quarter. With ``Recorder(..., writer_process=True)`` the loop's
process only copies each batch of rows into a pipe; this process, started with the recorder,
encodes the messages and writes the file (:class:`~crane_hil.recording.sinks.Sinks`, the same code
as in-process), so the two run side by side on a machine with two cores.

Durability: everything handed over is written, whatever happens to the loop's process. When the
pipe ends without a close (the loop's process was killed, even by SIGKILL) this process still
writes every whole frame it got and finishes the file, footer included. It runs in its own session
and ignores SIGINT, so a Ctrl-C at the terminal reaches only the loop's process, whose
``Recorder.close`` then hands over the rest. What it holds is pushed to the operating system at
least every ``flush_interval`` and on every flush frame.

The pipe (the process's stdin) carries frames: a header ``<BQ`` (kind, payload length), then the
payload. Kinds: ``INIT`` (JSON: path, zero_ns, schemas, width, flush_interval), ``ROWS`` (float64
rows of ``width`` columns, C order), ``MESSAGE`` (``<qH`` stamp and topic length, the topic, the
message's JSON), ``FLUSH`` and ``CLOSE`` (empty), ``ZERO`` (``<q``: the MCAP time of run time 0 for
the rows from now on, sent once the run's clock starts). The process answers on its stdout with lines:
``ready``, then ``closed`` once the file is finished, or ``error <reason>`` before it exits 1.

The process starts in :mod:`crane_hil.recording.writer_main`, which reads the pipe into memory
before this module's imports (see there).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import struct
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import orjson

from crane_hil.recording.held_signals import HeldSignals
from crane_hil.recording.pipe_reader import PipeReader
from crane_hil.recording.rows import LAYOUT
from crane_hil.recording.sinks import RecordingError, Sinks

INIT, ROWS, MESSAGE, FLUSH, CLOSE, ZERO = range(6)
_HEADER = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<qH")
_ZERO = struct.Struct("<q")
#: the pipe's size asked for (Linux; 1 MiB is the unprivileged maximum): a 256-row batch is about
#: 270 kB, so the loop's write does not wait for the writer to read
_PIPE_SIZE = 1 << 20
#: how long close() waits for the process to finish the file, s
_CLOSE_TIMEOUT_S = 120.0
#: the longest wait for room in the pipe between looks at a held signal, s
_WAIT_S = 0.05
_TIMEOUT = object()


class WriterProcess:
    """The loop's side: a :class:`~crane_hil.recording.sinks.Sinks` stand-in that hands every
    message and batch of rows to the writer process.

    Raises :class:`RecordingError` when the file cannot be created (checked here, at once) and when
    the process is gone or reports trouble (on the next hand-over, or at :meth:`close`).
    """

    def __init__(self, path: Path, schemas: Mapping[str, dict], zero_ns: int, flush_interval: float) -> None:
        self.path = path
        try:  # the usual mistakes (no such folder, no permission) now, in the caller's words
            path.parent.mkdir(parents=True, exist_ok=True)
            path.open("wb").close()
        except OSError as exc:
            raise RecordingError(f"cannot create recording {path}: {exc.strerror or exc}") from exc
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-m", "crane_hil.recording.writer_main"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
                start_new_session=True,  # out of the terminal's Ctrl-C and of a kill of our group
            )
        except OSError as exc:
            raise RecordingError(f"cannot start the writer process of {path}: {exc.strerror}") from exc
        self._fd = self._process.stdin.fileno()
        os.set_blocking(self._fd, False)  # a full pipe is waited for in select (see _send)
        with contextlib.suppress(AttributeError, OSError):  # Linux only; a smaller pipe still works
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, _PIPE_SIZE)
        self._pending: list[memoryview] = []  # the rest of a frame that a signal interrupted
        self._rows: np.ndarray | None = None  # rows taken, not yet handed over
        self._closed = False
        self._error: RecordingError | None = None  # why the process is gone, once it is
        init = {
            "path": str(path),
            "zero_ns": int(zero_ns),
            "schemas": dict(schemas),
            "width": LAYOUT.width,
            "flush_interval": float(flush_interval),
        }
        with HeldSignals() as held:
            self._send(INIT, orjson.dumps(init), held)

    def publish(self, topic: str, stamp: int, data: bytes) -> None:
        name = topic.encode()
        with HeldSignals() as held:
            self._send(MESSAGE, _MESSAGE_HEAD.pack(stamp, len(name)) + name + data, held)

    def set_zero(self, zero_ns: int) -> None:
        with HeldSignals() as held:
            self._send(ZERO, _ZERO.pack(int(zero_ns)), held)

    def publish_rows(self, batch: np.ndarray) -> None:
        self.take_rows(batch)
        self.write_rows()

    def take_rows(self, batch: np.ndarray) -> None:
        """Hold ``batch`` (rows never move) for :meth:`write_rows` to hand over."""
        self._rows = batch

    def write_rows(self) -> None:
        """Hand the rows taken over (a hand-over a signal cuts is ended by the next)."""
        with HeldSignals() as held:
            rows, self._rows = self._rows, None
            if rows is not None:
                self._send(ROWS, np.ascontiguousarray(rows, dtype=np.float64), held)

    def flush(self) -> None:
        with HeldSignals() as held:
            self._send(FLUSH, b"", held)

    def close(self) -> None:
        """Hand over the close, wait for the finished file; RecordingError if it is not (again
        on every call, once the process failed)."""
        if self._error is not None:
            raise self._error
        if self._closed:
            return
        with HeldSignals() as held:
            self._send(CLOSE, b"", held)
        self._closed = True
        lines = self._finish()
        if "closed" not in lines:
            self._error = self._failure(lines)
            raise self._error

    # ---------------------------------------------------------------------------------------------

    def _send(self, kind: int, payload, held: HeldSignals) -> None:
        """Write a frame (after the rest of one cut before): called with the signals held."""
        if self._error is not None:
            raise self._error
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed")
        body = memoryview(payload).cast("B")
        views = [*self._pending, memoryview(_HEADER.pack(kind, body.nbytes))]
        if body.nbytes:
            views.append(body)
        self._pending = []
        # the signals are held (HeldSignals): the count a write returns always reaches the
        # bookkeeping, where a handler raising right after the write would lose it
        try:
            while views:
                try:
                    written = os.writev(self._fd, views)
                except BlockingIOError:  # the pipe is full: the writer is behind
                    if held.caught:  # leave the rest to the next send, and let the signal act
                        break
                    select.select([], [self._fd], [], _WAIT_S)
                    continue
                while written:
                    if written >= views[0].nbytes:
                        written -= views.pop(0).nbytes
                    else:
                        views[0], written = views[0][written:], 0
        except BrokenPipeError:
            self._closed = True
            self._error = self._failure(self._finish())
            raise self._error from None
        finally:  # the rest of a frame not written (a signal, an error): the next send's first
            self._pending = [memoryview(bytes(view)) for view in views]

    def _finish(self) -> list[str]:
        """Close the pipe, wait for the process to exit; its status lines."""
        try:
            out, _ = self._process.communicate(timeout=_CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._process.kill()
            out, _ = self._process.communicate()
            return [f"error it did not finish the file within {_CLOSE_TIMEOUT_S:.0f} s"]
        except BrokenPipeError:  # it had already gone
            self._process.wait()
            out = self._process.stdout.read() if self._process.stdout else b""
        return out.decode(errors="replace").splitlines()

    def _failure(self, lines: list[str]) -> RecordingError:
        errors = [line.removeprefix("error ") for line in lines if line.startswith("error ")]
        if errors:
            return RecordingError(errors[-1])
        code = self._process.returncode
        how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with code {code}"
        return RecordingError(f"cannot write recording {self.path}: its writer process {how}")


class _Frames:
    """Whole frames from what a :class:`~crane_hil.recording.pipe_reader.PipeReader` read."""

    def __init__(self, reader: PipeReader) -> None:
        self._reader = reader
        self._buffer = bytearray()

    def next(self, timeout: float | None):
        """(kind, payload); None at the end of the stream (a cut last frame is dropped);
        :data:`_TIMEOUT` when nothing came within ``timeout`` s (None: wait)."""
        buffer = self._buffer
        while True:
            if len(buffer) >= _HEADER.size:
                kind, length = _HEADER.unpack_from(buffer)
                end = _HEADER.size + length
                if len(buffer) >= end:
                    payload = bytes(buffer[_HEADER.size : end])
                    del buffer[:end]
                    return kind, payload
            chunk = self._reader.take(timeout)
            if chunk is None:
                return _TIMEOUT
            if not chunk:
                return None
            buffer += chunk


def _say(line: str) -> None:
    with contextlib.suppress(OSError):  # the loop's process may be gone: the file is what counts
        os.write(1, line.encode(errors="replace") + b"\n")


def serve(reader: PipeReader) -> int:
    """The process's work: the frames ``reader`` gets from the pipe into the file; the exit code."""
    frames = _Frames(reader)
    first = frames.next(None)
    if first is None or first is _TIMEOUT or first[0] != INIT:
        _say("error the recorder sent no start frame")
        return 2
    init = orjson.loads(first[1])
    width, interval = int(init["width"]), float(init["flush_interval"])
    try:
        sinks = Sinks(Path(init["path"]), init["schemas"], init["zero_ns"])
    except RecordingError as exc:
        _say(f"error {exc}")
        return 1
    _say("ready")
    dirty, flushed_at = False, time.monotonic()
    try:
        while True:
            frame = frames.next(max(0.0, flushed_at + interval - time.monotonic()) if dirty else None)
            if frame is None or frame is _TIMEOUT or frame[0] in (FLUSH, CLOSE):
                if dirty:
                    sinks.flush()
                    dirty, flushed_at = False, time.monotonic()
                if frame is None or (frame is not _TIMEOUT and frame[0] == CLOSE):
                    break  # closed, or the loop's process is gone: finish the file either way
                continue
            kind, payload = frame
            if kind == ROWS:
                sinks.publish_rows(np.frombuffer(payload).reshape(-1, width))
            elif kind == MESSAGE:
                stamp, length = _MESSAGE_HEAD.unpack_from(payload)
                start = _MESSAGE_HEAD.size
                topic = payload[start : start + length].decode()
                sinks.publish(topic, stamp, payload[start + length :])
            elif kind == ZERO:
                sinks.set_zero(_ZERO.unpack(payload)[0])
            else:
                raise RecordingError(f"cannot write recording {sinks.path}: unknown frame kind {kind}")
            dirty = True
            if time.monotonic() - flushed_at >= interval:
                sinks.flush()
                dirty, flushed_at = False, time.monotonic()
        sinks.close()
    except Exception as exc:  # the file's trouble or a bad frame: say it, keep what is written
        _say(
            f"error {exc}"
            if isinstance(exc, RecordingError)
            else f"error cannot write recording {sinks.path}: {type(exc).__name__}: {exc}"
        )
        with contextlib.suppress(Exception):
            sinks.close()
        return 1
    _say("closed")
    return 0
