"""The compiled GM-PHD merge (rfs_swarm_env._kernels.phd_merge): its orders against numpy, and
the greedy merge bit for bit against a plain Python loop of Vo & Ma (2006, Table II)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from test_linalg import _inverse  # linalg.spd_inverse, compiled

from rfs_swarm_env._kernels import phd_merge as pm


@njit(cache=False)
def _numba_argsort(x):
    """The order the merge sums tied members in: numba's ``np.argsort`` (its quicksort)."""
    return np.argsort(x)


def _loop_merge(ew, em, ec, ctab, U, jmax):
    """Greedy merge in Python floats, the kernel's operations in the kernel's order: leader the
    heaviest unassigned entry (lowest index on ties); members ``e == leader`` or within the
    position gate ``|dp|^2 <= U tr P_pp`` (implied by the next test; the kernel pre-gates with the
    tighter ``lambda_max``) and ``diff^T P^-1 diff <= U``; sums over the members
    in the order of numba's ``np.argsort`` of the first coordinates. None if a needed
    covariance is not positive definite."""
    ne, d = em.shape
    exact = np.empty(ne, dtype=np.int64)
    exact[_numba_argsort(em[:, 0].copy())] = np.arange(ne)
    alive = [True] * ne
    clusters = []
    for best in sorted(range(ne), key=lambda i: (-ew[i], i)):
        if not alive[best]:
            continue
        members = []
        for e in range(ne):
            if not alive[e]:
                continue
            P = ctab[ec[e]]
            d0 = float(em[e, 0] - em[best, 0])
            d1 = float(em[e, 1] - em[best, 1]) if d > 1 else 0.0
            tr = float(P[0, 0] + (P[1, 1] if d > 1 else 0.0))
            if e != best and d0 * d0 + d1 * d1 > U * tr:
                continue
            ok, G = _inverse(P)
            if not ok:
                return None
            diff = [float(em[e, a] - em[best, a]) for a in range(d)]
            q = 0.0
            for a in range(d):
                q += float(G[a, a]) * diff[a] * diff[a]
            off = 0.0
            for a in range(d):
                for c in range(a + 1, d):
                    off += float(G[a, c]) * diff[a] * diff[c]
            if q + 2.0 * off <= U:
                members.append(e)
        members.sort(key=lambda e: exact[e])
        for e in members:
            alive[e] = False
        tw = 0.0
        for e in members:
            tw += float(ew[e])
        mu = [0.0] * d
        for e in members:
            for a in range(d):
                mu[a] += float(ew[e]) * float(em[e, a])
        mu = [v / tw for v in mu]
        P = np.zeros((d, d))
        for a in range(d):
            for b in range(a + 1):
                s = 0.0
                for e in members:
                    da = mu[a] - float(em[e, a])
                    s += float(ew[e]) * (float(ctab[ec[e], a, b]) + da * (mu[b] - float(em[e, b])))
                P[a, b] = P[b, a] = s / tw
        clusters.append((tw, np.array(mu), P))
    clusters.sort(key=lambda t: -t[0])  # stable
    return clusters[:jmax]


def _run_merge(ew, em, ec, ctab, U, jmax):
    ne, d = em.shape
    out = (np.full(jmax, 7.0), np.full((jmax, d), 7.0), np.full((jmax, d, d), 7.0))
    ok = pm.merge(ew, em, ec, ctab, ne, U, jmax, *out)
    return ok, out


def _tied_mixture(rng, ne, d, C, quantum):
    """Entries on a coarse lattice (many equal first coordinates inside one cluster), a few
    wide covariances (discs over more than 64 grid cells: the shared list)."""
    em = np.round(rng.normal(0.0, 1.5, (ne, d)) / quantum) * quantum
    em[rng.random(ne) < 0.2, 0] = -0.0
    ew = rng.choice([0.05, 0.2, 0.5, 1.0], ne)
    A = rng.normal(size=(C, d, d)) * 0.4
    ctab = A @ np.swapaxes(A, 1, 2) + 0.05 * np.eye(d)
    ctab[0] *= 400.0  # wide
    return ew, em, rng.integers(0, C, ne), ctab


@pytest.mark.parametrize("d", [1, 2, 4])
@pytest.mark.parametrize("seed", range(6))
def test_merge_equals_the_python_loop_bit_for_bit(d, seed):
    rng = np.random.default_rng(100 * d + seed)
    ew, em, ec, ctab = _tied_mixture(rng, int(rng.integers(1, 90)), d, 12, 0.5)
    U, jmax = float(rng.choice([1.0, 4.0, 25.0])), int(rng.integers(1, 30))
    _assert_as_loop(ew, em, ec, ctab, U, jmax)


