"""Motion reshaping [16], [17]: dead band, direction, and the force-gate stop condition."""

import numpy as np
import pytest

from crane_hil.control.reshaping import MotionReshaper, excess_momentum

DT = 0.002
L_INDEX = 10.0
INVERSE_MASS = np.diag([1.25, 1.25, 1.25, 50.0, 50.0, 50.0])  # ΣM̂_inv of a 0.8 kg TCP


def test_excess_is_zero_inside_the_band_and_symmetric_outside():
    l_hat = np.array([9.99, -9.99, 12.0, -12.0, 0.0, -10.0])
    np.testing.assert_allclose(excess_momentum(l_hat, np.full(6, L_INDEX)),
                               [0.0, 0.0, 2.0, -2.0, 0.0, 0.0])
    per_axis = excess_momentum(np.full(6, 5.0), np.array([1, 2, 3, 4, 5, 6.0]))
    np.testing.assert_allclose(per_axis, [4, 3, 2, 1, 0, 0])


@pytest.mark.parametrize("stop", ["literal", "force-gate"])
def test_moves_the_command_away_from_the_contact_for_either_sign(stop):
    """Pressing down (z): L̂_z < 0 -> x_rsp rises; pushing +x: L̂_x > 0 -> x_rsp moves to -x."""
    reshaper = MotionReshaper(L_INDEX, DT, stop)
    l_hat = np.array([12.0, 0.0, -11.0, 0.0, 0.0, 0.0])
    f_hat = np.array([3.0, 0.0, -3.0, 0.0, 0.0, 0.0])  # still pushing into the contact
    for _ in range(100):
        out = reshaper.step(l_hat, f_hat, INVERSE_MASS)
    x_offset = -out.offset  # x_rsp - x_cmd
    assert x_offset[2] > 0 and x_offset[0] < 0
    assert np.all(x_offset[[1, 3, 4, 5]] == 0)
    np.testing.assert_allclose(out.l_adj, [2.0, 0, -1.0, 0, 0, 0])
    # after the filter opened the gate, the rate is ΣM̂_inv·L_adj
    np.testing.assert_allclose(out.velocity, INVERSE_MASS @ out.l_adj)
    assert out.any_active and out.active[0] and out.active[2]


@pytest.mark.parametrize("stop", ["literal", "force-gate"])
def test_no_reshaping_inside_the_band(stop):
    reshaper = MotionReshaper(L_INDEX, DT, stop)
    for _ in range(200):
        out = reshaper.step(np.array([9.5, -9.5, -10.0, 0, 0, 0]), np.full(6, -5.0), INVERSE_MASS)
    assert not out.any_active
    np.testing.assert_array_equal(out.offset, np.zeros(6))


def test_force_gate_holds_the_offset_once_the_force_stops_pushing():
    reshaper = MotionReshaper(L_INDEX, DT, "force-gate", force_filter_hz=5.0, hysteresis_n=0.2)
    l_hat = np.array([0, 0, -10.5, 0, 0, 0.0])
    pushing, released = np.array([0, 0, -4.0, 0, 0, 0]), np.array([0, 0, 0.3, 0, 0, 0])
    for _ in range(50):
        out = reshaper.step(l_hat, pushing, INVERSE_MASS)
    assert out.gate[2] and out.offset[2] < 0
    for _ in range(200):
        out = reshaper.step(l_hat, released, INVERSE_MASS)
    held = out.offset.copy()
    assert not out.gate[2]
    for _ in range(1000):  # no contact force: the literal law would keep moving at 0.625 m/s
        out = reshaper.step(l_hat, np.zeros(6), INVERSE_MASS)
    np.testing.assert_array_equal(out.offset, held)
    assert not out.any_active
    # contact that pushes again re-opens the gate and the command retreats again
    for _ in range(100):
        out = reshaper.step(l_hat, pushing, INVERSE_MASS)
    assert out.gate[2] and out.offset[2] < held[2]


def test_force_gate_hysteresis_and_pulling_force():
    reshaper = MotionReshaper(L_INDEX, DT, "force-gate", force_filter_hz=5.0, hysteresis_n=0.2)
    l_hat = np.array([0, 0, -11.0, 0, 0, 0.0])
    for _ in range(1000):  # pushing by less than the band never opens the gate
        out = reshaper.step(l_hat, np.array([0, 0, -0.15, 0, 0, 0]), INVERSE_MASS)
    assert not out.gate[2]
    assert out.f_filtered[2] == pytest.approx(-0.15, rel=1e-3)
    for _ in range(1000):  # a force pulling away from the contact never opens it either
        out = reshaper.step(l_hat, np.array([0, 0, 5.0, 0, 0, 0]), INVERSE_MASS)
    assert not out.gate[2] and np.all(out.offset == 0)


def test_literal_form_never_stops():
    reshaper = MotionReshaper(L_INDEX, DT, "literal")
    l_hat = np.array([0, 0, -10.2, 0, 0, 0.0])
    for _ in range(500):
        out = reshaper.step(l_hat, np.zeros(6), INVERSE_MASS)
    assert -out.offset[2] == pytest.approx(500 * DT * 1.25 * 0.2, rel=1e-9)


def test_unknown_stop_is_rejected():
    with pytest.raises(ValueError, match="force-gate"):
        MotionReshaper(L_INDEX, DT, "sometimes")


@pytest.mark.parametrize("law", ["article", "budget"])
def test_moved_and_turned_say_whether_the_offset_has_left_zero(law):
    """The pipeline applies the offset only when ``moved``, and rotates the command only when
    ``turned``: both must follow the offset itself, and a reset clears them."""
    reshaper = MotionReshaper(L_INDEX, DT, "force-gate", max_speed=0.25, max_angular_speed=1.0,
                              law=law)
    quiet = reshaper.step(np.zeros(6), np.zeros(6), INVERSE_MASS)
    assert not (quiet.moved or quiet.turned or quiet.any_active)
    pressing = np.array([0, 0, -11.0, 0, 0, 0.0])
    for _ in range(100):
        out = reshaper.step(pressing, np.array([0, 0, -4.0, 0, 0, 0]), INVERSE_MASS)
    assert out.any_active and out.moved and out.offset[2] < 0
    assert not out.turned and np.all(out.offset[3:] == 0)
    twisting = np.array([0, 0, 0, 0, 0, 11.0])
    for _ in range(100):
        out = reshaper.step(twisting, np.array([0, 0, 0, 0, 0, 4.0]), INVERSE_MASS)
    assert out.turned and out.offset[5] != 0
    for _ in range(300):  # the contact let go: the offset holds, and so do the flags
        out = reshaper.step(np.zeros(6), np.zeros(6), INVERSE_MASS)
    assert out.moved and out.turned and not out.any_active and np.any(out.offset != 0)
    reshaper.reset()
    out = reshaper.step(np.zeros(6), np.zeros(6), INVERSE_MASS)
    assert not (out.moved or out.turned) and np.all(out.offset == 0)
