"""Heat maps (``map_<metric>.png``) and ``summary.md`` from a sweep's rows.

A map has one panel per controller on one shared colour scale; the first grid key runs along x,
the second (if any) along y. Further grid keys and seeds are averaged, and the title says so.
Each cell shows its value; a cell past the metric's limit is outlined in red and the limit is a
line on the colour bar. Cells that ended in a safety stop are marked "stop", crashed ones "crash".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crane_hil.recording.summary import RELEASE_FORCE
from crane_hil.sweep.results import number

#: ISO/TS 15066 quasi-static force limit for the hand, N (facts: safety anchors, Table A.2)
ISO_HAND_FORCE = 140.0
#: the article's onset probability: p = 10 % at its injury-onset momentum [1]
ONSET_PROBABILITY = 0.10


@dataclass(frozen=True)
class Metric:
    """A row column drawn as a map: its label with unit, and the limit (None: no limit)."""

    label: str
    limit: float | None
    limit_label: str = ""


def metrics(l_index_z: float, max_retreat_mm: float) -> dict[str, Metric]:
    """The mapped columns with the limits of this sweep's configuration."""
    return {
        "max_L_meas_z": Metric("max |L_meas_z| (N·s)", l_index_z, f"L_index {l_index_z:g} N·s"),
        "max_L_hat_z": Metric("max |L̂_z| (N·s)", l_index_z, f"L_index {l_index_z:g} N·s"),
        "peak_F_z": Metric("peak |F_z| (N)", ISO_HAND_FORCE, f"ISO/TS 15066 hand {ISO_HAND_FORCE:g} N"),
        "final_F_z": Metric("final |F_z| (N)", RELEASE_FORCE, f"released below {RELEASE_FORCE:g} N"),
        "p_injury": Metric("p_injury", ONSET_PROBABILITY, "onset p = 10 %"),
        "release_t": Metric("release at (s)", None),
        "retreat_mm": Metric(
            "retreat: final x_rsp_z − x_cmd_z (mm)", max_retreat_mm, f"supervisor bound {max_retreat_mm:g} mm"
        ),
    }


def _label(value: str) -> str:
    try:
        return f"{float(value):g}"
    except ValueError:
        return value


def _mark(outcomes: list[str]) -> str:
    if any(o.startswith("crashed") for o in outcomes):
        return "crash"
    if any(o.startswith("safety-stop") for o in outcomes):
        return "stop"
    return ""


class Table:
    """The rows arranged as controller x (x value, y value) -> mean figure and outcome marks."""

    def __init__(
        self,
        rows: Sequence[dict[str, str]],
        grid_keys: list[str],
        controllers: list[str],
        grid_values: list[list[str]],
    ) -> None:
        self.rows = rows
        self.controllers = controllers
        self.x_key = grid_keys[0]
        self.y_key = grid_keys[1] if len(grid_keys) > 1 else None
        self.x_values = grid_values[0]
        self.y_values = grid_values[1] if len(grid_keys) > 1 else [""]
        self.averaged = grid_keys[2:]

    def _cell_rows(self, controller: str, x: str, y: str) -> list[dict[str, str]]:
        return [
            r
            for r in self.rows
            if r["controller"] == controller
            and r[self.x_key] == x
            and (self.y_key is None or r[self.y_key] == y)
        ]

    def value(self, controller: str, metric: str, x: str, y: str) -> float:
        values = [number(r[metric]) for r in self._cell_rows(controller, x, y)]
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else math.nan

    def mark(self, controller: str, x: str, y: str) -> str:
        return _mark([r["outcome"] for r in self._cell_rows(controller, x, y)])

    def grid(self, controller: str, metric: str) -> np.ndarray:
        return np.array(
            [[self.value(controller, metric, x, y) for x in self.x_values] for y in self.y_values]
        )


