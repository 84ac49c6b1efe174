"""Compiled kernels of the simulator's hot path (numba, cached on disk).

- :func:`divergence_terms` (re-exported from :mod:`rfs_swarm_env._kernels.divergence`): every
  quantity the reward needs in one pass over an unbatched pair of mixtures.
- :func:`group_moments`: moment matching per group (agents or PHD components).
- :func:`cholesky_lower` (:func:`rfs_swarm_env._kernels.linalg.cholesky_batch`): Cholesky
  factors for the observation encoding.
- :func:`integrate`: the double-integrator step with speed bound and walls.
- :func:`phd_step` / :func:`phd_step_serial`: one fused GM-PHD scan (Vo & Ma 2006: predict,
  update with range-limited detection probability, prune, merge, cap) for a batch of observers
  of the planar constant-velocity model, with measurement gating and on-demand inverse
  covariances in the merge; tested against :mod:`rfs_swarm_env.gm.phd` (the reference filter).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.divergence import divergence_terms  # noqa: F401 (re-export)
from rfs_swarm_env._kernels.linalg import cholesky_batch as cholesky_lower  # noqa: F401
from rfs_swarm_env._kernels.linalg import lse_add as _lse_add
from rfs_swarm_env._kernels.linalg import spd_inverse as _inv4
from rfs_swarm_env._kernels.overlaps import compile_parallel_and_serial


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


# --------------------------------------------------------------------------- fused GM-PHD step
@njit(cache=True, inline="always")
def _merge_candidate(e, best, alive, em, U, trace, ec, rank, cand, n_cand):
    """Append ``rank[e]`` to ``cand`` if component ``e`` is alive and within the merge gate of
    ``best`` (squared position distance ``<= U trace``); returns the new count."""
    if not alive[e]:
        return n_cand
    d0 = em[e, 0] - em[best, 0]
    d1 = em[e, 1] - em[best, 1]
    if e != best and d0 * d0 + d1 * d1 > U * trace[ec[e]]:
        return n_cand
    cand[n_cand] = rank[e]
    return n_cand + 1


@njit(cache=True)
def _merge_grid(em, ne, ec, trace, U):
    """Cell lists for the greedy merge: entry ``e`` (position ``em[e, :2]``) is listed in
    every cell of side ``h`` that its disc of radius ``sqrt(U trace[ec[e]])`` (slightly
    widened against rounding) touches; entries touching more than 64 cells go to one shared
    list. Returns ``x0, y0, h, nx, ny, start (nx ny + 1), items, big, n_big``."""
    rho = np.empty(ne)
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    for e in range(ne):
        rho[e] = math.sqrt(max(U * trace[ec[e]], 0.0)) * (1.0 + 1e-9) + 1e-12
        x0 = min(x0, em[e, 0])
        x1 = max(x1, em[e, 0])
        y0 = min(y0, em[e, 1])
        y1 = max(y1, em[e, 1])
    if ne == 0:
        x0, y0, x1, y1 = 0.0, 0.0, 0.0, 0.0
    # cell side: the median radius, at least extent / sqrt(4 ne) (at most ~4 ne cells)
    h = np.median(rho) if ne else 1.0
    h = max(h, max(x1 - x0, y1 - y0) / math.sqrt(4.0 * ne + 1.0), 1e-9)
    nx = int((x1 - x0) / h) + 1
    ny = int((y1 - y0) / h) + 1
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    big = np.empty(ne, dtype=np.int64)
    n_big = 0
    lox = np.empty(ne, dtype=np.int64)
    hix = np.empty(ne, dtype=np.int64)
    loy = np.empty(ne, dtype=np.int64)
    hiy = np.empty(ne, dtype=np.int64)
    for e in range(ne):
        lox[e] = min(max(math.floor((em[e, 0] - rho[e] - x0) / h), 0), nx - 1)
        hix[e] = min(max(math.floor((em[e, 0] + rho[e] - x0) / h), 0), nx - 1)
        loy[e] = min(max(math.floor((em[e, 1] - rho[e] - y0) / h), 0), ny - 1)
        hiy[e] = min(max(math.floor((em[e, 1] + rho[e] - y0) / h), 0), ny - 1)
        if (hix[e] - lox[e] + 1) * (hiy[e] - loy[e] + 1) > 64:
            big[n_big] = e
            n_big += 1
            lox[e] = 1
            hix[e] = 0  # empty range: not listed in cells
            continue
        for ix in range(lox[e], hix[e] + 1):
            for iy in range(loy[e], hiy[e] + 1):
                counts[ix * ny + iy + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    items = np.empty(start[-1], dtype=np.int64)
    for e in range(ne):
        for ix in range(lox[e], hix[e] + 1):
            for iy in range(loy[e], hiy[e] + 1):
                items[fill[ix * ny + iy]] = e
                fill[ix * ny + iy] += 1
    return x0, y0, h, nx, ny, start, items, big[:n_big], n_big


@njit(cache=True)
def _observer_step(
    w,
    m,
    P,
    n_src,
    kind,
    F,
    Q,
    ps,
    pd_peak,
    rng2,
    sensor,
    R,
    Z,
    mask,
    kappa,
    T,
    U,
    gate,
    jmax,
    out_w,
    out_m,
    out_P,
    out_u,
):
    """One observer: predict, update, prune, merge, cap (see :func:`phd_step`)."""
    n_all = w.shape[0]
    # ---- predict (kind 0: survivor, 1: newborn (no p_s, no missed term), 2: static birth)
    pw = np.zeros(n_all)
    pm = np.zeros((n_all, 4))
    pP = np.zeros((n_all, 4, 4))
    tmp = np.zeros((4, 4))
    n = 0
    for i in range(n_src):
        if not w[i] > 0.0:
            continue
        if kind[i] == 2:
            pw[n] = w[i]
            for a in range(4):
                pm[n, a] = m[i, a]
                for b in range(4):
                    pP[n, a, b] = P[i, a, b]
        else:
            pw[n] = w[i] * (ps if kind[i] == 0 else 1.0)
            for a in range(4):
                s = 0.0
                for b in range(4):
                    s += F[a, b] * m[i, b]
                pm[n, a] = s
            for a in range(4):
                for b in range(4):
                    s = 0.0
                    for c in range(4):
                        s += F[a, c] * P[i, c, b]
                    tmp[a, b] = s
            for a in range(4):
                for b in range(a + 1):
                    s = Q[a, b]
                    for c in range(4):
                        s += tmp[a, c] * F[b, c]
                    pP[n, a, b] = s
                    pP[n, b, a] = s
        kind[n] = kind[i] if kind[i] == 1 else 0  # reuse: 1 = newborn after compaction
        n += 1
    # ---- innovation quantities per predicted component (H = [I 0])
    pdj = np.zeros(n)
    lpw = np.zeros(n)  # ln(p_D w)
    Si = np.zeros((n, 3))  # S^-1 entries (00, 01, 11)
    lnorm = np.zeros(n)  # -0.5 ln det(2 pi S)
    K = np.zeros((n, 4, 2))
    Pp = np.zeros((n, 4, 4))
    for j in range(n):
        dx = pm[j, 0] - sensor[0]
        dy = pm[j, 1] - sensor[1]
        pdj[j] = pd_peak if dx * dx + dy * dy <= rng2 else 0.0
        lpw[j] = math.log(pdj[j] * pw[j]) if pdj[j] > 0.0 else -np.inf
        s00 = pP[j, 0, 0] + R[0, 0]
        s01 = pP[j, 0, 1] + R[0, 1]
        s11 = pP[j, 1, 1] + R[1, 1]
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        Si[j, 0], Si[j, 1], Si[j, 2] = i00, i01, i11
        lnorm[j] = -0.5 * math.log(det) - math.log(2.0 * math.pi)
        for a in range(4):
            K[j, a, 0] = pP[j, a, 0] * i00 + pP[j, a, 1] * i01
            K[j, a, 1] = pP[j, a, 0] * i01 + pP[j, a, 1] * i11
        for a in range(4):
            for b in range(a + 1):
                v = pP[j, a, b] - K[j, a, 0] * pP[j, 0, b] - K[j, a, 1] * pP[j, 1, b]
                v2 = pP[j, b, a] - K[j, b, 0] * pP[j, 0, a] - K[j, b, 1] * pP[j, 1, a]
                Pp[j, a, b] = 0.5 * (v + v2)
                Pp[j, b, a] = 0.5 * (v + v2)
    # ---- weights: log numerators within the gate, log denominators per measurement
    n_z = Z.shape[0]
    lk = math.log(kappa) if kappa > 0.0 else -np.inf
    lden = np.full(n_z, -np.inf)
    n_pairs = 0
    for z in range(n_z):
        if not mask[z]:
            out_u[z] = 0.0
            continue
        acc = lk
        for j in range(n):
            if pdj[j] <= 0.0:
                continue
            dx = Z[z, 0] - pm[j, 0]
            dy = Z[z, 1] - pm[j, 1]
            q = Si[j, 0] * dx * dx + 2.0 * Si[j, 1] * dx * dy + Si[j, 2] * dy * dy
            if q > gate:
                continue
            n_pairs += 1
            acc = _lse_add(acc, lpw[j] - 0.5 * q + lnorm[j])
        lden[z] = acc
        out_u[z] = math.exp(lk - acc) if acc > -np.inf else 1.0
    # ---- emit surviving components (w > T); covariance by table index
    cap = n + n_pairs
    ew = np.zeros(cap)
    em = np.zeros((cap, 4))
    ec = np.zeros(cap, dtype=np.int64)  # < n: predicted cov j; >= n: posterior cov j - n
    ne = 0
    for j in range(n):
        if kind[j] == 1:
            continue
        v = (1.0 - pdj[j]) * pw[j]
        if v > T:
            ew[ne] = v
            for a in range(4):
                em[ne, a] = pm[j, a]
            ec[ne] = j
            ne += 1
    for z in range(n_z):
        if not mask[z] or lden[z] == -np.inf:
            continue
        for j in range(n):
            if pdj[j] <= 0.0:
                continue
            dx = Z[z, 0] - pm[j, 0]
            dy = Z[z, 1] - pm[j, 1]
            q = Si[j, 0] * dx * dx + 2.0 * Si[j, 1] * dx * dy + Si[j, 2] * dy * dy
            if q > gate:
                continue
            v = math.exp(lpw[j] - 0.5 * q + lnorm[j] - lden[z])
            if v > T:
                ew[ne] = v
                for a in range(4):
                    em[ne, a] = pm[j, a] + K[j, a, 0] * dx + K[j, a, 1] * dy
                ec[ne] = n + j
                ne += 1
    # ---- inverse covariances of the table entries that are used
    inv = np.zeros((2 * n, 4, 4))
    trace = np.zeros(2 * n)
    have = np.zeros(2 * n, dtype=np.bool_)
    L = np.zeros((4, 4))
    Li = np.zeros((4, 4))
    for c in range(2 * n):
        src = pP[c] if c < n else Pp[c - n]
        trace[c] = src[0, 0] + src[1, 1]  # position block
    # ---- greedy merge (heaviest first, lowest index on ties), then cap
    alive = np.ones(ne, dtype=np.bool_)
    by_weight = np.argsort(-ew[:ne], kind="mergesort")
    cw = np.zeros(ne)
    cm = np.zeros((ne, 4))
    cP = np.zeros((ne, 4, 4))
    members = np.zeros(ne, dtype=np.int64)
    mu = np.zeros(4)
    # a candidate e of a cluster lies within rho_e = sqrt(U trace_e) of the cluster's first
    # member: d^T P^-1 d >= dp^T P_pp^-1 dp (minimum over the velocity difference, a Schur
    # complement) >= |dp|^2 / trace(P_pp). Each entry is listed in the grid cells its disc
    # touches (entries touching too many cells in one shared list), so a cluster looks at one
    # cell; candidates are visited in increasing x (the order of the former x-window scan).
    by_x = np.argsort(em[:ne, 0])
    rank = np.empty(ne, dtype=np.int64)
    for t in range(ne):
        rank[by_x[t]] = t
    g_x0, g_y0, g_h, g_nx, g_ny, g_start, g_items, g_big, n_big = _merge_grid(em, ne, ec, trace, U)
    cand = np.empty(ne, dtype=np.int64)
    # early stop (exact): once ``jmax`` clusters exist and the weight not yet merged is below
    # the jmax-th heaviest cluster, no later cluster can enter the capped output
    rem = 0.0
    for e in range(ne):
        rem += ew[e]
    slack = 1e-9 * rem  # covers the rounding of the running difference
    top = np.full(jmax, -np.inf)  # the jmax heaviest cluster weights, ascending
    n_c = 0
    for r in range(ne):
        best = by_weight[r]
        if not alive[best]:
            continue
        tw = 0.0
        n_mem = 0
        for a in range(4):
            mu[a] = 0.0
        n_cand = 0
        ix = min(max(math.floor((em[best, 0] - g_x0) / g_h), 0), g_nx - 1)
        iy = min(max(math.floor((em[best, 1] - g_y0) / g_h), 0), g_ny - 1)
        cell = ix * g_ny + iy
        for t in range(g_start[cell], g_start[cell + 1]):
            n_cand = _merge_candidate(g_items[t], best, alive, em, U, trace, ec, rank, cand, n_cand)
        for t in range(n_big):
            n_cand = _merge_candidate(g_big[t], best, alive, em, U, trace, ec, rank, cand, n_cand)
        if n_cand > 32:
            cand[:n_cand].sort()
        else:  # insertion sort: the usual handful of candidates
            for t in range(1, n_cand):
                cv = cand[t]
                k = t - 1
                while k >= 0 and cand[k] > cv:
                    cand[k + 1] = cand[k]
                    k -= 1
                cand[k + 1] = cv
        for t in range(n_cand):
            e = by_x[cand[t]]
            d0 = em[e, 0] - em[best, 0]
            d1 = em[e, 1] - em[best, 1]
            c = ec[e]
            d2_ = em[e, 2] - em[best, 2]
            d3 = em[e, 3] - em[best, 3]
            if not have[c]:  # inverse covariances on demand
                if not _inv4(pP[c] if c < n else Pp[c - n], inv[c], L, Li):
                    return False
                have[c] = True
            G = inv[c]
            q = (
                G[0, 0] * d0 * d0
                + G[1, 1] * d1 * d1
                + G[2, 2] * d2_ * d2_
                + G[3, 3] * d3 * d3
                + 2.0
                * (
                    G[0, 1] * d0 * d1
                    + G[0, 2] * d0 * d2_
                    + G[0, 3] * d0 * d3
                    + G[1, 2] * d1 * d2_
                    + G[1, 3] * d1 * d3
                    + G[2, 3] * d2_ * d3
                )
            )
            if q <= U:
                members[n_mem] = e
                n_mem += 1
                alive[e] = False
                tw += ew[e]
                for a in range(4):
                    mu[a] += ew[e] * em[e, a]
        for a in range(4):
            mu[a] /= tw
        for t in range(n_mem):
            e = members[t]
            c = ec[e]
            src = pP[c] if c < n else Pp[c - n]
            for a in range(4):
                da = mu[a] - em[e, a]
                for b in range(a + 1):
                    cP[n_c, a, b] += ew[e] * (src[a, b] + da * (mu[b] - em[e, b]))
        for a in range(4):
            for b in range(a + 1):
                v = cP[n_c, a, b] / tw
                cP[n_c, a, b] = v
                cP[n_c, b, a] = v
            cm[n_c, a] = mu[a]
        cw[n_c] = tw
        n_c += 1
        rem -= tw
        if tw > top[0]:
            k = 0
            while k + 1 < jmax and top[k + 1] < tw:
                top[k] = top[k + 1]
                k += 1
            top[k] = tw
        if n_c >= jmax and rem + slack < top[0]:
            break
    order = np.argsort(-cw[:n_c], kind="mergesort")
    keep = min(n_c, jmax)
    for r in range(jmax):
        if r < keep:
            k = order[r]
            out_w[r] = cw[k]
            for a in range(4):
                out_m[r, a] = cm[k, a]
                for b in range(4):
                    out_P[r, a, b] = cP[k, a, b]
        else:
            out_w[r] = 0.0
            for a in range(4):
                out_m[r, a] = 0.0
                for b in range(4):
                    out_P[r, a, b] = 1.0 if a == b else 0.0
    return True


def _phd_step(
    w,
    m,
    P,
    n_src,
    kind,
    F,
    Q,
    ps,
    pd_peak,
    rng2,
    sensors,
    R,
    Z,
    mask,
    kappa,
    T,
    U,
    gate,
    jmax,
    out_w,
    out_m,
    out_P,
    out_u,
    ok,
):
    """Fused GM-PHD predict + update + prune + merge + cap for ``B`` observers (parallel).

    Linear Gaussian CV model with ``H = [I_2 0]``; detection probability ``pd_peak`` for a
    predicted component whose mean lies within ``sqrt(rng2)`` of the observer's ``sensors[b]``
    (0 outside); clutter intensity ``kappa[b]``. Source components (``w, m, P`` of shape
    ``(B, S)``, ``(B, S, 4)``, ``(B, S, 4, 4)``; the first ``n_src[b]`` are used) have ``kind``
    0 (posterior of the last scan: predicted with survival ``ps``), 1 (measurement-driven
    newborn: predicted without survival, no missed-detection term) or 2 (static birth: already
    in the predicted space). Measurement-component pairs with squared Mahalanobis innovation
    ``> gate`` are treated as zero (a relative contribution ``< exp(-gate / 2)``). Pruning
    (``w <= T``), greedy merging (``U``) and the ``jmax`` cap follow Vo & Ma (2006, Table II).
    Outputs: posterior ``(B, jmax)`` sorted by decreasing weight and zero padded; ``out_u``
    ``(B, M)`` the unexplained probability ``kappa / (kappa + sum_j p_D w_j q_j(z))``; ``ok``.
    """
    B = w.shape[0]
    for b in prange(B):
        kb = kind[b].copy()
        ok[b] = _observer_step(
            w[b],
            m[b],
            P[b],
            n_src[b],
            kb,
            F,
            Q,
            ps,
            pd_peak,
            rng2,
            sensors[b],
            R,
            Z[b],
            mask[b],
            kappa[b],
            T,
            U,
            gate,
            jmax,
            out_w[b],
            out_m[b],
            out_P[b],
            out_u[b],
        )


phd_step, phd_step_serial = compile_parallel_and_serial(_phd_step, cache=True)
