"""Compiled kernels of the simulator's hot path (numba, cached on disk).

- :func:`divergence_terms` (re-exported from :mod:`rfs_swarm_env._kernels.divergence`): every
  quantity the reward needs in one pass over an unbatched pair of mixtures.
- :func:`group_moments`: moment matching per group (agents or PHD components).
- :func:`cholesky_lower` (:func:`rfs_swarm_env._kernels.linalg.cholesky_batch`): Cholesky
  factors for the observation encoding.
- :func:`integrate`: the double-integrator step with speed bound and walls.

The fused GM-PHD scan of the observers is :mod:`rfs_swarm_env._kernels.phd`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rfs_swarm_env._kernels.divergence import divergence_terms  # noqa: F401 (re-export)
from rfs_swarm_env._kernels.linalg import cholesky_batch as cholesky_lower  # noqa: F401


@njit(cache=True)
def group_moments(labels, x, n_groups, w, covs, use_covs, floor, fb_means, fb_covs):
    """Moment-matched Gaussian per group (see :func:`rfs_swarm_env.swarm.simulator.moment_match`).

    Parameters
    ----------
    labels : (n,) int, x : (n, d), n_groups : int, w : (n,) weights,
    covs : (n, d, d) member covariances (read only if ``use_covs``), floor : float,
    fb_means : (K, d), fb_covs : (K, d, d) used for groups of zero weight.

    Returns
    -------
    W (K,), mu (K, d), cov (K, d, d)
    """
    n, d = x.shape
    W = np.zeros(n_groups)
    mu = np.zeros((n_groups, d))
    cov = np.zeros((n_groups, d, d))
    for i in range(n):
        k = labels[i]
        W[k] += w[i]
        for a in range(d):
            mu[k, a] += w[i] * x[i, a]
    for k in range(n_groups):
        if W[k] > 0.0:
            for a in range(d):
                mu[k, a] /= W[k]
    for i in range(n):
        k = labels[i]
        for a in range(d):
            da = x[i, a] - mu[k, a]
            for b in range(a + 1):
                c = w[i] * da * (x[i, b] - mu[k, b])
                if use_covs:
                    c += w[i] * covs[i, a, b]
                cov[k, a, b] += c
    for k in range(n_groups):
        if W[k] > 0.0:
            for a in range(d):
                for b in range(a + 1):
                    v = cov[k, a, b] / W[k]
                    cov[k, a, b] = v
                    cov[k, b, a] = v
                cov[k, a, a] += floor
        else:
            for a in range(d):
                mu[k, a] = fb_means[k, a]
                for b in range(d):
                    cov[k, a, b] = fb_covs[k, a, b]
    return W, mu, cov


@njit(cache=True)
def integrate(x, u, dt, vmax, lo, hi, reflect):
    """In-place double-integrator step of ``x (n, 4)`` under ``u (n, 2)`` (already clipped and
    noisy): exact zero-order hold, speed clamp to ``vmax``, then walls on ``[lo, hi]``
    (reflect: mirror position, negate velocity component; else clip position, zero it)."""
    n = x.shape[0]
    h = 0.5 * dt * dt
    for i in range(n):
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
