"""The last ticks before a fault, as libfranka attaches its log to a control exception.

Each tick's values are copied into a preallocated ring (one float64 row per tick, no reference
kept to the tick's objects): holding the whole of the last ``length`` ticks' states, outputs and
samples alive (500 ticks, about 1 MB) would make every tick allocate from memory that has left the
cache. The conversion to JSON-ready values happens only when a fault is written into the recording.

A recorded run's whole ticks (state, output, goal current and sensor sample all present) are in
the recording's row store already, which keeps every row until the run ends: for them the ring
keeps the row's index instead of a second copy (:attr:`FaultLog.rows`), and the JSON reads the same
values from that row.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from crane_hil.recording.rows import LAYOUT
from crane_hil.recording.topics import COMMAND, JOINT_STATE, SENSOR, TASK

if TYPE_CHECKING:
    from crane_hil.control.pipeline import ControlOutput
    from crane_hil.recording.rows import TickRows
    from crane_hil.runtime.supervisor import TickSnapshot
    from crane_hil.transport.base import ArmState, WrenchSample

#: a row's columns: q, dq, current (the state), tau, x (the output), goal_current, F (the sample)
_Q, _DQ, _CURRENT, _TAU, _X, _GOAL, _F = (
    slice(0, 7),
    slice(7, 14),
    slice(14, 21),
    slice(21, 28),
    slice(28, 31),
    slice(31, 38),
    slice(38, 41),
)
_WIDTH = 41
#: which parts a row holds (bit flags)
_STATE, _OUTPUT, _GOAL_CURRENT, _SENSOR = 1, 2, 4, 8
_ALL = _STATE | _OUTPUT | _GOAL_CURRENT | _SENSOR
#: a whole tick whose values are in row ``_row[i]`` of the recording's row store
_RECORDED = 16
#: where a recorded row holds the same values: the joint state's q, dq and current, the command's
#: tau and goal current, the task's x, the sensor's F
_ROW_Q, _ROW_DQ, _ROW_CURRENT = (LAYOUT.slice(JOINT_STATE, n) for n in ("q", "dq", "current"))
_ROW_TAU, _ROW_GOAL = LAYOUT.slice(COMMAND, "tau"), LAYOUT.slice(COMMAND, "current")
_ROW_X, _ROW_F = LAYOUT.slice(TASK, "x"), LAYOUT.slice(SENSOR, "F")


class FaultLog:
    """A ring of the last ``length`` ticks: t, tick, and where the tick had them the joint state
    (q, dq, current), the output's tau and x, the goal current, the sensor's force, the error.

    ``rows``: the recording's row store, when the run records; :meth:`add` is then told the row
    each tick went into."""

    def __init__(self, length: int, rows: TickRows | None = None) -> None:
        self._length = int(length)
        #: the recording's row store (None: every tick's values are copied into the ring)
        self.rows = rows
        self._values = np.full((self._length, _WIDTH), np.nan)
        self._t = [0.0] * self._length
        self._tick = [0] * self._length
        self._parts = [0] * self._length
        self._row = [0] * self._length  # the row in ``rows`` of a _RECORDED tick
        self._errors: list[Exception | None] = [None] * self._length
        self._next = 0  # the row the next tick goes into
        self._count = 0

    def add(
        self,
        t: float,
        tick: int,
        state: ArmState | None,
        output: ControlOutput | None,
        current: np.ndarray | None,
        sensor: WrenchSample | None,
        error: Exception | None = None,
        recorded_row: int | None = None,
    ) -> None:
        """Copy one tick's values (any of them None where the tick failed before it).
        ``recorded_row``: the index in :attr:`rows` of the row this tick was recorded in; a whole
        tick's values are there already, and the ring keeps the index instead of a copy."""
        i = self._next
        whole = state is not None and output is not None and current is not None and sensor is not None
        if whole and recorded_row is not None:
            self._row[i] = recorded_row
            parts = _RECORDED
        elif whole:
            np.concatenate(
                (state.q, state.dq, state.current, output.tau, output.x, current, sensor.force),
                out=self._values[i],
            )
            parts = _ALL
        else:
            row = self._values[i]
            parts = 0
            if state is not None:
                row[_Q], row[_DQ], row[_CURRENT] = state.q, state.dq, state.current
                parts |= _STATE
            if output is not None:
                row[_TAU], row[_X] = output.tau, output.x
                parts |= _OUTPUT
            if current is not None:
                row[_GOAL] = current
                parts |= _GOAL_CURRENT
            if sensor is not None:
                row[_F] = sensor.force
                parts |= _SENSOR
        self._t[i] = t
        self._tick[i] = tick
        self._parts[i] = parts
        self._errors[i] = error
        self._next = i + 1 if i + 1 < self._length else 0
        if self._count < self._length:
            self._count += 1

    def append(self, snap: TickSnapshot) -> None:
        """:meth:`add` of a :class:`~crane_hil.runtime.supervisor.TickSnapshot`."""
        self.add(snap.t, snap.tick, snap.state, snap.output, snap.current, snap.sensor, snap.error)

    def __len__(self) -> int:
        return self._count

    def as_json(self) -> list[dict[str, Any]]:
        """The ticks, oldest first, as plain JSON-ready dicts (t, tick, q, dq, current, tau, x,
        goal_current, F, error); a key is left out where the tick failed before it had the value."""
        first = (self._next - self._count) % self._length
        return [self._as_json((first + k) % self._length) for k in range(self._count)]

    def _as_json(self, i: int) -> dict[str, Any]:
        row, parts = self._values[i], self._parts[i]
        item: dict[str, Any] = {"t": self._t[i], "tick": self._tick[i]}
        if parts == _RECORDED:
            recorded = self.rows.row(self._row[i])
            item.update(
                q=recorded[_ROW_Q].tolist(),
                dq=recorded[_ROW_DQ].tolist(),
                current=recorded[_ROW_CURRENT].tolist(),
                tau=recorded[_ROW_TAU].tolist(),
                x=recorded[_ROW_X].tolist(),
                goal_current=recorded[_ROW_GOAL].tolist(),
                F=recorded[_ROW_F].tolist(),
            )
            parts = 0
        if parts & _STATE:
            item.update(q=row[_Q].tolist(), dq=row[_DQ].tolist(), current=row[_CURRENT].tolist())
        if parts & _OUTPUT:
            item.update(tau=row[_TAU].tolist(), x=row[_X].tolist())
        if parts & _GOAL_CURRENT:
            item["goal_current"] = row[_GOAL].tolist()
        if parts & _SENSOR:
            item["F"] = row[_F].tolist()
        if self._errors[i] is not None:
            item["error"] = str(self._errors[i])
        return item
