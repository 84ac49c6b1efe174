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

__all__ = [
    "ESTIMATE_CORES",
    "ESTIMATE_GIVEN",
    "ESTIMATE_TRUTH",
    "commander_groups",
    "core_membership",
    "group_moments",
    "nearest_groups",
]

# What :func:`commander_groups` takes as the commander's estimate of a set's groups:
ESTIMATE_TRUTH = 0  # the true groups themselves
ESTIMATE_CORES = 1  # the true groups' cores around the centres (straggler gating)
ESTIMATE_GIVEN = 2  # given (a filter's groups): read, never written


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


@njit(cache=True, inline="always")
def _nearest_point(px, py, mu, P, var, likelihood, eligible, any_ok):
    """The nearest group of the point ``(px, py)`` of one set: ``mu (K, 2)``, ``P (K, 2, 2)``
    (read when ``var <= 0``), ``eligible (K,)`` (ignored unless ``any_ok``)."""
    best, arg = np.inf, 0
    for k in range(mu.shape[0]):
        dx = px - mu[k, 0]
        dy = py - mu[k, 1]
        if var > 0.0:
            d2 = (dx * dx + dy * dy) / var
        else:
            a, b, c = P[k, 0, 0], P[k, 0, 1], P[k, 1, 1]
            det = a * c - b * b
            d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
            if likelihood:
                d2 = d2 + math.log(det)
        if any_ok and not eligible[k]:
            d2 = np.inf
        if d2 < best:
            best, arg = d2, k
    return arg


@parallel_kernel(cache=True)
def _nearest(p, mu, P, var, likelihood, eligible, out):
    n_sets, n = p.shape[0], p.shape[1]
    for s in prange(n_sets):
        any_ok = False
        for k in range(mu.shape[1]):
            any_ok = any_ok or eligible[s, k]
        for i in range(n):
            out[s, i] = _nearest_point(
                p[s, i, 0], p[s, i, 1], mu[s], P[s], var, likelihood, eligible[s], any_ok
            )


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


@njit(cache=True, inline="always")
def _in_core(px, py, centre, r):
    """1.0 if the point ``(px, py)`` lies within ``r`` of ``centre (>= 2,)``, else 0."""
    dx = px - centre[0]
    dy = py - centre[1]
    return 1.0 if dx * dx + dy * dy <= r * r else 0.0


@parallel_kernel(cache=True)
def _core(p, labels, centres, radii, out):
    for s in prange(p.shape[0]):
        for i in range(p.shape[1]):
            k = labels[s, i]
            out[s, i] = _in_core(p[s, i, 0], p[s, i, 1], centres[s, k], radii[s, k])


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


_CHUNK = 64  # sets per task of :func:`_commander` (one scratch allocation per task)


@njit(cache=True, inline="always")
def _maximum(a, b):
    """``numpy.maximum(a, b)`` of two floats (a NaN propagates)."""
    return a if a >= b or a != a else b


@njit(cache=True, inline="always")
def _zero(W, mu, cov):
    W[:] = 0.0
    mu[:] = 0.0
    cov[:] = 0.0


@njit(cache=True, inline="always")
def _set_groups(x, lab, w, core, estimate, floor, fb, centres, join, out):
    """One set's true groups of members ``x (n, 4)`` (``lab (n,)``, weights ``w (n,)``, zero:
    absent) with the fallbacks ``fb = (means (K, 4), covs (K, 4, 4))``, and with
    ``ESTIMATE_CORES`` the join radii and the cores' groups around ``centres = (means, covs)``
    (also their fallbacks); ``join = (join_radius, join_sigmas, no_covs)``, ``out = (W, mu,
    cov, eW, emu, ecov, radii)`` (overwritten; the estimate's only with ``ESTIMATE_CORES``)."""
    join_radius, join_sigmas, no_covs = join
    W, mu, cov, eW, emu, ecov, radii = out
    _zero(W, mu, cov)
    _moments(lab, x, w, no_covs, False, floor, fb[0], fb[1], W, mu, cov)
    if estimate != ESTIMATE_CORES:
        return
    cm, cc = centres
    for k in range(W.shape[0]):  # steering.join_radii
        sigma = math.sqrt(_maximum(0.5 * (cov[k, 0, 0] + cov[k, 1, 1]), 0.0))
        radii[k] = _maximum(join_radius, join_sigmas * sigma)
    for i in range(x.shape[0]):
        k = lab[i]
        core[i] = 0.0 if w[i] == 0.0 else w[i] * _in_core(x[i, 0], x[i, 1], cm[k], radii[k])
    _zero(eW, emu, ecov)
    _moments(lab, x, core, no_covs, False, floor, cm, cc, eW, emu, ecov)


