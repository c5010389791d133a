"""Pose error [19]: position difference and the exact base-frame rotation vector."""

import numpy as np
import pytest

from crane_hil.control.pose import pose_error, rotate_by_vector, rotation_error


def rodrigues(rotation_vector: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(rotation_vector)
    if angle == 0:
        return np.eye(3)
    k = rotation_vector / angle
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew


@pytest.mark.parametrize("angle_deg", [1e-4, 0.5, 10.0, 90.0, 150.0, 170.0])
def test_rotation_error_is_the_exact_rotation_vector(angle_deg):
    rng = np.random.default_rng(int(angle_deg * 1000) % 2**32)
    base = rodrigues(rng.normal(size=3))
    axis = rng.normal(size=3)
    phi = np.deg2rad(angle_deg) * axis / np.linalg.norm(axis)
    reference = rodrigues(phi) @ base
    np.testing.assert_allclose(rotation_error(reference, base), phi, atol=1e-9)
    e = pose_error(np.array([0.3, 0.1, 0.2]), reference, np.array([0.25, 0.1, 0.3]), base)
    np.testing.assert_allclose(e[:3], [0.05, 0.0, -0.1], atol=1e-15)
    np.testing.assert_allclose(e[3:], phi, atol=1e-9)
    # the same vector in the tool frame, rotated into the base frame: R log(R^T R_ref)
    tool = rotation_error(base.T @ reference, np.eye(3))
    np.testing.assert_allclose(base @ tool, phi, atol=1e-9)


def test_rotation_error_rate_is_the_base_frame_angular_velocity():
    """R(t) = exp(ω t) R0 (ω in the base frame, as in the Jacobian's angular rows): e = −ω t."""
    omega = np.array([0.3, -0.2, 0.5])
    start = rodrigues(np.array([0.1, 1.2, -0.4]))
    for t in (0.01, 0.5):
        np.testing.assert_allclose(rotation_error(start, rodrigues(omega * t) @ start), -omega * t,
                                   atol=1e-9)


def test_rotate_by_vector_inverts_the_error():
    start = rodrigues(np.array([0.2, -0.3, 0.9]))
    phi = np.array([0.4, 0.1, -0.2])
    np.testing.assert_allclose(rotation_error(rotate_by_vector(phi, start), start), phi, atol=1e-12)
