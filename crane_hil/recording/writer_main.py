"""The writer process's entry point: ``python -m crane_hil.recording.writer_main``.

It empties the pipe from its first millisecond. The encoding needs numpy, orjson and the MCAP
writer, whose imports take 150-220 ms here; a simulated run fills the 1 MiB pipe in about 100 ms
of that, and its loop then waited on the full pipe for 35-70 ms of every run. So this module
imports only the standard library, starts a :class:`PipeReader` on the pipe (the process's stdin),
and only then imports :mod:`crane_hil.recording.writer_process`, whose :func:`serve` takes its
frames from the reader.

Durability is the pipe's: what the reader holds is the process's, as what the pipe held was, and
is written whatever happens to the loop's process. The reader stops reading while it holds
:data:`MAX_HELD_BYTES`, so a writer that falls behind still holds the loop back, as the pipe did.
"""

from __future__ import annotations

import collections
import contextlib
import os
import signal
import threading

#: the longest read, bytes (the pipe's size the loop's side asks for)
READ_BYTES = 1 << 20
#: the most the reader holds before it waits for the writer to take some, bytes
MAX_HELD_BYTES = 64 << 20


class PipeReader:
    """Reads a file descriptor into memory on a daemon thread; :meth:`take` hands out what came.

    The end of the stream (or a read error: the writing end is gone either way) is an empty
    ``bytes`` from :meth:`take`, once everything read before it has been taken.
    """

    def __init__(self, fd: int, max_held: int = MAX_HELD_BYTES) -> None:
        self._fd = fd
        self._max_held = int(max_held)
        self._chunks: collections.deque[bytes] = collections.deque()
        self._held = 0
        self._ended = False
        self._ready = threading.Condition()
        self._thread = threading.Thread(target=self._read, name="crane-hil-pipe-reader", daemon=True)

    def start(self) -> PipeReader:
        self._thread.start()
        return self

    def _read(self) -> None:
        ready = self._ready
        while True:
            with ready:
                ready.wait_for(lambda: self._held < self._max_held)
            try:
                chunk = os.read(self._fd, READ_BYTES)
            except OSError:
                chunk = b""
            with ready:
                if chunk:
                    self._chunks.append(chunk)
                    self._held += len(chunk)
                else:
                    self._ended = True
                ready.notify_all()
            if not chunk:
                return

    def take(self, timeout: float | None) -> bytes | None:
        """Everything read and not yet taken, waiting up to ``timeout`` s for something (None:
        for as long as it takes); ``b""`` at the end of the stream, None when nothing came."""
        ready = self._ready
        with ready:
            if not ready.wait_for(lambda: self._chunks or self._ended, timeout):
                return None
            if not self._chunks:
                return b""
            data = b"".join(self._chunks)
            self._chunks.clear()
            self._held = 0
            ready.notify_all()
            return data


def plain_scheduling() -> None:
    """Ordinary scheduling on every CPU, whatever the parent had (it may run SCHED_FIFO, pinned).
    Linux applies both to the calling thread and to the threads it starts later: called first."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the loop's: it closes the recorder
    plain_scheduling()
    reader = PipeReader(0).start()
    from crane_hil.recording import writer_process  # the encoding's imports, while the pipe drains

    code = writer_process.serve(reader)
    # the file is finished (or abandoned) and the status line written when serve() returns:
    # nothing is left to flush, and the interpreter's teardown (numpy, orjson, the MCAP writer)
    # took 30-35 ms here, which Recorder.close() waits for at the end of every run
    os._exit(code)


if __name__ == "__main__":
    main()
