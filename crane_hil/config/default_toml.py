"""``config/default.toml`` written from the schema: every key with its default, what it accepts, why.

    python -m crane_hil.config.default_toml           # rewrite config/default.toml
    python -m crane_hil.config.default_toml --check   # exit 1 if it is stale

The file is documentation of :mod:`crane_hil.config.schema`; ``tests/test_config.py`` fails while it
differs from :func:`render`.
"""

from __future__ import annotations

import sys
import textwrap
from dataclasses import MISSING, fields

from crane_hil.config.checks import show
from crane_hil.config.schema import SECTIONS, plain
from crane_hil.resources import data_file

WIDTH = 110
COMMENT_COLUMN = 32

HEADER = """\
# crane-hil run configuration: every key with its default, what it accepts and why.
# GENERATED from crane_hil/config/schema.py by `python -m crane_hil.config.default_toml`: edit the schema
# and regenerate (a test fails while this file is stale).
# Precedence, highest first: command line > environment (CRANE_HIL_<SECTION>_<KEY>) > this file > the
# built-in defaults (the same values). Units are SI unless a key says so.
"""


def _comment_lines(text: str, indent: int) -> list[str]:
    width = WIDTH - indent - 2
    return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False) or [""]


def render() -> str:
    """The text of ``config/default.toml``."""
    out = [HEADER]
    for name, cls in SECTIONS.items():
        out.append(f"\n[{name}]\n")
        out.extend(f"# {line}\n" for line in _comment_lines(cls.__doc__ or "", 0))
        for f in fields(cls):
            check, doc = f.metadata["check"], f.metadata["doc"]
            value = plain(f.default if f.default is not MISSING else f.default_factory())
            if f.metadata.get("per_axis") and len(set(value)) == 1:
                value = value[0]  # one number for all six axes, as a file would write it
            assignment = f"{f.name} = {show(value)}"
            column = max(COMMENT_COLUMN, len(assignment) + 2)
            lines = _comment_lines(f"{doc}; {check.allowed}", column)
            out.append(f"{assignment.ljust(column)}# {lines[0]}\n")
            out.extend(f"{'':{column}}# {line}\n" for line in lines[1:])
    return "".join(out)


def main(argv: list[str]) -> int:
    path = data_file("config", "default.toml")
    text = render()
    if "--check" in argv:
        current = path.read_text(encoding="utf-8") if path.exists() else ""
        if current != text:
            print(f"{path} is stale: run python -m crane_hil.config.default_toml", file=sys.stderr)
            return 1
        return 0
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
