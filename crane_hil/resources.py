"""Locate the data folders (``sim/``, ``config/``, ``firmware_profiles/``).

In a checkout (editable install) they sit at the repository root; in a wheel they are copied into
``crane_hil/_data/``. ``CRANE_HIL_DATA_DIR`` overrides both (it must hold the three folders).
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_FOLDERS = ("sim", "config", "firmware_profiles")


def data_dir(folder: str) -> Path:
    """Return the directory of one data folder: ``sim``, ``config`` or ``firmware_profiles``."""
    if folder not in _FOLDERS:
        raise ValueError(f"unknown data folder {folder!r}; known: {', '.join(_FOLDERS)}")
    override = os.environ.get("CRANE_HIL_DATA_DIR")
    candidates = [Path(override) / folder] if override else []
    candidates += [_PACKAGE / "_data" / folder, _PACKAGE.parent / folder]
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"data folder {folder!r} not found; looked in: {', '.join(str(c) for c in candidates)}"
    )


def data_file(folder: str, name: str) -> Path:
    """Return the path of one file in a data folder (it must exist)."""
    path = data_dir(folder) / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    return path
