"""Run summary: every figure against the value worked out by hand from the synthetic signals."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_recording import (  # noqa: E402
    DESCENT,
    INJURY,
    OVERRUN_TICKS,
    PERIOD,
    RESHAPE_START,
    TICKS,
    synthetic_signals,
    write_synthetic_run,
)

from crane_hil.recording import (
    export,  # noqa: E402
    summary,  # noqa: E402
)
from crane_hil.recording import log as rec  # noqa: E402

T_END = (TICKS - 1) * PERIOD  # 3.998 s


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> rec.Log:
    path = tmp_path_factory.mktemp("summary") / "run.mcap"
    write_synthetic_run(path)
    return rec.read_log(path)


@pytest.fixture(scope="module")
def result(log) -> dict:
    return summary.summarize(log)


def test_identity_duration_and_ticks(result):
    assert result["pattern"] == "III" and result["backend"] == "sim"
    assert result["ticks"] == TICKS
    assert result["duration"] == pytest.approx(T_END, abs=1e-12)
    assert result["truncated"] is False
    assert result["faults"] == ["synthetic"]


def test_momentum_force_and_injury(result):
    s = synthetic_signals()
    l_end = abs(float(s["L"][-1, 2]))  # |L| grows monotonically: its maximum is at the end
    assert result["max_abs_L_meas_z"] == l_end
    assert result["max_L_meas_norm"] == pytest.approx(l_end, rel=1e-15)
    assert result["max_abs_L_hat_z"] == pytest.approx(1.05 * l_end, rel=1e-15)
    # the force peaks at the start of the reshaping, 5 (1 - e^-(2.3/0.2)) N, and ends at 2 N
    assert result["peak_abs_F_meas_z"] == pytest.approx(5.0 * (1 - math.exp(-11.5)), rel=1e-12)
    assert result["final_abs_F_meas_z"] == pytest.approx(2.0, abs=1e-12)
    p = 1.0 / (1.0 + math.exp(-(l_end - INJURY["beta1"]) / INJURY["beta2"]))
    assert result["injury_probability"] == pytest.approx(p, rel=1e-12)


def test_reshaping_hold_and_steady_state_errors(result):
    assert result["reshaping_first_active_t"] == pytest.approx(RESHAPE_START, abs=1e-12)
    assert result["hold_start_t"] == pytest.approx(DESCENT[1], abs=1e-12)
    assert result["steady_window_start_t"] == pytest.approx(T_END - 2.0, abs=1e-12)
    assert result["steady_window_end_t"] == pytest.approx(T_END, abs=1e-12)
    # e_x: -1 mm plus a sine averaging to ~0 over 4 whole periods; e_y: 1 mm; e_z: settled -3 mm
    # (a window reaching back into the transient after 0.9 s would give about -2.9 mm)
    assert result["e_ss_x"] == pytest.approx(-0.001, abs=2e-6)
    assert result["e_ss_y"] == pytest.approx(0.001, abs=1e-12)
    assert result["e_ss_z"] == pytest.approx(-0.003, abs=1e-7)


def test_reshaped_command(result):
    assert result["max_x_rsp_z"] == pytest.approx(0.100, abs=1e-12)  # the start height
    final = 0.060 + 0.004 * (T_END - RESHAPE_START)
    assert result["final_x_rsp_z"] == pytest.approx(final, abs=1e-12)
    # 2 s before the end the reshaping had not started: it moved the command by all of that
    assert result["x_rsp_z_movement_last_2s"] == pytest.approx(final - 0.060, abs=1e-12)


def test_loop_timing(result):
    assert result["compute_median"] == pytest.approx(1e-4, abs=1e-15)
    assert result["compute_p99"] == pytest.approx(5e-4, abs=1e-15)  # 2 % of the ticks are slow
    assert result["overruns"] == len(OVERRUN_TICKS)


def test_summary_from_exported_rows_matches_the_log(log, result, tmp_path):
    out = export.write_csv(export.log_to_table(log), tmp_path / "run.csv")
    from_rows = summary.summarize(export.read_csv(out), meta=log.meta)
    for key, value in result.items():
        if key in ("truncated", "faults", "ended", "ended_at_t"):  # the events are not rows
            assert from_rows[key] is None
        else:
            assert from_rows[key] == value, key


def test_missing_topics_give_none(tmp_path):
    path = tmp_path / "truth.mcap"
    with rec.Recorder(path, {"backend": "emulator-truth", "period": PERIOD}) as recorder:
        for k in range(100):
            recorder.write(rec.SENSOR, k * PERIOD, {"tick": k, "F": [0.0, 0.0, -1.0],
                                                    "M": [0.0] * 3, "L": [0.0, 0.0, -0.002 * k],
                                                    "saturated": [False] * 6})
    result = summary.summarize(rec.read_log(path))
    assert result["max_abs_L_meas_z"] == pytest.approx(0.198)
    assert result["final_abs_F_meas_z"] == 1.0
    for key in ("e_ss_z", "hold_start_t", "max_x_rsp_z", "compute_median", "overruns",
                "injury_probability", "reshaping_first_active_t", "pattern"):
        assert result[key] is None, key
    text = summary.format_summary(result)
    assert "steady-state e_z" in text and "-" in text


def test_table_and_json(result, tmp_path):
    text = summary.format_summary(result)
    lines = {line.split("  ")[0].strip(): line for line in text.splitlines()}
    assert lines["steady-state e_z"].endswith("-3.000 mm")
    assert lines["tick compute, p99"].endswith("0.500 ms")
    assert lines["pattern"].endswith("III")
    path = summary.write_summary_json(result, tmp_path / "deep" / "summary.json")
    data = json.loads(path.read_text())
    assert data["e_ss_z"] == result["e_ss_z"] and data["units"]["e_ss_z"] == "m"
    assert data["units"]["compute_p99"] == "s"


def test_injury_probability_closed_form():
    assert summary.injury_probability(22.7, 22.7, 3.7) == 0.5
    # SPEC section 3: with beta1 = 22.7, beta2 = 3.7, p = 10 % at 14.6 N*s
    assert summary.injury_probability(14.6, 22.7, 3.7) == pytest.approx(0.1, abs=1e-3)
    assert np.isclose(summary.injury_probability(22.7 + 3.7 * math.log(9), 22.7, 3.7), 0.9)


def test_summarize_log_and_extra_blocks_print(log):
    result = summary.summarize_log(log.path)
    assert result["e_ss_z"] == pytest.approx(-0.003, abs=1e-7)
    result["loop"] = {"overruns": 3, "compute_max_s": 0.00123456789}
    result["fault"] = None
    text = summary.format_summary(result)
    assert "overruns=3, compute_max_s=0.00123457" in text
