"""Strict reading of profile TOML files: every error names the file, the key and what is allowed."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from crane_hil.errors import ProfileError
from crane_hil.resources import data_dir

_MISSING = object()


def profile_path(name: str, kind: str) -> Path:
    """Path of profile ``name`` (file stem) in ``firmware_profiles/``; lists the known ones if absent.

    ``kind`` is only used in the message ("motor", "arm", "sensor").
    """
    folder = data_dir("firmware_profiles")
    path = folder / f"{name}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in folder.glob("*.toml"))
        raise ProfileError(f"unknown {kind} profile {name!r}; known profiles: {', '.join(known)}")
    return path


def load_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read: {exc.strerror}") from None


def take(
    table: dict[str, Any],
    key: str,
    kind: type | tuple[type, ...],
    where: str,
    default: Any = _MISSING,
) -> Any:
    """Return ``table[key]`` checked against ``kind``; ``where`` is "file: section" for messages.

    Integers are accepted where floats are asked for; booleans never count as numbers.
    """
    if key not in table:
        if default is _MISSING:
            raise ProfileError(f"{where}: missing key {key!r}")
        return default
    value = table[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    ok = False if isinstance(value, bool) and bool not in kinds else isinstance(value, kinds)
    if not ok:
        names = " or ".join(k.__name__ for k in kinds)
        raise ProfileError(f"{where}: key {key!r} = {value!r} must be {names}")
    return value


def reject_unknown(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ProfileError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(allowed))}"
        )
