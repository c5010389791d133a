"""Checks of the file paths a command is given, before it does any work: a name that is no file
name, and two of a command's files that are one and the same (writing one would destroy the
other: a recording overwritten by its own summary or export)."""

from __future__ import annotations

import os
from pathlib import Path

from crane_hil.errors import ConfigError


def file_name(option: str, path: str | os.PathLike | None) -> Path | None:
    """``path`` as a Path, or ConfigError if it names no file ("" or a folder-only path)."""
    if path is None:
        return None
    text = os.fspath(path)
    if text in ("", ".", "..") or text.endswith(os.sep):
        raise ConfigError(f"{option} needs a file name, got {text!r}")
    return Path(text)


def distinct(*named: tuple[str, str | os.PathLike | None]) -> None:
    """ConfigError if two of the files, given as (how the user named it, path) pairs such as
    ``("--log", args.log)``, are the same file; a None path is skipped."""
    seen: dict[Path, str] = {}
    for option, path in named:
        if path is None:
            continue
        where = Path(path).expanduser().resolve()
        if where in seen:
            raise ConfigError(
                f"{seen[where]} and {option} name the same file ({path}): writing one would "
                "destroy the other"
            )
        seen[where] = option
