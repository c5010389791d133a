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


def test_unusable_output_paths_are_one_line_exit_1_before_any_row(tmp_path):
    """Found by an audit of bad input: a folder as --json gave a traceback after the whole matrix,
    an existing file as --keep a FileExistsError."""
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    for args, message in [
        (["--json", "folder"], "--json folder: a folder; give the name of a file"),
        (["--json", "file/rows.json"], "--json file: a file is in the way of the folder"),
        (["--keep", "file"], "--keep file: not a folder (the recordings go into a folder)"),
        (["--keep", "file/runs"], "--keep file/runs: cannot write there: Not a directory"),
    ]:
        done = bench("--only", "bus-dead", *args, cwd=tmp_path)
        assert done.returncode == 1, done.stderr
        assert done.stderr.strip() == f"crane-hil bench: error: {message}", done.stderr
        assert "bus-dead" not in done.stdout  # nothing ran
    assert (tmp_path / "file").read_text() == "x"


def test_a_json_file_that_cannot_be_written_is_one_line_exit_1(tmp_path):
    done = bench("--only", "bus-dead", "--json", "/dev/full", cwd=tmp_path)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        "crane-hil bench: error: cannot write --json /dev/full: No space left on device"
    )
    assert "bus-dead" in done.stdout  # the table is printed before the file is written
