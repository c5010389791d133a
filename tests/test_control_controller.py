"""Block A [10], [18] and the pipeline's composition of patterns I, II, III."""

import numpy as np
import pinocchio as pin
import pytest

from crane_hil.config import load_config
from crane_hil.config.schema import ControlConfig, NullspaceConfig, ReshapingConfig
from crane_hil.control.controller import MomentumController
from crane_hil.control.opspace import operational_space
from crane_hil.control.pipeline import SafetyController
from crane_hil.control.trajectory import TaskCommand
from crane_hil.model.terms import RobotTerms
from crane_hil.runtime.experiment import safety_controller

DT = 0.002
RNG = np.random.default_rng(3)
DOWN = np.diag([1.0, -1.0, -1.0])


def random_terms() -> RobotTerms:
    a = RNG.normal(size=(7, 7))
    return RobotTerms(
        np.array([0.3, 0.0, 0.15]),
        DOWN,
        RNG.normal(size=(6, 7)),
        0.1 * (a @ a.T) + np.eye(7),
        RNG.normal(size=(7, 7)),
        RNG.normal(size=7),
    )


def test_first_tick_has_zero_momentum_derivative_then_tracks_the_increment():
    terms = random_terms()
    ops = operational_space(terms.jacobian, terms.mass, 0.01)
    ctrl = MomentumController(np.full(6, 2000.0), np.full(6, 25.0), DT)
    dq = RNG.normal(size=7)
    ctrl.reset(terms.jacobian @ dq)
    e = np.full(6, 1e-3)
    zero = np.zeros(6)
    first = ctrl.step(e, zero, zero, ops, terms.jacobian, terms.coriolis, terms.gravity, dq, None)
    np.testing.assert_allclose(first.tau, -terms.coriolis.T @ dq + terms.gravity)
    second = ctrl.step(e, zero, zero, ops, terms.jacobian, terms.coriolis, terms.gravity, dq, None)
    increment = terms.jacobian.T @ (second.l_ref - first.l_ref) / DT
    np.testing.assert_allclose(second.tau, increment - terms.coriolis.T @ dq + terms.gravity)
    # [18]: v_ref integrates ΣKp e; L_ref = ΣM̂ v_ref without L̂ (pattern I)
    np.testing.assert_allclose(second.v_ref, terms.jacobian @ dq + 2 * DT * 2000.0 * e)
    np.testing.assert_allclose(second.l_ref, ops.mass @ second.v_ref)


def test_derivative_filter_spreads_a_momentum_step():
    terms = random_terms()
    ops = operational_space(terms.jacobian, terms.mass, 0.01)
    zero, zero7 = np.zeros(6), np.zeros(7)
    taus = {}
    for hz in (0.0, 20.0):
        ctrl = MomentumController(np.zeros(6), np.zeros(6), DT, derivative_filter_hz=hz)
        ctrl.reset(zero)
        steps = [
            ctrl.step(
                zero,
                zero,
                zero,
                ops,
                terms.jacobian,
                0 * terms.coriolis,
                zero7,
                zero7,
                np.full(6, 0.0 if k == 0 else 1.0),
            )
            for k in range(400)
        ]
        taus[hz] = np.array([s.tau for s in steps])
    kick = terms.jacobian.T @ np.ones(6)
    np.testing.assert_allclose(taus[0.0][1], kick / DT)
    assert np.all(np.abs(taus[20.0][1]) < np.abs(kick / DT))
    # both deliver the same momentum in the end
    np.testing.assert_allclose(taus[20.0].sum(axis=0) * DT, kick, rtol=1e-6)


def test_nullspace_term_causes_no_task_acceleration():
    terms = random_terms()
    ops = operational_space(terms.jacobian, terms.mass, 0.01)
    assert not ops.regularised
    ctrl = MomentumController(
        np.zeros(6), np.zeros(6), DT, nullspace_enabled=True, nullspace_damping=0.5, nullspace_stiffness=2.0
    )
    q0 = RNG.normal(size=7)
    ctrl.reset(np.zeros(6), posture=q0)
    dq = RNG.normal(size=7)
    zero = np.zeros(6)
    out = ctrl.step(
        zero, zero, zero, ops, terms.jacobian, 0 * terms.coriolis, np.zeros(7), dq, None, q=q0 + 0.1
    )
    assert np.linalg.norm(out.tau_nullspace) > 0.1
    np.testing.assert_allclose(
        terms.jacobian @ np.linalg.solve(terms.mass, out.tau_nullspace), zero, atol=1e-10
    )
    with pytest.raises(ValueError, match="joint angles"):
        ctrl.step(zero, zero, zero, ops, terms.jacobian, 0 * terms.coriolis, np.zeros(7), dq, None)


