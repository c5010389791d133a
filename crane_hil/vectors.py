"""Small vector helpers shared by the transports and the simulation (no crane-hil dependencies)."""

from __future__ import annotations

import numpy as np


def cross3(a, b) -> np.ndarray:
    """a x b for two 3-vectors (np.cross costs ~20 us a call; this ~1 us)."""
    a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else (float(a[0]), float(a[1]), float(a[2]))
    b0, b1, b2 = b.tolist() if isinstance(b, np.ndarray) else (float(b[0]), float(b[1]), float(b[2]))
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))
