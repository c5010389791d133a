"""``crane-hil`` command line: one dispatcher, one module per command group.

Each module in :data:`COMMAND_MODULES` defines ``register(subparsers)``, which adds its sub-command(s)
and sets ``func`` (``func(args) -> int``) on the parser via ``set_defaults``. Errors a user can cause
are :class:`~crane_hil.errors.CraneHilError`: they print one line on stderr and exit with the error's
code (2 for configuration and usage); nothing a user types should end in a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from crane_hil import __version__
from crane_hil.cli.help import Formatter, exit_codes
from crane_hil.errors import CraneHilError

#: command modules, in the order ``--help`` lists them; a module that is not there yet is skipped
COMMAND_MODULES = (
    "crane_hil.cli.run_cmd",
    "crane_hil.cli.model_cmd",
    "crane_hil.cli.emulate_cmd",
    "crane_hil.cli.park_cmd",
    "crane_hil.cli.scan_cmd",
    "crane_hil.cli.ft_cmd",
    "crane_hil.cli.export_cmd",
    "crane_hil.cli.plot_cmd",
    "crane_hil.cli.bench_cmd",
    "crane_hil.cli.doctor_cmd",
    "crane_hil.cli.sweep_cmd",
)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (and exit code 2)."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="crane-hil",
        description="CRANE-X7 hardware-in-the-loop driver with momentum-regulation safety control.",
    )
    parser.add_argument("--version", action="version", version=f"crane-hil {__version__}")
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=OneLineParser
    )
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue
            raise
        module.register(subparsers)
    _finish_help(parser)
    return parser


def _finish_help(parser: argparse.ArgumentParser) -> None:
    """Every help page shows its defaults and ends with the exit codes: a command that does not
    set its own formatter or epilog gets the shared ones (:mod:`crane_hil.cli.help`)."""
    parser.formatter_class = Formatter
    if parser.epilog is None:
        parser.epilog = exit_codes()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases share a parser
                _finish_help(child)


def main(argv: list[str] | None = None) -> int:
    try:  # the command modules import Pinocchio and MuJoCo: a Ctrl-C may come that early
        parser = build_parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("crane-hil: interrupted", file=sys.stderr)
        return 130
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except CraneHilError as exc:
        print(f"crane-hil {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"crane-hil {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (crane-hil scan ... | head): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail
        return 141  # 128 + SIGPIPE, as the shell's own tools end


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
