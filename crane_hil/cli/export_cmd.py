"""``crane-hil export LOG --csv OUT [--summary OUT.json]``: a recording as CSV and/or a summary."""

from __future__ import annotations

import argparse

from crane_hil.cli import paths
from crane_hil.cli.help import EXIT_CODES_RECORDING, Formatter
from crane_hil.errors import ConfigError
from crane_hil.recording import export, summary
from crane_hil.recording.log import read_whole_log


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="write a recording as CSV (one row per tick) and/or its run summary as JSON",
        description="Write a recording (.mcap) as one CSV table, one row per tick, SI units "
        "(--csv), and/or its run summary as JSON (--summary, which also prints the summary "
        "table). At least one of the two is needed. The columns are listed in docs/recording.md.",
        epilog=EXIT_CODES_RECORDING,
        formatter_class=Formatter,
    )
    parser.add_argument("log", metavar="LOG", help="recording (.mcap) written by crane-hil run")
    parser.add_argument("--csv", metavar="OUT", help="CSV file to write (default: none)")
    parser.add_argument(
        "--summary",
        metavar="OUT.json",
        help="summary JSON file to write; the summary table is printed too (default: none)",
    )
    parser.add_argument(
        "--salvage",
        action="store_true",
        help="export what precedes the cut of a truncated recording (its writer "
        "was killed) instead of refusing it",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    paths.file_name("--csv", args.csv)
    paths.file_name("--summary", args.summary)
    if not args.csv and not args.summary:
        raise ConfigError("nothing to do: give --csv OUT and/or --summary OUT.json")
    paths.distinct(("LOG", args.log), ("--csv", args.csv), ("--summary", args.summary))
    for what, path in (("CSV", args.csv), ("summary", args.summary)):  # now, not after the table
        if path:
            paths.writable(what, path)
    log = read_whole_log(args.log, salvage=args.salvage)
    if log.truncated:
        print(f"note: salvaged: {log.describe_cut()}")
    if args.csv:
        table = export.log_to_table(log)
        path = export.write_csv(table, args.csv)
        print(f"wrote {path} ({len(table['t'])} rows, {len(table)} columns)")
    if args.summary:
        result = summary.summarize(log)
        print(summary.format_summary(result))
        print(f"wrote {summary.write_summary_json(result, args.summary)}")
    return 0
