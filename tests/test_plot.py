"""Figures 6-8: written as PNGs by the library and by ``crane-hil plot`` as a user runs it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_recording import PERIOD, write_synthetic_run  # noqa: E402

from crane_hil.recording import log as rec  # noqa: E402
from crane_hil.recording import plot  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = (plot.FIG6, plot.FIG7, plot.FIG8)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("plot") / "clamp_III.mcap"
    write_synthetic_run(path)
    return path


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crane_hil", *args], capture_output=True,
                          text=True, timeout=180)


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_cli_writes_three_pngs_next_to_the_log(log_path):
    result = cli("plot", str(log_path))
    assert result.returncode == 0, result.stderr
    out_dir = log_path.with_name("clamp_III")
    printed = result.stdout.split()
    for name in FIGURES:
        png = out_dir / name
        assert str(png) in printed
        width, height = _png_size(png)
        assert width >= 800 and height >= 600
        assert png.stat().st_size > 20_000  # lines, labels and legends, not an empty canvas


def test_truth_log_without_task_topics_still_plots(tmp_path):
    path = tmp_path / "truth.mcap"
    with rec.Recorder(path, {"backend": "emulator-truth", "period": PERIOD}) as recorder:
        for k in range(50):
            recorder.write(rec.SENSOR, k * PERIOD, {"tick": k, "F": [0.0, 0.0, -1.0],
                                                    "M": [0.0] * 3, "L": [0.0, 0.0, -0.002 * k],
                                                    "saturated": [False] * 6})
    paths = plot.plot_log(rec.read_log(path), tmp_path / "figs")
    assert [p.name for p in paths] == list(FIGURES)
    assert all(_png_size(p)[0] > 0 for p in paths)


def test_l_index_comes_from_the_config():
    assert plot.l_index_from_config({"control": {"l_index": [1, 2, 7.5, 4, 5, 6]}}) == (7.5, True)
    assert plot.l_index_from_config({"control": {"l_index": 8}}) == (8.0, True)
    assert plot.l_index_from_config({}) == (plot.DEFAULT_L_INDEX, False)


def test_default_out_dir_is_named_after_the_log():
    assert plot.default_out_dir("runs/a.mcap") == Path("runs/a")
    assert plot.default_out_dir("runs/a") == Path("runs/a_plots")


@pytest.mark.parametrize("case", ["missing-log", "out-is-a-file"])
def test_cli_bad_paths_give_one_line_and_no_traceback(case, log_path, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    args = {"missing-log": ["plot", str(tmp_path / "nope.mcap")],
            "out-is-a-file": ["plot", str(log_path), "--out", str(blocker)]}[case]
    result = cli(*args)
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], result.stderr


def _short_run(path: Path, pattern: str, strategy: str | None = None) -> Path:
    control = {"l_index": 10.0, **({"strategy": strategy} if strategy else {})}
    with rec.Recorder(path, {"backend": "sim", "pattern": pattern, "period": PERIOD,
                             "config": {"control": control}}) as recorder:
        for k in range(200):
            t = k * PERIOD
            recorder.write(rec.TASK, t, {"tick": k, "x": [0.32, 0.0, 0.1 - 0.1 * t],
                                         "rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                         "x_cmd": [0.32, 0.0, 0.1], "x_rsp": [0.32, 0.0, 0.1],
                                         "e": [0.0, 0.0, 1e-3 * t, 0.0, 0.0, 0.0]})
            recorder.write(rec.OBSERVER, t, {"tick": k, "L_ref": [0.0] * 6, "L_hat": [0.0] * 6,
                                             "F_hat": [0.0] * 6})
            recorder.write(rec.SENSOR, t, {"tick": k, "F": [0.0, 0.0, -t], "M": [0.0] * 3,
                                           "L": [0.0, 0.0, -t * t / 2],
                                           "saturated": [False] * 6})
    return path


def test_run_labels_name_the_controller_or_the_pattern(tmp_path):
    a = rec.read_log(_short_run(tmp_path / "a.mcap", "II"))
    b = rec.read_log(_short_run(tmp_path / "b.mcap", "III", strategy="residual-stop"))
    c = rec.read_log(_short_run(tmp_path / "c.mcap", "II"))
    assert plot.run_label(a) == "pattern II" and plot.run_label(b) == "residual-stop"
    assert plot._unique_labels([a, b, c]) == ["pattern II (a)", "residual-stop", "pattern II (c)"]


def test_cli_overlays_several_runs_in_one_set_of_figures(log_path, tmp_path):
    other = _short_run(tmp_path / "clamp_II.mcap", "II")
    result = cli("plot", str(log_path), str(other))
    assert result.returncode == 0, result.stderr
    out_dir = log_path.with_name("clamp_III+clamp_II")
    assert result.stdout.split() == [str(out_dir / name) for name in FIGURES]
    for name in FIGURES:
        width, height = _png_size(out_dir / name)
        assert width >= 800 and height >= 600


@pytest.mark.parametrize(
    ("events", "title"),
    [
        ([("stop", "run ended", {})], " (pattern III, sim)"),
        ([("fault", "bus dead", {"detected_at": 1.25})], " (pattern III, sim, safety stop at 1.250 s)"),
        ([("stop", "interrupted by signal", {})], " (pattern III, sim, interrupted at 2.000 s)"),
        ([], " (pattern III, sim, log cut)"),  # a whole file without a stop: the run was killed
    ],
)
def test_titles_say_how_a_run_that_did_not_complete_ended(events, title, tmp_path):
    path = tmp_path / "run.mcap"
    with rec.Recorder(path, {"backend": "sim", "pattern": "III", "period": PERIOD}) as recorder:
        recorder.event(0.0, "start", "run started")
        for kind, message, data in events:
            recorder.event(2.0, kind, message, **data)
    assert plot.run_title(rec.read_log(path)) == title