def _assert_as_loop(ew, em, ec, ctab, U, jmax):
    d = em.shape[1]
    ok, (w, m, P) = _run_merge(ew, em, ec, ctab, U, jmax)
    ref = _loop_merge(ew, em, ec, ctab, U, jmax)
    assert ok and ref is not None
    n = len(ref)
    np.testing.assert_array_equal(w[:n], [t[0] for t in ref])
    np.testing.assert_array_equal(m[:n], np.array([t[1] for t in ref]).reshape(n, d))
    np.testing.assert_array_equal(P[:n], np.array([t[2] for t in ref]).reshape(n, d, d))
    assert np.all(w[n:] == 0.0) and np.all(m[n:] == 0.0)
    assert np.all(P[n:] == np.eye(d))


@pytest.mark.parametrize("jmax", [3, 40])
def test_dense_scan_like_merge_equals_the_python_loop(jmax):
    # the per-agent scan's shape: clumps of updated components around dense measurements,
    # near-round position covariances of one size (the grid cells, the exact early stops on
    # the merged weight and on the weight left around a cell), a few wide ones (shared list)
    rng = np.random.default_rng(21)
    z = rng.uniform(0.0, 4.0, (70, 2))
    k = rng.integers(1, 9, z.shape[0])
    em = np.zeros((int(k.sum()), 4))
    em[:, :2] = np.repeat(z, k, axis=0) + rng.normal(0.0, 0.05, (k.sum(), 2))
    em[:, 2:] = rng.normal(0.0, 0.5, (k.sum(), 2))
    ew = 10.0 ** rng.uniform(-3.0, 0.0, k.sum())
    C = 24
    A = rng.normal(size=(C, 4, 4)) * np.array([0.05, 0.05, 0.7, 0.7])[:, None]
    ctab = A @ np.swapaxes(A, 1, 2) + np.diag([4e-3, 4e-3, 0.2, 0.2])
    ctab[:2] *= 50.0  # wide
    _assert_as_loop(ew, em, rng.integers(0, C, k.sum()), ctab, 4.0, jmax)


def test_tied_members_are_summed_in_the_order_of_numbas_argsort():
    # four members with one first coordinate, weights whose sum depends on the order
    em = np.array([[1.0, 0.0], [1.0, 1e-3], [1.0, -1e-3], [1.0, 2e-3], [0.5, 0.0]])
    ew = np.array([0.1, 1e-16, 0.3, 0.7, 0.2])
    ctab = np.eye(2)[None] * np.ones((1, 1, 1))
    ec = np.zeros(5, dtype=np.int64)
    ok, (w, m, P) = _run_merge(ew, em, ec, ctab, 4.0, 3)
    ref = _loop_merge(ew, em, ec, ctab, 4.0, 3)
    assert ok and len(ref) == 1
    assert w[0] == ref[0][0]
    np.testing.assert_array_equal(m[0], ref[0][1])
    np.testing.assert_array_equal(P[0], ref[0][2])


def test_a_covariance_that_is_never_needed_may_be_indefinite():
    # the light entry with an indefinite covariance is never a candidate: one cluster is
    # enough (jmax = 1, exact early stop); with jmax = 2 it leads a cluster and fails
    em = np.array([[0.0, 0.0], [50.0, 0.0]])
    ew = np.array([1.0, 0.01])
    ctab = np.stack([np.eye(2), -np.eye(2)])
    ec = np.array([0, 1])
    ok, (w, _, _) = _run_merge(ew, em, ec, ctab, 4.0, 1)
    assert ok and w[0] == 1.0
    assert _loop_merge(ew, em, ec, ctab, 4.0, 2) is None
    assert not _run_merge(ew, em, ec, ctab, 4.0, 2)[0]


