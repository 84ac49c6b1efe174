"""Tests of rfs_swarm_env.swarm.batch_agents: the batched agent sensors and per-agent filters.

``agent_scans`` is checked against its measurement model (binomial detections over the pairs
found by brute force, Gaussian noise, Poisson clutter uniform over each sensing disc, no self
or cross-swarm detection); its independence of the batch bit for bit; :class:`BatchAgentPHD`
for masked resets and against the single simulator's
:class:`~rfs_swarm_env.swarm.observers.AgentPHDObservers` in law (per-agent OSPA and counts).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_same_padded
from scipy import stats
from swarm_helpers import seeded_streams

from rfs_swarm_env import BatchSimulator
from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env.gm.phd import compact_births, extract
from rfs_swarm_env.swarm.batch_agents import BatchAgentPHD, agent_scans
from rfs_swarm_env.swarm.config import make_config
from rfs_swarm_env.swarm.observers import disc_ospa
from rfs_swarm_env.swarm.simulator import SwarmSimulator

R = 2.0


def _scene(n_swarms: int, capacity: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Every swarm in the same 8 m x 8 m box (cross-swarm pairs would abound)."""
    rng = np.random.default_rng(seed)
    states = np.zeros((n_swarms, capacity, 4))
    states[..., :2] = rng.uniform(-4.0, 4.0, (n_swarms, capacity, 2))
    states[..., 2:] = rng.normal(0.0, 1.0, (n_swarms, capacity, 2))
    alive = rng.random((n_swarms, capacity)) < 0.75
    return states, alive


def _scan(states, alive, streams, pd=0.7, sigma=0.1, clutter=2.0, swarms=None):
    return agent_scans(
        states,
        alive,
        streams,
        detection_prob=pd,
        noise_std=sigma,
        sensing_range=R,
        clutter_rate=clutter,
        swarms=swarms,
    )


def _brute_pairs(states: np.ndarray, alive: np.ndarray) -> set[tuple[int, int, int]]:
    """Every (swarm, observer id, target id) of one swarm within R, observer != target."""
    out = set()
    for b in range(alive.shape[0]):
        ids = np.flatnonzero(alive[b])
        p = states[b, ids, :2]
        d2 = np.sum((p[:, None] - p[None]) ** 2, axis=-1)
        for i, j in zip(*np.nonzero((d2 <= R * R) & ~np.eye(ids.size, dtype=bool)), strict=True):
            out.add((b, int(ids[i]), int(ids[j])))
    return out


