"""The compiled GM-PHD scan (numba, cached on disk): the one fused predict + update + prune +
merge + cap kernel, batched over ``B`` independent filters (Vo & Ma 2006).

- :data:`scan` runs one scan per filter. Its source components carry a *kind*
  (:data:`SURVIVOR`, :data:`NEWBORN`, :data:`PREDICTED`, :data:`PREDICTED_NEWBORN`), so one
  call covers the simulator's filters (posterior + measurement-driven births + static birth,
  predicted in the kernel with ``F, Q``) and :func:`rfs_swarm_env.gm.phd.update_and_reduce`
  (an intensity already predicted in numpy). Detection probability ``p_D(x) = pd_j
  1{|H m_j - s|^2 <= r^2}`` per filter (``r = inf``: the given ``pd_j``), any linear Gaussian
  ``H, R`` (closed-form 2 x 2 innovation inverse for ``m = 2``), and optionally measurement
  gating (pairs with squared Mahalanobis innovation above ``gate`` are treated as zero).

The scan and :data:`~rfs_swarm_env._kernels.phd_merge.prune_merge` (prune, merge and cap of
arbitrary mixtures, :func:`reduce`) merge with :func:`~rfs_swarm_env._kernels.phd_merge.merge`:
greedy, heaviest component first (lowest index on ties), every remaining component within
squared Mahalanobis distance ``U`` (its own covariance) joins the cluster, moment matching,
then the ``jmax`` heaviest clusters (Vo & Ma 2006, Table II). The posterior covariance of a
predicted component is shared by all of its measurement updates (a covariance table indexed
per component), so no ``(B, J (M + 1), d, d)`` array is built, and the gated pairs are kept
run by run of measurements in a table of bounded size (:data:`PAIR_TABLE`), not in ``J x M``
slots.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.linalg import (
    _LOG_2PI,
    _NJIT,
    half_logdet,
    inverse2,
    lse_add,
    spd_inverse,
    sym_add_product,
)
from rfs_swarm_env._kernels.phd_merge import _mahalanobis, _merge, _put
from rfs_swarm_env._kernels.threads import parallel_kernel

SURVIVOR = 0
"""Source kind: posterior of the last scan, predicted with survival ``p_S`` (missed term)."""
NEWBORN = 1
"""Source kind: measurement-driven birth of the last scan, predicted without ``p_S``, no
missed-detection term (a newborn target exists only because it was detected)."""
PREDICTED = 2
"""Source kind: already in the predicted space (static birth, a predicted intensity)."""
PREDICTED_NEWBORN = 3
"""Source kind: already predicted, no missed-detection term."""

OK, BAD_INNOVATION, BAD_COMPONENT = 0, 1, 2  # status codes per filter

PAIR_TABLE = 4096
"""Room of a filter's table of gated (component, measurement) pairs beyond four measurements'
worth (``4 n_live``): the table holds at most ``min(M n_live, 4 n_live + PAIR_TABLE)`` pairs
(16 B each; ``n_live``: the components that can detect), filled and finished one run of
measurements at a time, instead of every measurement's ``n_live`` slots at once."""

# lse_add(acc, t) == acc in floating point when t <= acc and exp(t - acc) < |acc| 2^-56 (a
# quarter of half the spacing of doubles next to acc): such a term is skipped (exact)
_LN2 = math.log(2.0)
_NO_OP = 56.0 * _LN2


# --------------------------------------------------------------------------- scan
@njit(**_NJIT)
def _predict(w, m, P, kind, pd, n_src, F, Q, ps, d):
    """The predicted components of one filter, zero weights dropped: ``pw (n,)``, ``pm (n, d)``,
    ``pP (n, d, d)``, ``born (n,)`` (no missed-detection term), ``ppd (n,)`` and ``n``.
    :data:`SURVIVOR`: ``(p_S w, F m, F P F^T + Q)``; :data:`NEWBORN`: ``(w, F m, F P F^T + Q)``;
    the predicted kinds are copied."""
    pw = np.zeros(n_src)
    pm = np.zeros((n_src, d))
    pP = np.zeros((n_src, d, d))
    born = np.zeros(n_src, dtype=np.bool_)
    ppd = np.zeros(n_src)
    tmp = np.zeros((d, d))
    Ft = np.ascontiguousarray(F.T)
    n = 0
    for i in range(n_src):
        if not w[i] > 0.0:
            continue
        k = kind[i]
        if k >= PREDICTED:
            _put(pw, pm, pP, n, w, m, P, i, d)
        else:
            pw[n] = w[i] * (ps if k == SURVIVOR else 1.0)
            for a in range(d):
                s = 0.0
                for b in range(d):
                    s += F[a, b] * m[i, b]
                pm[n, a] = s
            for a in range(d):
                for b in range(d):
                    s = 0.0
                    for c in range(d):
                        s += F[a, c] * P[i, c, b]
                    tmp[a, b] = s
            sym_add_product(Q, tmp, Ft, pP, n, d, d)  # F P F^T + Q
        born[n] = k == NEWBORN or k == PREDICTED_NEWBORN
        ppd[n] = pd[i]
        n += 1
    return pw, pm, pP, born, ppd, n


