"""Bench safety checks: the fault matrix against the mocked bus, one row per fault.

Each :class:`FaultCase` says what is injected, when, and what must follow: the supervisor's reaction,
the largest detection delay, and (always) every motor at zero current with torque off at the end,
with a readable recording that holds the fault and the last ticks before it. Rows run on the
simulated backend in-process (``backend="sim"``) or through the real Dynamixel driver against
``crane-hil emulate`` in a second process (``backend="emulator"``, see :mod:`crane_hil.bench.emulator_rows`).

The same cases are the test matrix (``tests/test_bench.py``): an expectation is written once, here.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from crane_hil.bench.cases import BenchRow, FaultCase, format_rows
from crane_hil.bench.emulator_rows import EMULATOR_CASES, run_emulator_case
from crane_hil.bench.sim_rows import SIM_CASES, run_sim_case

__all__ = ["EMULATOR_CASES", "SIM_CASES", "BenchRow", "FaultCase", "format_rows", "run_matrix"]


def run_matrix(cases: tuple[FaultCase, ...] | None = None, folder: Path | None = None) -> list[BenchRow]:
    """Run every case (simulated rows in-process, emulator rows through two processes)."""
    cases = cases if cases is not None else SIM_CASES + EMULATOR_CASES
    rows = []
    with tempfile.TemporaryDirectory(prefix="crane-hil-bench-") as tmp:
        work = Path(folder) if folder is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for case in cases:
            if case.backend == "sim":
                rows.append(run_sim_case(case, work))
            else:
                rows.append(run_emulator_case(case, work))
    return rows
