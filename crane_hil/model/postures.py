"""Named postures of the CRANE-X7 (no Pinocchio here, so configuration can import it cheaply)."""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET

import numpy as np

from crane_hil.resources import data_file

#: the clamping experiment's start posture (docs/method.md), deg, joints 1..7: the one definition;
#: the configuration's default ([experiment] start_posture_deg), the model and the emulator use it
START_POSTURE_DEG = (0.0, -20.0, 0.0, -90.0, 0.0, -70.0, 0.0)


def start_posture_rad() -> np.ndarray:
    """:data:`START_POSTURE_DEG` in rad, (7,), read-only."""
    q = np.deg2rad(np.asarray(START_POSTURE_DEG, dtype=float))
    q.setflags(write=False)
    return q


@functools.cache
def joint_limits_deg() -> tuple[tuple[float, float], ...]:
    """The position limits of joints 1..7 as ``sim/crane_x7.xml`` gives them (the model and the
    plant load that file; read here with the standard library), ((low, high), ...) in deg."""
    root = ET.parse(data_file("sim", "crane_x7.xml")).getroot()
    ranges = {j.get("name"): j.get("range") for j in root.iter("joint")}
    limits = []
    for i in range(1, 8):
        low, high = (math.degrees(float(v)) for v in ranges[f"joint{i}"].split())
        limits.append((low, high))
    return tuple(limits)
