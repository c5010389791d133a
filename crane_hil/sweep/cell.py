"""One cell of a sweep: a simulated run the way ``crane-hil run --sim`` does it, into one row.

The run is built and measured by the same functions as ``run --sim``: :func:`sim_session`, the
:class:`ClampExperiment` with a :class:`Recorder`, and :func:`summarize_recorder` for the figures
(from the recorder's rows in memory). The recording goes to a temporary file, removed at the end. The row's
figures are the summary's, renamed (:data:`FIGURES`); ``retreat_mm`` is in mm, everything else in
SI units. Any exception inside the cell becomes its outcome (``crashed: ...``), so one bad cell
never ends a sweep.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from crane_hil import __version__
from crane_hil.config import load_config
from crane_hil.control.strategies import resolve_strategy
from crane_hil.errors import SafetyFault
from crane_hil.sweep.grid import overrides_of

#: row column -> (summary key, factor); the order of the columns in results.csv
FIGURES: dict[str, tuple[str, float]] = {
    "max_L_meas_z": ("max_abs_L_meas_z", 1.0),
    "max_L_hat_z": ("max_abs_L_hat_z", 1.0),
    "peak_F_z": ("peak_abs_F_meas_z", 1.0),
    "final_F_z": ("final_abs_F_meas_z", 1.0),
    "p_injury": ("injury_probability", 1.0),
    "release_t": ("release_t", 1.0),
    "retreat_mm": ("retreat_z", 1e3),
}


def run_cell(config: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Run one complete configuration (``Config.to_dict()``); return outcome, figures and wall_s."""
    started = time.perf_counter()
    try:
        outcome, summary = _simulate(config)
    except Exception as exc:  # a crashing cell is a result, not the end of the sweep
        outcome, summary = f"crashed: {type(exc).__name__}: {exc}".replace("\n", " "), {}
    row: dict[str, Any] = {"outcome": outcome}
    for column, (key, factor) in FIGURES.items():
        value = summary.get(key)
        row[column] = None if value is None else float(value) * factor
    row["wall_s"] = time.perf_counter() - started
    return row


def _simulate(config: dict[str, dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    from crane_hil.recording.log import Recorder
    from crane_hil.recording.summary import summarize_recorder
    from crane_hil.runtime.experiment import ClampExperiment
    from crane_hil.runtime.session import sim_session

    cfg = load_config(env={}, overrides=overrides_of(config))
    session = sim_session(cfg)
    meta = {
        "crane_hil_version": __version__,
        "backend": "sim",
        "pattern": cfg.control.pattern,
        "controller": resolve_strategy(cfg.control.strategy, cfg.control.pattern).name,
        "period": cfg.loop.period,
        "config": cfg.to_dict(),
    }
    outcome = "completed"
    with tempfile.TemporaryDirectory(prefix="crane-hil-cell-") as folder:
        log_path = Path(folder) / "cell.mcap"
        with Recorder(log_path, meta=meta) as recorder:
            session.recorder = recorder
            try:
                ClampExperiment(session, cfg.experiment.duration).run()
            except SafetyFault as fault:
                outcome = f"safety-stop: {fault}"
        summary = summarize_recorder(recorder)
    return outcome, summary
