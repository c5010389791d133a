"""The discrete momentum observer against its transfer functions [24], [25].

Perfect model: the observer's input L̃ is fed the external momentum L_ext directly.
"""

import numpy as np
import pytest

from crane_hil.control.observer import MomentumObserver, discrete_poles, expm_small

DT = 0.002
INV_SQRT2 = 1.0 / np.sqrt(2.0)


def step_response(form: str, seconds: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    observer = MomentumObserver(49.0, 14.0, DT, form)
    n = int(round(seconds / DT))
    l_hat = np.array([observer.step(np.ones(6)).l_hat[2] for _ in range(n)])
    return np.arange(n) * DT, l_hat


def corner_frequency(observer: MomentumObserver, lo: float, hi: float) -> float:
    """Bisect |H(f)| = 1/sqrt(2) on the falling side of the discrete frequency response."""
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if abs(observer.frequency_response(mid)[0]) > INV_SQRT2:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def simulated_gain(observer: MomentumObserver, frequency_hz: float) -> float:
    """Drive axis 0 with a unit sinusoid, fit the steady-state amplitude over whole periods."""
    observer.reset()
    n_settle = int(round(3.0 / DT))
    periods = 6
    n_fit = int(round(periods / frequency_hz / DT))
    t = np.arange(n_settle + n_fit) * DT
    u = np.sin(2 * np.pi * frequency_hz * t)
    drive = np.zeros(6)
    out = np.empty(t.size)
    for k, value in enumerate(u):
        drive[0] = value
        out[k] = observer.step(drive).l_hat[0]
    tt, yy = t[n_settle:], out[n_settle:]
    basis = np.column_stack([np.sin(2 * np.pi * frequency_hz * tt),
                             np.cos(2 * np.pi * frequency_hz * tt)])
    coeffs, *_ = np.linalg.lstsq(basis, yy, rcond=None)
    return float(np.hypot(*coeffs))


def test_article_step_response_overshoots_13_5_percent_at_two_sevenths_second():
    t, l_hat = step_response("article")
    peak = int(np.argmax(l_hat))
    assert l_hat[peak] - 1.0 == pytest.approx(0.135, abs=0.005)
    assert t[peak] == pytest.approx(2.0 / 7.0, abs=0.01)
    # exact ZOH: the samples equal the continuous response 1 - e^(-7t) + 7t e^(-7t)
    closed_form = 1 - np.exp(-7 * t) + 7 * t * np.exp(-7 * t)
    np.testing.assert_allclose(l_hat, closed_form, atol=1e-9)


def test_article_corner_2_77_hz_and_peak_gain_1_155():
    observer = MomentumObserver(49.0, 14.0, DT, "article")
    corner = corner_frequency(observer, 1.5, 6.0)
    assert corner == pytest.approx(2.77, rel=0.02)
    frequencies = np.linspace(0.05, 3.0, 600)
    assert np.max(np.abs(observer.frequency_response(frequencies)[:, 0])) == pytest.approx(
        1.155, abs=0.003)


def test_article_corner_by_simulated_sinusoids():
    observer = MomentumObserver(49.0, 14.0, DT, "article")
    assert simulated_gain(observer, 2.77 * 0.98) > INV_SQRT2
    assert simulated_gain(observer, 2.77 * 1.02) < INV_SQRT2
    gain = simulated_gain(observer, 1.0)
    assert gain == pytest.approx(abs(observer.frequency_response(1.0)[0]), rel=1e-3)


def test_earlier_form_has_no_overshoot_and_corner_0_72_hz():
    _, l_hat = step_response("earlier", seconds=4.0)
    assert l_hat.max() <= 1.0 + 1e-9
    assert l_hat[-1] == pytest.approx(1.0, abs=1e-3)
    observer = MomentumObserver(49.0, 14.0, DT, "earlier")
    assert corner_frequency(observer, 0.1, 3.0) == pytest.approx(0.72, rel=0.02)
    assert simulated_gain(observer, 0.72 * 0.98) > INV_SQRT2
    assert simulated_gain(observer, 0.72 * 1.02) < INV_SQRT2


def test_constant_force_article_form_tracks_the_ramp_earlier_form_lags():
    """A 5 N contact force: L_ext = 5 t. [24] has zero ramp error and F̂ -> 5 N; [25] lags by
    K2/K1 * 5 N = 1.43 N*s (the delay the article's new observer removes)."""
    force = 5.0
    for form, lag in (("article", 0.0), ("earlier", 14.0 / 49.0 * force)):
        observer = MomentumObserver(49.0, 14.0, DT, form)
        for k in range(int(3.0 / DT)):
            out = observer.step(np.full(6, force * k * DT))
        # the held (staircase) input leads the sampled L̂ by dt/2: F̂ reads K2*F*dt/2 = 1.4 % high
        assert out.f_hat[0] == pytest.approx(force, rel=0.02)
        assert force * (k * DT) - out.l_hat[0] == pytest.approx(lag, abs=0.02)


def test_gains_are_per_axis():
    observer = MomentumObserver([49.0, 49.0, 49.0, 100.0, 100.0, 100.0], 14.0, DT)
    for _ in range(50):
        out = observer.step(np.ones(6))
    assert out.l_hat[0] == out.l_hat[2]
    assert out.l_hat[3] != pytest.approx(out.l_hat[0], abs=1e-3)


def test_discrete_poles_are_the_exponentials_of_the_continuous_ones():
    for k1, k2, dt in ((49.0, 14.0, 0.002), (49.0, 14.0, 0.1), (100.0, 5.0, 0.01)):
        continuous = np.roots([1.0, k2, k1])
        expected = np.sort_complex(np.exp(continuous * dt))
        np.testing.assert_allclose(np.sort_complex(discrete_poles(k1, k2, dt)), expected, atol=1e-6)
    assert np.max(np.abs(discrete_poles(49.0, 14.0, 0.1))) == pytest.approx(np.exp(-0.7), rel=1e-6)
    assert np.max(np.abs(discrete_poles(49.0, 0.0, 0.002))) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="earlier"):
        discrete_poles(49.0, 14.0, 0.002, "later")


def test_expm_small_against_a_rotation_generator():
    theta = 2.5
    generator = np.array([[0.0, -theta], [theta, 0.0]])
    expected = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    np.testing.assert_allclose(expm_small(generator), expected, atol=1e-13)
