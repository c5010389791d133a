"""What the control blocks take as parameters, and the facts about them that configuration checks.

The dependency points one way: :mod:`crane_hil.config` imports this module (the names of the
patterns, strategies and forms, the observer's pole radius, the injury model's parameters) and its sections
satisfy the protocols below; nothing in :mod:`crane_hil.control` imports :mod:`crane_hil.config`.
Defaults, ranges and the reasons for them live in ``crane_hil/config/schema.py``, the one place.

Units: per-axis arrays are (6,) over x, y, z, rx, ry, rz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: the article's patterns (Section III-B): I controller only, II + observer, III + reshaping
PATTERNS = ("I", "II", "III")
#: momentum observer forms: "article" [14], [15] and "earlier" [25] (control/observer.py)
OBSERVER_FORMS = ("article", "earlier")
#: how L̂_ext enters Jᵀ L_ref (control/controller.py)
EXTERNAL_MOMENTUM_FORMS = ("joint-impulse", "literal")
#: the reshaping's stop condition (control/reshaping.py)
RESHAPING_STOPS = ("force-gate", "literal")
#: the momentum limit's law (control/reshaping.py): "article" [16], [17] as printed (with the stop
#: condition and speed cap), "budget" (predicted impulse, frozen compensation, capped retreat)
RESHAPING_LAWS = ("budget", "article")
#: which impulse the budget law judges: "auto" (the sensor's too, when one is read), "estimated"
IMPULSE_SOURCES = ("auto", "estimated")
#: which part of L̂ enters L_ref in contact (control/compensation.py)
COMPENSATION_MODES = ("normal", "all")
#: where the force cap takes the contact force from
FORCE_CAP_SOURCES = ("auto", "measured", "estimated")

#: β1, N*s: the momentum at p = 50 % of [1]. The article prints 67.7, a misprint: with β2 = 3.7 it
#: contradicts the article's own p(14.6 N*s) = 10 %; 14.6 + 3.7·ln 9 = 22.7 agrees (control/injury.py)
INJURY_BETA1 = 22.7
#: β2, N*s: the spread of the logistic curve [1]
INJURY_BETA2 = 3.7


@dataclass(frozen=True)
class Strategy:
    """One named strategy: the pattern its controller runs, whether the force cap applies, and the
    baseline detector ("residual" | "force" | None) and reaction ("hold" | "retreat" | None)."""

    name: str
    pattern: str
    force_cap: bool = False
    detector: str | None = None
    reaction: str | None = None


STRATEGIES: dict[str, Strategy] = {
    s.name: s
    for s in (
        Strategy("pattern-I", "I"),
        Strategy("pattern-II", "II"),
        Strategy("none", "II"),
        Strategy("article", "III"),
        Strategy("article+cap", "III", force_cap=True),
        Strategy("residual-stop", "II", detector="residual", reaction="hold"),
        Strategy("residual-reflex", "II", detector="residual", reaction="retreat"),
        Strategy("force-stop", "II", detector="force", reaction="hold"),
    )
}

#: the strategy ``"auto"`` stands for under each ``control.pattern``
PATTERN_STRATEGY = {"I": "pattern-I", "II": "pattern-II", "III": "article+cap"}


def resolve_strategy(name: str, pattern: str) -> Strategy:
    """The :class:`Strategy` called ``name``; ``"auto"`` picks the one ``pattern`` names."""
    if name == "auto":
        if pattern not in PATTERN_STRATEGY:
            raise ValueError(f"unknown pattern {pattern!r}; known: {', '.join(PATTERN_STRATEGY)}")
        name = PATTERN_STRATEGY[pattern]
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; known: {', '.join(STRATEGIES)}")
    return STRATEGIES[name]


def observer_pole_radius(k1: float, k2: float, dt: float) -> float:
    """Largest |z| of the observer discretised by zero-order hold at period ``dt`` (s).

    Both forms share the state matrix [[0, −1], [K1, −K2]], whose eigenvalues λ are the roots of
    s² + K2 s + K1; the ZOH poles are exp(λ·dt), so |z| = exp(Re λ · dt): inside the unit circle
    exactly when K1 > 0 and K2 > 0. K1 (1/s²), K2 (1/s).
    """
    roots = np.roots([1.0, k2, k1])
    return float(max(math.exp(float(np.real(r)) * dt) for r in roots))


class ControlParams(Protocol):
    """Blocks A and B: pattern; ΣKp (1/s²), ΣKd (1/s), ΣK1 (1/s²), ΣK2 (1/s), L_index (N*s) (6,);
    μ of [21]; the observer form; the low-pass on d/dt(Jᵀ L_ref), Hz (0 = off); the external-momentum
    form."""

    @property
    def pattern(self) -> str: ...
    @property
    def kp(self) -> np.ndarray: ...
    @property
    def kd(self) -> np.ndarray: ...
    @property
    def k1(self) -> np.ndarray: ...
    @property
    def k2(self) -> np.ndarray: ...
    @property
    def l_index(self) -> np.ndarray: ...
    @property
    def mu(self) -> float: ...
    @property
    def observer(self) -> str: ...
    @property
    def momentum_derivative_filter_hz(self) -> float: ...
    @property
    def external_momentum(self) -> str: ...
    @property
    def strategy(self) -> str: ...
    @property
    def observer_applied_torque(self) -> bool: ...
    @property
    def contact_compensation(self) -> str: ...


class ReshapingParams(Protocol):
    """Block C: stop condition, gate filter (Hz), hysteresis (N), retreat caps (m/s, rad/s); the
    law, its prediction horizon (s), impulse source and compensation headroom (fraction)."""

    @property
    def law(self) -> str: ...
    @property
    def predict_s(self) -> float: ...
    @property
    def impulse_source(self) -> str: ...
    @property
    def compensation_headroom(self) -> float: ...

    @property
    def stop(self) -> str: ...
    @property
    def force_filter_hz(self) -> float: ...
    @property
    def hysteresis_n(self) -> float: ...
    @property
    def max_speed(self) -> float: ...
    @property
    def max_angular_speed(self) -> float: ...


class NullspaceParams(Protocol):
    """The posture term in the arm's null space: on/off, damping N*m*s/rad, stiffness N*m/rad."""

    @property
    def enabled(self) -> bool: ...
    @property
    def damping(self) -> float: ...
    @property
    def stiffness(self) -> float: ...


class ForceCapParams(Protocol):
    """The force cap: N (0 = off) and where the force comes from (:data:`FORCE_CAP_SOURCES`)."""

    @property
    def force_cap(self) -> float: ...
    @property
    def force_cap_source(self) -> str: ...


class BaselineParams(Protocol):
    """The baseline strategies (control/strategies.py): residual gain K_O (1/s) and threshold (N*m),
    force threshold (N), reflex retreat distance (m) and speed (m/s)."""

    @property
    def residual_gain(self) -> float: ...
    @property
    def residual_threshold(self) -> float: ...
    @property
    def force_threshold(self) -> float: ...
    @property
    def retreat_distance(self) -> float: ...
    @property
    def retreat_speed(self) -> float: ...
