"""Signals held while the recorder hands rows over, so that no row is written twice or lost,
and while a run stops, so that nothing cuts a controlled stop short.

Python runs a signal's handler between two bytecodes of the main thread. A handler that raises
(Ctrl-C's KeyboardInterrupt, ``run``'s SIGTERM) right after a write returned loses the count it
returned, and between two steps of a hand-over it leaves rows counted as written that were not,
or the other way round. While :class:`HeldSignals` is entered the handlers only take note, and
the signal acts as soon as the hand-over is whole. Nested holds pass a noted signal outwards.
"""

from __future__ import annotations

import signal
import threading

#: the signals held: those a command turns into an exception that unwinds it (Ctrl-C, SIGTERM,
#: a hang-up of its terminal)
HELD = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class HeldSignals:
    """While it is entered in the main thread, SIGINT, SIGTERM and SIGHUP (where Python handlers
    are set) only take note; on exit the handlers are put back and the first signal noted is handed to its
    handler (which raises KeyboardInterrupt, say) there. Elsewhere than in the main thread,
    nothing: Python runs its signal handlers in the main thread only."""

    def __enter__(self) -> HeldSignals:
        self.caught: list[int] = []
        self._saved: dict[int, object] = {}
        if threading.current_thread() is threading.main_thread():
            try:
                for number in HELD:
                    handler = signal.getsignal(number)
                    if callable(handler):
                        self._saved[number] = handler
                        signal.signal(number, self._note)
            except BaseException:  # a signal acted before all were held: put back what was
                self._restore()
                raise
        return self

    def _note(self, number: int, frame: object) -> None:  # noqa: ARG002 - signal API
        self.caught.append(number)

    def _restore(self) -> None:
        for number, handler in self._saved.items():
            signal.signal(number, handler)

    def __exit__(self, *exc_info: object) -> None:
        self._restore()
        if self.caught:
            number = self.caught[0]
            self._saved[number](number, None)
