"""Help pages as a user reads them: plain text, every default shown, the exit codes listed.

The rules are checked on every command the dispatcher registers, so a new command is held to them.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import numpy as np
import pytest

from crane_hil.cli import build_parser
from crane_hil.config import load_config

RST = re.compile(r"``|:(class|func|mod|data|meth):`")


def _pages(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()):
    yield words, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _pages(child, (*words, name))


PAGES = list(_pages(build_parser()))


def _in_required_group(parser: argparse.ArgumentParser, action: argparse.Action) -> bool:
    return any(
        group.required and action in group._group_actions for group in parser._mutually_exclusive_groups
    )


@pytest.mark.parametrize("words, parser", PAGES, ids=[" ".join(w) or "crane-hil" for w, _ in PAGES])
def test_every_page_is_plain_text_with_defaults_and_exit_codes(words, parser):
    if words:
        assert parser.description, "a description says what the command does"
        assert not RST.search(parser.description), parser.description
    assert "exit codes:" in (parser.epilog or "")
    formatter = parser._get_formatter()
    for action in parser._actions:
        takes_value = action.option_strings and action.nargs != 0
        if not takes_value or action.required or _in_required_group(parser, action):
            continue
        shown = formatter._get_help_string(action)
        assert "default" in shown, f"{' '.join(words)} {action.option_strings[0]}: {shown!r}"


@pytest.mark.parametrize("words", [w for w, _ in PAGES], ids=[" ".join(w) or "-" for w, _ in PAGES])
def test_help_exits_0_and_lists_exit_codes(words):
    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", *words, "--help"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "exit codes:" in done.stdout and "130" in done.stdout
    assert not RST.search(done.stdout)


def _help_text(*words: str) -> str:
    return subprocess.run(
        [sys.executable, "-m", "crane_hil", *words, "--help"], capture_output=True, text=True, timeout=120
    ).stdout


def test_run_help_shows_the_configured_defaults():
    (run,) = [parser for words, parser in PAGES if words == ("run",)]
    helps = {action.option_strings[0]: action.help for action in run._actions if action.option_strings}
    cfg = load_config(None)
    for option, value in (
        ("--duration", cfg.experiment.duration),
        ("--period", cfg.loop.period),
        ("--l-index", cfg.control.l_index),
        ("--force-cap", cfg.safety.force_cap),
        ("--dummy-stiffness", cfg.plant.dummy_stiffness),
        ("--pattern", cfg.control.pattern),
    ):
        expected = value if isinstance(value, str) else f"{float(np.ravel(value)[0]):g}"
        shown = re.search(r"\(default ([^;,) ]+)", helps[option])
        assert shown and shown.group(1) == expected, (option, helps[option], expected)
    text = " ".join(_help_text("run").split())
    assert "3 a safety stop" in text and "143 terminated" in text


def test_emulate_help_explains_its_json_line_and_how_to_stop_it():
    text = " ".join(_help_text("emulate").split())
    assert '{"arm": "/dev/pts/N", "ft": "/dev/pts/M"}' in text
    assert "Ctrl-C (exit 130)" in text and "SIGTERM (exit 143)" in text


def test_export_help_promises_the_table_only_with_summary():
    text = " ".join(_help_text("export").split())
    assert "--summary, which also prints the summary table" in text
