"""``crane-hil bench``: the safety fault matrix against the mocked bus, one row per fault."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from crane_hil.cli.help import exit_codes
from crane_hil.cli.values import given
from crane_hil.errors import ConfigError, CraneHilError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench",
        help="run the safety fault matrix against the simulated bus and the emulator",
        description="Inject each fault of the matrix, check detection time, reaction, final motor "
        "state and the recording; exit 0 only if every row meets its expectation. Simulated "
        "rows run in-process; emulator rows start crane-hil emulate --fault and crane-hil run "
        "--port as two processes.",
        epilog=exit_codes("1    at least one row did not meet its expectation"),
    )
    p.add_argument("--json", type=Path, dest="json_path", metavar="PATH",
                   help="also write the rows as a JSON list (default: not written)")
    p.add_argument("--only", nargs="+", metavar="FAULT",
                   help="run only these rows (default: every row; --list names them)")
    p.add_argument(
        "--backend",
        choices=("all", "sim", "emulator"),
        default="all",
        help="which rows to run (default all)",
    )
    p.add_argument("--keep", type=given("--keep", "a folder name", Path), metavar="DIR",
                   help="keep the recordings of every row in this folder (default: deleted)")
    p.add_argument("--list", action="store_true", help="list the rows and exit")
    p.set_defaults(func=run)


def _writable_folder(option: str, folder: Path) -> None:
    """CraneHilError (exit 1) unless a file can be created in ``folder`` (made if missing)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, probe = tempfile.mkstemp(dir=folder, prefix=".crane-hil-bench-")
        os.close(handle)
        os.unlink(probe)
    except FileExistsError:
        raise CraneHilError(f"{option} {folder}: a file is in the way of the folder") from None
    except OSError as exc:
        raise CraneHilError(f"{option} {folder}: cannot write there: {exc.strerror or exc}") from None


def _check_outputs(args: argparse.Namespace) -> None:
    """Before the matrix runs (minutes): the --json file and the --keep folder can be written."""
    if args.keep is not None:
        if args.keep.exists() and not args.keep.is_dir():
            raise CraneHilError(f"--keep {args.keep}: not a folder (the recordings go into a folder)")
        _writable_folder("--keep", args.keep)
    if args.json_path is not None:
        if args.json_path.is_dir():
            raise CraneHilError(f"--json {args.json_path}: a folder; give the name of a file")
        if args.json_path.exists():
            if not os.access(args.json_path, os.W_OK):
                raise CraneHilError(f"--json {args.json_path}: cannot write: permission denied")
        else:
            _writable_folder("--json", args.json_path.parent)


def _write_json(path: Path, rows: list) -> None:
    try:
        path.write_text(json.dumps([r.as_dict() for r in rows], indent=2) + "\n")
    except OSError as exc:
        raise CraneHilError(f"cannot write --json {path}: {exc.strerror or exc}") from None


def run(args: argparse.Namespace) -> int:
    from crane_hil import bench

    cases = bench.SIM_CASES + bench.EMULATOR_CASES
    if args.backend != "all":
        cases = tuple(c for c in cases if c.backend == args.backend)
    if args.only:
        known = {c.name for c in cases}
        unknown = [n for n in args.only if n not in known]
        if unknown:
            raise ConfigError(
                f"unknown fault row(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        cases = tuple(c for c in cases if c.name in args.only)
    if args.list:
        for c in cases:
            print(
                f"{c.name:<22} {c.backend:<8} expect {c.reaction:<10} within "
                f"{c.detect_within_s * 1e3:6.1f} ms: {c.what}"
            )
        return 0
    _check_outputs(args)
    rows = []
    for case in cases:
        row = bench.run_matrix((case,), args.keep)[0]
        rows.append(row)
        mark = "ok" if row.passed else "FAIL"
        print(f"  {case.name}: {mark}", file=sys.stderr, flush=True)
    print(bench.format_rows(rows))
    if args.json_path:
        _write_json(args.json_path, rows)
    failed = [r.fault for r in rows if not r.passed]
    print(f"{len(rows) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0
