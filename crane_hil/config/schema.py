"""The run configuration's schema: every key once, with its default, its allowed values and why.

Each section is a frozen dataclass; each key is one :func:`setting` that holds the default, the
check (:mod:`crane_hil.config.checks`: what is allowed, and the text an error prints) and the
reason, which becomes the key's comment in ``config/default.toml``. The section's docstring is the
section's comment there. ``config/default.toml`` is generated from this module
(``python -m crane_hil.config.default_toml``) and a test fails when it is stale, so it documents
the schema and cannot drift from it. Loading, precedence and error messages: :mod:`.loading`.

Adding a key (e.g. ``[safety] max_joint_torque``):

1. add one line to its section here::

       max_joint_torque: float = setting(5.0, number(0.0, True), "stop above this torque, N*m")

2. run ``python -m crane_hil.config.default_toml`` and commit the regenerated
   ``config/default.toml``;
3. read it where it is used (``config.safety.max_joint_torque``). It is then settable from a file,
   the environment (``CRANE_HIL_SAFETY_MAX_JOINT_TORQUE``) and the command line
   (``load_config(overrides={"safety.max_joint_torque": 4.0})``; a CLI flag maps onto such a key).

A new section is a new dataclass here plus one entry in :data:`SECTIONS` and a field of
:class:`Config`. Checks that span keys (the observer's poles against the period) live in
:func:`crane_hil.config.loading.load_config`.

Dependencies: this package imports :mod:`crane_hil.control.params` (the names of patterns and
forms, the injury model's β) and nothing else of the control room, and
:mod:`crane_hil.model.postures` (the start posture); the control blocks take these sections through
the protocols defined in ``control/params.py`` and never import the configuration.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from crane_hil.config.checks import (
    Check,
    boolean,
    choice,
    integer_at_least,
    integer_between,
    interval,
    number,
    number_or_auto,
    per_axis,
    posture_deg,
    seconds_or_auto,
    vector,
)
from crane_hil.control.params import (
    COMPENSATION_MODES,
    EXTERNAL_MOMENTUM_FORMS,
    FORCE_CAP_SOURCES,
    IMPULSE_SOURCES,
    INJURY_BETA1,
    INJURY_BETA2,
    OBSERVER_FORMS,
    PATTERNS,
    RESHAPING_LAWS,
    RESHAPING_STOPS,
    STRATEGIES,
)
from crane_hil.model.postures import START_POSTURE_DEG

#: the longest run, s: an hour (its rows, about 1 kB a tick, are reserved before it starts:
#: 1.7 GB at 2 ms; on hardware they are also locked in memory)
MAX_DURATION_S = 3600.0
#: the softest simulated dummy, N/mm: its own weight (0.09 kg, sim/clamp_scene.xml) compresses a
#: spring of 0.029 N/mm by its whole 30 mm height
MIN_DUMMY_STIFFNESS = 0.03
#: the finest physics step, s
MIN_TIMESTEP = 0.0001
#: the furthest a joint may be from the start posture for a run to start from there (a held arm
#: moved there, stop.start_max_deg, or one within run --start-tolerance-deg), deg
MAX_START_DEG = 90.0
#: the fastest commanded tool speed, m/s: the fastest approach, and no retreat may be faster
MAX_TCP_SPEED = 1.0
#: the fastest commanded tool rotation, rad/s: J2's velocity limit (sim/crane_x7.xml), the lowest
MAX_TCP_ANGULAR_SPEED = 3.14


def setting(default: Any, check: Check, doc: str) -> Any:
    """One key: ``default`` (as TOML writes it; normalised by ``check``), the check, the reason."""
    raw = list(default) if isinstance(default, tuple) else default
    value = check(raw)  # a default passes the same check as a value from a file
    meta = {"check": check, "doc": doc, "per_axis": check.allowed.endswith("list of 6 such numbers")}
    if isinstance(value, np.ndarray):  # arrays are not hashable defaults: a fresh one per instance
        return field(default_factory=lambda: check(raw), metadata=meta)
    return field(default=value, metadata=meta)


@dataclass(frozen=True)
class LoopConfig:
    """The fixed-rate control loop."""

    period: float = setting(0.002, number(0.0, True, 0.1), "control period, s; the article does not print it")
    bus_wait: str = setting(
        "block", choice("block", "spin"),
        'how the Dynamixel driver waits for a reply: "block" sleeps until bytes arrive (frees the CPU; '
        'an emulator on the same host keeps its time); "spin" polls the port as dynamixel-sdk does '
        "(each reply taken without a sleeping CPU's wake-up; one core busy while waiting: for a "
        "loop on a core of its own)",
    )


@dataclass(frozen=True, eq=False)
class ControlConfig:
    """Blocks A and B of Fig. 2 (Table 2). The article prints ΣKp as "diag(12000 2000 2000 2000
    2000 2000)" and ΣKd with 7 entries: PDF-converter artefacts. 2000 and 25 on all six axes is the
    reading used (docs/method.md). Per-axis values (x, y, z, rx, ry, rz) take one number for all six
    axes or a list of 6."""

    pattern: str = setting(
        "III", choice(*PATTERNS), '"I": controller only; "II": + observer fed into L_ref; "III": + reshaping'
    )
    kp: np.ndarray = setting(2000.0, per_axis(0.0, False), "ΣKp, 1/s²")
    kd: np.ndarray = setting(25.0, per_axis(0.0, False), "ΣKd, 1/s")
    # k1, k2 = 0 pass here and fail the observer pole check (|z| = 1), which names the period
    k1: np.ndarray = setting(
        49.0, per_axis(0.0, False), "ΣK1 of the observer [14], 1/s²; must be > 0 for a stable observer"
    )
    k2: np.ndarray = setting(
        14.0,
        per_axis(0.0, False),
        "ΣK2 of the observer [14], 1/s; must be > 0. 49/14: double pole at 7 rad/s, -3 dB at 2.77 Hz",
    )
    l_index: np.ndarray = setting(10.0, per_axis(0.0, True), "L_index [16], N·s")
    mu: float = setting(0.01, number(0.0, True), "μ of the singularity regularisation [21]")
    observer: str = setting(
        "article",
        choice(*OBSERVER_FORMS),
        '"article" [14]: (K2 s + K1)/(s² + K2 s + K1); "earlier" [25]: K1/(s² + K2 s + K1)',
    )
    momentum_derivative_filter_hz: float = setting(
        0.0, number(0.0), "low-pass on d/dt(Jᵀ L_ref) [10], Hz; 0 = off, as in the article"
    )
    external_momentum: str = setting(
        "joint-impulse",
        choice(*EXTERNAL_MOMENTUM_FORMS),
        'how L̂ enters Jᵀ L_ref [10]: "joint-impulse" = Σ Jᵀ ΔL̂ (stable in long presses), "literal" = '
        "Jᵀ(ΣM̂ v_ref + L̂) as printed: unstable once |L̂| > ~25 N·s",
    )
    strategy: str = setting(
        "auto",
        choice("auto", *STRATEGIES),
        '--controller: "auto" (the pattern\'s own: I -> "pattern-I", II -> "pattern-II", III -> '
        '"article+cap"), "none", "article" (no force cap), "article+cap", "residual-stop", '
        '"residual-reflex", "force-stop" (control/strategies.py); a strategy sets the pattern it runs; '
        "both set in one place must agree",
    )
    observer_applied_torque: bool = setting(
        True,
        boolean,
        "NOT in the article: L̃ [13] counts only the torque the motors can deliver (a goal current "
        "clamped at its limit is momentum the arm never got); false = as printed",
    )
    contact_compensation: str = setting(
        "normal",
        choice(*COMPENSATION_MODES),
        'NOT in the article: "normal" = in contact only the part of L̂\'s increments along the contact '
        "normal enters L_ref (the tangential part is integral action against stiction: stick-slip "
        'hunting, control/compensation.py); "all" = the article',
    )


@dataclass(frozen=True)
class ReshapingConfig:
    """Block C of Fig. 2: motion reshaping [16], [17]."""

    law: str = setting(
        "budget",
        choice(*RESHAPING_LAWS),
        'NOT the article\'s [16], [17] as printed (that is "article"): "budget" judges the predicted '
        "impulse, freezes the compensation once the limit acts and retreats at max_speed while the "
        "contact pushes (control/reshaping.py; README: Where crane-hil departs from the article)",
    )
    predict_s: float = setting(
        0.05,
        number(0.0, False, 1.0),
        "budget law: the impulse is judged this far ahead, L + predict_s·F, s; at most 1 s (a "
        "clamping contact builds up in tenths of a second: further ahead predicts nothing)",
    )
    impulse_source: str = setting(
        "auto",
        choice(*IMPULSE_SOURCES),
        'budget law: "auto" also judges (and gates on) the force sensor when one is read; '
        '"estimated": the observer alone, as the article',
    )
    compensation_headroom: float = setting(
        0.9,
        number(0.0, False, 1.0),
        "budget law: the compensation's torque increment is cut so that no motor is asked for more "
        "than this fraction of its torque limit; 0 = off",
    )

    stop: str = setting(
        "force-gate",
        choice(*RESHAPING_STOPS),
        '"force-gate": reshape an axis only while the filtered F̂ pushes into the contact '
        '(the article leaves the stop out); "literal": [16], [17] as printed',
    )
    force_filter_hz: float = setting(5.0, number(0.0, True), "first-order low-pass on F̂ for the gate, Hz")
    hysteresis_n: float = setting(
        0.5,
        number(0.0),
        "gate band, N: opens at sign(L̂)·F̂_filt >= this, closes at <= 0; 0.2 N lets the retreat's own "
        "transient re-open the gate (the command then climbs in steps); a push gentler than this past "
        "L_index is not released",
    )
    max_speed: float = setting(
        0.25,
        number(0.0, True, MAX_TCP_SPEED),
        "NOT in the article: the retreat is no faster than this, m/s; 0.25 is the approach speed and "
        "ISO 10218's reduced speed. Without it the observer's overshoot after release drives the "
        "command ~0.8 m/s and ~125 mm up. At most 1 m/s, the fastest approach (experiment.speed): "
        "a faster retreat is no cap",
    )
    max_angular_speed: float = setting(
        0.5,
        number(0.0, True, MAX_TCP_ANGULAR_SPEED),
        "the same cap on the rotational part of the retreat, rad/s; at most 3.14, the velocity "
        "limit of J2, the arm's slowest joint",
    )


@dataclass(frozen=True)
class SafetyConfig:
    """NOT in the article (its Section VI future work): the force cap beside the momentum limit and
    every threshold of the safety supervisor (crane_hil/runtime/supervisor.py)."""

    force_cap: float = setting(
        140.0,
        number(0.0),
        "N, 0 = off: an axis pushing harder retreats as if over L_index; 140 N = "
        "ISO/TS 15066 quasi-static limit for the hand",
    )
    force_cap_source: str = setting(
        "auto",
        choice(*FORCE_CAP_SOURCES),
        '"measured" (sensor) | "estimated" (F̂) | "auto": measured if a sensor is read',
    )
    max_retreat_m: float = setting(
        0.15, number(0.0, True), "the reshaped command may not go further than this from the command, m"
    )
    workspace_min_m: tuple[float, float, float] = setting(
        (0.05, -0.40, 0.02),
        vector(3, "m"),
        "lower corner of the box the reshaped command must stay in (base frame), m",
    )
    workspace_max_m: tuple[float, float, float] = setting(
        (0.60, 0.40, 0.60), vector(3, "m"), "upper corner of that box, m"
    )
    max_state_age: float | str = setting(
        "auto",
        seconds_or_auto,
        "s: the run stops when the newest valid arm state is older (README \"Timing policy\"); "
        '"auto" = the Bus Watchdog minus 20 ms (80 ms at the default 100 ms); more than 2 periods '
        "and less than the watchdog",
    )
    max_blind_impulse: float = setting(
        1.0,
        number(0.0, True),
        "N*s: while in contact the state age is also bounded by this / |F| (10 % of L_index; "
        "17.5 ms at 57 N), so a blind interval adds little impulse",
    )
    sensor_frozen_ticks: int = setting(
        25,
        integer_at_least(1),
        "identical raw sensor records in a row that mean a frozen sensor (a "
        "live DynPick's noise changes its counts)",
    )
    saturation_streak: int = setting(
        50, integer_at_least(1), "ticks with a goal current at its limit in a row that stop the run"
    )
    joint_limit_margin_deg: float = setting(
        3.0, number(0.0), "stop this close to a joint limit, deg (servo limits are off in current mode)"
    )
    velocity_limit_scale: float = setting(
        0.9, number(0.0, True, 1.0), "stop above this fraction of the model's joint velocity limit"
    )
    voltage_range_v: tuple[float, float] = setting(
        (9.5, 16.0), interval("V"), "motor supply voltage outside this stops the run, V"
    )
    max_temperature_c: float = setting(
        70.0, number(0.0, True), "motor temperature above this stops the run, degC"
    )
    reaction_hold_s: float = setting(0.5, number(0.0), "how long hold/release last before torque off, s")
    history_ticks: int = setting(
        500, integer_between(1, 100_000), "last ticks written into the recording with a fault"
    )


@dataclass(frozen=True, eq=False)
class StopConfig:
    """How every stop whose bus still works ends (runtime/stopping.py, IEC 60204-1 category 2): back
    off from the contact, then the servos' current-based position control (mode 5) holds the arm;
    also the moves of a held arm to the start posture and of `crane-hil park rest`."""

    p_gain: int = setting(
        800, integer_between(0, 16383), "Position P Gain of the hold, servo units (KPP = P/128; factory 800)"
    )
    i_gain: int = setting(
        0, integer_between(0, 16383), "Position I Gain (KPI = I/65536); 0: nothing winds up against a push"
    )
    d_gain: int = setting(0, integer_between(0, 16383), "Position D Gain (KPD = D/16; factory 0)")
    current_scale: float = setting(
        1.5,
        number(1.0),
        "Goal Current of the hold = this x |gravity current| + current_margin_a: the most a person "
        "must push against; 1.5 covers a torque constant 30 % off",
    )
    current_margin_a: float = setting(0.2, number(0.0), "added to the hold's Goal Current, A")
    backoff_m: float = setting(
        0.02, number(0.0, False, 0.1), "back off this far along the contact normal before the hold, m"
    )
    backoff_speed: float = setting(0.05, number(0.0, True, 0.25), "the back-off's speed, m/s")
    contact_force_n: float = setting(
        1.0, number(0.0), "back off only when the last contact force was above this, N"
    )
    start_max_deg: float = setting(
        30.0,
        number(0.0, False, MAX_START_DEG),
        "a held arm within this of the start posture is moved there by the servos before a run, deg",
    )
    start_speed_deg_s: float = setting(10.0, number(0.0, True, 60.0), "that move's joint speed, deg/s")
    rest_posture_deg: np.ndarray = setting(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        posture_deg,
        "`park rest` posture, deg (held there): upright, nearly no gravity load",
    )
    rest_speed_deg_s: float = setting(10.0, number(0.0, True, 60.0), "`park rest` joint speed cap, deg/s")


@dataclass(frozen=True)
class NullspaceConfig:
    """NOT in the article: a posture term in the 1-D null space of the 7-joint arm."""

    enabled: bool = setting(False, boolean, "add the null-space term")
    damping: float = setting(0.05, number(0.0), "joint damping projected into the null space, N·m·s/rad")
    stiffness: float = setting(0.0, number(0.0), "pull toward the start posture, N·m/rad")


@dataclass(frozen=True)
class InjuryConfig:
    """The momentum injury criterion [1]: p(L) = 1/(1 + exp(-(L - beta1)/beta2))."""

    beta1: float = setting(
        INJURY_BETA1,
        number(),
        "N·s. The article prints 67.7, contradicting its own p(14.6 N·s) = 10 %; 22.7 = "
        "14.6 + 3.7·ln 9 is the value consistent with it (docs/method.md)",
    )
    beta2: float = setting(INJURY_BETA2, number(0.0, True), "N·s")


@dataclass(frozen=True, eq=False)
class ExperimentConfig:
    """The clamping experiment (docs/method.md)."""

    start_posture_deg: np.ndarray = setting(START_POSTURE_DEG, posture_deg, "joints 1..7, degrees")
    hold_s: float = setting(2.2, number(0.0), "hold the start pose, s")
    speed: float = setting(0.25, number(0.0, True, MAX_TCP_SPEED), "descent speed, m/s")
    target_z: float = setting(
        0.060, number(-1.0, False, 1.0), "commanded TCP z at the end of the descent, m (10 mm into the dummy)"
    )
    max_accel: float = setting(
        5.0,
        number(0.0, True, 10.0),
        "trapezoidal velocity profile's acceleration bound, m/s²; at most 10 (about 1 g: 1 m/s "
        "within 0.1 s; more is a step the current-limited motors cannot follow)",
    )
    duration: float = setting(
        8.0, number(0.0, True, MAX_DURATION_S),
        "length of the run, s (its rows are reserved in memory before it starts)",
    )


@dataclass(frozen=True)
class PlantConfig:
    """The simulated arm and dummy."""

    dummy_stiffness: float = setting(
        0.7,
        number(MIN_DUMMY_STIFFNESS),
        "N/mm; 0.7 fits the article's 5 N at 7 mm; ISO/TS 15066 hand: 75. At least 0.03: a softer "
        "spring is pressed flat by the 0.09 kg dummy's own weight (m g / k > its 30 mm height; the "
        "simulation diverges); the upper end is the plant's stability check (about 84 at 1 ms)",
    )
    dummy_damping: float | str = setting("auto", number_or_auto, 'N·s/m, or "auto" (the plant chooses)')
    timestep: float = setting(
        0.001,
        number(MIN_TIMESTEP, False, 0.001),
        "physics timestep, s; also <= loop.period; at least 0.0001 (a tenth of the default: finer "
        "steps only multiply the computation)",
    )
    sensor_noise_counts: float = setting(
        1.0, number(0.0), "standard deviation of the simulated sensor/encoder noise, counts"
    )
    seed: int = setting(0, integer_at_least(0), "random seed")


@dataclass(frozen=True)
class ModelConfig:
    """The controller's Pinocchio model."""

    mass_scale: float = setting(
        1.0,
        number(0.1, False, 10.0),
        "scales every link mass and inertia (the modelling error η of [23]; 1.0 = "
        "exact model), applied by RobotModel.from_mjcf(mass_scale=...); 0.1..10: a model off by "
        "more than a factor of 10 is another arm, not a modelling error of this one",
    )


