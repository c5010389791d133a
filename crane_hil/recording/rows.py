"""The fixed layout of one recorded tick, and the preallocated store the loop writes it into.

The loop's real-time path does not encode anything: it copies its arrays into one float64 row of
:data:`LAYOUT` (a few slice assignments, no allocation) in a :class:`TickRows` store that was
allocated in blocks beforehand. Encoding happens beside the loop (:mod:`crane_hil.recording.log`):
:func:`encode_rows` turns a batch of rows into the per-tick JSON messages of
:data:`~crane_hil.recording.log.TOPICS`, one per topic present in the row, with a few numpy
operations per batch and one ``orjson.dumps`` per message; :func:`rows_to_table` gives the same rows
as the export's column table, so the run summary needs no log read-back.

Layout: ``t`` (s), ``tick``, one presence flag per per-tick topic (1.0 = the topic has a message
this tick), then every field of every per-tick topic in schema order (vectors at their fixed
length; integers and booleans held as floats, 0.0/1.0). An absent field stays NaN. The layout is
derived from the schemas, so a field added to a per-tick topic in ``TOPICS`` gets its columns here.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import orjson

from crane_hil.recording.topics import (
    COMMAND,
    JOINT_STATE,
    LOOP,
    OBSERVER,
    RESHAPING,
    SENSOR,
    TASK,
    TOPICS,
)

#: rows per preallocated block (about 1.3 MB; 4 s at 1 kHz)
BLOCK_ROWS = 1024


@dataclass(frozen=True)
class Field:
    """One message field in the row: columns ``start:stop``; kind number | integer | boolean;
    ``vector`` False for a scalar."""

    name: str
    kind: str
    start: int
    stop: int
    vector: bool


class RowLayout:
    """Column positions of every per-tick topic's fields (see the module docstring)."""

    def __init__(self, topics: Mapping[str, Mapping]) -> None:
        self.topics = tuple(t for t, s in topics.items() if "tick" in s.get("properties", {}))
        self.T, self.TICK = 0, 1
        self.present = {topic: 2 + i for i, topic in enumerate(self.topics)}
        column = 2 + len(self.topics)
        self.fields: dict[str, tuple[Field, ...]] = {}
        for topic in self.topics:
            fields = []
            for name, prop in topics[topic]["properties"].items():
                if name in ("t", "tick"):
                    continue
                kind, length, vector = prop["type"], 1, False
                if kind == "array":
                    kind, length, vector = prop["items"]["type"], prop["minItems"], True
                    if prop["maxItems"] != length:
                        raise ValueError(f"{topic}.{name}: a row needs a fixed vector length")
                fields.append(Field(name, kind, column, column + length, vector))
                column += length
            self.fields[topic] = tuple(fields)
        self.width = column

    def slice(self, topic: str, name: str) -> slice:
        """Columns of ``topic``'s field ``name``."""
        for item in self.fields[topic]:
            if item.name == name:
                return slice(item.start, item.stop)
        raise KeyError(f"{topic} has no field {name!r}")

    def column(self, topic: str, name: str, index: int | None = None) -> int:
        """The one column of a scalar field, or of element ``index`` of a vector."""
        part = self.slice(topic, name)
        return part.start + (index or 0)


LAYOUT = RowLayout(TOPICS)


