"""Tests of the per-agent observation layout (rfs_swarm_env.envs.agent_observation)."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.envs.agent_observation import AgentObservationLayout
from rfs_swarm_env.gm.mixture import GaussianMixture


def layout(j=3, t=2, k=2):
    return AgentObservationLayout(
        n_groups=k, n_components=j, n_targets=t, arena=(-10.0, 10.0, -10.0, 10.0),
        max_speed=3.0, max_weight=50.0, t_max=20.0,
    )  # fmt: skip


def spd(rng, n):
    L = rng.normal(0.0, 0.3, (n, 4, 4))
    return L @ np.swapaxes(L, -1, -2) + 0.1 * np.eye(4)


def test_sizes_and_slices_cover_the_vector():
    lay = layout()
    assert lay.size == 5 + 2 + 15 * (3 + 2)
    covered = np.zeros(lay.size, dtype=int)
    for s in lay.slices().values():
        covered[s] += 1
    np.testing.assert_array_equal(covered, 1)
    assert lay.low.shape == lay.high.shape == (lay.size,)
    assert np.all(np.isfinite(lay.low)) and np.all(lay.low <= lay.high)
    assert "component_weights" in lay.table()


def test_encode_decode_roundtrip_sort_rule_and_padding():
    rng = np.random.default_rng(0)
    lay = layout(j=3)
    x = np.array([[1.0, -2.0, 0.5, 0.0], [0.0, 0.0, 0.0, 0.0]])
    # agent 0: 5 components, two tied weights (0.9): the nearer one comes first
    w = np.array([[0.2, 0.9, 0.0, 0.9, 1.7], [0.6, 0.0, 0.0, 0.0, 0.0]])
    m = rng.normal(0.0, 2.0, (2, 5, 4))
    m[0, 1, :2] = x[0, :2] + [3.0, 0.0]  # far
    m[0, 3, :2] = x[0, :2] + [0.5, 0.0]  # near
    P = spd(rng, 10).reshape(2, 5, 4, 4)
    est = GaussianMixture(w, m, P)
    tg = GaussianMixture(np.array([1.0, 2.0]), rng.normal(0, 2, (2, 4)), spd(rng, 2))
    obs = lay.encode_batch(x, np.array([1, -1]), est, tg, 3.5)
    assert obs.dtype == np.float32 and obs.shape == (2, lay.size)
    assert np.all(obs >= lay.low) and np.all(obs <= lay.high)
    d0 = lay.decode(obs[0])
    assert d0.group == 1 and d0.time == pytest.approx(3.5)
    np.testing.assert_allclose(d0.state, x[0], atol=1e-6)
    order = [4, 3, 1]  # 1.7, then the tie 0.9 (near, far)
    np.testing.assert_allclose(d0.estimate.weights, w[0, order], rtol=1e-6)
    np.testing.assert_allclose(d0.estimate.means, m[0, order], atol=1e-5)
    np.testing.assert_allclose(d0.estimate.covs, P[0, order], atol=1e-5)
    np.testing.assert_allclose(d0.targets.means, tg.means, atol=1e-5)
    np.testing.assert_allclose(d0.targets.covs, tg.covs, atol=1e-5)
    # agent 1: one live component, two zero-weight padding slots with all entries 0
    d1 = lay.decode(obs[1])
    assert d1.group == -1
    np.testing.assert_allclose(d1.estimate.weights, [0.6, 0.0, 0.0], rtol=1e-6)
    sl = lay.slices()
    means = obs[1, sl["component_means"]].reshape(3, 4)
    chol = obs[1, sl["component_chol"]].reshape(3, 10)
    assert np.all(means[1:] == 0) and np.all(chol[1:] == 0)


def test_fewer_filter_slots_than_observed_components():
    lay = layout(j=4)
    est = GaussianMixture(
        np.array([[0.7, 0.3]]), np.zeros((1, 2, 4)), np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    )
    tg = GaussianMixture(np.ones(2), np.zeros((2, 4)), np.broadcast_to(np.eye(4), (2, 4, 4)).copy())
    obs = lay.encode_batch(np.zeros((1, 4)), np.array([0]), est, tg, 0.0)
    np.testing.assert_allclose(lay.decode(obs[0]).estimate.weights, [0.7, 0.3, 0, 0], rtol=1e-6)


def test_values_outside_bounds_are_clipped_and_bad_input_raises():
    lay = layout(j=1, t=1)
    est = GaussianMixture(
        np.array([[100.0]]),
        np.full((1, 1, 4), 1e3),
        np.broadcast_to(np.eye(4), (1, 1, 4, 4)).copy(),
    )
    tg = GaussianMixture(np.ones(1), np.zeros((1, 4)), np.eye(4)[None])
    obs = lay.encode_batch(np.array([[50.0, 0.0, 9.0, 0.0]]), np.array([0]), est, tg, 99.0)
    assert np.all(obs >= lay.low) and np.all(obs <= lay.high)
    assert obs[0, 0] == 10.0 and obs[0, 2] == 3.0 and obs[0, -1] == 20.0
    with pytest.raises(ValueError, match="shape"):
        lay.decode(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        lay.unpack(np.full((1, lay.size), np.nan))
    with pytest.raises(ValueError, match="n_components"):
        layout(j=0)
    big = GaussianMixture(
        np.ones(3), np.zeros((3, 4)), np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    )
    with pytest.raises(ValueError, match="targets has 3"):
        lay.encode_batch(np.zeros((1, 4)), np.array([0]), est, big, 0.0)


@pytest.mark.parametrize("jmax", [2, 6, 12])
def test_compiled_encoder_matches_numpy_reference(jmax):
    rng = np.random.default_rng(jmax)
    lay = layout(j=5, t=2, k=3)
    n = 30
    x = rng.normal(0.0, 3.0, (n, 4))
    w = np.round(rng.uniform(0.0, 2.0, (n, jmax)), 1)  # many exact ties
    w[rng.random((n, jmax)) < 0.3] = 0.0
    m = rng.normal(0.0, 3.0, (n, jmax, 4))
    P = spd(rng, n * jmax).reshape(n, jmax, 4, 4)
    est = GaussianMixture(w, m, P)
    tg = GaussianMixture(np.ones(2), np.zeros((2, 4)), spd(rng, 2))
    obs = lay.encode_batch(x, rng.integers(0, 3, n), est, tg, 1.0)
    # reference: stable lexsort selection, numpy gathers and Cholesky
    idx = lay.select_components(est, x[:, :2])
    sl = lay.slices()
    for a in range(n):
        for s in range(lay.n_components):
            i = idx[a, s]
            wi = w[a, i] if i >= 0 else 0.0
            got_w = obs[a, sl["component_weights"]][s]
            got_m = obs[a, sl["component_means"]].reshape(-1, 4)[s]
            got_L = obs[a, sl["component_chol"]].reshape(-1, 10)[s]
            assert got_w == pytest.approx(wi, rel=1e-6)
            if wi > 0:
                bound = np.array([20.0, 20.0, 6.0, 6.0])
                np.testing.assert_allclose(got_m, np.clip(m[a, i] - x[a], -bound, bound), atol=1e-5)
                L = np.linalg.cholesky(P[a, i])[np.tril_indices(4)]
                np.testing.assert_allclose(got_L, L, atol=1e-5)
            else:
                assert np.all(got_m == 0) and np.all(got_L == 0)


def test_encode_batch_with_one_formation_and_time_per_agent():
    rng = np.random.default_rng(3)
    lay = layout(j=3, t=2)
    x = rng.normal(size=(4, 4))
    est = GaussianMixture(
        rng.uniform(0, 2, (4, 5)), rng.normal(size=(4, 5, 4)), spd(rng, 20).reshape(4, 5, 4, 4)
    )
    tg = GaussianMixture(
        rng.uniform(1, 2, (2, 2)), rng.normal(size=(2, 2, 4)), spd(rng, 4).reshape(2, 2, 4, 4)
    )
    swarm = np.array([0, 1, 1, 0])
    times = np.array([1.0, 2.5, 2.5, 1.0])
    got = lay.encode_batch(x, np.array([0, 1, -1, 1]), est, tg[swarm], times)
    for i in range(4):
        b = swarm[i]
        ref = lay.encode_batch(
            x[i : i + 1], np.array([[0, 1, -1, 1][i]]), est[i : i + 1], tg[b], times[i]
        )
        np.testing.assert_array_equal(got[i], ref[0])
