"""Compiled kernels of the RFS-MPC objective (numba, cached on disk).

One call of :func:`horizon_objective` rolls the component means through the horizon, evaluates
the divergence at every predicted step and, when asked, returns the exact gradient with respect
to every control by one adjoint (backward) pass (``docs/MATH.md`` §4):

.. math::  \\lambda_H = \\partial D_H/\\partial m_H, \\quad
           \\lambda_k = \\partial D_k/\\partial m_k + A^T \\lambda_{k+1}, \\quad
           \\partial J/\\partial u_k = 2 R u_k + B^T \\lambda_{k+1}.

Within one solve only the means move: the component and target covariances (hence every pair
covariance ``C = P_i + P_l`` and ``C = P_i + S_j``) are fixed, so :func:`pair_precisions`
factorises each pair covariance once per solve and stores its inverse and log-normaliser. A pair
term then costs one quadratic form and one ``exp`` per evaluation. When every component (or every
target) shares one covariance, a single entry per horizon slot is stored (index ``0``).

The swarm–swarm sum is evaluated once per unordered pair. It is accumulated in the linear domain
after a shift by the largest diagonal log-term: by the Cauchy–Schwarz inequality
``w_i w_l phi_il <= max(w_i^2 phi_ii, w_l^2 phi_ll)``, so no term overflows and the sum never
underflows. The swarm–target sums use a per-row online log-sum-exp, so Cauchy–Schwarz and the
soft-min stay finite when the swarm is far from every target.

Divergence codes (``kind``): 0 = L2, 1 = Cauchy–Schwarz (density form), 2 = L2 + all-pairs
quadratic term, 3 = L2 + soft-min attraction.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.divergence import (  # noqa: F401 (kinds re-exported)
    KIND_CS,
    KIND_L2,
    KIND_L2_QUADRATIC,
    KIND_L2_SOFTMIN,
)
from rfs_swarm_env._kernels.linalg import (
    cholesky,
    cholesky_inverse,
    half_logdet,
    inverse2,
    log_sum_exp_sum,
)

_LOG_2PI = math.log(2.0 * math.pi)
_NJIT = {"cache": True, "error_model": "numpy"}

_NEGLIGIBLE = -41.5  # ln(1e-18): relative size below which a term is dropped


@njit(**_NJIT)
def pair_precisions(Pa, Pb, prec, lnorm):
    """Inverse and log-normaliser of every pair covariance ``C = Pa[s, i] + Pb[s, j]``.

    Shapes: ``Pa (S, I, d, d)``, ``Pb (S, J, d, d)``, outputs ``prec (S, I, J, d, d)`` =
    ``C^{-1}`` and ``lnorm (S, I, J)`` = ``-(d ln 2 pi + ln det C) / 2``. Returns ``False`` if
    some ``C`` is not positive definite (Cholesky with a non-positive pivot).
    """
    n_s, n_i, d = Pa.shape[0], Pa.shape[1], Pa.shape[2]
    n_j = Pb.shape[1]
    C = np.empty((d, d))
    L = np.empty((d, d))
    Linv = np.empty((d, d))
    inv = np.empty(d)
    for s in range(n_s):
        for i in range(n_i):
            for j in range(n_j):
                for r in range(d):
                    for c in range(r + 1):
                        C[r, c] = Pa[s, i, r, c] + Pb[s, j, r, c]
                if not cholesky(C, L, inv, False):
                    return False
                cholesky_inverse(L, Linv, prec[s, i, j])
                lnorm[s, i, j] = -0.5 * (d * _LOG_2PI + 2.0 * half_logdet(L))
    return True


@njit(inline="always", **_NJIT)
def _quad(prec, s, a, b, x, i, y, j, diff, sol, dd):
    """``q = diff^T C^{-1} diff`` with ``diff = x[i] - y[j]``; fills ``sol = C^{-1} diff``."""
    for r in range(dd):
        diff[r] = x[i, r] - y[j, r]
    q = 0.0
    for r in range(dd):
        acc = 0.0
        for c in range(dd):
            acc += prec[s, a, b, r, c] * diff[c]
        sol[r] = acc
        q += acc * diff[r]
    return q


@njit(**_NJIT)
def self_overlap(x, logw, prec, lnorm, slot, want_grad, gff):
    """``<f, f> = exp(shift) * total`` over unordered pairs, with its gradient.

    ``shift`` is the largest diagonal log-term ``2 ln w_i + ln N(0; 0, 2 P_i)``; by the
    Cauchy–Schwarz inequality every pair term is at most ``exp(shift)``, so ``total`` is in
    ``[1, K^2]`` (``0`` if every weight is zero). If ``want_grad``, ``gff (K, dd)`` (zeroed by
    the caller) receives ``d<f,f>/dx / exp(shift)``. Returns ``(shift, total)``.
    """
    n_k, dd = x.shape
    share = prec.shape[1] == 1
    diff = np.empty(dd)
    sol = np.empty(dd)
    shift = -np.inf
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        a = 0 if share else i
        t = 2.0 * logw[i] + lnorm[slot, a, a]
        if t > shift:
            shift = t
    total = 0.0
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        a = 0 if share else i
        total += math.exp(2.0 * logw[i] + lnorm[slot, a, a] - shift)
        for m in range(i + 1, n_k):
            if logw[m] == -np.inf:
                continue
            b = 0 if share else m
            q = _quad(prec, slot, a, b, x, i, x, m, diff, sol, dd)
            t = logw[i] + logw[m] + lnorm[slot, a, b] - 0.5 * q - shift
            if t < _NEGLIGIBLE:  # < 1e-18 of total (>= 1): skip the exp
                continue
            e = math.exp(t)
            total += 2.0 * e
            if want_grad:
                for r in range(dd):
                    g = 2.0 * e * sol[r]
                    gff[i, r] -= g
                    gff[m, r] += g
    return shift, total


@njit(**_NJIT)
def log_self_inner(x, logw, prec, lnorm):
    """``ln <f, f>`` for means ``x (K, dd)`` and pair data of slot 0 (``-inf`` if empty)."""
    gff = np.zeros((1, x.shape[1]))
    shift, total = self_overlap(x, logw, prec, lnorm, 0, False, gff)
    if total > 0.0:
        return shift + math.log(total)
    return -np.inf


@njit(**_NJIT)
def step_divergence(
    x, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg, slot, kind, scale, attr,
    log_gg, want_grad, grad,
):  # fmt: skip
    """Divergence of one predicted step and its gradient w.r.t. the (marginal) means.

    ``x (K, dd)`` component means on the cost dimensions, ``tx (J, dd)`` target means,
    ``logw, w (K,)`` and ``logv, v (J,)`` weights and their logarithms (``-inf`` for zero),
    pair data for horizon slot ``slot`` (see :func:`pair_precisions`), ``log_gg = ln <g, g>``.
    Returns ``cost = scale * base + attr * extra``; if ``want_grad``, ``grad (K, dd)`` is
    overwritten with ``d cost / d x``.
    """
    n_k, dd = x.shape
    n_j = tx.shape[0]
    share_f = prec_ff.shape[1] == 1
    share_t = prec_fg.shape[2] == 1
    diff = np.empty(dd)
    sol = np.empty(dd)
    gff = np.zeros((n_k, dd))
    shift, sum_ff = self_overlap(x, logw, prec_ff, lnorm_ff, slot, want_grad, gff)
    # ---- swarm-target rows: r_i = ln sum_j v_j phi_ij, gbar_i = sum_j resp_ij s_ij
    rows = np.full(n_k, -np.inf)
    gbar = np.zeros((n_k, dd))
    qsum = np.zeros(n_k)
    hsum = np.zeros((n_k, dd))
    quad = kind == KIND_L2_QUADRATIC
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        a = 0 if share_f else i
        run_max = -np.inf
        run_sum = 0.0
        for j in range(n_j):
            if logv[j] == -np.inf:
                continue
            b = 0 if share_t else j
            q = _quad(prec_fg, slot, a, b, x, i, tx, j, diff, sol, dd)
            lphi = lnorm_fg[slot, a, b] - 0.5 * q
            e = logv[j] + lphi
            if e > run_max:
                sc = math.exp(run_max - e)
                run_sum = run_sum * sc + 1.0
                if want_grad:
                    for r in range(dd):
                        gbar[i, r] = gbar[i, r] * sc + sol[r]
                run_max = e
            elif e - run_max > _NEGLIGIBLE:  # else < 1e-18 of run_sum (>= 1), forever
                wt = math.exp(e - run_max)
                run_sum += wt
                if want_grad:
                    for r in range(dd):
                        gbar[i, r] += wt * sol[r]
            if quad:
                qsum[i] += v[j] * lphi
                for r in range(dd):
                    hsum[i, r] += v[j] * sol[r]
        if run_sum > 0.0:
            rows[i] = run_max + math.log(run_sum)
            for r in range(dd):
                gbar[i, r] /= run_sum
    # ---- assemble
    if kind == KIND_CS:
        log_ff = shift + math.log(sum_ff)
        log_fg = log_sum_exp_sum(logw, rows)
        cost = scale * (0.5 * (log_ff + log_gg) - log_fg)
        if want_grad:
            for i in range(n_k):
                c_fg = 0.0
                if logw[i] > -np.inf and rows[i] > -np.inf:
                    c_fg = math.exp(logw[i] + rows[i] - log_fg)
                for r in range(dd):
                    grad[i, r] = scale * (0.5 * gff[i, r] / sum_ff + c_fg * gbar[i, r])
        return cost
    e_shift = math.exp(shift) if shift > -np.inf else 0.0
    s_fg = 0.0
    for i in range(n_k):
        if rows[i] > -np.inf:
            s_fg += w[i] * math.exp(rows[i])
    g_gg = math.exp(log_gg) if log_gg > -np.inf else 0.0
    cost = scale * (e_shift * sum_ff - 2.0 * s_fg + g_gg)
    if kind == KIND_L2_QUADRATIC:
        for i in range(n_k):
            cost -= attr * w[i] * qsum[i]
    elif kind == KIND_L2_SOFTMIN:
        for i in range(n_k):
            if w[i] > 0.0:
                cost -= attr * w[i] * rows[i]
    if want_grad:
        for i in range(n_k):
            c_fg = w[i] * math.exp(rows[i]) if rows[i] > -np.inf else 0.0
            for r in range(dd):
                g = scale * (e_shift * gff[i, r] + 2.0 * c_fg * gbar[i, r])
                if kind == KIND_L2_QUADRATIC:
                    g += attr * w[i] * hsum[i, r]
                elif kind == KIND_L2_SOFTMIN:
                    g += attr * w[i] * gbar[i, r]
                grad[i, r] = g
    return cost


@njit(**_NJIT)
def rollout(u, m0, A, B):
    """Predicted means ``M[k+1] = A M[k] + B u[k]``.

    ``u (H, K, p)``, ``m0 (K, n)`` -> ``M (H + 1, K, n)``.
    """
    n_h, n_k, n_u = u.shape
    n = m0.shape[1]
    M = np.empty((n_h + 1, n_k, n))
    M[0] = m0
    for k in range(n_h):
        for i in range(n_k):
            for r in range(n):
                acc = 0.0
                for c in range(n):
                    acc += A[r, c] * M[k, i, c]
                for c in range(n_u):
                    acc += B[r, c] * u[k, i, c]
                M[k + 1, i, r] = acc
    return M


@njit(**_NJIT)
def horizon_objective(
    u, m0, A, B, dims, r_weight, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg,
    kind, scale, attr, log_gg, want_grad, grad_u,
):  # fmt: skip
    """Whole-horizon objective ``J = sum_k r |u_k|^2 + sum_{k=1}^H D(f_k, g)`` (+ gradient).

    ``u (H, K, p)`` controls, ``m0 (K, n)`` current means, ``A (n, n)``, ``B (n, p)``,
    ``dims (dd,)`` the state indices the divergence sees, ``r_weight`` the control weight
    (``R = r I``). Pair data have ``S = 1`` slot (covariances fixed over the horizon) or
    ``S = H`` (step ``k`` uses slot ``k - 1``). If ``want_grad``, ``grad_u (H, K, p)`` is
    overwritten with ``dJ/du`` by one adjoint pass.
    """
    n_h, n_k, n_u = u.shape
    n = m0.shape[1]
    dd = dims.shape[0]
    M = rollout(u, m0, A, B)
    total = 0.0
    for k in range(n_h):
        for i in range(n_k):
            for c in range(n_u):
                total += r_weight * u[k, i, c] * u[k, i, c]
    x = np.empty((n_k, dd))
    gx = np.zeros((n_k, dd))
    G = np.zeros((n_h, n_k, n))
    for k in range(1, n_h + 1):
        slot = k - 1 if prec_ff.shape[0] > 1 else 0
        for i in range(n_k):
            for r in range(dd):
                x[i, r] = M[k, i, dims[r]]
        total += step_divergence(
            x, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg, slot, kind, scale,
            attr, log_gg, want_grad, gx,
        )  # fmt: skip
        if want_grad:
            for i in range(n_k):
                for r in range(dd):
                    G[k - 1, i, dims[r]] = gx[i, r]
    if want_grad:
        lam = np.zeros((n_k, n))
        tmp = np.empty(n)
        for k in range(n_h, 0, -1):
            # lam_k = G_k + A^T lam_{k+1}
            for i in range(n_k):
                for c in range(n):
                    acc = G[k - 1, i, c]
                    for r in range(n):
                        acc += A[r, c] * lam[i, r]
                    tmp[c] = acc
                for c in range(n):
                    lam[i, c] = tmp[c]
            # dJ/du_{k-1} = 2 r u_{k-1} + B^T lam_k
            for i in range(n_k):
                for c in range(n_u):
                    acc = 2.0 * r_weight * u[k - 1, i, c]
                    for r in range(n):
                        acc += B[r, c] * lam[i, r]
                    grad_u[k - 1, i, c] = acc
    return total


@njit(**_NJIT)
def attraction_curvature(
    u, m0, A, B, dims, logw, w, tx, logv, v, prec_fg, lnorm_fg, kind, scale, attr,
):  # fmt: skip
    """Per-step, per-component curvature scale ``c_ki >= 0`` of the attraction to the targets.

    At the means predicted under ``u`` for steps ``k = 1..H``: the positive-definite part
    of the Hessian of the swarm–target terms, summarised by ``tr(C_ij^{-1}) / dd``:

    * L2 cross term: ``2 scale w_i sum_j v_j phi_ij tr(C_ij^{-1}) / dd``;
    * quadratic term: ``attr w_i sum_j v_j tr(C_ij^{-1}) / dd`` (exact for that term);
    * soft-min: ``attr w_i sum_j r_ij tr(C_ij^{-1}) / dd`` (responsibilities ``r_ij``);
    * Cauchy–Schwarz: ``scale w_i (sum_j v_j phi_ij / <f,g>) tr(...) / dd``.

    Used only to precondition the optimiser (``M_i = 2R + sum_k c_ki Psi_k``); shape
    ``(H, K)``.
    """
    n_h, n_k, _ = u.shape
    dd = dims.shape[0]
    n_j = tx.shape[0]
    share_f = prec_fg.shape[1] == 1
    share_t = prec_fg.shape[2] == 1
    M = rollout(u, m0, A, B)
    x = np.empty((n_k, dd))
    diff = np.empty(dd)
    sol = np.empty(dd)
    rows = np.empty(n_k)
    tr_resp = np.empty(n_k)
    out = np.zeros((n_h, n_k))
    for k in range(1, n_h + 1):
        slot = k - 1 if prec_fg.shape[0] > 1 else 0
        for i in range(n_k):
            for r in range(dd):
                x[i, r] = M[k, i, dims[r]]
        for i in range(n_k):
            rows[i] = -np.inf
            tr_resp[i] = 0.0
            if logw[i] == -np.inf:
                continue
            a = 0 if share_f else i
            run_max = -np.inf
            run_sum = 0.0
            acc = 0.0
            tr_v = 0.0
            for j in range(n_j):
                if logv[j] == -np.inf:
                    continue
                b = 0 if share_t else j
                q = _quad(prec_fg, slot, a, b, x, i, tx, j, diff, sol, dd)
                tr = 0.0
                for r in range(dd):
                    tr += prec_fg[slot, a, b, r, r]
                tr /= dd
                tr_v += v[j] * tr
                e = logv[j] + lnorm_fg[slot, a, b] - 0.5 * q
                if e > run_max:
                    sc = math.exp(run_max - e)
                    run_sum = run_sum * sc + 1.0
                    acc = acc * sc + tr
                    run_max = e
                elif e - run_max > _NEGLIGIBLE:
                    wt = math.exp(e - run_max)
                    run_sum += wt
                    acc += wt * tr
            if run_sum > 0.0:
                rows[i] = run_max + math.log(run_sum)
                tr_resp[i] = acc / run_sum
            if kind == KIND_L2_QUADRATIC:
                out[k - 1, i] += attr * w[i] * tr_v
            elif kind == KIND_L2_SOFTMIN:
                out[k - 1, i] += attr * w[i] * tr_resp[i]
        if kind == KIND_CS:
            log_fg = log_sum_exp_sum(logw, rows)
            for i in range(n_k):
                if rows[i] > -np.inf and log_fg > -np.inf:
                    out[k - 1, i] += scale * math.exp(logw[i] + rows[i] - log_fg) * tr_resp[i]
        else:
            for i in range(n_k):
                if rows[i] > -np.inf:
                    out[k - 1, i] += 2.0 * scale * w[i] * math.exp(rows[i]) * tr_resp[i]
    return out


@njit(parallel=True, **_NJIT)
def horizon_objective_parallel(
    u, m0, A, B, dims, r_weight, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg,
    kind, scale, attr, log_gg, want_grad, grad_u,
):  # fmt: skip
    """:func:`horizon_objective` with the horizon steps evaluated in parallel threads.

    Same arguments and result; worth it only for large ``H K (K + J)``.
    """
    n_h, n_k, n_u = u.shape
    n = m0.shape[1]
    dd = dims.shape[0]
    M = rollout(u, m0, A, B)
    costs = np.zeros(n_h)
    G = np.zeros((n_h, n_k, n))
    for kk in prange(n_h):
        k = np.int64(kk) + 1
        slot = np.int64(kk) if prec_ff.shape[0] > 1 else np.int64(0)
        x = np.empty((n_k, dd))
        gx = np.zeros((n_k, dd))
        for i in range(n_k):
            for r in range(dd):
                x[i, r] = M[k, i, dims[r]]
        costs[kk] = step_divergence(
            x, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg, slot, kind, scale,
            attr, log_gg, want_grad, gx,
        )  # fmt: skip
        if want_grad:
            for i in range(n_k):
                for r in range(dd):
                    G[kk, i, dims[r]] = gx[i, r]
    total = 0.0
    for k in range(n_h):
        total += costs[k]
        for i in range(n_k):
            for c in range(n_u):
                total += r_weight * u[k, i, c] * u[k, i, c]
    if want_grad:
        lam = np.zeros((n_k, n))
        tmp = np.empty(n)
        for k in range(n_h, 0, -1):
            for i in range(n_k):
                for c in range(n):
                    acc = G[k - 1, i, c]
                    for r in range(n):
                        acc += A[r, c] * lam[i, r]
                    tmp[c] = acc
                for c in range(n):
                    lam[i, c] = tmp[c]
            for i in range(n_k):
                for c in range(n_u):
                    acc = 2.0 * r_weight * u[k - 1, i, c]
                    for r in range(n):
                        acc += B[r, c] * lam[i, r]
                    grad_u[k - 1, i, c] = acc
    return total


# --------------------------------------------------------------------------- covariance steering
# Each agent of group i applies a = u_{k,i} + K_{k,i} (xhat - x), K = [kp I, kv I]: the group
# mean still moves as m_{k+1} = A m_k + B u_k, but the group covariance now depends on the gains,
# P_{k+1} = M_k P_k M_k^T + Qn with M_k = A - B K_k. Every pair covariance is then a function of
# the controls and is inverted in closed form (2 x 2, position marginal) at every evaluation.


@njit(**_NJIT)
def _gain_matrix(A, B, kp, kv, M):
    """``M = A - B [kp I_p, kv I_p]`` (``A (n, n)``, ``B (n, p)``, ``n = 2p``) into ``M``."""
    n, p = B.shape
    for a in range(n):
        for c in range(p):
            M[a, c] = A[a, c] - kp * B[a, c]
            M[a, c + p] = A[a, c + p] - kv * B[a, c]


@njit(**_NJIT)
def _steered_forward(u, gains, m0, P0, A, B, Qn, means, covs, MP):
    """Fill ``means (H+1, K, n)``, ``covs (H+1, K, n, n)`` and ``MP[k, i] = M_{k,i} P_{k,i}``.

    ``P_{k+1}`` is evaluated on its upper triangle and mirrored, so it is exactly symmetric.
    """
    n_h, n_k, _ = u.shape
    n = m0.shape[1]
    M = np.empty((n, n))
    for i in range(n_k):
        for a in range(n):
            for b in range(n):
                covs[0, i, a, b] = P0[i, a, b]
    means[:] = rollout(u, m0, A, B)  # the means move with u alone (the feedback is zero-mean)
    for k in range(n_h):
        for i in range(n_k):
            _gain_matrix(A, B, gains[k, i, 0], gains[k, i, 1], M)
            for a in range(n):
                for b in range(n):
                    acc = 0.0
                    for c in range(n):
                        acc += M[a, c] * covs[k, i, c, b]
                    MP[k, i, a, b] = acc
            for a in range(n):
                for b in range(a, n):
                    acc = Qn[a, b]
                    for c in range(n):
                        acc += MP[k, i, a, c] * M[b, c]
                    covs[k + 1, i, a, b] = acc
                    covs[k + 1, i, b, a] = acc


@njit(**_NJIT)
def steered_rollout(u, gains, m0, P0, A, B, Qn):
    """Means and covariances of the groups over the horizon under controls and feedback gains.

    .. math::  m_{k+1} = A m_k + B u_k, \\quad P_{k+1} = M_k P_k M_k^T + Q_n, \\quad
               M_k = A - B [k_p I_2, \\; k_v I_2].

    ``u (H, K, 2)``, ``gains (H, K, 2)`` = ``[kp, kv]``, ``m0 (K, 4)``, ``P0 (K, 4, 4)``,
    ``A (4, 4)``, ``B (4, 2)``, ``Qn (4, 4)`` -> ``means (H + 1, K, 4)``,
    ``covs (H + 1, K, 4, 4)`` (index 0: the current ``m0``, ``P0``).
    """
    n_h, n_k, _ = u.shape
    n = m0.shape[1]
    means = np.empty((n_h + 1, n_k, n))
    covs = np.empty((n_h + 1, n_k, n, n))
    MP = np.empty((n_h, n_k, n, n))
    _steered_forward(u, gains, m0, P0, A, B, Qn, means, covs, MP)
    return means, covs


@njit(**_NJIT)
def _pair2(d0, d1, c00, c01, c11):
    """One 2-D Gaussian pair term ``ln N(d; 0, C)`` and its derivatives, in closed form.

    Returns ``(ok, lphi, s0, s1, g00, g01, g11)`` with ``s = C^{-1} d`` (so
    ``d lphi / d d = -s``) and ``g = (s s^T - C^{-1}) / 2 = d lphi / dC`` (symmetric);
    ``ok`` is ``False`` when ``C`` is not positive definite.
    """
    ok, det, i00, i01, i11 = inverse2(c00, c01, c11, True)
    if not ok:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    s0 = i00 * d0 + i01 * d1
    s1 = i01 * d0 + i11 * d1
    lphi = -_LOG_2PI - 0.5 * math.log(det) - 0.5 * (s0 * d0 + s1 * d1)
    return True, lphi, s0, s1, 0.5 * (s0 * s0 - i00), 0.5 * (s0 * s1 - i01), 0.5 * (s1 * s1 - i11)


@njit(**_NJIT)
def _steered_step(
    means, covs, k, w, logw, tx, v, logv, S, kind, scale, attr, log_gg, need_grad, gm, gP,
    rows, gff, gr, hq,
):  # fmt: skip
    """Divergence of predicted step ``k`` on the position marginals and its derivatives.

    Writes ``gm[k-1] (K, 2)`` = ``dD/dm_k[:, :2]`` and ``gP[k-1] (K, 3)`` = the entries
    ``(00, 01, 11)`` of the symmetric ``dD/dP_k[:, :2, :2]`` (if ``need_grad``). Scratch:
    ``rows (K,)`` = ``ln sum_j v_j phi_ij``; ``gff, gr, hq (K, 5)`` hold per component
    ``[d/dx_0, d/dx_1, d/dP_00, d/dP_01, d/dP_11]`` of ``<f, f> / exp(shift)``, of
    ``sum_j r_ij ln phi_ij`` (responsibilities ``r_ij`` held fixed) and of
    ``sum_j v_j ln phi_ij``. Returns ``np.inf`` if a pair covariance is not positive definite.
    """
    n_k = w.shape[0]
    n_j = v.shape[0]
    quad = kind == KIND_L2_QUADRATIC
    if need_grad:
        for i in range(n_k):
            for c in range(5):
                gff[i, c] = 0.0
                gr[i, c] = 0.0
                hq[i, c] = 0.0
    # ---- <f, f>: shift by the largest diagonal log-term (Cauchy-Schwarz bound on every pair)
    shift = -np.inf
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        ok, lphi, s0, s1, g00, g01, g11 = _pair2(
            0.0, 0.0, 2.0 * covs[k, i, 0, 0], 2.0 * covs[k, i, 0, 1], 2.0 * covs[k, i, 1, 1]
        )
        if not ok:
            return np.inf
        t = 2.0 * logw[i] + lphi
        if t > shift:
            shift = t
    sum_ff = 0.0
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        p00, p01, p11 = covs[k, i, 0, 0], covs[k, i, 0, 1], covs[k, i, 1, 1]
        x0, x1 = means[k, i, 0], means[k, i, 1]
        ok, lphi, s0, s1, g00, g01, g11 = _pair2(0.0, 0.0, 2.0 * p00, 2.0 * p01, 2.0 * p11)
        e = math.exp(2.0 * logw[i] + lphi - shift)
        sum_ff += e
        if need_grad:  # C = 2 P_i: dC/dP_i = 2
            gff[i, 2] += 2.0 * e * g00
            gff[i, 3] += 2.0 * e * g01
            gff[i, 4] += 2.0 * e * g11
        for m in range(i + 1, n_k):
            if logw[m] == -np.inf:
                continue
            ok, lphi, s0, s1, g00, g01, g11 = _pair2(
                x0 - means[k, m, 0], x1 - means[k, m, 1], p00 + covs[k, m, 0, 0],
                p01 + covs[k, m, 0, 1], p11 + covs[k, m, 1, 1],
            )  # fmt: skip
            if not ok:
                return np.inf
            t = logw[i] + logw[m] + lphi - shift
            if t < _NEGLIGIBLE:  # < 1e-18 of sum_ff (>= 1)
                continue
            e = 2.0 * math.exp(t)  # the pair (i, m) and (m, i)
            sum_ff += e
            if need_grad:
                gff[i, 0] -= e * s0
                gff[i, 1] -= e * s1
                gff[m, 0] += e * s0
                gff[m, 1] += e * s1
                gff[i, 2] += e * g00
                gff[i, 3] += e * g01
                gff[i, 4] += e * g11
                gff[m, 2] += e * g00
                gff[m, 3] += e * g01
                gff[m, 4] += e * g11
    # ---- swarm-target rows: rows_i = ln sum_j v_j phi_ij by an online log-sum-exp
    cost = 0.0
    for i in range(n_k):
        rows[i] = -np.inf
        if logw[i] == -np.inf:
            continue
        p00, p01, p11 = covs[k, i, 0, 0], covs[k, i, 0, 1], covs[k, i, 1, 1]
        x0, x1 = means[k, i, 0], means[k, i, 1]
        run_max = -np.inf
        run_sum = 0.0
        qsum = 0.0
        for j in range(n_j):
            if logv[j] == -np.inf:
                continue
            ok, lphi, s0, s1, g00, g01, g11 = _pair2(
                x0 - tx[j, 0], x1 - tx[j, 1], p00 + S[j, 0, 0],
                p01 + 0.5 * (S[j, 0, 1] + S[j, 1, 0]), p11 + S[j, 1, 1],
            )  # fmt: skip
            if not ok:
                return np.inf
            e = logv[j] + lphi
            if e > run_max:
                sc = math.exp(run_max - e)
                run_sum = run_sum * sc + 1.0
                if need_grad:
                    gr[i, 0] = gr[i, 0] * sc + s0
                    gr[i, 1] = gr[i, 1] * sc + s1
                    gr[i, 2] = gr[i, 2] * sc + g00
                    gr[i, 3] = gr[i, 3] * sc + g01
                    gr[i, 4] = gr[i, 4] * sc + g11
                run_max = e
            elif e - run_max > _NEGLIGIBLE:  # else < 1e-18 of run_sum (>= 1), forever
                wt = math.exp(e - run_max)
                run_sum += wt
                if need_grad:
                    gr[i, 0] += wt * s0
                    gr[i, 1] += wt * s1
                    gr[i, 2] += wt * g00
                    gr[i, 3] += wt * g01
                    gr[i, 4] += wt * g11
            if quad:
                qsum += v[j] * lphi
                if need_grad:
                    hq[i, 0] += v[j] * s0
                    hq[i, 1] += v[j] * s1
                    hq[i, 2] += v[j] * g00
                    hq[i, 3] += v[j] * g01
                    hq[i, 4] += v[j] * g11
        if run_sum > 0.0:
            rows[i] = run_max + math.log(run_sum)
            if need_grad:
                for c in range(5):
                    gr[i, c] /= run_sum
        if quad:
            cost -= attr * w[i] * qsum
    # ---- assemble: dD/d ln phi_ij = a_i r_ij + b_i v_j, dD/d<f,f> terms scaled by c_ff
    if kind == KIND_CS:
        log_ff = shift + math.log(sum_ff)
        log_fg = log_sum_exp_sum(logw, rows)
        cost = scale * (0.5 * (log_ff + log_gg) - log_fg)
        c_ff = 0.5 * scale / sum_ff
    else:
        e_shift = math.exp(shift) if shift > -np.inf else 0.0
        s_fg = 0.0
        for i in range(n_k):
            if rows[i] > -np.inf:
                s_fg += w[i] * math.exp(rows[i])
        g_gg = math.exp(log_gg) if log_gg > -np.inf else 0.0
        cost += scale * (e_shift * sum_ff - 2.0 * s_fg + g_gg)
        if kind == KIND_L2_SOFTMIN:
            for i in range(n_k):
                if w[i] > 0.0:
                    cost -= attr * w[i] * rows[i]
        c_ff = scale * e_shift
        log_fg = 0.0
    if need_grad:
        for i in range(n_k):
            a = 0.0
            b = 0.0
            if logw[i] > -np.inf and rows[i] > -np.inf:
                if kind == KIND_CS:
                    a = -scale * math.exp(logw[i] + rows[i] - log_fg)
                else:
                    a = -2.0 * scale * w[i] * math.exp(rows[i])
            if kind == KIND_L2_SOFTMIN:
                a -= attr * w[i]
            elif quad:
                b = -attr * w[i]
            for c in range(2):
                gm[k - 1, i, c] = c_ff * gff[i, c] - a * gr[i, c] - b * hq[i, c]
            for c in range(3):
                gP[k - 1, i, c] = c_ff * gff[i, 2 + c] + a * gr[i, 2 + c] + b * hq[i, 2 + c]
    return cost


@njit(**_NJIT)
def steered_objective(
    u, gains, m0, P0, A, B, Qn, r, w, logw, tx, v, logv, S, kind, scale, attr, log_gg,
    need_grad, grad_u, grad_g,
):  # fmt: skip
    """RFS-MPC objective with covariance steering, and its exact gradient (one adjoint pass).

    Each agent of group ``i`` applies ``a = u_{k,i} + K_{k,i} (xhat - x)`` with
    ``K = [kp I_2, kv I_2]``, so (see :func:`steered_rollout`)

    .. math::  m_{k+1} = A m_k + B u_k, \\quad P_{k+1} = M_k P_k M_k^T + Q_n,
               \\quad M_k = A - B K_k,

    .. math::  J = \\sum_{k=0}^{H-1} \\sum_i r |u_{k,i}|^2 + \\sum_{k=1}^{H} D(f_k, g), \\quad
               f_k = \\sum_i w_i N(m_{k,i}[:2], P_{k,i}[:2, :2]),

    with ``D`` chosen by ``kind`` as in :func:`step_divergence` (L2, Cauchy–Schwarz,
    L2 + quadratic, L2 + soft-min; ``cost = scale * base + attr * extra``) on the position
    marginals. Step ``k`` pairs ``m_k`` with ``P_k`` (``P_1 = M_0 P_0 M_0^T + Q_n``); with zero
    gains this is :func:`horizon_objective` with ``propagate_covariance`` (``Q_n = Q``).

    Every pair covariance ``C = P_i + P_l`` or ``P_i + S_j`` (2 x 2) is inverted in closed form
    per evaluation. With ``d ln N(d; 0, C)/dd = -C^{-1} d`` and
    ``d ln N(d; 0, C)/dC = (C^{-1} d d^T C^{-1} - C^{-1}) / 2``, the backward pass is

    .. math::  \\lambda_k = \\partial D_k/\\partial m_k + A^T \\lambda_{k+1}, \\quad
               \\partial J/\\partial u_k = 2 r u_k + B^T \\lambda_{k+1},

    .. math::  \\Lambda_k = \\partial D_k/\\partial P_k + M_k^T \\Lambda_{k+1} M_k, \\quad
               \\partial J/\\partial M_k = 2 \\Lambda_{k+1} M_k P_k,

    and ``dJ/dkp = <dJ/dM, -B [I 0]>``, ``dJ/dkv = <dJ/dM, -B [0 I]>`` (``lambda_{H+1} = 0``,
    ``Lambda_{H+1} = 0``). Cost ``O(H K (K + J))`` pair terms, one ``log`` and at most one
    ``exp`` each.

    Parameters
    ----------
    u : array (H, K, 2)
        Mean accelerations ``u_{k,i}``.
    gains : array (H, K, 2)
        Feedback gains ``[kp, kv]`` per step and group.
    m0 : array (K, 4)
        Current group means ``[p_x, p_y, v_x, v_y]``.
    P0 : array (K, 4, 4)
        Current group covariances (symmetric).
    A, B, Qn : arrays (4, 4), (4, 2), (4, 4)
        Dynamics and process noise (``mpc.double_integrator(dt, sigma)``).
    r : float
        Control weight (``R = r I``).
    w, logw : arrays (K,)
        Group weights and their logarithms (``-inf`` for empty groups: they add nothing).
    tx : array (J, 2)
        Target position means ``n_j``.
    v, logv : arrays (J,)
        Target weights and their logarithms.
    S : array (J, 2, 2)
        Target position covariances.
    kind : int
        ``KIND_L2``, ``KIND_CS``, ``KIND_L2_QUADRATIC`` or ``KIND_L2_SOFTMIN``.
    scale, attr : float
        Weight of the base divergence and of the attraction term.
    log_gg : float
        ``ln <g, g>`` of the target positions (a constant; ``-inf`` if empty).
    need_grad : bool
        Fill ``grad_u`` and ``grad_g``.
    grad_u, grad_g : arrays (H, K, 2)
        Outputs (overwritten if ``need_grad``; otherwise untouched and may be any array):
        ``dJ/du`` and ``dJ/d[kp, kv]``.

    Returns
    -------
    float
        ``J``; ``np.inf`` if some evaluated pair covariance is not positive definite (then
        the gradients, if asked for, are NaN).
    """
    n_h, n_k, n_u = u.shape
    n = m0.shape[1]
    means = np.empty((n_h + 1, n_k, n))
    covs = np.empty((n_h + 1, n_k, n, n))
    MP = np.empty((n_h, n_k, n, n))
    _steered_forward(u, gains, m0, P0, A, B, Qn, means, covs, MP)
    total = 0.0
    for k in range(n_h):
        for i in range(n_k):
            for c in range(n_u):
                total += r * u[k, i, c] * u[k, i, c]
    gm = np.empty((n_h, n_k, 2))
    gP = np.empty((n_h, n_k, 3))
    rows = np.empty(n_k)
    gff = np.empty((n_k, 5))
    gr = np.empty((n_k, 5))
    hq = np.empty((n_k, 5))
    for k in range(1, n_h + 1):
        cost = _steered_step(
            means, covs, k, w, logw, tx, v, logv, S, kind, scale, attr, log_gg, need_grad, gm,
            gP, rows, gff, gr, hq,
        )  # fmt: skip
        if cost == np.inf:
            if need_grad:
                grad_u[:] = np.nan
                grad_g[:] = np.nan
            return np.inf
        total += cost
    if not need_grad:
        return total
    M = np.empty((n, n))
    lam = np.empty(n)
    tmp = np.empty(n)
    Lam = np.empty((n, n))
    T = np.empty((n, n))
    for i in range(n_k):
        if logw[i] == -np.inf:  # no cost through this group: only the control penalty
            for k in range(n_h):
                for c in range(n_u):
                    grad_u[k, i, c] = 2.0 * r * u[k, i, c]
                    grad_g[k, i, c] = 0.0
            continue
        for a in range(n):
            lam[a] = 0.0
            for b in range(n):
                Lam[a, b] = 0.0
        for k in range(n_h, 0, -1):
            # means: lam_k = dD_k/dm_k + A^T lam_{k+1};  dJ/du_{k-1} = 2 r u_{k-1} + B^T lam_k
            for c in range(n):
                acc = gm[k - 1, i, c] if c < 2 else 0.0
                for a in range(n):
                    acc += A[a, c] * lam[a]
                tmp[c] = acc
            for c in range(n):
                lam[c] = tmp[c]
            for c in range(n_u):
                acc = 2.0 * r * u[k - 1, i, c]
                for a in range(n):
                    acc += B[a, c] * lam[a]
                grad_u[k - 1, i, c] = acc
            # covariances: Lam_k = dD_k/dP_k + M_k^T Lam_{k+1} M_k
            if k < n_h:
                _gain_matrix(A, B, gains[k, i, 0], gains[k, i, 1], M)
                for a in range(n):
                    for b in range(n):
                        acc = 0.0
                        for c in range(n):
                            acc += Lam[a, c] * M[c, b]
                        T[a, b] = acc
                for a in range(n):
                    for b in range(a, n):
                        acc = 0.0
                        for c in range(n):
                            acc += M[c, a] * T[c, b]
                        Lam[a, b] = acc
                        Lam[b, a] = acc
            Lam[0, 0] += gP[k - 1, i, 0]
            Lam[0, 1] += gP[k - 1, i, 1]
            Lam[1, 0] += gP[k - 1, i, 1]
            Lam[1, 1] += gP[k - 1, i, 2]
            # gains of step k-1: dJ/dM_{k-1} = 2 Lam_k (M_{k-1} P_{k-1}), dM/dkp = -B [I 0]
            dkp = 0.0
            dkv = 0.0
            for a in range(n):
                for c in range(n_u):
                    y_p = 0.0
                    y_v = 0.0
                    for b in range(n):
                        y_p += Lam[a, b] * MP[k - 1, i, b, c]
                        y_v += Lam[a, b] * MP[k - 1, i, b, c + n_u]
                    dkp -= y_p * B[a, c]
                    dkv -= y_v * B[a, c]
            grad_g[k - 1, i, 0] = 2.0 * dkp
            grad_g[k - 1, i, 1] = 2.0 * dkv
    return total