class TickRows:
    """Preallocated store of tick rows in blocks of ``block_rows`` (NaN-filled).

    The loop calls :meth:`next_row` once per tick and fills the returned view; :meth:`commit`
    marks every row handed out so far as complete (the encoder reads only committed rows). Rows are
    never moved or freed during a run, so the encoder may read them from another thread while the
    loop writes the next one. A new block is allocated only when one fills (every ``block_rows``
    ticks; ``reserve`` allocates ahead for a run of known length).
    """

    def __init__(self, layout: RowLayout = LAYOUT, block_rows: int = BLOCK_ROWS, reserve: int = 0) -> None:
        self.layout = layout
        self.block_rows = int(block_rows)
        self._blocks: list[np.ndarray] = []
        self.count = 0  # rows handed out
        self._last: np.ndarray | None = None  # the row handed out last
        self.committed = 0  # rows complete (readable by the encoder)
        self.reserve(reserve)

    def reserve(self, rows: int) -> None:
        """Allocate blocks for ``rows`` rows in total."""
        while len(self._blocks) * self.block_rows < rows:
            self._blocks.append(np.full((self.block_rows, self.layout.width), np.nan))

    def next_row(self, t: float, tick: int) -> np.ndarray:
        """The next row (a writable view, NaN except ``t`` and ``tick``)."""
        block, index = divmod(self.count, self.block_rows)
        if block == len(self._blocks):
            self._blocks.append(np.full((self.block_rows, self.layout.width), np.nan))
        row = self._blocks[block][index]
        row[0] = t
        row[1] = tick
        self.count += 1
        self._last = row
        return row

    def row(self, index: int) -> np.ndarray:
        """Row ``index`` of those handed out (a view)."""
        if not 0 <= index < self.count:
            raise IndexError(f"row {index} has not been handed out ({self.count} rows)")
        block, offset = divmod(index, self.block_rows)
        return self._blocks[block][offset]

    def last_row(self) -> np.ndarray | None:
        """The row handed out last (None before the first)."""
        return self._last

    def commit(self) -> None:
        self.committed = self.count

    def batch(self, start: int, stop: int) -> np.ndarray:
        """Rows ``start:stop`` as one array (a view when they share a block, else a copy)."""
        first, last = divmod(start, self.block_rows), divmod(stop - 1, self.block_rows)
        if first[0] == last[0]:
            return self._blocks[first[0]][first[1] : last[1] + 1]
        parts = [self._blocks[first[0]][first[1] :]]
        parts += self._blocks[first[0] + 1 : last[0]]
        parts.append(self._blocks[last[0]][: last[1] + 1])
        return np.concatenate(parts)

    def array(self) -> np.ndarray:
        """Every row handed out, (count, width) (a copy)."""
        if self.count == 0:
            return np.empty((0, self.layout.width))
        return self.batch(0, self.count)


def _slices(topic: str, *names: str) -> tuple[slice, ...]:
    return tuple(LAYOUT.slice(topic, name) for name in names)


_P_JS, _P_CMD, _P_TASK, _P_OBS, _P_RSP, _P_SENSOR, _P_LOOP = (
    LAYOUT.present[topic] for topic in (JOINT_STATE, COMMAND, TASK, OBSERVER, RESHAPING, SENSOR, LOOP)
)
#: the presence flags of the controller's three topics (one slice where they are adjacent)
_ADJACENT = (_P_OBS, _P_RSP) == (_P_TASK + 1, _P_TASK + 2)
_P_OUTPUT = slice(_P_TASK, _P_RSP + 1) if _ADJACENT else [_P_TASK, _P_OBS, _P_RSP]
_JS_Q, _JS_DQ, _JS_CURRENT, _JS_HW = _slices(JOINT_STATE, "q", "dq", "current", "hardware_error")
_CMD_TAU, _CMD_CURRENT, _CMD_SATURATED = _slices(COMMAND, "tau", "current", "saturated")
_TASK_X, _TASK_ROTATION, _TASK_X_CMD, _TASK_X_RSP, _TASK_E = _slices(
    TASK, "x", "rotation", "x_cmd", "x_rsp", "e"
)
_OBS_L_REF, _OBS_L_HAT, _OBS_F_HAT = _slices(OBSERVER, "L_ref", "L_hat", "F_hat")
_RSP_L_ADJ, _RSP_GATE = _slices(RESHAPING, "L_adj", "gate")
_RSP_ACTIVE = LAYOUT.column(RESHAPING, "active")
_SENSOR_F, _SENSOR_M, _SENSOR_L, _SENSOR_SATURATED = _slices(SENSOR, "F", "M", "L", "saturated")
_LOOP_COMPUTE, _LOOP_LATENESS, _LOOP_OVERRUN = (
    LAYOUT.column(LOOP, name) for name in ("compute_s", "lateness_s", "overrun")
)


