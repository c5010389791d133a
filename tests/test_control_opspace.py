"""ΣM̂_inv [20] and the regularised ΣM̂ [21], through a singular posture."""

import numpy as np
import pytest

from crane_hil.control.opspace import operational_space

MU = 0.01
RNG = np.random.default_rng(7)


def random_spd(n: int) -> np.ndarray:
    a = RNG.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def orthogonal(n: int) -> np.ndarray:
    q, _ = np.linalg.qr(RNG.normal(size=(n, n)))
    return q


MASS = random_spd(7) * 0.1
U6, V7 = orthogonal(6), orthogonal(7)
SINGULAR = np.array([2.0, 1.5, 1.2, 1.0, 0.9, 1.0])


def jacobian(s: float) -> np.ndarray:
    """A 6x7 Jacobian whose sixth singular value is |s|: rank 5 at s = 0."""
    sigma = SINGULAR.copy()
    sigma[5] *= s
    return U6 @ np.diag(sigma) @ V7[:6]


def test_equals_the_plain_inverse_away_from_singularities():
    jac = RNG.normal(size=(6, 7))
    ops = operational_space(jac, MASS, MU)
    expected_inverse = jac @ np.linalg.inv(MASS) @ jac.T
    np.testing.assert_allclose(ops.inverse, expected_inverse, rtol=1e-10)
    assert ops.det_inverse > MU and not ops.regularised
    np.testing.assert_allclose(ops.mass, np.linalg.inv(expected_inverse), rtol=1e-9)
    np.testing.assert_allclose(ops.mass_inv_jt, np.linalg.solve(MASS, jac.T), rtol=1e-12)


def test_finite_and_continuous_through_a_singular_posture():
    s_values = np.linspace(-1.0, 1.0, 4001)
    masses = np.array([operational_space(jacobian(s), MASS, MU).mass for s in s_values])
    assert np.all(np.isfinite(masses))
    for m in masses[::200]:
        np.testing.assert_allclose(m, m.T, atol=1e-12)
        assert np.linalg.eigvalsh(m).min() > 0
    steps = np.max(np.abs(np.diff(masses, axis=0)), axis=(1, 2))
    # the largest step on this grid is small and shrinks with the grid (no jump anywhere)
    coarse = np.array([operational_space(jacobian(s), MASS, MU).mass for s in s_values[::4]])
    coarse_steps = np.max(np.abs(np.diff(coarse, axis=0)), axis=(1, 2))
    assert steps.max() < 0.4 * coarse_steps.max()
    at_zero = operational_space(jacobian(0.0), MASS, MU)
    assert at_zero.regularised and at_zero.det_inverse == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(at_zero.mass, np.linalg.inv(at_zero.inverse + MU * np.eye(6)),
                               rtol=1e-9)


def test_continuous_where_the_rule_switches_branch():
    lo, hi = 0.0, 1.0  # det grows with s^2; bisect det = mu
    assert operational_space(jacobian(hi), MASS, MU).det_inverse > MU
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if operational_space(jacobian(mid), MASS, MU).det_inverse < MU:
            lo = mid
        else:
            hi = mid
    below = operational_space(jacobian(lo), MASS, MU)
    above = operational_space(jacobian(hi), MASS, MU)
    assert below.regularised and not above.regularised
    np.testing.assert_allclose(below.mass, above.mass, rtol=1e-6, atol=1e-9)
