"""A pipe read into memory on a thread of its own: the writer process's input
(:mod:`crane_hil.recording.writer_main` starts it before the encoding's imports). Only the
standard library, so that it can start in the process's first milliseconds."""

from __future__ import annotations

import collections
import os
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
