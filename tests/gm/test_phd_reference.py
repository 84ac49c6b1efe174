"""The numpy recursion (rfs_swarm_env.gm.phd_reference) against hand-worked and loop references."""

from __future__ import annotations

import numpy as np
import pytest
from phd_loops import (
    P_BIRTH,
    loop_update,
    random_mixture,
    random_scan,
    vo_ma_model,
)
from scipy.stats import multivariate_normal

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture


def test_one_component_one_measurement_matches_hand_kalman_update_with_birth():
    model = phd.PHDModel.constant_velocity(
        1.0,
        2.0,
        3.0,
        0.9,
        0.8,
        1e-3,
        GaussianMixture(np.array([0.2]), np.array([[5.0, 5.0, 0.0, 0.0]]), P_BIRTH[None]),
    )
    prior = GaussianMixture(np.array([0.7]), np.array([[1.0, 2.0, 0.5, -0.3]]), np.eye(4)[None])
    pred = phd.predict(model, prior)
    # predicted: survivor then birth
    F, Q = model.F, model.Q
    np.testing.assert_allclose(pred.weights, [0.9 * 0.7, 0.2])
    np.testing.assert_allclose(pred.means[0], F @ prior.means[0])
    np.testing.assert_allclose(pred.covs[0], F @ np.eye(4) @ F.T + Q)
    np.testing.assert_allclose(pred.means[1], [5.0, 5.0, 0.0, 0.0])
    z = np.array([2.0, 1.5])
    post = phd.update(model, pred, z[None], np.array([True]))
    assert post.n_components == 4  # 2 missed + 2 detected
    H, R = model.H, model.R
    q = [multivariate_normal(H @ pred.means[j], H @ pred.covs[j] @ H.T + R).pdf(z) for j in (0, 1)]
    den = 1e-3 + 0.8 * (pred.weights[0] * q[0] + pred.weights[1] * q[1])
    expected_w = [0.2 * pred.weights[0], 0.2 * pred.weights[1]] + [
        0.8 * pred.weights[j] * q[j] / den for j in (0, 1)
    ]
    np.testing.assert_allclose(post.weights, expected_w, rtol=1e-12)
    for j in (0, 1):
        P = pred.covs[j]
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        np.testing.assert_allclose(post.means[2 + j], pred.means[j] + K @ (z - H @ pred.means[j]))
        np.testing.assert_allclose(post.covs[2 + j], (np.eye(4) - K @ H) @ P, atol=1e-12)
        np.testing.assert_allclose(post.means[j], pred.means[j])
        np.testing.assert_allclose(post.covs[j], P)


def test_predict_spawn_and_birth_terms():
    model = vo_ma_model()
    prior = random_mixture(np.random.default_rng(1), 2, 3)
    pred = phd.predict(model, prior)
    assert pred.weights.shape == (2, 3 + 3 * 1 + 2)
    F, Q = model.F, model.Q
    for b in range(2):
        for j in range(3):
            Pj = F @ prior.covs[b, j] @ F.T + Q
            np.testing.assert_allclose(pred.weights[b, j], 0.99 * prior.weights[b, j])
            np.testing.assert_allclose(pred.covs[b, j], Pj, rtol=1e-12)
            np.testing.assert_allclose(pred.weights[b, 3 + j], 0.05 * prior.weights[b, j])
            np.testing.assert_allclose(pred.means[b, 3 + j], prior.means[b, j])
            np.testing.assert_allclose(
                pred.covs[b, 3 + j], prior.covs[b, j] + np.diag([100.0, 100, 400, 400]), rtol=1e-12
            )
        np.testing.assert_allclose(pred.weights[b, 6:], [0.1, 0.1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_update_matches_loop_reference(seed):
    rng = np.random.default_rng(seed)
    model = vo_ma_model()
    B, J, M = 3, 6, 5
    pred, Z, mask, pd = random_scan(rng, B, J, M)
    kappa = np.array([1e-4, 0.0, 3e-2])
    newborn = rng.uniform(size=(B, J)) < 0.3
    post = phd.update(
        model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa, newborn=newborn
    )
    assert post.weights.shape == (B, J * (M + 1))
    for b in range(B):
        w, m, P = loop_update(
            model,
            pred.weights[b],
            pred.means[b],
            pred.covs[b],
            Z[b][mask[b]],
            pd[b],
            kappa[b],
            newborn[b],
        )
        keep = np.concatenate([np.ones(J, bool), np.repeat(mask[b], J)])
        np.testing.assert_allclose(post.weights[b][keep], w, rtol=1e-10, atol=1e-300)
        np.testing.assert_allclose(post.means[b][keep], m, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(post.covs[b][keep], P, rtol=1e-10, atol=1e-9)
        assert np.all(post.weights[b][~keep] == 0.0)


def test_batched_update_equals_separate_single_observer_updates():
    rng = np.random.default_rng(3)
    model = vo_ma_model()
    B, J, M = 20, 10, 7  # B >= 16: the multi-threaded kernel path
    pred = random_mixture(rng, B, J, spread=40.0)
    Z = rng.normal(0.0, 40.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.6
    mask[0] = False  # one observer without measurements
    Z[~mask] = np.nan  # padding may hold anything
    pd = rng.uniform(0.0, 1.0, (B, J))
    kappa = rng.uniform(0.0, 1e-3, B)
    batched = phd.update_and_reduce(
        model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa
    )
    full = phd.update(model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa)
    for b in range(B):
        single = phd.update_and_reduce(
            model, pred[b], Z[b][mask[b]], None, detection_prob=pd[b], clutter_intensity=kappa[b]
        )
        np.testing.assert_allclose(batched.weights[b], single.weights, rtol=1e-12, atol=0)
        np.testing.assert_allclose(batched.means[b], single.means, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(batched.covs[b], single.covs, rtol=1e-12, atol=1e-9)
        single_full = phd.update(
            model, pred[b], Z[b][mask[b]], detection_prob=pd[b], clutter_intensity=kappa[b]
        )
        np.testing.assert_allclose(full.mass[b], single_full.mass, rtol=1e-12)


def test_unexplained_probability_is_one_minus_assigned_weight():
    rng = np.random.default_rng(2)
    model = vo_ma_model()
    pred = random_mixture(rng, 2, 4, spread=20.0)
    Z = rng.normal(0.0, 20.0, (2, 3, 2))
    post = phd.update(model, pred, Z)
    u = phd.unexplained_prob(model, pred, Z)
    assigned = post.weights[:, 4:].reshape(2, 3, 4).sum(-1)
    np.testing.assert_allclose(u, 1.0 - assigned, rtol=1e-10)
    _, u_fused = phd.update_and_reduce(model, pred, Z, return_unexplained=True)
    np.testing.assert_allclose(u_fused, u, rtol=1e-10)
