"""A recording as a table: one row per tick, one column per scalar, SI units.

:data:`COLUMNS` maps each column to the topic, field and index it comes from; :func:`log_to_table`
joins the per-tick topics on ``tick`` (a message without ``tick`` is placed by its ``t``) and
:func:`write_csv` writes the table. A topic the log does not have gives NaN (an empty CSV cell).
Booleans become 0.0/1.0.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crane_hil.errors import CraneHilError
from crane_hil.recording import log as rec


class ExportError(CraneHilError):
    """The table cannot be written or read (exit code 1)."""


@dataclass(frozen=True)
class Column:
    """CSV column ``name`` = ``topic`` message field ``field`` (element ``index`` of a list)."""

    name: str
    topic: str
    field: str
    index: int | None = None


def _axes(prefix: str, topic: str, field: str, names: str = "xyz", start: int = 0) -> list[Column]:
    return [Column(f"{prefix}_{axis}", topic, field, start + i) for i, axis in enumerate(names)]


def _wrench(prefix: str, topic: str, field: str) -> list[Column]:
    return _axes(prefix, topic, field, "xyz") + [
        Column(f"{prefix}_r{axis}", topic, field, 3 + i) for i, axis in enumerate("xyz")
    ]


def _joints(prefix: str, topic: str, field: str) -> list[Column]:
    return [Column(f"{prefix}{j + 1}", topic, field, j) for j in range(7)]


#: the columns every export starts with, in this order (the article's Figs. 6-8)
LEADING_COLUMNS: tuple[Column, ...] = (
    Column("t", "", "t"),
    *_axes("x", rec.TASK, "x"),
    Column("x_cmd_z", rec.TASK, "x_cmd", 2),
    Column("x_rsp_z", rec.TASK, "x_rsp", 2),
    *_axes("e", rec.TASK, "e"),
    *_axes("L_hat", rec.OBSERVER, "L_hat"),
    *_axes("F_meas", rec.SENSOR, "F"),
    Column("L_meas_z", rec.SENSOR, "L", 2),
)

#: every column, in CSV order
COLUMNS: tuple[Column, ...] = (
    *LEADING_COLUMNS,
    Column("tick", "", "tick"),
    Column("x_cmd_x", rec.TASK, "x_cmd", 0),
    Column("x_cmd_y", rec.TASK, "x_cmd", 1),
    Column("x_rsp_x", rec.TASK, "x_rsp", 0),
    Column("x_rsp_y", rec.TASK, "x_rsp", 1),
    *[Column(f"e_r{axis}", rec.TASK, "e", 3 + i) for i, axis in enumerate("xyz")],
    *[Column(f"L_hat_r{axis}", rec.OBSERVER, "L_hat", 3 + i) for i, axis in enumerate("xyz")],
    *_wrench("F_hat", rec.OBSERVER, "F_hat"),
    *_wrench("L_ref", rec.OBSERVER, "L_ref"),
    *_wrench("L_adj", rec.RESHAPING, "L_adj"),
    Column("reshaping_active", rec.RESHAPING, "active"),
    *[Column(f"gate_{axis}", rec.RESHAPING, "gate", i) for i, axis in enumerate(
        ("x", "y", "z", "rx", "ry", "rz"))],
    Column("L_meas_x", rec.SENSOR, "L", 0),
    Column("L_meas_y", rec.SENSOR, "L", 1),
    *_axes("M_meas", rec.SENSOR, "M"),
    *[Column(f"R{i // 3 + 1}{i % 3 + 1}", rec.TASK, "rotation", i) for i in range(9)],
    *_joints("q", rec.JOINT_STATE, "q"),
    *_joints("dq", rec.JOINT_STATE, "dq"),
    *_joints("current", rec.JOINT_STATE, "current"),
    *_joints("hardware_error", rec.JOINT_STATE, "hardware_error"),
    *_joints("tau", rec.COMMAND, "tau"),
    *_joints("current_cmd", rec.COMMAND, "current"),
    *_joints("current_saturated", rec.COMMAND, "saturated"),
    Column("compute_s", rec.LOOP, "compute_s"),
    Column("lateness_s", rec.LOOP, "lateness_s"),
    Column("overrun", rec.LOOP, "overrun"),
)

COLUMN_NAMES: tuple[str, ...] = tuple(column.name for column in COLUMNS)

#: topics with one message per tick, joined into rows (the first one present gives ``t``)
PER_TICK_TOPICS = (rec.JOINT_STATE, rec.TASK, rec.COMMAND, rec.OBSERVER, rec.RESHAPING,
                   rec.SENSOR, rec.LOOP)


def _as_float(value: object) -> float:
    if value is None:
        return math.nan
    return float(value)  # bool -> 0.0 / 1.0


def _row_keys(log: rec.Log) -> tuple[np.ndarray, np.ndarray]:
    """Ticks and times of the rows: every tick seen on a per-tick topic, sorted."""
    times: dict[int, float] = {}
    for topic in PER_TICK_TOPICS:
        for message in log.messages(topic):
            tick = message.get("tick")
            if tick is not None:
                times.setdefault(int(tick), float(message["t"]))
    if not times:  # no ticks at all: one row per distinct time
        stamps = sorted({float(m["t"]) for topic in PER_TICK_TOPICS for m in log.messages(topic)})
        return np.full(len(stamps), np.nan), np.array(stamps, dtype=float)
    ticks = np.array(sorted(times), dtype=float)
    return ticks, np.array([times[int(k)] for k in ticks], dtype=float)


def _row_of(message: Mapping, ticks: np.ndarray, times: np.ndarray, by_tick: dict[int, int]) -> int:
    """Row index of a message: by tick, else the row nearest in time."""
    tick = message.get("tick")
    if tick is not None and int(tick) in by_tick:
        return by_tick[int(tick)]
    j = int(np.searchsorted(times, float(message["t"])))
    if j == len(times) or (j > 0 and message["t"] - times[j - 1] <= times[j] - message["t"]):
        j -= 1
    return j


def log_to_table(log: rec.Log) -> dict[str, np.ndarray]:
    """Column name -> float array (one value per row), in :data:`COLUMNS` order."""
    ticks, times = _row_keys(log)
    n = len(times)
    table = {name: np.full(n, np.nan) for name in COLUMN_NAMES}
    table["t"] = times
    table["tick"] = ticks
    if n == 0:
        return table
    by_tick = {int(k): i for i, k in enumerate(ticks) if not math.isnan(k)}
    by_topic: dict[str, list[Column]] = {}
    for column in COLUMNS:
        if column.topic:
            by_topic.setdefault(column.topic, []).append(column)
    for topic, columns in by_topic.items():
        for message in log.messages(topic):
            row = _row_of(message, ticks, times, by_tick)
            for column in columns:
                value = message.get(column.field)
                if column.index is not None:
                    value = value[column.index] if value is not None else None
                table[column.name][row] = _as_float(value)
    return table


def _cell(value: float) -> str:
    if math.isnan(value):
        return ""
    if value.is_integer() and abs(value) < 2**53:
        return str(int(value))
    return repr(value)


def write_csv(table: Mapping[str, np.ndarray], path: str | os.PathLike) -> Path:
    """Write ``table`` (column -> array) as CSV with a header row; NaN becomes an empty cell."""
    path = Path(path)
    names = list(table)
    columns = [np.asarray(table[name], dtype=float).tolist() for name in names]
    try:
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(names)
            writer.writerows([_cell(v) for v in row] for row in zip(*columns, strict=True))
    except OSError as exc:
        raise ExportError(f"cannot write {path}: {exc.strerror}") from exc
    return path


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv` back into column -> float array (empty -> NaN)."""
    path = Path(path)
    try:
        with open(path, newline="") as handle:
            reader = csv.reader(handle)
            names = next(reader)
            rows = [[float(cell) if cell else math.nan for cell in row] for row in reader]
    except (OSError, StopIteration, ValueError) as exc:
        raise ExportError(f"cannot read table {path}: {exc}") from exc
    data = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return {name: data[:, i] for i, name in enumerate(names)}


def export_csv(log_path: str | os.PathLike, csv_path: str | os.PathLike) -> Path:
    """Read a recording and write its table as CSV; returns the CSV path."""
    return write_csv(log_to_table(rec.read_log(log_path)), csv_path)
