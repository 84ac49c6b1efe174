"""Compiled divergence terms between Gaussian mixtures (numba, cached on disk).

:func:`divergence_terms`: in one pass over the few (group, target) pairs of an unbatched pair
of mixtures, every quantity the reward needs (MATH.md §2–§3), with
``phi(a, A; b, B) = N(a; b, A + B)``: ``ln <f, f>``, ``ln <f, g>``, ``ln <g, g>`` (log-sum-exp,
``-inf`` when empty), the quadratic term ``Q = -sum_ij w_i v_j ln phi_ij`` and the soft-min term
``A = -sum_i w_i ln sum_j v_j phi_ij``. Equivalent to :mod:`rfs_swarm_env.gm.divergence`
(tested against it) without that module's general batched machinery.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rfs_swarm_env._kernels.linalg import cholesky, forward_solve, half_logdet, lse_add

_LOG_2PI = math.log(2.0 * math.pi)
_NJIT = {"cache": True, "error_model": "numpy"}

# Divergence kinds (the ``kind`` argument of the kernels; the registry of
# :mod:`rfs_swarm_env.gm.divergence` maps each name to one): ``scale * base + attr * extra``.
KIND_L2 = 0  # L2: <f,f> - 2 <f,g> + <g,g>
KIND_CS = 1  # Cauchy-Schwarz, density form: ln <f,f> / 2 + ln <g,g> / 2 - ln <f,g>
KIND_L2_QUADRATIC = 2  # L2 + all-pairs quadratic term Q
KIND_L2_SOFTMIN = 3  # L2 + soft-min attraction A


@njit(inline="always", **_NJIT)
def log_phi(a, A, b, B, C, L, inv, diff, y):
    """``ln N(a; b, A + B)`` by a Cholesky factor of ``C = A + B``; NaN if not PD.

    ``a, b (d,)``, ``A, B (d, d)``; ``C, L (d, d)``, ``inv, diff, y (d,)`` are scratch.
    """
    d = a.shape[0]
    for r in range(d):
        for c in range(r + 1):
            C[r, c] = A[r, c] + B[r, c]
        diff[r] = a[r] - b[r]
    if not cholesky(C, L, inv, False):
        return np.nan
    quad = forward_solve(L, inv, diff, y, False)
    return -0.5 * quad - half_logdet(L) - 0.5 * d * _LOG_2PI


@njit(**_NJIT)
def divergence_terms(wf, mf, Pf, wg, mg, Pg):
    """``(ln<f,f>, ln<f,g>, ln<g,g>, Q, A, ok)`` for unbatched mixtures.

    Parameters
    ----------
    wf : (I,), mf : (I, d), Pf : (I, d, d)
        Swarm mixture ``f`` (zero weights allowed).
    wg : (J,), mg : (J, d), Pg : (J, d, d)
        Formation ``g``.

    Returns
    -------
    lff, lfg, lgg, quad, softmin : float
    ok : bool
        False if some pair covariance is not positive definite.
    """
    n_i, d = mf.shape
    n_j = mg.shape[0]
    C = np.zeros((d, d))
    L = np.zeros((d, d))
    inv = np.zeros(d)
    diff = np.zeros(d)
    y = np.zeros(d)
    lff = -np.inf
    lfg = -np.inf
    lgg = -np.inf
    quad = 0.0
    soft = 0.0
    for i in range(n_i):
        if wf[i] <= 0.0:
            continue
        lw = math.log(wf[i])
        for k in range(n_i):
            if wf[k] <= 0.0:
                continue
            lp = log_phi(mf[i], Pf[i], mf[k], Pf[k], C, L, inv, diff, y)
            if lp != lp:
                return 0.0, 0.0, 0.0, 0.0, 0.0, False
            lff = lse_add(lff, lw + math.log(wf[k]) + lp)
        row = -np.inf
        for j in range(n_j):
            if wg[j] <= 0.0:
                continue
            lp = log_phi(mf[i], Pf[i], mg[j], Pg[j], C, L, inv, diff, y)
            if lp != lp:
                return 0.0, 0.0, 0.0, 0.0, 0.0, False
            lv = math.log(wg[j])
            row = lse_add(row, lv + lp)
            quad -= wf[i] * wg[j] * lp
        lfg = lse_add(lfg, lw + row)
        soft -= wf[i] * row
    for j in range(n_j):
        if wg[j] <= 0.0:
            continue
        for k in range(n_j):
            if wg[k] <= 0.0:
                continue
            lp = log_phi(mg[j], Pg[j], mg[k], Pg[k], C, L, inv, diff, y)
            if lp != lp:
                return 0.0, 0.0, 0.0, 0.0, 0.0, False
            lgg = lse_add(lgg, math.log(wg[j]) + math.log(wg[k]) + lp)
    return lff, lfg, lgg, quad, soft, True
