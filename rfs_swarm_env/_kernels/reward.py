"""The reward's divergence kernels (numba, cached on disk): the divergence of the live components
of a swarm mixture against its formation, by one pass of the divergence terms
(:func:`rfs_swarm_env._kernels.divergence.terms`, no gradient), unbatched
(:func:`divergence_terms`, :func:`divergence_value`) and batched (:func:`divergence_values`,
threaded over chunks of formations; one formation's own terms serve its ``R`` swarm mixtures).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.divergence import (
    KIND_CS,
    KIND_L2_QUADRATIC,
    MODE_PRECISION,
    log_self_inner,
    pair_precisions,
    pair_precisions_2d,
    terms,
)
from rfs_swarm_env._kernels.linalg import _NJIT, carve, carve_array, log_sum_exp_sum
from rfs_swarm_env._kernels.threads import parallel_kernel

__all__ = ["divergence_terms", "divergence_value", "divergence_values", "scratch_size"]


@njit(inline="always", **_NJIT)
def scratch_size(n_i, n_j, d):
    """Length of the scratch buffer of :func:`_reward_pass` for ``n_i`` swarm and ``n_j``
    target components of dimension ``d``."""
    pairs = n_i * n_i + n_i * n_j + n_j * n_j
    return (
        2 * (n_i + n_j) + (n_i + n_j) * d * (d + 1) + pairs * (d * d + 1)
        + 2 * n_i + 3 * n_i * (d + 1) + 2 * (d + 1) + 2
    )  # fmt: skip


@njit(inline="always", **_NJIT)
def _n_live(w):
    """The number of live components (``w > 0``) of weights ``w (K,)``."""
    n = 0
    for a in range(w.shape[0]):
        n += w[a] > 0.0
    return n


@njit(inline="always", **_NJIT)
def _copy_live(w, m, P, w_out, m_out, P_out):
    """Copy the live components of ``w (K,)``, ``m (K, d)``, ``P (K, d, d)``, in order, to the
    first rows of ``w_out``, ``m_out``, ``P_out`` (one row per live component)."""
    d = m.shape[1]
    k = 0
    for a in range(w.shape[0]):
        if w[a] > 0.0:
            w_out[k] = w[a]
            for r in range(d):
                m_out[k, r] = m[a, r]
                for c in range(d):
                    P_out[k, r, c] = P[a, r, c]
            k += 1


@njit(inline="always", **_NJIT)
def _target_part(wg, mg, Pg, buf):
    """The formation's share of :func:`_reward_pass`: its live components, pair data and
    ``ln <g, g>``, carved from the start of ``buf``.

    Returns ``(ok, (v, tx, S, logv, lgg), off)``: ``off`` is the first free entry of ``buf``.
    """
    d = mg.shape[1]
    n_j = _n_live(wg)
    v, o = carve(buf, 0, n_j)
    tx, o = carve_array(buf, o, (n_j, d))
    S, o = carve_array(buf, o, (1, n_j, d, d))
    _copy_live(wg, mg, Pg, v, tx, S[0])
    prec_gg, o = carve_array(buf, o, (1, n_j, n_j, d, d))
    lnorm_gg, o = carve_array(buf, o, (1, n_j, n_j))
    if d == 2:
        ok = pair_precisions_2d(S, S, prec_gg, lnorm_gg)
    else:
        ok = pair_precisions(S, S, prec_gg, lnorm_gg)
    logv, o = carve(buf, o, n_j)
    for a in range(n_j):
        logv[a] = math.log(v[a])
    lgg = log_self_inner(tx, logv, prec_gg, lnorm_gg) if ok else 0.0
    return ok, (v, tx, S, logv, lgg), o


@njit(**_NJIT)
def _swarm_part(wf, mf, Pf, target, kind, attr, buf, off):
    """The swarm's share of :func:`_reward_pass` against a formation's :func:`_target_part`
    ``target``, in ``buf`` from ``off`` (one formation's part serves several swarm mixtures);
    returns as :func:`_reward_pass`."""
    v, tx, S, logv, lgg = target
    d = mf.shape[1]
    n_i = _n_live(wf)
    n_j = v.shape[0]
    w, o = carve(buf, off, n_i)
    x, o = carve_array(buf, o, (n_i, d))
    P, o = carve_array(buf, o, (1, n_i, d, d))
    _copy_live(wf, mf, Pf, w, x, P[0])
    prec_ff, o = carve_array(buf, o, (1, n_i, n_i, d, d))
    lnorm_ff, o = carve_array(buf, o, (1, n_i, n_i))
    prec_fg, o = carve_array(buf, o, (1, n_i, n_j, d, d))
    lnorm_fg, o = carve_array(buf, o, (1, n_i, n_j))
    if d == 2:
        ok = pair_precisions_2d(P, P, prec_ff, lnorm_ff) and pair_precisions_2d(
            P, S, prec_fg, lnorm_fg
        )
    else:
        ok = pair_precisions(P, P, prec_ff, lnorm_ff) and pair_precisions(P, S, prec_fg, lnorm_fg)
    if not ok:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    logw, o = carve(buf, o, n_i)
    for a in range(n_i):
        logw[a] = math.log(w[a])
    rows, o = carve(buf, o, n_i)
    qsum, o = carve(buf, o, n_i)
    work, o = carve_array(buf, o, (3, n_i, d + 1))
    vec, o = carve_array(buf, o, (2, d + 1))
    stats, o = carve(buf, o, 2)
    cost = terms(
        MODE_PRECISION, d, x, P[0], logw, w, tx, S[0], logv, v, prec_ff, lnorm_ff, prec_fg,
        lnorm_fg, 0, kind, 1.0, attr, lgg, False, work[0], rows, qsum, work[0],
        work[1], work[2], vec[0], vec[1], stats,
    )  # fmt: skip
    lff = stats[0] + math.log(stats[1]) if stats[1] > 0.0 else -np.inf
    lfg = log_sum_exp_sum(logw, rows)
    quad = 0.0
    soft = 0.0
    for i in range(n_i):
        quad -= w[i] * qsum[i]
        soft -= w[i] * rows[i]
    return True, cost, lff, lfg, lgg, quad, soft


@njit(**_NJIT)
def _reward_pass(wf, mf, Pf, wg, mg, Pg, kind, attr, buf):
    """:func:`~rfs_swarm_env._kernels.divergence.terms` (no gradient) on the live components of
    an unbatched pair (:func:`_target_part`, then :func:`_swarm_part`).

    ``buf`` is a float scratch buffer of at least :func:`scratch_size` entries (length 0:
    allocated here), so that a batch of pairs reuses one buffer per thread.

    Returns ``(ok, cost, lff, lfg, lgg, quad, soft)`` (``quad``/``soft`` accumulated only for
    ``KIND_L2_QUADRATIC``/``KIND_L2_SOFTMIN`` and those of the swarm's live components).
    """
    need = scratch_size(_n_live(wf), _n_live(wg), mf.shape[1])
    if buf.shape[0] < need:
        buf = np.empty(need)
    ok, target, off = _target_part(wg, mg, Pg, buf)
    if not ok:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return _swarm_part(wf, mf, Pf, target, kind, attr, buf, off)


@njit(**_NJIT)
def divergence_terms(wf, mf, Pf, wg, mg, Pg):
    """``(ln<f,f>, ln<f,g>, ln<g,g>, Q, A, ok)`` for unbatched mixtures.

    Parameters
    ----------
    wf : (I,), mf : (I, d), Pf : (I, d, d)
        Swarm mixture ``f`` (zero weights allowed: those slots are absent).
    wg : (J,), mg : (J, d), Pg : (J, d, d)
        Formation ``g``.

    Returns
    -------
    lff, lfg, lgg, quad, softmin : float
        ``-inf`` for the log inner products of an empty mixture; ``Q = -sum_ij w_i v_j
        ln phi_ij``, ``A = -sum_i w_i ln sum_j v_j phi_ij``.
    ok : bool
        False if some pair covariance is not positive definite.
    """
    ok, _, lff, lfg, lgg, quad, soft = _reward_pass(
        wf, mf, Pf, wg, mg, Pg, KIND_L2_QUADRATIC, 0.0, np.empty(0)
    )
    return lff, lfg, lgg, quad, soft, ok


@njit(**_NJIT)
def divergence_value(wf, mf, Pf, wg, mg, Pg, kind, attr, buf=None):
    """``(D(f, g), ok)`` of kind ``kind`` (``KIND_*``, the registry's ``spec.kind``) with the
    attraction weight ``attr`` (``base + attr * extra``), for unbatched mixtures as in
    :func:`divergence_terms`. Cauchy–Schwarz (``>= 0`` by the Cauchy–Schwarz inequality) is
    clamped at 0 against rounding, and needs ``f`` and ``g`` of positive mass. ``buf``: an
    optional scratch buffer (see :func:`_reward_pass`)."""
    scratch = np.empty(0) if buf is None else buf
    ok, cost, _, _, _, _, _ = _reward_pass(wf, mf, Pf, wg, mg, Pg, kind, attr, scratch)
    return _clamped(kind, cost), ok


@njit(inline="always", **_NJIT)
def _clamped(kind, cost):
    """Cauchy–Schwarz (``>= 0``) clamped at 0 against rounding; other kinds as they are."""
    return 0.0 if kind == KIND_CS and cost < 0.0 else cost


@parallel_kernel(cache=True, error_model="numpy")
def _divergence_rows(wf, mf, Pf, wg, mg, Pg, kind, attr, chunk, size, out, ok):
    n, n_r = wf.shape[0], wf.shape[1]
    for c in prange((n + chunk - 1) // chunk):  # one scratch buffer per chunk of formations
        buf = np.empty(size)
        for s in range(c * chunk, min(n, (c + 1) * chunk)):
            ok_g, target, off = _target_part(wg[s], mg[s], Pg[s], buf)
            for r in range(n_r):  # the swarm mixtures of formation s share its part
                if not ok_g:
                    out[s, r], ok[s, r] = 0.0, False
                    continue
                ok_r, cost, _, _, _, _, _ = _swarm_part(
                    wf[s, r], mf[s, r], Pf[s, r], target, kind, attr, buf, off
                )
                out[s, r], ok[s, r] = _clamped(kind, cost), ok_r


def divergence_values(wf, mf, Pf, wg, mg, Pg, kind, attr):
    """:func:`divergence_value` of each of ``S`` pairs (batch-first, threaded over chunks of
    pairs): ``wf (S, I)``, ``mf (S, I, d)``, ``Pf (S, I, d, d)``, ``wg (S, J)``, ``mg (S, J,
    d)``, ``Pg (S, J, d, d)``; returns ``(values (S,), ok (S,))``. With ``R`` swarm mixtures
    per formation, ``wf (S, R, I)``, ``mf (S, R, I, d)``, ``Pf (S, R, I, d, d)``: ``(values (S,
    R), ok (S, R))``, the formation's own terms computed once for its ``R`` mixtures."""
    rows = wf.ndim == 3
    if not rows:
        wf, mf, Pf = wf[:, None], mf[:, None], Pf[:, None]
    s, n_r, n_i, n_j, d = wf.shape[0], wf.shape[1], wf.shape[2], wg.shape[1], mf.shape[-1]
    out = np.empty((s, n_r))
    ok = np.empty((s, n_r), dtype=np.bool_)
    chunk = 64
    n_chunks = (s + chunk - 1) // chunk
    _divergence_rows(
        wf, mf, Pf, wg, mg, Pg, kind, attr, chunk, scratch_size(n_i, n_j, d), out, ok,
        work=s * n_r * (n_i + n_j) ** 2 * d * d, tasks=n_chunks,
    )  # fmt: skip
    return (out, ok) if rows else (out[:, 0], ok[:, 0])
