"""What every ``crane-hil`` help page shares: a formatter that shows defaults, and exit-code epilogs.

Not a command (it is not in ``COMMAND_MODULES``): the command modules import it.
"""

from __future__ import annotations

import argparse
import textwrap


class Formatter(argparse.HelpFormatter):
    """Help pages for every command: descriptions and epilogs are filled paragraph by paragraph
    (a blank line separates paragraphs), except paragraphs with an indented line (tables such as
    the exit codes), which keep their lines. Appends
    ``(default: X)`` to an option's help when it has a default worth showing and its text does not
    already state one."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        paragraphs = []
        for paragraph in text.strip("\n").split("\n\n"):
            lines = paragraph.splitlines()
            if any(line.startswith(" ") for line in lines):
                paragraphs.append("\n".join(indent + line for line in lines))
            else:
                paragraphs.append(
                    textwrap.fill(" ".join(lines), width, initial_indent=indent, subsequent_indent=indent)
                )
        return "\n\n".join(paragraphs)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default in (None, False, argparse.SUPPRESS)
            or (isinstance(default, list) and not default)
        ):
            return text
        return f"{text} (default: %(default)s)"


def exit_codes(*extra: str) -> str:
    """An epilog listing the exit codes: the common ones plus ``extra`` lines (``"3  ..."``)."""
    lines = [
        "0    done",
        "1    a device, port or file error (one line on stderr says which)",
        "2    bad input: an unknown option, a value out of range, a bad configuration",
        "130  interrupted (Ctrl-C)",
        *extra,
    ]
    lines.sort(key=lambda line: int(line.split()[0]))
    return "\n".join(["exit codes:", *(f"  {line}" for line in lines)])


#: commands that read a recording
EXIT_CODES_RECORDING = exit_codes().replace(
    "a device, port or file error (one line on stderr says which)",
    "the recording is missing, not MCAP, truncated (see --salvage) or holds no ticks; an output\n"
    "       file cannot be written",
)
