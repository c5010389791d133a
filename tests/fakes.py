"""Test doubles shared by several test modules."""

import numpy as np

from crane_hil.sim.interface import Plant


class WrenchPlant(Plant):
    """A plant that only has a settable sensor wrench (F [N], M [N*m]), sensor frame."""

    def __init__(self) -> None:
        super().__init__()
        self.wrench = np.zeros(6)

    time = property(lambda self: 0.0)
    timestep = property(lambda self: 0.001)

    def reset(self, q0) -> None: ...
    def apply_joint_torques(self, tau) -> None: ...
    def advance_to(self, t) -> None: ...
    def joint_positions(self):
        return np.zeros(7)

    def joint_velocities(self):
        return np.zeros(7)

    def contact_force(self):
        return self.wrench[:3].copy()

    def contact_impulse(self):
        return np.zeros(3)

    def sensor_wrench(self):
        return self.wrench.copy()
