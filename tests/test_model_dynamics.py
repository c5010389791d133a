"""Pinocchio (controller model) against MuJoCo (plant) on the same MJCF: M, g, J, C."""

import mujoco
import numpy as np
import pytest

from crane_hil.model.robot import START_POSTURE, RobotModel
from crane_hil.resources import data_file
from crane_hil.sim.plant import MujocoClampPlant


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_mjcf()


@pytest.fixture(scope="module")
def plant():
    # the scene: the arm plus the dummy's slide dof, which every comparison must leave out
    return MujocoClampPlant()


def mujoco_terms(plant, q, dq):
    model, data = plant.model, plant.data
    data.qpos[:] = 0.0
    data.qvel[:] = 0.0
    data.qpos[plant.arm_qpos_adr] = q
    data.qvel[plant.arm_dof_adr] = dq
    mujoco.mj_forward(model, data)
    full_mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full_mass)
    arm = plant.arm_dof_adr
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, model.site("tcp").id)
    jacobian = np.vstack([jacp, jacr])[:, arm]
    return full_mass[np.ix_(arm, arm)], data.qfrc_bias[arm].copy(), jacobian


def random_states(robot, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(robot.q_lower, robot.q_upper, size=(n, 7)), rng.normal(0, 2.0, size=(n, 7))


def test_scene_has_one_extra_dof_that_is_not_the_arm(plant):
    assert plant.model.nv == 8
    assert plant.dummy_dof_adr not in set(plant.arm_dof_adr.tolist())


def test_mass_gravity_and_jacobian_match_mujoco(robot, plant):
    postures, _ = random_states(robot, 50, seed=10)
    for q in postures:
        mass, bias, jacobian = mujoco_terms(plant, q, np.zeros(7))
        terms = robot.terms(q, np.zeros(7))
        np.testing.assert_allclose(terms.mass, mass, atol=1e-9)
        np.testing.assert_allclose(terms.gravity, bias, atol=1e-9)
        np.testing.assert_allclose(terms.jacobian, jacobian, atol=1e-9)


def test_mass_includes_the_armature(robot, plant):
    terms = robot.terms(START_POSTURE, np.zeros(7))
    armature = plant.model.dof_armature[plant.arm_dof_adr]
    assert armature.min() > 1e-3
    # J7's own axial inertia is ~5e-5 kg m^2: its diagonal entry is nearly the armature alone
    assert armature[6] < terms.mass[6, 6] < armature[6] + 1e-4


def test_coriolis_times_velocity_plus_gravity_is_mujoco_bias(robot, plant):
    postures, velocities = random_states(robot, 50, seed=11)
    for q, dq in zip(postures, velocities, strict=True):
        _, bias, _ = mujoco_terms(plant, q, dq)
        terms = robot.terms(q, dq)
        np.testing.assert_allclose(terms.coriolis @ dq + terms.gravity, bias, atol=1e-9)


def test_mass_derivative_is_coriolis_plus_transpose(robot):
    step = 1e-6
    postures, velocities = random_states(robot, 20, seed=12)
    for q, dq in zip(postures, velocities, strict=True):
        m_dot = (robot.mass_matrix(q + step * dq) - robot.mass_matrix(q - step * dq)) / (2 * step)
        coriolis = robot.terms(q, dq).coriolis
        np.testing.assert_allclose(m_dot, coriolis + coriolis.T, atol=1e-7)


def test_gravity_matches_mujoco_for_the_robot_alone(robot):
    model = mujoco.MjModel.from_xml_path(str(data_file("sim", "crane_x7.xml")))
    data = mujoco.MjData(model)
    data.qpos[:] = START_POSTURE
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(
        robot.terms(START_POSTURE, np.zeros(7)).gravity, data.qfrc_bias, atol=1e-12
    )


def test_mass_scale_scales_link_terms_but_not_armature(robot):
    heavy = RobotModel.from_mjcf(mass_scale=1.1)
    q = START_POSTURE
    armature = np.diag(robot.model.armature)
    np.testing.assert_allclose(
        heavy.mass_matrix(q) - armature, 1.1 * (robot.mass_matrix(q) - armature), atol=1e-12
    )
    np.testing.assert_allclose(
        heavy.terms(q, np.zeros(7)).gravity, 1.1 * robot.terms(q, np.zeros(7)).gravity, atol=1e-12
    )
    assert heavy.total_moving_mass == pytest.approx(1.1 * robot.total_moving_mass)


def test_masses_and_limits(robot):
    masses = robot.link_masses()
    assert masses["base"] == pytest.approx(0.388)
    assert masses["flange"] == pytest.approx(0.121)
    # facts §2: 1.4297 kg moving incl. the gripper's fingers (0.0297 kg); here the impactor instead
    assert robot.total_moving_mass == pytest.approx(1.4297 - 0.0297 + 0.02036 + 0.007342)
    np.testing.assert_allclose(
        robot.effort_limit, [5.723, 13.27, 5.723, 5.723, 5.723, 5.723, 5.723]
    )
    np.testing.assert_allclose(robot.q_upper[3], 0.0)
    np.testing.assert_allclose(robot.q_lower[3], (228 - 2048) * 2 * np.pi / 4096, atol=1e-7)
    np.testing.assert_allclose(robot.velocity_limit[1], np.pi, atol=1e-6)
    for array in (robot.q_lower, robot.q_upper, robot.velocity_limit, robot.effort_limit):
        assert not array.flags.writeable


def test_operational_mass_definitions(robot):
    q = START_POSTURE
    jacobian = robot.jacobian(q)
    inverse = jacobian @ np.linalg.solve(robot.mass_matrix(q), jacobian.T)
    result = robot.operational_mass_z(q)
    assert result.point_mass == pytest.approx(1.0 / inverse[2, 2])
    assert result.task_mass == pytest.approx(np.linalg.inv(inverse)[2, 2])
    # holding the other five task axes can only add mass along z
    assert 0.3 < result.point_mass <= result.task_mass < 2.0