# --------------------------------------------------------------------------- agent_scans
def test_agent_scans_follow_the_measurement_model() -> None:
    B, C, pd, sigma, lam = 150, 30, 0.7, 0.1, 2.0
    states, alive = _scene(B, C)
    streams = streams_rng.seed_streams(range(B))
    scan, sb, si = _scan(states, alive, streams, pd, sigma, lam)
    z, mask, src = scan.measurements, scan.mask, scan.source
    n, M = mask.shape
    assert z.shape == (n, M, 2) and src.shape == (n, M)
    assert scan.clutter_intensity == pytest.approx(lam / (np.pi * R * R))
    # the sensors: every alive agent, in (swarm, id) order
    b0, i0 = np.nonzero(alive)
    np.testing.assert_array_equal(sb, b0)
    np.testing.assert_array_equal(si, i0)
    assert np.all(src[~mask] == -1) and np.all(z[~mask] == 0.0)
    # detections: pairs of one swarm within range (no self, no dead, no cross-swarm), each once
    k, j = np.nonzero(mask & (src >= 0))
    found = list(zip(sb[k].tolist(), si[k].tolist(), src[k, j].tolist(), strict=True))
    pairs = _brute_pairs(states, alive)
    assert set(found) <= pairs and len(set(found)) == len(found)
    assert np.all(src[k, j] != si[k]) and np.all(alive[sb[k], src[k, j]])
    # per row: the detections in target-id order, then the clutter
    for row in range(0, n, 97):
        s = src[row][mask[row]]
        det = s[s >= 0]
        assert np.all(np.diff(det) > 0) and np.all(s[det.size :] == -1)
    # detections ~ Binomial(pairs, p_d)
    total = len(pairs)
    assert total > 10_000
    assert abs(len(found) - pd * total) < 5 * np.sqrt(total * pd * (1 - pd))
    # the noise N(0, sigma^2 I) around the detected agent of the sensor's own swarm
    e = (z[k, j] - states[sb[k], src[k, j], :2]) / sigma
    assert stats.kstest(e.ravel(), "norm").pvalue > 1e-4
    # clutter counts per sensor ~ Poisson(lambda_c)
    counts = (mask & (src < 0)).sum(axis=1)
    observed = np.bincount(np.minimum(counts, 7), minlength=8)
    expected = stats.poisson.pmf(np.arange(8), lam)
    expected[-1] = stats.poisson.sf(6, lam)
    assert stats.chisquare(observed, expected * n).pvalue > 1e-4
    # clutter uniform over the disc: (d / r)^2 ~ U(0, 1), angle ~ U(-pi, pi)
    k, j = np.nonzero(mask & (src < 0))
    off = z[k, j] - states[sb[k], si[k], :2]
    assert stats.kstest(np.sum(off**2, axis=1) / R**2, "uniform").pvalue > 1e-4
    assert (
        stats.kstest(np.arctan2(off[:, 1], off[:, 0]), "uniform", (-np.pi, 2 * np.pi)).pvalue > 1e-4
    )


def test_agent_scans_limits() -> None:
    B, C = 4, 20
    states, alive = _scene(B, C, seed=3)
    alive[1] = False  # an extinct swarm
    alive[2] = False
    alive[2, 5] = True  # a lone agent
    streams = streams_rng.seed_streams(range(B))
    start = streams.copy()
    scan, sb, si = _scan(states, alive, streams, pd=1.0, clutter=0.0)
    pairs = _brute_pairs(states, alive)
    k, j = np.nonzero(scan.mask)
    assert (
        set(zip(sb[k].tolist(), si[k].tolist(), scan.source[k, j].tolist(), strict=True)) == pairs
    )
    assert not np.any(scan.mask[(sb == 2)])  # a lone agent sees nothing
    np.testing.assert_array_equal(streams[1], start[1])  # no agent, no draw
    scan, sb, si = _scan(states, alive, streams, pd=0.0, clutter=0.0)
    assert scan.mask.shape == (alive.sum(), 0)
    none = np.zeros((B, C), dtype=bool)
    scan, sb, si = _scan(states, none, streams)
    assert scan.measurements.shape == (0, 0, 2) and sb.size == 0
    with pytest.raises(ValueError, match="sensing_range"):
        agent_scans(
            states, alive, streams, detection_prob=0.5, noise_std=0.1, sensing_range=0.0,
            clutter_rate=1.0,
        )  # fmt: skip
    with pytest.raises(ValueError, match="swarms"):
        _scan(states, alive, streams, swarms=np.ones(B + 1, dtype=bool))


def _padded(scan, rows=slice(None)) -> tuple[np.ndarray, ...]:
    """The rows ``rows`` of a scan as ``(mask, source, measurements)``."""
    return scan.mask[rows], scan.source[rows], scan.measurements[rows]


