"""Every emulator row of the bench matrix is a test: the real drivers in one process,
`crane-hil emulate --fault` in another, the expectation written once in crane_hil.bench.emulator_rows."""

import pytest

from crane_hil.bench.emulator_rows import EMULATOR_CASES, run_emulator_case


@pytest.mark.parametrize("case", EMULATOR_CASES, ids=[c.name for c in EMULATOR_CASES])
def test_emulator_fault_row_meets_its_expectation(case, tmp_path):
    row = run_emulator_case(case, tmp_path)
    assert row.passed, f"{case.name}: {row.failures} ({row.message})"
    # the ground truth, not the driver, says every motor ended without output
    assert len(row.motors) == 7
    assert all(not m["torque"] and m["current_A"] == 0.0 for m in row.motors)
