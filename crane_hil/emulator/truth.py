"""The emulator's ground truth, recorded in the run format (``crane-hil emulate --log PATH``).

What the plant and the emulated motors really did, sampled every ``period`` of plant time, in the
same MCAP format as a driver's recording (:mod:`crane_hil.recording.log`, ``docs/recording.md``), with
``/meta`` backend ``"emulator-truth"``:

* ``/joint_state``: ``q`` [7] rad, ``dq`` [7] rad/s, ``current`` [7] A (Present Current: the
  current that acts), ``hardware_error`` [7], plus what only the emulator knows, declared in the
  truth's own ``/joint_state`` schema (:data:`crane_hil.recording.topics.TRUTH_TOPICS`):
  ``goal_current`` [7] A (the Goal Current register), ``torque_enabled`` [7] and
  ``watchdog_tripped`` [7] (bools), ``operating_mode`` [7] (0 current, 3 position, 5 current-based
  position);
* ``/sensor``: ``F`` [3] N, the true contact force of the impactor on the dummy (base frame,
  pressing down is negative z, ``plant.contact_force()``), ``L`` [3] N*s its time integral
  (``plant.contact_impulse()`` minus its value at the run start), ``M`` zeros, ``saturated`` all
  False;
* ``/events``: start (the first torque enable), every fault when it fires, watchdog trips, stop.

Time base: ``t`` = plant time since the first Torque Enable = 1 the emulator accepted (s), the
clock fault times (``at=``) use too. The bus thread hands samples over through a queue; one writer
thread encodes and writes them (the Recorder is not thread-safe), so the bus never waits for the
disk. The file is flushed every 100 ms and closed cleanly by :meth:`TruthLog.close`.
"""

from __future__ import annotations

import os
import queue
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from crane_hil.recording.log import JOINT_STATE, SENSOR, Recorder
from crane_hil.recording.topics import TRUTH_TOPICS

_STOP = object()


@dataclass(frozen=True)
class _RunStart:
    """The first torque enable happened at Unix time ``zero_ns``."""

    zero_ns: int


@dataclass(frozen=True)
class TruthSample:
    """One instant of the emulated world. t: plant time since the run start, s; tick: sample
    index k (t = k * period); arrays (7,) per joint J1..J7 unless noted; currents in A; force (3,)
    N and impulse (3,) N*s in the base frame."""

    t: float
    tick: int
    q: np.ndarray
    dq: np.ndarray
    current: np.ndarray
    goal_current: np.ndarray
    torque_enabled: tuple[bool, ...]
    watchdog_tripped: tuple[bool, ...]
    operating_mode: tuple[int, ...]
    hardware_error: tuple[int, ...]
    force: np.ndarray
    impulse: np.ndarray


class TruthLog:
    """Writes :class:`TruthSample` and events to ``path`` from a thread of its own.

    period: the sampling period, s of plant time (it is the log's ``/meta`` period); config: what
    the emulator runs with (stored in ``/meta``). ``on_sample`` and ``on_event`` may be called
    from any thread; ``close`` writes what is queued, then the footer. Writing errors are kept in
    ``error`` (the emulator keeps serving; the log simply ends).
    """

    def __init__(self, path: str | os.PathLike, period: float,
                 config: dict[str, Any] | None = None) -> None:
        self.period = float(period)
        self._recorder = Recorder(path, meta={"backend": "emulator-truth", "period": self.period,
                                              "pattern": None, "config": dict(config or {})},
                                  schemas=TRUTH_TOPICS)
        self.path = self._recorder.path
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._write_all, name="truth-log", daemon=True)
        self._closed = False
        self.error: BaseException | None = None
        self._thread.start()

    def on_sample(self, sample: TruthSample) -> None:
        self._queue.put(sample)

    def on_event(self, t: float, kind: str, message: str, data: dict[str, Any]) -> None:
        self._queue.put((max(0.0, float(t)), kind, message, data))

    def on_run_start(self, zero_ns: int) -> None:
        self._queue.put(_RunStart(int(zero_ns)))

    def close(self) -> None:
        """Write everything queued, then the summary and footer. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout=10.0)
        if not self._thread.is_alive():
            self._recorder.close()

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write_all(self) -> None:
        recorder = self._recorder
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self.error is not None:
                continue
            try:
                if isinstance(item, TruthSample):
                    _write_sample(recorder, item)
                elif isinstance(item, _RunStart):  # the log's log_time zero: the run's t = 0
                    recorder.start_clock(item.zero_ns)
                else:
                    t, kind, message, data = item
                    recorder.event(t, kind, message, **data)
            except Exception as exc:  # noqa: BLE001 - keep serving; the owner reports it
                self.error = exc


def _write_sample(recorder: Recorder, s: TruthSample) -> None:
    recorder.write(JOINT_STATE, s.t, {
        "tick": s.tick, "q": s.q, "dq": s.dq, "current": s.current,
        "hardware_error": list(s.hardware_error), "goal_current": s.goal_current,
        "torque_enabled": list(s.torque_enabled), "watchdog_tripped": list(s.watchdog_tripped),
        "operating_mode": list(s.operating_mode),
    })
    recorder.write(SENSOR, s.t, {
        "tick": s.tick, "F": s.force, "M": [0.0, 0.0, 0.0], "L": s.impulse,
        "saturated": [False] * 6,
    })
