"""`crane-hil bench` as a user runs it: a table, JSON rows, exit code 0 only if every row passes."""

import json
import subprocess
import sys


def bench(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", "bench", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_bench_rows_table_and_json(tmp_path):
    done = bench(
        "--only",
        "bus-dead",
        "sensor-saturated",
        "emu-hardware-error",
        "--json",
        "rows.json",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    rows = json.loads((tmp_path / "rows.json").read_text())
    assert [r["fault"] for r in rows] == ["bus-dead", "sensor-saturated", "emu-hardware-error"]
    for row in rows:
        assert row["passed"] and row["recording_intact"]
        assert {"fault", "injected_at_s", "detection_ms", "reaction", "motors", "arm_after",
                "force_after_n"} <= row.keys()
    assert "bus-dead" in done.stdout and "3 passed, 0 failed" in done.stdout


def test_bench_unknown_row_is_one_line_exit_2(tmp_path):
    done = bench("--only", "no-such-fault", cwd=tmp_path)
    assert done.returncode == 2
    assert "no-such-fault" in done.stderr and "bus-dead" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_bench_list_names_every_row(tmp_path):
    done = bench("--list", cwd=tmp_path)
    assert done.returncode == 0
    for name in ("bus-dead", "nan-state", "emu-disconnect", "emu-ft-frozen"):
        assert name in done.stdout
