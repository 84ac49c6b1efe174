"""Tests of rfs_swarm_env._kernels.groups: moment matching, nearest groups and core membership
against numpy, set by set, threaded and serial; the fused group update against the composition
of the Python homes of its rules, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env._kernels import threads
from rfs_swarm_env._kernels.groups import (
    ESTIMATE_CORES,
    ESTIMATE_GIVEN,
    ESTIMATE_TRUTH,
    commander_groups,
    core_membership,
    group_moments,
    nearest_groups,
)
from rfs_swarm_env.swarm.groups import EXISTS_WEIGHT, assign_groups, moment_match, present
from rfs_swarm_env.swarm.observers import core_weights
from rfs_swarm_env.swarm.steering import join_radii


@pytest.fixture(params=[None, 0], ids=["serial", "threaded"])
def policy(request: pytest.FixtureRequest):
    previous = threads.set_policy(request.param)
    yield
    threads.set_policy(previous)


def test_group_moments_against_numpy(policy: None) -> None:
    rng = np.random.default_rng(0)
    s, n, d, k, floor = 3, 30, 4, 3, 1e-3
    lab = rng.integers(0, k - 1, (s, n))  # group k - 1 stays empty
    x = rng.normal(size=(s, n, d))
    w = rng.uniform(0.5, 2.0, (s, n))
    fm = np.full((s, k, d), 7.0)
    fc = np.broadcast_to(2.0 * np.eye(d), (s, k, d, d)).copy()
    W, mu, cov = group_moments(lab, x, k, w, np.zeros((1, 1, d, d)), False, floor, fm, fc)
    for b in range(s):
        for g in range(k - 1):
            sel = lab[b] == g
            ww = w[b, sel]
            m = ww @ x[b, sel] / ww.sum()
            dev = x[b, sel] - m
            ref = (ww[:, None] * dev).T @ dev / ww.sum() + floor * np.eye(d)
            np.testing.assert_allclose(W[b, g], ww.sum())
            np.testing.assert_allclose(mu[b, g], m, atol=1e-12)
            np.testing.assert_allclose(cov[b, g], ref, atol=1e-12)
        assert W[b, k - 1] == 0 and np.all(mu[b, k - 1] == 7.0)
        assert np.all(cov[b, k - 1] == fc[b, k - 1])


def test_group_moments_adds_the_member_covariances(policy: None) -> None:
    rng = np.random.default_rng(1)
    s, n, d, k = 2, 12, 2, 2
    lab = rng.integers(0, k, (s, n))
    x = rng.normal(size=(s, n, d))
    w = rng.uniform(0.5, 2.0, (s, n))
    A = rng.normal(size=(s, n, d, d))
    C = A @ np.swapaxes(A, -1, -2) + np.eye(d)
    fm, fc = np.zeros((s, k, d)), np.broadcast_to(np.eye(d), (s, k, d, d)).copy()
    _, mu, cov = group_moments(lab, x, k, w, C, True, 0.0, fm, fc)
    for b in range(s):
        for g in range(k):
            sel = lab[b] == g
            ww = w[b, sel] / w[b, sel].sum()
            dev = x[b, sel] - mu[b, g]
            ref = np.einsum("i,ijk->jk", ww, C[b, sel]) + (ww[:, None] * dev).T @ dev
            np.testing.assert_allclose(cov[b, g], ref, atol=1e-12)


@pytest.mark.parametrize("var", [0.0, 1.5])
@pytest.mark.parametrize("likelihood", [False, True])
def test_nearest_groups_is_the_argmin_of_the_distance(
    policy: None, var: float, likelihood: bool
) -> None:
    rng = np.random.default_rng(2)
    s, n, k = 3, 40, 4
    p = rng.normal(scale=3.0, size=(s, n, 2))
    mu = rng.normal(scale=3.0, size=(s, k, 2))
    A = rng.normal(size=(s, k, 2, 2))
    P = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(2)
    eligible = rng.random((s, k)) < 0.7
    eligible[0] = False  # no eligible group: every group counts
    labels = nearest_groups(p, mu, P, var, likelihood, eligible)
    diff = p[:, :, None, :] - mu[:, None, :, :]
    if var > 0:
        d2 = np.sum(diff * diff, axis=-1) / var
    else:
        d2 = np.einsum("snki,skij,snkj->snk", diff, np.linalg.inv(P), diff)
        if likelihood:
            d2 = d2 + np.log(np.linalg.det(P))[:, None, :]
    ok = np.where(eligible.any(axis=1, keepdims=True), eligible, True)
    d2 = np.where(ok[:, None, :], d2, np.inf)
    np.testing.assert_array_equal(labels, np.argmin(d2, axis=-1))


def test_core_membership_is_the_disc_test(policy: None) -> None:
    rng = np.random.default_rng(3)
    s, n, k = 2, 50, 3
    p = rng.normal(scale=2.0, size=(s, n, 2))
    lab = rng.integers(0, k, (s, n))
    centres = rng.normal(size=(s, k, 4))
    radii = rng.uniform(0.5, 2.5, (s, k))
    out = core_membership(p, lab, centres, radii)
    c = np.take_along_axis(centres[..., :2], lab[..., None], axis=1)
    r = np.take_along_axis(radii, lab, axis=1)
    np.testing.assert_array_equal(out, (np.linalg.norm(p - c, axis=-1) <= r).astype(float))


def _arrays(mix):
    return mix.weights, mix.means, mix.covs


def _groups_by_rules(x, alive, labels, fb, estimate, centres, given, radii, rule, var, join):
    """The composition that :func:`commander_groups` fuses, set by set (no kernel of it)."""
    floor = 1e-3
    w = alive.astype(np.float64)
    lab = np.where(alive, labels, 0)
    truth = moment_match(lab, x, 4, weights=w, floor=floor, fallback_means=fb[0],
                         fallback_covs=fb[1])  # fmt: skip
    est = truth
    if estimate == ESTIMATE_CORES:
        radii = join_radii(truth.covs, *join)
        core = w * core_weights(x, lab, centres[0], radii)
        est = moment_match(lab, x, 4, weights=core, floor=floor, fallback_means=centres[0],
                           fallback_covs=centres[1])  # fmt: skip
    elif estimate == ESTIMATE_GIVEN:
        est = given
    return truth, est, radii


@pytest.mark.parametrize("estimate", [ESTIMATE_TRUTH, ESTIMATE_CORES, ESTIMATE_GIVEN])
@pytest.mark.parametrize(("rule", "var"), [("likelihood", None), ("mahalanobis", None),
                                           ("likelihood", 1.0)])  # fmt: skip
def test_commander_groups_is_the_composition_of_the_rules(
    policy: None, estimate: int, rule: str, var: float | None
) -> None:
    from rfs_swarm_env.gm.mixture import GaussianMixture

    rng = np.random.default_rng(4)
    s, n, k = 5, 60, 4
    x = rng.normal(scale=2.0, size=(s, n, 4))
    alive = rng.random((s, n)) < 0.8
    labels = rng.integers(0, k, (s, n))
    labels[1, alive[1]] = 0  # swarm 1: groups 1..3 empty (the fallbacks, not eligible)
    alive[2] = False
    fb = (rng.normal(size=(s, k, 4)), np.broadcast_to(np.eye(4), (s, k, 4, 4)).copy())
    centres = (rng.normal(size=(s, k, 4)), np.broadcast_to(2.0 * np.eye(4), (s, k, 4, 4)).copy())
    A = rng.normal(size=(s, k, 4, 4))
    given = GaussianMixture(rng.uniform(0.0, 30.0, (s, k)), rng.normal(scale=2.0, size=(s, k, 4)),
                            A @ np.swapaxes(A, -1, -2) + np.eye(4))  # fmt: skip
    radii0 = rng.uniform(0.5, 1.5, (s, k))
    join = (1.0, 1.5)
    args = (x, alive, labels, fb, estimate, centres, given, radii0, rule, var, join)
    truth, est, radii = _groups_by_rules(*args)
    new = assign_groups(x, est.means, est.covs, eligible=present(est.weights),
                        assignment_var=var, rule=rule)  # fmt: skip
    new = np.where(alive, new, labels)
    changed = np.any(new != labels, axis=1)
    truth2, est2, radii2 = _groups_by_rules(x, alive, new, *args[3:])
    got_truth, got_est, got_radii, got_groups, got_changed = commander_groups(
        x, alive, labels, *fb, estimate, *centres,
        (given.weights, given.means, given.covs), radii0,
        (1e-3, True, 0.0 if var is None else var, rule == "likelihood", EXISTS_WEIGHT), join,
    )  # fmt: skip
    np.testing.assert_array_equal(got_groups, new)
    np.testing.assert_array_equal(got_changed, changed)
    assert changed.any() and not changed[2]  # swarm 2 has no agent: unchanged
    c = changed[:, None]
    for got, a, b in zip(got_truth, _arrays(truth), _arrays(truth2), strict=True):
        np.testing.assert_array_equal(got, np.where(c.reshape(c.shape + (1,) * (a.ndim - 2)), b, a))
    for got, a, b in zip(got_est, _arrays(est), _arrays(est2), strict=True):
        np.testing.assert_array_equal(got, np.where(c.reshape(c.shape + (1,) * (a.ndim - 2)), b, a))
    np.testing.assert_array_equal(got_radii, np.where(c, radii2, radii))
    if estimate == ESTIMATE_TRUTH:
        assert got_est[0] is got_truth[0]
