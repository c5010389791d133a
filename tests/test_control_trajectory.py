"""The clamping command trajectory (SPEC §4)."""

import numpy as np
import pytest

from crane_hil.control.trajectory import ClampTrajectory

START = np.array([0.32043, 0.0, 0.15942])
DOWN = np.diag([1.0, -1.0, -1.0])


def test_hold_descend_with_bounded_speed_and_acceleration_then_hold():
    traj = ClampTrajectory(START, DOWN, hold_s=2.2, speed=0.25, target_z=0.060, max_accel=5.0)
    t = np.arange(0.0, 8.0, 0.001)
    samples = [traj.sample(ti) for ti in t]
    z = np.array([s.position[2] for s in samples])
    vz = np.array([s.velocity[2] for s in samples])
    az = np.array([s.acceleration[2] for s in samples])
    assert np.all(z[t <= 2.2] == START[2])
    assert np.all(np.abs(z[t >= traj.end_s] - 0.060) < 1e-12)
    assert traj.end_s == pytest.approx(2.2 + 0.09942 / 0.25 + 0.25 / 5.0)
    assert vz.min() == pytest.approx(-0.25) and vz.max() == 0.0
    assert np.abs(az).max() == pytest.approx(5.0)
    # velocity and acceleration are the derivatives of the position
    np.testing.assert_allclose(np.gradient(z, t), vz, atol=0.25 * 5.0 * 0.001 * 2 + 1e-3)
    assert np.abs(np.diff(vz)).max() / 0.001 <= 5.0 + 1e-9
    for s in samples[::500]:
        np.testing.assert_array_equal(s.position[:2], START[:2])
        np.testing.assert_array_equal(s.rotation, DOWN)
        assert np.all(s.velocity[[0, 1, 3, 4, 5]] == 0)


def test_short_move_is_triangular():
    traj = ClampTrajectory(START, DOWN, hold_s=0.0, speed=0.25, target_z=START[2] - 0.002,
                           max_accel=5.0)
    assert traj.peak_speed == pytest.approx(np.sqrt(5.0 * 0.002))
    assert traj.sample(10.0).position[2] == pytest.approx(START[2] - 0.002)
    assert traj.sample(traj.ramp_s).velocity[2] == pytest.approx(-traj.peak_speed, rel=1e-6)
