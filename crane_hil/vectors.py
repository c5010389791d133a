"""Small vector helpers shared by the transports and the simulation (no crane-hil dependencies)."""

from __future__ import annotations

import importlib

import numpy as np


def _clip_fallback(x, low, high, out=None):
    """clip from the two ufuncs that give its values (where numpy's own is not found)."""
    return np.minimum(np.maximum(x, low, out=out), high, out=out)


def _clip_ufunc():
    """numpy's own clip ufunc (what ``np.clip`` calls after its Python-level argument handling:
    np.clip costs ~2.7 us a call on a 7-vector, np.minimum(np.maximum()) ~1.4 us, the ufunc
    ~0.6 us). It lives in a private module (numpy._core in numpy 2, numpy.core in 1.26); where
    it is not found, the two ufuncs that give the same values stand in."""
    for module in ("numpy._core.umath", "numpy.core.umath"):
        try:
            found = getattr(importlib.import_module(module), "clip", None)
        except ImportError:
            continue
        if isinstance(found, np.ufunc) and (found.nin, found.nout) == (3, 1):
            return found
    return _clip_fallback


#: clip(x, low, high, out=None): elementwise min(max(x, low), high), bit for bit what
#: np.minimum(np.maximum(x, low), high) gives (NaN propagates, signed zeros kept), in one call
clip = _clip_ufunc()


def cross3(a, b) -> np.ndarray:
    """a x b for two 3-vectors (np.cross costs ~20 us a call; this ~1 us)."""
    a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else (float(a[0]), float(a[1]), float(a[2]))
    b0, b1, b2 = b.tolist() if isinstance(b, np.ndarray) else (float(b[0]), float(b[1]), float(b[2]))
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))
