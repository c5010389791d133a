"""Checks of the file paths a command is given, before it does any work: a name that is no file
name, two of a command's files that are one and the same (writing one would destroy the
other: a recording overwritten by its own summary or export), and an output that cannot be
written (a folder, a read-only file system, a folder without write permission)."""

from __future__ import annotations

import os
from pathlib import Path

from crane_hil.errors import ConfigError, CraneHilError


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


def writable(what: str, path: str | os.PathLike) -> None:
    """CraneHilError (a file error, exit 1) now, not after the work, when ``path`` cannot be
    written: it is a folder, or it (or the nearest folder above it that exists: the writers make
    the missing ones) may not be written. ``what`` names it in the error ("summary")."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise CraneHilError(f"cannot write {what} {path}: it is a folder")
    if path.exists():
        target, kind = path, "file"
    else:
        target = path.absolute().parent
        while not target.exists():
            target = target.parent
        if not target.is_dir():
            raise CraneHilError(f"cannot write {what} {path}: {target} is not a folder")
        kind = "folder"
    if os.access(target, os.W_OK | (os.X_OK if kind == "folder" else 0)):
        return
    try:
        read_only = bool(os.statvfs(target).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    why = "is on a read-only file system" if read_only else "may not be written (permission)"
    raise CraneHilError(f"cannot write {what} {path}: the {kind} {target} {why}")