#: the usual values of the two tuple fields (no error, no axis saturated) as arrays, and the
#: reshaping flag's two values as one-long arrays
_ZEROS_7 = np.zeros(_JS_HW.stop - _JS_HW.start)
_ZEROS_6 = np.zeros(_SENSOR_SATURATED.stop - _SENSOR_SATURATED.start)
_ACTIVE = {False: np.zeros(1), True: np.ones(1)}
_ZEROS_7.flags.writeable = _ZEROS_6.flags.writeable = False
_ACTIVE[False].flags.writeable = _ACTIVE[True].flags.writeable = False

#: a whole tick's fields in the order :func:`put_tick` lists them for one copy: from the joint
#: state's q to the sensor's saturation flags
_WHOLE_TICK_FIELDS = (
    (JOINT_STATE, ("q", "dq", "current", "hardware_error")),
    (COMMAND, ("tau", "current", "saturated")),
    (TASK, ("x", "rotation", "x_cmd", "x_rsp", "e")),
    (OBSERVER, ("L_ref", "L_hat", "F_hat")),
    (RESHAPING, ("L_adj", "active", "gate")),
    (SENSOR, ("F", "M", "L", "saturated")),
)


def _whole_tick_columns() -> tuple[slice, slice] | None:
    """The presence flags and the columns of a whole tick when each is one run in the layout
    (then one assignment and one concatenate fill the row), else None (field by field)."""
    flags = [LAYOUT.present[topic] for topic, _ in _WHOLE_TICK_FIELDS]
    parts = [LAYOUT.slice(topic, name) for topic, names in _WHOLE_TICK_FIELDS for name in names]
    if flags != list(range(flags[0], flags[0] + len(flags))):
        return None
    if any(a.stop != b.start for a, b in zip(parts, parts[1:], strict=False)):
        return None
    return slice(flags[0], flags[-1] + 1), slice(parts[0].start, parts[-1].stop)


_WHOLE_TICK = _whole_tick_columns()


def put_tick(row: np.ndarray, state, tau, amps, saturated, output, sample, l_meas) -> None:
    """Copy one tick into ``row`` (of :data:`LAYOUT`): the real-time path's whole recording work.

    state: an ``ArmState`` or None (the read failed); tau, amps, saturated: the command (7,) or
    None; output: the controller's ``ControlOutput`` or None (a reaction tick has none); sample: a
    ``WrenchSample`` or None; l_meas: the running impulse of the sensor force (3,), N*s. Commands
    without amps/saturated (the tick failed between them) record 0 / False, as before.
    """
    if (
        _WHOLE_TICK is not None
        and state is not None
        and tau is not None
        and amps is not None
        and saturated is not None
        and output is not None
        and sample is not None
    ):
        # the usual tick has every field: one copy of them all (the same values as below)
        flags, columns = _WHOLE_TICK
        row[flags] = 1.0
        errors = state.hardware_error
        np.concatenate(
            (
                state.q,
                state.dq,
                state.current,
                _ZEROS_7 if not any(errors) else errors,
                tau,
                amps,
                saturated,
                output.x,
                output.rotation.ravel(),
                output.x_cmd,
                output.x_rsp,
                output.e,
                output.L_ref,
                output.L_hat,
                output.F_hat,
                output.L_adj,
                _ACTIVE[bool(output.reshaping_active)],
                output.gate,
                sample.force,
                sample.torque,
                l_meas,
                sample.saturated if True in sample.saturated else _ZEROS_6,
            ),
            out=row[columns],
        )
        return
    if state is not None:
        row[_P_JS] = 1.0
        row[_JS_Q] = state.q
        row[_JS_DQ] = state.dq
        row[_JS_CURRENT] = state.current
        errors = state.hardware_error
        row[_JS_HW] = _ZEROS_7 if not any(errors) else errors  # a tuple costs a conversion
    if tau is not None:
        row[_P_CMD] = 1.0
        row[_CMD_TAU] = tau
        row[_CMD_CURRENT] = amps if amps is not None else 0.0
        row[_CMD_SATURATED] = saturated if saturated is not None else 0.0
    if output is not None:
        row[_P_OUTPUT] = 1.0
        row[_TASK_X] = output.x
        row[_TASK_ROTATION] = output.rotation.ravel()
        row[_TASK_X_CMD] = output.x_cmd
        row[_TASK_X_RSP] = output.x_rsp
        row[_TASK_E] = output.e
        row[_OBS_L_REF] = output.L_ref
        row[_OBS_L_HAT] = output.L_hat
        row[_OBS_F_HAT] = output.F_hat
        row[_RSP_L_ADJ] = output.L_adj
        row[_RSP_ACTIVE] = output.reshaping_active
        row[_RSP_GATE] = output.gate
    if sample is not None:
        row[_P_SENSOR] = 1.0
        row[_SENSOR_F] = sample.force
        row[_SENSOR_M] = sample.torque
        row[_SENSOR_L] = l_meas
        row[_SENSOR_SATURATED] = sample.saturated if True in sample.saturated else _ZEROS_6


