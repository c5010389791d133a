"""Summaries that say only what the run showed: steady state only for a run that reached its
window, one tick count, no empty fault. Runs of ``crane-hil run --sim`` as a user starts them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crane_hil.recording import export, summary
from crane_hil.recording import log as rec


def run_sim(tmp_path: Path, name: str, *args: str, env: dict | None = None) -> tuple[int, dict]:
    log = tmp_path / f"{name}.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", "run", "--sim", "--log", str(log), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **(env or {})},
    )
    return done.returncode, json.loads(log.with_suffix(".summary.json").read_text())


def test_a_clean_short_run_has_no_fault_and_says_why_there_is_no_steady_state(tmp_path):
    code, result = run_sim(tmp_path, "short", "--duration", "3")
    assert code == 0
    assert result["faults"] == [] and result["ended"] == "completed"
    assert rec.FAULT_LOG not in rec.read_log(tmp_path / "short.mcap").topics
    assert result["e_ss_z"] is None and result["x_rsp_z_movement_last_2s"] is None
    assert result["steady_state_note"].startswith("none: the hold lasted")
    assert "ticks" not in result["loop"] and result["ticks"] == 1501


def test_a_stopped_run_gives_no_steady_state_and_one_tick_count(tmp_path):
    # the article's literal stop condition lets the command run away: a hold reaction at ~4.6 s
    code, result = run_sim(
        tmp_path, "stopped", "--duration", "6", env={"CRANE_HIL_RESHAPING_STOP": "literal"}
    )
    assert code == 3
    assert result["ended"] == "safety stop" and result["ended_at_t"] < 6.0
    assert all(result[f"e_ss_{axis}"] is None for axis in "xyz")
    assert result["x_rsp_z_movement_last_2s"] is None
    assert result["steady_state_note"].startswith("none: the run ended in a safety stop at")
    log = rec.read_log(tmp_path / "stopped.mcap")
    control_ticks = len(log.messages(rec.LOOP))
    rows = len(export.log_to_table(log)["t"])
    assert result["ticks"] == control_ticks < rows  # the reaction's ticks are recorded, not counted
    assert "ticks" not in result["loop"]
    assert result["faults"] and "" not in result["faults"]
    assert result["duration"] == pytest.approx(log.messages(rec.LOOP)[-1]["t"])


def test_a_table_without_events_counts_as_completed_unless_told():
    n = 2001
    t = np.arange(n) * 0.002
    table = {
        "t": t,
        "x_cmd_z": np.where(t < 1.0, 0.1 - 0.04 * t, 0.06),
        "e_z": np.full(n, -0.003),
        "compute_s": np.full(n, 1e-4),
    }
    assert summary.summarize(table)["e_ss_z"] == pytest.approx(-0.003)
    stopped = summary.summarize(table, ended=(summary.SAFETY_STOP, 3.5))
    assert stopped["e_ss_z"] is None
    assert "safety stop at 3.500 s, 2.500 s into the hold" in stopped["steady_state_note"]
    assert "steady state" in summary.format_summary(stopped)
    assert "steady state" not in summary.format_summary(summary.summarize(table))


def test_a_run_stopped_before_the_descent_ended_has_no_hold():
    n = 800
    t = np.arange(n) * 0.002
    table = {"t": t, "x_cmd_z": np.full(n, 0.1592), "e_z": np.zeros(n), "compute_s": np.full(n, 1e-4)}
    meta = {"config": {"experiment": {"target_z": 0.060}}}
    result = summary.summarize(table, meta=meta, ended=(summary.SAFETY_STOP, 1.598))
    assert result["hold_start_t"] is None and result["e_ss_z"] is None
    assert "safety stop at 1.598 s, before the descent ended" in result["steady_state_note"]
