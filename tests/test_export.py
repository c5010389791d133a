"""CSV export: the column order, one row per tick, values equal to the recorded ones; the CLI."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_recording import PERIOD, TICKS, synthetic_signals, write_synthetic_run  # noqa: E402

from crane_hil.recording import export  # noqa: E402
from crane_hil.recording import log as rec  # noqa: E402

LEADING = ["t", "x_x", "x_y", "x_z", "x_cmd_z", "x_rsp_z", "e_x", "e_y", "e_z", "L_hat_x",
           "L_hat_y", "L_hat_z", "F_meas_x", "F_meas_y", "F_meas_z", "L_meas_z"]


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("export") / "run.mcap"
    write_synthetic_run(path)
    return path


@pytest.fixture(scope="module")
def csv_table(log_path, tmp_path_factory) -> tuple[list[str], dict[str, np.ndarray]]:
    out = tmp_path_factory.mktemp("csv") / "run.csv"
    export.export_csv(log_path, out)
    with open(out, newline="") as handle:
        header = next(csv.reader(handle))
    return header, export.read_csv(out)


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crane_hil", *args], capture_output=True,
                          text=True, timeout=120)


def test_columns_start_in_the_documented_order(csv_table):
    header, _ = csv_table
    assert header[: len(LEADING)] == LEADING
    for name in ("x_cmd_x", "x_rsp_y", "e_rz", "L_hat_rx", "F_hat_rz", "L_adj_z",
                 "reshaping_active", "L_meas_x", "L_meas_y", "q1", "q7", "tau7", "current1",
                 "current7", "compute_s", "overrun"):
        assert name in header, name
    assert len(header) == len(set(header))


def test_one_row_per_tick_with_the_recorded_values(csv_table):
    _, table = csv_table
    s = synthetic_signals()
    assert len(table["t"]) == TICKS
    np.testing.assert_array_equal(table["tick"], np.arange(TICKS))
    np.testing.assert_array_equal(table["t"], s["t"])
    np.testing.assert_array_equal(table["L_meas_z"], s["L"][:, 2])  # exactly the recorded L
    np.testing.assert_array_equal(table["F_meas_z"], s["F"][:, 2])
    np.testing.assert_array_equal(table["x_rsp_z"], s["x_rsp"][:, 2])
    np.testing.assert_array_equal(table["x_z"], s["x"][:, 2])
    np.testing.assert_array_equal(table["e_rz"], s["e"][:, 5])
    np.testing.assert_array_equal(table["L_hat_z"], s["L_hat"][:, 2])
    np.testing.assert_array_equal(table["reshaping_active"], s["active"].astype(float))
    assert table["q2"][100] == pytest.approx(-0.349 + 1e-3 * 100 * PERIOD, abs=0)
    assert table["current_saturated7"][0] == 1.0 and table["current_saturated1"][0] == 0.0
    assert table["R11"][3] == 1.0 and table["R12"][3] == 0.0
    assert table["overrun"].sum() == 3


def test_missing_topics_give_empty_cells_not_an_error(tmp_path):
    path = tmp_path / "truth.mcap"
    with rec.Recorder(path, {"backend": "emulator-truth", "period": PERIOD}) as recorder:
        for k in range(5):
            recorder.write(rec.JOINT_STATE, k * PERIOD, {"tick": k, "q": [0.1] * 7,
                                                         "dq": [0.0] * 7, "current": [0.0] * 7,
                                                         "hardware_error": [0] * 7})
            if k % 2 == 0:  # the sensor runs slower here: some ticks have no sensor sample
                recorder.write(rec.SENSOR, k * PERIOD, {"tick": k, "F": [0.0, 0.0, -float(k)],
                                                        "M": [0.0] * 3, "L": [0.0, 0.0, -0.5 * k],
                                                        "saturated": [False] * 6})
    out = tmp_path / "truth.csv"
    export.export_csv(path, out)
    with open(out, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 5
    assert rows[0]["x_z"] == "" and rows[0]["compute_s"] == "" and rows[0]["q1"] == "0.1"
    assert rows[1]["F_meas_z"] == "" and rows[2]["F_meas_z"] == "-2"
    assert rows[4]["L_meas_z"] == "-2"


def test_messages_without_tick_join_on_time(tmp_path):
    path = tmp_path / "t.mcap"
    with rec.Recorder(path, {"backend": "sim", "period": PERIOD}) as recorder:
        for k in range(4):
            recorder.write(rec.LOOP, k * PERIOD, {"tick": k, "compute_s": 1e-4,
                                                  "lateness_s": 0.0, "overrun": False})
        recorder.write(rec.SENSOR, 2.1 * PERIOD, {"F": [0.0, 0.0, -3.0], "M": [0.0] * 3,
                                                  "L": [0.0] * 3, "saturated": [False] * 6})
    table = export.log_to_table(rec.read_log(path))
    assert len(table["t"]) == 4
    assert [math.isnan(v) for v in table["F_meas_z"]] == [True, True, False, True]


def test_cli_writes_the_csv(log_path, tmp_path):
    out = tmp_path / "out.csv"
    result = cli("export", str(log_path), "--csv", str(out))
    assert result.returncode == 0, result.stderr
    assert f"{TICKS} rows" in result.stdout
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "x_x", "x_y"]
    assert len(out.read_text().splitlines()) == TICKS + 1


@pytest.mark.parametrize("case", ["missing-log", "not-mcap", "unwritable-out", "nothing-to-do"])
def test_cli_bad_paths_give_one_line_and_no_traceback(case, log_path, tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    args = {
        "missing-log": ["export", str(tmp_path / "nope.mcap"), "--csv", str(tmp_path / "o.csv")],
        "not-mcap": ["export", str(text), "--csv", str(tmp_path / "o.csv")],
        "unwritable-out": ["export", str(log_path), "--csv", str(text / "o.csv")],
        "nothing-to-do": ["export", str(log_path)],
    }[case]
    result = cli(*args)
    assert result.returncode == (2 if case == "nothing-to-do" else 1)
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], result.stderr
