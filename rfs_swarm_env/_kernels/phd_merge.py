"""The compiled GM-PHD merge (numba, cached on disk): greedy Vo & Ma (2006, Table II) merge
and cap of a pruned mixture, shared by the scan (:data:`rfs_swarm_env._kernels.phd.scan`) and
:data:`prune_merge` (prune + merge + cap of arbitrary mixtures, :func:`~rfs_swarm_env.gm.phd.
reduce`).

:func:`merge`: the heaviest unassigned component leads (lowest index on ties), every unassigned
component within squared Mahalanobis distance ``U`` (its own covariance) joins the cluster,
the cluster is its moment match, and the ``jmax`` heaviest clusters are kept. A grid of cell
lists (:func:`_point_grid`) narrows the candidates of a leader to the 3 x 3 cells around it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.linalg import _NJIT, spd_inverse, spd_inverses4
from rfs_swarm_env._kernels.threads import parallel_kernel

_SIGN = np.int64(-(2**63))
_RADIX_MIN = 64  # fewer keys: the insertion sort alone (cheaper than the radix passes' histograms)


@njit(**_NJIT)
def _stable_order(keys, n):
    """The stable ascending order of the int64 ``keys[:n]`` (equal keys by index): LSD radix
    sort on the top 32 bits (8-bit digits; a digit that all keys share is skipped; only for
    ``n >`` :data:`_RADIX_MIN`), then an insertion sort on the full keys (only runs of equal
    top halves move)."""
    a = np.arange(n)
    if n > _RADIX_MIN:
        a = _radix_top(keys, n, a)
    for i in range(1, n):
        e = a[i]
        k = keys[e]
        j = i
        while j > 0 and keys[a[j - 1]] > k:
            a[j] = a[j - 1]
            j -= 1
        a[j] = e
    return a


@njit(**_NJIT)
def _radix_top(keys, n, a):
    """``a`` (a permutation of ``range(n)``) stably sorted by the top 32 bits of ``keys``
    (unsigned order, LSD radix with 8-bit digits, a digit that all keys share skipped); a new
    array or ``a`` itself."""
    hist = np.zeros((4, 256), dtype=np.int64)
    for i in range(n):
        s = (keys[i] ^ _SIGN) >> 32  # unsigned order of the keys, top half
        hist[0, s & 255] += 1
        hist[1, (s >> 8) & 255] += 1
        hist[2, (s >> 16) & 255] += 1
        hist[3, (s >> 24) & 255] += 1
    b = np.empty(n, dtype=np.int64)
    off = np.empty(256, dtype=np.int64)
    for p in range(4):
        shared = False
        run = 0
        for v in range(256):
            if hist[p, v] == n:  # one digit for all keys (n = 0 included): nothing to do
                shared = True
                break
            off[v] = run
            run += hist[p, v]
        if shared:
            continue
        shift = 32 + 8 * p
        for i in range(n):
            e = a[i]
            v = ((keys[e] ^ _SIGN) >> shift) & 255
            b[off[v]] = e
            off[v] += 1
        a, b = b, a
    return a


@njit(**_NJIT)
def _heaviest_first(ew, ne):
    """``np.argsort(-ew[:ne], kind="mergesort")``: decreasing weight, lowest index on ties
    (the order of the bits of positive doubles, :func:`_stable_order`)."""
    w = np.empty(ne)
    for e in range(ne):
        w[e] = ew[e]
        if not w[e] > 0.0:  # zero, negative or NaN: no bit order
            return np.argsort(-ew[:ne], kind="mergesort")
    keys = w.view(np.int64)
    for e in range(ne):
        keys[e] = -keys[e]
    return _stable_order(keys, ne)


@njit(**_NJIT)
def _point_grid(pos, ne, ec, r2):
    """Cell lists for the greedy merge: square cells of side ``h``, each entry listed once, in
    the cell of its position (:func:`_cell`), or in one shared list when its disc radius
    ``sqrt(r2[ec[e]])`` (slightly widened against rounding) exceeds ``h``. ``h`` is the largest
    radius up to 1.5 mean radii (at least extent / sqrt(4 ne), at most ~4 ne cells), so the
    disc of a listed entry never reaches past the 3 x 3 cells around its own.

    Returns ``x0, y0, 1 / h, nx, ny, start (nx ny + 1), items, big, n_big, home``: the entries
    of cell ``ix ny + iy`` are ``items[start[c]:start[c + 1]]`` (increasing index), the shared
    list is ``big[:n_big]``, ``home[e]`` is the cell of entry ``e`` (-1: shared list).
    """
    C = r2.shape[0]
    rho_c = np.empty(C)
    for c in range(C):
        rho_c[c] = math.sqrt(max(r2[c], 0.0)) * (1.0 + 1e-9) + 1e-12
    rho = np.empty(ne)
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    total = 0.0
    for e in range(ne):
        rho[e] = rho_c[ec[e]]
        total += rho[e]
        x0 = min(x0, pos[e, 0])
        x1 = max(x1, pos[e, 0])
        y0 = min(y0, pos[e, 1])
        y1 = max(y1, pos[e, 1])
    if ne == 0:
        x0, y0, x1, y1 = 0.0, 0.0, 0.0, 0.0
    cap = 1.5 * total / max(ne, 1)
    h = 0.0
    for e in range(ne):
        if rho[e] <= cap:
            h = max(h, rho[e])
    h = max(h, max(x1 - x0, y1 - y0) / math.sqrt(4.0 * ne + 1.0), 1e-9)
    ih = 1.0 / h
    nx = int((x1 - x0) * ih) + 1
    ny = int((y1 - y0) * ih) + 1
    home = np.empty(ne, dtype=np.int64)
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    big = np.empty(ne, dtype=np.int64)
    n_big = 0
    for e in range(ne):
        if rho[e] <= h:
            c = _cell(pos[e, 0], x0, ih, nx) * ny + _cell(pos[e, 1], y0, ih, ny)
            counts[c + 1] += 1
        else:
            c = -1
            big[n_big] = e
            n_big += 1
        home[e] = c
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    items = np.empty(start[-1], dtype=np.int64)
    for e in range(ne):
        c = home[e]
        if c >= 0:
            items[fill[c]] = e
            fill[c] += 1
    return x0, y0, ih, nx, ny, start, items, big, n_big, home


@njit(**_NJIT)
def _block_weights(ew, ne, home, alive, nx, ny, blk):
    """Into ``blk (nx ny,)``: the weight of the unassigned (``alive``) entries listed in the
    3 x 3 cells around each cell; returns that of the shared list: a cluster whose leader lies
    in a cell weighs at most the sum of the two (its members are listed around the leader's
    cell or in the shared list). Made at the first look at the bound, then kept up to date."""
    blk[:] = 0.0
    w_big = 0.0
    for e in range(ne):
        if not alive[e]:
            continue
        if home[e] < 0:
            w_big += ew[e]
        else:
            _add_block(blk, home[e], ew[e], nx, ny)
    return w_big


@njit(inline="always", **_NJIT)
def _add_block(blk, c, w, nx, ny):
    """Add ``w`` to ``blk`` of the 3 x 3 cells around cell ``c``."""
    ix, iy = c // ny, c % ny
    for jx in range(max(ix - 1, 0), min(ix + 2, nx)):
        for jy in range(max(iy - 1, 0), min(iy + 2, ny)):
            blk[jx * ny + jy] += w


@njit(inline="always", **_NJIT)
def _cell(x, x0, ih, n):
    """The grid index ``floor((x - x0) / h)`` clamped to ``[0, n)``, a nondecreasing function of
    ``x`` (so a disc's index range covers the index of every point inside it)."""
    return min(max(math.floor((x - x0) * ih), 0), n - 1)


@njit(inline="always", **_NJIT)
def _gate(items, lo, hi, alive, pos, ec, r2, best, cand, n_cand):
    """Drop the assigned entries of the list ``items[lo:hi]`` (order kept) and append to
    ``cand`` (from ``n_cand``) those within the position gate of ``best``: ``e = best`` or
    ``|pos_e - pos_best|^2 <= r2[ec[e]]``. Branch-free; returns the new end of the list and
    the new candidate count."""
    bx = pos[best, 0]
    by = pos[best, 1]
    out = lo
    for i in range(lo, hi):
        e = items[i]
        live = alive[e]
        items[out] = e
        out += live
        d0 = pos[e, 0] - bx
        d1 = pos[e, 1] - by
        near = (e == best) | (not d0 * d0 + d1 * d1 > r2[ec[e]])
        cand[n_cand] = e
        n_cand += live & near
    return out, n_cand


@njit(inline="always", **_NJIT)
def _gather(grid, n_big, g_end, alive, pos, ec, r2, best, cand):
    """The candidates of leader ``best`` into ``cand``: the entries of the 3 x 3 cells around
    its cell and of the shared list within its position gate (:func:`_gate`, which drops the
    assigned entries from the lists); returns their count and the new shared-list length."""
    x0, y0, ih, nx, ny, start, items, big = grid
    ix = _cell(pos[best, 0], x0, ih, nx)
    iy = _cell(pos[best, 1], y0, ih, ny)
    n_cand = 0
    for jx in range(max(ix - 1, 0), min(ix + 2, nx)):
        for jy in range(max(iy - 1, 0), min(iy + 2, ny)):
            c = jx * ny + jy
            g_end[c], n_cand = _gate(items, start[c], g_end[c], alive, pos, ec, r2, best, cand,
                                     n_cand)  # fmt: skip
    n_big, n_cand = _gate(big, 0, n_big, alive, pos, ec, r2, best, cand, n_cand)
    return n_cand, n_big


@njit(inline="always", **_NJIT)
def _order_members(members, n_mem, em):
    """Sort ``members[:n_mem]`` by increasing first coordinate ``em[:, 0]`` (insertion sort,
    equal coordinates kept in their order); returns whether two are equal (then
    :func:`_order_ties` puts them in the order of ``np.argsort(em[:ne, 0])``). Inlined,
    like the other helpers of the cluster loop (:func:`_gather`, :func:`_gate`,
    :func:`_moments`): as calls, numba takes and drops the reference counts of their arrays
    at every cluster, which dominates the merge of small mixtures (bench_phd, B = 1000)."""
    tie = False
    for t in range(1, n_mem):
        e = members[t]
        x = em[e, 0]
        k = t
        while k > 0 and em[members[k - 1], 0] > x:
            members[k] = members[k - 1]
            k -= 1
        members[k] = e
        tie |= k > 0 and em[members[k - 1], 0] == x
    return tie


@njit(**_NJIT)
def _ranks(em, ne, exact):
    """``exact[np.argsort(em[:ne, 0])[t]] = t``: the rank of each entry in that order."""
    order = np.argsort(em[:ne, 0])
    for t in range(ne):
        exact[order[t]] = t


@njit(**_NJIT)
def _order_ties(members, n_mem, exact):
    """Sort ``members[:n_mem]`` by increasing ``exact`` (:func:`_ranks`; insertion sort)."""
    for t in range(1, n_mem):
        e = members[t]
        k = t
        while k > 0 and exact[members[k - 1]] > exact[e]:
            members[k] = members[k - 1]
            k -= 1
        members[k] = e


@njit(inline="always", **_NJIT)
def _mahalanobis(G, diff, d):
    """``diff^T G diff`` for a symmetric ``G (d, d)``: the diagonal terms, then twice the
    strict upper triangle (row-major)."""
    q = 0.0
    for a in range(d):
        q += G[a, a] * diff[a] * diff[a]
    off = 0.0
    for a in range(d):
        for c in range(a + 1, d):
            off += G[a, c] * diff[a] * diff[c]
    return q + 2.0 * off


# the position gate by lambda_max(P_pp) is used where the quadratic form d^T P^{-1} d rounds
# far below this relative margin: tr(P) tr(P^{-1}) >= cond(P) is at most _COND_MAX
_GATE_MARGIN = 1e-5
_COND_MAX = 1e8


@njit(**_NJIT)
def _position_gates(P, inv, bad, used, U, d):
    """``r2 (C,)``: ``U g_c`` for the covariances ``P (C, d, d)`` (inverses ``inv``), where ``g_c``
    bounds ``|d_p|^2 <= U g_c`` for every difference ``d`` whose computed ``d^T P_c^{-1} d`` is
    ``<= U`` (``d_p``: its first two coordinates): ``lambda_max(P_pp)`` widened by
    :data:`_GATE_MARGIN`, or ``tr P_pp`` (the looser bound) when ``P_c`` is not positive
    definite (``bad``), is not used (``used``) or is ill-conditioned (``tr P tr P^{-1} >``
    :data:`_COND_MAX`). One call for the table: a call per entry would cost numba's
    reference counts of the arrays."""
    C = P.shape[0]
    r2 = np.empty(C)
    for c in range(C):
        a0 = P[c, 0, 0]
        a1 = P[c, 1, 1] if d > 1 else 0.0
        g = a0 + a1  # the trace
        if not (bad[c] or not used[c]):
            t, ti = 0.0, 0.0
            for a in range(d):
                t += P[c, a, a]
                ti += inv[c, a, a]
            if t * ti <= _COND_MAX:
                if d == 1:
                    g = a0 * (1.0 + _GATE_MARGIN)
                else:
                    h = 0.5 * (a0 - a1)
                    b = 0.5 * (P[c, 0, 1] + P[c, 1, 0])
                    g = (0.5 * (a0 + a1) + math.sqrt(h * h + b * b)) * (1.0 + _GATE_MARGIN)
        r2[c] = U * g
    return r2


@njit(**_NJIT)
def merge(ew, em, ec, ctab, ne, U, jmax, out_w, out_m, out_P):
    """:func:`_merge` of ``d = em.shape[1]``-dimensional components (``d = 4`` passed as a
    constant: numba compiles that build with unrolled loops)."""
    if em.shape[1] == 4:
        return _merge(ew, em, ec, ctab, ne, U, jmax, out_w, out_m, out_P, 4)
    return _merge(ew, em, ec, ctab, ne, U, jmax, out_w, out_m, out_P, em.shape[1])


@njit(**_NJIT)
def _merge(ew, em, ec, ctab, ne, U, jmax, out_w, out_m, out_P, d):
    """Greedy Vo & Ma merge of ``ne`` pruned components, then the ``jmax`` heaviest clusters.

    Components ``ew (ne,)``, ``em (ne, d)`` refer to their covariance by ``ec (ne,)`` into the
    table ``ctab (C, d, d)``. The heaviest unassigned component (lowest index on ties) leads;
    every unassigned ``e`` with ``(m_e - m_lead)^T P_e^{-1} (m_e - m_lead) <= U`` joins, the
    cluster becomes its moment match ``(sum w, sum w m / sum w, sum w (P + (m~ - m)(m~ - m)^T)
    / sum w)``, its members summed in the order of ``np.argsort(em[:ne, 0])``
    (:func:`_order_members`).

    A candidate lies within ``sqrt(U lambda_max(P_pp))`` of the leader in the first two
    coordinates (``d^T P^{-1} d >= d_p^T P_pp^{-1} d_p >= |d_p|^2 / lambda_max(P_pp)``, a Schur
    complement; :func:`_position_gates`), so each entry is listed in the grid cell of its
    position, or in a shared list if its disc is wider than a cell (:func:`_point_grid`), and
    a leader gates the 3 x 3 cells around its own and the shared list (:func:`_gather`). The
    inverse covariances of the entries are computed before the loop (an error only once one
    that is not positive definite is needed). Exact early stop: once ``jmax`` clusters exist
    and the weight not yet merged, or the largest weight still listed around one cell plus the
    shared list's (the most a later cluster can gather, :func:`_block_weights`, looked at
    every ``cells / 32`` clusters), is below the ``jmax``-th heaviest cluster, no later
    cluster can enter the output.

    Writes ``out_* (jmax, ...)`` sorted by decreasing weight (stable), zero padded (zero mean,
    identity covariance). Returns False if a needed covariance is not positive definite.
    """
    inv, bad, used = _inverses(ctab, ec, ne, d)
    r2 = _position_gates(ctab, inv, bad, used, U, d)  # the squared position gates
    pos = em  # the first two coordinates (a zero second one for d = 1)
    if d == 1:
        pos = np.zeros((ne, 2))
        for e in range(ne):
            pos[e, 0] = em[e, 0]
    alive = np.ones(ne, dtype=np.bool_)
    by_weight = _heaviest_first(ew, ne)
    exact = np.empty(ne, dtype=np.int64)  # ranks of np.argsort(em[:ne, 0]), made on a tie
    ranked = False
    x0, y0, ih, nx, ny, start, items, big, n_big, home = _point_grid(pos, ne, ec, r2)
    g_end = start[1:].copy()  # end of the unassigned prefix of each cell list
    blk = np.empty(nx * ny)  # the cell bound (docstring), made at its first look and kept up
    w_big, have_blk = 0.0, False  # to date from then on (not reassigned in the loop: an array
    # variable that the loop may reassign is reference counted at every cluster)
    every = max(1, nx * ny // 32)  # clusters between two looks at the bound (O(32) each)
    cand = np.empty(ne + 1, dtype=np.int64)
    cw = np.empty(ne)
    cm = np.empty((ne, d))
    cP = np.empty((ne, d, d))
    members = np.empty(ne, dtype=np.int64)
    diff = np.zeros(d)
    rem = 0.0
    for e in range(ne):
        rem += ew[e]
    slack = 1e-9 * rem  # covers the rounding of the running differences
    top = np.full(jmax, -np.inf)  # the jmax heaviest cluster weights, ascending
    n_c = 0
    grid = (x0, y0, ih, nx, ny, start, items, big)
    for r in range(ne):
        best = by_weight[r]
        if not alive[best]:
            continue
        n_cand, n_big = _gather(grid, n_big, g_end, alive, pos, ec, r2, best, cand)
        n_mem = 0
        for t in range(n_cand):
            e = cand[t]
            c = ec[e]
            if bad[c]:
                return False
            for a in range(d):
                diff[a] = em[e, a] - em[best, a]
            joined = _mahalanobis(inv[c], diff, d) <= U
            members[n_mem] = e
            n_mem += joined
            alive[e] = not joined
        if _order_members(members, n_mem, em):  # equal first coordinates: numba's order
            if not ranked:
                _ranks(em, ne, exact)
                ranked = True
            _order_ties(members, n_mem, exact)
        tw = _moments(members, n_mem, ew, em, ec, ctab, cm, cP, n_c, d)
        if have_blk:
            for t in range(n_mem):
                e = members[t]
                if home[e] < 0:
                    w_big -= ew[e]
                else:
                    _add_block(blk, home[e], -ew[e], nx, ny)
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
        if n_c >= jmax and n_c % every == 0:
            if not have_blk:
                w_big = _block_weights(ew, ne, home, alive, nx, ny, blk)
                have_blk = True
            if np.max(blk) + w_big + slack < top[0]:
                break
    _write_heaviest(cw, cm, cP, n_c, jmax, out_w, out_m, out_P, d)
    return True


@njit(**_NJIT)
def _inverses(ctab, ec, ne, d):
    """``inv (C, d, d)``, ``bad (C,)`` (not positive definite) and ``used (C,)`` for the
    covariances that entries refer to (the others are not inverted)."""
    C = ctab.shape[0]
    inv = np.empty((C, d, d))
    bad = np.zeros(C, dtype=np.bool_)
    used = np.zeros(C, dtype=np.bool_)
    for e in range(ne):
        used[ec[e]] = True
    idx = np.empty(C, dtype=np.int64)
    n_used = 0
    for c in range(C):
        idx[n_used] = c
        n_used += used[c]
    if d == 4:
        spd_inverses4(ctab, idx, n_used, inv, bad)
    else:
        L = np.zeros((d, d))
        Li = np.zeros((d, d))
        for i in range(n_used):
            bad[idx[i]] = not spd_inverse(ctab[idx[i]], inv[idx[i]], L, Li)
    return inv, bad, used


@njit(inline="always", **_NJIT)
def _moments(members, n_mem, ew, em, ec, ctab, mu, P, k, d):
    """The moment match of ``members[:n_mem]`` (summed in that order): mean into ``mu (d,)``,
    covariance into ``P (d, d)``; returns the total weight."""
    tw = 0.0
    for a in range(d):
        mu[k, a] = 0.0
    for t in range(n_mem):
        e = members[t]
        tw += ew[e]
        for a in range(d):
            mu[k, a] += ew[e] * em[e, a]
    for a in range(d):
        mu[k, a] /= tw
    for a in range(d):
        for b in range(a + 1):
            P[k, a, b] = 0.0
    for t in range(n_mem):
        e = members[t]
        c = ec[e]
        for a in range(d):
            da = mu[k, a] - em[e, a]
            for b in range(a + 1):
                P[k, a, b] += ew[e] * (ctab[c, a, b] + da * (mu[k, b] - em[e, b]))
    for a in range(d):
        for b in range(a + 1):
            v = P[k, a, b] / tw
            P[k, a, b] = v
            P[k, b, a] = v
    return tw


@njit(**_NJIT)
def _put(out_w, out_m, out_P, r, w, m, P, i, d):
    """Component ``r`` of ``out_* (n, ...)`` = component ``i`` of ``w (n,), m (n, d),
    P (n, d, d)``, copied (indexed, not through views of rows)."""
    out_w[r] = w[i]
    for a in range(d):
        out_m[r, a] = m[i, a]
        for b in range(d):
            out_P[r, a, b] = P[i, a, b]


@njit(**_NJIT)
def _write_heaviest(cw, cm, cP, n_c, jmax, out_w, out_m, out_P, d):
    """The ``jmax`` heaviest of the ``n_c`` clusters into ``out_*`` (decreasing weight, lowest
    index on ties), zero weight, zero mean and identity covariance after them."""
    order = _heaviest_first(cw, n_c)
    keep = min(n_c, jmax)
    for r in range(jmax):
        if r < keep:
            k = order[r]
            _put(out_w, out_m, out_P, r, cw, cm, cP, k, d)
        else:
            out_w[r] = 0.0
            for a in range(d):
                out_m[r, a] = 0.0
                for b in range(d):
                    out_P[r, a, b] = 1.0 if a == b else 0.0


@parallel_kernel(**_NJIT)
def prune_merge(weights, means, covs, T, U, jmax, out_w, out_m, out_P, ok):
    """Prune (``w <= T``) + :func:`merge` + cap for a batch of mixtures ``weights (B, N)``,
    ``means (B, N, d)``, ``covs (B, N, d, d)``; writes ``out_* (B, jmax, ...)`` and ``ok (B,)``
    (False: a needed covariance is not positive definite)."""
    for bb in prange(weights.shape[0]):
        ok[bb] = _prune_merge_one(bb, weights, means, covs, T, U, jmax, out_w, out_m, out_P)


@njit(**_NJIT)
def _prune_merge_one(bb, weights, means, covs, T, U, jmax, out_w, out_m, out_P):
    """Mixture ``bb`` of :func:`prune_merge`."""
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
    return merge(w, mu, cidx, ctab, n, U, jmax, out_w[bb], out_m[bb], out_P[bb])
