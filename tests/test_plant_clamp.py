"""The MuJoCo clamping plant: dummy at rest, static press vs the closed form, signs, impulse."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from crane_hil.errors import ConfigError, SimulationDivergedError
from crane_hil.model.robot import START_POSTURE, RobotModel
from crane_hil.sim.plant import MujocoClampPlant


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_mjcf()


def press(plant, robot, force_z, duration, on_step=None):
    """Hold x, y and the orientation of the start pose (PD) and push along z with force_z, N, from
    the start posture, torques updated every 1 ms."""
    start_position, start_rotation = robot.fk(START_POSTURE)
    plant.reset(START_POSTURE)
    gains_p = np.diag([2000.0, 2000.0, 0.0, 30.0, 30.0, 30.0])
    gains_d = np.diag([40.0, 40.0, 10.0, 0.5, 0.5, 0.5])
    steps = int(round(duration / 0.001))
    for k in range(steps):
        q, dq = plant.joint_positions(), plant.joint_velocities()
        terms = robot.terms(q, dq)
        error = np.concatenate(
            [
                start_position - terms.position,
                pin.log3(start_rotation @ terms.rotation.T),
            ]
        )
        error[2] = 0.0
        wrench = gains_p @ error - gains_d @ (terms.jacobian @ dq)
        wrench[2] += force_z if k > 200 else -1.0  # approach gently, then press
        plant.apply_joint_torques(terms.gravity + terms.jacobian.T @ wrench - 0.2 * dq)
        plant.advance_to((k + 1) * 0.001)
        if on_step is not None:
            on_step(plant)


def test_dummy_rests_with_its_top_at_70_mm():
    plant = MujocoClampPlant()
    plant.reset(START_POSTURE)
    assert plant.dummy_top_z() == pytest.approx(0.070, abs=1e-12)
    weight = plant.dummy_mass * 9.81
    np.testing.assert_allclose(plant.sensor_wrench(), [0, 0, -weight, 0, 0, 0], atol=1e-9)
    # the arm held by its own gravity torque stays clear; the dummy must not move
    robot = RobotModel.from_mjcf()
    plant.apply_joint_torques(robot.terms(START_POSTURE, np.zeros(7)).gravity)
    plant.advance_to(1.0)
    assert plant.dummy_top_z() == pytest.approx(0.070, abs=1e-9)
    np.testing.assert_allclose(plant.contact_force(), 0.0)
    np.testing.assert_allclose(plant.sensor_wrench()[2], -weight, rtol=1e-9)


@pytest.mark.parametrize(("stiffness", "force_z"), [(700.0, -5.0), (75000.0, -20.0)])
def test_static_press_sensor_reads_spring_force(robot, stiffness, force_z):
    plant = MujocoClampPlant(dummy_stiffness=stiffness)
    plant.reset(START_POSTURE)
    tare = plant.sensor_wrench()
    press(plant, robot, force_z, duration=2.5)
    compression = plant.dummy_compression()
    assert compression > 0.0
    wrench = plant.sensor_wrench() - tare
    # the sensor feels the dummy pressing down: -k x compression (the driver's tare removed m g)
    assert wrench[2] == pytest.approx(-stiffness * compression, rel=0.01)
    # contact force on the dummy: pressing down is negative z, and statically equals the spring
    contact = plant.contact_force()
    assert contact[2] < 0.0
    assert contact[2] == pytest.approx(wrench[2], rel=0.01)
    assert contact[2] == pytest.approx(force_z, rel=0.05)
    # the contact is stiff against the spring: the tip sinks into the dummy by < 1 % of the stroke
    penetration = plant.dummy_top_z() - plant.tcp_position()[2]
    assert abs(penetration) < 0.01 * compression
    # moments about the sensor origin are those of the contact forces at their points
    data, sensor_origin = plant.data, plant.data.site("ft_sensor").xpos
    expected_moment, local = np.zeros(3), np.zeros(6)
    for i in range(data.ncon):
        contact_i = data.contact[i]
        mujoco.mj_contactForce(plant.model, data, i, local)
        force = contact_i.frame.reshape(3, 3).T @ local[:3]
        if contact_i.geom2 == plant.model.geom("impactor_prism").id:
            force = -force
        expected_moment += np.cross(contact_i.pos - sensor_origin, force)
    np.testing.assert_allclose(wrench[3:], expected_moment, atol=1e-6)
    assert plant.warnings() == {}


def test_impulse_is_the_sum_of_force_times_dt(robot):
    plant = MujocoClampPlant()
    total = np.zeros(3)

    def accumulate(p):
        nonlocal total
        total = total + p.contact_force() * p.timestep

    press(plant, robot, -5.0, duration=1.0, on_step=accumulate)
    impulse = plant.contact_impulse()
    assert impulse[2] < -0.5  # the press lasted long enough to matter
    np.testing.assert_allclose(impulse, total, rtol=1e-12, atol=1e-12)


def test_reset_clears_time_impulse_and_motion(robot):
    plant = MujocoClampPlant()
    press(plant, robot, -5.0, duration=0.6)
    assert plant.time > 0.5 and plant.contact_impulse()[2] < 0.0
    q0 = START_POSTURE + 0.01
    plant.reset(q0)
    assert plant.time == 0.0
    np.testing.assert_allclose(plant.contact_impulse(), 0.0)
    np.testing.assert_allclose(plant.joint_positions(), q0)
    np.testing.assert_allclose(plant.joint_velocities(), 0.0)
    assert plant.dummy_top_z() == pytest.approx(0.070, abs=1e-12)
    positions = plant.joint_positions()
    positions[0] = 1.0  # a copy, not a view
    assert plant.joint_positions()[0] == pytest.approx(q0[0])


def test_advance_to_steps_at_timestep_until_the_target():
    plant = MujocoClampPlant(timestep=0.0005)
    plant.reset(START_POSTURE)
    plant.advance_to(0.0102)
    assert plant.time == pytest.approx(0.0105)
    plant.advance_to(0.0103)  # already there: no step
    assert plant.time == pytest.approx(0.0105)
    plant.advance_to(0.0110)
    assert plant.time == pytest.approx(0.0110)


def test_torques_are_clamped_to_the_motor_range():
    plant = MujocoClampPlant()
    plant.apply_joint_torques(np.full(7, 100.0))
    high = plant.model.actuator_ctrlrange[:, 1]
    np.testing.assert_allclose(plant.data.ctrl[:7], high)
    plant.apply_joint_torques(np.full(7, -100.0))
    np.testing.assert_allclose(plant.data.ctrl[:7], -high)
    with pytest.raises(ValueError):
        plant.apply_joint_torques(np.zeros(6))
    with pytest.raises(ValueError):
        plant.apply_joint_torques(np.full(7, np.nan))


def test_dummy_parameters_land_in_the_model():
    plant = MujocoClampPlant(dummy_stiffness=75000.0)
    joint = plant.model.joint("dummy_slide").id
    assert plant.model.jnt_stiffness[joint] == 75000.0
    expected_damping = 2 * 0.5 * np.sqrt(75000.0 * plant.dummy_mass)
    assert plant.model.dof_damping[plant.dummy_dof_adr] == pytest.approx(expected_damping)
    assert MujocoClampPlant(dummy_damping=3.0).dummy_damping == 3.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"timestep": 0.002},
        {"dummy_stiffness": -1.0},
        {"dummy_damping": -1.0},
        {"dummy_stiffness": 75000.0, "dummy_damping": 200.0},
    ],
)
def test_invalid_or_unstable_parameters_are_config_errors(kwargs):
    with pytest.raises(ConfigError):
        MujocoClampPlant(**kwargs)


@pytest.mark.parametrize("steps_per_call", [1, 50])
def test_a_diverging_simulation_raises_instead_of_stepping_for_ever(steps_per_call):
    # found by an audit of bad input: at 1e-300 N/m the spring's pre-load m g / k is huge, MuJoCo
    # resets the state (time back to 0) at every step and advance_to never reached its target
    plant = MujocoClampPlant(dummy_stiffness=1e-300)
    plant.reset(START_POSTURE)
    with pytest.raises(SimulationDivergedError, match=r"diverged near t = .*QACC at DOF 7"):
        for k in range(1, 100):
            plant.advance_to(k * steps_per_call * plant.timestep)


def test_contact_force_sensor_equals_mj_contact_force_sum(robot):
    plant = MujocoClampPlant()
    differences, forces = [], []

    def compare(p):
        forces.append(p.contact_force())
        differences.append(p.contact_force() - p.contact_force_from_contacts())

    press(plant, robot, -5.0, duration=0.8, on_step=compare)
    forces = np.array(forces)
    assert forces[:, 2].min() < -4.0  # contact happened, pressing down is negative z
    assert np.all(forces[:, 2] <= 1e-12)  # the dummy never pulls the impactor
    np.testing.assert_allclose(np.array(differences), 0.0, atol=1e-9)


def test_sensor_wrench_values_are_the_sensor_wrench_bit_for_bit(robot):
    plant = MujocoClampPlant()
    plant.reset(START_POSTURE)
    for force_z in (-2.0, -8.0):
        press(plant, robot, force_z, duration=0.3)
        values = plant.sensor_wrench_values()
        assert all(type(v) is float for v in values)
        assert np.array_equal(np.array(values).view(np.int64), plant.sensor_wrench().view(np.int64))
