"""Momentum injury criterion [1]: probability of a slight injury as a logistic function of momentum.

    p(L) = 1 / (1 + exp(−(L − β1)/β2)),    L(p) = β1 + β2·ln(p / (1 − p))

Default parameters, and the article's misprint: the article prints β1 = 67.7, β2 = 3.7 N*s and calls
14.6 N*s the onset threshold at p = 10 %. Those contradict each other: with β1 = 67.7, p(14.6) ≈
6e-7. With β2 = 3.7 the β1 that puts p = 10 % at 14.6 N*s is 14.6 + 3.7·ln 9 ≈ 22.7 N*s, and the
data description (no injury below 5 N*s, injury above 25 N*s) fits a midpoint near 22.7, not 67.7.
So the defaults are β1 = 22.7 N*s, β2 = 3.7 N*s; both stay configurable ([injury] in the
configuration).
"""

from __future__ import annotations

import numpy as np

from crane_hil.control.params import INJURY_BETA1 as BETA1_DEFAULT
from crane_hil.control.params import INJURY_BETA2 as BETA2_DEFAULT


def injury_probability(momentum: np.ndarray | float, beta1: float = BETA1_DEFAULT,
                       beta2: float = BETA2_DEFAULT) -> np.ndarray | float:
    """p(L) by [1]; momentum L in N*s (scalar or array), result in [0, 1]."""
    return 1.0 / (1.0 + np.exp(-(np.asarray(momentum, dtype=float) - beta1) / beta2))


def momentum_for_probability(probability: np.ndarray | float, beta1: float = BETA1_DEFAULT,
                             beta2: float = BETA2_DEFAULT) -> np.ndarray | float:
    """The inverse of [1]: the momentum (N*s) at which p reaches ``probability`` (in (0, 1))."""
    p = np.asarray(probability, dtype=float)
    if np.any((p <= 0.0) | (p >= 1.0)):
        raise ValueError(f"probability must lie in (0, 1), got {probability}")
    return beta1 + beta2 * np.log(p / (1.0 - p))
