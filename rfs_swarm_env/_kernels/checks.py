"""Input checks of arrays in one compiled pass (no temporary arrays, one call per check)."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["finite_nonnegative_mixture"]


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