def stand_in(q: np.ndarray) -> RobotTerms:
    mass = np.diag([0.8, 0.8, 0.8, 0.01, 0.01, 0.01, 0.01])
    jac = np.hstack([np.eye(6), np.zeros((6, 1))])
    return RobotTerms(
        np.array([0.3, 0.0, 0.15]) + q[:3], pin.exp3(q[3:6]) @ DOWN, jac, mass, np.zeros((7, 7)), np.zeros(7)
    )


@pytest.mark.parametrize("pattern", ["I", "II", "III"])
def test_pipeline_corrects_a_pose_error_in_every_pattern(pattern):
    """Free space, a 2 cm / 0.1 rad step in the command: the loop converges (sign conventions of
    the pose error and the Jacobian's angular rows agree); L̂ stays near zero without contact."""
    config = load_config(env={}, overrides={"control.pattern": pattern})
    controller = safety_controller(config)
    q, dq = np.zeros(7), np.zeros(7)
    controller.reset(stand_in(q), dq)
    target_rotation = pin.exp3(np.array([0.1, 0.0, 0.0])) @ DOWN
    command = TaskCommand(np.array([0.3, 0.02, 0.15]), target_rotation, np.zeros(6), np.zeros(6))
    mass_inv = np.linalg.inv(stand_in(q).mass)
    for _ in range(1000):
        out = controller.step(stand_in(q), dq, command)
        dq = dq + DT * (mass_inv @ out.tau)
        q = q + DT * dq
    assert np.abs(out.e).max() < 1e-3
    assert np.abs(out.L_hat).max() < 0.02
    assert not out.reshaping_active and not out.gate.any()


def test_patterns_are_configurations_of_the_same_blocks():
    q, dq = np.zeros(7), np.zeros(7)
    command = TaskCommand(np.array([0.3, 0.0, 0.16]), DOWN, np.zeros(6), np.zeros(6))
    outputs = {}
    for pattern in ("I", "II"):
        controller = SafetyController(
            ControlConfig(pattern=pattern), DT, ReshapingConfig(), NullspaceConfig()
        )
        controller.reset(stand_in(q), dq)
        controller.observer._state[6:12] = 1.0  # a pretend estimate L̂; pattern I must ignore it
        outputs[pattern] = controller.step(stand_in(q), dq, command)
    # the estimate the step reads out (the pretend one carried over one period) is in L_ref
    assert np.all(outputs["II"].L_hat > 0.9)
    np.testing.assert_allclose(outputs["II"].L_ref - outputs["I"].L_ref, outputs["II"].L_hat)
    np.testing.assert_allclose(outputs["I"].L_hat, outputs["II"].L_hat)


def test_built_from_the_whole_config():
    config = load_config(
        env={},
        overrides={
            "control.pattern": "III",
            "reshaping.stop": "literal",
            "loop.period": 0.004,
            "safety.force_cap": 90.0,
        },
    )
    controller = safety_controller(config)
    assert controller.pattern == "III" and controller.reshaper.stop == "literal"
    assert controller.dt == 0.004 and controller.force_cap == 90.0


def test_reset_momentum_makes_the_first_tick_deliver_its_increment():
    terms = random_terms()
    ops = operational_space(terms.jacobian, terms.mass, 0.01)
    ctrl = MomentumController(np.full(6, 2000.0), np.full(6, 25.0), DT)
    dx = RNG.normal(size=6)
    ctrl.reset(dx, joint_momentum=terms.jacobian.T @ (ops.mass @ dx))
    e, zero, zero7 = np.full(6, 1e-3), np.zeros(6), np.zeros(7)
    first = ctrl.step(e, zero, zero, ops, terms.jacobian, 0 * terms.coriolis, zero7, zero7, None)
    np.testing.assert_allclose(first.tau, terms.jacobian.T @ (ops.mass @ (2000.0 * e)))
