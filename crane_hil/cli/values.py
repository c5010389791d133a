"""argparse types for the numbers commands take, so every option says the same of a bad value:
what it must be (``--timeout must be a finite number > 0 and <= 10 s, got 'inf'``)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def positive(option: str, high: float | None = None, unit: str = "") -> Callable[[str], float]:
    """A finite number > 0 (and <= ``high`` when given); ``unit`` follows the bound in the error."""
    allowed = "a finite number > 0" + (f" and <= {high:g}" if high is not None else "")
    allowed += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0 and (high is None or value <= high)):
            raise argparse.ArgumentTypeError(f"{option} must be {allowed}, got {text!r}")
        return value

    return parse


def given(option: str, what: str, convert: Callable[[str], object] = str) -> Callable[[str], object]:
    """A value that is not empty (nor only blanks), passed to ``convert`` (e.g. ``Path``, which
    would make "" the current folder): an empty one is refused, not taken as the default."""

    def parse(text: str) -> object:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"{option} needs {what}, got {text!r}")
        return convert(text)

    return parse
