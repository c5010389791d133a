"""The controller's short paths and folded products give the numbers of the rules they stand for
(control/observer.py, reshaping.py, compensation.py, residual.py, strategies.py)."""

import numpy as np
import pytest

from crane_hil.config.schema import BaselineConfig, ControlConfig, NullspaceConfig, ReshapingConfig
from crane_hil.control.compensation import TangentialHold
from crane_hil.control.observer import MomentumObserver
from crane_hil.control.pipeline import SafetyController
from crane_hil.control.reshaping import MotionReshaper, predicted_impulse
from crane_hil.control.residual import MomentumResidual
from crane_hil.control.trajectory import TaskCommand
from crane_hil.model.terms import RobotTerms

DT = 0.002
RNG = np.random.default_rng(12)
INV_MASS = np.diag([1 / 0.7] * 3 + [50.0] * 3)


@pytest.mark.parametrize("form", ["article", "earlier"])
def test_the_observer_takes_the_difference_and_extrapolates_inside_its_product(form):
    """step_from(a, b) is step(a − b); l_ahead is L̂ + horizon·F̂; l_tilde the input taken;
    also over a skipped interval (another matrix)."""
    plain = MomentumObserver(49.0, 14.0, DT, form)
    folded = MomentumObserver(49.0, 14.0, DT, form, horizon_s=0.05)
    for k in range(300):
        reference, momentum = RNG.normal(size=6), RNG.normal(size=6)
        dt = 3 * DT if k % 50 == 7 else None
        ours = folded.step_from(reference, momentum, dt)
        theirs = plain.step(reference - momentum, dt)
        np.testing.assert_array_equal(ours.l_tilde, reference - momentum)
        np.testing.assert_allclose(ours.l_hat, theirs.l_hat, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ours.f_hat, theirs.f_hat, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(ours.l_ahead, theirs.l_hat + 0.05 * theirs.f_hat, rtol=1e-12, atol=1e-12)
    ahead = plain.step(np.ones(6))
    np.testing.assert_allclose(ahead.l_ahead, ahead.l_hat, rtol=1e-15, atol=1e-15)  # no horizon: L̂
    ahead.l_ahead[:] = 99.0  # the caller's to write: the estimate and the state do not change
    assert np.all(ahead.l_hat != 99.0) and np.all(plain.l_hat != 99.0)


@pytest.mark.parametrize("law", ["article", "budget"])
def test_a_tick_with_every_gate_closed_gives_what_the_full_gate_rule_gives(law):
    """The closed-gate return against the same reshaper forced through the whole rule every tick,
    over pushes that open, latch, release and reopen the gates (and a NaN push)."""
    short = MotionReshaper(10.0, DT, max_speed=0.25, max_angular_speed=0.5, law=law)
    full = MotionReshaper(10.0, DT, max_speed=0.25, max_angular_speed=0.5, law=law)
    closed_ticks = 0
    for k in range(1200):
        push = -60.0 if 100 <= k < 400 or 700 <= k < 800 else (1.0 if k >= 400 else 0.0)
        l_hat = np.array([0.3, -0.2, -0.03 * min(k, 400) + 0.02 * max(k - 400, 0), 0.01, 0.0, 0.0])
        f_hat = np.array([0.4 * np.sin(k / 9), 0.1, push, 0.0, 0.0, 0.0])
        if k == 1000:
            f_hat[1] = np.nan
        full._open = True  # never the short path
        closed_ticks += not short._open
        ours = short.step(l_hat, f_hat, INV_MASS)
        theirs = full.step(l_hat, f_hat, INV_MASS)
        for name, a, b in zip(ours._fields, ours, theirs, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"{name} at tick {k}")
    assert closed_ticks > 400


def _running_sum_hold(compensations, forces, approach):
    """The tangential hold as a running sum of increments, each projected on n in contact."""
    fed, previous, filtered, normal = np.zeros(6), np.zeros(6), np.zeros(3), None
    alpha = 1.0 - np.exp(-2.0 * np.pi * 5.0 * DT)
    for compensation, force in zip(compensations, forces, strict=True):
        filtered = filtered + alpha * (force - filtered)
        contact = np.linalg.norm(filtered) > 1.0
        if contact and normal is None:
            normal = approach / np.linalg.norm(approach)
        delta = compensation - previous
        previous = compensation
        if contact:
            delta[:3] = np.outer(normal, normal) @ delta[:3]
        fed = fed + delta
        yield fed


def test_the_tangential_hold_feeds_the_running_sum_of_its_projected_increments():
    hold = TangentialHold(DT, "normal", contact_n=1.0)
    approach = np.array([0.0, 0.0, -0.1])
    compensations = np.cumsum(RNG.normal(size=(600, 6)) * 0.05, axis=0)
    forces = np.array([[0.5, 0.2, -8.0 if 200 <= k < 500 else 0.0] for k in range(600)])
    for k, expected in enumerate(_running_sum_hold(compensations, forces, approach)):
        fed = hold.step(compensations[k], forces[k], approach)
        np.testing.assert_allclose(fed, expected, rtol=1e-12, atol=1e-12, err_msg=f"tick {k}")
    assert not hold.in_contact  # the contact came and went


def test_the_residual_is_the_integral_form_of_its_docstring():
    """r[k] = K_O·(p[k] − p₀ − Σ_{j<k}(τ_j + C_jᵀq̇_j − g_j + r_j)·dt), summed here by hand."""
    gain = 50.0
    residual = MomentumResidual(gain, DT)
    p0 = RNG.normal(size=7)
    residual.reset(p0)
    integral = np.zeros(7)
    for _ in range(200):
        a = RNG.normal(size=(7, 7))
        mass, coriolis = a @ a.T + np.eye(7), RNG.normal(size=(7, 7))
        gravity, dq, tau = RNG.normal(size=7), RNG.normal(size=7), RNG.normal(size=7)
        r = residual.step(mass, coriolis, gravity, dq)
        np.testing.assert_allclose(r, gain * (mass @ dq - p0 - integral), rtol=1e-12, atol=1e-11)
        residual.held(tau)
        integral = integral + (tau + coriolis.T @ dq - gravity + r) * DT


@pytest.mark.parametrize("threshold", [0.5, 1e9])
def test_the_residual_trips_as_numpy_says_also_on_a_nan(threshold):
    """residual-stop: a trip is max|r_i| > threshold, and a NaN residual never trips."""
    config = ControlConfig(pattern="II", strategy="residual-stop")
    baseline = BaselineConfig(residual_threshold=threshold)
    controller = SafetyController(config, DT, ReshapingConfig(), NullspaceConfig(), baseline=baseline)
    reaction = controller.reaction
    assert reaction is not None
    assert reaction._tripped(np.array([0.0, 1.0, 0, 0, 0, 0, 0]), None) is (threshold < 1.0)
    assert reaction._tripped(np.array([np.nan, 1.0, 0, 0, 0, 0, 0]), None) is False
    assert reaction._tripped(np.array([1.0, np.nan, 0, 0, 0, 0, 0]), None) is False


def test_the_pipeline_judges_the_observer_extrapolation_and_the_sensor_as_predicted_impulse_does():
    """Pattern III under the budget law with a sensor: the impulse the reshaping judges is
    predicted_impulse(L̂, F̂, predict_s, ∫F_meas dt, F_meas) on every tick."""
    controller = SafetyController(ControlConfig(pattern="III"), DT, ReshapingConfig(), NullspaceConfig())
    terms = RobotTerms(
        np.array([0.3, 0.0, 0.15]),
        np.eye(3),
        np.hstack([np.eye(6), np.zeros((6, 1))]),
        np.diag([0.7] * 3 + [0.01] * 4),
        np.zeros((7, 7)),
        np.zeros(7),
    )
    controller.reset(terms, np.zeros(7))
    judged = []
    original = controller.reshaper.step
    controller.reshaper.step = lambda *args: judged.append(args[5].copy()) or original(*args)
    command = TaskCommand(np.array([0.3, 0.0, 0.14]), np.eye(3), np.zeros(6), np.zeros(6))
    impulse = np.zeros(3)
    for k in range(300):
        force = np.array([0.2, -0.1, -30.0 * min(k, 100) / 100.0])
        impulse = impulse + DT * force
        out = controller.step(terms, np.zeros(7), command, f_measured=force)
        expected = predicted_impulse(out.L_hat, out.F_hat, controller.predict_s, impulse, force)
        np.testing.assert_allclose(judged[-1], expected, rtol=1e-12, atol=1e-12, err_msg=f"tick {k}")
    assert controller.predict_s > 0
