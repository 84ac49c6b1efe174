"""Compiled pair kernels for Gaussian overlaps (numba, cached on disk).

Every closed form of this package reduces to one primitive evaluated over pairs of components:
``l_ij = ln N(a_i; b_j, A_i + B_j)`` and, for gradients, ``s_ij = (A_i + B_j)^{-1}(a_i - b_j)``.
numpy's batched ``cholesky``/``solve`` loop over one LAPACK call per 4x4 matrix, far too slow
for the 10^6 pairs of two 1000-component mixtures. These kernels factorise each pair
covariance inline (Cholesky with reciprocal pivots: unrolled and vectorised over ``j`` for
d = 2 and d = 4, :mod:`rfs_swarm_env._kernels.linalg` otherwise), parallel over rows, and the
row kernel reduces over ``j`` on the fly so that no ``(I, J)`` array is ever stored.
Timings: ``benchmarks/bench_divergence.py``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.linalg import (
    _LOG_2PI,
    _NJIT,
    back_solve,
    cholesky,
    forward_solve,
    half_logdet,
)
from rfs_swarm_env._kernels.threads import ParallelKernel

# Reassociation lets LLVM vectorise the branch-free pair loops below; no "nnan"/"ninf": weights
# of zero enter as log-weights of -inf and must stay exact.
_NJIT_VEC = {**_NJIT, "fastmath": {"nsz", "arcp", "contract", "reassoc"}}
_TINY = 1e-300


@njit(inline="always", **_NJIT)
def _pair(A, B, a, b, n, i, j, C, L, inv, diff, y, x):
    """Cholesky of ``C = A[n,i] + B[n,j]``, solve ``C x = a_i - b_j``; returns ``(ok, l_ij)``."""
    d = C.shape[0]
    for r in range(d):
        for c in range(r + 1):
            C[r, c] = A[n, i, r, c] + B[n, j, r, c]
        diff[r] = a[n, i, r] - b[n, j, r]
    if not cholesky(C, L, inv, True):
        return False, 0.0
    maha = forward_solve(L, inv, diff, y, True)
    back_solve(L, inv, y, x, True)
    return True, -0.5 * (maha + d * _LOG_2PI) - half_logdet(L)


@njit(inline="always", **_NJIT)
def _pair_scratch(d):
    """Scratch of :func:`_pair`: ``C, L (d, d)``, ``inv, diff, y, x (d,)``."""
    return np.empty((d, d)), np.empty((d, d)), np.empty(d), np.empty(d), np.empty(d), np.empty(d)


@njit(inline="always", **_NJIT)
def _overlap_row(a, A, b, B, n, i, out_log, out_sol, want_sol, C, L, inv, diff, y, x):
    """Row ``(n, i)`` of :func:`pair_rows` without ``reduce``: ``out_log[n, i, j] = l_ij`` and,
    if ``want_sol``, ``out_sol[n, i, j] = s_ij`` for every ``j`` (``-inf`` and ``0`` for a pair
    covariance that is not positive definite); returns ``False`` if there was one."""
    ok = True
    for j in range(b.shape[1]):
        good, l_ij = _pair(A, B, a, b, n, i, j, C, L, inv, diff, y, x)
        if not good:
            ok = False
            l_ij = -np.inf
            x[:] = 0.0
        out_log[n, i, j] = l_ij
        if want_sol:
            for r in range(a.shape[2]):
                out_sol[n, i, j, r] = x[r]
    return ok


@njit(inline="always", **_NJIT)
def _stats_row(
    a, A, b, B, n, i, log_v, lse, gbar, qsum, hsum, want_grad, want_quad, C, L, inv, diff, y, x,
):  # fmt: skip
    """Row ``(n, i)`` of :func:`pair_rows` with ``reduce`` (see :func:`row_stats_flat`): the
    online log-sum-exp over ``j`` and the sums it weights; returns ``False`` if a pair
    covariance was not positive definite (that pair is skipped)."""
    d = a.shape[2]
    ok = True
    g_acc = np.zeros(d)
    h_acc = np.zeros(d)
    run_max = -np.inf
    run_sum = 0.0
    q_acc = 0.0
    for j in range(b.shape[1]):
        lv = log_v[n, j]
        if lv == -np.inf:
            continue
        good, l_ij = _pair(A, B, a, b, n, i, j, C, L, inv, diff, y, x)
        if not good:
            ok = False
            continue
        e = l_ij + lv
        if e > run_max:
            scale = math.exp(run_max - e)
            run_sum = run_sum * scale + 1.0
            if want_grad:
                for r in range(d):
                    g_acc[r] = g_acc[r] * scale + x[r]
            run_max = e
        else:
            wgt = math.exp(e - run_max)
            run_sum += wgt
            if want_grad:
                for r in range(d):
                    g_acc[r] += wgt * x[r]
        if want_quad:
            v = math.exp(lv)
            q_acc += v * l_ij
            for r in range(d):
                h_acc[r] += v * x[r]
    lse[n, i] = run_max + math.log(run_sum) if run_sum > 0.0 else -np.inf
    for r in range(d):
        gbar[n, i, r] = g_acc[r] / run_sum if (want_grad and run_sum > 0.0) else 0.0
        hsum[n, i, r] = h_acc[r]
    qsum[n, i] = q_acc
    return ok


def _pair_rows(
    a, A, b, B, out_log, out_sol, log_v, lse, gbar, qsum, hsum, reduce, want_a, want_b,
):  # fmt: skip
    """Every row ``(n, i)`` against every ``j``, in the generic layout (any ``d``).

    ``reduce`` false: :func:`log_overlap_flat` (``want_a`` = ``want_sol``; ``log_v`` to
    ``hsum`` unused); ``reduce``: :func:`row_stats_flat` (``want_a, want_b`` = ``want_grad,
    want_quad``; ``out_log``, ``out_sol`` unused). Shapes: ``a (n, I, d)``, ``A (n, I, d, d)``,
    ``b (n, J, d)``, ``B (n, J, d, d)``, the outputs as in those functions. Returns ``False``
    if some pair covariance was not positive definite.
    """
    n_batch, n_i, d = a.shape
    total = n_batch * n_i
    ok = np.ones(total, dtype=np.bool_)
    for flat in prange(total):
        n = flat // n_i
        i = flat % n_i
        C, L, inv, diff, y, x = _pair_scratch(d)
        if reduce:
            ok[flat] = _stats_row(
                a, A, b, B, n, i, log_v, lse, gbar, qsum, hsum, want_a, want_b, C, L, inv, diff,
                y, x,
            )  # fmt: skip
        else:
            ok[flat] = _overlap_row(
                a, A, b, B, n, i, out_log, out_sol, want_a, C, L, inv, diff, y, x
            )
    return ok.all()


# ----------------------------------------------------------------------------------------------
# Structure-of-arrays kernels for d = 2 and d = 4 (vectorised over j, unlike the generic ones): the
# second set is passed transposed, means ``bT (n, d, J)`` and lower-triangle covariance entries
# ``BT (n, T, J)`` in the order (0,0), (1,0), (1,1), (2,0), (2,1), (2,2), (3,0), ..., so that the
# inner loop over ``j`` is branch-free, reads contiguous memory and vectorises.


@njit(inline="always", **_NJIT_VEC)
def _row_pass4(a, A, bT, BT, n, i, lb, pb, xb, bad):
    n_j = bT.shape[2]
    A00, A10, A11 = A[n, i, 0, 0], A[n, i, 1, 0], A[n, i, 1, 1]
    A20, A21, A22 = A[n, i, 2, 0], A[n, i, 2, 1], A[n, i, 2, 2]
    A30, A31, A32, A33 = A[n, i, 3, 0], A[n, i, 3, 1], A[n, i, 3, 2], A[n, i, 3, 3]
    a0, a1, a2, a3 = a[n, i, 0], a[n, i, 1], a[n, i, 2], a[n, i, 3]
    for j in range(n_j):
        c00 = A00 + BT[n, 0, j]
        l00 = math.sqrt(max(c00, _TINY))
        i0 = 1.0 / l00
        l10 = (A10 + BT[n, 1, j]) * i0
        l20 = (A20 + BT[n, 3, j]) * i0
        l30 = (A30 + BT[n, 6, j]) * i0
        c11 = A11 + BT[n, 2, j] - l10 * l10
        l11 = math.sqrt(max(c11, _TINY))
        i1 = 1.0 / l11
        l21 = (A21 + BT[n, 4, j] - l20 * l10) * i1
        l31 = (A31 + BT[n, 7, j] - l30 * l10) * i1
        c22 = A22 + BT[n, 5, j] - l20 * l20 - l21 * l21
        l22 = math.sqrt(max(c22, _TINY))
        i2 = 1.0 / l22
        l32 = (A32 + BT[n, 8, j] - l30 * l20 - l31 * l21) * i2
        c33 = A33 + BT[n, 9, j] - l30 * l30 - l31 * l31 - l32 * l32
        l33 = math.sqrt(max(c33, _TINY))
        i3 = 1.0 / l33
        y0 = (a0 - bT[n, 0, j]) * i0
        y1 = (a1 - bT[n, 1, j] - l10 * y0) * i1
        y2 = (a2 - bT[n, 2, j] - l20 * y0 - l21 * y1) * i2
        y3 = (a3 - bT[n, 3, j] - l30 * y0 - l31 * y1 - l32 * y2) * i3
        x3 = y3 * i3
        x2 = (y2 - l32 * x3) * i2
        x1 = (y1 - l21 * x2 - l31 * x3) * i1
        xb[0, j] = (y0 - l10 * x1 - l20 * x2 - l30 * x3) * i0
        xb[1, j] = x1
        xb[2, j] = x2
        xb[3, j] = x3
        lb[j] = -0.5 * (y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3)
        pb[j] = l00 * l11 * l22 * l33
        bad[j] = 1.0 if (c00 <= 0.0) | (c11 <= 0.0) | (c22 <= 0.0) | (c33 <= 0.0) else 0.0


@njit(inline="always", **_NJIT_VEC)
def _row_pass2(a, A, bT, BT, n, i, lb, pb, xb, bad):
    n_j = bT.shape[2]
    A00, A10, A11 = A[n, i, 0, 0], A[n, i, 1, 0], A[n, i, 1, 1]
    a0, a1 = a[n, i, 0], a[n, i, 1]
    for j in range(n_j):
        c00 = A00 + BT[n, 0, j]
        l00 = math.sqrt(max(c00, _TINY))
        i0 = 1.0 / l00
        l10 = (A10 + BT[n, 1, j]) * i0
        c11 = A11 + BT[n, 2, j] - l10 * l10
        l11 = math.sqrt(max(c11, _TINY))
        i1 = 1.0 / l11
        y0 = (a0 - bT[n, 0, j]) * i0
        y1 = (a1 - bT[n, 1, j] - l10 * y0) * i1
        x1 = y1 * i1
        xb[0, j] = (y0 - l10 * x1) * i0
        xb[1, j] = x1
        lb[j] = -0.5 * (y0 * y0 + y1 * y1)
        pb[j] = l00 * l11
        bad[j] = 1.0 if (c00 <= 0.0) | (c11 <= 0.0) else 0.0


@njit(inline="always", **_NJIT_VEC)
def _row_pass(a, A, bT, BT, n, i, lb, pb, xb, bad):
    if a.shape[2] == 4:
        _row_pass4(a, A, bT, BT, n, i, lb, pb, xb, bad)
    else:
        _row_pass2(a, A, bT, BT, n, i, lb, pb, xb, bad)
    d = a.shape[2]
    for j in range(bT.shape[2]):
        lb[j] = lb[j] - math.log(pb[j]) - 0.5 * d * _LOG_2PI


@njit(inline="always", **_NJIT_VEC)
def _soa_overlap_row(n, i, lb, bad, xb, out_log, out_sol, want_sol):
    """:func:`_overlap_row` from the row terms of :func:`_row_pass`; returns the row's count of
    pairs that are not positive definite."""
    nb = 0.0
    for j in range(lb.shape[0]):
        nb += bad[j]
        out_log[n, i, j] = lb[j] if bad[j] == 0.0 else -np.inf
    if want_sol:
        for j in range(lb.shape[0]):
            for r in range(xb.shape[0]):
                out_sol[n, i, j, r] = xb[r, j] if bad[j] == 0.0 else 0.0
    return nb


@njit(inline="always", **_NJIT_VEC)
def _soa_stats_row(n, i, lb, pb, bad, xb, log_v, lse, gbar, qsum, hsum, want_grad, want_quad):
    """:func:`_stats_row` from the row terms of :func:`_row_pass` (two passes over ``j``: the
    maximum, then the weights); returns the row's count of pairs that are not positive
    definite."""
    n_j, d = lb.shape[0], xb.shape[0]
    run_max = -np.inf
    nb = 0.0
    for j in range(n_j):
        nb += bad[j]
        e = lb[j] + log_v[n, j]
        if e > run_max:
            run_max = e
    if want_quad:
        q = 0.0
        for j in range(n_j):
            v = math.exp(log_v[n, j])
            q += v * lb[j] if v > 0.0 else 0.0
        qsum[n, i] = q
        for r in range(d):
            h = 0.0
            for j in range(n_j):
                h += math.exp(log_v[n, j]) * xb[r, j]
            hsum[n, i, r] = h
    if run_max == -np.inf:
        lse[n, i] = -np.inf
        for r in range(d):
            gbar[n, i, r] = 0.0
        return nb
    total_w = 0.0
    for j in range(n_j):
        e = math.exp(lb[j] + log_v[n, j] - run_max)
        pb[j] = e
        total_w += e
    lse[n, i] = run_max + math.log(total_w)
    if want_grad:
        inv_w = 1.0 / total_w
        for r in range(d):
            g = 0.0
            for j in range(n_j):
                g += pb[j] * xb[r, j]
            gbar[n, i, r] = g * inv_w
    else:
        for r in range(d):
            gbar[n, i, r] = 0.0
    return nb


def _soa_rows(
    a, A, bT, BT, out_log, out_sol, log_v, lse, gbar, qsum, hsum, reduce, want_a, want_b,
):  # fmt: skip
    """:func:`_pair_rows` for d in (2, 4) with the second set in SoA layout."""
    n_i, d, n_j = a.shape[1], a.shape[2], bT.shape[2]
    total = a.shape[0] * n_i
    bad_row = np.zeros(total)
    for flat in prange(total):
        n = flat // n_i
        i = flat % n_i
        # The row's scratch, allocated here: from an inline helper returning the four arrays
        # the kernel ran measurably slower.
        lb = np.empty(n_j)  # log-terms
        pb = np.empty(n_j)  # pivot products, then weights
        bad = np.empty(n_j)  # 1.0 where the pair covariance is not positive definite
        xb = np.empty((d, n_j))  # solutions
        _row_pass(a, A, bT, BT, n, i, lb, pb, xb, bad)
        if reduce:
            bad_row[flat] = _soa_stats_row(
                n, i, lb, pb, bad, xb, log_v, lse, gbar, qsum, hsum, want_a, want_b
            )
        else:
            bad_row[flat] = _soa_overlap_row(n, i, lb, bad, xb, out_log, out_sol, want_a)
    return bad_row.sum() == 0.0


_TRI = {
    2: ((0, 0), (1, 0), (1, 1)),
    4: ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (3, 0), (3, 1), (3, 2), (3, 3)),
}


# Each kernel in a threaded and a serial build; a call runs threaded when the package's thread
# policy says so for its component pairs (work) and rows (tasks).
pair_rows = ParallelKernel(_pair_rows, **_NJIT)
soa_rows = ParallelKernel(_soa_rows, **_NJIT_VEC)
_NONE2, _NONE3, _NONE4 = np.empty((0, 0)), np.empty((0, 0, 0)), np.empty((0, 0, 0, 0))  # unused


def _rows(a, A, b, B, outputs, reduce, want_a, want_b):
    """:func:`soa_rows` for d in (2, 4) (the second set transposed by :func:`to_soa`), else
    :func:`pair_rows`, with the thread policy's ``work`` (pairs) and ``tasks`` (rows)."""
    rows = a.shape[0] * a.shape[1]
    size = {"work": rows * b.shape[1], "tasks": rows}
    if a.shape[-1] in _TRI:
        bT, BT = to_soa(b, B)
        return soa_rows(a, A, bT, BT, *outputs, reduce, want_a, want_b, **size)
    return pair_rows(a, A, b, B, *outputs, reduce, want_a, want_b, **size)


