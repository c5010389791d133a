"""crane-hil sweep: the grid parser, bad input, resume, Ctrl-C, a crashing cell, and both engines
on a tiny grid (cells of 1 s: the figures are small, what is tested is that the rows are right)."""

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from crane_hil.errors import ConfigError
from crane_hil.sweep.cell import FIGURES, run_cell
from crane_hil.sweep.engines import PoolEngine
from crane_hil.sweep.grid import Cell, build_cells, parse_controllers, parse_grid, parse_grid_option

COLUMNS = ["controller", "plant.dummy_stiffness", "seed", "outcome", *FIGURES, "wall_s", "cell"]


# the file under the grid: a short hold, so that a 1 s cell reaches the dummy (at ~0.96 s)
SHORT_HOLD = "[experiment]\nhold_s = 0.6\n"


def sweep(*args, cwd, env=None, timeout=300):
    (Path(cwd) / "short.toml").write_text(SHORT_HOLD)
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", "sweep", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=timeout,
    )


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ---- the grid ------------------------------------------------------------------------------------


def test_grid_lists_ranges_and_typed_values():
    assert parse_grid_option("plant.dummy_stiffness=0.7,75") == ("plant.dummy_stiffness", [0.7, 75])
    assert parse_grid_option("experiment.speed=0.05:0.25:5") == (
        "experiment.speed",
        pytest.approx([0.05, 0.1, 0.15, 0.2, 0.25]),
    )
    assert parse_grid_option("safety.saturation_streak=10:50:3") == ("safety.saturation_streak", [10, 30, 50])
    assert parse_grid_option("reshaping.stop=literal,force-gate") == (
        "reshaping.stop",
        ["literal", "force-gate"],
    )
    assert parse_grid_option("nullspace.enabled=true,false") == ("nullspace.enabled", [True, False])


