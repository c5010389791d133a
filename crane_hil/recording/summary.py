"""The run summary: the handful of figures the article reports (Section IV), from a log or a table.

:func:`summarize` takes a :class:`~crane_hil.recording.log.Log` (or the column table of
:func:`~crane_hil.recording.export.log_to_table` / :func:`~crane_hil.recording.export.read_csv`
plus the run's meta) and
returns a flat dict in SI units (None where the log lacks the data); :func:`format_summary` prints
it as a table in display units; :func:`write_summary_json` writes it.

Definitions:

- *ticks* and *duration*: the control ticks the loop ran (rows with ``/loop`` timing) and the time of
  the last one. Ticks of a hold or release reaction after a safety stop are recorded too, but are
  not control ticks and do not count.
- *ended*: ``completed``, ``safety stop`` (a fault event), ``interrupted`` (Ctrl-C, SIGTERM) or
  ``log cut`` (no stop event: the writer was killed), with ``ended_at_t``.
- *hold*: from the end of the descent (the first time after which ``x_cmd_z`` stays within 1 um of
  its final value) to the last control tick. The steady-state errors are the means of ``e_x, e_y,
  e_z`` over the last ``STEADY_WINDOW`` s of the hold, and the ``x_rsp_z`` movement is its change
  over that window. They exist only for a completed run whose hold lasted at least
  ``STEADY_WINDOW``; otherwise they are None and ``steady_state_note`` says why. A mean hides an
  oscillation: the band (max − min) of each error and the standard deviation of the lateral sensor
  forces ``F_meas_x, F_meas_y`` over the same window are reported beside it.
- *final* force: the mean of ``|F_meas_z|`` over the last ``FINAL_WINDOW`` s of the recorded sensor
  force (after a release reaction: the force the hand is left with; rows of a stop that reads no
  sensor do not count).
- injury probability [1]: ``p(L) = 1 / (1 + exp(-(L - beta1) / beta2))`` at the largest magnitude
  of the measured momentum vector ``|L_meas|``, when ``config["injury"]`` has ``beta1``/``beta2``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from crane_hil.control.injury import injury_probability
from crane_hil.errors import CraneHilError
from crane_hil.recording import export
from crane_hil.recording import log as rec
from crane_hil.recording.rows import rows_to_table

STEADY_WINDOW = 2.0  # s
FINAL_WINDOW = 0.1  # s
COMMAND_SETTLED = 1e-6  # m
RELEASE_FORCE = 0.2  # N: below this the hand counts as released
_TIME_EPS = 1e-9  # s: window edges include a sample that rounding puts a hair outside

#: key -> (label, SI unit, display factor, display unit); the order of the printed table
FIELDS: dict[str, tuple[str, str, float, str]] = {
    "pattern": ("pattern", "", 1.0, ""),
    "backend": ("backend", "", 1.0, ""),
    "duration": ("duration", "s", 1.0, "s"),
    "ticks": ("control ticks", "", 1.0, ""),
    "ended": ("ended", "", 1.0, ""),
    "ended_at_t": ("ended at", "s", 1.0, "s"),
    "truncated": ("log truncated (writer killed)", "", 1.0, ""),
    "max_abs_L_hat_z": ("max |L_hat_z|", "N*s", 1.0, "N·s"),
    "max_abs_L_meas_z": ("max |L_meas_z|", "N*s", 1.0, "N·s"),
    "max_L_meas_norm": ("max |L_meas|", "N*s", 1.0, "N·s"),
    "injury_probability": ("injury probability p(max |L_meas|) [1]", "", 1.0, ""),
    "peak_abs_F_meas_z": ("peak |F_meas_z|", "N", 1.0, "N"),
    "final_abs_F_meas_z": ("final |F_meas_z| (last 0.1 s)", "N", 1.0, "N"),
    "reshaping_first_active_t": ("reshaping first active at", "s", 1.0, "s"),
    "release_t": ("released (|F_meas_z| < 0.2 N from) at", "s", 1.0, "s"),
    "retreat_z": ("retreat: final x_rsp_z - x_cmd_z", "m", 1e3, "mm"),
    "hold_start_t": ("hold starts (descent ends) at", "s", 1.0, "s"),
    "steady_state_note": ("steady state", "", 1.0, ""),
    "steady_window_start_t": ("steady-state window from", "s", 1.0, "s"),
    "steady_window_end_t": ("steady-state window to", "s", 1.0, "s"),
    "e_ss_x": ("steady-state e_x", "m", 1e3, "mm"),
    "e_ss_y": ("steady-state e_y", "m", 1e3, "mm"),
    "e_ss_z": ("steady-state e_z", "m", 1e3, "mm"),
    "e_band_x": ("steady-state e_x band (max - min)", "m", 1e3, "mm"),
    "e_band_y": ("steady-state e_y band (max - min)", "m", 1e3, "mm"),
    "e_band_z": ("steady-state e_z band (max - min)", "m", 1e3, "mm"),
    "F_meas_x_std": ("steady-state F_meas_x std", "N", 1.0, "N"),
    "F_meas_y_std": ("steady-state F_meas_y std", "N", 1.0, "N"),
    "max_x_rsp_z": ("max x_rsp_z", "m", 1e3, "mm"),
    "final_x_rsp_z": ("final x_rsp_z", "m", 1e3, "mm"),
    "x_rsp_z_movement_last_2s": ("x_rsp_z movement, last 2 s", "m", 1e3, "mm"),
    "compute_median": ("tick compute, median", "s", 1e3, "ms"),
    "compute_p99": ("tick compute, p99", "s", 1e3, "ms"),
    "overruns": ("overruns", "", 1.0, ""),
    "faults": ("faults", "", 1.0, ""),
}

COMPLETED, SAFETY_STOP, INTERRUPTED, LOG_CUT = "completed", "safety stop", "interrupted", "log cut"


def _finite(values: np.ndarray) -> np.ndarray:
    return values[np.isfinite(values)]


def _max_abs(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.max(np.abs(values))) if values.size else None


def _mean(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.mean(values)) if values.size else None


def _first_time(t: np.ndarray, flags: np.ndarray) -> float | None:
    hits = np.flatnonzero(flags == 1.0)
    return float(t[hits[0]]) if hits.size else None


def _hold_start(t: np.ndarray, x_cmd_z: np.ndarray, target: float | None = None) -> float | None:
    """First time after which x_cmd_z stays within COMMAND_SETTLED of ``target`` (the configured
    end of the descent), or of its final value when no target is known; None if it never does."""
    valid = np.isfinite(x_cmd_z)
    if not valid.any():
        return None
    t, x_cmd_z = t[valid], x_cmd_z[valid]
    settled = np.abs(x_cmd_z - (x_cmd_z[-1] if target is None else target)) <= COMMAND_SETTLED
    if not settled[-1]:  # a run stopped before the descent ended
        return None
    away = np.flatnonzero(~settled)
    return float(t[away[-1] + 1]) if away.size else float(t[0])


def _release_time(t: np.ndarray, force_z: np.ndarray) -> float | None:
    """First time after the force peak from which |F| stays below RELEASE_FORCE (see module)."""
    valid = np.isfinite(force_z)
    t, force = t[valid], np.abs(force_z[valid])
    if not force.size or force.max() < RELEASE_FORCE:
        return None
    peak = int(np.argmax(force))
    above = np.flatnonzero(force[peak:] >= RELEASE_FORCE)
    last = peak + int(above[-1])
    return float(t[last + 1]) if last + 1 < t.size else None


def run_ending(events: list[Mapping[str, Any]]) -> tuple[str, float | None]:
    """How the recorded run ended (one of the ``ended`` values), and when (s; None for a cut
    log), from its events."""
    for event in events:
        if event.get("kind") == "fault":
            detected = (event.get("data") or {}).get("detected_at")
            return SAFETY_STOP, float(detected if detected is not None else event["t"])
    for event in events:
        if event.get("kind") == "stop":
            interrupted = "interrupted" in str(event.get("message", ""))
            return (INTERRUPTED if interrupted else COMPLETED), float(event["t"])
    # no stop event: the run's process never got to log one (killed, SIGKILL among them; its
    # writer process may still have finished the file, so a footer does not make it complete)
    return LOG_CUT, None


#: how a summary note says a run ended, per ending other than completed
_ENDED_AS = {
    SAFETY_STOP: "in a safety stop",
    INTERRUPTED: "by an interruption",
    LOG_CUT: "without a stop event",
}


def _steady_state_note(ended: str | None, ended_at: float | None, hold_start: float | None,
                       t_end: float) -> str | None:
    """Why a run has no steady-state figures (None: it has them)."""
    window = f"the window is the last {STEADY_WINDOW:g} s of a hold that lasts at least that long"
    if ended not in (COMPLETED, None):
        how = _ENDED_AS.get(ended, f"as {ended}")
        # a cut log has no time of its end but its last row's
        when = f" at {ended_at:.3f} s" if ended_at is not None else f" (its log is cut at {t_end:.3f} s)"
        last = ended_at if ended_at is not None else t_end
        if hold_start is None:
            return f"none: the run ended {how}{when}, before the descent ended; {window}"
        into = (f"{max(last - hold_start, 0.0):.3f} s into the hold" if last >= hold_start
                else "before the hold began")
        return f"none: the run ended {how}{when}, {into}; {window}"
    if hold_start is None:
        return "none: the command never settled at the end of its descent"
    if t_end - hold_start < STEADY_WINDOW - _TIME_EPS:
        return f"none: the hold lasted {t_end - hold_start:.3f} s; {window}"
    return None


def summarize(
    source: rec.Log | Mapping[str, np.ndarray], meta: Mapping[str, Any] | None = None,
    faults: list[str] | None = None, truncated: bool | None = None,
    ended: tuple[str, float | None] | None = None,
) -> dict[str, Any]:
    """Summary of one run (SI units; None where the data is missing), see the module docstring.

    ``source`` is a Log, or a column table (then ``meta`` gives the pattern, backend and config,
    and ``ended`` how the run ended: (one of the ``ended`` values, time s or None); without it a
    table's run counts as completed).
    """
    if isinstance(source, rec.Log):
        log = source
        table = export.log_to_table(log)
        meta = log.meta
        truncated = log.truncated
        ended = run_ending(log.messages(rec.EVENTS))
        # the supervisor's fault names; the fault events' messages for a log without /fault_log
        faults = [str(m.get("fault", "")) for m in log.messages(rec.FAULT_LOG)] or [
            str(m.get("message", "")) for m in log.messages(rec.EVENTS) if m.get("kind") == "fault"
        ]
    else:
        table = {name: np.asarray(values, dtype=float) for name, values in source.items()}
    meta = dict(meta or {})

    rows = len(table.get("t", ()))

    def column(name: str) -> np.ndarray:
        return np.asarray(table.get(name, np.full(rows, np.nan)), dtype=float)

    t = column("t")
    timed = np.isfinite(column("compute_s"))  # rows of control ticks (a reaction has no timing)
    control = timed if timed.any() else np.ones(rows, dtype=bool)
    summary: dict[str, Any] = {key: None for key in FIELDS}
    summary["pattern"] = meta.get("pattern")
    summary["backend"] = meta.get("backend")
    summary["ticks"] = int(np.count_nonzero(control))
    summary["ended"], summary["ended_at_t"] = ended if ended is not None else (None, None)
    summary["truncated"] = truncated
    summary["faults"] = sorted({f for f in faults if f}) if faults is not None else None
    if rows == 0:
        summary["steady_state_note"] = "none: the log has no ticks"
        return summary
    t_end = float(t[control][-1])
    summary["duration"] = t_end - float(t[0])

    summary["max_abs_L_hat_z"] = _max_abs(column("L_hat_z"))
    summary["max_abs_L_meas_z"] = _max_abs(column("L_meas_z"))
    norm = np.sqrt(column("L_meas_x") ** 2 + column("L_meas_y") ** 2 + column("L_meas_z") ** 2)
    summary["max_L_meas_norm"] = _max_abs(norm)
    injury = (meta.get("config") or {}).get("injury") or {}
    if summary["max_L_meas_norm"] is not None and "beta1" in injury and "beta2" in injury:
        summary["injury_probability"] = float(injury_probability(
            summary["max_L_meas_norm"], float(injury["beta1"]), float(injury["beta2"])
        ))

    force_z = column("F_meas_z")
    sensed = np.isfinite(force_z)
    summary["peak_abs_F_meas_z"] = _max_abs(force_z)
    if sensed.any():
        t_last = float(t[sensed][-1])
        summary["final_abs_F_meas_z"] = _mean(np.abs(force_z[t >= t_last - FINAL_WINDOW - _TIME_EPS]))
    summary["reshaping_first_active_t"] = _first_time(t, column("reshaping_active"))
    summary["release_t"] = _release_time(t, force_z)

    x_cmd_z = np.where(control, column("x_cmd_z"), np.nan)
    target = ((meta.get("config") or {}).get("experiment") or {}).get("target_z")
    hold_start = _hold_start(t, x_cmd_z, None if target is None else float(target))
    if not np.isfinite(x_cmd_z).any():
        hold_start = None
    summary["hold_start_t"] = hold_start
    note = (_steady_state_note(summary["ended"], summary["ended_at_t"], hold_start, t_end)
            if np.isfinite(x_cmd_z).any() else "none: no commanded position in this log")
    summary["steady_state_note"] = note
    x_rsp_z = column("x_rsp_z")
    if note is None:
        window = control & (t >= t_end - STEADY_WINDOW - _TIME_EPS) & (t <= t_end)
        summary["steady_window_start_t"] = float(t[window][0])
        summary["steady_window_end_t"] = t_end
        for axis in "xyz":
            error = _finite(column(f"e_{axis}")[window])
            summary[f"e_ss_{axis}"] = _mean(error)
            summary[f"e_band_{axis}"] = float(np.ptp(error)) if error.size else None
        for axis in "xy":
            force = _finite(column(f"F_meas_{axis}")[window])
            summary[f"F_meas_{axis}_std"] = float(np.std(force)) if force.size else None
        recent = _finite(x_rsp_z[window])
        if recent.size:
            summary["x_rsp_z_movement_last_2s"] = float(recent[-1] - recent[0])

    if np.isfinite(x_rsp_z).any():
        summary["max_x_rsp_z"] = float(np.nanmax(x_rsp_z))
        summary["final_x_rsp_z"] = float(_finite(x_rsp_z)[-1])
        x_cmd_final = _finite(column("x_cmd_z"))
        if x_cmd_final.size:
            summary["retreat_z"] = float(_finite(x_rsp_z)[-1] - x_cmd_final[-1])

    compute = _finite(column("compute_s"))
    if compute.size:
        summary["compute_median"] = float(np.median(compute))
        summary["compute_p99"] = float(np.percentile(compute, 99))
    overrun = _finite(column("overrun"))
    if overrun.size:
        summary["overruns"] = int(np.sum(overrun == 1.0))
    return summary


def _display(key: str, value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, Mapping):  # a nested block a caller added (e.g. the loop's statistics)
        return ", ".join(f"{name}={_display('', item)}" for name, item in value.items()) or "-"
    _, _, factor, unit = FIELDS.get(key, (key, "", 1.0, ""))
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list):
        return ", ".join(value) if value else "none"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if key not in FIELDS:
            return f"{value:.6g}"
        if key == "injury_probability":
            return f"{value:.3g} ({value * 100:.3g} %)"
        return f"{value * factor:.3f} {unit}".rstrip()
    return str(value)


def format_summary(summary: Mapping[str, Any]) -> str:
    """The summary as a two-column text table (display units: mm, ms, N, N·s, s)."""
    keys = [key for key in FIELDS if key in summary] + [key for key in summary if key not in FIELDS]
    if summary.get("steady_state_note") is None:  # the window's own lines say it all
        keys = [key for key in keys if key != "steady_state_note"]
    labels = {key: FIELDS[key][0] if key in FIELDS else key for key in keys}
    width = max(len(label) for label in labels.values())
    return "\n".join(f"{labels[key]:<{width}}  {_display(key, summary[key])}" for key in keys)


def summary_json(summary: Mapping[str, Any]) -> str:
    """JSON text of the summary, SI units, with a ``units`` map (key -> unit)."""
    units = {key: FIELDS[key][1] for key in summary if key in FIELDS and FIELDS[key][1]}
    return json.dumps({**summary, "units": units}, indent=2) + "\n"


def summarize_recorder(recorder: rec.Recorder) -> dict[str, Any]:
    """:func:`summarize` of the rows a recorder holds in memory (no read-back of its file)."""
    names = {column.name: (column.topic, column.field, column.index) for column in export.COLUMNS}
    table = rows_to_table(recorder.rows.array(), names)
    return summarize(table, meta=recorder.meta, faults=recorder.faults or recorder.fault_events,
                     truncated=False, ended=run_ending(recorder.events))


def summarize_log(path: str | os.PathLike) -> dict[str, Any]:
    """:func:`summarize` of the recording at ``path`` (raises LogReadError if unreadable)."""
    return summarize(rec.read_log(path))


def write_summary_json(summary: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write :func:`summary_json` to ``path`` (parent folders are created)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(summary_json(summary))
    except OSError as exc:
        raise CraneHilError(f"cannot write summary {path}: {exc.strerror}") from exc
    return path
