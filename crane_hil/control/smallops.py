"""Cheaper spellings of numpy operations on the controller's 3- to 7-vectors: the same numbers.

On arrays this small a numpy call costs its dispatch, not its arithmetic, and some calls cost
more than they need to (measured on the 2-core VM, numpy 2, Python 3.11):

- a matrix product with ``@`` (the matmul gufunc, 0.6-0.9 us): ``a.dot(b)`` reaches the same BLAS
  call (gemv, gemm, dot) with the same operands in 0.33-0.5 us, so the tick's products are written
  ``a.dot(b)``;
- a reduction to one bool (``ndarray.any``/``all``, ``np.logical_or.reduce``): 0.7-0.9 us. The same
  answer from the 1-D array's ``tolist()`` and Python's ``any``/``all`` takes 0.1 us;
- a NamedTuple's constructor is a Python function, 0.25-0.45 us with 2 to 22 fields:
  :data:`new_tuple` builds the same tuple in 0.1-0.2 us;
- a ufunc with a Python float (or an ``np.float64``) operand converts that scalar on every call:
  ``v * 0.5`` takes 0.45-0.5 us where ``v * w`` takes 0.3 us. A 0-d float64 array is taken as it
  is, with the same IEEE arithmetic, so the blocks keep their per-tick constants (dt, filter
  weights, thresholds) as :func:`constant` arrays.
"""

from __future__ import annotations

import numpy as np


def any_true(values: np.ndarray) -> bool:
    """``values.any()`` of a 1-D array (bool, or numbers: non-zero is true, NaN too)."""
    return any(values.tolist())


def all_true(values: np.ndarray) -> bool:
    """``values.all()`` of a 1-D array (bool, or numbers: non-zero is true, NaN too)."""
    return all(values.tolist())


#: ``new_tuple(Record, (a, b, ...))`` builds the NamedTuple ``Record(a, b, ...)`` without its
#: Python-level ``__new__`` (0.15-0.3 us a call; the blocks return one each tick). It does not
#: count the values: tests/test_control_tick_outputs.py checks every such call's record
new_tuple = tuple.__new__


def constant(value: float) -> np.ndarray:
    """``value`` as a read-only 0-d float64 array, for the ufuncs' scalar operand."""
    array = np.array(float(value))
    array.setflags(write=False)
    return array
