"""Compiled double-integrator step with speed bound and walls (numba, cached on disk): the
kernel of :class:`rfs_swarm_env.swarm.dynamics.DoubleIntegrator`."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["integrate"]


@njit(cache=True)
def integrate(x, u, dt, vmax, lo, hi, reflect, mask):
    """In-place double-integrator step of ``x (n, 4)`` under ``u (n, 2)`` (already clipped and
    noisy): exact zero-order hold, speed clamp to ``vmax``, then walls on ``[lo, hi]``
    (reflect: mirror position, negate velocity component; else clip position, zero it).
    Only rows with ``mask (n,)`` (or every row when ``mask`` has length 0) move."""
    n = x.shape[0]
    h = 0.5 * dt * dt
    every = mask.shape[0] == 0
    for i in range(n):
        if not every and not mask[i]:
            continue
        for a in range(2):
            x[i, a] += dt * x[i, 2 + a] + h * u[i, a]
            x[i, 2 + a] += dt * u[i, a]
        s2 = x[i, 2] * x[i, 2] + x[i, 3] * x[i, 3]
        if s2 > vmax * vmax:
            f = vmax / math.sqrt(s2)
            x[i, 2] *= f
            x[i, 3] *= f
        for a in range(2):
            p = x[i, a]
            if p < lo[a] or p > hi[a]:
                if reflect:
                    p = 2.0 * lo[a] - p if p < lo[a] else 2.0 * hi[a] - p
                    x[i, 2 + a] = -x[i, 2 + a]
                else:
                    x[i, 2 + a] = 0.0
                x[i, a] = min(max(p, lo[a]), hi[a])
