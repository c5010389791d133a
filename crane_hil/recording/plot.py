"""Figures like the article's Figs. 6, 7 and 8, drawn from a recording's table (matplotlib, Agg).

Times in s, positions in mm, orientation errors in mrad, forces in N, momenta in N·s. Each function
takes the column table of :func:`crane_hil.recording.export.log_to_table` and writes one PNG.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - the backend must be chosen first
import numpy as np  # noqa: E402

from crane_hil.errors import CraneHilError  # noqa: E402
from crane_hil.recording import export, summary  # noqa: E402
from crane_hil.recording import log as rec  # noqa: E402

#: top surface of the dummy, base frame z (docs/method.md: contact point at z = 70 mm)
DUMMY_SURFACE_Z = 0.070  # m
#: momentum injury-onset threshold per axis when the config does not give one (Table 2)
DEFAULT_L_INDEX = 10.0  # N*s

FIG6 = "fig6_tracking_error.png"
FIG7 = "fig7_momentum.png"
FIG8 = "fig8_z_position_force.png"

_AXIS_COLOURS = {"x": "tab:red", "y": "tab:green", "z": "tab:blue"}


class PlotError(CraneHilError):
    """A figure cannot be written (exit code 1)."""


def l_index_from_config(config: Mapping) -> tuple[float, bool]:
    """L_index along z (N·s) from ``config["control"]["l_index"]`` (a number or a list of 6),
    and whether it came from the config (False: :data:`DEFAULT_L_INDEX`)."""
    value = (config.get("control") or {}).get("l_index")
    if value is None:
        return DEFAULT_L_INDEX, False
    if isinstance(value, Sequence) and not isinstance(value, str):
        return float(value[2]), True
    return float(value), True


def _has(table: Mapping[str, np.ndarray], *names: str) -> bool:
    return any(np.isfinite(table[name]).any() for name in names if name in table)


def _missing(ax: plt.Axes, what: str) -> None:
    ax.text(0.5, 0.5, f"{what} not recorded in this log", transform=ax.transAxes,
            ha="center", va="center", color="0.4")


def _shade_reshaping(ax: plt.Axes, table: Mapping[str, np.ndarray]) -> None:
    """Shade the spans where the motion reshaping [16], [17] acted."""
    active = np.nan_to_num(table["reshaping_active"]) == 1.0
    if not active.any():
        return
    t = table["t"]
    edges = np.flatnonzero(np.diff(np.concatenate(([0], active.astype(int), [0]))))
    for i, (start, stop) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(t[start], t[stop - 1], color="tab:orange", alpha=0.08,
                   label="reshaping active" if i == 0 else None)


def _finish(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise PlotError(f"cannot write {path}: {exc.strerror}") from exc
    finally:
        plt.close(fig)
    return path


def plot_tracking_error(table: Mapping[str, np.ndarray], path: Path, title: str = "") -> Path:
    """Fig. 6: position error e = x_rsp − x (mm) and orientation error (mrad) against time."""
    t = table["t"]
    fig, (upper, lower) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for axis in "xyz":
        upper.plot(t, table[f"e_{axis}"] * 1e3, color=_AXIS_COLOURS[axis], label=f"$e_{axis}$")
        lower.plot(t, table[f"e_r{axis}"] * 1e3, color=_AXIS_COLOURS[axis],
                   label=f"$e_{{\\theta {axis}}}$")
    if not _has(table, "e_x", "e_y", "e_z"):
        _missing(upper, "/task")
    upper.axhline(0.0, color="0.6", linewidth=0.8)
    lower.axhline(0.0, color="0.6", linewidth=0.8)
    upper.set_ylabel("position error (mm)")
    lower.set_ylabel("orientation error (mrad)\nrotation vector, base frame")
    lower.set_xlabel("time (s)")
    upper.set_title(f"Tracking error $e = x_{{rsp}} - x${title}")
    for ax in (upper, lower):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=9)
    return _finish(fig, path)


def plot_momentum(table: Mapping[str, np.ndarray], path: Path, l_index: float,
                  l_index_note: str = "", title: str = "") -> Path:
    """Fig. 7: estimated external momentum L̂ [15] against the measured ∫F dt, per axis (N·s)."""
    t = table["t"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax, axis in zip(axes, "xyz", strict=True):
        ax.plot(t, table[f"L_hat_{axis}"], color="tab:blue", label=f"estimated $\\hat L_{axis}$")
        ax.plot(t, table[f"L_meas_{axis}"], color="tab:orange", linestyle="--",
                label=f"measured $L_{axis} = \\int F_{axis}\\,dt$")
        if axis == "z":
            _shade_reshaping(ax, table)
            for sign in (1.0, -1.0):
                ax.axhline(sign * l_index, color="tab:red", linestyle=":", linewidth=1.2,
                           label=f"$\\pm L_{{index}}$ = {l_index:g} N·s{l_index_note}"
                           if sign > 0 else None)
        if not _has(table, f"L_hat_{axis}", f"L_meas_{axis}"):
            _missing(ax, "/observer and /sensor")
        ax.set_ylabel(f"momentum {axis} (N·s)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=9)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"External momentum: estimate vs. measurement{title}")
    return _finish(fig, path)


def plot_z_position_force(table: Mapping[str, np.ndarray], path: Path,
                          surface_z: float = DUMMY_SURFACE_Z, title: str = "") -> Path:
    """Fig. 8: z of the command, the reshaped command and the TCP (mm); contact force F_z (N), with
    the lateral F_x and F_y beside it (the article plots F_z only; a lateral swing shows here)."""
    t = table["t"]
    fig, (upper, lower) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True,
                                       gridspec_kw={"height_ratios": [3, 2]})
    upper.plot(t, table["x_cmd_z"] * 1e3, color="0.3", linestyle="--", label="command $x_{cmd,z}$")
    upper.plot(t, table["x_rsp_z"] * 1e3, color="tab:orange", label="reshaped $x_{rsp,z}$")
    upper.plot(t, table["x_z"] * 1e3, color="tab:blue", label="TCP $x_z$")
    upper.axhline(surface_z * 1e3, color="tab:brown", linestyle=":", linewidth=1.5,
                  label=f"dummy surface ({surface_z * 1e3:g} mm)")
    _shade_reshaping(upper, table)
    if not _has(table, "x_cmd_z", "x_rsp_z", "x_z"):
        _missing(upper, "/task")
    upper.set_ylabel("z position (mm)")
    upper.set_title(f"z position and contact force{title}")
    lower.plot(t, table["F_meas_z"], color="tab:purple", label="measured $F_z$")
    for axis in "xy":
        name = f"F_meas_{axis}"
        if name in table:
            lower.plot(t, table[name], color=_AXIS_COLOURS[axis], linewidth=1.0,
                       label=f"measured $F_{axis}$")
    lower.axhline(0.0, color="0.6", linewidth=0.8)
    if not _has(table, "F_meas_z"):
        _missing(lower, "/sensor")
    lower.set_ylabel("contact force (N)\n($F_z$: pressing down < 0)")
    lower.set_xlabel("time (s)")
    for ax in (upper, lower):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=9)
    return _finish(fig, path)


def default_out_dir(log_path: str | os.PathLike) -> Path:
    """The folder next to the log, named after it: ``runs/a.mcap`` -> ``runs/a``."""
    log_path = Path(log_path)
    return log_path.with_name(log_path.stem if log_path.suffix else log_path.name + "_plots")


def run_title(log: rec.Log) -> str:
    """What a figure's title adds about the run: " (pattern III, sim)", and how the run ended
    when it did not complete (a safety stop, an interruption, a log cut or a truncated file)."""
    pattern = log.meta.get("pattern")
    backend = log.meta.get("backend")
    parts = [f"pattern {pattern}" if pattern else "", backend or ""]
    # a run killed with SIGKILL can leave a whole file (its writer process finishes it)
    ended, ended_at = summary.run_ending(log.messages(rec.EVENTS))
    if log.truncated:
        parts.append("truncated log")
    elif ended != summary.COMPLETED:
        parts.append(ended + (f" at {ended_at:.3f} s" if ended_at is not None else ""))
    label = ", ".join(part for part in parts if part)
    return f" ({label})" if label else ""


def plot_log(log: rec.Log, out_dir: str | os.PathLike) -> list[Path]:
    """Draw Figs. 6, 7 and 8 of ``log`` into ``out_dir`` (created); returns the PNG paths."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotError(f"cannot create {out_dir}: {exc.strerror}") from exc
    table = export.log_to_table(log)
    title = run_title(log)
    l_index, from_config = l_index_from_config(log.config)
    return [
        plot_tracking_error(table, out_dir / FIG6, title=title),
        plot_momentum(table, out_dir / FIG7, l_index,
                      l_index_note="" if from_config else " (default)", title=title),
        plot_z_position_force(table, out_dir / FIG8, title=title),
    ]


