"""Checks on a real CRANE-X7 / DynPick. Skipped unless the ports are given:

    CRANE_HIL_HW_PORT=/dev/ttyUSB0 [CRANE_HIL_HW_FT_PORT=/dev/ttyUSB1] make test

They move nothing: torque stays off (the scan and a state read), so they are safe with the arm in
any posture. The clamping experiment on hardware is `crane-hil run --port ...`, run by a person
standing at the arm, not by a test.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

ARM_PORT = os.environ.get("CRANE_HIL_HW_PORT")
FT_PORT = os.environ.get("CRANE_HIL_HW_FT_PORT")

pytestmark = pytest.mark.hardware


def crane_hil(*args):
    return subprocess.run([sys.executable, "-m", "crane_hil", *args], capture_output=True,
                          text=True, timeout=60)


@pytest.mark.skipif(not ARM_PORT, reason="no CRANE-X7 attached (set CRANE_HIL_HW_PORT)")
def test_scan_finds_the_seven_arm_motors():
    done = crane_hil("scan", "--port", ARM_PORT)
    assert done.returncode == 0, done.stderr
    rows = {int(line.split()[0]): line for line in done.stdout.splitlines()
            if line.strip() and line.split()[0].isdigit()}
    assert set(range(2, 9)) <= rows.keys()
    assert "1120" in rows[3] and all("1020" in rows[i] for i in (2, 4, 5, 6, 7, 8))


@pytest.mark.skipif(not ARM_PORT, reason="no CRANE-X7 attached (set CRANE_HIL_HW_PORT)")
def test_driver_reads_a_state_with_torque_off():
    from crane_hil.transport.dynamixel.bus import DynamixelArmBus

    with DynamixelArmBus(ARM_PORT) as bus:
        state = bus.read_state()
    assert np.all(np.isfinite(state.q)) and np.all(np.abs(state.q) < np.pi)
    assert state.hardware_error == (0,) * 7


@pytest.mark.skipif(not FT_PORT, reason="no DynPick attached (set CRANE_HIL_HW_FT_PORT)")
def test_dynpick_answers_info_and_reads():
    info = crane_hil("ft", "info", "--port", FT_PORT)
    assert info.returncode == 0, info.stderr
    read = crane_hil("ft", "read", "--port", FT_PORT, "--n", "5")
    assert read.returncode == 0, read.stderr
