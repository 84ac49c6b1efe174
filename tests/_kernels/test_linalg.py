"""The shared linear-algebra helpers of the kernels against numpy."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from rfs_swarm_env._kernels import linalg


def _spd(rng: np.random.Generator, d: int) -> np.ndarray:
    M = rng.normal(size=(d, d))
    return M @ M.T + 0.5 * np.eye(d)


@njit(cache=False)
def _factor_solve(A, b, recip):
    d = A.shape[0]
    L = np.empty((d, d))
    inv = np.empty(d)
    y = np.empty(d)
    x = np.empty(d)
    ok = linalg.cholesky(A, L, inv, recip)
    maha = linalg.forward_solve(L, inv, b, y, recip)
    linalg.back_solve(L, inv, y, x, recip)
    return ok, L, maha, x, linalg.half_logdet(L)


@pytest.mark.parametrize("d", [1, 2, 3, 4, 6])
@pytest.mark.parametrize("recip", [False, True])
def test_cholesky_solves_and_logdet(d, recip):
    rng = np.random.default_rng(d)
    A, b = _spd(rng, d), rng.normal(size=d)
    ok, L, maha, x, half = _factor_solve(A, b, recip)
    assert ok
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10)
    np.testing.assert_allclose(maha, b @ np.linalg.solve(A, b), rtol=1e-10)
    np.testing.assert_allclose(2.0 * half, np.linalg.slogdet(A)[1], rtol=1e-12)


@njit(cache=False)
def _inverse(A):
    d = A.shape[0]
    out = np.empty((d, d))
    ok = linalg.spd_inverse(A, out, np.empty((d, d)), np.empty((d, d)))
    return ok, out


@pytest.mark.parametrize("d", [2, 4, 5])
def test_spd_inverse_is_symmetric_inverse(d):
    A = _spd(np.random.default_rng(10 + d), d)
    ok, out = _inverse(A)
    assert ok
    np.testing.assert_array_equal(out, out.T)
    np.testing.assert_allclose(out, np.linalg.inv(A), rtol=1e-10, atol=1e-12)


def test_not_positive_definite_is_reported():
    A = np.array([[1.0, 2.0], [2.0, 1.0]])
    assert not _inverse(A)[0]
    assert not linalg.cholesky_batch(A[None], np.empty((1, 2, 2)))
    ok, det, *_ = linalg.inverse2(1.0, 2.0, 1.0, True)
    assert not ok and det == -3.0


def test_cholesky_batch_and_inverse2():
    rng = np.random.default_rng(3)
    P = np.stack([_spd(rng, 4) for _ in range(3)])
    out = np.full((3, 4, 4), 7.0)
    assert linalg.cholesky_batch(P, out)
    np.testing.assert_allclose(out, np.linalg.cholesky(P), rtol=1e-12, atol=1e-14)
    C = _spd(rng, 2)
    for recip in (False, True):
        ok, det, i00, i01, i11 = linalg.inverse2(C[0, 0], C[0, 1], C[1, 1], recip)
        assert ok
        np.testing.assert_allclose(det, np.linalg.det(C), rtol=1e-12)
        np.testing.assert_allclose([[i00, i01], [i01, i11]], np.linalg.inv(C), rtol=1e-12)


@njit(cache=False)
def _online_lse(e, x, negligible):
    run_max, run_sum, acc = -np.inf, 0.0, 0.0
    for t in range(e.shape[0]):
        run_max, run_sum, sc, wt = linalg.lse_push(run_max, run_sum, e[t], negligible)
        acc = acc * sc + wt * x[t]
    return run_max + np.log(run_sum), acc / run_sum


def test_log_sum_exp_helpers():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=6) * 30, rng.normal(size=6) * 30
    want = np.logaddexp.reduce(a + b)
    np.testing.assert_allclose(linalg.log_sum_exp_sum(a, b), want, rtol=1e-14)
    acc = -np.inf
    for t in a + b:
        acc = linalg.lse_add(acc, t)
    np.testing.assert_allclose(acc, want, rtol=1e-14)
    assert linalg.log_sum_exp_sum(np.full(2, -np.inf), np.zeros(2)) == -np.inf
    x = rng.normal(size=6)
    lse, mean = _online_lse(a + b, x, -np.inf)
    r = np.exp(a + b - want)
    np.testing.assert_allclose(lse, want, rtol=1e-14)
    np.testing.assert_allclose(mean, r @ x, rtol=1e-12)
