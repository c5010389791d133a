"""Named postures of the CRANE-X7 (no Pinocchio here, so configuration can import it cheaply)."""

from __future__ import annotations

import numpy as np

#: the clamping experiment's start posture (docs/method.md), deg, joints 1..7: the one definition;
#: the configuration's default ([experiment] start_posture_deg), the model and the emulator use it
START_POSTURE_DEG = (0.0, -20.0, 0.0, -90.0, 0.0, -70.0, 0.0)


def start_posture_rad() -> np.ndarray:
    """:data:`START_POSTURE_DEG` in rad, (7,), read-only."""
    q = np.deg2rad(np.asarray(START_POSTURE_DEG, dtype=float))
    q.setflags(write=False)
    return q
