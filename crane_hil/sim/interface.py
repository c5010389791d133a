"""What the simulated bus and the device emulators need from a plant.

One plant instance is shared by the simulated arm bus and the simulated force sensor (or by the
Dynamixel and DynPick emulators in one process); it is not thread-safe by itself: callers that use it
from several threads hold ``plant.lock``.
"""

from __future__ import annotations

import abc
import threading
from collections.abc import Callable

import numpy as np


class Plant(abc.ABC):
    """A physical arm-plus-dummy plant stepped at its own timestep (<= 1 ms)."""

    n_joints: int = 7

    def __init__(self) -> None:
        self.lock = threading.RLock()
        #: called as ``law(q, dq) -> tau`` every ``torque_law_period`` s of plant time while the
        #: plant advances (a servo's own control loop); None: torques are held between calls
        self.torque_law: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
        self.torque_law_period = 0.001

    def set_torque_law(self, law: Callable[[np.ndarray, np.ndarray], np.ndarray] | None,
                       period: float = 0.001) -> None:
        """Let ``law`` set the joint torques every ``period`` s of plant time (None: stop)."""
        self.torque_law = law
        self.torque_law_period = float(period)

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Simulated time, s."""

    @property
    @abc.abstractmethod
    def timestep(self) -> float:
        """Physics timestep, s."""

    @abc.abstractmethod
    def reset(self, q0: np.ndarray) -> None:
        """Put the arm at rest at ``q0`` (rad, (7,)), dummy unloaded, time 0, impulse 0."""

    @abc.abstractmethod
    def apply_joint_torques(self, tau: np.ndarray) -> None:
        """Motor torque at the joints, N*m, (7,); held until the next call (zero-order hold)."""

    @abc.abstractmethod
    def advance_to(self, t: float) -> None:
        """Step the physics until ``time >= t`` (no-op if already there); with a torque law,
        the law sets the torques at the start of every one of its periods."""

    def apply_checked_torques(self, tau: np.ndarray) -> None:
        """:meth:`apply_joint_torques` for a caller that already holds ``tau`` as a finite float64
        (7,) array (a backend that checked its input once): a plant may skip its own check."""
        self.apply_joint_torques(tau)

    def read_joints(self, q_out: np.ndarray, dq_out: np.ndarray) -> None:
        """Copy the joint positions (rad) into ``q_out`` and the velocities (rad/s) into
        ``dq_out`` (float64 (7,) each): the per-tick read without new arrays."""
        q_out[:] = self.joint_positions()
        dq_out[:] = self.joint_velocities()

    @abc.abstractmethod
    def joint_positions(self) -> np.ndarray:
        """rad, (7,)."""

    @abc.abstractmethod
    def joint_velocities(self) -> np.ndarray:
        """rad/s, (7,)."""

    @abc.abstractmethod
    def contact_force(self) -> np.ndarray:
        """Force the robot exerts on the dummy, N, (3,), base frame (pressing down: negative z)."""

    @abc.abstractmethod
    def contact_impulse(self) -> np.ndarray:
        """Time integral of ``contact_force`` since reset, N*s, (3,)."""

    @abc.abstractmethod
    def sensor_wrench(self) -> np.ndarray:
        """What the six-axis sensor under the dummy measures, (6,) = (F [N], M [N*m]), in the
        sensor frame (its z axis up, origin at its top plate), without offset or noise."""

    def sensor_wrench_values(self) -> list[float]:
        """:meth:`sensor_wrench` as six Python floats (the per-tick read of the simulated sensor;
        a plant may give them without the array)."""
        return np.asarray(self.sensor_wrench(), dtype=float).tolist()
