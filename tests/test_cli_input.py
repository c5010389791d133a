"""Broken or odd input as a user meets it: damaged recordings, options for the other backend,
messages without numpy reprs. Each CLI case runs in a subprocess and must end in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_recording import TICKS, write_synthetic_run  # noqa: E402

from crane_hil.config import load_config  # noqa: E402
from crane_hil.errors import SafetyFault  # noqa: E402
from crane_hil.recording import log as rec  # noqa: E402
from crane_hil.runtime.experiment import ClampExperiment, StartPostureError  # noqa: E402
from crane_hil.runtime.session import sim_session  # noqa: E402


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", *args], capture_output=True, text=True, timeout=180, cwd=cwd
    )


def one_line(result: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("broken")
    whole = root / "whole.mcap"
    write_synthetic_run(whole)
    data = whole.read_bytes()
    paths = {"whole": whole}
    for name, content in (("empty", b""), ("cut100", data[:100]), ("half", data[: len(data) // 2])):
        paths[name] = root / f"{name}.mcap"
        paths[name].write_bytes(content)
    return paths


@pytest.mark.parametrize("command", ["export", "plot"])
@pytest.mark.parametrize("name", ["empty", "cut100", "half"])
def test_a_damaged_recording_exits_1_with_one_line(command, name, logs, tmp_path):
    extra = ["--csv", str(tmp_path / "out.csv")] if command == "export" else ["--out", str(tmp_path / "figs")]
    result = cli(command, str(logs[name]), *extra)
    assert result.returncode == 1
    line = one_line(result)
    assert {"empty": "is empty (0 bytes)", "cut100": "is cut at byte", "half": "is cut at byte"}[name] in line
    if name == "half":
        assert "--salvage" in line and "after t = " in line
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "figs").exists()


def test_salvage_keeps_what_precedes_the_cut_and_says_where(logs, tmp_path):
    out = tmp_path / "half.csv"
    result = cli("export", str(logs["half"]), "--csv", str(out), "--salvage")
    assert result.returncode == 0, result.stderr
    note = next(line for line in result.stdout.splitlines() if line.startswith("note: salvaged"))
    cut = rec.read_log(logs["half"])
    assert f"cut at byte {cut.readable} of {cut.size}" in note and f"{cut.last_t:.3f} s" in note
    rows = len(out.read_text().splitlines()) - 1
    assert 0 < rows < TICKS
    figures = cli("plot", str(logs["half"]), "--salvage", "--out", str(tmp_path / "figs"))
    assert figures.returncode == 0, figures.stderr
    assert len(list((tmp_path / "figs").glob("*.png"))) == 3


def test_salvage_of_a_file_without_ticks_still_fails(logs, tmp_path):
    result = cli("export", str(logs["cut100"]), "--csv", str(tmp_path / "x.csv"), "--salvage")
    assert result.returncode == 1 and "holds no ticks" in one_line(result)


@pytest.mark.parametrize(
    "args, named",
    [
        (["--sim", "--ft-port", "/dev/ttyUSB9"], "--ft-port applies to --port only"),
        (["--sim", "--baud", "1000000"], "--baud applies to --port only"),
        (["--sim", "--watchdog-ms", "200", "--ft-can", "socketcan:can0"], "--watchdog-ms, --ft-can"),
        (["--sim", "--start-tolerance-deg", "3"], "--start-tolerance-deg"),
        (["--sim", "--bus-wait", "spin"], "--bus-wait applies to --port only"),
        (["--port", "/dev/null", "--bus-wait", "poll"],
         "invalid choice: 'poll' (choose from 'block', 'spin')"),
        (["--port", "/dev/null", "--realtime"], "--realtime applies to --sim only"),
        (["--port", "/dev/null", "--dummy-stiffness", "75"], "--dummy-stiffness applies to --sim"),
    ],
)
def test_options_of_the_other_backend_exit_2(args, named, tmp_path):
    result = cli("run", *args, "--log", str(tmp_path / "x.mcap"), cwd=tmp_path)
    assert result.returncode == 2
    assert named in one_line(result)
    assert not (tmp_path / "x.mcap").exists()


def test_start_posture_error_prints_plain_numbers():
    cfg = load_config(None)
    session = sim_session(cfg)
    session.plant.reset(np.deg2rad([0.0, -20.0, 0.0, -60.0, 0.0, -70.0, 0.0]))
    with pytest.raises(StartPostureError) as caught:
        ClampExperiment(session, 0.1).run()
    message = str(caught.value)
    assert "np." not in message and "float64" not in message
    assert "J4" in message and "(0, -20, 0, -90, 0, -70, 0) deg" in message


def test_a_reader_that_goes_away_ends_the_command_without_a_traceback():
    # crane-hil bench --list | head -0: the reading end is closed before the command prints a
    # byte, so its first write finds no reader, whatever the scheduling
    proc = subprocess.Popen(
        [sys.executable, "-m", "crane_hil", "bench", "--list"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141  # 128 + SIGPIPE, as `yes | head -1` ends
    assert "Traceback" not in err and "BrokenPipeError" not in err


@pytest.mark.parametrize("value", ["0", "-100", "15", "30", "2560", "1e3", ""])
def test_a_watchdog_that_would_be_off_or_cannot_be_set_exits_2(value, tmp_path):
    # 0 or less used to switch the Bus Watchdog off without a word: a driver that died then left
    # its motors driving the last goal current
    result = cli("run", "--port", str(tmp_path / "no-such-port"), "--watchdog-ms", value)
    assert result.returncode == 2
    assert "--watchdog-ms must be a multiple of 20 from 20 to 2540" in result.stderr


def test_a_long_watchdog_is_checked_against_the_watchdog_armed_not_the_default(tmp_path):
    # max_state_age 'auto' at a 200 ms watchdog is 180 ms: valid, so the run gets to the port
    result = cli("run", "--port", str(tmp_path / "no-such-port"), "--watchdog-ms", "200")
    assert result.returncode == 1, result.stderr
    assert "max_state_age" not in result.stderr and "no-such-port" in result.stderr


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["run", "--sim", "--duration", "0.1", "--log", "w/same.mcap", "--summary", "w/same.mcap"],
         "--log and --summary name the same file"),
        (["export", "w/kept.mcap", "--csv", "w/kept.mcap"], "LOG and --csv name the same file"),
        (["export", "w/kept.mcap", "--csv", "w/out.csv", "--summary", "w/out.csv"],
         "--csv and --summary name the same file"),
        (["run", "--sim", "--log", ""], "--log needs a file name"),
        (["export", "w/kept.mcap", "--csv", ""], "--csv needs a file name"),
    ],
)
def test_a_file_named_twice_or_no_file_name_exits_2_and_destroys_nothing(args, expected, tmp_path):
    (tmp_path / "w").mkdir()
    kept = tmp_path / "w" / "kept.mcap"
    write_synthetic_run(kept)
    before = kept.read_bytes()
    result = cli(*args, cwd=tmp_path)
    assert result.returncode == 2 and expected in one_line(result)
    assert kept.read_bytes() == before
    assert not (tmp_path / "w" / "same.mcap").exists()


def test_a_summary_that_cannot_be_written_keeps_the_runs_exit_code_and_its_report(tmp_path):
    # a safety stop (the literal stop condition runs away: a hold at ~4.6 s) whose summary file
    # cannot be written: exit 3 still, the summary table and the arm's state still printed
    result = subprocess.run(
        [sys.executable, "-m", "crane_hil", "run", "--sim", "--duration", "6", "--log",
         str(tmp_path / "run.mcap"), "--summary", "/dev/full"],
        capture_output=True, text=True, timeout=300,
        env={**__import__("os").environ, "CRANE_HIL_RESHAPING_STOP": "literal"},
    )
    assert result.returncode == 3, result.stderr
    assert "cannot write summary /dev/full" in result.stderr and "Traceback" not in result.stderr
    assert "arm held by the servos' position control" in result.stderr
    assert "max |L_meas_z|" in result.stdout or "L_meas" in result.stdout


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        # MuJoCo diverged (pre-load m g / k huge) and the plant stepped for ever, deaf to signals
        (["--dummy-stiffness", "1e-300"], "plant.dummy_stiffness = 1e-300: must be a number >= 0.03"),
        (["--dummy-stiffness", "0.01"], "plant.dummy_stiffness = 0.01: must be a number >= 0.03"),
    ],
)
def test_a_plant_that_cannot_be_simulated_is_refused_before_the_run(args, expected, tmp_path):
    result = cli("run", "--sim", "--duration", "0.5", *args, "--log", str(tmp_path / "x.mcap"),
                 cwd=tmp_path)
    assert result.returncode == 2 and expected in one_line(result)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("value", ["inf", "1e10", "nan", "0", "abc"])
def test_a_sensor_deadline_must_be_finite_and_bounded(value):
    # inf and 1e10 ended in an OverflowError traceback from Condition.wait; nan named the driver's
    # internal setup_timeout
    result = cli("ft", "read", "--port", "loop://", "--timeout", value)
    assert result.returncode == 2
    line = one_line(result)
    assert f"--timeout must be a finite number > 0 and <= 10 s, got '{value}'" in line
    assert "setup_timeout" not in line


def test_a_model_mass_scale_out_of_range_is_refused_before_the_run(tmp_path):
    # 1e300 made the model's terms NaN: a ValueError traceback from the simulated bus at torque on
    # and a recording without ticks
    config = tmp_path / "heavy.toml"
    config.write_text("[model]\nmass_scale = 1e300\n")
    result = cli("run", "--sim", "--config", str(config), "--duration", "0.2", "--log", "x.mcap",
                 cwd=tmp_path)
    assert result.returncode == 2
    assert one_line(result).endswith("model.mass_scale = 1e+300: must be a number >= 0.1 and <= 10")
    assert not (tmp_path / "x.mcap").exists()


def test_a_non_finite_first_command_is_a_safety_stop_with_torque_off(monkeypatch):
    session = sim_session(load_config(None, env={}))
    experiment = ClampExperiment(session, 0.1)
    step = experiment.controller.step

    def nan_step(*args, **kwargs):
        return step(*args, **kwargs)._replace(tau=np.full(7, np.nan))

    monkeypatch.setattr(experiment.controller, "step", nan_step)
    with pytest.raises(SafetyFault, match=r"^non-finite command .* at t = 0.000 s"):
        experiment.run()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        # said "defaults: loop.period = 0.002 s is too long ... so the period must be below 0 s"
        (["--watchdog-ms", "20"],
         "--watchdog-ms 20: safety.max_state_age 'auto' is the Bus Watchdog less one 20 ms unit, 0 ms, "
         "and must exceed 2 periods (4 ms at loop.period = 0.002 s): give --max-state-age above 0.004 "
         "and below 0.02 s, or --watchdog-ms 40 or more"),
        (["--watchdog-ms", "20", "--period", "0.01"], "give --watchdog-ms 60 or more"),
    ],
)
def test_a_short_watchdog_names_the_options_that_would_work(args, expected, tmp_path):
    result = cli("run", "--port", str(tmp_path / "no-such-port"), *args)
    assert result.returncode == 2
    line = one_line(result)
    assert line.endswith(expected) and "defaults" not in line


@pytest.mark.parametrize("command", [["run", "--sim"], ["park", "status", "--port", "/dev/null"],
                                     ["sweep", "--grid", "plant.dummy_stiffness=1", "--out", "o"]])
@pytest.mark.parametrize(("name", "reason"), [("nope.toml", "No such file or directory"),
                                              ("adir", "Is a directory")])
def test_a_config_file_that_cannot_be_read_is_a_file_error_exit_1(command, name, reason, tmp_path):
    (tmp_path / "adir").mkdir()
    result = cli(*command, "--config", name, cwd=tmp_path)
    assert result.returncode == 1  # was 2, as for a bad value
    assert one_line(result).endswith(f"error: {name}: cannot read: {reason}")


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        # infinities said "must be > 0, got 'inf'"
        (["--sim", "--duration", "inf"], "--duration must be a finite number > 0, got 'inf'"),
        (["--sim", "--force-cap", "inf"], "--force-cap must be a finite number > 0, got 'inf'"),
        (["--sim", "--period", "nan"], "--period must be a finite number > 0, got 'nan'"),
        (["--sim", "--duration", "soon"], "--duration must be a finite number > 0, got 'soon'"),
        (["--port", "P", "--start-tolerance-deg", "inf"],
         "--start-tolerance-deg must be a finite number > 0 and <= 90 deg, got 'inf'"),
        # accepted, and a start 1e9 deg off the start posture was no check at all
        (["--port", "P", "--start-tolerance-deg", "1e9"],
         "--start-tolerance-deg must be a finite number > 0 and <= 90 deg, got '1e9'"),
    ],
)
def test_run_numbers_must_be_finite_and_bounded(args, expected, tmp_path):
    result = cli("run", *args, "--log", str(tmp_path / "x.mcap"), cwd=tmp_path)
    assert result.returncode == 2 and expected in one_line(result)


@pytest.mark.skipif(not Path("/proc/sys").is_dir(), reason="needs Linux's /proc/sys (not writable)")
@pytest.mark.parametrize(("option", "what"), [("--summary", "summary"), ("--log", "recording")])
def test_an_output_that_cannot_be_written_is_found_before_the_run(option, what, tmp_path):
    # a --summary on a read-only file system was found only after the whole run
    args = {"--log": str(tmp_path / "x.mcap"), option: "/proc/sys/crane/out"}
    result = cli("run", "--sim", "--duration", "4", *[a for kv in args.items() for a in kv], cwd=tmp_path)
    assert result.returncode == 1
    assert one_line(result).endswith(f"cannot write {what} /proc/sys/crane/out: the folder /proc/sys "
                                     "may not be written (permission)")
    assert not (tmp_path / "x.mcap").exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("log", [None, "given.mcap"])
def test_a_run_whose_port_does_not_open_leaves_no_recording(log, tmp_path):
    # a .mcap without a tick was left behind (one more in runs/ at every try)
    result = cli("run", "--port", str(tmp_path / "no-such-port"), *(["--log", log] if log else []),
                 cwd=tmp_path)
    assert result.returncode == 1
    assert "cannot open port" in one_line(result)
    assert not list(tmp_path.rglob("*.mcap")) and not list(tmp_path.rglob("*.json"))


@pytest.mark.parametrize("option", ["--summary", "--csv"])
def test_export_checks_its_output_before_printing_anything(option, logs, tmp_path):
    # export rec.mcap --summary adir printed the whole summary table, then failed
    (tmp_path / "adir").mkdir()
    result = cli("export", str(logs["whole"]), option, str(tmp_path / "adir"))
    assert result.returncode == 1 and result.stdout == ""
    what = {"--summary": "summary", "--csv": "CSV"}[option]
    assert one_line(result).endswith(f"cannot write {what} {tmp_path / 'adir'}: it is a folder")


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        # each "" was taken as the default (a folder, no log, no port, the default profile/host)
        (["emulate", "--no-rt", "--log", ""], "--log needs a file name, got ''"),
        (["plot", "x.mcap", "--out", ""], "--out needs a folder name, got ''"),
        (["sweep", "--grid", "plant.dummy_stiffness=1", "--out", ""], "--out needs a folder name, got ''"),
        (["bench", "--keep", ""], "--keep needs a folder name, got ''"),
        (["doctor", "--port", ""], "--port needs a device path, got ''"),
        (["ft", "read", "--port", "loop://", "--profile", ""], "--profile needs a profile name, got ''"),
        (["run", "--sim", "--live", "--live-host", ""], "--live-host needs an address, got ''"),
        (["run", "--port", "P", "--ft-port", " "], "--ft-port needs a device path, got ' '"),
    ],
)
def test_an_empty_value_is_refused_not_taken_as_the_default(args, expected, tmp_path):
    result = cli(*args, cwd=tmp_path)
    assert result.returncode == 2 and expected in one_line(result)
    assert result.stdout == "" and not list(tmp_path.iterdir())
