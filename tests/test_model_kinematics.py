"""Forward kinematics and the TCP Jacobian of the MJCF/Pinocchio model against the article's DH."""

import copy
import pickle

import numpy as np
import pinocchio as pin
import pytest

from crane_hil.model.dh import dh_fk
from crane_hil.model.robot import START_POSTURE, RobotModel


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_mjcf()


def random_postures(robot, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(robot.q_lower, robot.q_upper, size=(n, 7))


def test_start_posture_puts_tcp_above_contact_point_pointing_down(robot):
    position, rotation = robot.fk(START_POSTURE)
    np.testing.assert_allclose(position * 1000.0, [320.43, 0.0, 159.42], atol=0.05)
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_dh_reference_start_posture_matches_spec():
    position, rotation = dh_fk(START_POSTURE)
    np.testing.assert_allclose(position * 1000.0, [320.43, 0.0, 159.42], atol=0.05)
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_fk_equals_modified_dh_at_1000_random_postures(robot):
    postures = random_postures(robot, 1000, seed=1)
    dh_position, dh_rotation = dh_fk(postures)
    for q, p_ref, r_ref in zip(postures, dh_position, dh_rotation, strict=True):
        position, rotation = robot.fk(q)
        np.testing.assert_allclose(position, p_ref, atol=1e-12)
        np.testing.assert_allclose(rotation, r_ref, atol=1e-12)


def test_zero_pose_tcp_height_is_base_to_j6_plus_d7(robot):
    # facts §1.1: J6 centre 0.605 above the plate underside at the zero pose, TCP 0.095 further
    position, rotation = robot.fk(np.zeros(7))
    np.testing.assert_allclose(position, [0.0, 0.0, 0.605 + 0.095], atol=1e-12)
    np.testing.assert_allclose(rotation, np.eye(3), atol=1e-12)


def test_jacobian_equals_finite_differences_of_fk(robot):
    step = 1e-6
    for q in random_postures(robot, 20, seed=2):
        jacobian = robot.jacobian(q)
        numeric = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = step
            p_plus, r_plus = robot.fk(q + dq)
            p_minus, r_minus = robot.fk(q - dq)
            numeric[:3, i] = (p_plus - p_minus) / (2 * step)
            # angular velocity in the base frame: R(q + h) = exp([w] 2h) R(q - h)
            numeric[3:, i] = pin.log3(r_plus @ r_minus.T) / (2 * step)
        np.testing.assert_allclose(jacobian, numeric, atol=1e-8)


def test_terms_pose_and_jacobian_agree_with_single_calls(robot):
    q = random_postures(robot, 1, seed=3)[0]
    terms = robot.terms(q, np.ones(7))
    position, rotation = robot.fk(q)
    np.testing.assert_allclose(terms.position, position, atol=1e-15)
    np.testing.assert_allclose(terms.rotation, rotation, atol=1e-15)
    np.testing.assert_allclose(terms.jacobian, robot.jacobian(q), atol=1e-15)
    assert not terms.mass.flags.writeable and not terms.jacobian.flags.writeable


def test_terms_of_a_copied_model_follow_the_copy_not_the_original(robot):
    """terms() copies M and g from views of its own Pinocchio data taken once: a deep copy or an
    unpickled model must take views of its new data, not keep a snapshot of the original's."""
    first, second = random_postures(robot, 2, seed=5)
    robot.terms(first, np.zeros(7))
    for copied in (copy.deepcopy(robot), pickle.loads(pickle.dumps(robot))):
        expected = robot.terms(second, np.ones(7))
        got = copied.terms(second, np.ones(7))
        for name, a, b in zip(got._fields, got, expected, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=name)
        robot.terms(first, np.zeros(7))  # the original moving on leaves the copy's terms alone
        np.testing.assert_array_equal(copied.terms(second, np.ones(7)).mass, expected.mass)
    assert not any(value.flags.writeable for value in got)
