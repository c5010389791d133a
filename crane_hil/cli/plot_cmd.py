"""``crane-hil plot LOG [--out DIR]``: the article's Figs. 6, 7 and 8 from a recording, as PNGs."""

from __future__ import annotations

import argparse

from crane_hil.recording import plot
from crane_hil.recording.log import read_log


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plot",
        help="draw tracking error, momentum and z position/force figures (PNG) from a recording",
        description="Draw the article's Figs. 6 (tracking error), 7 (estimated vs measured "
        "momentum) and 8 (z position and contact force) from a recording, as PNG files.",
    )
    parser.add_argument("log", metavar="LOG", help="recording (.mcap) written by crane-hil run")
    parser.add_argument(
        "--out", metavar="DIR",
        help="folder for the PNGs (default: next to LOG, named after it: runs/a.mcap -> runs/a/)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    log = read_log(args.log)
    if log.truncated:
        print(f"note: {args.log} has no footer (its writer was stopped); read up to its last flush")
    out_dir = args.out or plot.default_out_dir(args.log)
    for path in plot.plot_log(log, out_dir):
        print(path)
    return 0
