"""Compiled double-integrator step with speed bound and walls (numba, cached on disk): the
kernel of :class:`rfs_swarm_env.swarm.dynamics.DoubleIntegrator`."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["integrate"]


@njit(cache=True)
def integrate(x, u, noise, noise_std, amax, dt, vmax, lo, hi, reflect, mask):
    """In-place double-integrator step of ``x (n, 4)`` under ``u (n, 2)``.

    Per moving row: the acceleration clipped per axis to ``amax``, plus ``noise_std *
    noise`` (``noise (n, 2)``; length 0: no noise), the exact zero-order hold, the speed
    clamp to ``vmax``, then walls on ``[lo, hi]`` (reflect: mirror position, negate velocity
    component; else clip position, zero it). Only rows with ``mask (n,)`` (or every row when
    ``mask`` has length 0) move. Returns False, and moves nothing, if a moving row's ``u`` is
    not finite.
    """
    n = x.shape[0]
    every = mask.shape[0] == 0
    noisy = noise.shape[0] > 0
    for i in range(n):  # check first: bad input leaves every state unchanged
        if (every or mask[i]) and not (math.isfinite(u[i, 0]) and math.isfinite(u[i, 1])):
            return False
    h = 0.5 * dt * dt
    for i in range(n):
        if not every and not mask[i]:
            continue
        for a in range(2):
            ua = min(max(u[i, a], -amax), amax)
            if noisy:
                ua = ua + noise_std * noise[i, a]
            x[i, a] += dt * x[i, 2 + a] + h * ua
            x[i, 2 + a] += dt * ua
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
    return True
