"""The MJCF files compile and step under random torques with zero MuJoCo warnings."""

import mujoco
import numpy as np
import pytest

from crane_hil.model.robot import START_POSTURE
from crane_hil.resources import data_file


def warning_counts(data):
    return {
        mujoco.mjtWarning(kind).name: int(data.warning[kind].number)
        for kind in range(int(mujoco.mjtWarning.mjNWARNING))
        if data.warning[kind].number
    }


@pytest.mark.parametrize("scene", ["crane_x7.xml", "clamp_scene.xml"])
def test_compiles_and_steps_2s_under_random_torques_without_warnings(scene):
    model = mujoco.MjModel.from_xml_path(str(data_file("sim", scene)))
    data = mujoco.MjData(model)
    assert model.nu == 7 and model.opt.timestep <= 0.001
    data.qpos[:7] = START_POSTURE
    rng = np.random.default_rng(5)
    low, high = model.actuator_ctrlrange.T
    steps_per_torque = 20
    for _ in range(int(2.0 / model.opt.timestep) // steps_per_torque):
        data.ctrl[:] = rng.uniform(low, high)
        mujoco.mj_step(model, data, steps_per_torque)
    assert data.time == pytest.approx(2.0)
    assert warning_counts(data) == {}
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))


def test_rotated_inertias_are_the_urdf_tensors_rotated_about_x():
    # facts §2: links 2, 4, 6 store their URDF tensor in a frame rotated +90 deg about x
    model = mujoco.MjModel.from_xml_path(str(data_file("sim", "crane_x7.xml")))
    rx = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    urdf = {  # ixx, ixy, ixz, iyy, iyz, izz as printed in the URDF
        "link2": (1.68e-4, 2.05e-8, -4.00e-7, 9.62e-5, 6.24e-8, 1.34e-4),
        "link4": (4.89e-4, -3.90e-6, 8.29e-8, 1.14e-4, 2.82e-6, 5.03e-4),
        "link6": (4.01e-5, -2.91e-6, 6.39e-7, 6.13e-5, -4.90e-7, 7.35e-5),
    }
    for name, (ixx, ixy, ixz, iyy, iyz, izz) in urdf.items():
        tensor = rx @ np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) @ rx.T
        body = model.body(name)
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, body.iquat)
        rotation = rotation.reshape(3, 3)
        compiled = rotation @ np.diag(body.inertia) @ rotation.T
        np.testing.assert_allclose(compiled, tensor, atol=1e-12)


def test_actuator_ranges_are_kt_times_current_limit():
    model = mujoco.MjModel.from_xml_path(str(data_file("sim", "crane_x7.xml")))
    expected = [1.783 * 3.21, 2.409 * 5.51] + [1.783 * 3.21] * 5
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 1], expected, rtol=1e-3)
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 0], -np.array(expected), rtol=1e-3)