@njit(**_NJIT)
def _innovations(pw, pm, pP, ppd, n, H, R, sensor, rng2, d, md):
    """Per predicted component: ``eta = H m``, ``p_D`` (0 beyond the range), ``ln(p_D w)``,
    ``S^{-1}``, ``-ln det(2 pi S) / 2``, the gain ``K = P H^T S^{-1}`` and the covariance table
    ``ctab (2n, d, d)`` = [predicted ``P`` | posterior ``P - K H P`` (symmetrised)].
    Returns those and ``ok`` (False: an ``S`` is not positive definite)."""
    eta = np.zeros((n, md))
    pdj = np.zeros(n)
    lpw = np.zeros(n)
    Sinv = np.zeros((n, md, md))
    lnorm = np.zeros(n)
    K = np.zeros((n, d, md))
    ctab = np.zeros((2 * n, d, d))
    PHt = np.zeros((d, md))
    S = np.zeros((1, md, md))
    L = np.zeros((md, md))
    Li = np.zeros((md, md))
    for j in range(n):
        dist = 0.0
        for r in range(md):
            s = 0.0
            for c in range(d):
                s += H[r, c] * pm[j, c]
            eta[j, r] = s
            dr = s - sensor[r]
            dist += dr * dr
        pdj[j] = ppd[j] if dist <= rng2 else 0.0
        v = pdj[j] * pw[j]
        lpw[j] = math.log(v) if v > 0.0 else -np.inf
        for r in range(d):
            for c in range(md):
                s = 0.0
                for q in range(d):
                    s += pP[j, r, q] * H[c, q]
                PHt[r, c] = s
        sym_add_product(R, H, PHt, S, 0, md, d)  # H P H^T + R
        if md == 2:
            ok, det, i00, i01, i11 = inverse2(S[0, 0, 0], S[0, 1, 0], S[0, 1, 1], False)
            if not ok:
                return eta, pdj, lpw, Sinv, lnorm, K, ctab, False
            Sinv[j, 0, 0], Sinv[j, 0, 1], Sinv[j, 1, 0], Sinv[j, 1, 1] = i00, i01, i01, i11
            logdet = math.log(det)
        else:
            if not spd_inverse(S[0], Sinv[j], L, Li):
                return eta, pdj, lpw, Sinv, lnorm, K, ctab, False
            logdet = 2.0 * half_logdet(L)
        lnorm[j] = -0.5 * logdet - 0.5 * md * _LOG_2PI
        for a in range(d):
            for c in range(md):
                s = 0.0
                for q in range(md):
                    s += PHt[a, q] * Sinv[j, q, c]
                K[j, a, c] = s
        for a in range(d):
            for b in range(d):
                ctab[j, a, b] = pP[j, a, b]
        for a in range(d):
            for b in range(a + 1):
                v = pP[j, a, b]
                v2 = pP[j, b, a]
                for r in range(md):
                    v -= K[j, a, r] * PHt[b, r]
                    v2 -= K[j, b, r] * PHt[a, r]
                ctab[n + j, a, b] = 0.5 * (v + v2)
                ctab[n + j, b, a] = 0.5 * (v + v2)
    return eta, pdj, lpw, Sinv, lnorm, K, ctab, True


@njit(inline="always", **_NJIT)
def _cut(acc):
    """Terms ``t < _cut(acc)`` leave ``lse_add(acc, t) == acc`` (``-inf``: none do)."""
    if acc == -np.inf or acc == 0.0:
        return -np.inf
    e = math.frexp(acc)[1]  # |acc| >= 2^(e - 1): ln|acc| >= (e - 1) ln 2, no log needed
    return acc + min(0.0, (e - 1) * _LN2 - _NO_OP)


