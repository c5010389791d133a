"""Pose error e = x_rsp − x [19] with a proper rotation error (no Euler-angle differences).

Convention: e = (p_rsp − p, log(R_rsp Rᵀ)), (6,), m and rad, both parts in the base frame. The
rotational part is the rotation vector φ with R_rsp = exp([φ]×) R, i.e. the rotation, about a
base-frame axis, that carries the current TCP orientation onto the reshaped command. It is
consistent with the Jacobian's angular rows (ω in the base frame, Ṙ = [ω]× R): for small errors
dφ/dt = ω_rsp − ω, so ė = ẋ_rsp − Jθ̇ in the same coordinates. Equivalently φ = R·log(Rᵀ R_rsp) (the
same vector written in the tool frame and rotated into the base frame). The log map is Pinocchio's
``log3`` (angles in [0, π]); near π the axis is ill-conditioned, which no controller with a sensible
command meets.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def rotation_error(rotation_ref: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """log(R_ref Rᵀ) as a base-frame rotation vector, rad, (3,). Both inputs (3, 3)."""
    return pin.log3(rotation_ref.dot(rotation.T))


def pose_error(
    position_ref: np.ndarray, rotation_ref: np.ndarray, position: np.ndarray, rotation: np.ndarray
) -> np.ndarray:
    """e = x_ref − x [19]: position difference (m) and :func:`rotation_error` (rad), (6,)."""
    return np.concatenate((position_ref - position, rotation_error(rotation_ref, rotation)))


def rotation_of_vector(rotation_vector: np.ndarray) -> np.ndarray:
    """exp([φ]×): the rotation about the base-frame rotation vector φ (rad, (3,)), (3, 3)."""
    return pin.exp3(rotation_vector)


def rotate_by_vector(rotation_vector: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """exp([φ]×) R: R rotated about the base-frame rotation vector φ (rad, (3,)), (3, 3)."""
    return rotation_of_vector(rotation_vector).dot(rotation)