@dataclass(frozen=True)
class BaselineConfig:
    """NOT in the article: the baselines control.strategy can pick (control/strategies.py)."""

    residual_gain: float = setting(
        50.0,
        number(0.0, True),
        "K_O of the momentum residual, 1/s; also < 2/loop.period; open implementations use 10-100 "
        "(De Luca-Mattone); 50: a 20 ms time constant",
    )
    residual_threshold: float = setting(
        0.6,
        number(0.0, True),
        "stop when any joint's |r| exceeds this, N·m: 3x the largest |r| of a contact-free approach in "
        "simulation (0.2 N·m on J2, 0.05-0.25 m/s); about 2 N at the tool; a model error "
        "(model.mass_scale) raises the contact-free |r|",
    )
    force_threshold: float = setting(
        5.0,
        number(0.0, True),
        "force-stop when the sensor's |F| exceeds this, N; the article's dummy reaches ~5 N; ISO/TS "
        "15066's 140 N is never reached by this arm (~57 N)",
    )
    retreat_distance: float = setting(
        0.03, number(0.0, True), "residual-reflex: how far the command backs off along the contact force, m"
    )
    retreat_speed: float = setting(
        0.1,
        number(0.0, True, MAX_TCP_SPEED),
        "residual-reflex: its speed, m/s; at most 1 (as reshaping.max_speed)",
    )