def draw_map(table: Table, metric: str, spec: Metric, path: Path, seeds: int) -> Path:
    """One PNG: a panel per controller, a shared colour scale, the limit marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grids = {c: table.grid(c, metric) for c in table.controllers}
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if spec.limit is not None and spec.limit <= 1.5 * vmax:
        vmin, vmax = min(vmin, spec.limit), max(vmax, spec.limit)  # the limit is on the scale
    if metric == "p_injury":
        vmin, vmax = 0.0, 1.0
    if vmax <= vmin:
        vmax = vmin + 1.0
    n = len(table.controllers)
    columns = min(n, 4)
    rows = math.ceil(n / columns)
    width = 0.9 * len(table.x_values) + 1.2
    height = 0.55 * len(table.y_values) + 1.0
    fig, axes = plt.subplots(
        rows,
        columns,
        figsize=(columns * width + 1.4, rows * height + 0.9),
        squeeze=False,
        constrained_layout=True,
    )
    image = None
    for index, controller in enumerate(table.controllers):
        ax = axes[index // columns][index % columns]
        grid = grids[controller]
        image = ax.imshow(
            np.ma.masked_invalid(grid), cmap="viridis", vmin=vmin, vmax=vmax, origin="lower", aspect="auto"
        )
        ax.set_title(controller, fontsize=10)
        ax.set_xticks(range(len(table.x_values)), [_label(v) for v in table.x_values], fontsize=8)
        ax.set_yticks(range(len(table.y_values)), [_label(v) for v in table.y_values], fontsize=8)
        if index // columns == rows - 1:
            ax.set_xlabel(table.x_key, fontsize=8)
        if index % columns == 0 and table.y_key:
            ax.set_ylabel(table.y_key, fontsize=8)
        for iy, y in enumerate(table.y_values):
            for ix, x in enumerate(table.x_values):
                value = grid[iy, ix]
                text = "-" if not math.isfinite(value) else f"{value:.3g}"
                mark = table.mark(controller, x, y)
                if mark:
                    text += f"\n{mark}"
                light = math.isfinite(value) and (value - vmin) / (vmax - vmin) > 0.6
                ax.text(
                    ix, iy, text, ha="center", va="center", fontsize=7, color="black" if light else "white"
                )
                if spec.limit is not None and math.isfinite(value) and value > spec.limit:
                    ax.add_patch(
                        plt.Rectangle((ix - 0.5, iy - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=2)
                    )
    for index in range(n, rows * columns):
        axes[index // columns][index % columns].axis("off")
    bar = fig.colorbar(image, ax=axes, shrink=0.9)
    bar.set_label(spec.label)
    if spec.limit is not None and vmin <= spec.limit <= vmax:
        bar.ax.axhline(spec.limit, color="red", linewidth=2)
    notes = []
    if spec.limit is not None:
        notes.append(f"red: past {spec.limit_label}")
    if seeds > 1 or table.averaged:
        notes.append("mean over " + ", ".join([*(["seeds"] if seeds > 1 else []), *table.averaged]))
    fig.suptitle(f"{spec.label}" + (f" ({'; '.join(notes)})" if notes else ""), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.3g}"


def summary_markdown(table: Table, specs: dict[str, Metric], header: str) -> str:
    """The controllers side by side: one table per figure, one row per grid point."""
    lines = [header, ""]
    keys = [table.x_key] + ([table.y_key] if table.y_key else [])
    points = [(x, y) for y in table.y_values for x in table.x_values]
    for metric, spec in {
        "outcome": Metric("outcome (stop: safety stop, crash: crashed)", None),
        **specs,
    }.items():
        title = f"### {spec.label}" + (f" (limit: {spec.limit_label})" if spec.limit is not None else "")
        lines += [
            title,
            "",
            "| " + " | ".join(keys + table.controllers) + " |",
            "|" + "---|" * (len(keys) + len(table.controllers)),
        ]
        for x, y in points:
            cells = [_label(x)] + ([_label(y)] if table.y_key else [])
            for controller in table.controllers:
                if metric == "outcome":
                    cells.append(table.mark(controller, x, y) or "completed")
                else:
                    value = table.value(controller, metric, x, y)
                    past = spec.limit is not None and math.isfinite(value) and value > spec.limit
                    cells.append(f"**{_fmt(value)}**" if past else _fmt(value))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines.append(
        "Bold: past the limit. Figures are means over seeds"
        + (f" and {', '.join(table.averaged)}" if table.averaged else "")
        + "."
    )
    return "\n".join(lines) + "\n"