# --- several runs in one figure (the article compares patterns I and II in Fig. 6, II and III in
# Fig. 7) ----------------------------------------------------------------------------------------

_RUN_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                "tab:pink", "tab:olive", "tab:cyan", "0.3")


def run_label(log: rec.Log) -> str:
    """How a run is named in an overlay: its controller when the config names one
    (``control.strategy``, e.g. ``residual-stop``), else its pattern (``pattern II``); the file
    name when neither is recorded."""
    control = log.config.get("control") or {}
    strategy = control.get("strategy")
    if strategy and strategy != "auto":
        return str(strategy)
    pattern = log.meta.get("pattern") or control.get("pattern")
    return f"pattern {pattern}" if pattern else log.path.stem


def _unique_labels(logs: Sequence[rec.Log]) -> list[str]:
    labels = [run_label(log) for log in logs]
    return [f"{label} ({log.path.stem})" if labels.count(label) > 1 else label
            for label, log in zip(labels, logs, strict=True)]


def default_overlay_dir(log_paths: Sequence[str | os.PathLike]) -> Path:
    """Next to the first log, named after all of them: ``runs/p1.mcap runs/p2.mcap`` ->
    ``runs/p1+p2``."""
    first = Path(log_paths[0])
    return first.with_name("+".join(Path(p).stem for p in log_paths))


