"""Bad configuration through `crane-hil run` as a user types it: exit 2, one line, no traceback."""

import subprocess
import sys

import pytest

BAD = {
    "unknown key": ("[control]\nkpp = 5.0\n", "control.kpp"),
    "unknown section": ("[contrl]\nkp = 5.0\n", "contrl"),
    "wrong type": ('[control]\nkp = "high"\n', "control.kp"),
    "negative gain": ("[control]\nkd = -25.0\n", "control.kd"),
    "mu not positive": ("[control]\nmu = 0.0\n", "control.mu"),
    "period not positive": ("[loop]\nperiod = -0.002\n", "loop.period"),
    "unstable observer": ("[control]\nk2 = 0.0\n", "control.k2"),
    "bad pattern": ('[control]\npattern = "IV"\n', "control.pattern"),
    "not toml": ("[control\nkp = 1\n", "bad.toml"),
}


def run(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=60,
    )


@pytest.mark.parametrize("name", BAD)
def test_bad_config_file_is_one_line_exit_2(name, tmp_path):
    text, key = BAD[name]
    (tmp_path / "bad.toml").write_text(text)
    done = run("run", "--sim", "--config", "bad.toml", cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "bad.toml" in lines[0] and key in lines[0]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "runs").exists()  # nothing is left behind for a rejected run


def test_bad_environment_value_names_the_variable(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", "run", "--sim"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"CRANE_HIL_LOOP_PERIOD": "0", "PATH": "/usr/bin:/bin"},
    )
    assert done.returncode == 2
    assert "CRANE_HIL_LOOP_PERIOD" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize(
    "args",
    [["--period", "-1"], ["--pattern", "IV"], ["--duration", "x"]],
)
def test_bad_command_line_is_one_line_exit_2(args, tmp_path):
    done = run("run", "--sim", *args, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr


def test_missing_port_names_it(tmp_path):
    done = run("run", "--port", "/dev/ttyUSB9", cwd=tmp_path)
    assert done.returncode == 1
    assert "/dev/ttyUSB9" in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
