"""``crane-hil plot LOG [LOG ...] [--out DIR]``: the article's Figs. 6, 7 and 8 as PNGs."""

from __future__ import annotations

import argparse

from crane_hil.cli.help import EXIT_CODES_RECORDING, Formatter
from crane_hil.cli.values import given
from crane_hil.recording.log import read_whole_log


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plot",
        help="draw the article's Figs. 6, 7 and 8 (PNG) from one recording, or overlay several",
        description="Draw the article's Fig. 6 (tracking error), Fig. 7 (estimated against "
        "measured momentum) and Fig. 8 (z position and contact force) as PNG files. With one "
        "recording the figures show that run; with several, every run is drawn in the same axes, "
        "one colour each, labelled by its controller or pattern (as the article compares "
        "patterns I and II in Fig. 6). The PNG paths are printed, one a line.",
        epilog=EXIT_CODES_RECORDING,
        formatter_class=Formatter,
    )
    parser.add_argument("logs", metavar="LOG", nargs="+", help="recording (.mcap) written by crane-hil run")
    parser.add_argument(
        "--out",
        type=given("--out", "a folder name"),
        metavar="DIR",
        help="folder for the PNGs (default: beside the first LOG, named after the logs: "
        "runs/a.mcap -> runs/a/; runs/a.mcap runs/b.mcap -> runs/a+b/)",
    )
    parser.add_argument(
        "--salvage",
        action="store_true",
        help="plot what precedes the cut of a truncated recording (its writer was "
        "killed) instead of refusing it",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # matplotlib takes half a second to import: every other command's start would pay it
    from crane_hil.recording import plot

    logs = [read_whole_log(path, salvage=args.salvage) for path in args.logs]
    for log in logs:
        if log.truncated:
            print(f"note: salvaged: {log.describe_cut()}")
    if len(logs) == 1:
        paths = plot.plot_log(logs[0], args.out or plot.default_out_dir(args.logs[0]))
    else:
        paths = plot.plot_overlay(logs, args.out or plot.default_overlay_dir(args.logs))
    for path in paths:
        print(path)
    return 0
