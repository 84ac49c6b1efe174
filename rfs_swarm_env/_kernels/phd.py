"""Compiled GM-PHD kernels (numba, cached on disk), parallel over observers.

Two kernels, both ``prange`` over the batch of ``B`` independent observers:

- :func:`prune_merge` implements Vo & Ma (2006), Table II (prune ``w <= T``, greedy merge within
  squared Mahalanobis distance ``U`` of the heaviest remaining component, cap at ``J_max``) for
  arbitrary mixtures. Components refer to their covariance through an index into a covariance
  table, so that the fused kernel can share one posterior covariance among all the measurement
  updates of a predicted component.
- :func:`update_reduce` fuses the GM-PHD measurement update with pruning and merging. The
  Kalman gain and posterior covariance of predicted component ``j`` do not depend on the
  measurement, so they are computed once per component; the ``J * M`` updated weights are
  computed in the log domain, and only components that survive pruning ever get a mean. No
  ``(B, J (M + 1), d, d)`` array is built.

Both return ``False`` (per observer) when a covariance that must be positive definite is not.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.threads import parallel_kernel

_LOG_2PI = math.log(2.0 * math.pi)
_NJIT = {"cache": True, "error_model": "numpy"}


@njit(**_NJIT)
def _cholesky_inverse(A, out, L):
    """``out = A^{-1}`` for a symmetric positive-definite ``A (d, d)``; returns ``(ok, ln det A)``.

    ``L`` is a ``(d, d)`` scratch array (receives the Cholesky factor).
    """
    d = A.shape[0]
    logdet = 0.0
    for i in range(d):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False, 0.0
                L[i, i] = math.sqrt(s)
                logdet += 2.0 * math.log(L[i, i])
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, d):
            L[i, j] = 0.0
    # out = L^{-T} L^{-1}: first invert L (lower triangular) into out's lower triangle.
    for j in range(d):
        for i in range(d):
            out[i, j] = 0.0
    for j in range(d):
        out[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, d):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * out[k, j]
            out[i, j] = s / L[i, i]
    # Linv is lower triangular in out; A^{-1} = Linv^T Linv, computed in place row by row.
    for i in range(d):
        for j in range(i, d):
            s = 0.0
            for k in range(j, d):
                s += out[k, i] * out[k, j]
            L[i, j] = s  # reuse L's upper triangle (incl. diagonal) as a buffer
    for i in range(d):
        for j in range(i, d):
            out[i, j] = L[i, j]
            out[j, i] = L[i, j]
    return True, logdet


@njit(**_NJIT)
def _cholesky_factor(A, L):
    """Cholesky factor of a symmetric ``A (d, d)`` into the lower triangle of ``L``, with the
    *reciprocals* of the diagonal on the diagonal; returns False if ``A`` is not positive
    definite. :func:`_mahalanobis` uses it."""
    d = A.shape[0]
    for i in range(d):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = 1.0 / math.sqrt(s)
            else:
                L[i, j] = s * L[j, j]
    return True


@njit(**_NJIT)
def _mahalanobis(L, diff, y):
    """``diff^T A^{-1} diff = |L^{-1} diff|^2`` by forward substitution (``L`` from
    :func:`_cholesky_factor`; ``y (d,)`` is scratch)."""
    d = diff.shape[0]
    total = 0.0
    for i in range(d):
        s = diff[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s * L[i, i]
        total += y[i] * y[i]
    return total


@njit(**_NJIT)
def _merge_one(w, mu, cidx, ctab, cfac, n, U, jmax, out_w, out_m, out_P):
    """Greedy Vo & Ma merge of the ``n`` (already pruned) components of one observer.

    ``w (n,)``, ``mu (n, d)``, ``cidx (n,)`` index the covariance table ``ctab (C, d, d)``;
    ``cfac (C, d, d)`` receives the Cholesky factors of the used covariances. The
    heaviest unassigned component (lowest index on ties) leads; every unassigned ``i`` with
    ``(m_i - m_lead)^T P_i^{-1} (m_i - m_lead) <= U`` joins its cluster; the cluster is replaced
    by its moment-matched Gaussian (total weight, weighted mean, weighted covariance plus the
    spread of the means). The exact pre-test ``|m_i - m_lead|^2 > U tr(P_i)`` (which implies a
    Mahalanobis distance ``> U``) skips most pairs, and only the components within
    ``max_i sqrt(U tr(P_i))`` of the leader in the first coordinate are visited (window in the
    components sorted by that coordinate). The ``min(#clusters, jmax)`` heaviest
    clusters are written, sorted by decreasing weight (stable), to ``out_*``; the remaining
    slots are zero padded (zero mean, identity covariance).

    Returns the number of written components, or -1 if a surviving covariance is not positive
    definite.
    """
    d = mu.shape[1]
    C = ctab.shape[0]
    state = np.zeros(C, dtype=np.int8)  # 0: unchecked, 1: factorised, 2: not PD
    bound = np.empty(C)
    for c in range(C):
        t = 0.0
        for a in range(d):
            t += ctab[c, a, a]
        bound[c] = U * t
    for i in range(n):  # every surviving covariance must be positive definite
        c = cidx[i]
        if state[c] == 0:
            state[c] = 1 if _cholesky_factor(ctab[c], cfac[c]) else 2
        if state[c] == 2:
            return -1
    order = np.argsort(-w[:n], kind="mergesort")  # heaviest first, lowest index on ties
    # Candidates of a leader lie within sqrt(max bound) of it in the first coordinate: scan
    # only that window of the components sorted by it.
    radius2 = 0.0
    for i in range(n):
        radius2 = max(radius2, bound[cidx[i]])
    radius = math.sqrt(radius2)
    x0 = np.empty(n)
    for i in range(n):
        x0[i] = mu[i, 0]
    xorder = np.argsort(x0)
    xsorted = x0[xorder]
    assigned = np.zeros(n, dtype=np.bool_)
    members = np.empty(n, dtype=np.int64)
    cl_w = np.empty(n)
    cl_m = np.empty((n, d))
    cl_P = np.empty((n, d, d))
    single = np.empty(n, dtype=np.int64)  # cluster -> its only member, or -1
    diff = np.empty(d)
    ybuf = np.empty(d)
    n_cl = 0
    for oi in range(n):
        lead = order[oi]
        if assigned[lead]:
            continue
        lo = np.searchsorted(xsorted, mu[lead, 0] - radius, side="left")
        hi = np.searchsorted(xsorted, mu[lead, 0] + radius, side="right")
        n_mem = 0
        for t in range(lo, hi):
            i = xorder[t]
            if assigned[i]:
                continue
            join = i == lead
            if not join:
                e2 = 0.0
                for a in range(d):
                    diff[a] = mu[i, a] - mu[lead, a]
                    e2 += diff[a] * diff[a]
                c = cidx[i]
                if e2 <= bound[c]:
                    join = _mahalanobis(cfac[c], diff, ybuf) <= U
            if join:
                members[n_mem] = i
                n_mem += 1
                assigned[i] = True
        if n_mem == 1:  # a lone component is its own moment match: copied at output time
            cl_w[n_cl] = w[lead]
            single[n_cl] = lead
            n_cl += 1
            continue
        single[n_cl] = -1
        tot = 0.0
        for a in range(d):
            cl_m[n_cl, a] = 0.0
        for k in range(n_mem):
            i = members[k]
            tot += w[i]
            for a in range(d):
                cl_m[n_cl, a] += w[i] * mu[i, a]
        for a in range(d):
            cl_m[n_cl, a] /= tot
            for b in range(d):
                cl_P[n_cl, a, b] = 0.0
        for k in range(n_mem):
            i = members[k]
            c = cidx[i]
            wi = w[i] / tot
            for a in range(d):
                diff[a] = mu[i, a] - cl_m[n_cl, a]
            for a in range(d):
                for b in range(a + 1):
                    cl_P[n_cl, a, b] += wi * (ctab[c, a, b] + diff[a] * diff[b])
        for a in range(d):
            for b in range(a):
                cl_P[n_cl, b, a] = cl_P[n_cl, a, b]
        cl_w[n_cl] = tot
        n_cl += 1
    order_cl = np.argsort(-cl_w[:n_cl], kind="mergesort")
    n_out = min(n_cl, jmax)
    for k in range(n_out):
        src = order_cl[k]
        out_w[k] = cl_w[src]
        i = single[src]
        if i >= 0:
            c = cidx[i]
            for a in range(d):
                out_m[k, a] = mu[i, a]
                for b in range(d):
                    out_P[k, a, b] = ctab[c, a, b]
        else:
            for a in range(d):
                out_m[k, a] = cl_m[src, a]
                for b in range(d):
                    out_P[k, a, b] = cl_P[src, a, b]
    for k in range(n_out, jmax):
        out_w[k] = 0.0
        for a in range(d):
            out_m[k, a] = 0.0
            for b in range(d):
                out_P[k, a, b] = 1.0 if a == b else 0.0
    return n_out


@parallel_kernel(**_NJIT)
def prune_merge(weights, means, covs, T, U, jmax, out_w, out_m, out_P, ok):
    """Prune + merge + cap for a batch of mixtures ``weights (B, N)``, ``means (B, N, d)``,
    ``covs (B, N, d, d)``; writes ``out_* (B, jmax, ...)`` and ``ok (B,)`` (False: a needed
    covariance is not positive definite)."""
    for bb in prange(weights.shape[0]):
        ok[bb] = _prune_merge_observer(bb, weights, means, covs, T, U, jmax, out_w, out_m, out_P)


@njit(**_NJIT)
def _prune_merge_observer(bb, weights, means, covs, T, U, jmax, out_w, out_m, out_P):
    """Observer ``bb`` of :func:`prune_merge`; returns False on a non-PD covariance."""
    N = weights.shape[1]
    d = means.shape[2]
    n = 0
    for i in range(N):
        if weights[bb, i] > T:
            n += 1
    w = np.empty(n)
    mu = np.empty((n, d))
    cidx = np.empty(n, dtype=np.int64)
    ctab = np.empty((n, d, d))
    cfac = np.empty((n, d, d))
    k = 0
    for i in range(N):
        if weights[bb, i] > T:
            w[k] = weights[bb, i]
            for a in range(d):
                mu[k, a] = means[bb, i, a]
                for b in range(d):
                    ctab[k, a, b] = covs[bb, i, a, b]
            cidx[k] = k
            k += 1
    return _merge_one(w, mu, cidx, ctab, cfac, n, U, jmax, out_w[bb], out_m[bb], out_P[bb]) >= 0


@njit(**_NJIT)
def _innovation(P, mean, H, R, S, Lm, PHt, Sinv_a, K_a, eta_a, post):
    """Per-component innovation: ``eta = H m``, ``S = H P H^T + R``, ``S^{-1}``,
    ``K = P H^T S^{-1}``, ``post = P - K H P`` (symmetrised). Returns ``(ok, ln det S)``."""
    d = P.shape[0]
    m = H.shape[0]
    for r in range(m):
        s = 0.0
        for c in range(d):
            s += H[r, c] * mean[c]
        eta_a[r] = s
    for r in range(d):
        for c in range(m):
            s = 0.0
            for q in range(d):
                s += P[r, q] * H[c, q]
            PHt[r, c] = s
    for r in range(m):
        for c in range(r + 1):
            s = R[r, c]
            t = R[c, r]
            for q in range(d):
                s += H[r, q] * PHt[q, c]
                t += H[c, q] * PHt[q, r]
            S[r, c] = 0.5 * (s + t)
            S[c, r] = S[r, c]
    res, logdet = _cholesky_inverse(S, Sinv_a, Lm)
    if not res:
        return False, 0.0
    for r in range(d):
        for c in range(m):
            s = 0.0
            for q in range(m):
                s += PHt[r, q] * Sinv_a[q, c]
            K_a[r, c] = s
    for r in range(d):
        for c in range(r + 1):
            s = P[r, c]
            t = P[c, r]
            for q in range(m):
                s -= K_a[r, q] * PHt[c, q]
                t -= K_a[c, q] * PHt[r, q]
            post[r, c] = 0.5 * (s + t)
            post[c, r] = post[r, c]
    return True, logdet


@njit(inline="always", **_NJIT)
def _innovation2(covs, means, bb, j, a, n_act, H, R, Sinv, K, eta, ctab, PHt):
    """:func:`_innovation` for ``m = 2`` in closed form (2 x 2 inverse), writing row ``a`` of
    ``Sinv, K, eta`` and the posterior covariance into ``ctab[n_act + a]``."""
    d = covs.shape[2]
    h0 = 0.0
    h1 = 0.0
    for c in range(d):
        h0 += H[0, c] * means[bb, j, c]
        h1 += H[1, c] * means[bb, j, c]
    eta[a, 0] = h0
    eta[a, 1] = h1
    for r in range(d):
        p0 = 0.0
        p1 = 0.0
        for q in range(d):
            p0 += covs[bb, j, r, q] * H[0, q]
            p1 += covs[bb, j, r, q] * H[1, q]
        PHt[r, 0] = p0
        PHt[r, 1] = p1
    t00 = R[0, 0]
    t01 = 0.5 * (R[0, 1] + R[1, 0])
    t11 = R[1, 1]
    for q in range(d):
        t00 += H[0, q] * PHt[q, 0]
        t01 += 0.5 * (H[0, q] * PHt[q, 1] + H[1, q] * PHt[q, 0])
        t11 += H[1, q] * PHt[q, 1]
    det = t00 * t11 - t01 * t01
    if not (t00 > 0.0 and det > 0.0):
        return False, 0.0
    i00 = t11 / det
    i01 = -t01 / det
    i11 = t00 / det
    Sinv[a, 0, 0] = i00
    Sinv[a, 0, 1] = i01
    Sinv[a, 1, 0] = i01
    Sinv[a, 1, 1] = i11
    for r in range(d):
        k0 = PHt[r, 0] * i00 + PHt[r, 1] * i01
        k1 = PHt[r, 0] * i01 + PHt[r, 1] * i11
        K[a, r, 0] = k0
        K[a, r, 1] = k1
    for r in range(d):
        for c in range(r + 1):
            v = covs[bb, j, r, c] - (K[a, r, 0] * PHt[c, 0] + K[a, r, 1] * PHt[c, 1])
            v2 = covs[bb, j, c, r] - (K[a, c, 0] * PHt[r, 0] + K[a, c, 1] * PHt[r, 1])
            ctab[n_act + a, r, c] = 0.5 * (v + v2)
            ctab[n_act + a, c, r] = 0.5 * (v + v2)
    return True, math.log(det)


@parallel_kernel(**_NJIT)
def update_reduce(
    weights, means, covs, pd, newborn, kappa, Z, zmask, H, R, T, U, jmax,
    out_w, out_m, out_P, out_u, status,
):  # fmt: skip
    """Fused GM-PHD update + prune + merge + cap, parallel over observers.

    Inputs: predicted ``weights (B, J)``, ``means (B, J, d)``, ``covs (B, J, d, d)``,
    ``pd (B, J)`` detection probabilities at the means, ``newborn (B, J)`` (no missed-detection
    term), ``kappa (B,)`` clutter intensities, ``Z (B, M, m)`` with ``zmask (B, M)``, model ``H, R``
    and the reduction parameters. Outputs: reduced mixture ``out_* (B, jmax, ...)``,
    ``out_u (B, M)`` the probability that each measurement is not explained by the predicted
    components, ``kappa / L(z)``, and ``status (B,)``: 0 ok, 1 an innovation covariance is not
    positive definite, 2 a surviving covariance is not positive definite.

    Weights are computed in the log domain, ``ln w_j(z) = ln(p_D w_j) + ln q_j(z) - ln L(z)``;
    terms more than 40 nats below the largest term of ``L(z)`` are dropped from its sum
    (relative contribution < 5e-18). The component order of the survivors (missed detections,
    then measurement-major updates) is that of the reference ``update`` output, so ties in the
    merge resolve identically.
    """
    for bb in prange(weights.shape[0]):
        _update_reduce_observer(
            bb, weights, means, covs, pd, newborn, kappa, Z, zmask, H, R, T, U, jmax,
            out_w, out_m, out_P, out_u, status,
        )  # fmt: skip


@njit(**_NJIT)
def _update_reduce_observer(
    bb, weights, means, covs, pd, newborn, kappa, Z, zmask, H, R, T, U, jmax,
    out_w, out_m, out_P, out_u, status,
):  # fmt: skip
    """Observer ``bb`` of :func:`update_reduce` (a serial function: keeps the parallel
    kernel's compilation short)."""
    J = weights.shape[1]
    M = Z.shape[1]
    d = means.shape[2]
    m = H.shape[0]
    log_T = math.log(T) if T > 0.0 else -np.inf
    const = 0.5 * m * _LOG_2PI
    status[bb] = 0
    # ---- active predicted components (zero weight contributes nothing anywhere)
    n_act = 0
    for j in range(J):
        if weights[bb, j] > 0.0:
            n_act += 1
    act = np.empty(n_act, dtype=np.int64)
    k = 0
    for j in range(J):
        if weights[bb, j] > 0.0:
            act[k] = j
            k += 1
    # ---- per-component innovation quantities (independent of z)
    eta = np.empty((n_act, m))
    Sinv = np.empty((n_act, m, m))
    K = np.empty((n_act, d, m))
    logc = np.empty(n_act)
    ctab = np.empty((2 * n_act, d, d))  # [predicted P_j | posterior P_j]
    S = np.empty((m, m))
    Lm = np.empty((m, m))
    PHt = np.empty((d, m))
    good = True
    for a in range(n_act):
        j = act[a]
        for r in range(d):
            for c in range(d):
                ctab[a, r, c] = covs[bb, j, r, c]
        if m == 2:
            res, logdet = _innovation2(covs, means, bb, j, a, n_act, H, R, Sinv, K, eta, ctab, PHt)
        else:
            res, logdet = _innovation(
                covs[bb, j], means[bb, j], H, R, S, Lm, PHt, Sinv[a], K[a], eta[a],
                ctab[n_act + a],
            )  # fmt: skip
        if not res:
            good = False
            break
        pw = pd[bb, j] * weights[bb, j]
        logc[a] = (math.log(pw) if pw > 0.0 else -np.inf) - 0.5 * logdet - const
    if not good:
        status[bb] = 1
        for i in range(jmax):
            out_w[bb, i] = 0.0
        for i in range(M):
            out_u[bb, i] = 0.0
        return
    # ---- weights of every (z, j): lw[i, a] = ln w_j(z_i), then w_j(z_i) where it survives
    logk = math.log(kappa[bb]) if kappa[bb] > 0.0 else -np.inf
    lw = np.empty((M, n_act))
    n_surv = 0
    nu = np.empty(m)
    e0 = np.empty(n_act)  # structure-of-arrays copies for the m = 2 inner loop
    e1 = np.empty(n_act)
    s00 = np.empty(n_act)
    s01 = np.empty(n_act)
    s11 = np.empty(n_act)
    if m == 2:
        for a in range(n_act):
            e0[a] = eta[a, 0]
            e1[a] = eta[a, 1]
            s00[a] = Sinv[a, 0, 0]
            s01[a] = Sinv[a, 0, 1]
            s11[a] = Sinv[a, 1, 1]
    for i in range(M):
        if not zmask[bb, i]:
            out_u[bb, i] = 0.0
            continue
        top = logk
        if m == 2:
            z0 = Z[bb, i, 0]
            z1 = Z[bb, i, 1]
            for a in range(n_act):
                n0 = z0 - e0[a]
                n1 = z1 - e1[a]
                v = logc[a] - 0.5 * (s00[a] * n0 * n0 + 2.0 * s01[a] * n0 * n1 + s11[a] * n1 * n1)
                lw[i, a] = v
                top = max(top, v)
        else:
            for a in range(n_act):
                for r in range(m):
                    nu[r] = Z[bb, i, r] - eta[a, r]
                maha = 0.0
                for r in range(m):
                    s = 0.0
                    for c in range(m):
                        s += Sinv[a, r, c] * nu[c]
                    maha += nu[r] * s
                v = logc[a] - 0.5 * maha
                lw[i, a] = v
                top = max(top, v)
        if top == -np.inf:  # nothing explains z (no clutter, no intensity)
            out_u[bb, i] = 1.0
            for a in range(n_act):
                lw[i, a] = -1.0
            continue
        s = math.exp(logk - top)
        for a in range(n_act):
            e = lw[i, a] - top
            if e > -40.0:
                s += math.exp(e)
        logL = top + math.log(s)
        out_u[bb, i] = math.exp(logk - logL)
        for a in range(n_act):
            # exp only where the weight can survive (an unconditional exp of the far
            # components' hugely negative arguments is slow, they underflow)
            e = lw[i, a] - logL
            lw[i, a] = -1.0
            if e > log_T:
                wz = math.exp(e)
                if wz > T:
                    lw[i, a] = wz
                    n_surv += 1
    # ---- survivors of pruning (same order as the reference update output)
    for a in range(n_act):
        j = act[a]
        if not newborn[bb, j] and (1.0 - pd[bb, j]) * weights[bb, j] > T:
            n_surv += 1
    sw = np.empty(n_surv)
    smu = np.empty((n_surv, d))
    scid = np.empty(n_surv, dtype=np.int64)
    k = 0
    for a in range(n_act):
        j = act[a]
        wm = (1.0 - pd[bb, j]) * weights[bb, j]
        if not newborn[bb, j] and wm > T:
            sw[k] = wm
            for r in range(d):
                smu[k, r] = means[bb, j, r]
            scid[k] = a
            k += 1
    for i in range(M):
        if not zmask[bb, i]:
            continue
        for a in range(n_act):
            if lw[i, a] < 0.0:
                continue
            j = act[a]
            sw[k] = lw[i, a]
            for r in range(m):
                nu[r] = Z[bb, i, r] - eta[a, r]
            for r in range(d):
                s = means[bb, j, r]
                for c in range(m):
                    s += K[a, r, c] * nu[c]
                smu[k, r] = s
            scid[k] = n_act + a
            k += 1
    cfac = np.empty((2 * n_act, d, d))
    res_m = _merge_one(sw, smu, scid, ctab, cfac, n_surv, U, jmax, out_w[bb], out_m[bb], out_P[bb])
    if res_m < 0:
        status[bb] = 2
        for i in range(jmax):
            out_w[bb, i] = 0.0
