"""``results.csv``: one row per cell, appended and flushed as each cell finishes, so Ctrl-C (or a
killed sweep) keeps every finished row. The ``cell`` column (the configuration's key) lets a second
sweep into the same folder skip what is done; a crashed cell is run again (a new row after the old
one). Floats are written with ``repr`` (shortest exact), so two engines that compute the same numbers
write the same text.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from crane_hil.errors import ConfigError, CraneHilError
from crane_hil.sweep.cell import FIGURES
from crane_hil.sweep.grid import Cell


def columns(grid_keys: Iterable[str]) -> list[str]:
    """controller, the grid keys as given, seed, outcome, the figures, wall_s, cell."""
    return ["controller", *grid_keys, "seed", "outcome", *FIGURES, "wall_s", "cell"]


def text_of(value: Any) -> str:
    """How a value is written into the CSV (floats by repr, None empty)."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def row_of(cell: Cell, result: dict[str, Any]) -> dict[str, str]:
    """The CSV row (all text) of a cell and what :func:`~crane_hil.sweep.cell.run_cell` returned."""
    row = {"controller": cell.controller}
    row.update({key: text_of(value) for key, value in cell.values})
    row["seed"] = str(cell.seed)
    row.update({key: text_of(result.get(key)) for key in ("outcome", *FIGURES, "wall_s")})
    row["cell"] = cell.key
    return row


def number(text: str) -> float | None:
    """A figure's text back as a float (None for an empty field)."""
    return float(text) if text else None


class ResultsFile:
    """``DIR/results.csv`` opened for appending; :attr:`rows` are the rows already in it."""

    def __init__(self, folder: Path, grid_keys: list[str]) -> None:
        self.path = Path(folder) / "results.csv"
        self.columns = columns(grid_keys)
        self.rows: list[dict[str, str]] = []
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists() and self.path.stat().st_size > 0:
                self.rows = self._read()
                self._fh = open(self.path, "a", newline="")  # noqa: SIM115 - closed by close()
                self._writer = csv.DictWriter(self._fh, self.columns)
                self._ensure_line_end()
            else:
                self._fh = open(self.path, "w", newline="")  # noqa: SIM115 - closed by close()
                self._writer = csv.DictWriter(self._fh, self.columns)
                self._writer.writeheader()
                self._fh.flush()
        except OSError as exc:
            raise CraneHilError(f"cannot write {self.path}: {exc.strerror}") from exc

    def _read(self) -> list[dict[str, str]]:
        """The complete rows already in the file; CraneHilError naming the file and the line of a
        damaged one (bytes that are not UTF-8, a figure that is not a number)."""
        data = self.path.read_bytes()
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = data.count(b"\n", 0, exc.start) + 1
            raise CraneHilError(
                f"{self.path}: line {line}: not UTF-8 text (byte "
                f"0x{data[exc.start]:02x}): the file is damaged; repair or remove that row, or "
                "give another --out"
            ) from None
        reader = csv.DictReader(io.StringIO(text, newline=""))
        if reader.fieldnames != self.columns:
            raise ConfigError(
                f"{self.path} has the columns {','.join(reader.fieldnames or [])}, this "
                f"sweep writes {','.join(self.columns)}: give another --out"
            )
        rows = []
        for row in reader:
            # a row cut off by a kill lacks its key (16 hex digits, the last column)
            if len(row.get("cell") or "") == 16:
                self._check_figures(row, reader.line_num)
                rows.append(row)
        return rows

    def _check_figures(self, row: dict[str, str], line: int) -> None:
        for key in (*FIGURES, "wall_s"):
            try:
                number(row[key] or "")
            except ValueError:
                raise CraneHilError(
                    f"{self.path}: line {line} (cell {row['cell']}): {key} = {row[key]!r} is not "
                    "a number (a figure is a number or empty): the file is damaged; repair or "
                    "remove that row, or give another --out"
                ) from None

    def _ensure_line_end(self) -> None:
        """A row cut off by a kill has no line end; start the next row on a line of its own."""
        with open(self.path, "rb") as fh:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) not in (b"\n", b"\r"):
                self._fh.write("\r\n")

    @property
    def done(self) -> set[str]:
        """Keys of the cells already in the file with a result; a crashed cell is run again (its
        row stays, and the new row after it is the one that counts: :meth:`latest`)."""
        return {row["cell"] for row in self.latest().values() if not row["outcome"].startswith("crashed")}

    def latest(self) -> dict[str, dict[str, str]]:
        """The last row of each cell key, in file order."""
        return {row["cell"]: row for row in self.rows}

    def append(self, row: dict[str, str]) -> None:
        """Write one row and flush it to the OS."""
        self._writer.writerow(row)
        self._fh.flush()
        self.rows.append(row)

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> ResultsFile:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
