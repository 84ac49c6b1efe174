"""Input checks of arrays in one compiled pass (no temporary arrays, one call per check)."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["finite_nonnegative_mixture", "first_outside", "first_zero_row"]


@njit(cache=True)
def _all_finite(x):
    for v in x.flat:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def finite_nonnegative_mixture(weights, means, covs):
    """Check a Gaussian mixture's arrays (any shapes and layouts): 0 if every entry is finite
    and every weight ``>= 0``, 1 if some entry is NaN or infinite, 2 if a weight is negative
    (all finite)."""
    if not (_all_finite(weights) and _all_finite(means) and _all_finite(covs)):
        return 1
    for v in weights.flat:
        if v < 0.0:
            return 2
    return 0


@njit(cache=True)
def first_outside(x, lo, hi):
    """The first index ``i`` of the 1-D ``x`` with ``x[i]`` NaN or outside ``[lo, hi]``, or -1."""
    for i in range(x.shape[0]):
        if not (x[i] >= lo and x[i] <= hi):
            return i
    return -1


@njit(cache=True)
def first_zero_row(x):
    """The first row of the 2-D integer ``x`` whose entries are all zero, or -1."""
    for i in range(x.shape[0]):
        nonzero = False
        for j in range(x.shape[1]):
            nonzero |= x[i, j] != 0
        if not nonzero:
            return i
    return -1
