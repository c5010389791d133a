"""The run configuration: TOML read with ``tomllib``, validated into frozen dataclasses.

Precedence, highest first: command line > environment > file > defaults.

- defaults: the dataclass defaults below (``config/default.toml`` lists the same values with
comments);
- file: ``load_config(path)``; ``path=None`` reads ``config/default.toml``. A file may set any
subset;
- environment: ``CRANE_HIL_<SECTION>_<KEY>``, e.g. ``CRANE_HIL_LOOP_PERIOD=0.004`` or
  ``CRANE_HIL_RESHAPING_FORCE_FILTER_HZ=10``. The value is parsed as a TOML value (``2000``,
  ``[1, 2, 3, 4, 5, 6]``, ``true``, ``"III"``); text that is not valid TOML is taken as a string, so
  ``CRANE_HIL_CONTROL_PATTERN=II`` works. Variables whose <SECTION> is not a section here (such as
  ``CRANE_HIL_DATA_DIR``) are ignored; an unknown key in a known section is an error;
- command line: ``overrides={"control.pattern": "II", ...}`` with dotted keys and typed values
  (:func:`parse_assignment` turns ``"control.kp=3000"`` into one such pair).

Every invalid value raises :class:`~crane_hil.errors.ConfigError` with one line naming where it came
from (the file, ``environment CRANE_HIL_...`` or ``command line``), the dotted key, the value and
what is allowed, e.g. ``config/bad.toml: control.kp = -5.0: must be a number >= 0 or a list of 6
such numbers``. Per-axis gains (ΣKp, ΣKd, ΣK1, ΣK2, L_index: x, y, z, rx, ry, rz) are read-only
numpy arrays (6,).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from crane_hil.control.injury import BETA1_DEFAULT, BETA2_DEFAULT
from crane_hil.control.observer import FORMS, discrete_poles
from crane_hil.control.strategies import STRATEGIES, resolve_strategy
from crane_hil.errors import ConfigError
from crane_hil.resources import data_file

ENV_PREFIX = "CRANE_HIL_"
AXES = ("x", "y", "z", "rx", "ry", "rz")


def _axes(value: float | list[float]) -> np.ndarray:
    array = np.array(np.broadcast_to(np.asarray(value, dtype=float), (6,)))
    array.setflags(write=False)
    return array


def _posture(values: list[float]) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class LoopConfig:
    """[loop] period: control period, s."""

    period: float = 0.002


@dataclass(frozen=True, eq=False)
class ControlConfig:
    """[control]: pattern "I" | "II" | "III"; per-axis ΣKp (1/s²), ΣKd (1/s), ΣK1 (1/s²), ΣK2 (1/s),
    L_index (N*s) as (6,) arrays; μ of [21]; observer form "article" [14] | "earlier" [25];
    momentum_derivative_filter_hz: low-pass on d/dt(Jᵀ L_ref), Hz, 0 = off.
    external_momentum: "joint-impulse" | "literal": how L̂_ext enters Jᵀ L_ref (control/controller.py).
    strategy: "auto" (the pattern's own) or a name of control/strategies.py; after loading, pattern
    is the one the strategy runs.
    """

    pattern: str = "III"
    kp: np.ndarray = field(default_factory=lambda: _axes(2000.0))
    kd: np.ndarray = field(default_factory=lambda: _axes(25.0))
    k1: np.ndarray = field(default_factory=lambda: _axes(49.0))
    k2: np.ndarray = field(default_factory=lambda: _axes(14.0))
    l_index: np.ndarray = field(default_factory=lambda: _axes(10.0))
    mu: float = 0.01
    observer: str = "article"
    momentum_derivative_filter_hz: float = 0.0
    external_momentum: str = "joint-impulse"
    strategy: str = "auto"


@dataclass(frozen=True)
class BaselineConfig:
    """[baseline]: gains of the baseline strategies (control/strategies.py, not in the article).

    residual_gain: K_O of the momentum residual, 1/s; residual_threshold: on any joint's |r|, N*m;
    force_threshold: on the sensor's |F|, N; retreat_distance (m) and retreat_speed (m/s) of the
    residual reflex.
    """

    residual_gain: float = 50.0
    residual_threshold: float = 0.6
    force_threshold: float = 5.0
    retreat_distance: float = 0.03
    retreat_speed: float = 0.1


@dataclass(frozen=True)
class ReshapingConfig:
    """[reshaping]: stop "force-gate" | "literal"; force_filter_hz (Hz); hysteresis_n (N);
    max_speed (m/s) and max_angular_speed (rad/s): caps on the retreat (not in the article)."""

    stop: str = "force-gate"
    force_filter_hz: float = 5.0
    hysteresis_n: float = 0.5
    max_speed: float = 0.25
    max_angular_speed: float = 0.5


@dataclass(frozen=True)
class SafetyConfig:
    """[safety]: the force cap beside the momentum limit and the supervisor's main thresholds.

    force_cap: N, 0 = off; an axis whose contact force exceeds it retreats like one over L_index.
    force_cap_source: "measured" (sensor), "estimated" (F̂) or "auto" (measured when a sensor is
    read, else estimated). The remaining keys feed :class:`crane_hil.runtime.supervisor.SupervisorConfig`.
    """

    force_cap: float = 140.0
    force_cap_source: str = "auto"
    max_retreat_m: float = 0.15
    overrun_streak: int = 20
    sensor_error_streak: int = 1
    saturation_streak: int = 50
    joint_limit_margin_deg: float = 3.0
    reaction_hold_s: float = 0.5
    history_ticks: int = 500


@dataclass(frozen=True)
class NullspaceConfig:
    """[nullspace] (not in the article): enabled; damping N*m*s/rad; stiffness N*m/rad."""

    enabled: bool = False
    damping: float = 0.05
    stiffness: float = 0.0


@dataclass(frozen=True)
class InjuryConfig:
    """[injury]: β1, β2 of [1], N*s (the article's β1 = 67.7 is a misprint: control/injury.py)."""

    beta1: float = BETA1_DEFAULT
    beta2: float = BETA2_DEFAULT


@dataclass(frozen=True, eq=False)
class ExperimentConfig:
    """[experiment]: start posture (deg, (7,)), hold (s), speed (m/s), target z (m), max_accel
    (m/s²),
    duration (s)."""

    start_posture_deg: np.ndarray = field(
        default_factory=lambda: _posture([0.0, -20.0, 0.0, -90.0, 0.0, -70.0, 0.0]))
    hold_s: float = 2.2
    speed: float = 0.25
    target_z: float = 0.060
    max_accel: float = 5.0
    duration: float = 8.0


@dataclass(frozen=True)
class PlantConfig:
    """[plant]: dummy stiffness N/mm; dummy damping N*s/m or "auto"; physics timestep s; sensor
    noise
    in counts (standard deviation); random seed."""

    dummy_stiffness: float = 0.7
    dummy_damping: float | str = "auto"
    timestep: float = 0.001
    sensor_noise_counts: float = 1.0
    seed: int = 0


@dataclass(frozen=True)
class ModelConfig:
    """[model] mass_scale: scales every link mass and inertia of the controller's model (the
    modelling error η of [23]; 1.0 = exact). Applied by ``RobotModel.from_mjcf(mass_scale=...)``."""

    mass_scale: float = 1.0


@dataclass(frozen=True, eq=False)
class Config:
    """The whole configuration; ``sources`` maps "section.key" to where a non-default value came
    from."""

    loop: LoopConfig = field(default_factory=LoopConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    reshaping: ReshapingConfig = field(default_factory=ReshapingConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    nullspace: NullspaceConfig = field(default_factory=NullspaceConfig)
    injury: InjuryConfig = field(default_factory=InjuryConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    sources: Mapping[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain values (lists for arrays), ready for TOML/JSON, e.g. to record into a log."""
        out: dict[str, dict[str, Any]] = {}
        for name in _SECTIONS:
            section = getattr(self, name)
            out[name] = {f.name: _plain(getattr(section, f.name)) for f in fields(section)}
        return out


_SECTIONS: dict[str, type] = {
    "loop": LoopConfig, "control": ControlConfig, "reshaping": ReshapingConfig,
    "safety": SafetyConfig,
    "nullspace": NullspaceConfig, "injury": InjuryConfig, "experiment": ExperimentConfig,
    "plant": PlantConfig, "model": ModelConfig, "baseline": BaselineConfig,
}


def _plain(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else value


# ---- validators: each returns the normalised value or raises _Invalid(what is allowed) ----------

class _Invalid(Exception):
    pass


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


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


def number(lo: float | None = None, lo_open: bool = False,
           hi: float | None = None) -> Callable[[Any], float]:
    bounds = _bound_text(lo, lo_open, hi)
    allowed = f"must be a number {bounds}" if bounds else "must be a number"

    def check(value: Any) -> float:
        if not _is_number(value) or not _in_bounds(float(value), lo, lo_open, hi):
            raise _Invalid(allowed)
        return float(value)
    return check


def per_axis(lo: float, lo_open: bool) -> Callable[[Any], np.ndarray]:
    allowed = f"must be a number {_bound_text(lo, lo_open, None)} or a list of 6 such numbers"

    def check(value: Any) -> np.ndarray:
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) != 6:
            raise _Invalid(allowed)
        if not all(_is_number(v) and _in_bounds(float(v), lo, lo_open, None) for v in items):
            raise _Invalid(allowed)
        return _axes([float(v) for v in items] if isinstance(value, list) else float(value))
    return check


def choice(*options: str) -> Callable[[Any], str]:
    allowed = "must be one of " + ", ".join(f'"{o}"' for o in options)

    def check(value: Any) -> str:
        if value not in options or not isinstance(value, str):
            raise _Invalid(allowed)
        return value
    return check


def boolean(value: Any) -> bool:
    if not isinstance(value, bool):
        raise _Invalid("must be true or false")
    return value


def integer_at_least(lo: int) -> Callable[[Any], int]:
    def check(value: Any) -> int:
        if not isinstance(value, int) or isinstance(value, bool) or value < lo:
            raise _Invalid(f"must be an integer >= {lo}")
        return value
    return check


def posture_deg(value: Any) -> np.ndarray:
    if (not isinstance(value, list) or len(value) != 7
            or not all(_is_number(v) and -360.0 <= v <= 360.0 for v in value)):
        raise _Invalid("must be a list of 7 joint angles in degrees, each in [-360, 360]")
    return _posture([float(v) for v in value])


def number_or_auto(value: Any) -> float | str:
    if value == "auto" or (_is_number(value) and value >= 0):
        return value if isinstance(value, str) else float(value)
    raise _Invalid('must be a number >= 0 (N*s/m) or "auto"')


_VALIDATORS: dict[str, dict[str, Callable[[Any], Any]]] = {
    "loop": {"period": number(0.0, True, 0.1)},
    "control": {
        "pattern": choice("I", "II", "III"),
        "kp": per_axis(0.0, False), "kd": per_axis(0.0, False),
        # k1, k2 = 0 pass here and fail the observer pole check (|z| = 1), which names the period
        "k1": per_axis(0.0, False), "k2": per_axis(0.0, False),
        "l_index": per_axis(0.0, True), "mu": number(0.0, True),
        "observer": choice(*FORMS), "momentum_derivative_filter_hz": number(0.0),
        "external_momentum": choice("joint-impulse", "literal"),
        "strategy": choice("auto", *STRATEGIES),
    },
    "reshaping": {"stop": choice("force-gate", "literal"), "force_filter_hz": number(0.0, True),
                  "hysteresis_n": number(0.0), "max_speed": number(0.0, True),
                  "max_angular_speed": number(0.0, True)},
    "safety": {"force_cap": number(0.0), "force_cap_source": choice("auto", "measured", "estimated"),
               "max_retreat_m": number(0.0, True), "overrun_streak": integer_at_least(1),
               "sensor_error_streak": integer_at_least(1), "saturation_streak": integer_at_least(1),
               "joint_limit_margin_deg": number(0.0), "reaction_hold_s": number(0.0),
               "history_ticks": integer_at_least(1)},
    "nullspace": {"enabled": boolean, "damping": number(0.0), "stiffness": number(0.0)},
    "injury": {"beta1": number(), "beta2": number(0.0, True)},
    "experiment": {"start_posture_deg": posture_deg, "hold_s": number(0.0),
                   "speed": number(0.0, True, 1.0), "target_z": number(-1.0, False, 1.0),
                   "max_accel": number(0.0, True), "duration": number(0.0, True)},
    "plant": {"dummy_stiffness": number(0.0, True), "dummy_damping": number_or_auto,
              "timestep": number(0.0, True, 0.001), "sensor_noise_counts": number(0.0),
              "seed": integer_at_least(0)},
    "model": {"mass_scale": number(0.0, True)},
    # residual_gain < 2/period is checked with the period (_resolve_strategy)
    "baseline": {"residual_gain": number(0.0, True), "residual_threshold": number(0.0, True),
                 "force_threshold": number(0.0, True), "retreat_distance": number(0.0, True),
                 "retreat_speed": number(0.0, True)},
}

_RANK = {"defaults": 0, "file": 1, "environment": 2, "command line": 3}


def _show(value: Any) -> str:
    """A value the way TOML writes it, on one line."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _unknown_key(where: str, section: str, key: str, value: Any) -> ConfigError:
    allowed = ", ".join(sorted(_VALIDATORS[section]))
    return ConfigError(f"{where}: {section}.{key} = {_show(value)}: unknown key; "
                       f"allowed keys in [{section}]: {allowed}")


def _unknown_section(where: str, section: str) -> ConfigError:
    return ConfigError(f"{where}: unknown section [{section}]; "
                       f"allowed sections: {', '.join(_VALIDATORS)}")


class _Layers:
    """Validated values with the source of each, applied in increasing precedence."""

    def __init__(self) -> None:
        self.values: dict[str, dict[str, Any]] = {s: {} for s in _VALIDATORS}
        self.sources: dict[str, tuple[str, str]] = {}

    def set(self, section: str, key: str, value: Any, where: str, kind: str) -> None:
        if section not in _VALIDATORS:
            raise _unknown_section(where, section)
        if key not in _VALIDATORS[section]:
            raise _unknown_key(where, section, key, value)
        try:
            self.values[section][key] = _VALIDATORS[section][key](value)
        except _Invalid as exc:
            raise ConfigError(f"{where}: {section}.{key} = {_show(value)}: {exc}") from None
        self.sources[f"{section}.{key}"] = (kind, where)


def _read_file(layers: _Layers, path: Path) -> None:
    where = str(path)
    try:
        with open(path, "rb") as fh:
            table = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read: {exc.strerror}") from None
    for section, entries in table.items():
        if section not in _VALIDATORS:
            raise _unknown_section(where, section)
        if not isinstance(entries, dict):
            raise ConfigError(f"{where}: {section} = {_show(entries)}: must be a table [{section}]")
        for key, value in entries.items():
            layers.set(section, key, value, where, "file")


def _toml_value(text: str) -> Any:
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def _read_environment(layers: _Layers, env: Mapping[str, str]) -> None:
    for name in sorted(env):
        if not name.startswith(ENV_PREFIX):
            continue
        section, _, key = name[len(ENV_PREFIX):].lower().partition("_")
        if section not in _VALIDATORS:
            continue  # another crane-hil variable (CRANE_HIL_DATA_DIR, CRANE_HIL_HW_PORT, ...)
        layers.set(section, key, _toml_value(env[name]), f"environment {name}", "environment")


def _read_overrides(layers: _Layers, overrides: Mapping[str, object]) -> None:
    for dotted, value in overrides.items():
        section, _, key = dotted.partition(".")
        if section not in _VALIDATORS or not key:
            raise ConfigError(f"command line: {dotted} = {_show(value)}: unknown key; keys look "
                              f"like section.key with section one of {', '.join(_VALIDATORS)}")
        layers.set(section, key, value, "command line", "command line")


def parse_assignment(text: str) -> tuple[str, object]:
    """``"control.kp=3000"`` -> ``("control.kp", 3000)``; values parse as in the environment."""
    key, sep, value = text.partition("=")
    if not sep or "." not in key:
        raise ConfigError(f"command line: {text!r}: expected section.key=value, "
                          "e.g. control.pattern=II")
    return key.strip(), _toml_value(value.strip())


def _check_observer(layers: _Layers, config: Config) -> None:
    control, period = config.control, config.loop.period
    for axis in range(6):
        k1, k2 = float(control.k1[axis]), float(control.k2[axis])
        radius = float(np.max(np.abs(discrete_poles(k1, k2, period, control.observer))))
        if radius < 1.0 - 1e-12:
            continue
        key, value, other = ("k1", k1, f"control.k2 = {k2!r}") if k1 <= 0 else (
            "k2", k2, f"control.k1 = {k1!r}")
        kind, where = layers.sources.get(f"control.{key}", ("defaults", "defaults"))
        if kind == "defaults":
            supplied = [layers.sources[k] for k in ("control.k1", "control.k2", "loop.period")
                        if k in layers.sources]
            where = max(supplied, key=lambda s: _RANK[s[0]])[1] if supplied else "defaults"
        raise ConfigError(
            f"{where}: control.{key} = {value!r} (axis {AXES[axis]}, {other}): the observer's "
            f"discrete poles have |z| = {radius:.4f} at loop.period = {period!r} s; they must lie "
            "inside the unit circle (needs k1 > 0 and k2 > 0)")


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
                    f'"{given}" is strategy "{resolve_strategy("auto", given).name}")')
            if rank_p > rank_s:
                control["strategy"] = "auto"
            else:
                control["pattern"] = pattern
        else:
            control["pattern"] = pattern
    if resolve_strategy(control.get("strategy", "auto"), control.get("pattern", "III")).detector != (
            "residual"):
        return
    period = layers.values["loop"].get("period", LoopConfig.period)
    gain = layers.values["baseline"].get("residual_gain", BaselineConfig.residual_gain)
    if gain * period >= 2.0:
        where = layers.sources.get("baseline.residual_gain", ("defaults", "defaults"))[1]
        raise ConfigError(f"{where}: baseline.residual_gain = {gain!r}: must be < 2 / loop.period "
                          f"= {2.0 / period:g} 1/s (the residual's discrete pole)")


def load_config(path: str | Path | None = None, env: Mapping[str, str] | None = None,
                overrides: Mapping[str, object] | None = None) -> Config:
    """Defaults < file (``config/default.toml`` when ``path`` is None) < ``env`` < ``overrides``.

    ``env`` defaults to ``os.environ``; pass ``{}`` to ignore the environment.
    """
    layers = _Layers()
    _read_file(layers, Path(path) if path is not None else data_file("config", "default.toml"))
    _read_environment(layers, os.environ if env is None else env)
    _read_overrides(layers, overrides or {})
    _resolve_strategy(layers)
    sections = {name: cls(**layers.values[name]) for name, cls in _SECTIONS.items()}
    config = Config(**sections, sources={k: w for k, (_, w) in layers.sources.items()})
    _check_observer(layers, config)
    if config.plant.timestep > config.loop.period:
        where = layers.sources.get("plant.timestep", ("defaults", "defaults"))[1]
        raise ConfigError(f"{where}: plant.timestep = {config.plant.timestep!r}: must be <= "
                          f"loop.period = {config.loop.period!r} s")
    return config