def to_soa(means, covs):
    """Transpose ``means (n, J, d)``, ``covs (n, J, d, d)`` to ``(n, d, J)``, ``(n, T, J)``."""
    d = means.shape[-1]
    rows = np.array([rc[0] for rc in _TRI[d]])
    cols = np.array([rc[1] for rc in _TRI[d]])
    bT = np.ascontiguousarray(np.swapaxes(means, -1, -2))
    BT = np.ascontiguousarray(np.moveaxis(covs[..., rows, cols], -1, -2))
    return bT, BT


def log_overlap_flat(a, A, b, B, out_log, out_sol, want_sol):
    """Fill ``out_log[n, i, j] = l_ij`` and, if ``want_sol``, ``out_sol[n, i, j] = s_ij``.

    Shapes: ``a (n, I, d)``, ``A (n, I, d, d)``, ``b (n, J, d)``, ``B (n, J, d, d)``,
    ``out_log (n, I, J)``, ``out_sol (n, I, J, d)``. Returns ``False`` if some pair covariance
    was not positive definite (its entries are then ``-inf`` and ``0``).
    """
    outputs = (out_log, out_sol, _NONE2, _NONE2, _NONE3, _NONE2, _NONE3)
    return _rows(a, A, b, B, outputs, False, want_sol, False)


def row_stats_flat(a, A, b, B, log_v, lse, gbar, qsum, hsum, want_grad, want_quad):
    """Row reductions over pairs, without materialising any ``(I, J)`` array.

    With the weights ``v_j = exp(log_v[n, j])`` (pairs with ``v_j = 0`` are skipped), fills

    * ``lse[n, i]  = ln sum_j v_j exp(l_ij)``                       (online log-sum-exp)
    * ``gbar[n, i] = sum_j r_ij s_ij``, ``r_ij = v_j exp(l_ij - lse_i)``   (if ``want_grad``)
    * ``qsum[n, i] = sum_j v_j l_ij``, ``hsum[n, i] = sum_j v_j s_ij``     (if ``want_quad``)

    Shapes: ``a (n, I, d)``, ``A (n, I, d, d)``, ``b (n, J, d)``, ``B (n, J, d, d)``,
    ``log_v (n, J)``, ``lse, qsum (n, I)``, ``gbar, hsum (n, I, d)``. Returns ``False`` if a
    pair covariance was not positive definite.
    """
    outputs = (_NONE3, _NONE4, log_v, lse, gbar, qsum, hsum)
    return _rows(a, A, b, B, outputs, True, want_grad, want_quad)
