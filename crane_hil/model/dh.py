"""The article's forward kinematics: modified (Craig) Denavit-Hartenberg, Table 1 (docs/method.md).

An independent reference for the MJCF/Pinocchio model (tests compare the two); the controller uses
:mod:`crane_hil.model.robot`. Frame i follows frame i-1 by

    T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i),    all a = 0,

with theta_i = q_i (no offsets, no sign flips: the URDF's -y axes of J2, J4 and J6 are what
alpha = +pi/2, +pi/2, +pi/2 before them produce). Frame 7 with d7 = 0.095 m is the impactor
tip (TCP), oriented like the tool flange.
"""

from __future__ import annotations

import numpy as np

#: d_i, m (Table 1): d1 = base to the J2 centre, d3 upper arm, d5 forearm, d7 J6 centre to the TCP
DH_D = np.array([0.105, 0.0, 0.250, 0.0, 0.250, 0.0, 0.095])
#: alpha_{i-1}, rad, listed under joint i (Table 1)
DH_ALPHA = np.array([0.0, np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2])
DH_D.setflags(write=False)
DH_ALPHA.setflags(write=False)


def dh_transforms(q: np.ndarray) -> np.ndarray:
    """Homogeneous transforms of frames 1..7 in the base frame.

    q: joint angles, rad, shape (..., 7) (any leading batch shape).
    Returns shape (..., 7, 4, 4); entry [..., i] is frame i+1.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 7:
        raise ValueError(f"expected 7 joint angles in the last axis, got shape {q.shape}")
    batch = q.shape[:-1]
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(DH_ALPHA), np.sin(DH_ALPHA)
    # Rx(alpha) Rz(theta) Tz(d), written out:
    link = np.zeros(batch + (7, 4, 4))
    link[..., 0, 0] = ct
    link[..., 0, 1] = -st
    link[..., 1, 0] = st * ca
    link[..., 1, 1] = ct * ca
    link[..., 1, 2] = -sa
    link[..., 1, 3] = -sa * DH_D
    link[..., 2, 0] = st * sa
    link[..., 2, 1] = ct * sa
    link[..., 2, 2] = ca
    link[..., 2, 3] = ca * DH_D
    link[..., 3, 3] = 1.0
    frames = np.empty_like(link)
    frames[..., 0, :, :] = link[..., 0, :, :]
    for i in range(1, 7):
        frames[..., i, :, :] = frames[..., i - 1, :, :] @ link[..., i, :, :]
    return frames


def dh_fk(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCP pose by modified DH.

    q: rad, (..., 7). Returns (position m (..., 3), rotation (..., 3, 3)), base frame.
    """
    tcp = dh_transforms(q)[..., 6, :, :]
    return tcp[..., :3, 3], tcp[..., :3, :3]
