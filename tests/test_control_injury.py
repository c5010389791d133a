"""The injury criterion [1] with the corrected defaults (SPEC §3)."""

import numpy as np
import pytest

from crane_hil.control.injury import (
    BETA1_DEFAULT,
    BETA2_DEFAULT,
    injury_probability,
    momentum_for_probability,
)


def test_onset_threshold_is_14_6_newton_seconds_at_ten_percent():
    assert injury_probability(14.6) == pytest.approx(0.10, abs=0.005)
    assert momentum_for_probability(0.10) == pytest.approx(14.6, abs=0.05)


def test_printed_beta1_contradicts_the_printed_threshold():
    assert injury_probability(14.6, beta1=67.7, beta2=3.7) < 1e-6
    consistent_beta1 = 14.6 + BETA2_DEFAULT * np.log(9.0)
    assert abs(BETA1_DEFAULT - consistent_beta1) < 0.05


def test_inverse_round_trip_and_midpoint():
    momenta = np.array([0.0, 5.0, 10.0, 22.7, 25.0, 40.0])
    np.testing.assert_allclose(momentum_for_probability(injury_probability(momenta)), momenta,
                               atol=1e-9)
    assert injury_probability(BETA1_DEFAULT) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        momentum_for_probability(1.0)
