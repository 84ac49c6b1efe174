"""Compiled group rules (numba, cached on disk), batch-first: moment matching per group, the
nearest group of points and the core membership of the steering law.

Every kernel takes a leading batch axis of independent sets (the batched simulator's swarms;
one set is a batch of one) and runs threaded over the sets by the package's thread policy
(:mod:`rfs_swarm_env._kernels.threads`); a set's result never depends on the others. The
Python homes are :func:`rfs_swarm_env.swarm.groups.moment_match`,
:func:`rfs_swarm_env.swarm.groups.assign_groups` and
:func:`rfs_swarm_env.swarm.observers.core_weights`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.threads import parallel_kernel

__all__ = ["core_membership", "group_moments", "nearest_groups"]


@njit(cache=True, inline="always")
def _scatter4(labels, x, w, mu, cov):
    """The weighted scatter ``cov[k] += w_i d_i d_i^T`` (lower triangle, ``d_i = x_i - mu_k``)
    of 4-D members without member covariances, unrolled: the same products in the same order
    as the general loop of :func:`_moments`, so the same bits."""
    for i in range(x.shape[0]):
        wi = w[i]
        if wi == 0.0:
            continue
        k = labels[i]
        d0 = x[i, 0] - mu[k, 0]
        d1 = x[i, 1] - mu[k, 1]
        d2 = x[i, 2] - mu[k, 2]
        d3 = x[i, 3] - mu[k, 3]
        w0, w1, w2, w3 = wi * d0, wi * d1, wi * d2, wi * d3
        cov[k, 0, 0] += w0 * d0
        cov[k, 1, 0] += w1 * d0
        cov[k, 1, 1] += w1 * d1
        cov[k, 2, 0] += w2 * d0
        cov[k, 2, 1] += w2 * d1
        cov[k, 2, 2] += w2 * d2
        cov[k, 3, 0] += w3 * d0
        cov[k, 3, 1] += w3 * d1
        cov[k, 3, 2] += w3 * d2
        cov[k, 3, 3] += w3 * d3


@njit(cache=True, inline="always")
def _moments(labels, x, w, covs, use_covs, floor, fb_means, fb_covs, W, mu, cov):
    """One set: ``W (K,)``, ``mu (K, d)``, ``cov (K, d, d)`` (zeroed) of members ``x (n, d)``
    with ``labels (n,)`` and weights ``w (n,)``."""
    n, d = x.shape
    n_groups = W.shape[0]
    for i in range(n):  # members of weight 0 (dead agents, empty slots) add nothing
        wi = w[i]
        if wi == 0.0:
            continue
        k = labels[i]
        W[k] += wi
        for a in range(d):
            mu[k, a] += wi * x[i, a]
    for k in range(n_groups):
        if W[k] > 0.0:
            for a in range(d):
                mu[k, a] /= W[k]
    if d == 4 and not use_covs:
        _scatter4(labels, x, w, mu, cov)
    else:
        da = np.empty(d)
        for i in range(n):
            wi = w[i]
            if wi == 0.0:
                continue
            k = labels[i]
            for a in range(d):
                da[a] = x[i, a] - mu[k, a]
            for a in range(d):
                wa = wi * da[a]
                for b in range(a + 1):
                    c = wa * da[b]
                    if use_covs:
                        c += wi * covs[i, a, b]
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


@parallel_kernel(cache=True)
def _group_moments(labels, x, w, covs, use_covs, floor, fb_means, fb_covs, W, mu, cov):
    for s in prange(x.shape[0]):
        c = covs[s] if use_covs else covs[0]
        _moments(
            labels[s], x[s], w[s], c, use_covs, floor, fb_means[s], fb_covs[s], W[s], mu[s], cov[s]
        )


def group_moments(labels, x, n_groups, w, covs, use_covs, floor, fb_means, fb_covs):
    """Moment-matched Gaussian per group of each set (see
    :func:`rfs_swarm_env.swarm.groups.moment_match`).

    Parameters
    ----------
    labels : (S, n) int, x : (S, n, d), n_groups : int, w : (S, n) weights,
    covs : (S, n, d, d) member covariances (read only if ``use_covs``; else any (1, 1, d, d)),
    floor : float, fb_means : (S, K, d), fb_covs : (S, K, d, d) used for groups of zero weight.

    Returns
    -------
    W (S, K), mu (S, K, d), cov (S, K, d, d)
    """
    s, n, d = x.shape
    W = np.zeros((s, n_groups))
    mu = np.zeros((s, n_groups, d))
    cov = np.zeros((s, n_groups, d, d))
    _group_moments(
        labels, x, w, covs, use_covs, floor, fb_means, fb_covs, W, mu, cov, work=s * n, tasks=s
    )
    return W, mu, cov


@parallel_kernel(cache=True)
def _nearest(p, mu, P, var, likelihood, eligible, out):
    n_sets, n = p.shape[0], p.shape[1]
    k_groups = mu.shape[1]
    for s in prange(n_sets):
        any_ok = False
        for k in range(k_groups):
            any_ok = any_ok or eligible[s, k]
        for i in range(n):
            best, arg = np.inf, 0
            for k in range(k_groups):
                dx = p[s, i, 0] - mu[s, k, 0]
                dy = p[s, i, 1] - mu[s, k, 1]
                if var > 0.0:
                    d2 = (dx * dx + dy * dy) / var
                else:
                    a, b, c = P[s, k, 0, 0], P[s, k, 0, 1], P[s, k, 1, 1]
                    det = a * c - b * b
                    d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
                    if likelihood:
                        d2 = d2 + math.log(det)
                if any_ok and not eligible[s, k]:
                    d2 = np.inf
                if d2 < best:
                    best, arg = d2, k
            out[s, i] = arg


def nearest_groups(p, mu, P, var, likelihood, eligible):
    """Nearest group of each point of each set (see
    :func:`rfs_swarm_env.swarm.groups.assign_groups`).

    Parameters
    ----------
    p : (S, n, 2) positions, mu : (S, K, 2) group positions, P : (S, K, 2, 2) position
    covariances (read when ``var <= 0``), var : float (``> 0``: ``var I`` for every group),
    likelihood : bool (add ``ln det P``), eligible : (S, K) bool (all False: every group).

    Returns
    -------
    labels (S, n) int64: the first group of smallest distance.
    """
    out = np.zeros(p.shape[:2], dtype=np.int64)
    _nearest(
        p,
        mu,
        P,
        var,
        likelihood,
        eligible,
        out,
        work=p.shape[0] * p.shape[1] * mu.shape[1],
        tasks=p.shape[0],
    )
    return out


@parallel_kernel(cache=True)
def _core(p, labels, centres, radii, out):
    for s in prange(p.shape[0]):
        for i in range(p.shape[1]):
            k = labels[s, i]
            dx = p[s, i, 0] - centres[s, k, 0]
            dy = p[s, i, 1] - centres[s, k, 1]
            r = radii[s, k]
            out[s, i] = 1.0 if dx * dx + dy * dy <= r * r else 0.0


def core_membership(p, labels, centres, radii):
    """1.0 for the points of each set within their group's radius of its centre, else 0.

    Parameters
    ----------
    p : (S, n, 2), labels : (S, n) int, centres : (S, K, >= 2), radii : (S, K).

    Returns
    -------
    (S, n) float64
    """
    out = np.empty(p.shape[:2])
    _core(p, labels, centres, radii, out, work=p.shape[0] * p.shape[1], tasks=p.shape[0])
    return out
