"""The rigid-body quantities one control tick needs, computed once per tick by the robot model."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RobotTerms(NamedTuple):
    """Model terms at one state (q, dq). Base frame throughout; TCP = the impactor tip site.

    position: TCP position, m, (3,).
    rotation: TCP orientation, (3, 3) rotation matrix, columns = tool axes in the base frame.
    jacobian: geometric Jacobian of the TCP, (6, 7): rows 0-2 linear velocity of the TCP point,
        rows 3-5 angular velocity, both expressed in the base frame (pinocchio LOCAL_WORLD_ALIGNED).
    mass: joint-space inertia M(q), (7, 7), kg*m^2 (includes the armature of the model).
    coriolis: Coriolis matrix C(q, dq), (7, 7), with dM/dt = C + C^T.
    gravity: gravity torque g(q), (7,), N*m.
    """

    position: np.ndarray
    rotation: np.ndarray
    jacobian: np.ndarray
    mass: np.ndarray
    coriolis: np.ndarray
    gravity: np.ndarray