@njit(inline="always", **_NJIT)
def _lse_step(acc, cut, t):
    """One term of a log denominator: ``lse_add(acc, t)`` unless ``t < cut`` (no change, see
    :func:`_cut`); returns the new ``acc, cut``."""
    if t >= cut:
        acc = lse_add(acc, t)
        cut = _cut(acc)
    return acc, cut


@njit(inline="always", **_NJIT)
def _slot(zs, n_on, i, zoff, cnt):
    """Measurement ``zs[i]`` with the offset and count of its terms (``-1, 0, 0`` past the
    end)."""
    if i >= n_on:
        return -1, 0, 0
    z = zs[i]
    return z, zoff[z], cnt[z]


@njit(**_NJIT)
def _denominators(pt, zoff, cnt, zs, n_on, lk, lden):
    """``lden[z] = lse(lk, pt[zoff[z]], ..., pt[zoff[z] + cnt[z] - 1])``, the terms added in
    order (:func:`_lse_step`), for the measurements ``zs[:n_on]``: four measurements at a time,
    whose independent running sums interleave."""
    c = _cut(lk)
    for g in range(0, n_on, 4):
        z0, o0, l0 = _slot(zs, n_on, g, zoff, cnt)
        z1, o1, l1 = _slot(zs, n_on, g + 1, zoff, cnt)
        z2, o2, l2 = _slot(zs, n_on, g + 2, zoff, cnt)
        z3, o3, l3 = _slot(zs, n_on, g + 3, zoff, cnt)
        a0 = a1 = a2 = a3 = lk
        c0 = c1 = c2 = c3 = c
        for i in range(max(max(l0, l1), max(l2, l3))):
            if i < l0:
                a0, c0 = _lse_step(a0, c0, pt[o0 + i])
            if i < l1:
                a1, c1 = _lse_step(a1, c1, pt[o1 + i])
            if i < l2:
                a2, c2 = _lse_step(a2, c2, pt[o2 + i])
            if i < l3:
                a3, c3 = _lse_step(a3, c3, pt[o3 + i])
        lden[z0] = a0
        if z1 >= 0:
            lden[z1] = a1
        if z2 >= 0:
            lden[z2] = a2
        if z3 >= 0:
            lden[z3] = a3


@njit(inline="always", **_NJIT)
def _pair_terms2(z0, z1, pe, pq, pl, qz, tz, n):
    """``m = 2``: the squared Mahalanobis innovations ``qz[i] = nu^T S_i^{-1} nu`` of
    measurement ``(z0, z1)`` and the log numerators ``tz[i] = ln(p_D w_i) - qz[i] / 2 +
    ln N-normaliser_i`` of ``n`` components (``pe``: ``eta``, ``pq``: ``S^{-1}`` entries
    00, 01, 11, ``pl``: ``ln(p_D w)``, normaliser)."""
    for i in range(n):
        n0 = z0 - pe[0, i]
        n1 = z1 - pe[1, i]
        q = pq[0, i] * n0 * n0 + 2.0 * pq[1, i] * n0 * n1 + pq[2, i] * n1 * n1
        qz[i] = q
        tz[i] = pl[0, i] - 0.5 * q + pl[1, i]


@njit(inline="always", **_NJIT)
def _innovation_quad(Z, z, eta, j, Sinv, nu, md):
    """``nu = z - H m_j`` into ``nu`` and ``nu^T S_j^{-1} nu`` (:func:`_mahalanobis`)."""
    for r in range(md):
        nu[r] = Z[z, r] - eta[j, r]
    return _mahalanobis(Sinv[j], nu, md)