def test_a_swarm_scans_the_same_alone_as_inside_a_batch() -> None:
    B, C = 12, 40
    states, alive = _scene(B, C, seed=4)
    start, streams = seeded_streams(range(50, 50 + B))
    scan, sb, _ = _scan(states, alive, streams)
    for b in (0, 5, 11):
        alone = start[b : b + 1].copy()
        one, sb1, si1 = _scan(states[b : b + 1], alive[b : b + 1], alone)
        rows = sb == b
        np.testing.assert_array_equal(si1, np.flatnonzero(alive[b]))
        assert np.all(sb1 == 0)
        assert_same_padded(_padded(scan, rows), _padded(one))
        np.testing.assert_array_equal(alone[0], streams[b])
    # a masked scan: the same rows, and the other streams untouched
    masked = start.copy()
    chosen = np.zeros(B, dtype=bool)
    chosen[[2, 7]] = True
    part, sbp, _ = _scan(states, alive, masked, swarms=chosen)
    np.testing.assert_array_equal(np.unique(sbp), [2, 7])
    rows = np.isin(sb, [2, 7])
    assert_same_padded(_padded(scan, rows), _padded(part))
    np.testing.assert_array_equal(masked[chosen], streams[chosen])
    np.testing.assert_array_equal(masked[~chosen], start[~chosen])
    # another seed, another scan
    other = streams_rng.seed_streams([999])
    diff, _, _ = _scan(states[5:6], alive[5:6], other)
    assert not np.array_equal(
        diff.measurements[diff.mask], scan.measurements[sb == 5][scan.mask[sb == 5]]
    )


# --------------------------------------------------------------------------- the filters
def _config(**kw):
    return make_config("default", n_agents=30, observer={"mode": "none"}, **kw)


def _run(cfg, seeds, steps, accel=0.3):
    sim = BatchSimulator(cfg, len(seeds))
    sim.reset(seeds=list(seeds))
    obs = BatchAgentPHD(cfg, len(seeds))
    obs.reset(sim, np.arange(len(seeds)))
    a = np.full((len(seeds), cfg.n_groups, 2), accel)
    for _ in range(steps):
        sim.step(group_accel=a)
        obs.observe(sim)
    return sim, obs


def _same_rows(a, ra, b, rb) -> None:
    for name in ("weights", "means", "covs"):
        np.testing.assert_array_equal(getattr(a, name)[ra], getattr(b, name)[rb])


def test_a_swarm_filters_the_same_alone_as_inside_a_batch() -> None:
    cfg = _config(birth={"rate": 0.5})
    C = cfg.max_agents
    sim, obs = _run(cfg, [10, 11, 12, 13], 4)
    one, alone = _run(cfg, [12], 4)
    np.testing.assert_array_equal(sim.alive[2], one.alive[0])
    np.testing.assert_array_equal(sim.streams[2], one.streams[0])
    assert obs.intensity.weights.shape == (4 * C, cfg.observer.per_agent_max_components)
    _same_rows(obs.intensity, slice(2 * C, 3 * C), alone.intensity, slice(0, C))
    _same_rows(obs.swarm_intensity(2), slice(None), alone.swarm_intensity(0), slice(None))
    rows = obs.rows(2, np.arange(C))
    # the pending births, up to zero-weight padding (compacted alike)
    births = compact_births(obs.filter.births(rows), 0.0)
    assert np.any(births.weights > 0)
    births_alone = compact_births(alone.filter.births(np.arange(C)), 0.0)
    _same_rows(births, slice(None), births_alone, slice(None))
    # filters of alive ids only; the scan's rows are the alive agents of every swarm
    assert np.any(obs.intensity.weights[rows[sim.alive[2]]] > 0)
    assert not np.any(obs.intensity.weights[rows[~sim.alive[2]]])
    b, i = np.nonzero(sim.alive)
    np.testing.assert_array_equal(obs.last_swarm, b)
    np.testing.assert_array_equal(obs.last_agent, i)