@dataclass(frozen=True, eq=False)
class Config:
    """The whole configuration; ``sources`` maps "section.key" to where a non-default value came
    from."""

    loop: LoopConfig = field(default_factory=LoopConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    reshaping: ReshapingConfig = field(default_factory=ReshapingConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    stop: StopConfig = field(default_factory=StopConfig)
    nullspace: NullspaceConfig = field(default_factory=NullspaceConfig)
    injury: InjuryConfig = field(default_factory=InjuryConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    sources: Mapping[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain values (lists for arrays and tuples), ready for TOML/JSON, e.g. into a log."""
        return {
            name: {f.name: plain(getattr(getattr(self, name), f.name)) for f in fields(cls)}
            for name, cls in SECTIONS.items()
        }


#: section name -> its dataclass, in the order of ``config/default.toml``
SECTIONS: dict[str, type] = {
    "loop": LoopConfig,
    "control": ControlConfig,
    "reshaping": ReshapingConfig,
    "safety": SafetyConfig,
    "stop": StopConfig,
    "nullspace": NullspaceConfig,
    "injury": InjuryConfig,
    "experiment": ExperimentConfig,
    "plant": PlantConfig,
    "model": ModelConfig,
    "baseline": BaselineConfig,
}


def checks(section: str) -> dict[str, Check]:
    """The keys of ``section`` with their checks."""
    return {f.name: f.metadata["check"] for f in fields(SECTIONS[section])}


def plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    return list(value) if isinstance(value, tuple) else value


def start_posture_rad(config: Config) -> np.ndarray:
    """The configured start posture of the experiment, rad (7,)."""
    return np.deg2rad(np.asarray(config.experiment.start_posture_deg, dtype=float))
