"""The sweep's grid: ``KEY=V1,V2,...`` or ``KEY=start:stop:n`` per config key, crossed with the
controllers and seeds into cells, each validated as a whole configuration before any cell runs.

Values parse like ``crane-hil run``'s environment variables (TOML values: ``0.7``, ``2``, ``"II"``,
``true``, ``[1, 2, 3, 4, 5, 6]``; text that is not TOML is a string); values are split on the
commas outside brackets and quotes. ``start:stop:n`` is ``n`` evenly spaced numbers from
``start`` to ``stop`` inclusive (``n >= 2``; integers when all of them are whole and the ends are
integers).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crane_hil.config import load_config, parse_assignment
from crane_hil.control.strategies import STRATEGIES
from crane_hil.errors import ConfigError
from crane_hil.runtime.session import safety_config

#: keys the sweep sets itself, so a --grid over them would be ambiguous
RESERVED = {
    "control.strategy": "--controllers",
    "control.pattern": "--controllers",
    "plant.seed": "--seeds",
    "experiment.duration": "--duration",
}


@dataclass(frozen=True)
class Cell:
    """One run of the sweep: the controller, the grid's values (key order as given), the seed and
    the complete validated configuration (``Config.to_dict()``), whose hash is the cell's key."""

    controller: str
    values: tuple[tuple[str, Any], ...]
    seed: int
    config: dict[str, dict[str, Any]]
    key: str


def config_key(config: dict[str, dict[str, Any]]) -> str:
    """A stable 16-hex-digit key of a complete configuration (every section and key)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _range(key: str, text: str) -> list[Any]:
    parts = text.split(":")
    try:
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ConfigError(
            f"--grid {key}={text}: a range is start:stop:n with numbers start, stop "
            "and an integer n >= 2, e.g. 0.05:0.25:5"
        ) from None
    if count < 2 or not (math.isfinite(start) and math.isfinite(stop)):
        raise ConfigError(f"--grid {key}={text}: a range needs finite ends and n >= 2")
    values = [start + (stop - start) * i / (count - 1) for i in range(count)]
    whole = all(p.strip().lstrip("+-").isdigit() for p in parts[:2])
    if whole and all(float(v).is_integer() for v in values):
        return [int(v) for v in values]
    return values


def _split_values(text: str) -> list[str]:
    """``'1,[2, 3],"a,b"'`` -> ``['1', '[2, 3]', '"a,b"']``: commas inside brackets or quotes stay."""
    items, depth, quote, start = [], 0, "", 0
    for i, char in enumerate(text):
        if quote:
            quote = "" if char == quote else quote
        elif char in "\"'":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth = max(depth - 1, 0)
        elif char == "," and depth == 0:
            items.append(text[start:i].strip())
            start = i + 1
    items.append(text[start:].strip())
    return items


def parse_grid_option(text: str) -> tuple[str, list[Any]]:
    """``"plant.dummy_stiffness=0.7,75"`` -> ``("plant.dummy_stiffness", [0.7, 75])``."""
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or "." not in key:
        raise ConfigError(
            f"--grid {text}: expected KEY=V1,V2,... or KEY=start:stop:n with KEY as "
            "section.key, e.g. plant.dummy_stiffness=0.7,75"
        )
    if key in RESERVED:
        raise ConfigError(f"--grid {key}: set by the sweep itself; use {RESERVED[key]}")
    rest = rest.strip()
    if not rest:
        raise ConfigError(f"--grid {key}=: no values; give V1,V2,... or start:stop:n")
    if rest.count(":") == 2 and "," not in rest and not rest.startswith(("[", '"')):
        return key, _range(key, rest)
    items = _split_values(rest)
    if any(not item for item in items):
        raise ConfigError(f"--grid {key}={rest}: an empty value between commas")
    return key, [parse_assignment(f"{key}={item}")[1] for item in items]


def parse_grid(options: list[str]) -> list[tuple[str, list[Any]]]:
    """All ``--grid`` options, in order; a key given twice is an error."""
    if not options:
        raise ConfigError(
            "no grid: give at least one --grid KEY=V1,V2,... (e.g. --grid plant.dummy_stiffness=0.7,75)"
        )
    grid = [parse_grid_option(text) for text in options]
    keys = [key for key, _ in grid]
    for key in keys:
        if keys.count(key) > 1:
            raise ConfigError(f"--grid {key}: given twice; put all its values in one --grid")
    return grid


def parse_controllers(text: str) -> list[str]:
    """``"none,article"`` -> ``["none", "article"]``; each must be a strategy name."""
    names = [name.strip() for name in text.split(",")]
    for name in names:
        if name not in STRATEGIES:
            raise ConfigError(f"--controllers: unknown controller {name!r}; known: {', '.join(STRATEGIES)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--controllers {text}: a controller is given twice")
    return names


def build_cells(
    grid: list[tuple[str, list[Any]]],
    controllers: list[str],
    seeds: int,
    duration: float | None,
    config_path: Path | None = None,
) -> list[Cell]:
    """Every (controller, grid point, seed) as a validated :class:`Cell`; a ConfigError names the
    first value the configuration, or the run's start (:func:`safety_config`), refuses. The
    environment (``CRANE_HIL_*``) and ``config_path`` apply as in ``crane-hil run``; the cell's key
    covers the result."""
    cells = []
    keys = [key for key, _ in grid]
    for controller in controllers:
        for point in itertools.product(*(values for _, values in grid)):
            for seed in range(seeds):
                overrides: dict[str, Any] = dict(zip(keys, point, strict=True))
                overrides["control.strategy"] = controller
                overrides["plant.seed"] = seed
                if duration is not None:
                    overrides["experiment.duration"] = duration
                try:
                    cfg = load_config(config_path, overrides=overrides)
                    safety_config(cfg)  # the checks a run makes as it starts (max_state_age vs period)
                    config = cfg.to_dict()
                except ConfigError as exc:
                    raise ConfigError(f"--grid: {exc}") from None
                cells.append(
                    Cell(controller, tuple(zip(keys, point, strict=True)), seed, config, config_key(config))
                )
    return cells


def overrides_of(config: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A complete configuration as dotted overrides, to rebuild it anywhere with ``load_config``."""
    return {
        f"{section}.{key}": value for section, entries in config.items() for key, value in entries.items()
    }
