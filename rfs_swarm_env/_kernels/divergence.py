"""The compiled divergence kernel (numba, cached on disk): one pass over the component pairs of
a swarm mixture ``f = sum_i w_i N(m_i, P_i)`` and a formation ``g = sum_j v_j N(n_j, S_j)``
that gives every divergence of the registry (:mod:`rfs_swarm_env.gm.divergence`) and its exact
gradient (``docs/MATH.md`` §2–§3); the MPC horizon's backward pass through these gradients is
:func:`rfs_swarm_env._kernels.adjoint.adjoint`.

With ``phi_ij = N(m_i; n_j, P_i + S_j)`` (``ln phi_ij`` is the pair's *log-term*):

* ``<f, f>`` is summed once per unordered pair in the linear domain, after a shift by the
  largest diagonal log-term: by the Cauchy–Schwarz inequality
  ``w_i w_l phi_il <= max(w_i^2 phi_ii, w_l^2 phi_ll)``, so no term overflows and the sum
  (``>= 1`` after the shift) never underflows;
* the swarm–target rows ``r_i = ln sum_j v_j phi_ij`` use an online log-sum-exp, so
  Cauchy–Schwarz and the soft-min stay finite when the swarm is far from every target;
* the divergence is ``cost = scale * base + attr * extra`` by ``kind``: 0 = L2
  (``<f,f> - 2 <f,g> + <g,g>``), 1 = Cauchy–Schwarz, density form
  (``ln <f,f> / 2 + ln <g,g> / 2 - ln <f,g>``), 2 = L2 + the all-pairs quadratic term
  ``Q = -sum_ij w_i v_j ln phi_ij``, 3 = L2 + the soft-min attraction ``A = -sum_i w_i r_i``.

Two pair evaluations (``mode``), the only thing that differs between the callers:

* ``MODE_PRECISION``: every pair covariance is fixed (factorised once, see
  :func:`pair_precisions`): a pair term is one quadratic form with the stored inverse;
  derivatives with respect to the means (the reward, the MPC with fixed covariances);
* ``MODE_GAUSS2``: 2 x 2 pair covariances inverted in closed form at each evaluation;
  derivatives with respect to the means and the covariances (covariance steering).

Kernels: :func:`terms` (the divergence of one mixture pair, optionally its
gradient; :data:`terms_lean`, a build without reference counting),
:func:`pair_precisions`, :func:`log_self_inner`; the reward's calls (the live components of a
swarm against its formation, unbatched and batched) are :mod:`rfs_swarm_env._kernels.reward`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.core.cpu import CPUTargetOptions

from rfs_swarm_env._kernels.linalg import (
    _LOG_2PI,
    _NJIT,
    cholesky,
    cholesky_inverse,
    half_logdet,
    inverse2,
    log_sum_exp_sum,
    lse_push,
)
from rfs_swarm_env._kernels.threads import another_build

_NEGLIGIBLE = -41.5  # ln(1e-18): relative size below which a term is dropped
_NO_CHANNELS = (0.0, 0.0, 0.0, 0.0, 0.0)  # the channel tuple of a MODE_PRECISION pair: unused

# Divergence kinds (the ``kind`` argument of the kernels; the registry of
# :mod:`rfs_swarm_env.gm.divergence` maps each name to one): ``scale * base + attr * extra``.
KIND_L2 = 0  # L2: <f,f> - 2 <f,g> + <g,g>
KIND_CS = 1  # Cauchy-Schwarz, density form: ln <f,f> / 2 + ln <g,g> / 2 - ln <f,g>
KIND_L2_QUADRATIC = 2  # L2 + all-pairs quadratic term Q
KIND_L2_SOFTMIN = 3  # L2 + soft-min attraction A

# Pair evaluations (``mode``).
MODE_PRECISION = 0  # stored inverses; derivative channels: the dd mean entries
MODE_GAUSS2 = 1  # closed-form 2 x 2; channels: mean (2) and covariance (00, 01, 11)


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


@njit(**_NJIT)
def pair_precisions_2d(Pa, Pb, prec, lnorm):
    """:func:`pair_precisions` of planar covariances (``d = 2``) in closed form
    (:func:`rfs_swarm_env._kernels.linalg.inverse2`): equal to it up to rounding, without its
    scratch matrices and loops over ``d``. The reward's pass uses it; the MPC keeps the
    Cholesky form."""
    n_s, n_i, n_j = Pa.shape[0], Pa.shape[1], Pb.shape[1]
    for s in range(n_s):
        for i in range(n_i):
            for j in range(n_j):
                ok, det, i00, i01, i11 = inverse2(
                    Pa[s, i, 0, 0] + Pb[s, j, 0, 0],
                    Pa[s, i, 1, 0] + Pb[s, j, 1, 0],
                    Pa[s, i, 1, 1] + Pb[s, j, 1, 1],
                    False,
                )
                if not ok:
                    return False
                prec[s, i, j, 0, 0] = i00
                prec[s, i, j, 0, 1] = i01
                prec[s, i, j, 1, 0] = i01
                prec[s, i, j, 1, 1] = i11
                lnorm[s, i, j] = -0.5 * (2.0 * _LOG_2PI + math.log(det))
    return True


@njit(inline="always", **_NJIT)
def _slots(prec, i, j):
    """The indices ``(a, b)`` of the pair ``(i, j)`` in pair data ``prec (S, I', J', ...)``:
    ``i`` and ``j``, or 0 on an axis of size 1 (one covariance shared by every component)."""
    return (0 if prec.shape[1] == 1 else i), (0 if prec.shape[2] == 1 else j)


@njit(inline="always", **_NJIT)
def _pair(mode, dd, x, i, y, j, Px, Py, prec, lnorm, slot, diff, t, fill):
    """One pair term ``ln phi = base - q / 2`` between ``x[i]`` and ``y[j]``.

    Returns ``(ok, base, q, tv)`` and the channels ``-d ln phi / d theta_i`` (read them with
    :func:`_channel`): the mean channels ``C^{-1} (x_i - y_j)`` and (``MODE_GAUSS2``) the
    covariance channels ``-(s s^T - C^{-1}) / 2`` (entries 00, 01, 11). ``MODE_PRECISION``
    reads the stored ``prec[slot, a, b]``, ``lnorm[slot, a, b]`` (``a, b`` of :func:`_slots`)
    and, if ``fill``, writes its ``dd`` channels to ``t``; ``MODE_GAUSS2`` inverts
    ``C = Px[i] + Py[j]`` (position block), returns its 5 channels as the tuple ``tv`` (held in
    registers, not stored) and ``q = 0`` with the whole log-term in ``base``. ``ok`` is
    ``False`` if ``C`` is not positive definite.
    """
    if mode == MODE_PRECISION:
        a, b = _slots(prec, i, j)
        for r in range(dd):
            diff[r] = x[i, r] - y[j, r]
        q = 0.0
        for r in range(dd):
            acc = 0.0
            for c in range(dd):
                acc += prec[slot, a, b, r, c] * diff[c]
            if fill:
                t[r] = acc
            q += acc * diff[r]
        return True, lnorm[slot, a, b], q, _NO_CHANNELS
    d0 = x[i, 0] - y[j, 0]
    d1 = x[i, 1] - y[j, 1]
    ok, det, i00, i01, i11 = inverse2(
        Px[i, 0, 0] + Py[j, 0, 0], Px[i, 0, 1] + Py[j, 0, 1], Px[i, 1, 1] + Py[j, 1, 1], True
    )
    if not ok:
        return False, 0.0, 0.0, _NO_CHANNELS
    s0 = i00 * d0 + i01 * d1
    s1 = i01 * d0 + i11 * d1
    tv = (s0, s1, -(0.5 * (s0 * s0 - i00)), -(0.5 * (s0 * s1 - i01)), -(0.5 * (s1 * s1 - i11)))
    return True, -_LOG_2PI - 0.5 * math.log(det) - 0.5 * (s0 * d0 + s1 * d1), 0.0, tv


@njit(inline="always", **_NJIT)
def _channel(mode, t, tv, c):
    """Channel ``c`` of the last :func:`_pair`: ``t[c]`` (``MODE_PRECISION``) or ``tv[c]``."""
    return t[c] if mode == MODE_PRECISION else tv[c]


@njit(inline="always", **_NJIT)
def _self_pass(mode, x, Px, logw, prec, lnorm, slot, want_grad, nmean, nch, gff, diag, diff, t):
    """``<f, f> = exp(shift) * total`` over unordered pairs; returns ``(ok, shift, total)``.

    If ``want_grad``, adds ``d<f,f>/d theta / exp(shift)`` to ``gff (K, nch)`` (zeroed by the
    caller; the first ``nmean`` channels are the means, the rest covariance entries).
    ``diag (K,)`` is scratch (the diagonal log-terms ``2 ln w_i + ln phi_ii``).
    """
    n_k = logw.shape[0]
    shift = -np.inf
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        ok, base, q, _ = _pair(mode, nmean, x, i, x, i, Px, Px, prec, lnorm, slot, diff, t, False)
        if not ok:
            return False, 0.0, 0.0
        diag[i] = 2.0 * logw[i] + base - 0.5 * q
        if diag[i] > shift:
            shift = diag[i]
    total = 0.0
    for i in range(n_k):
        if logw[i] == -np.inf:
            continue
        e = math.exp(diag[i] - shift)
        total += e
        if want_grad and nch > nmean:  # C = 2 P_i: only the covariance channels (dC/dP_i = 2)
            _, _, _, tv = _pair(mode, nmean, x, i, x, i, Px, Px, prec, lnorm, slot, diff, t, True)
            for c in range(nmean, nch):
                gff[i, c] -= 2.0 * e * _channel(mode, t, tv, c)
        for m in range(i + 1, n_k):
            if logw[m] == -np.inf:
                continue
            ok, base, q, tv = _pair(
                mode, nmean, x, i, x, m, Px, Px, prec, lnorm, slot, diff, t, want_grad
            )
            if not ok:
                return False, 0.0, 0.0
            e = logw[i] + logw[m] + base - 0.5 * q - shift
            if e < _NEGLIGIBLE:  # < 1e-18 of total (>= 1): skip the exp
                continue
            e = 2.0 * math.exp(e)  # the pair (i, m) and (m, i)
            total += e
            if want_grad:
                for c in range(nmean):
                    tc = _channel(mode, t, tv, c)
                    gff[i, c] -= e * tc
                    gff[m, c] += e * tc
                for c in range(nmean, nch):
                    tc = _channel(mode, t, tv, c)
                    gff[i, c] -= e * tc
                    gff[m, c] -= e * tc
    return True, shift, total


@njit(inline="always", **_NJIT)
def rows_pass(
    mode, x, Px, logw, tx, S, logv, v, prec_fg, lnorm_fg, slot, quad, acc_t, curv, nch, rows,
    qsum, gr, hq, diff, t,
):  # fmt: skip
    """The swarm–target rows of :func:`terms`; returns ``False`` on a non-PD pair.

    ``rows[i] = ln sum_j v_j phi_ij`` (online log-sum-exp), ``gr[i] = sum_j resp_ij t_ij``
    (``acc_t``), ``qsum[i] = sum_j v_j ln phi_ij`` and ``hq[i] = sum_j v_j t_ij`` (``quad``);
    with ``curv`` (``MODE_PRECISION``) only channel ``nch`` of ``gr``/``hq`` is accumulated:
    the curvature ``tr(C_ij^{-1}) / dd``. ``gr`` and ``hq`` are written only with ``acc_t``.
    """
    n_k = logw.shape[0]
    n_j = logv.shape[0]
    c0, n_acc = (nch, nch + 1) if curv else (0, nch)  # curvature: its channel only
    for i in range(n_k):
        rows[i] = -np.inf
        qsum[i] = 0.0
        if acc_t:
            for c in range(nch + 1):
                gr[i, c] = 0.0
                hq[i, c] = 0.0
        if logw[i] == -np.inf:
            continue
        run_max = -np.inf
        run_sum = 0.0
        for j in range(n_j):
            if logv[j] == -np.inf:
                continue
            ok, base, q, tv = _pair(
                mode, nch, x, i, tx, j, Px, S, prec_fg, lnorm_fg, slot, diff, t, acc_t and not curv
            )
            if not ok:
                return False
            if curv:  # tr(C_ij^{-1}) / dd (MODE_PRECISION)
                a, b = _slots(prec_fg, i, j)
                tr = 0.0
                for r in range(nch):
                    tr += prec_fg[slot, a, b, r, r]
                t[nch] = tr / nch
            lphi = base - 0.5 * q
            # (the curvature's association of the sum is kept bit for bit)
            e = logv[j] + base - 0.5 * q if curv else logv[j] + lphi
            run_max, run_sum, sc, wt = lse_push(run_max, run_sum, e, _NEGLIGIBLE)
            if acc_t:
                for c in range(c0, n_acc):
                    gr[i, c] = gr[i, c] * sc + wt * _channel(mode, t, tv, c)
            if quad:
                qsum[i] += v[j] * lphi
                if acc_t:
                    for c in range(c0, n_acc):
                        hq[i, c] += v[j] * _channel(mode, t, tv, c)
        if run_sum > 0.0:
            rows[i] = run_max + math.log(run_sum)
            if acc_t:
                for c in range(nch + 1):
                    gr[i, c] /= run_sum
    return True


@njit(**_NJIT)
def terms(
    mode, dd, x, Px, logw, w, tx, S, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg, slot, kind,
    scale, attr, log_gg, want_grad, grad, rows, qsum, gff, gr, hq, diff, t, stats,
):  # fmt: skip
    """The divergence ``cost = scale * base + attr * extra`` of one mixture pair (+ gradient).

    Parameters
    ----------
    mode : int
        ``MODE_PRECISION`` or ``MODE_GAUSS2`` (see the module doc).
    dd : int
        ``x.shape[1]`` (``MODE_PRECISION``; any with ``MODE_GAUSS2``). A constant in the call
        (a literal, or the length of a tuple) makes numba compile a build for that dimension
        with unrolled pair loops: the MPC passes its ``dims`` as a tuple.
    x : (K, dd) component means (``MODE_GAUSS2``: ``(K, n)``, the first two entries used);
    Px : (K, n, n) component covariances (``MODE_GAUSS2`` only; any 3-d array otherwise).
    logw, w : (K,) weights and their logarithms (``-inf`` for zero: the slot is absent).
    tx : (J, dd) target means; S : (J, n, n) target covariances (``MODE_GAUSS2``, symmetric).
    logv, v : (J,) target weights and their logarithms.
    prec_ff, lnorm_ff, prec_fg, lnorm_fg : pair data of :func:`pair_precisions`, slot
        ``slot`` (``MODE_PRECISION``; index 0 on a size-1 axis: one shared covariance).
    kind : int
        ``KIND_*``; ``scale``, ``attr``: the weights of base and extra; ``log_gg = ln <g, g>``.
    want_grad : bool
        Overwrite ``grad (K, nch)`` with ``d cost / d theta`` (``nch = dd`` mean channels, or
        ``5 = 2 + 3`` with ``MODE_GAUSS2``: means, then covariance entries 00, 01, 11). Pass
        it as a constant (``True`` / ``False`` in the call, as ``mode``): numba then compiles
        a build per value, the one without the gradient free of its work (channel stores,
        zeroing).

    Scratch and outputs: ``rows (K,)`` = ``r_i = ln sum_j v_j phi_ij``; ``qsum (K,)`` =
    ``sum_j v_j ln phi_ij`` (quadratic kind); ``gff, gr, hq (K, nch + 1)`` the per-component
    channel sums of ``<f,f>``, of ``sum_j resp_ij t_ij`` and of ``sum_j v_j t_ij`` (written
    only if ``want_grad``; nothing is read before it is written); ``diff,
    t (nch + 1,)``; ``stats (2,)`` = ``(shift, total)`` of ``<f, f> = exp(shift) total``.

    Returns
    -------
    float
        The cost; ``np.inf`` if some pair covariance is not positive definite.
    """
    n_k = logw.shape[0]
    nmean = dd if mode == MODE_PRECISION else 2
    nch = nmean if mode == MODE_PRECISION else 5
    quad = kind == KIND_L2_QUADRATIC
    soft = kind == KIND_L2_SOFTMIN
    if want_grad:
        for i in range(n_k):
            for c in range(nch):
                gff[i, c] = 0.0
    ok, shift, sum_ff = _self_pass(
        mode, x, Px, logw, prec_ff, lnorm_ff, slot, want_grad, nmean, nch, gff, rows, diff, t
    )
    if not ok:
        return np.inf
    stats[0] = shift
    stats[1] = sum_ff
    # ---- swarm-target rows: r_i = ln sum_j v_j phi_ij, gr_i = sum_j resp_ij t_ij
    if not rows_pass(
        mode, x, Px, logw, tx, S, logv, v, prec_fg, lnorm_fg, slot, quad, want_grad, False, nch,
        rows, qsum, gr, hq, diff, t,
    ):  # fmt: skip
        return np.inf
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
                for c in range(nch):
                    grad[i, c] = scale * (0.5 * gff[i, c] / sum_ff + c_fg * gr[i, c])
        return cost
    e_shift = math.exp(shift) if shift > -np.inf else 0.0
    s_fg = 0.0
    for i in range(n_k):
        if rows[i] > -np.inf:
            s_fg += w[i] * math.exp(rows[i])
    g_gg = math.exp(log_gg) if log_gg > -np.inf else 0.0
    cost = scale * (e_shift * sum_ff - 2.0 * s_fg + g_gg)
    if quad:
        for i in range(n_k):
            cost -= attr * w[i] * qsum[i]
    elif soft:
        for i in range(n_k):
            if w[i] > 0.0:
                cost -= attr * w[i] * rows[i]
    if want_grad:
        for i in range(n_k):
            c_fg = w[i] * math.exp(rows[i]) if rows[i] > -np.inf else 0.0
            for c in range(nch):
                g = scale * (e_shift * gff[i, c] + 2.0 * c_fg * gr[i, c])
                if quad:
                    g += attr * w[i] * hq[i, c]
                elif soft:
                    g += attr * w[i] * gr[i, c]
                grad[i, c] = g
    return cost


def _lean_build(kernel):
    """``kernel`` compiled a second time, from the same source, without numba's reference
    counting (``_nrt=False``; its own qualified name, so cached apart). For a kernel that
    allocates nothing (every array is the caller's): the increfs and decrefs of the arrays
    that each inlined helper binds in the pair loops are then not emitted, which at a few
    components costs more than the pair terms themselves."""
    if not hasattr(CPUTargetOptions, "_nrt"):  # a numba without the (private) option: as is
        return kernel
    return another_build(kernel.py_func, "_lean", _nrt=False, **_NJIT)


terms_lean = _lean_build(terms)
""":func:`terms` without reference counting (:func:`_lean_build`): the same results;
covariance steering's evaluations at a few components use it."""


@njit(**_NJIT)
def log_self_inner(x, logw, prec, lnorm):
    """``ln <f, f>`` for means ``x (K, dd)`` and pair data of slot 0 (``-inf`` if empty)."""
    dd = x.shape[1]
    diff = np.empty(dd + 1)
    t = np.empty(dd + 1)
    gff = np.zeros((1, dd))
    _, shift, total = _self_pass(
        MODE_PRECISION, x, gff.reshape((1, 1, dd)), logw, prec, lnorm, 0, False, dd, dd, gff,
        np.empty(x.shape[0]), diff, t,
    )  # fmt: skip
    if total > 0.0:
        return shift + math.log(total)
    return -np.inf
