"""Compiled moment matching per group (numba, cached on disk): the kernel of
:func:`rfs_swarm_env.swarm.groups.moment_match`."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["group_moments"]


@njit(cache=True)
def group_moments(labels, x, n_groups, w, covs, use_covs, floor, fb_means, fb_covs):
    """Moment-matched Gaussian per group (see :func:`rfs_swarm_env.swarm.groups.moment_match`).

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
