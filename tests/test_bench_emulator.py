"""Every emulator row of the bench matrix is a test: the real drivers in one process,
`crane-hil emulate --fault` in another, the expectation written once in crane_hil.bench.emulator_rows.
Rows run stepped (deterministic) unless their fault is about wall time; those are marked realtime."""

import pytest

from crane_hil.bench.emulator_rows import EMULATOR_CASES, run_emulator_case


@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=pytest.mark.realtime) if c.realtime else c for c in EMULATOR_CASES],
    ids=[c.name for c in EMULATOR_CASES],
)
def test_emulator_fault_row_meets_its_expectation(case, tmp_path):
    row = run_emulator_case(case, tmp_path)
    assert row.passed, f"{case.name}: {row.failures} ({row.message})"
    # the ground truth, not the driver, says how the arm ended: a torque-off reaction (category
    # 0) leaves every motor without output; hold and release (category 2) leave every motor held
    # in a position mode (but one in hardware error: torque off), with under 1 N on the dummy
    # over the 3 s after the driver exited. One silent motor leaves the bus answering for the
    # others: the stop holds them, and the silent one, which still hears the bus, holds too
    assert len(row.motors) == 7
    if case.end_state == "limp":
        assert row.arm_after == "limp"
        assert all(not m["torque"] and m["current_A"] == 0.0 for m in row.motors)
    else:  # a motor in hardware error is left as its servo put it: torque off, no current
        healthy = [m for i, m in enumerate(row.motors) if i not in case.limp_joints]
        assert row.arm_after == "held" and all(m["operating_mode"] == 5 for m in healthy)
        assert all(m["torque"] and m["held"] for m in healthy)
        assert all(not row.motors[i]["torque"] and row.motors[i]["current_A"] == 0.0
                   for i in case.limp_joints)
        assert row.force_after_n < 1.0
    if case.name == "emu-disconnect":
        # the port was gone before the close: what stopped the motors was their Bus Watchdog,
        # and the driver's last line says so instead of claiming a zero current it never sent
        assert "did not confirm the stop" in row.message, row.message