def _overlay_tracking_error(tables, labels, path: Path) -> Path:
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for row, axis in enumerate("xyz"):
        for colour, table, label in zip(_RUN_COLOURS, tables, labels, strict=False):
            axes[row, 0].plot(table["t"], table[f"e_{axis}"] * 1e3, color=colour, label=label)
            axes[row, 1].plot(table["t"], table[f"e_r{axis}"] * 1e3, color=colour, label=label)
        axes[row, 0].set_ylabel(f"$e_{axis}$ (mm)")
        axes[row, 1].set_ylabel(f"$e_{{\\theta {axis}}}$ (mrad)")
    axes[0, 0].set_title("Position error $e = x_{rsp} - x$")
    axes[0, 1].set_title("Orientation error (rotation vector, base frame)")
    for ax in axes.flat:
        ax.axhline(0.0, color="0.6", linewidth=0.8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    return _finish(fig, path)


def _overlay_momentum(tables, labels, l_index: float, path: Path) -> Path:
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax, axis in zip(axes, "xyz", strict=True):
        for colour, table, label in zip(_RUN_COLOURS, tables, labels, strict=False):
            ax.plot(table["t"], table[f"L_hat_{axis}"], color=colour,
                    label=f"{label}: estimated $\\hat L_{axis}$")
            ax.plot(table["t"], table[f"L_meas_{axis}"], color=colour, linestyle="--",
                    label=f"{label}: measured $\\int F_{axis}\\,dt$")
        if axis == "z":
            for sign in (1.0, -1.0):
                ax.axhline(sign * l_index, color="tab:red", linestyle=":", linewidth=1.2,
                           label=f"$\\pm L_{{index}}$ = {l_index:g} N·s" if sign > 0 else None)
        ax.set_ylabel(f"momentum {axis} (N·s)")
        ax.grid(True, alpha=0.3)
    axes[-1].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title("External momentum: estimate (solid) vs. measurement (dashed)")
    return _finish(fig, path)


def _overlay_z_position_force(tables, labels, path: Path) -> Path:
    fig, (upper, lower) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True,
                                       gridspec_kw={"height_ratios": [3, 2]})
    upper.plot(tables[0]["t"], tables[0]["x_cmd_z"] * 1e3, color="0.3", linestyle=":",
               label=f"command $x_{{cmd,z}}$ ({labels[0]})")
    for colour, table, label in zip(_RUN_COLOURS, tables, labels, strict=False):
        upper.plot(table["t"], table["x_rsp_z"] * 1e3, color=colour, linestyle="--",
                   label=f"{label}: reshaped $x_{{rsp,z}}$")
        upper.plot(table["t"], table["x_z"] * 1e3, color=colour, label=f"{label}: TCP $x_z$")
        lower.plot(table["t"], table["F_meas_z"], color=colour, label=label)
    upper.axhline(DUMMY_SURFACE_Z * 1e3, color="tab:brown", linestyle=":", linewidth=1.5,
                  label=f"dummy surface ({DUMMY_SURFACE_Z * 1e3:g} mm)")
    upper.set_ylabel("z position (mm)")
    upper.set_title("z position and contact force")
    lower.axhline(0.0, color="0.6", linewidth=0.8)
    lower.set_ylabel("contact force $F_z$ (N)\n(pressing down < 0)")
    lower.set_xlabel("time (s)")
    for ax in (upper, lower):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return _finish(fig, path)


def plot_overlay(logs: Sequence[rec.Log], out_dir: str | os.PathLike) -> list[Path]:
    """Figs. 6, 7 and 8 with every run of ``logs`` in the same axes, one colour per run, each
    labelled by :func:`run_label`; returns the PNG paths (in ``out_dir``, created)."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotError(f"cannot create {out_dir}: {exc.strerror}") from exc
    tables = [export.log_to_table(log) for log in logs]
    labels = _unique_labels(logs)
    l_index, _ = l_index_from_config(logs[0].config)
    return [
        _overlay_tracking_error(tables, labels, out_dir / FIG6),
        _overlay_momentum(tables, labels, l_index, out_dir / FIG7),
        _overlay_z_position_force(tables, labels, out_dir / FIG8),
    ]