def test_a_masked_reset_leaves_the_other_swarms_filters_untouched() -> None:
    cfg = _config()
    C = cfg.max_agents
    sim, obs = _run(cfg, [20, 21], 3)
    ref, ref_obs = _run(cfg, [20, 21], 3)
    mask = np.array([True, False])
    sim.reset(seeds=[7, None], mask=mask)
    obs.reset(sim, np.flatnonzero(mask))
    other = np.arange(C, 2 * C)
    _same_rows(obs.intensity, other, ref_obs.intensity, other)
    mine = compact_births(obs.filter.births(other), 0.0)
    theirs = compact_births(ref_obs.filter.births(other), 0.0)
    assert np.any(theirs.weights > 0)  # swarm 1 has pending births to keep
    _same_rows(mine, slice(None), theirs, slice(None))
    # the reset swarm starts as a fresh one from the same seed
    fresh, fresh_obs = _run(cfg, [7, 21], 0)
    _same_rows(obs.intensity, slice(0, C), fresh_obs.intensity, slice(0, C))
    np.testing.assert_array_equal(sim.streams[0], fresh.streams[0])
    # and both run on: swarm 1 used its kept births as the un-reset run does
    a = np.full((2, cfg.n_groups, 2), 0.3)
    for s, o in ((sim, obs), (ref, ref_obs)):
        s.step(group_accel=a)
        o.observe(s)
    _same_rows(obs.intensity, other, ref_obs.intensity, other)


# --------------------------------------------------------------------------- in law vs single
def _per_agent(cfg, states, alive, intensity, k):
    """Mean OSPA (disc of radius r) and mean expected minus true neighbour count of the lowest
    ``k`` alive ids' filters, as AgentPHDObservers.diagnostics evaluates them."""
    obs, r = cfg.observer, cfg.sensing.sensing_range
    ids = np.flatnonzero(alive)[:k]
    pos = states[alive, :2]
    est, mask = extract(intensity[ids], obs.extract_threshold)
    o, c = [], []
    for row, i in enumerate(ids):
        me = states[i, :2]
        truth = pos[np.sum((pos - me) ** 2, axis=1) <= r * r]
        truth = truth[np.any(truth != me, axis=1)]
        o.append(disc_ospa(truth, est[row][mask[row]][:, :2], me, r, obs))
        c.append(intensity.weights[i].sum() - truth.shape[0])
    return np.mean(o), np.mean(c)


def test_per_agent_ospa_and_counts_match_the_single_observers() -> None:
    cfg = make_config("default", n_agents=30, observer={"mode": "per_agent"})
    batch_cfg = make_config("default", n_agents=30, observer={"mode": "none"})
    B, T, k = 16, 12, 8
    a = np.full((cfg.n_groups, 2), 0.3)
    sim = BatchSimulator(batch_cfg, B)
    sim.reset(seeds=list(range(300, 300 + B)))
    obs = BatchAgentPHD(batch_cfg, B)
    obs.reset(sim, np.arange(B))
    C = sim.capacity
    mine = np.zeros((B, T, 3))
    for t in range(T):
        sim.step(group_accel=np.broadcast_to(a, (B,) + a.shape))
        obs.observe(sim)
        for b in range(B):
            mine[b, t, :2] = _per_agent(cfg, sim.states[b], sim.alive[b], obs.swarm_intensity(b), k)
            mine[b, t, 2] = obs.last_scan.mask[obs.last_swarm == b].sum() / sim.n_alive[b]
    theirs = np.zeros((B, T, 3))
    for b in range(B):
        single = SwarmSimulator(cfg)
        single.reset(np.random.default_rng(b))
        assert single.capacity == C
        for t in range(T):
            single.step(group_accel=a)
            theirs[b, t, :2] = _per_agent(
                cfg, single.states, single.alive, single.agent_intensity, k
            )
            theirs[b, t, 2] = single.last_agent_scan.counts.mean()
    # OSPA, expected - true count, measurements per scan: per env the mean over the episode,
    # then the two samples of B envs
    for q in range(3):
        x, y = mine[:, :, q].mean(axis=1), theirs[:, :, q].mean(axis=1)
        se = np.sqrt(x.var(ddof=1) / B + y.var(ddof=1) / B)
        assert abs(x.mean() - y.mean()) < 4 * se + 1e-12, (q, x.mean(), y.mean(), se)
    # the filters track: OSPA well inside the cut-off, counts within one neighbour
    assert mine[:, 3:, 0].mean() < 0.5 * cfg.observer.ospa_cutoff
    assert abs(mine[:, 3:, 1].mean()) < 1.0