@parallel_kernel(cache=True)
def _commander(x, alive, groups, fb, centres, estimate, params, join, out, new_groups, changed):
    """See :func:`commander_groups`; ``params = (floor, reassign, var, likelihood, exists)``."""
    floor, reassign, var, likelihood, exists = params
    W, mu, cov, eW, emu, ecov, radii = out
    fm, fc = fb
    cm, cc = centres
    n, n_sets = x.shape[1], x.shape[0]
    n_k = eW.shape[1]
    for c in prange((n_sets + _CHUNK - 1) // _CHUNK):  # scratch per chunk of sets
        idx_c = np.empty(n, dtype=np.int64)
        lab_c = np.empty(n, dtype=np.int64)
        xs_c = np.empty((n, x.shape[2]))
        w_c = np.ones(n)
        core_c = np.empty(n)
        el = np.empty(n_k, dtype=np.bool_)
        for s in range(c * _CHUNK, min(n_sets, (c + 1) * _CHUNK)):
            m = 0  # the alive members, in slot order (the dead add nothing to any sum)
            for i in range(n):
                new_groups[s, i] = groups[s, i]
                if alive[s, i]:
                    idx_c[m] = i
                    lab_c[m] = groups[s, i]
                    for a in range(x.shape[2]):
                        xs_c[m, a] = x[s, i, a]
                    m += 1
            idx, lab, xs, w, core = idx_c[:m], lab_c[:m], xs_c[:m], w_c[:m], core_c[:m]
            out_s = (W[s], mu[s], cov[s], eW[s], emu[s], ecov[s], radii[s])
            fb_s, centres_s = (fm[s], fc[s]), (cm[s], cc[s])
            _set_groups(xs, lab, w, core, estimate, floor, fb_s, centres_s, join, out_s)
            ch = False
            if reassign:
                any_ok = False
                for k in range(n_k):  # groups.present
                    el[k] = eW[s, k] >= exists
                    any_ok = any_ok or el[k]
                for j in range(m):
                    g = _nearest_point(
                        xs[j, 0], xs[j, 1], emu[s], ecov[s], var, likelihood, el, any_ok
                    )
                    if g != lab[j]:
                        ch = True
                        new_groups[s, idx[j]] = g
                        lab[j] = g
                if ch:
                    _set_groups(xs, lab, w, core, estimate, floor, fb_s, centres_s, join, out_s)
            changed[s] = ch


def commander_groups(
    x, alive, groups, fb_means, fb_covs, estimate, centres, centre_covs, est, radii, params, join
):
    """The true groups, the commander's estimate and the re-assignment of every set, in one
    pass per set (the batched simulator's group update; the Python homes of its rules are
    :func:`rfs_swarm_env.swarm.groups.moment_match`,
    :func:`rfs_swarm_env.swarm.groups.assign_groups`,
    :func:`rfs_swarm_env.swarm.observers.core_weights` and
    :func:`rfs_swarm_env.swarm.steering.join_radii`, whose composition it equals bit for bit).

    Per set: the moment-matched true groups of the alive members (``groups``; a group without
    members keeps the fallback ``fb_means``, ``fb_covs`` with weight 0); the commander's
    estimate by ``estimate`` (``ESTIMATE_TRUTH``: the true groups; ``ESTIMATE_CORES``: the join
    radii of the true groups and the moment-matched cores, the members within their group's
    radius of ``centres``, which with ``centre_covs`` are also the fallbacks; ``ESTIMATE_GIVEN``:
    ``est`` as given); with ``reassign`` every alive member then joins its nearest group of the
    estimate (eligible: weight ``>= exists``) and, where a member changed group, the set's groups
    are computed again with the new labels.

    Parameters
    ----------
    x : (S, n, 4) members, alive : (S, n) bool, groups : (S, n) int (read where alive),
    fb_means : (S, K, 4), fb_covs : (S, K, 4, 4), estimate : int (``ESTIMATE_*``),
    centres : (S, K, 4), centre_covs : (S, K, 4, 4) (read with ``ESTIMATE_CORES``),
    est : (W (S, K), mu (S, K, 4), cov (S, K, 4, 4)), the given estimate
    (``ESTIMATE_GIVEN``; else ignored), radii : (S, K) the join radii (kept unless
    ``ESTIMATE_CORES``), params : (floor, reassign, var, likelihood, exists) as
    :func:`group_moments` and :func:`nearest_groups`, join : (join_radius, join_sigmas).

    Returns
    -------
    truth : (W (S, K), mu (S, K, 4), cov (S, K, 4, 4)), estimate : the same (the truth's
    arrays with ``ESTIMATE_TRUTH``, ``est`` with ``ESTIMATE_GIVEN``), radii (S, K) (a new
    array), new_groups (S, n) int (a new array), changed (S,) bool.
    """
    s, n, d = x.shape
    k = fb_means.shape[1]
    truth = (np.empty((s, k)), np.empty((s, k, d)), np.empty((s, k, d, d)))
    if estimate == ESTIMATE_CORES:
        est = (np.empty((s, k)), np.empty((s, k, d)), np.empty((s, k, d, d)))
    elif estimate == ESTIMATE_TRUTH:
        est = truth
    radii = np.array(radii, dtype=np.float64)
    new_groups = np.empty((s, n), dtype=np.int64)
    changed = np.empty(s, dtype=np.bool_)
    floor, reassign, var, likelihood, exists = params
    _commander(
        x, alive, groups, (fb_means, fb_covs), (centres, centre_covs), estimate,
        (float(floor), bool(reassign), float(var), bool(likelihood), float(exists)),
        (float(join[0]), float(join[1]), np.zeros((1, d, d))), (*truth, *est, radii),
        new_groups, changed, work=s * n * k, tasks=(s + _CHUNK - 1) // _CHUNK,
    )  # fmt: skip
    return truth, est, radii, new_groups, changed
