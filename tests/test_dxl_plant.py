"""A small plant for the Dynamixel tests: seven decoupled joints, J*ddq = tau - b*dq (exact step).

Used where the MuJoCo plant is not needed (protocol and register semantics); it is a real
:class:`~crane_hil.sim.interface.Plant`, so the emulator cannot tell it from MuJoCo.
"""

from __future__ import annotations

import numpy as np
import pytest

from crane_hil.sim.interface import Plant


class DecoupledPlant(Plant):
    """inertia J (kg*m^2) and damping b (N*m*s/rad) per joint; steps of ``timestep`` s, each
    integrated exactly for constant torque: dq(t) = dq_inf + (dq0 - dq_inf) e^(-t b/J)."""

    def __init__(self, inertia: float = 0.01, damping: float = 0.5, timestep: float = 0.001):
        super().__init__()
        self.inertia, self.damping, self._dt = inertia, damping, timestep
        self._t = 0.0
        self._q = np.zeros(7)
        self._dq = np.zeros(7)
        self._tau = np.zeros(7)
        self.torque_log: list[tuple[float, np.ndarray]] = []

    @property
    def time(self) -> float:
        return self._t

    @property
    def timestep(self) -> float:
        return self._dt

    def reset(self, q0) -> None:
        self._t = 0.0
        self._q = np.array(q0, dtype=float)
        self._dq = np.zeros(7)
        self._tau = np.zeros(7)

    def apply_joint_torques(self, tau) -> None:
        self._tau = np.array(tau, dtype=float)
        self.torque_log.append((self._t, self._tau.copy()))

    def advance_to(self, t: float) -> None:
        a = self.damping / self.inertia
        while self._t < t - 1e-12:
            dq_inf = self._tau / self.damping
            decay = np.exp(-a * self._dt)
            dq_new = dq_inf + (self._dq - dq_inf) * decay
            self._q += dq_inf * self._dt + (self._dq - dq_inf) * (1 - decay) / a
            self._dq = dq_new
            self._t += self._dt

    def joint_positions(self) -> np.ndarray:
        return self._q.copy()

    def joint_velocities(self) -> np.ndarray:
        return self._dq.copy()

    def contact_force(self) -> np.ndarray:
        return np.zeros(3)

    def contact_impulse(self) -> np.ndarray:
        return np.zeros(3)

    def sensor_wrench(self) -> np.ndarray:
        return np.zeros(6)


def test_decoupled_plant_matches_closed_form():
    plant = DecoupledPlant(inertia=0.02, damping=0.4, timestep=0.001)
    plant.reset(np.zeros(7))
    plant.apply_joint_torques(np.full(7, 0.2))
    plant.advance_to(0.5)
    a = 0.4 / 0.02
    t = plant.time
    dq = 0.2 / 0.4 * (1 - np.exp(-a * t))
    q = 0.2 / 0.4 * (t - (1 - np.exp(-a * t)) / a)
    assert plant.joint_velocities() == pytest.approx(np.full(7, dq), rel=1e-9)
    assert plant.joint_positions() == pytest.approx(np.full(7, q), rel=1e-9)
