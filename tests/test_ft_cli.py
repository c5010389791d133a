"""``crane-hil ft read`` / ``ft info`` as a user runs them, against the emulators."""

from __future__ import annotations

import subprocess
import sys
import uuid

import numpy as np
import pytest
from waits import REPLY_WAIT_S

from crane_hil.cli import main
from crane_hil.emulator.dynpick_can import DynPickCanEmulator
from crane_hil.emulator.dynpick_serial import DynPickSerialEmulator

#: the emulators answer from a thread of this process: a functional read waits as long as a late
#: record can take (tests/waits.py) instead of the CLI's 50 ms default
WAIT = ["--timeout", str(REPLY_WAIT_S)]

SENSITIVITY = [25.0, 25.0, 25.0, 1650.0, 1650.0, 1650.0]
OFFSETS = [8342, 8230, 8055, 8134, 8192, 8436]  # KobeKosen's measured no-load offsets


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", *args], capture_output=True, text=True, timeout=60
    )


@pytest.fixture
def load():
    return np.zeros(6)


@pytest.fixture
def emulator(load):
    emu = DynPickSerialEmulator(
        lambda: load, noise_counts=0.0, offset_counts=OFFSETS, sensitivity=SENSITIVITY
    )
    emu.start()
    yield emu
    emu.stop()


def _rows(stdout: str) -> np.ndarray:
    lines = [line for line in stdout.splitlines() if not line.startswith("#")]
    return np.array([[float(v) for v in line.split()[:7]] for line in lines]), lines


def test_ft_read_prints_tared_samples(emulator, load):
    result = _run("ft", "read", "--port", emulator.path, "--n", "4", "--tare", "20", *WAIT)
    assert result.returncode == 0, result.stderr
    rows, lines = _rows(result.stdout)
    assert rows.shape == (4, 7)
    assert rows[0, 0] == 0.0 and np.all(np.diff(rows[:, 0]) >= 0)
    assert np.all(np.abs(rows[:, 1:]) < 1e-3)
    assert all(line.endswith("-") for line in lines)
    assert result.stdout.startswith("# t[s]")


def test_ft_read_without_tare_shows_the_load_and_saturation(emulator, load):
    load[:] = [0.0, 0.0, -8.0, 0.0, 0.0, 0.0]
    emulator.element.offset[:] = 8192  # nominal zero, so the untared reading is the load
    emulator.inject("saturate", axis=3, level="high")
    result = _run(
        "ft", "read", "--port", emulator.path, "--n", "3", "--tare", "0", "--mode", "stream", *WAIT
    )
    assert result.returncode == 0, result.stderr
    rows, lines = _rows(result.stdout)
    assert rows[:, 3] == pytest.approx(-8.0, abs=1 / 25.0)
    assert all(line.endswith("Mx") for line in lines)


def test_ft_info_reports_version_sensitivities_and_raw_zero(emulator):
    result = _run("ft", "info", "--port", emulator.path, "--samples", "10", *WAIT)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "version: DynPick WEF-6A200-4-RCD" in out
    assert "sensitivity: Fx 25.000 Fy 25.000 Fz 25.000 LSB/N; Mx 1650.000" in out
    assert "sensitivity source: sensor (p command)" in out
    zero_line = next(line for line in out.splitlines() if line.startswith("raw zero ("))
    assert [float(v) for v in zero_line.split()[7::2]] == pytest.approx(OFFSETS)


def test_ft_info_says_when_the_profile_placeholder_is_used(load):
    with DynPickSerialEmulator(lambda: load, sensitivities_reply=False) as emu:
        result = _run("ft", "info", "--port", emu.path, "--samples", "5", *WAIT)
    assert result.returncode == 0, result.stderr
    assert "sensitivity source: profile dynpick_wef6a200" in result.stdout
    assert "PLACEHOLDER" in result.stdout


def test_bad_port_is_one_line_naming_it():
    result = _run("ft", "read", "--port", "/dev/crane-no-such-tty")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "/dev/crane-no-such-tty" in result.stderr
    assert "Traceback" not in result.stderr


def test_silent_sensor_is_one_line(emulator):
    emulator.inject("silent")
    result = _run("ft", "read", "--port", emulator.path, "--timeout", "0.05")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and emulator.path in result.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["ft", "read"],
        ["ft", "read", "--port", "/dev/null", "--n", "0"],
        ["ft", "read", "--port", "/dev/null", "--baud", "1234"],
        ["ft", "read", "--port", "/dev/null", "--can", "virtual:x"],
        ["ft", "read", "--can", "can0"],
        ["ft", "info", "--can", "virtual:x", "--baud", "115200"],
        ["ft", "read", "--port", "/dev/null", "--n", "many"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(args):
    result = _run(*args)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def test_ft_read_and_info_over_can(load, capsys):
    # python-can's virtual bus is in-process only, so the CLI runs in this process here
    with DynPickCanEmulator(lambda: load, channel=uuid.uuid4().hex, noise_counts=0.0) as emu:
        assert main(["ft", "read", "--can", emu.channel_spec, "--n", "3", "--tare", "10", *WAIT]) == 0
        rows, _ = _rows(capsys.readouterr().out)
        assert rows.shape == (3, 7) and np.all(np.abs(rows[:, 1:]) < 1e-3)
        assert main(["ft", "info", "--can", emu.channel_spec, "--samples", "5", *WAIT]) == 0
        out = capsys.readouterr().out
        assert f"bus: {emu.channel_spec}" in out and "PLACEHOLDER" in out