def put_timing(store: TickRows, timing) -> None:
    """The loop's timing of tick ``timing.tick`` (a ``TickTiming``) into that tick's row, which
    must be the last one handed out (else nothing is written: the tick recorded no row)."""
    row = store.last_row()
    if row is None or row[LAYOUT.TICK] != timing.tick:
        return
    row[_P_LOOP] = 1.0
    row[_LOOP_COMPUTE] = timing.compute_s
    row[_LOOP_LATENESS] = timing.lateness_s
    row[_LOOP_OVERRUN] = timing.overrun


def _field_values(batch: np.ndarray, item: Field) -> list:
    part = batch[:, item.start : item.stop] if item.vector else batch[:, item.start]
    if item.kind == "boolean":
        return (part != 0.0).tolist()
    if item.kind == "integer":
        return np.nan_to_num(part).astype(np.int64).tolist()
    return part.tolist()


def encode_rows(batch: np.ndarray, layout: RowLayout = LAYOUT) -> Iterator[tuple[str, float, bytes]]:
    """(topic, t, JSON bytes) for every message of every row in ``batch``, row by row.

    Numbers at full precision (shortest round-trip form); NaN and infinities become ``null``.
    """
    if len(batch) == 0:
        return
    times = batch[:, layout.T].tolist()
    ticks = batch[:, layout.TICK].astype(np.int64).tolist()
    per_topic = []
    for topic in layout.topics:
        present = (batch[:, layout.present[topic]] == 1.0).tolist()
        if not any(present):
            continue
        values = [(item.name, _field_values(batch, item)) for item in layout.fields[topic]]
        per_topic.append((topic, present, values))
    dumps = orjson.dumps
    for i, t in enumerate(times):
        tick = ticks[i]
        for topic, present, values in per_topic:
            if present[i]:
                message = {"t": t, "tick": tick}
                for name, column in values:
                    message[name] = column[i]
                yield topic, t, dumps(message)


def rows_to_table(
    rows: np.ndarray, names: Mapping[str, tuple[str, str, int | None]], layout: RowLayout = LAYOUT
) -> dict[str, np.ndarray]:
    """Column name -> values for ``names`` (name -> (topic, field, index); topic "" for t/tick).

    Booleans and integers are 0.0/1.0 and whole floats; a topic absent in a row gives NaN there.
    """
    table: dict[str, np.ndarray] = {}
    for name, (topic, field_name, index) in names.items():
        if not topic:
            table[name] = rows[:, layout.T if field_name == "t" else layout.TICK].copy()
            continue
        values = rows[:, layout.column(topic, field_name, index)].copy()
        values[rows[:, layout.present[topic]] != 1.0] = np.nan
        table[name] = values
    return table
