"""Compiled kernels of the RFS-MPC objective (numba, cached on disk).

One call of :func:`horizon_objective` rolls the component means through the horizon, evaluates
the divergence at every predicted step (:func:`~rfs_swarm_env._kernels.divergence.terms`)
and, when asked, returns the exact gradient with respect to every control by one adjoint
(backward) pass (:func:`~rfs_swarm_env._kernels.adjoint.adjoint`, ``docs/MATH.md`` §4):

.. math::  \\lambda_H = \\partial D_H/\\partial m_H, \\quad
           \\lambda_k = \\partial D_k/\\partial m_k + A^T \\lambda_{k+1}, \\quad
           \\partial J/\\partial u_k = 2 R u_k + B^T \\lambda_{k+1}.

Within one solve only the means move: the component and target covariances (hence every pair
covariance ``C = P_i + P_l`` and ``C = P_i + S_j``) are fixed, so
:func:`~rfs_swarm_env._kernels.divergence.pair_precisions` factorises each pair covariance once
per solve and stores its inverse and log-normaliser. A pair term then costs one quadratic form
and one ``exp`` per evaluation. When every component (or every target) shares one covariance, a
single entry per horizon slot is stored (index ``0``).

With covariance steering (:func:`steered_objective`) the covariances depend on the feedback
gains, and every 2 x 2 pair covariance is inverted in closed form at each evaluation.

Divergence codes (``kind``): ``KIND_L2``, ``KIND_CS`` (density form), ``KIND_L2_QUADRATIC``,
``KIND_L2_SOFTMIN`` (:mod:`rfs_swarm_env._kernels.divergence`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.adjoint import adjoint, gain_matrix
from rfs_swarm_env._kernels.divergence import (  # noqa: F401 (re-exported for the controllers)
    KIND_CS,
    KIND_L2,
    KIND_L2_QUADRATIC,
    KIND_L2_SOFTMIN,
    MODE_GAUSS2,
    MODE_PRECISION,
    log_self_inner,
    pair_precisions,
    rows_pass,
    terms,
    terms_lean,
)
from rfs_swarm_env._kernels.linalg import _NJIT, carve, carve_array, log_sum_exp_sum
from rfs_swarm_env._kernels.threads import compile_twice


@njit(inline="always", **_NJIT)
def _workspace(n_k, nch):
    """Scratch of :func:`terms`: ``rows, qsum (K,)``, ``gff, gr, hq (K, nch + 1)``,
    ``diff, t (nch + 1,)``, ``stats (2,)``, carved from one buffer (uninitialised: the
    kernel writes each entry before it reads it)."""
    w = nch + 1
    buf = np.empty(2 * n_k + 3 * n_k * w + 2 * w + 2)
    rows, o = carve(buf, 0, n_k)
    qsum, o = carve(buf, o, n_k)
    gff, o = carve_array(buf, o, (n_k, w))
    gr, o = carve_array(buf, o, (n_k, w))
    hq, o = carve_array(buf, o, (n_k, w))
    diff, o = carve(buf, o, w)
    t, o = carve(buf, o, w)
    stats, o = carve(buf, o, 2)
    return rows, qsum, gff, gr, hq, diff, t, stats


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


def _horizon_objective(
    u, m0, A, B, dims, r_weight, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg,
    kind, scale, attr, log_gg, want_grad, grad_u,
):  # fmt: skip
    """Whole-horizon objective ``J = sum_k r |u_k|^2 + sum_{k=1}^H D(f_k, g)`` (+ gradient).

    ``u (H, K, p)`` controls, ``m0 (K, n)`` current means, ``A (n, n)``, ``B (n, p)``,
    ``dims`` the ``dd`` state indices the divergence sees (a tuple: numba compiles a build per
    ``dd`` with unrolled pair loops; an array also works), ``r_weight`` the control weight
    (``R = r I``). Pair data have ``S = 1`` slot (covariances fixed over the horizon) or
    ``S = H`` (step ``k`` uses slot ``k - 1``). If ``want_grad``, ``grad_u (H, K, p)`` is
    overwritten with ``dJ/du`` by one adjoint pass.
    """
    n_h, n_k, n_u = u.shape
    n = m0.shape[1]
    dd = len(dims)  # a constant of the build when dims is a tuple
    M = rollout(u, m0, A, B)
    total = 0.0
    for k in range(n_h):
        for i in range(n_k):
            for c in range(n_u):
                total += r_weight * u[k, i, c] * u[k, i, c]
    X = np.empty((n_h, n_k, dd))
    GX = np.zeros((n_h, n_k, dd))
    G = np.zeros((n_h, n_k, n))
    rows = np.empty((n_h, n_k))
    qsum = np.empty((n_h, n_k))
    work = np.empty((n_h, 3, n_k, dd + 1))
    vec = np.empty((n_h, 2, dd + 1))
    stats = np.empty((n_h, 2))
    costs = np.empty(n_h)
    none = np.empty((1, 1, 1))
    for kk in prange(n_h):
        k = np.int64(kk) + 1
        slot = np.int64(kk) if prec_ff.shape[0] > 1 else np.int64(0)
        for i in range(n_k):
            for r in range(dd):
                X[kk, i, r] = M[k, i, dims[r]]
        costs[kk] = terms(
            MODE_PRECISION, dd, X[kk], none, logw, w, tx, none, logv, v, prec_ff, lnorm_ff, prec_fg,
            lnorm_fg, slot, kind, scale, attr, log_gg, want_grad, GX[kk], rows[kk],
            qsum[kk], work[kk, 0], work[kk, 1], work[kk, 2], vec[kk, 0], vec[kk, 1], stats[kk],
        )  # fmt: skip
        if want_grad:
            for i in range(n_k):
                for r in range(dd):
                    G[kk, i, dims[r]] = GX[kk, i, r]
    for kk in range(n_h):
        total += costs[kk]
    if want_grad:
        no3 = np.empty((1, 1, 1))  # covariance inputs and outputs of the adjoint: unused
        adjoint(
            u, G, no3, no3, np.empty((1, 1, 1, 1)), A, B, r_weight, logw > -np.inf, False, grad_u,
            no3,
        )  # fmt: skip
    return total


# The horizon steps in parallel threads or serially: one source, the same result; the caller
# (control.mpc_problem, compiled) picks the build the thread policy (use_threads) names.
horizon_objective_parallel, horizon_objective = compile_twice(_horizon_objective, **_NJIT)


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
    M = rollout(u, m0, A, B)
    X = np.empty((n_k, dd))
    rows, qsum, _, gr, hq, diff, t, _ = _workspace(n_k, dd)
    quad = kind == KIND_L2_QUADRATIC
    none = np.empty((1, 1, 1))
    out = np.zeros((n_h, n_k))
    for k in range(1, n_h + 1):
        slot = k - 1 if prec_fg.shape[0] > 1 else 0
        for i in range(n_k):
            for r in range(dd):
                X[i, r] = M[k, i, dims[r]]
        rows_pass(
            MODE_PRECISION, X, none, logw, tx, none, logv, v, prec_fg, lnorm_fg, slot, quad, True,
            True, dd, rows, qsum, gr, hq, diff, t,
        )  # fmt: skip
        for i in range(n_k):
            if logw[i] == -np.inf:
                continue
            if quad:
                out[k - 1, i] += attr * w[i] * hq[i, dd]
            elif kind == KIND_L2_SOFTMIN:
                out[k - 1, i] += attr * w[i] * gr[i, dd]
        if kind == KIND_CS:
            log_fg = log_sum_exp_sum(logw, rows)
            for i in range(n_k):
                if rows[i] > -np.inf and log_fg > -np.inf:
                    out[k - 1, i] += scale * math.exp(logw[i] + rows[i] - log_fg) * gr[i, dd]
        else:
            for i in range(n_k):
                if rows[i] > -np.inf:
                    out[k - 1, i] += 2.0 * scale * w[i] * math.exp(rows[i]) * gr[i, dd]
    return out


# --------------------------------------------------------------------------- covariance steering
# Each agent of group i applies a = u_{k,i} + K_{k,i} (xhat - x), K = [kp I, kv I]: the group
# mean still moves as m_{k+1} = A m_k + B u_k, but the group covariance now depends on the gains,
# P_{k+1} = M_k P_k M_k^T + Qn with M_k = A - B K_k. Every pair covariance is then a function of
# the controls and is inverted in closed form (2 x 2, position marginal) at every evaluation.


@njit(**_NJIT)
def _steered_forward(u, gains, m0, P0, A, B, Qn):
    """``means (H+1, K, n)``, ``covs (H+1, K, n, n)`` and ``MP[k, i] = M_{k,i} P_{k,i}``.

    ``P_{k+1}`` is evaluated on its upper triangle and mirrored, so it is exactly symmetric.
    """
    n_h, n_k, _ = u.shape
    n = m0.shape[1]
    covs = np.empty((n_h + 1, n_k, n, n))
    MP = np.empty((n_h, n_k, n, n))
    M = np.empty((n, n))
    for i in range(n_k):
        for a in range(n):
            for b in range(n):
                covs[0, i, a, b] = P0[i, a, b]
    means = rollout(u, m0, A, B)  # the means move with u alone (the feedback is zero-mean)
    for k in range(n_h):
        for i in range(n_k):
            gain_matrix(A, B, gains[k, i, 0], gains[k, i, 1], M)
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
    return means, covs, MP


@njit(**_NJIT)
def steered_rollout(u, gains, m0, P0, A, B, Qn):
    """Means and covariances of the groups over the horizon under controls and feedback gains.

    .. math::  m_{k+1} = A m_k + B u_k, \\quad P_{k+1} = M_k P_k M_k^T + Q_n, \\quad
               M_k = A - B [k_p I_2, \\; k_v I_2].

    ``u (H, K, 2)``, ``gains (H, K, 2)`` = ``[kp, kv]``, ``m0 (K, 4)``, ``P0 (K, 4, 4)``,
    ``A (4, 4)``, ``B (4, 2)``, ``Qn (4, 4)`` -> ``means (H + 1, K, 4)``,
    ``covs (H + 1, K, 4, 4)`` (index 0: the current ``m0``, ``P0``).
    """
    means, covs, _ = _steered_forward(u, gains, m0, P0, A, B, Qn)
    return means, covs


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

    with ``D`` chosen by ``kind`` as in :func:`~rfs_swarm_env._kernels.divergence.terms`
    (L2, Cauchy–Schwarz, L2 + quadratic, L2 + soft-min; ``cost = scale * base + attr *
    extra``) on the position marginals. Step ``k`` pairs ``m_k`` with ``P_k``
    (``P_1 = M_0 P_0 M_0^T + Q_n``); with zero gains this is :func:`horizon_objective` with
    ``propagate_covariance`` (``Q_n = Q``).

    Every pair covariance ``C = P_i + P_l`` or ``P_i + S_j`` (2 x 2) is inverted in closed form
    per evaluation. With ``d ln N(d; 0, C)/dd = -C^{-1} d`` and
    ``d ln N(d; 0, C)/dC = (C^{-1} d d^T C^{-1} - C^{-1}) / 2``, the backward pass
    (:func:`~rfs_swarm_env._kernels.adjoint.adjoint`) is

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
    means, covs, MP = _steered_forward(u, gains, m0, P0, A, B, Qn)
    total = 0.0
    for k in range(n_h):
        for i in range(n_k):
            for c in range(n_u):
                total += r * u[k, i, c] * u[k, i, c]
    n_j = tx.shape[0]
    rows, qsum, gff, gr, hq, diff, t, stats = _workspace(n_k, 5)
    # one buffer: the symmetrised target position blocks, the step gradient and the unused
    # pair data arguments of MODE_GAUSS2
    buf = np.empty(4 * n_j + 5 * n_k + 4 + 1)
    Ssym, o = carve_array(buf, 0, (n_j, 2, 2))
    grad, o = carve_array(buf, o, (n_k, 5))
    none_p, o = carve_array(buf, o, (1, 1, 1, 2, 2))
    none_l, o = carve_array(buf, o, (1, 1, 1))
    for j in range(n_j):
        Ssym[j, 0, 0] = S[j, 0, 0]
        Ssym[j, 0, 1] = 0.5 * (S[j, 0, 1] + S[j, 1, 0])
        Ssym[j, 1, 0] = Ssym[j, 0, 1]
        Ssym[j, 1, 1] = S[j, 1, 1]
    n_g = n_h if need_grad else 1
    G = np.zeros((n_g, n_k, n))
    GP = np.empty((n_g, n_k, 3))
    for k in range(1, n_h + 1):
        if need_grad:  # want_grad as a constant: the build without the gradient's work
            cost = terms_lean(
                MODE_GAUSS2, 2, means[k], covs[k], logw, w, tx, Ssym, logv, v, none_p, none_l,
                none_p, none_l, 0, kind, scale, attr, log_gg, True, grad, rows, qsum, gff, gr,
                hq, diff, t, stats,
            )  # fmt: skip
        else:
            cost = terms_lean(
                MODE_GAUSS2, 2, means[k], covs[k], logw, w, tx, Ssym, logv, v, none_p, none_l,
                none_p, none_l, 0, kind, scale, attr, log_gg, False, grad, rows, qsum, gff, gr,
                hq, diff, t, stats,
            )  # fmt: skip
        if cost == np.inf:
            if need_grad:
                grad_u[:] = np.nan
                grad_g[:] = np.nan
            return np.inf
        total += cost
        if need_grad:
            for i in range(n_k):
                G[k - 1, i, 0] = grad[i, 0]
                G[k - 1, i, 1] = grad[i, 1]
                for c in range(3):
                    GP[k - 1, i, c] = grad[i, 2 + c]
    if need_grad:
        adjoint(u, G, GP, gains, MP, A, B, r, logw > -np.inf, True, grad_u, grad_g)
    return total
