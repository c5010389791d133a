"""Value checks for configuration keys: each normalises a TOML value or raises :class:`Invalid`.

A check is a callable with an ``allowed`` text (what a valid value looks like, e.g. ``must be a
number > 0 and <= 0.1``). The loader puts that text into its one-line error; ``config/default.toml``
prints it beside the key.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np


class Invalid(Exception):
    """A value failed its check; the message is what is allowed."""


class Check:
    """``check(value) -> normalised value``; ``allowed`` says what passes."""

    def __init__(self, allowed: str, normalise: Callable[[Any], Any]) -> None:
        self.allowed = allowed
        self._normalise = normalise

    def __call__(self, value: Any) -> Any:
        if _beyond_64_bits(value):
            raise Invalid(f"out of range; {self.allowed}")
        result = self._normalise(value)
        if result is _REJECT:
            raise Invalid(self.allowed)
        return result


_REJECT = object()

#: integers beyond this cannot be a float (OverflowError) or a C integer (numpy, deque, sleep)
_INT_LIMIT = 2**63 - 1


def _beyond_64_bits(value: Any) -> bool:
    """An integer (or one in a list) that no key can take: TOML integers have no size limit."""
    if isinstance(value, list):
        return any(map(_beyond_64_bits, value))
    return isinstance(value, int) and not isinstance(value, bool) and abs(value) > _INT_LIMIT


def read_only(values: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A fresh read-only float array (broadcast to ``shape`` when given)."""
    array = np.asarray(values, dtype=float)
    array = np.array(np.broadcast_to(array, shape) if shape else array)
    array.setflags(write=False)
    return array


def is_number(value: Any) -> bool:
    """A finite int or float (not a bool); an int too large for a float is not one."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return not _beyond_64_bits(value) and math.isfinite(value)


def _bound_text(lo: float | None, lo_open: bool, hi: float | None) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"<= {hi:g}")
    return " and ".join(parts)


def _in_bounds(value: float, lo: float | None, lo_open: bool, hi: float | None) -> bool:
    if lo is not None and (value <= lo if lo_open else value < lo):
        return False
    return hi is None or value <= hi


def number(lo: float | None = None, lo_open: bool = False, hi: float | None = None) -> Check:
    """A finite number in [lo, hi] (``lo_open``: (lo, hi]); no bound where None."""
    bounds = _bound_text(lo, lo_open, hi)

    def normalise(value: Any) -> Any:
        if not is_number(value) or not _in_bounds(float(value), lo, lo_open, hi):
            return _REJECT
        return float(value)

    return Check(f"must be a number {bounds}" if bounds else "must be a number", normalise)


def per_axis(lo: float, lo_open: bool) -> Check:
    """One number for all six task axes (x, y, z, rx, ry, rz) or a list of six: read-only (6,)."""

    def normalise(value: Any) -> Any:
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) != 6:
            return _REJECT
        if not all(is_number(v) and _in_bounds(float(v), lo, lo_open, None) for v in items):
            return _REJECT
        return read_only([float(v) for v in items] if isinstance(value, list) else float(value), (6,))

    return Check(f"must be a number {_bound_text(lo, lo_open, None)} or a list of 6 such numbers", normalise)


def vector(length: int, unit: str) -> Check:
    """A list of ``length`` finite numbers: a tuple of floats."""

    def normalise(value: Any) -> Any:
        if not isinstance(value, list) or len(value) != length or not all(map(is_number, value)):
            return _REJECT
        return tuple(float(v) for v in value)

    return Check(f"must be a list of {length} numbers ({unit})", normalise)


def interval(unit: str) -> Check:
    """``[low, high]`` with low < high: a tuple of two floats."""

    def normalise(value: Any) -> Any:
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(map(is_number, value))
            or not value[0] < value[1]
        ):
            return _REJECT
        return (float(value[0]), float(value[1]))

    return Check(f"must be a list [low, high] of two numbers ({unit}) with low < high", normalise)


def choice(*options: str) -> Check:
    """One of the given strings."""

    def normalise(value: Any) -> Any:
        return value if isinstance(value, str) and value in options else _REJECT

    return Check("must be one of " + ", ".join(f'"{o}"' for o in options), normalise)


def _boolean(value: Any) -> Any:
    return value if isinstance(value, bool) else _REJECT


boolean = Check("must be true or false", _boolean)


def integer_at_least(lo: int) -> Check:
    def normalise(value: Any) -> Any:
        if not isinstance(value, int) or isinstance(value, bool) or value < lo:
            return _REJECT
        return value

    return Check(f"must be an integer >= {lo}", normalise)


def integer_between(lo: int, hi: int) -> Check:
    def normalise(value: Any) -> Any:
        if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
            return _REJECT
        return value

    return Check(f"must be an integer {lo}..{hi}", normalise)


def _posture_deg(value: Any) -> Any:
    if (
        not isinstance(value, list)
        or len(value) != 7
        or not all(is_number(v) and -360.0 <= v <= 360.0 for v in value)
    ):
        return _REJECT
    return read_only([float(v) for v in value])


posture_deg = Check("must be a list of 7 joint angles in degrees, each in [-360, 360]", _posture_deg)


def _number_or_auto(value: Any) -> Any:
    if value == "auto" and isinstance(value, str):
        return value
    return float(value) if is_number(value) and value >= 0 else _REJECT


number_or_auto = Check('must be a number >= 0 (N*s/m) or "auto"', _number_or_auto)


def _seconds_or_auto(value: Any) -> Any:
    if value == "auto" and isinstance(value, str):
        return value
    return float(value) if is_number(value) and value > 0 else _REJECT


seconds_or_auto = Check('must be a number of seconds > 0 or "auto"', _seconds_or_auto)


def show(value: Any) -> str:
    """A value the way TOML writes it, on one line."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, np.ndarray):
        return show(value.tolist())
    if isinstance(value, int) and _beyond_64_bits(value):
        digits = int(abs(value).bit_length() * math.log10(2)) + 1  # str() refuses > 4300 digits
        return f"{'-' if value < 0 else ''}<an integer of about {digits} digits>"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {show(v)}" for k, v in value.items()) + "}"
    return repr(value)
