"""Operational-space mass of the TCP: [20] and its regularised inverse [21].

Shapes: ``jacobian`` (6, 7) with rows linear then angular (base frame), ``mass`` the joint-space
inertia M̂ (7, 7), kg*m^2. The 6x6 matrices mix units per block (kg, kg*m, kg*m^2 and their
inverses); the article's threshold μ on the determinant is applied to that mixed-unit matrix as
printed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from crane_hil.control.smallops import new_tuple

try:
    # the LAPACK gufuncs that np.linalg.solve/inv/det call (numpy 1.26 and 2.x): the same numbers
    # without the wrappers' checks and error-state set-up, a third of the cost on 6x6 and 7x7
    from numpy.linalg import _umath_linalg as _lapack

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _lapack.solve(a, b, signature="dd->d")

    def _inv(a: np.ndarray) -> np.ndarray:
        return _lapack.inv(a, signature="d->d")

    def _det(a: np.ndarray) -> float:
        return float(_lapack.det(a, signature="d->d"))

except ImportError:  # pragma: no cover - another numpy layout: the public wrappers
    _solve, _inv = np.linalg.solve, np.linalg.inv

    def _det(a: np.ndarray) -> float:
        return float(np.linalg.det(a))


_IDENTITY6 = np.eye(6)
_IDENTITY6.setflags(write=False)


class OperationalSpace(NamedTuple):
    """ΣM̂_inv and ΣM̂ at one posture, plus M̂⁻¹Jᵀ (reused by the null-space projector).

    inverse: ΣM̂_inv = J M̂⁻¹ Jᵀ [20], (6, 6).
    mass: ΣM̂ [21], (6, 6), symmetric positive definite also at a singular posture.
    Both are symmetric to rounding (a few ulps), as computed: mirroring them exactly took two
    numpy calls per tick that nothing downstream needs.
    det_inverse: det(ΣM̂_inv), the quantity [21] compares with μ.
    regularised: True when det(ΣM̂_inv) < μ and the regularised branch of [21] was used.
    mass_inv_jt: M̂⁻¹ Jᵀ, (7, 6).
    """

    inverse: np.ndarray
    mass: np.ndarray
    det_inverse: float
    regularised: bool
    mass_inv_jt: np.ndarray


def inverse_operational_mass(jacobian: np.ndarray, mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ΣM̂_inv = J M̂⁻¹ Jᵀ [20], (6, 6), and M̂⁻¹Jᵀ, (7, 6); M̂⁻¹ is applied by a solve."""
    mass_inv_jt = _solve(mass, jacobian.T)
    return jacobian.dot(mass_inv_jt), mass_inv_jt


def regularised_operational_mass(inverse: np.ndarray, mu: float) -> tuple[np.ndarray, float, bool]:
    """ΣM̂ from ΣM̂_inv by [21]: (ΣM̂_inv + (μ − det)·I)⁻¹ if det(ΣM̂_inv) < μ, else ΣM̂_inv⁻¹.

    Continuous in value: at det = μ both branches coincide. Returns (ΣM̂ (6, 6), det, regularised).
    """
    det = _det(inverse)
    regularised = det < mu
    matrix = inverse + (mu - det) * _IDENTITY6 if regularised else inverse
    return _inv(matrix), det, regularised


def operational_space(jacobian: np.ndarray, mass: np.ndarray, mu: float) -> OperationalSpace:
    """[20] and [21] in one call: see :class:`OperationalSpace`. The same arithmetic as
    :func:`inverse_operational_mass` then :func:`regularised_operational_mass`, written out (this
    runs every tick, and the five calls between them cost more than a copy of six lines)."""
    mass_inv_jt = _solve(mass, jacobian.T)
    inverse = jacobian.dot(mass_inv_jt)
    det = _det(inverse)
    regularised = det < mu
    operational = _inv(inverse + (mu - det) * _IDENTITY6 if regularised else inverse)
    return new_tuple(OperationalSpace, (inverse, operational, det, regularised, mass_inv_jt))