@parallel_kernel(**_NJIT)
def scan(src, n_src, model, sensing, meas, params, jmax, out):
    """One fused GM-PHD scan (predict, update, prune, merge, cap) for ``B`` filters.

    Parameters (tuples)
    -------------------
    src : ``(w (B, S), m (B, S, d), P (B, S, d, d), kind (B, S) int, pd (B, S))``
        Source components (the first ``n_src[b]`` used; zero weights skipped) with their kind
        (module constants) and peak detection probability.
    model : ``(F (d, d), Q (d, d), H (m, d), R (m, m))``
    sensing : ``(sensors (B, m), rng2 (B,))``
        ``p_D = pd`` where ``|H m_j - sensors[b]|^2 <= rng2[b]`` (``inf``: everywhere), else 0.
    meas : ``(Z (B, M, m), zmask (B, M) bool, kappa (B,))``
    params : ``(p_S, T, U, gate)``
        Survival, prune and merge thresholds; pairs with ``nu^T S^{-1} nu > gate`` are zero.
    out : ``(out_w (B, jmax), out_m (B, jmax, d), out_P (B, jmax, d, d), out_u (B, M),
    status (B,))``
        The reduced posterior (sorted, padded), ``u(z) = kappa / L(z)`` (1 if nothing explains
        ``z``, 0 for masked slots) and :data:`OK` / :data:`BAD_INNOVATION` /
        :data:`BAD_COMPONENT`.

    The updated weight is ``exp(ln(p_D w_j) - q / 2 - ln det(2 pi S_j) / 2 - ln L(z))`` with
    ``ln L(z) = ln(kappa + sum_j ...)`` accumulated term by term (:func:`lse_add`). Survivors
    of pruning come in the order of the reference ``update``: missed detections, then
    measurement-major updates.
    """
    d, md = src[1].shape[2], model[2].shape[0]
    cv = d == 4 and md == 2  # planar constant velocity: d, m passed as constants (below)
    for b in prange(src[0].shape[0]):
        if cv:
            out[4][b] = _scan_filter(b, src, n_src[b], model, sensing, meas, params, jmax, out,
                                     4, 2)  # fmt: skip
        else:
            out[4][b] = _scan_filter(b, src, n_src[b], model, sensing, meas, params, jmax, out,
                                     d, md)  # fmt: skip


@njit(**_NJIT)
def _grow(ew, em, ec, ne, size):
    """The survivors' arrays ``ew, em, ec`` with room for ``size`` entries, the first ``ne``
    copied."""
    w = np.empty(size)
    m = np.empty((size, em.shape[1]))
    c = np.empty(size, dtype=np.int64)
    w[:ne] = ew[:ne]
    m[:ne] = em[:ne]
    c[:ne] = ec[:ne]
    return w, m, c


