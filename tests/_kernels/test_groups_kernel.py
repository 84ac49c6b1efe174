"""Tests of rfs_swarm_env._kernels.groups: the moment-matching kernel against numpy."""

from __future__ import annotations

import numpy as np

from rfs_swarm_env._kernels.groups import group_moments


def test_group_moments_against_numpy() -> None:
    rng = np.random.default_rng(0)
    n, d, k, floor = 30, 4, 3, 1e-3
    lab = rng.integers(0, k - 1, n)  # group k - 1 stays empty
    x = rng.normal(size=(n, d))
    w = rng.uniform(0.5, 2.0, n)
    fm, fc = np.full((k, d), 7.0), np.broadcast_to(2.0 * np.eye(d), (k, d, d)).copy()
    W, mu, cov = group_moments(lab, x, k, w, np.zeros((1, d, d)), False, floor, fm, fc)
    for g in range(k - 1):
        sel = lab == g
        ww = w[sel]
        m = ww @ x[sel] / ww.sum()
        dev = x[sel] - m
        ref = (ww[:, None] * dev).T @ dev / ww.sum() + floor * np.eye(d)
        np.testing.assert_allclose(W[g], ww.sum())
        np.testing.assert_allclose(mu[g], m, atol=1e-12)
        np.testing.assert_allclose(cov[g], ref, atol=1e-12)
    assert W[k - 1] == 0 and np.all(mu[k - 1] == 7.0) and np.all(cov[k - 1] == fc[k - 1])
