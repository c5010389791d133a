"""``crane-hil model`` as a user runs it."""

import json
import subprocess
import sys

import numpy as np


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", "model", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_fk_json_gives_the_start_tcp():
    result = run("fk", "--deg", "0", "-20", "0", "-90", "0", "-70", "0", "--json")
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    assert set(payload) == {"position_mm", "rotation"}
    np.testing.assert_allclose(payload["position_mm"], [320.43, 0.0, 159.42], atol=0.05)
    np.testing.assert_allclose(np.array(payload["rotation"])[:, 2], [0, 0, -1], atol=1e-9)


def test_fk_wrong_count_exits_2_with_one_line():
    result = run("fk", "--deg", "0", "-20", "0", "--json")
    assert result.returncode == 2
    assert result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1
    assert "7 joint angles" in result.stderr and "Traceback" not in result.stderr


def test_fk_non_number_exits_2_with_one_line():
    result = run("fk", "--deg", "0", "-20", "0", "-90", "zero", "-70", "0")
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert "J5" in result.stderr and "Traceback" not in result.stderr


def test_fk_out_of_limits_warns_on_stderr_and_still_computes():
    result = run("fk", "--deg", "0", "-20", "0", "10", "0", "-70", "0", "--json")
    assert result.returncode == 0
    assert "J4" in result.stderr and "limits" in result.stderr
    json.loads(result.stdout)


def test_info_reports_masses_and_operational_mass():
    result = run("info", "--json")
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    assert abs(payload["total_moving_mass_kg"] - 1.4277) < 1e-3
    operational = payload["operational_mass_z_kg"]
    assert 0 < operational["point_mass"] <= operational["task_mass"]
