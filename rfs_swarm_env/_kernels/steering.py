"""Compiled covariance-steering law (numba, cached on disk), batch-first: the kernel of
:func:`rfs_swarm_env.swarm.steering.feedback_accelerations`, threaded over the sets (swarms)
by the package's thread policy."""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from rfs_swarm_env._kernels.threads import parallel_kernel

__all__ = ["feedback"]


@parallel_kernel(cache=True)
def _feedback(x, g, mu, c, r, amax, mask, out):
    every = mask.shape[1] == 0
    for s in prange(x.shape[0]):
        for i in range(x.shape[1]):
            if not every and not mask[s, i]:
                out[s, i, 0] = 0.0
                out[s, i, 1] = 0.0
                continue
            k = g[s, i]
            e0 = mu[s, k, 0] - x[s, i, 0]
            e1 = mu[s, k, 1] - x[s, i, 1]
            e2 = mu[s, k, 2] - x[s, i, 2]
            e3 = mu[s, k, 3] - x[s, i, 3]
            a0 = c[s, k, 0] + c[s, k, 2] * e0 + c[s, k, 3] * e2
            a1 = c[s, k, 1] + c[s, k, 2] * e1 + c[s, k, 3] * e3
            d = math.sqrt(e0 * e0 + e1 * e1)
            rk = r[s, k]
            if d > rk:
                kj = 0.25 * (c[s, k, 3] * c[s, k, 3]) * (1.0 - rk / d)
                a0 += kj * e0
                a1 += kj * e1
            out[s, i, 0] = min(max(a0, -amax), amax)
            out[s, i, 1] = min(max(a1, -amax), amax)


def feedback(x, g, mu, c, r, amax, mask):
    """Accelerations ``(S, n, 2)`` of the steering law for states ``x (S, n, 4)`` in groups
    ``g (S, n)`` around ``mu (S, K, 4)`` under commands ``c (S, K, 4)`` with join radii
    ``r (S, K)``, clipped to ``amax``; rows outside ``mask (S, n)`` (shape ``(S, 0)``: every
    row) get zero. The law is :mod:`rfs_swarm_env.swarm.steering`'s."""
    out = np.empty(x.shape[:2] + (2,))
    _feedback(x, g, mu, c, r, amax, mask, out, work=x.shape[0] * x.shape[1], tasks=x.shape[0])
    return out
