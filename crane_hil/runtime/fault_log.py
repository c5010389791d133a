"""The last ticks before a fault, as libfranka attaches its log to a control exception.

The supervisor appends every tick's snapshot by reference (its arrays are read-only or fresh each
tick); the conversion to JSON-ready values happens only when a fault is written into the recording.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from crane_hil.runtime.supervisor import TickSnapshot


class FaultLog:
    """A ring buffer of the last ``length`` tick snapshots."""

    def __init__(self, length: int) -> None:
        self._ticks: deque[TickSnapshot] = deque(maxlen=length)

    def append(self, snap: TickSnapshot) -> None:
        self._ticks.append(snap)

    def __len__(self) -> int:
        return len(self._ticks)

    def __iter__(self) -> Iterator[TickSnapshot]:
        return iter(self._ticks)

    def as_json(self) -> list[dict[str, Any]]:
        """The ticks as plain JSON-ready dicts (t, tick, q, dq, current, tau, x, goal_current, F,
        error); a key is left out where the tick failed before it had the value."""
        return [_as_json(snap) for snap in self._ticks]


def _as_json(snap: TickSnapshot) -> dict[str, Any]:
    item: dict[str, Any] = {"t": snap.t, "tick": snap.tick}
    if snap.state is not None:
        item.update(q=snap.state.q.tolist(), dq=snap.state.dq.tolist(), current=snap.state.current.tolist())
    if snap.output is not None:
        item.update(tau=np.asarray(snap.output.tau).tolist(), x=np.asarray(snap.output.x).tolist())
    if snap.current is not None:
        item["goal_current"] = np.asarray(snap.current).tolist()
    if snap.sensor is not None:
        item["F"] = snap.sensor.force.tolist()
    if snap.error is not None:
        item["error"] = str(snap.error)
    return item
