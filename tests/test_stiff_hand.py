"""The momentum limit on the ISO/TS 15066 hand (75 N/mm), as a user runs it: the default budget law
releases without a safety stop at the fastest and the slowest approach (issue: stiff hands)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def crane_hil(*args: str, cwd: Path, speed: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "CRANE_HIL_EXPERIMENT_SPEED": speed}
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=180,
    )


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {
        key: np.array(
            [
                float(r[key])
                if r[key] not in ("", "True", "False")
                else float(r[key] == "True")
                if r[key]
                else np.nan
                for r in rows
            ]
        )
        for key in ("t", "L_meas_z", "F_meas_x", "F_meas_y", "F_meas_z", "x_rsp_z", "e_x")
    }


@pytest.mark.parametrize(("speed", "duration"), [("0.25", "6"), ("0.05", "7")])
def test_stiff_hand_is_released_within_the_limit(tmp_path, speed, duration):
    log, csv_path = tmp_path / "stiff.mcap", tmp_path / "stiff.csv"
    done = crane_hil(
        "run",
        "--sim",
        "--dummy-stiffness",
        "75",
        "--duration",
        duration,
        "--log",
        str(log),
        cwd=tmp_path,
        speed=speed,
    )
    assert done.returncode == 0, done.stderr  # no safety stop: the limit held by itself
    assert crane_hil("export", str(log), "--csv", str(csv_path), cwd=tmp_path, speed=speed).returncode == 0
    c = read_csv(csv_path)
    assert np.nanmax(np.abs(c["L_meas_z"])) <= 11.0  # 1.1 L_index
    control = np.isfinite(c["e_x"])  # rows of the controlled stop after the run have no /task
    tail = control & (c["t"] >= c["t"][control][-1] - 2.0)
    force = np.sqrt(c["F_meas_x"] ** 2 + c["F_meas_y"] ** 2 + c["F_meas_z"] ** 2)
    assert np.nanmean(force[tail]) < 0.2  # released (the sensor's noise is ~0.05 N a count)
    x_rsp = c["x_rsp_z"][tail]
    assert np.ptp(x_rsp) < 0.001 and x_rsp[-1] <= 0.160  # settled, not above the start
    assert np.nanmax(np.abs(c["e_x"])) < 0.010  # a clean release: no lateral jump
