"""The budget law of the momentum limit, the tangential hold and the delivered-torque observer input:
closed forms on the blocks (control/reshaping.py, compensation.py, controller.py, pipeline.py)."""

import numpy as np
import pytest

from crane_hil.config.schema import ControlConfig, NullspaceConfig, ReshapingConfig
from crane_hil.control.compensation import TangentialHold
from crane_hil.control.controller import MomentumController
from crane_hil.control.opspace import operational_space
from crane_hil.control.pipeline import SafetyController
from crane_hil.control.reshaping import SENSOR_RELEASE_N, MotionReshaper, predicted_impulse
from crane_hil.control.trajectory import TaskCommand
from crane_hil.model.terms import RobotTerms

DT = 0.002
INV_MASS = np.diag([1 / 0.7] * 3 + [50.0] * 3)  # ΣM̂_inv of a 0.7 kg TCP
Z = np.array([0, 0, 1.0, 0, 0, 0])


def test_predicted_impulse_is_the_estimate_plus_the_horizon_and_takes_the_larger_sensor_value():
    l_hat = np.array([1.0, -2.0, -8.0, 0.1, 0.0, 0.0])
    f_hat = np.array([2.0, 0.0, -40.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(predicted_impulse(l_hat, f_hat, 0.05), [1.1, -2.0, -10.0, 0.15, 0.0, 0.0])
    # the sensor: L_meas + 0.05 F_meas per translational axis, where it is the larger in magnitude
    judged = predicted_impulse(l_hat, f_hat, 0.05, np.array([0.0, -3.0, -9.0]), np.array([0.0, 0.0, -45.0]))
    np.testing.assert_allclose(judged, [1.1, -3.0, -11.25, 0.15, 0.0, 0.0])


def budget(**kw) -> MotionReshaper:
    return MotionReshaper(
        10.0, DT, "force-gate", 5.0, 0.5, max_speed=0.25, max_angular_speed=0.5, law="budget", **kw
    )


def test_budget_law_freezes_the_compensation_and_retreats_at_the_capped_speed():
    reshaper = budget()
    l_hat, f_hat = -8.0 * Z, -40.0 * Z
    for _ in range(100):  # pushing hard: the gate opens; judged L = -8 - 0.05*40 = -10: not over yet
        step = reshaper.step(l_hat, f_hat, INV_MASS, l_trigger=predicted_impulse(l_hat, f_hat, 0.05))
    assert not step.any_active and step.compensation[2] == -8.0
    l_hat = -8.5 * Z  # now judged -10.5: the limit acts
    step = reshaper.step(l_hat, f_hat, INV_MASS, l_trigger=predicted_impulse(l_hat, f_hat, 0.05))
    assert step.active[2] and step.l_adj[2] == pytest.approx(-0.5)
    assert step.velocity[2] == pytest.approx(-0.25) and np.all(step.acceleration == 0)
    # the estimate goes on rising (observer lag, overshoot): the compensation does not follow it
    for value in (-9.0, -10.0, -11.3):
        step = reshaper.step(value * Z, f_hat, INV_MASS, l_trigger=value * Z)
        assert step.compensation[2] == -8.5
    # a falling estimate takes the compensation with it (away from the contact only)
    step = reshaper.step(-7.0 * Z, f_hat, INV_MASS, l_trigger=-7.0 * Z)
    assert step.compensation[2] == -7.0
    # latched: the retreat goes on while the contact pushes, though the judged impulse fell back
    assert step.active[2] and step.velocity[2] == pytest.approx(-0.25)


def test_budget_law_stops_when_the_sensed_push_ends_and_the_offset_holds():
    reshaper = budget()
    pushing, released = -5.0 * Z, 0.0 * Z
    for _ in range(50):
        step = reshaper.step(-10.5 * Z, pushing, INV_MASS, l_trigger=-10.5 * Z, f_gate=pushing)
    assert step.active[2] and step.offset[2] < 0
    for _ in range(200):  # the sensor reads 0 N: the 5 Hz filter decays below SENSOR_RELEASE_N
        step = reshaper.step(-10.5 * Z, released, INV_MASS, l_trigger=-10.5 * Z, f_gate=released)
    assert not step.gate[2] and not step.active[2]
    assert step.f_filtered[2] > -SENSOR_RELEASE_N
    held = step.offset.copy()
    for _ in range(500):
        step = reshaper.step(-10.5 * Z, released, INV_MASS, l_trigger=-10.5 * Z, f_gate=released)
    np.testing.assert_array_equal(step.offset, held)


def test_budget_law_needs_finite_speed_caps_and_a_known_name():
    with pytest.raises(ValueError, match="finite"):
        MotionReshaper(10.0, DT, law="budget")
    with pytest.raises(ValueError, match="known: budget, article"):
        MotionReshaper(10.0, DT, law="sometimes")


def test_tangential_hold_feeds_only_the_normal_part_of_the_increments_in_contact():
    hold = TangentialHold(DT, "normal", contact_n=1.0)
    approach = np.array([0.0, 0.0, -0.25])
    # free motion: everything is fed (a modelling error's compensation)
    fed = hold.step(np.array([0.2, 0.0, -0.1, 0.01, 0, 0]), np.zeros(3), approach)
    np.testing.assert_allclose(fed, [0.2, 0.0, -0.1, 0.01, 0, 0])
    for _ in range(200):  # pressing with a friction reaction along x: the contact begins
        fed = hold.step(np.array([0.2, 0.0, -0.1, 0.01, 0, 0]), np.array([3.0, 0.0, -7.0]), approach)
    assert hold.in_contact
    np.testing.assert_allclose(hold.normal, [0, 0, -1.0])  # the approach, not the tilted force
    fed = hold.step(np.array([1.2, 0.5, -3.1, 0.03, 0, 0]), np.array([3.0, 0.0, -7.0]), approach)
    np.testing.assert_allclose(fed, [0.2, 0.0, -3.1, 0.03, 0, 0])  # x, y held; z and rx fed
    assert TangentialHold(DT, "all").step(np.ones(6), np.ones(3)) is not None
    with pytest.raises(ValueError, match="known: normal, all"):
        TangentialHold(DT, "tangent")


def test_compensation_share_keeps_every_joint_within_its_limit():
    """Joint-impulse form: the compensation increment is cut to what the limits leave, and the cut
    part is dropped, not owed (the torque after the cut is exactly at the binding limit)."""
    jacobian = np.hstack([np.eye(6), np.zeros((6, 1))])
    mass = np.diag([0.7] * 3 + [0.01] * 4)
    ops = operational_space(jacobian, mass, 0.01)
    limits = np.full(7, 5.0)
    ctrl = MomentumController(np.zeros(6), np.zeros(6), DT, compensation_torque_limits=limits)
    ctrl.reset(np.zeros(6), joint_momentum=np.zeros(7))
    zeros = np.zeros(6)
    coriolis, gravity, dq = np.zeros((7, 7)), np.zeros(7), np.zeros(7)
    step = ctrl.step(zeros, zeros, zeros, ops, jacobian, coriolis, gravity, dq, -0.1 * Z)
    assert step.tau[2] == pytest.approx(-5.0)  # asked -50 N*m (0.1 N*s in 2 ms), given -5
    np.testing.assert_allclose(step.l_ref, -0.01 * Z)  # L_ref holds what was delivered
    step = ctrl.step(zeros, zeros, zeros, ops, jacobian, coriolis, gravity, dq, -0.1 * Z)
    assert step.tau[2] == pytest.approx(0.0)  # the cut 0.09 N*s is not delivered later


def test_observer_counts_only_the_torque_the_motors_deliver():
    """An arm held still with every motor at a zero limit receives nothing: nothing is external."""
    jacobian = np.hstack([np.eye(6), np.zeros((6, 1))])
    terms = RobotTerms(
        np.array([0.3, 0.0, 0.15]),
        np.eye(3),
        jacobian,
        np.diag([0.7] * 3 + [0.01] * 4),
        np.zeros((7, 7)),
        np.zeros(7),
    )
    command = TaskCommand(np.array([0.3, 0.0, 0.14]), np.eye(3), np.zeros(6), np.zeros(6))
    reshaping = ReshapingConfig()
    # pattern III: block A checks its torque against the compensation headroom first, and the
    # check of the motors' limits is skipped only for a torque that passed it
    for pattern in ("I", "III"):
        control = ControlConfig(pattern=pattern)
        for limits, grows in ((np.zeros(7), False), (np.full(7, 1e-3), False), (None, True)):
            controller = SafetyController(control, DT, reshaping, NullspaceConfig(),
                                          torque_limits=limits)
            controller.reset(terms, np.zeros(7))
            for _ in range(100):
                out = controller.step(terms, np.zeros(7), command)
            assert (abs(out.L_hat[2]) > 0.1) == grows, (pattern, limits)


def test_within_headroom_says_the_torque_was_checked_against_the_compensation_limits():
    jacobian = np.hstack([np.eye(6), np.zeros((6, 1))])
    ops = operational_space(jacobian, np.diag([0.7] * 3 + [0.01] * 4), 0.01)
    zeros, coriolis, gravity, dq = np.zeros(6), np.zeros((7, 7)), np.zeros(7), np.zeros(7)
    for nullspace, expected in ((False, [True, False]), (True, [False, False])):
        ctrl = MomentumController(np.zeros(6), np.zeros(6), DT, nullspace_enabled=nullspace,
                                  nullspace_damping=1.0,
                                  compensation_torque_limits=np.full(7, 5.0))
        ctrl.reset(np.zeros(6), joint_momentum=np.zeros(7))
        small = ctrl.step(zeros, zeros, zeros, ops, jacobian, coriolis, gravity, dq, -1e-3 * Z)
        cut = ctrl.step(zeros, zeros, zeros, ops, jacobian, coriolis, gravity, dq, -0.2 * Z)
        assert [small.within_headroom, cut.within_headroom] == expected
        assert np.all(np.abs(small.tau) <= 5.0)
