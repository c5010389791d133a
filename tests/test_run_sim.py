"""The simulated clamping experiment as a user runs it: CLI -> MCAP -> `crane-hil export` -> CSV.

The figures checked are those of the simulated-experiment issue (article Figs. 6-8, SPEC section 5).
One run per pattern is shared by the tests of this module.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crane_hil.control.observer import MomentumObserver


def crane_hil(
    *args: str, cwd: Path | None = None, timeout: float = 180
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    columns = {}
    for key in rows[0]:
        try:
            columns[key] = np.array([float(r[key]) if r[key] != "" else np.nan for r in rows])
        except ValueError:
            columns[key] = np.array([r[key] for r in rows])
    return columns


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict]:
    out = {}
    root = tmp_path_factory.mktemp("runs")
    for pattern in ("I", "II", "III"):
        log = root / f"p{pattern}.mcap"
        summary = root / f"p{pattern}.json"
        done = crane_hil(
            "run",
            "--sim",
            "--pattern",
            pattern,
            "--log",
            str(log),
            "--summary",
            str(summary),
            cwd=root,
        )
        assert done.returncode == 0, done.stderr
        csv_path = root / f"p{pattern}.csv"
        exported = crane_hil("export", str(log), "--csv", str(csv_path))
        assert exported.returncode == 0, exported.stderr
        out[pattern] = {
            "csv": read_csv(csv_path),
            "summary": json.loads(summary.read_text()),
            "stdout": done.stdout,
        }
    return out


def last(c: dict[str, np.ndarray], seconds: float) -> np.ndarray:
    """The last ``seconds`` of the experiment: up to its last controller tick (the controlled
    stop's back-off rows after it have no task columns)."""
    end = c["t"][np.isfinite(c["e_x"])][-1]
    return (c["t"] >= end - seconds) & (c["t"] <= end)


def test_default_run_leaves_a_log_a_summary_and_nothing_else(tmp_path):
    done = crane_hil("run", "--sim", cwd=tmp_path, timeout=60)
    assert done.returncode == 0, done.stderr
    files = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert len(files) == 2, files
    assert {f.suffix for f in files} == {".mcap", ".json"}
    assert all(f.parts[0] == "runs" for f in files)
    summary = json.loads(
        next(f for f in (tmp_path / "runs").iterdir() if f.suffix == ".json").read_text()
    )
    assert summary["pattern"] == "III"
    assert "Traceback" not in done.stderr


def test_pattern_iii_releases_the_dummy(runs):
    c = runs["III"]["csv"]
    assert np.nanmax(np.abs(c["L_meas_z"])) <= 10.5
    assert np.all(np.abs(c["F_meas_z"][last(c, 2.0)]) < 0.2)
    active = c["reshaping_active"].astype(float) > 0
    first = c["t"][np.argmax(active)]
    assert active.any() and 3.5 <= first <= 5.5
    x_rsp = c["x_rsp_z"]
    assert np.nanmax(x_rsp) > 0.070  # above the dummy's surface
    tail = x_rsp[last(c, 2.0)]
    assert tail.max() - tail.min() < 0.001  # settled
    assert tail[-1] <= 0.160  # no higher than the start pose


def test_pattern_ii_keeps_pressing(runs):
    c = runs["II"]["csv"]
    # the last sensor sample of the experiment (the controlled stop's back-off rows after it
    # record the motors, not the sensor)
    measured = np.isfinite(c["F_meas_z"])
    assert abs(c["F_meas_z"][measured][-1]) > 1.0
    assert abs(c["L_meas_z"][measured][-1]) > 15.0
    assert abs(np.nanmean(c["e_z"][last(c, 2.0)])) < 0.001


def test_pattern_i_has_the_steady_state_error_pattern_ii_removes(runs):
    e_i = abs(np.nanmean(runs["I"]["csv"]["e_z"][last(runs["I"]["csv"], 2.0)]))
    e_ii = abs(np.nanmean(runs["II"]["csv"]["e_z"][last(runs["II"]["csv"], 2.0)]))
    assert e_i >= 0.002
    assert e_i >= 2 * e_ii


def test_pattern_ii_estimate_follows_the_filtered_measurement(runs):
    """Fig. 7: L_hat_z equals L_meas_z through (K2 s + K1)/(s^2 + K2 s + K1) within 10 % of peak."""
    c = runs["II"]["csv"]
    period = float(np.median(np.diff(c["t"])))
    observer = MomentumObserver(np.full(6, 49.0), np.full(6, 14.0), period, "article")
    filtered = []
    for value in c["L_meas_z"]:
        L = np.zeros(6)
        L[2] = value
        filtered.append(observer.step(L).l_hat[2])
    filtered = np.asarray(filtered)
    peak = np.nanmax(np.abs(c["L_meas_z"]))
    assert np.nanmax(np.abs(c["L_hat_z"] - filtered)) <= 0.10 * peak


def test_summary_reports_the_figures(runs):
    s = runs["III"]["summary"]
    for key in (
        "pattern",
        "max_abs_L_hat_z",
        "max_abs_L_meas_z",
        "peak_abs_F_meas_z",
        "final_abs_F_meas_z",
        "reshaping_first_active_t",
        "e_ss_x",
        "e_ss_y",
        "e_ss_z",
        "compute_median",
        "compute_p99",
        "overruns",
    ):
        assert s[key] is not None, key
    assert s["pattern"] == "III"
    assert 3.5 <= s["reshaping_first_active_t"] <= 5.5
    assert s["max_abs_L_meas_z"] <= 10.5
    assert "max |L_meas_z|" in runs["III"]["stdout"]


def test_pattern_ii_press_is_steady(runs):
    """No stick-slip hunting in the long press: over the last 2 s the lateral error stays within
    three encoder counts at the TCP (the largest TCP x step one count of any joint makes at the
    start posture) and F_x's standard deviation is under 1.2 N; the summary reports both."""
    from crane_hil.model.robot import RobotModel

    model = RobotModel.from_mjcf()
    q = np.deg2rad([0.0, -20.0, 0.0, -90.0, 0.0, -70.0, 0.0])
    count_x = np.max(np.abs(model.terms(q, np.zeros(7)).jacobian[0])) * 2 * np.pi / 4096
    c, s = runs["II"]["csv"], runs["II"]["summary"]
    control = np.isfinite(c["e_x"])  # rows of the controlled stop after the run have no /task
    tail = control & (c["t"] >= c["t"][control][-1] - 2.0)
    assert np.ptp(c["e_x"][tail]) <= 3 * count_x
    assert np.std(c["F_meas_x"][tail]) < 1.2
    assert s["e_band_x"] == pytest.approx(np.ptp(c["e_x"][tail]), abs=1e-6)
    assert s["F_meas_x_std"] == pytest.approx(np.std(c["F_meas_x"][tail]), rel=0.05)


def test_a_recorder_failing_mid_run_ends_held_and_says_so(tmp_path, monkeypatch, capsys):
    """An error of the run's own software mid-run (here the recorder) is no bus fault: the arm is
    held, the error is one line (exit 1), and one line says where the arm is."""
    from crane_hil.cli import main
    from crane_hil.recording.sinks import RecordingError
    from crane_hil.runtime.experiment import ClampExperiment

    on_timing = ClampExperiment._on_timing
    calls = [0]

    def failing(self, timing):
        calls[0] += 1
        if calls[0] == 300:
            raise RecordingError("no space left on device")
        on_timing(self, timing)

    monkeypatch.setattr(ClampExperiment, "_on_timing", failing)
    code = main(["run", "--sim", "--duration", "2", "--log", str(tmp_path / "run.mcap")])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "stopped by an error: simulated arm held by the servos' position control" in err
    assert "error: no space left on device" in err and "Traceback" not in err