@pytest.mark.parametrize("n", [0, 1, 2, 31, 64, 65, 300])
def test_stable_order_equals_numpys_stable_argsort(n):
    rng = np.random.default_rng(n)
    keys = rng.integers(-(2**63), 2**63 - 1, n, dtype=np.int64, endpoint=True)
    keys[rng.random(n) < 0.3] = rng.choice([np.iinfo(np.int64).min, -1, 0, 5], 1)
    if n > 3:
        keys[: n // 3] = keys[0] & ~np.int64(0xFFFF)  # equal top halves, distinct bottoms
        keys[1 : n // 3 : 2] += np.int64(7)
    np.testing.assert_array_equal(pm._stable_order(keys, n), np.argsort(keys, kind="stable"))


def test_heaviest_first_is_the_stable_order_of_decreasing_weight():
    rng = np.random.default_rng(3)
    w = np.concatenate([rng.choice([0.5, 1e-3, 2.0, np.inf], 50), rng.exponential(size=200)])
    np.testing.assert_array_equal(pm._heaviest_first(w, w.size), np.argsort(-w, kind="stable"))
    for bad in (0.0, -1.0):  # no bit order: numba's stable argsort of -w
        v = w.copy()
        v[7] = bad
        np.testing.assert_array_equal(pm._heaviest_first(v, v.size), np.argsort(-v, kind="stable"))


def test_members_are_ordered_as_numbas_argsort_of_the_first_coordinate():
    # distinct first coordinates by value; ties (-0 and +0 included) as np.argsort orders them
    rng = np.random.default_rng(4)
    em = np.round(rng.normal(0.0, 3.0, (400, 2)))
    em[::7, 0] = -0.0
    rank = np.empty(400, dtype=np.int64)
    rank[_numba_argsort(em[:, 0].copy())] = np.arange(400)
    exact = np.empty(400, dtype=np.int64)
    pm._ranks(em, 400, exact)
    np.testing.assert_array_equal(exact, rank)
    for n in (0, 1, 2, 5, 30, 400):
        members = rng.permutation(400)[:n].astype(np.int64)
        want = members[np.argsort(rank[members])]
        got = members.copy()
        if pm._order_members(got, n, em):  # as the merge: ties by the ranks
            pm._order_ties(got, n, exact)
        np.testing.assert_array_equal(got, want)
    members = np.array([3, 1, 2], dtype=np.int64)  # no tie: no ranks needed
    em2 = np.array([[0.5, 0.0], [2.0, 0.0], [-1.0, 0.0], [0.25, 0.0]])
    assert not pm._order_members(members, 3, em2)
    np.testing.assert_array_equal(members, [2, 3, 1])


def test_inverses_of_the_used_covariances_flag_the_indefinite():
    rng = np.random.default_rng(11)
    A = rng.normal(size=(60, 4, 4)) * rng.uniform(1e-3, 1e3, (60, 1, 1))
    ctab = A @ np.swapaxes(A, 1, 2) + 1e-9 * np.eye(4)
    for c, pivot in ((3, 0), (10, 1), (17, 2), (24, 3)):  # not positive definite at a pivot
        ctab[c, pivot, pivot] = -abs(ctab[c, pivot, pivot])
    ctab[30] = 0.0
    others = rng.permutation(np.setdiff1d(np.arange(60), [3, 10, 17, 24, 30]))[:40]
    ec = np.concatenate([[30, 3, 10, 17, 24], others, others[:7]]).astype(np.int64)
    inv, bad, used = pm._inverses(ctab, ec, ec.size, 4)
    for c in range(60):
        assert used[c] == (c in ec)
        if not used[c]:
            assert not bad[c]
            continue
        ok, ref = _inverse(ctab[c])
        assert bad[c] == (not ok) == (c in (3, 10, 17, 24, 30))
        if ok:
            np.testing.assert_array_equal(inv[c], ref)


@njit(cache=False)
def _gate_and_form(P, inv, bad, d, diffs, U):
    """``(g, |d_p|^2, computed d^T P^-1 d)`` per row of ``diffs`` (the merge's own forms)."""
    g = pm._position_gates(
        P.reshape((1, d, d)), inv.reshape((1, d, d)), np.array([bad]), np.array([True]), 1.0, d
    )[0]
    n = diffs.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        dp = diffs[i, 0] * diffs[i, 0] + (diffs[i, 1] * diffs[i, 1] if d > 1 else 0.0)
        out[i, 0] = dp
        out[i, 1] = pm._mahalanobis(inv, diffs[i], d)
    return g, out


@pytest.mark.parametrize("d", [1, 2, 4])
def test_position_gate_keeps_every_member(d):
    # the merge's pre-gate |d_p|^2 <= U g never drops a difference that the computed quadratic
    # form accepts, also on the boundary d^T P^-1 d = U and for elongated, correlated
    # covariances; it is lambda_max(P_pp) (tighter than tr P_pp), tr P_pp when P is flagged
    # bad or ill-conditioned
    rng = np.random.default_rng(5 + d)
    U = 4.0
    branches = set()
    for _ in range(200):
        A = rng.normal(size=(d, d)) * 10.0 ** rng.uniform(-3, 2, (d, 1))
        P = A @ A.T + 1e-6 * np.eye(d)
        ok, inv = _inverse(P)
        assert ok
        x = rng.normal(size=(400, d))
        L = np.linalg.cholesky(P)
        diffs = (x / np.linalg.norm(x, axis=1, keepdims=True)) @ L.T * np.sqrt(U)
        diffs *= rng.choice([1.0, 1.0 - 1e-12, 1.0 + 1e-12, 0.5], (400, 1))
        g, out = _gate_and_form(P, inv, False, d, diffs, U)
        inside = out[:, 1] <= U
        assert np.all(out[inside, 0] <= U * g)
        tr = P[0, 0] + (P[1, 1] if d > 1 else 0.0)
        cond = np.trace(P) * np.trace(inv)
        branches.add(bool(cond <= pm._COND_MAX))
        if cond <= pm._COND_MAX:
            lam = np.linalg.eigvalsh(P[: min(d, 2), : min(d, 2)])[-1]
            assert g == pytest.approx(lam * (1.0 + pm._GATE_MARGIN), rel=1e-12)
        else:
            assert g == tr
        assert _gate_and_form(P, inv, True, d, diffs, U)[0] == tr
    assert branches == {True, False} or d == 1
