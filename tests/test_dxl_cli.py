"""``crane-hil emulate`` and ``crane-hil scan`` as a user runs them (subprocesses)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

CLI = [sys.executable, "-m", "crane_hil"]


def test_scan_lists_the_emulated_arm_and_emulate_exits_130_on_ctrl_c():
    emu = subprocess.Popen(CLI + ["emulate"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        line = emu.stdout.readline()
        paths = json.loads(line)
        assert set(paths) >= {"arm"}
        scan = subprocess.run(CLI + ["scan", "--port", paths["arm"], "--ids", "0-12"],
                              capture_output=True, text=True, timeout=60)
        assert scan.returncode == 0, scan.stderr
        rows = [r.split() for r in scan.stdout.splitlines()[1:]]
        assert [int(r[0]) for r in rows] == [2, 3, 4, 5, 6, 7, 8]
        assert {int(r[0]): int(r[1]) for r in rows} == {2: 1020, 3: 1120, 4: 1020, 5: 1020,
                                                       6: 1020, 7: 1020, 8: 1020}
        assert all(r[-1] == "0x00" for r in rows)
    finally:
        emu.send_signal(signal.SIGINT)
        out, err = emu.communicate(timeout=20)
    assert emu.returncode == 130, err               # Ctrl-C, as the README lists it
    # one more JSON line when it stops: its reply latency (the scan's pings and reads)
    stopped = json.loads(out)
    assert stopped["stopped"] is True and stopped["replies"] > 0
    assert stopped["reply_latency_us"]["max"] >= stopped["reply_latency_us"]["p50"] > 0


def test_scan_bad_port_is_one_line_exit_1():
    result = subprocess.run(CLI + ["scan", "--port", "/dev/no-such-u2d2"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "/dev/no-such-u2d2" in result.stderr
    assert "Traceback" not in result.stderr


def test_emulate_bad_fault_is_exit_2_listing_forms():
    result = subprocess.run(CLI + ["emulate", "--fault", "melt:id=3"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "drop:id=3,at=2.5,count=5" in result.stderr


def test_emulate_refuses_bad_periods_and_faults_in_one_line_exit_2():
    """Found by an audit of bad input: --period inf / 1e9 killed the serving threads with a
    traceback; a fault on an ID the arm does not have, an infinite delay, a key given twice and
    at with tick were taken (and never fired, or fired at a time the user did not give)."""
    for args, message in [
        (["--period", "inf"], "--period inf: must be a number > 0 and <= 0.1 (as loop.period)"),
        (["--period", "1e9"], "--period 1e+09: must be a number > 0 and <= 0.1 (as loop.period)"),
        (["--dummy-stiffness", "nan"], "--dummy-stiffness nan: must be a number >= 0.03"),
        (["--fault", "drop:id=99,at=1"], "id=99 is no motor on the bus; IDs: 2, 3, 4, 5, 6, 7, 8"),
        (["--fault", "delay:ms=inf"], "a delay fault needs 0 < ms <= 10000"),
        (["--fault", "drop:at=1,at=2"], "'drop:at=1,at=2': at is given twice"),
        (["--fault", "drop:at=1,tick=2"], "give at or tick, not both"),
        (["--fault", "disconnect:at=1,id=3"], "disconnect takes no id (it takes at, tick)"),
        (["--baud", "0"], "--baud 0 is not a rate dynamixel-sdk accepts; allowed: 9600,"),
        # accepted, where run refuses a period below the physics step
        (["--period", "0.0005"], "--period 0.0005: must be >= plant.timestep = 0.001 s (as loop.period)"),
        (["--fault", "voltage:v=1e300,at=0.5"], "v=1e+300 is more than Present Input Voltage holds"),
        (["--fault", "drop:id=3,at=1,foo=2"], "unknown key 'foo'; drop takes id, count, at, tick"),
    ]:
        result = subprocess.run(CLI + ["emulate", "--no-rt", *args], capture_output=True, text=True,
                                timeout=60)
        assert result.returncode == 2, (args, result.stderr)
        assert result.stderr.count("\n") == 1 and message in result.stderr, result.stderr
        assert result.stdout == ""  # nothing was served
