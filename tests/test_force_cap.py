"""The force cap beside the momentum limit (the article's future work), as a user runs it."""

import csv
import subprocess
import sys

import numpy as np


def test_force_cap_three_newton_on_the_default_dummy(tmp_path):
    log, out = tmp_path / "cap.mcap", tmp_path / "cap.csv"
    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", "run", "--sim", "--force-cap", "3", "--log", str(log)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    subprocess.run(
        [sys.executable, "-m", "crane_hil", "export", str(log), "--csv", str(out)],
        check=True,
        capture_output=True,
    )
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    force = np.array([float(r["F_meas_z"]) for r in rows])
    x_rsp = np.array([float(r["x_rsp_z"]) for r in rows])
    # what the approach adds within the detection bound (two periods): k * v * 2 dt
    approach_adds = 700.0 * 0.25 * 2 * 0.002
    assert np.abs(force).max() <= 3.0 + approach_adds
    crossed = t[np.argmax(np.abs(force) > 3.0)]
    assert np.all(x_rsp[t > crossed + 0.5] > 0.070)  # the command retreated above the surface
    assert np.all(np.abs(force[t > t[-1] - 2.0]) < 0.2)  # released
