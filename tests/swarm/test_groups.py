"""Tests of rfs_swarm_env.swarm.groups: assignment, moment matching, leave-one-out."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.groups import (
    assign_groups,
    group_components,
    leave_one_out_groups,
    moment_match,
    present,
)


def test_assign_groups_matches_brute_force_mahalanobis() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 2)) * 3
    mu = rng.normal(size=(4, 4)) * 3
    A = rng.normal(size=(4, 4, 4))
    P = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(4)
    labels = assign_groups(p, mu, P)
    for n in range(0, 200, 17):  # independent per-point computation
        d2 = [
            (p[n] - mu[k, :2]) @ np.linalg.inv(P[k, :2, :2]) @ (p[n] - mu[k, :2]) for k in range(4)
        ]
        assert labels[n] == int(np.argmin(d2))
    eu = assign_groups(p, mu, P, assignment_var=2.0)
    np.testing.assert_array_equal(
        eu, np.argmin(np.linalg.norm(p[:, None] - mu[None, :, :2], axis=-1), axis=1)
    )
    only = assign_groups(p, mu, P, eligible=np.array([False, True, False, True]))
    assert set(only.tolist()) <= {1, 3}


def test_moment_match_against_numpy() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(60, 4))
    lab = rng.integers(0, 3, 60)
    floor = 1e-3
    g = moment_match(lab, x, 4, floor=floor)
    for k in range(3):
        xs = x[lab == k]
        assert g.weights[k] == len(xs)
        np.testing.assert_allclose(g.means[k], xs.mean(0), atol=1e-12)
        np.testing.assert_allclose(
            g.covs[k], np.cov(xs.T, bias=True) + floor * np.eye(4), atol=1e-12
        )
    assert g.weights[3] == 0  # empty group: fallback
    # weighted components: total weight, mean and covariance incl. spread of the means
    w = rng.uniform(0.1, 2, 60)
    C = np.broadcast_to(0.2 * np.eye(4), (60, 4, 4))
    h = moment_match(lab, x, 3, weights=w, covs=C, floor=0.0)
    sel = lab == 1
    mu = (w[sel, None] * x[sel]).sum(0) / w[sel].sum()
    dev = x[sel] - mu
    cov = (w[sel, None, None] * (C[sel] + dev[:, :, None] * dev[:, None, :])).sum(0) / w[sel].sum()
    np.testing.assert_allclose(h.means[1], mu, atol=1e-12)
    np.testing.assert_allclose(h.covs[1], cov, atol=1e-12)


def test_likelihood_rule_resists_the_wide_group() -> None:
    """A point 1 m from a tight group and 3 m from a very wide one.

    Mahalanobis: 1/0.1 = 10 vs 9/10 = 0.9 -> the wide group wins (absorbing state);
    likelihood adds ln det: 10 + 2 ln 0.1 = 5.39 vs 0.9 + 2 ln 10 = 5.51 -> the tight group.
    """

    means = np.array([[1.0, 0.0], [3.0, 0.0]])
    covs = np.array([0.1 * np.eye(2), 10.0 * np.eye(2)])
    p = np.zeros((1, 2))
    assert assign_groups(p, means, covs, rule="mahalanobis")[0] == 1
    assert assign_groups(p, means, covs, rule="likelihood")[0] == 0
    with pytest.raises(ValueError, match="rule"):
        assign_groups(p, means, covs, rule="nearest")


def test_leave_one_out_groups_equals_moment_match_without_the_member() -> None:

    rng = np.random.default_rng(11)
    n, K = 13, 4
    labels = rng.integers(0, 3, n)  # group 3 empty
    labels[0] = 3  # ... and now alone in group 3
    x = rng.normal(size=(n, 4)) * np.array([3.0, 2.0, 0.5, 0.5])
    floor = 1e-3
    full = moment_match(labels, x, K, floor=floor)
    loo = leave_one_out_groups(full, labels, x, floor)
    assert loo.weights.shape == (n, K)
    for a in range(n):
        keep = np.arange(n) != a
        ref = moment_match(
            labels[keep],
            x[keep],
            K,
            floor=floor,
            fallback_means=full.means,
            fallback_covs=full.covs,
        )
        np.testing.assert_allclose(loo.weights[a], ref.weights, atol=1e-12)
        np.testing.assert_allclose(loo.means[a], ref.means, atol=1e-10)
        np.testing.assert_allclose(loo.covs[a], ref.covs, atol=1e-10)
    assert loo.weights[0, 3] == 0.0  # the member alone left an empty group
    with pytest.raises(ValueError, match="points"):
        leave_one_out_groups(full, labels, x[:, :2], floor)


def test_batched_moment_match_and_group_components_equal_row_by_row() -> None:
    rng = np.random.default_rng(4)
    n, J, K = 3, 7, 4
    w = rng.uniform(0.0, 3.0, (n, J))
    w[:, 5:] = 0.0  # unused slots
    m = rng.normal(size=(n, J, 4)) * 3
    A = rng.normal(size=(n, J, 4, 4))
    P = A @ np.swapaxes(A, -1, -2) + np.eye(4)
    gm = rng.normal(size=(n, K, 4)) * 3
    gP = np.broadcast_to(2.0 * np.eye(4), (n, K, 4, 4)).copy()
    eligible = np.array([[True, False, True, True], [False] * 4, [True, True, False, False]])
    got = group_components(w, m, P, gm, gP, eligible, floor=1e-3)
    for b in range(n):
        el = eligible[b] if eligible[b].any() else None
        lab = assign_groups(m[b, :, :2], gm[b], gP[b], eligible=el, rule="mahalanobis")
        ref = moment_match(
            lab,
            m[b],
            K,
            weights=w[b],
            covs=P[b],
            floor=1e-3,
            fallback_means=gm[b],
            fallback_covs=gP[b],
        )
        np.testing.assert_array_equal(got.weights[b], ref.weights)
        np.testing.assert_array_equal(got.means[b], ref.means)
        np.testing.assert_array_equal(got.covs[b], ref.covs)


def test_a_group_exists_from_half_an_expected_agent() -> None:
    np.testing.assert_array_equal(
        present(np.array([0.0, 1e-9, 0.49, 0.5, 3.0])), [False, False, False, True, True]
    )


def test_assign_groups_rejects_an_unknown_rule() -> None:
    with pytest.raises(ValueError, match="rule"):
        assign_groups(
            np.zeros((1, 2)),
            np.zeros((2, 2)),
            np.broadcast_to(np.eye(2), (2, 2, 2)),
            rule="nearest",
        )


def test_leave_one_out_accepts_a_mixture() -> None:
    x = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    full = moment_match(np.zeros(3, np.int64), x, 1, floor=1e-3)
    loo = leave_one_out_groups(full, np.zeros(1, np.int64), x[:1], 1e-3)
    assert isinstance(loo, GaussianMixture)
    np.testing.assert_allclose(loo.means[0, 0], [3.0, 0.0])


def test_leave_one_out_groups_of_several_swarms_are_each_swarms() -> None:
    rng = np.random.default_rng(12)
    B, n, K, floor = 3, 9, 3, 1e-3
    labels = rng.integers(0, K, (B, n))
    x = rng.normal(size=(B, n, 4))
    full = moment_match(labels, x, K, floor=floor)  # batch (B,)
    rows = np.repeat(np.arange(B), n)
    got = leave_one_out_groups(full, labels.reshape(-1), x.reshape(-1, 4), floor, rows=rows)
    for b in range(B):
        ref = leave_one_out_groups(full[b], labels[b], x[b], floor)
        sl = slice(b * n, (b + 1) * n)
        np.testing.assert_array_equal(got.weights[sl], ref.weights)
        np.testing.assert_array_equal(got.means[sl], ref.means)
        np.testing.assert_array_equal(got.covs[sl], ref.covs)
    with pytest.raises(ValueError, match="rows"):
        leave_one_out_groups(full, labels.reshape(-1), x.reshape(-1, 4), floor)
