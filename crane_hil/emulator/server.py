"""The lifecycle every emulator shares: a device endpoint served from one thread.

``start()`` opens the endpoint (a pseudo-terminal, or a python-can bus) and starts the serving
thread; ``stop()`` ends the thread first (so nothing reads a closed endpoint), then closes the
endpoint. Both are idempotent; an emulator is a context manager. A subclass supplies
``_open_endpoint`` / ``_close_endpoint`` (:class:`PtyServer` does for a pty), ``endpoint`` (what a
driver connects to) and ``_serve`` (the loop, which runs until ``self._stop`` is set).
"""

from __future__ import annotations

import abc
import contextlib
import os
import termios
import threading
import tty
from typing import Self


class EmulatorServer(abc.ABC):
    """One emulated device served by one daemon thread named ``thread_name``."""

    thread_name = "emulator"

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    @abc.abstractmethod
    def endpoint(self) -> str | None:
        """What a driver connects to (a device path, or ``INTERFACE:CHANNEL``); None when stopped."""

    @abc.abstractmethod
    def _open_endpoint(self) -> None: ...

    @abc.abstractmethod
    def _close_endpoint(self) -> None:
        """Release the endpoint; idempotent, never raises."""

    @abc.abstractmethod
    def _serve(self) -> None:
        """The serving loop: runs until ``self._stop`` is set."""

    def _before_serving(self) -> None:  # noqa: B027 - an optional hook
        """Called after the endpoint is open, before the thread starts."""

    def _after_serving(self) -> None:  # noqa: B027 - an optional hook
        """Called once the thread has ended, before the endpoint is closed."""

    def start(self) -> str:
        """Open the endpoint and start serving; returns :attr:`endpoint`."""
        if self._thread is None:
            self._open_endpoint()
            self._before_serving()
            self._stop.clear()
            self._thread = threading.Thread(target=self._serve, name=self.thread_name, daemon=True)
            self._thread.start()
        return self.endpoint  # type: ignore[return-value]

    def stop(self) -> None:
        """Stop serving, then close the endpoint. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
            self._after_serving()
        self._close_endpoint()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class PtyServer(EmulatorServer):
    """An emulator on a pseudo-terminal (``os.openpty``): the driver opens :attr:`path`; the
    emulator reads and writes ``self._master``. The slave fd stays open, so the master never sees
    EIO while no driver holds the port. ``raw_master``: put the master in raw mode too;
    ``blocking_master``: False makes writes to a full pty raise instead of waiting."""

    raw_master = False
    blocking_master = True

    def __init__(self) -> None:
        super().__init__()
        self._master: int | None = None
        self._slave: int | None = None
        self._path: str | None = None

    @property
    def path(self) -> str | None:
        """The pty's slave path (``/dev/pts/N``) while serving."""
        return self._path

    @property
    def endpoint(self) -> str | None:
        return self._path

    def _open_endpoint(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        if self.raw_master:
            tty.setraw(master, termios.TCSANOW)
        if not self.blocking_master:
            os.set_blocking(master, False)
        self._master, self._slave, self._path = master, slave, os.ttyname(slave)

    def _close_endpoint(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
