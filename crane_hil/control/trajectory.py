"""The command trajectory of the clamping experiment (docs/method.md, article Section III-B).

Hold the start pose for ``hold_s``; move along z (downward when ``target_z`` is below the start) at
``speed`` with a trapezoidal velocity profile whose acceleration is bounded by ``max_accel``
(triangular if the distance is too short to reach ``speed``); then hold at ``target_z``. x, y and
the orientation stay at the start pose. The article's profile is a 250 mm/s move with unstated
acceleration; 5 m/s² adds 50 ms of ramp at each end.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class TaskCommand(NamedTuple):
    """The task-space command at one instant, base frame.

    position: (3,), m. rotation: (3, 3). velocity: twist (6,), m/s then rad/s.
    acceleration: (6,), m/s² then rad/s².
    """

    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def _read_only(values: np.ndarray) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


class ClampTrajectory:
    """Hold, trapezoidal move along z to ``target_z`` (m), hold. Times in s, speed m/s, accel
    m/s²."""

    def __init__(self, start_position: np.ndarray, start_rotation: np.ndarray, hold_s: float = 2.2,
                 speed: float = 0.25, target_z: float = 0.060, max_accel: float = 5.0) -> None:
        if speed <= 0 or max_accel <= 0 or hold_s < 0:
            raise ValueError("speed and max_accel must be > 0 and hold_s >= 0")
        self.start_position = _read_only(np.reshape(start_position, 3))
        self.rotation = _read_only(np.reshape(start_rotation, (3, 3)))
        self.hold_s = float(hold_s)
        self.target_z = float(target_z)
        distance = self.target_z - self.start_position[2]
        self.direction = math.copysign(1.0, distance)
        self.distance = abs(distance)
        peak = min(float(speed), math.sqrt(max_accel * self.distance))
        self.peak_speed = peak
        self.accel = float(max_accel)
        self.ramp_s = peak / max_accel
        self.cruise_s = (self.distance - peak * self.ramp_s) / peak if peak > 0 else 0.0
        self.end_s = self.hold_s + 2.0 * self.ramp_s + self.cruise_s
        self._zero6 = _read_only(np.zeros(6))
        # the two holds are one command each (read-only arrays): built once, handed out per tick
        end = self.start_position.copy()
        end[2] += self.direction * self.distance
        self._holds = (TaskCommand(self.start_position, self.rotation, self._zero6, self._zero6),
                       TaskCommand(_read_only(end), self.rotation, self._zero6, self._zero6))

    def _profile(self, tau: float) -> tuple[float, float, float]:
        """Distance (m), speed (m/s) and acceleration (m/s²) along the move, tau s after start."""
        a, peak, ramp, cruise = self.accel, self.peak_speed, self.ramp_s, self.cruise_s
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if tau < ramp:
            return 0.5 * a * tau * tau, a * tau, a
        if tau < ramp + cruise:
            return 0.5 * peak * ramp + peak * (tau - ramp), peak, 0.0
        if tau < 2.0 * ramp + cruise:
            rest = 2.0 * ramp + cruise - tau
            return self.distance - 0.5 * a * rest * rest, a * rest, -a
        return self.distance, 0.0, 0.0

    def sample(self, t: float) -> TaskCommand:
        """The command at time t (s since the start of the run)."""
        tau = t - self.hold_s
        if tau <= 0.0:
            return self._holds[0]
        if tau >= 2.0 * self.ramp_s + self.cruise_s:
            return self._holds[1]
        s, v, acc = self._profile(tau)
        position = self.start_position.copy()
        position[2] += self.direction * s
        if v == 0.0 and acc == 0.0:
            return TaskCommand(position, self.rotation, self._zero6, self._zero6)
        velocity = np.zeros(6)
        velocity[2] = self.direction * v
        acceleration = np.zeros(6)
        acceleration[2] = self.direction * acc
        return TaskCommand(position, self.rotation, velocity, acceleration)