@njit(**_NJIT)
def _scan_filter(b, src, n_src, model, sensing, meas, params, jmax, out, d, md):
    """Filter ``b`` of :data:`scan` for state dimension ``d`` and measurement dimension ``md``;
    returns its status. :data:`scan` passes the planar constant-velocity dimensions (``d = 4``,
    ``m = 2``) as constants: numba compiles that build of this function and its helpers with
    unrolled loops (called from the ``prange`` body directly: a layer between would take
    numba's reference counts of the ~20 arrays of the tuples once more per filter)."""
    F, Q, H, R = model
    Z, zmask, kappa = meas[0][b], meas[1][b], meas[2][b]
    ps, T, U, gate = params
    out_w, out_m, out_P, out_u = out[0][b], out[1][b], out[2][b], out[3][b]
    pw, pm, pP, born, ppd, n = _predict(
        src[0][b], src[1][b], src[2][b], src[3][b], src[4][b], n_src, F, Q, ps, d
    )
    eta, pdj, lpw, Sinv, lnorm, K, ctab, ok = _innovations(
        pw, pm, pP, ppd, n, H, R, sensing[0][b], sensing[1][b], d, md
    )
    n_z = Z.shape[0]
    if not ok:
        out_w[:] = 0.0
        out_u[:] = 0.0
        return BAD_INNOVATION
    nu = np.zeros(md)
    # ---- per-pair log numerators t = ln(p_D w) - q / 2 + ln N-normaliser of the pairs within
    # the gate, per measurement in component order (flat: measurement z at zoff[z], cnt[z])
    live = np.empty(n, dtype=np.int64)  # components that can detect (p_D w > 0)
    n_live = 0
    for j in range(n):
        live[n_live] = j
        n_live += not lpw[j] == -np.inf
    # the live components' eta, S^-1 (00, 01, 11) and ln(p_D w), ln-normaliser, contiguous
    pe = np.empty((2, n_live))
    pq = np.empty((3, n_live))
    pl = np.empty((2, n_live))
    if md == 2:
        for i in range(n_live):
            j = live[i]
            pe[0, i], pe[1, i] = eta[j, 0], eta[j, 1]
            pq[0, i], pq[1, i], pq[2, i] = Sinv[j, 0, 0], Sinv[j, 0, 1], Sinv[j, 1, 1]
            pl[0, i], pl[1, i] = lpw[j], lnorm[j]
    qz = np.empty(n_live)
    tz = np.empty(n_live)
    zoff = np.zeros(n_z, dtype=np.int64)
    cnt = np.zeros(n_z, dtype=np.int64)
    zs = np.empty(n_z, dtype=np.int64)  # the measurements (mask on)
    n_on = 0
    for z in range(n_z):
        if zmask[z]:
            zs[n_on] = z
            n_on += 1
        else:
            out_u[z] = 0.0
    # the pair table holds the gated pairs of a run of measurements, filled four measurements
    # at a time (the groups of _denominators); a run ends where the next four might not fit,
    # and is then finished (denominators, u, survivors) before the next one is filled
    size = min(n_on * n_live, 4 * n_live + PAIR_TABLE)
    pj = np.empty(size + 1, dtype=np.int64)
    pt = np.empty(size + 1)
    lk = math.log(kappa) if kappa > 0.0 else -np.inf
    lden = np.full(n_z, -np.inf)
    log_T = math.log(T) - 1e-6 if T > 0.0 else -np.inf  # exp(e) <= T below it
    # survivors of pruning (w > T), covariance by table index: missed detections, then the
    # measurement updates; grown run by run (the first ne are written and read)
    ew, em, ec = pw[:0], pm[:0], live[:0]  # none yet (views: no allocation)
    ne = -1  # missed detections not yet written
    first = 0
    while True:
        n_pairs = 0
        last = first
        while last < n_on and (
            (last - first) % 4 != 0 or n_pairs + min(4, n_on - last) * n_live <= size
        ):
            z = zs[last]
            last += 1
            zoff[z] = n_pairs
            if md == 2:  # the quadratic forms of all components first (no branches)
                _pair_terms2(Z[z, 0], Z[z, 1], pe, pq, pl, qz, tz, n_live)
            else:
                for i in range(n_live):
                    j = live[i]
                    qz[i] = _innovation_quad(Z, z, eta, j, Sinv, nu, md)
                    tz[i] = lpw[j] - 0.5 * qz[i] + lnorm[j]
            for i in range(n_live):
                pj[n_pairs] = live[i]
                pt[n_pairs] = tz[i]
                n_pairs += not qz[i] > gate
            cnt[z] = n_pairs - zoff[z]
        # log denominators ln L(z) = lse(ln kappa, t_1, t_2, ...), the terms in order
        _denominators(pt, zoff, cnt, zs[first:last], last - first, lk, lden)
        for i in range(first, last):
            z = zs[i]
            out_u[z] = math.exp(lk - lden[z]) if lden[z] > -np.inf else 1.0
        held = (n if ne < 0 else ne) + n_pairs  # survivors at most, with this run's
        if held > ew.shape[0]:  # doubled, but never beyond n + n_on n_live (every pair)
            room = min(max(2 * ew.shape[0], held), n + n_on * n_live)
            ew, em, ec = _grow(ew, em, ec, max(ne, 0), room)
        if ne < 0:
            ne = 0
            for j in range(n):
                if born[j]:
                    continue
                v = (1.0 - pdj[j]) * pw[j]
                if v > T:
                    ew[ne] = v
                    for a in range(d):
                        em[ne, a] = pm[j, a]
                    ec[ne] = j
                    ne += 1
        for i in range(first, last):
            z = zs[i]
            if lden[z] == -np.inf:
                continue
            for p in range(zoff[z], zoff[z] + cnt[z]):
                j = pj[p]
                e = pt[p] - lden[z]
                if e <= log_T or pt[p] == -np.inf:
                    continue
                v = math.exp(e)
                if v > T:
                    ew[ne] = v
                    for r in range(md):
                        nu[r] = Z[z, r] - eta[j, r]
                    for a in range(d):
                        s = pm[j, a]
                        for r in range(md):
                            s += K[j, a, r] * nu[r]
                        em[ne, a] = s
                    ec[ne] = n + j
                    ne += 1
        if last == n_on:
            break
        first = last
    if not _merge(ew, em, ec, ctab, ne, U, jmax, out_w, out_m, out_P, d):
        out_w[:] = 0.0
        return BAD_COMPONENT
    return OK
