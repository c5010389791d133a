"""The small vector helpers against the numpy operations they stand for, bit for bit."""

import itertools

import numpy as np

from crane_hil.vectors import _clip_fallback, clip, cross3


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=float).view(np.int64)


def test_clip_is_minimum_of_maximum_bit_for_bit_with_nan_infinities_and_signed_zeros():
    rng = np.random.default_rng(5)
    special = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1.0, -1.0, np.nextafter(1.0, 2.0)]
    x = np.concatenate([rng.normal(0.0, 3.0, 20_000), special])
    assert isinstance(clip, np.ufunc)  # numpy's own, found
    for clip_fn, (low, high) in itertools.product(
        (clip, _clip_fallback), ((-1.0, 1.0), (-np.inf, 2.5), (0.5, 0.5))
    ):
        lo, hi = np.full(len(x), low), np.full(len(x), high)
        want = np.minimum(np.maximum(x, lo), hi)
        assert np.array_equal(_bits(clip_fn(x, lo, hi)), _bits(want))
        out = np.empty_like(x)
        assert clip_fn(x, lo, hi, out=out) is out and np.array_equal(_bits(out), _bits(want))
        inplace = x.copy()
        clip_fn(inplace, lo, hi, out=inplace)  # the input as the output, as the per-tick calls do
        assert np.array_equal(_bits(inplace), _bits(want))


def test_cross3_is_np_cross():
    rng = np.random.default_rng(6)
    for _ in range(200):
        a, b = rng.normal(size=3), rng.normal(size=3)
        assert np.array_equal(cross3(a, b), np.cross(a, b))
