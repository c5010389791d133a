"""Load the run configuration: TOML read with ``tomllib``, validated into the frozen dataclasses of
:mod:`crane_hil.config.schema`.

Precedence, highest first: command line > environment > file > defaults.

- defaults: the schema (``config/default.toml`` is generated from it and holds the same values);
- file: ``load_config(path)``; ``path=None`` reads ``config/default.toml``. A file may set any
  subset; it must be UTF-8 text (a leading byte-order mark is skipped);
- environment: ``CRANE_HIL_<SECTION>_<KEY>``, e.g. ``CRANE_HIL_LOOP_PERIOD=0.004`` or
  ``CRANE_HIL_RESHAPING_FORCE_FILTER_HZ=10``. The value is parsed as a TOML value (``2000``,
  ``[1, 2, 3, 4, 5, 6]``, ``true``, ``"III"``); text that is not valid TOML is taken as a string, so
  ``CRANE_HIL_CONTROL_PATTERN=II`` works. Every other ``CRANE_HIL_*`` variable is an error (a
  misspelled section would otherwise be ignored), except the few the product reads that are not
  configuration keys, :data:`OTHER_VARIABLES`;
- command line: ``overrides={"control.pattern": "II", ...}`` with dotted keys and typed values
  (:func:`parse_assignment` turns ``"control.kp=3000"`` into one such pair).

A file that cannot be read (missing, a folder, no permission) raises
:class:`~crane_hil.errors.CraneHilError` (a file error, exit code 1). Every invalid value raises
:class:`~crane_hil.errors.ConfigError` with one line naming where it came
from (the file, ``environment CRANE_HIL_...`` or ``command line``), the dotted key, the value and
what is allowed, e.g. ``config/bad.toml: control.kp = -5.0: must be a number >= 0 or a list of 6
such numbers``. Unknown sections and keys are refused with the allowed ones listed.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from crane_hil.config.checks import Invalid, show
from crane_hil.config.schema import SECTIONS, BaselineConfig, Config, LoopConfig, checks
from crane_hil.control.params import observer_pole_radius, resolve_strategy
from crane_hil.errors import ConfigError, CraneHilError
from crane_hil.model.postures import joint_limits_deg
from crane_hil.resources import data_file

ENV_PREFIX = "CRANE_HIL_"
#: CRANE_HIL_* variables that are not configuration keys, and who reads them
OTHER_VARIABLES = {
    "CRANE_HIL_DATA_DIR": "crane_hil/resources.py: the folder of config/, sim/, firmware_profiles/",
    "CRANE_HIL_HW_PORT": "tests/test_hardware.py: the serial port of an attached CRANE-X7",
    "CRANE_HIL_HW_FT_PORT": "tests/test_hardware.py: the serial port of an attached DynPick",
}
AXES = ("x", "y", "z", "rx", "ry", "rz")
_CHECKS = {section: checks(section) for section in SECTIONS}
_BOM = "\ufeff"  # a UTF-8 byte-order mark some editors write; tomllib refuses it, we skip it
_RANK = {"defaults": 0, "file": 1, "environment": 2, "command line": 3}


def _unknown_key(where: str, section: str, key: str, value: Any) -> ConfigError:
    allowed = ", ".join(sorted(_CHECKS[section]))
    return ConfigError(
        f"{where}: {section}.{key} = {show(value)}: unknown key; allowed keys in [{section}]: {allowed}"
    )


def _unknown_section(where: str, section: str) -> ConfigError:
    return ConfigError(f"{where}: unknown section [{section}]; allowed sections: {', '.join(_CHECKS)}")


class _Layers:
    """Validated values with the source of each, applied in increasing precedence."""

    def __init__(self) -> None:
        self.values: dict[str, dict[str, Any]] = {s: {} for s in _CHECKS}
        self.sources: dict[str, tuple[str, str]] = {}

    def set(self, section: str, key: str, value: Any, where: str, kind: str) -> None:
        """Check and keep one value; ``kind`` "defaults" (``config/default.toml``) is not a source
        the user supplied, so only its errors name ``where``."""
        if section not in _CHECKS:
            raise _unknown_section(where, section)
        if key not in _CHECKS[section]:
            raise _unknown_key(where, section, key, value)
        try:
            self.values[section][key] = _CHECKS[section][key](value)
        except Invalid as exc:
            raise ConfigError(f"{where}: {section}.{key} = {show(value)}: {exc}") from None
        if kind != "defaults":
            self.sources[f"{section}.{key}"] = (kind, where)

    def blame(self, *keys: str) -> tuple[str, str]:
        """``(key, where)`` for an error that involves several keys: of the keys the user supplied,
        the one from the highest layer (the first of equals); the first key when none was given."""
        supplied = [k for k in keys if k in self.sources]
        if not supplied:
            return keys[0], "defaults"
        key = max(supplied, key=lambda k: _RANK[self.sources[k][0]])
        return key, self.sources[key][1]


def _read_file(layers: _Layers, path: Path, kind: str = "file") -> None:
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:  # missing, a folder, unreadable: a file error (exit 1), not bad values
        raise CraneHilError(f"{where}: cannot read: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{where}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
            "a config file must be UTF-8"
        ) from None
    table = _parse_toml(text.removeprefix(_BOM), where)
    for section, entries in table.items():
        if section not in _CHECKS:
            raise _unknown_section(where, section)
        if not isinstance(entries, dict):
            raise ConfigError(f"{where}: {section} = {show(entries)}: must be a table [{section}]")
        for key, value in entries.items():
            layers.set(section, key, value, where, kind)


def _too_many_digits(where: str) -> ConfigError:
    # tomllib's int() refuses more than 4300 digits with a ValueError that is not a TOMLDecodeError
    return ConfigError(f"{where}: an integer of more than 4300 digits: out of range")


def _parse_toml(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML: {exc}") from None
    except ValueError:
        raise _too_many_digits(where) from None


def _toml_value(text: str, where: str = "command line") -> Any:
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text
    except ValueError:
        raise _too_many_digits(where) from None


def _read_environment(layers: _Layers, env: Mapping[str, str]) -> None:
    for name in sorted(env):
        if not name.startswith(ENV_PREFIX):
            continue
        if name in OTHER_VARIABLES:
            continue
        section, _, key = name[len(ENV_PREFIX) :].lower().partition("_")
        where = f"environment {name}"
        if section not in _CHECKS:
            raise ConfigError(
                f"{where}: unknown section [{section}]; configuration variables are "
                f"CRANE_HIL_<SECTION>_<KEY> with <SECTION> one of {', '.join(s.upper() for s in _CHECKS)}; "
                f"the others are {', '.join(OTHER_VARIABLES)}"
            )
        layers.set(section, key, _toml_value(env[name], where), where, "environment")


def _read_overrides(layers: _Layers, overrides: Mapping[str, object]) -> None:
    for dotted, value in overrides.items():
        section, _, key = dotted.partition(".")
        if section not in _CHECKS or not key:
            raise ConfigError(
                f"command line: {dotted} = {show(value)}: unknown key; keys look "
                f"like section.key with section one of {', '.join(_CHECKS)}"
            )
        layers.set(section, key, value, "command line", "command line")


def parse_assignment(text: str) -> tuple[str, object]:
    """``"control.kp=3000"`` -> ``("control.kp", 3000)``; values parse as in the environment."""
    key, sep, value = text.partition("=")
    if not sep or "." not in key:
        raise ConfigError(f"command line: {text!r}: expected section.key=value, e.g. control.pattern=II")
    return key.strip(), _toml_value(value.strip())


def _check_observer(layers: _Layers, config: Config) -> None:
    control, period = config.control, config.loop.period
    for axis in range(6):
        k1, k2 = float(control.k1[axis]), float(control.k2[axis])
        radius = observer_pole_radius(k1, k2, period)
        if radius < 1.0 - 1e-12:
            continue
        key, value, other = (
            ("k1", k1, f"control.k2 = {k2!r}") if k1 <= 0 else ("k2", k2, f"control.k1 = {k1!r}")
        )
        bad = f"control.{key}"
        others = ("control.k1", "control.k2", "loop.period")
        _, where = layers.blame(bad) if bad in layers.sources else layers.blame(bad, *others)
        raise ConfigError(
            f"{where}: control.{key} = {value!r} (axis {AXES[axis]}, {other}): the observer's "
            f"discrete poles have |z| = {radius:.4f} at loop.period = {period!r} s; they must lie "
            "inside the unit circle (needs k1 > 0 and k2 > 0)"
        )


def _resolve_strategy(layers: _Layers) -> None:
    """control.pattern follows control.strategy (``--controller``), by precedence: a strategy from a
    higher layer than the pattern sets the pattern, a pattern from a higher layer resets the strategy
    to "auto" (its own), and both from the same layer must agree."""
    control = layers.values["control"]
    name = control.get("strategy", "auto")
    given = control.get("pattern")
    rank_s = _RANK[layers.sources.get("control.strategy", ("defaults", ""))[0]]
    rank_p = _RANK[layers.sources.get("control.pattern", ("defaults", ""))[0]]
    if name != "auto":
        pattern = resolve_strategy(name, "III").pattern
        if given is not None and given != pattern:
            if rank_p == rank_s:
                where_s = layers.sources["control.strategy"][1]
                where_p = layers.sources["control.pattern"][1]
                raise ConfigError(
                    f'{where_s}: control.strategy = "{name}" runs control.pattern = "{pattern}", '
                    f'but control.pattern = "{given}" ({where_p}): give one of them (pattern '
                    f'"{given}" is strategy "{resolve_strategy("auto", given).name}")'
                )
            if rank_p > rank_s:
                control["strategy"] = "auto"
            else:
                control["pattern"] = pattern
        else:
            control["pattern"] = pattern
    if resolve_strategy(control.get("strategy", "auto"), control.get("pattern", "III")).detector != (
        "residual"
    ):
        return
    period = layers.values["loop"].get("period", LoopConfig.period)
    gain = layers.values["baseline"].get("residual_gain", BaselineConfig.residual_gain)
    if gain * period >= 2.0:
        raise _across(
            layers,
            {
                "baseline.residual_gain": (gain, f"must be < 2 / loop.period = {2.0 / period:g} 1/s"),
                "loop.period": (period, f"must be < 2 / baseline.residual_gain = {2.0 / gain:g} s"),
            },
            "the residual's discrete pole",
        )


def _across(layers: _Layers, rules: Mapping[str, tuple[Any, str]], why: str = "") -> ConfigError:
    """The error of a rule between keys, said from the key the user supplied (:meth:`_Layers.blame`):
    ``rules`` maps each key to its value and what that value must be, given the others."""
    key, where = layers.blame(*rules)
    value, allowed = rules[key]
    return ConfigError(f"{where}: {key} = {show(value)}: {allowed}" + (f" ({why})" if why else ""))


def _check_start_posture(layers: _Layers, config: Config) -> None:
    """Every joint of the start posture inside its limits less the supervisor's margin (else the
    run stops at t = 0 for a joint at its limit)."""
    margin = config.safety.joint_limit_margin_deg
    posture = config.experiment.start_posture_deg
    for joint, (angle, (low, high)) in enumerate(zip(posture, joint_limits_deg(), strict=True), 1):
        if low + margin <= angle <= high - margin:
            continue
        allowed = f"{low + margin:.1f} .. {high - margin:.1f} deg"
        limits = f"J{joint}'s limits {low:.1f} .. {high:.1f} deg less {margin:g} deg"
        raise _across(
            layers,
            {
                "experiment.start_posture_deg": (
                    posture, f"J{joint} = {angle:g} deg must be within {allowed} ({limits})"
                ),
                "safety.joint_limit_margin_deg": (
                    margin,
                    f"leaves experiment.start_posture_deg's J{joint} = {angle:g} deg outside "
                    f"{allowed} ({limits}); the margin must be at most "
                    f"{max(0.0, min(angle - low, high - angle)):.1f} deg",
                ),
            },
        )


def _check_across_keys(layers: _Layers, config: Config) -> None:
    _check_observer(layers, config)
    _check_start_posture(layers, config)
    step, period = config.plant.timestep, config.loop.period
    if step > period:
        raise _across(
            layers,
            {
                "plant.timestep": (step, f"must be <= loop.period = {period!r} s"),
                "loop.period": (period, f"must be >= plant.timestep = {step!r} s"),
            },
        )
    low, high = config.safety.workspace_min_m, config.safety.workspace_max_m
    if not all(lo < hi for lo, hi in zip(low, high, strict=True)):
        raise _across(
            layers,
            {
                "safety.workspace_max_m": (
                    high,
                    f"must exceed safety.workspace_min_m = {show(low)} on every axis",
                ),
                "safety.workspace_min_m": (
                    low,
                    f"must be below safety.workspace_max_m = {show(high)} on every axis",
                ),
            },
        )


def load_config(
    path: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, object] | None = None,
) -> Config:
    """Defaults < file (``config/default.toml`` when ``path`` is None) < ``env`` < ``overrides``.

    ``env`` defaults to ``os.environ``; pass ``{}`` to ignore the environment.
    """
    layers = _Layers()
    if path is None:
        _read_file(layers, data_file("config", "default.toml"), "defaults")
    else:
        _read_file(layers, Path(path))
    _read_environment(layers, os.environ if env is None else env)
    _read_overrides(layers, overrides or {})
    _resolve_strategy(layers)
    sections = {name: cls(**layers.values[name]) for name, cls in SECTIONS.items()}
    config = Config(**sections, sources={k: w for k, (_, w) in layers.sources.items()})
    _check_across_keys(layers, config)
    return config
