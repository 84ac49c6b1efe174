"""Tests of rfs_swarm_env.swarm.batch_observers: the batched global sensor and central filters.

``global_scans`` is checked against its measurement model (binomial detections, Gaussian
noise, Poisson clutter uniform over the arena); :class:`BatchCentralPHD` against the single
simulator's :class:`~rfs_swarm_env.swarm.observers.CentralPHDObserver`: the same start, and an
OSPA to the truth equal to the single env's within sampling error.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from helpers import assert_same_padded
from scipy import stats
from swarm_helpers import seeded_streams

import rfs_swarm_env  # noqa: F401  (registers the env ids)
from rfs_swarm_env import BatchSimulator
from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.gm.phd import extract
from rfs_swarm_env.swarm.batch_observers import global_scans
from rfs_swarm_env.swarm.config import make_config
from rfs_swarm_env.swarm.simulator import SwarmSimulator
from rfs_swarm_env.swarm.steering import command_from_action

BOUNDS = (-10.0, 10.0, -5.0, 15.0)


def _scene(n_swarms: int, capacity: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    positions = rng.uniform((-10.0, -5.0), (10.0, 15.0), (n_swarms, capacity, 2))
    alive = rng.random((n_swarms, capacity)) < 0.7
    return positions, alive


def _scan(positions, alive, streams, pd=0.8, sigma=0.1, clutter=3.0):
    return global_scans(
        positions,
        alive,
        streams,
        detection_prob=pd,
        noise_std=sigma,
        clutter_rate=clutter,
        bounds=BOUNDS,
    )


# --------------------------------------------------------------------------- global_scans
def test_global_scans_follow_the_measurement_model() -> None:
    B, C, pd, sigma, lam = 400, 30, 0.8, 0.1, 3.0
    positions, alive = _scene(B, C)
    streams = streams_rng.seed_streams(range(B))
    z, mask, src = _scan(positions, alive, streams, pd, sigma, lam)
    M = z.shape[1]
    assert z.shape == (B, M, 2) and mask.shape == (B, M) and src.shape == (B, M)
    assert mask.dtype == np.bool_ and np.issubdtype(src.dtype, np.integer)
    # padding: no source, zeros
    assert np.all(src[~mask] == -1) and np.all(z[~mask] == 0.0)
    # rows: the detections in id order, then the clutter
    for b in range(0, B, 37):
        s = src[b][mask[b]]
        det = s[s >= 0]
        assert np.all(np.diff(det) > 0) and np.all(alive[b, det])
        assert np.all(s[det.size :] == -1)
        assert np.all(mask[b, : s.size]) and not np.any(mask[b, s.size :])
    # detections ~ Binomial(n_alive, p_d) per swarm
    n = alive.sum(axis=1)
    det = (mask & (src >= 0)).sum(axis=1)
    z_total = (det.sum() - pd * n.sum()) / np.sqrt(n.sum() * pd * (1 - pd))
    assert abs(z_total) < 5
    chi = (det - n * pd) ** 2 / (n * pd * (1 - pd))
    var = np.sum(2.0 + (1.0 - 6.0 * pd * (1 - pd)) / (n * pd * (1 - pd)))
    assert abs(chi.sum() - B) < 5 * np.sqrt(var)
    # clutter counts ~ Poisson(lambda_c)
    clutter = (mask & (src < 0)).sum(axis=1)
    observed = np.bincount(np.minimum(clutter, 8), minlength=9)
    expected = stats.poisson.pmf(np.arange(9), lam)
    expected[-1] = stats.poisson.sf(7, lam)
    assert stats.chisquare(observed, expected * B).pvalue > 1e-4
    # detection noise ~ N(0, sigma^2 I) around the detected agent
    b, j = np.nonzero(mask & (src >= 0))
    e = (z[b, j] - positions[b, src[b, j]]) / sigma
    assert stats.kstest(e.ravel(), "norm").pvalue > 1e-4
    # clutter uniform over the arena rectangle
    b, j = np.nonzero(mask & (src < 0))
    x0, x1, y0, y1 = BOUNDS
    assert stats.kstest(z[b, j, 0], "uniform", args=(x0, x1 - x0)).pvalue > 1e-4
    assert stats.kstest(z[b, j, 1], "uniform", args=(y0, y1 - y0)).pvalue > 1e-4


def test_global_scans_rows_depend_on_their_own_stream_only() -> None:
    B, C = 40, 20
    positions, alive = _scene(B, C, seed=1)
    start, streams = seeded_streams(range(100, 100 + B))
    z, mask, src = _scan(positions, alive, streams)
    assert np.all(np.any(streams != start, axis=1))  # every stream advanced
    rows = [3, 17, 39]
    sub = start[rows].copy()
    z2, mask2, src2 = _scan(positions[rows], alive[rows], sub)
    assert_same_padded((mask[rows], src[rows], z[rows]), (mask2, src2, z2))
    np.testing.assert_array_equal(streams[rows], sub)
    # the same seed in another batch gives the same scan; another seed another scan
    other = streams_rng.seed_streams([5, 100 + 17, 6])
    z3, mask3, _ = _scan(positions[rows], alive[rows], other)
    np.testing.assert_array_equal(z3[1][mask3[1]], z[17][mask[17]])
    assert not np.array_equal(z3[0][mask3[0]][:3], z[3][mask[3]][:3])


def test_global_scans_limits() -> None:
    B, C = 5, 12
    positions, alive = _scene(B, C, seed=2)
    alive[2] = False  # an empty swarm
    streams = streams_rng.seed_streams(range(B))
    z, mask, src = _scan(positions, alive, streams, pd=1.0, sigma=0.1, clutter=0.0)
    np.testing.assert_array_equal(mask.sum(axis=1), alive.sum(axis=1))  # every agent once
    for b in range(B):
        np.testing.assert_array_equal(src[b][mask[b]], np.flatnonzero(alive[b]))
    z, mask, src = _scan(positions, alive, streams, pd=0.0, sigma=0.1, clutter=0.0)
    assert z.shape == (B, 0, 2) and mask.shape == (B, 0) and src.shape == (B, 0)


# --------------------------------------------------------------------------- the central filter
def test_central_filters_start_as_the_single_observer() -> None:
    cfg = make_config("default", n_agents=30, birth={"rate": 0.5})
    x0 = np.random.default_rng(3).normal(0.0, 3.0, (30, 4))
    batch = BatchSimulator(cfg, 3)
    batch.reset(seeds=[0, 1, 2], options={"initial_states": x0})
    single = SwarmSimulator(cfg)
    single.reset(np.random.default_rng(0), options={"initial_states": x0})
    mine, theirs = batch.central.intensity, single.central_intensity
    J = cfg.observer.max_components
    assert mine.weights.shape == (3, J) and theirs.weights.shape == (J,)
    for b in range(3):
        np.testing.assert_array_equal(mine.weights[b], theirs.weights)
        np.testing.assert_array_equal(mine.means[b], theirs.means)
        np.testing.assert_array_equal(
            mine.covs[b][theirs.weights > 0], theirs.covs[theirs.weights > 0]
        )
        for a, s in ((batch.group_estimate, single.group_estimate),):
            np.testing.assert_allclose(a.weights[b], s.weights, atol=1e-12)
            np.testing.assert_allclose(a.means[b], s.means, atol=1e-12)
            np.testing.assert_allclose(a.covs[b], s.covs, atol=1e-12)
        np.testing.assert_allclose(batch.group_radii[b], single.group_radii, atol=1e-12)
    assert mine.weights[0].sum() == pytest.approx(30.0)
    # a masked reset restarts only its filter
    for _ in range(3):
        batch.step(group_command=np.zeros((3, 4, 4)))
    w = batch.central.intensity.weights.copy()
    batch.reset(mask=np.array([False, False, True]))
    np.testing.assert_array_equal(batch.central.intensity.weights[:2], w[:2])
    np.testing.assert_array_equal(batch.central.intensity.weights[2], theirs.weights)


def _ospa_rows(sim: BatchSimulator) -> np.ndarray:
    obs = sim.config.observer
    est, mask = extract(sim.central.intensity, obs.extract_threshold)
    return np.array(
        [
            ospa(
                sim.states[b, sim.alive[b], :2],
                est[b][mask[b]][:, :2],
                obs.ospa_cutoff,
                obs.ospa_order,
            )
            for b in range(sim.n_swarms)
        ]
    )


def test_central_ospa_and_count_match_the_single_env() -> None:
    # a constant command with nonzero acceleration and gains: the known-input prediction matters
    kwargs = {"n_agents": 30, "observer": {"mode": "central", "diagnostics_every": 1}}
    cfg = make_config("default", **kwargs)
    action = np.tile(np.array([0.3, -0.2, 0.0, -0.5], dtype=np.float32), (cfg.n_groups, 1))
    B, T = 16, 15
    sim = BatchSimulator(cfg, B)
    sim.reset(seeds=list(range(500, 500 + B)))
    command = np.broadcast_to(command_from_action(action, cfg), (B, cfg.n_groups, 4))
    batch_ospa, batch_count = [], []
    for _ in range(T):
        _, _, info = sim.step(group_command=command)
        batch_ospa.append(_ospa_rows(sim))
        batch_count.append(np.abs(info["expected_count"] - info["n_alive"]))
        np.testing.assert_allclose(info["expected_count"], sim.central.intensity.weights.sum(-1))
    single_ospa, single_count = [], []
    for i in range(B):
        env = gym.make("RFSSwarm-v0", **kwargs)
        env.reset(seed=i)
        o, c = [], []
        for _ in range(T):
            *_, info = env.step(action)
            assert info["ospa_step"] == info["step"]
            o.append(info["ospa"])
            c.append(abs(info["expected_count"] - info["n_alive"]))
        single_ospa.append(o)
        single_count.append(c)
        env.close()
    # per env the mean over the episode; then the two samples of B envs
    for mine, theirs in (
        (np.mean(batch_ospa, axis=0), np.mean(single_ospa, axis=1)),
        (np.mean(batch_count, axis=0), np.mean(single_count, axis=1)),
    ):
        se = np.sqrt(mine.var(ddof=1) / B + theirs.var(ddof=1) / B)
        assert abs(mine.mean() - theirs.mean()) < 4 * se + 1e-12
    # the bound the single observer achieves here: well inside the 1 m cut-off
    assert np.mean(batch_ospa) < 0.3 and np.mean(single_ospa) < 0.3