def test_grid_values_split_on_commas_outside_brackets_and_quotes():
    """Found by an audit of bad input: control.kp=[1,2,3,4,5,6] was split into six values."""
    assert parse_grid_option("control.kp=[1,2,3,4,5,6]") == ("control.kp", [[1, 2, 3, 4, 5, 6]])
    assert parse_grid_option("control.kp=[2000, 2000, 1000, 50, 50, 50], 2000") == (
        "control.kp",
        [[2000, 2000, 1000, 50, 50, 50], 2000],
    )
    assert parse_grid_option('reshaping.stop="literal",force-gate') == (
        "reshaping.stop",
        ["literal", "force-gate"],
    )
    (cell,) = build_cells(parse_grid(["control.kp=[1,2,3,4,5,6]"]), ["article"], 1, 0.1)
    assert cell.config["control"]["kp"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_cells_get_the_checks_a_run_makes_as_it_starts():
    """Found by an audit of bad input: loop.period = 0.1 passed the grid and every cell crashed
    at the start of its run (safety.max_state_age 'auto' = 80 ms is not above 2 periods)."""
    too_long = r"^--grid: .*loop.period = 0.1 s is too long for the state-age limit"
    with pytest.raises(ConfigError, match=too_long):
        build_cells(parse_grid(["loop.period=0.1"]), ["article"], 1, 0.1)
    with pytest.raises(ConfigError, match=r"safety.history_ticks = <an integer of about 24 digits>: out of"):
        build_cells(parse_grid(["safety.history_ticks=99999999999999999999999"]), ["article"], 1, 0.1)


@pytest.mark.parametrize(
    "text, match",
    [
        ("plant.dummy_stiffness=", "no values"),
        ("plant.dummy_stiffness=0.7,,75", "empty value"),
        ("stiffness=0.7", "section.key"),
        ("experiment.speed=0.1:0.2:1", "n >= 2"),
        ("experiment.speed=a:b:3", "start:stop:n"),
        ("plant.seed=1,2", "--seeds"),
        ("control.strategy=none", "--controllers"),
    ],
)
def test_bad_grid_options_say_what_is_allowed(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_grid_option(text)


def test_cells_cross_controllers_grid_and_seeds_and_are_validated():
    grid = parse_grid(["plant.dummy_stiffness=0.7,75", "experiment.speed=0.1,0.25"])
    cells = build_cells(grid, ["none", "article"], 2, 6.0)
    assert len(cells) == 16 and len({c.key for c in cells}) == 16
    assert cells[0].config["control"]["strategy"] == "none" and cells[0].config["control"]["pattern"] == "II"
    assert {c.config["experiment"]["duration"] for c in cells} == {6.0}
    with pytest.raises(ConfigError, match="experiment.speed = 2.0: must be a number > 0 and <= 1"):
        build_cells(parse_grid(["experiment.speed=0.1,2.0"]), ["article"], 1, None)
    with pytest.raises(ConfigError, match="unknown key"):
        build_cells(parse_grid(["plant.stiffness=1"]), ["article"], 1, None)
    with pytest.raises(ConfigError, match="no grid"):
        parse_grid([])
    with pytest.raises(ConfigError, match="unknown controller 'pid'"):
        parse_controllers("article,pid")


# ---- bad input on the command line: one line, exit 2 (1 for an unreachable Ray), no cell run ----


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ray_address_from_the_environment_and_a_missing_ray_name_the_fix(tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "RAY_ADDRESS": f"127.0.0.1:{_closed_port()}"}
    done = sweep(
        "--grid", "plant.dummy_stiffness=1", "--engine", "ray", "--out", str(out), cwd=tmp_path, env=env
    )
    assert done.returncode == 1 and "cannot reach the Ray cluster at 127.0.0.1:" in done.stderr
    # a package called ray that cannot be imported stands for Ray not installed
    (tmp_path / "fake" / "ray").mkdir(parents=True)
    (tmp_path / "fake" / "ray" / "__init__.py").write_text("raise ImportError('no ray here')\n")
    path = os.pathsep.join([str(tmp_path / "fake"), os.environ.get("PYTHONPATH", "")])
    done = sweep(
        "--grid",
        "plant.dummy_stiffness=1",
        "--engine",
        "ray",
        "--out",
        str(out),
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": path},
    )
    assert done.returncode == 2 and "pip install 'crane-hil[cluster]'" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not out.exists()


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise():
    import io

    from crane_hil.sweep.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal, log = Terminal(), io.StringIO()
    for stream in (terminal, log):
        progress = Progress(2, stream)
        progress.update("article k=0.7", "completed", 1.0)
        progress.update("article k=75", "safety-stop: x", 1.0)
        progress.close()
    assert "2/2" in terminal.getvalue() and "stops=1" in terminal.getvalue() and "\r" in terminal.getvalue()
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("[1/2] article k=0.7: completed") and "1 stops, 0 crashed; ETA" in lines[1]


@pytest.mark.parametrize(
    "args, code, match",
    [
        (["--grid", "plant.stiffness=1"], 2, "unknown key"),
        (["--grid", "plant.dummy_stiffness=-1"], 2, "plant.dummy_stiffness = -1: must be a number >= 0.03"),
        (["--grid", "plant.dummy_stiffness="], 2, "no values"),
        (["--grid", "loop.period=0.1", "--duration", "0.1"], 2, "safety.max_state_age"),
        ([], 2, "the following arguments are required: --grid"),
        (["--grid", "plant.dummy_stiffness=1", "--controllers", "pid"], 2, "unknown controller"),
        (["--grid", "plant.dummy_stiffness=1", "--engine", "dask"], 2, "unknown engine"),
        (["--grid", "plant.dummy_stiffness=1", "--workers", "0"], 2, "--workers"),
        (
            ["--grid", "plant.dummy_stiffness=1", "--engine", "ray", "--address", "127.0.0.1:PORT"],
            1,
            "cannot reach the Ray cluster at 127.0.0.1:",
        ),
    ],
)
def test_bad_input_is_one_line_before_any_cell(tmp_path, args, code, match):
    args = [a.replace("PORT", str(_closed_port())) for a in args]
    done = sweep(*args, "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == code, done.stderr
    assert match in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()


# ---- a crashing cell ------------------------------------------------------------------------------


def test_a_crashing_cell_is_a_row_and_the_sweep_goes_on():
    good = build_cells(parse_grid(["plant.dummy_stiffness=0.7"]), ["article"], 1, 0.2)[0]
    broken_config = {**good.config, "plant": {**good.config["plant"], "dummy_stiffness": -1.0}}
    broken = Cell("article", (("plant.dummy_stiffness", -1.0),), 0, broken_config, "0" * 16)
    assert run_cell(broken_config)["outcome"].startswith("crashed: ConfigError: ")
    results = dict((cell.key, row) for cell, row in PoolEngine(1).run([broken, good]))
    assert results[broken.key]["outcome"].startswith("crashed: ")
    assert results[good.key]["outcome"] == "completed"


# ---- a tiny sweep: columns, resume, both engines, Ctrl-C -----------------------------------------

TINY = [
    "--grid",
    "plant.dummy_stiffness=0.7,75",
    "--controllers",
    "article",
    "--duration",
    "1",
    "--workers",
    "2",
    "--config",
    "short.toml",
]


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pool")
    done = sweep(*TINY, "--out", str(folder / "out"), cwd=folder)
    assert done.returncode == 0, done.stderr
    return folder, done


def test_pool_sweep_writes_rows_maps_and_summary(pool_sweep):
    folder, done = pool_sweep
    out = folder / "out"
    rows = read_rows(out / "results.csv")
    assert list(rows[0]) == COLUMNS and len(rows) == 2
    assert sorted(r["plant.dummy_stiffness"] for r in rows) == ["0.7", "75"]
    assert all(r["outcome"] == "completed" and float(r["wall_s"]) > 0 for r in rows), rows
    # the file under the grid applies: with its short hold both cells touch the dummy within 1 s
    assert all(float(r["peak_F_z"]) > 0.5 for r in rows), rows
    for metric in FIGURES:
        assert (out / f"map_{metric}.png").stat().st_size > 0
    assert "| plant.dummy_stiffness | article |" in (out / "summary.md").read_text()
    assert "[2/2]" in done.stdout  # not a terminal: one plain line per cell


def test_resume_skips_every_cell_and_changes_no_row(pool_sweep):
    folder, _ = pool_sweep
    before = (folder / "out" / "results.csv").read_bytes()
    again = sweep(*TINY, "--out", str(folder / "out"), cwd=folder)
    assert again.returncode == 0, again.stderr
    assert "skipped 2 already in" in again.stdout and "0 run now" in again.stdout
    assert (folder / "out" / "results.csv").read_bytes() == before


def test_ray_gives_the_pool_rows(pool_sweep, tmp_path):
    pytest.importorskip("ray")
    folder, _ = pool_sweep
    env = {**os.environ, "HOME": str(tmp_path)}  # Ray writes its session token under ~/.ray
    env.pop("RAY_ADDRESS", None)
    done = sweep(*TINY, "--engine", "ray", "--out", str(tmp_path / "out"), cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr

    def by_cell(path):
        return {r["cell"]: {k: v for k, v in r.items() if k != "wall_s"} for r in read_rows(path)}

    assert by_cell(tmp_path / "out" / "results.csv") == by_cell(folder / "out" / "results.csv")


def test_a_crashed_cell_is_run_again_and_its_new_row_counts(tmp_path):
    from crane_hil.sweep.results import ResultsFile, columns

    header = columns(["plant.dummy_stiffness"])
    with open(tmp_path / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, header)
        writer.writeheader()
        writer.writerow({"controller": "article", "outcome": "crashed: OSError: disk", "cell": "a" * 16})
        writer.writerow({"controller": "article", "outcome": "completed", "cell": "b" * 16})
    with ResultsFile(tmp_path, ["plant.dummy_stiffness"]) as results:
        assert results.done == {"b" * 16}
        results.append({"controller": "article", "outcome": "completed", "cell": "a" * 16})
        assert results.latest()["a" * 16]["outcome"] == "completed" and len(results.rows) == 3
    with ResultsFile(tmp_path, ["plant.dummy_stiffness"]) as results:
        assert results.done == {"a" * 16, "b" * 16}
    with pytest.raises(ConfigError, match="give another --out"):
        ResultsFile(tmp_path, ["experiment.speed"])


@pytest.mark.parametrize(
    "damage, expected",
    [
        # a figure that is no number ended in a ValueError traceback from the heat maps
        (b"article,0.7,0,completed,abc,,,,,,,,aaaaaaaaaaaaaaaa\r\n",
         "results.csv: line 3 (cell aaaaaaaaaaaaaaaa): max_L_meas_z = 'abc' is not a number"),
        # bytes that are not UTF-8 ended in a UnicodeDecodeError traceback
        (b"article,0.7,0,completed,\xff\xfe,,,,,,,,aaaaaaaaaaaaaaaa\r\n",
         "results.csv: line 3: not UTF-8 text (byte 0xff)"),
    ],
)
def test_a_damaged_results_file_is_named_with_its_line_and_runs_nothing(tmp_path, damage, expected):
    out = tmp_path / "out"
    out.mkdir()
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, COLUMNS)
        writer.writeheader()
        writer.writerow({"controller": "article", "plant.dummy_stiffness": "0.7", "seed": "0",
                         "outcome": "completed", "max_L_meas_z": "1.5", "cell": "b" * 16})
    with open(out / "results.csv", "ab") as fh:
        fh.write(damage)
    before = (out / "results.csv").read_bytes()
    done = sweep("--grid", "plant.dummy_stiffness=0.7", "--duration", "0.2", "--out", str(out),
                 cwd=tmp_path)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert expected in line and "the file is damaged" in line
    assert (out / "results.csv").read_bytes() == before


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_keeps_every_finished_row(tmp_path, signum, code):
    out = tmp_path / "out"
    args = [
        sys.executable,
        "-m",
        "crane_hil",
        "sweep",
        "--grid",
        "plant.dummy_stiffness=0.7,7,25,75",
        "--controllers",
        "article",
        "--duration",
        "1",
        "--workers",
        "1",
        "--out",
        str(out),
        "--config",
        "short.toml",
    ]
    (tmp_path / "short.toml").write_text(SHORT_HOLD)
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "results.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 2:  # header + one row
            break
        time.sleep(0.05)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    rows = read_rows(results)
    if proc.returncode == 0:  # the sweep finished before the signal: nothing to interrupt
        assert len(rows) == 4
        return
    assert proc.returncode == code, stderr
    assert "rows kept in" in stderr and 1 <= len(rows) < 4
    assert all(len(r["cell"]) == 16 and r["outcome"] == "completed" for r in rows)
    if signum != signal.SIGINT:
        return
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0 and f"skipped {len(rows)} already in" in again.stdout
    assert len(read_rows(results)) == 4
