"""Tests of rfs_swarm_env.swarm.reward: cost mixtures and the reward's divergence terms."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.divergence import divergence
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.reward import (
    cost_mixtures,
    local_divergence,
    reward_divergence,
    reward_divergence_batch,
    scale_targets,
)


@pytest.mark.parametrize("name", ["l2", "cauchy_schwarz", "l2_quadratic", "l2_softmin"])
@pytest.mark.parametrize("dims", ["position", "state"])
def test_reward_divergence_equals_divergence_module(name: str, dims: str) -> None:
    rng = np.random.default_rng(2)
    cfg = SwarmConfig().replace(
        reward={"divergence": name, "dims": dims, "quadratic_weight": 0.7, "attraction_weight": 0.3}
    )
    A = rng.normal(size=(4, 4, 4)) * 0.5
    f = GaussianMixture(
        rng.uniform(1, 30, 4),
        rng.normal(size=(4, 4)) * 2,
        A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(4),
    )
    g = GaussianMixture(
        rng.uniform(1, 30, 3),
        rng.normal(size=(3, 4)) * 2,
        np.broadcast_to(0.3 * np.eye(4), (3, 4, 4)).copy(),
    )
    kw = {"quadratic_weight": 0.7} if name == "l2_quadratic" else {}
    kw = {"attraction_weight": 0.3} if name == "l2_softmin" else kw
    ref = divergence(name, f, g, dims=(0, 1) if dims == "position" else None, **kw)
    assert reward_divergence(f, g, cfg) == pytest.approx(float(ref), rel=1e-10, abs=1e-10)


@pytest.mark.parametrize("name", ["l2", "cauchy_schwarz", "l2_quadratic", "l2_softmin"])
def test_reward_divergence_batch_equals_row_by_row(name: str) -> None:

    rng = np.random.default_rng(5)
    cfg = SwarmConfig().replace(reward={"divergence": name, "attraction_weight": 0.3})
    A = rng.normal(size=(3, 4, 4, 4)) * 0.5
    f = GaussianMixture(
        rng.uniform(1, 30, (3, 4)),
        rng.normal(size=(3, 4, 4)) * 2,
        A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(4),
    )
    f.weights[2] = 0.0  # an extinct row
    g = GaussianMixture(
        rng.uniform(1, 30, 3),
        rng.normal(size=(3, 4)) * 2,
        np.broadcast_to(0.3 * np.eye(4), (3, 4, 4)).copy(),
    )
    got = reward_divergence_batch(f, g, cfg)
    ref = [reward_divergence(f[b], g, cfg) for b in range(3)]
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
    # one formation per row (other weights in each)
    gb = GaussianMixture(
        rng.uniform(1, 30, (3, 3)),
        np.broadcast_to(g.means, (3, 3, 4)),
        np.broadcast_to(g.covs, (3, 3, 4, 4)),
    )
    got = reward_divergence_batch(f, gb, cfg)
    ref = [reward_divergence(f[b], gb[b], cfg) for b in range(3)]
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
    # the batched kernel call (the batched simulator's) is the unbatched kernel row by row
    np.testing.assert_array_equal(reward_divergence(f, gb, cfg), ref)


@pytest.mark.parametrize("threaded", [False, True])
def test_batched_reward_divergence_threaded_equals_serial(threaded: bool) -> None:
    from rfs_swarm_env._kernels import threads

    rng = np.random.default_rng(8)
    cfg = SwarmConfig()
    n = 200  # several chunks of the threaded kernel
    A = rng.normal(size=(n, 4, 4, 4)) * 0.5
    f = GaussianMixture(
        rng.uniform(0, 30, (n, 4)) * (rng.random((n, 4)) < 0.8),  # some absent groups
        rng.normal(size=(n, 4, 4)) * 2,
        A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(4),
    )
    g = GaussianMixture(
        np.ones((n, 3)), rng.normal(size=(n, 3, 4)), np.broadcast_to(0.3 * np.eye(4), (n, 3, 4, 4))
    )
    previous = threads.set_policy(0 if threaded else None)
    try:
        got = reward_divergence(f, g, cfg)
    finally:
        threads.set_policy(previous)
    np.testing.assert_array_equal(got, [reward_divergence(f[b], g[b], cfg) for b in range(n)])


def _groups() -> tuple[GaussianMixture, GaussianMixture]:
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 4, 4))
    f = GaussianMixture(
        np.array([10.0, 0.3, 0.0]), rng.normal(size=(3, 4)), A @ np.swapaxes(A, -1, -2) + np.eye(4)
    )
    g = GaussianMixture(np.ones(2), rng.normal(size=(2, 4)), np.broadcast_to(np.eye(4), (2, 4, 4)))
    return f, g


def test_cost_mixtures_unit_weights_count_existing_groups_only() -> None:
    f, g = _groups()
    fu, gu = cost_mixtures(f, g, weight_mode="unit")
    np.testing.assert_array_equal(fu.weights, [1.0, 0.0, 0.0])  # 0.3 expected agents: no group
    np.testing.assert_array_equal(gu.weights, g.weights)


def test_cost_mixtures_counts_rescale_the_targets() -> None:
    f, g = _groups()
    _, gc = cost_mixtures(f, g)
    assert gc.weights.sum() == pytest.approx(f.weights.sum())
    _, g7 = cost_mixtures(f, g, target_mass=7)
    np.testing.assert_allclose(g7.weights, [3.5, 3.5])
    batch = scale_targets(g, np.array([2.0, 4.0]))
    np.testing.assert_allclose(batch.weights, [[1.0, 1.0], [2.0, 2.0]])


def test_component_var_replaces_the_position_block_and_zeroes_the_cross_blocks() -> None:
    f, g = _groups()
    fv, gv = cost_mixtures(f, g, component_var=0.25)
    for mix, ref in ((fv, f), (gv, g)):
        np.testing.assert_array_equal(
            mix.covs[:, :2, :2], np.broadcast_to(0.25 * np.eye(2), (len(mix.weights), 2, 2))
        )
        assert np.all(mix.covs[:, :2, 2:] == 0) and np.all(mix.covs[:, 2:, :2] == 0)
        np.testing.assert_array_equal(mix.covs[:, 2:, 2:], ref.covs[:, 2:, 2:])
        np.linalg.cholesky(mix.covs)  # positive definite


def test_cost_mixtures_rejects_an_unknown_weight_mode() -> None:
    f, g = _groups()
    with pytest.raises(ValueError, match="weight_mode"):
        cost_mixtures(f, g, weight_mode="equal")


def test_local_divergence_of_an_empty_estimate_is_the_agent_alone() -> None:
    cfg = SwarmConfig()
    _, g = _groups()
    empty = GaussianMixture(
        np.zeros((2, 1)), np.zeros((2, 1, 4)), np.broadcast_to(np.eye(4), (2, 1, 4, 4))
    )
    own = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]])
    got = local_divergence(empty, own, g, cfg)
    for a in range(2):
        f = GaussianMixture(np.ones(1), own[a : a + 1], np.diag([0.01] * 4)[None])
        f, gg = cost_mixtures(f, g)
        assert got[a] == pytest.approx(reward_divergence(f, gg, cfg), rel=1e-10)


def test_difference_divergence_of_several_swarms_is_each_swarms() -> None:
    from rfs_swarm_env.swarm.groups import moment_match
    from rfs_swarm_env.swarm.reward import difference_divergence

    rng = np.random.default_rng(13)
    cfg = SwarmConfig()
    B, n, K = 2, 12, 4
    labels = rng.integers(0, K, (B, n))
    x = rng.normal(scale=3.0, size=(B, n, 4))
    groups = moment_match(labels, x, K, floor=cfg.groups.cov_floor)
    tg = GaussianMixture(
        rng.uniform(1, 2, (B, 3)),
        rng.normal(size=(B, 3, 4)),
        np.broadcast_to(np.eye(4), (B, 3, 4, 4)),
    )
    d_full = np.array([5.0, 7.0])
    rows = np.repeat(np.arange(B), n)
    got = difference_divergence(
        groups, labels.reshape(-1), x.reshape(-1, 4), tg, d_full, cfg, rows=rows
    )
    for b in range(B):
        ref = difference_divergence(groups[b], labels[b], x[b], tg[b], d_full[b], cfg)
        np.testing.assert_array_equal(got[b * n : (b + 1) * n], ref)


def test_target_mass_counts_the_alive_agents_or_the_initial_number() -> None:
    from rfs_swarm_env.swarm.reward import target_mass

    cfg = SwarmConfig().replace(n_agents=30)
    assert target_mass(12, cfg) == 12 and isinstance(target_mass(12, cfg), int)
    assert target_mass(0, cfg) == 30
    np.testing.assert_array_equal(target_mass(np.array([5, 0, 1]), cfg), [5, 30, 1])
    one = SwarmConfig().replace(n_agents=1, groups={"n_groups": 1})
    assert target_mass(0, one) == 1
