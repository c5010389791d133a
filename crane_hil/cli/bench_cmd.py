"""``crane-hil bench``: the safety fault matrix against the mocked bus, one row per fault."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from crane_hil.cli.help import exit_codes
from crane_hil.errors import ConfigError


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
    p.add_argument("--keep", type=Path, metavar="DIR",
                   help="keep the recordings of every row in this folder (default: deleted)")
    p.add_argument("--list", action="store_true", help="list the rows and exit")
    p.set_defaults(func=run)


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
    rows = []
    for case in cases:
        row = bench.run_matrix((case,), args.keep)[0]
        rows.append(row)
        mark = "ok" if row.passed else "FAIL"
        print(f"  {case.name}: {mark}", file=sys.stderr, flush=True)
    print(bench.format_rows(rows))
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps([r.as_dict() for r in rows], indent=2) + "\n")
    failed = [r.fault for r in rows if not r.passed]
    print(f"{len(rows) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0
