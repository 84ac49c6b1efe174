"""Tests of rfs_swarm_env.swarm.batch: the batched simulator follows the single simulator's law.

Where no randomness is involved (no actuation noise, births, deaths or sensing) one swarm of the
batch is compared with :class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator` step by step;
where it is, the counts are compared with their distributions (Poisson births, binomial deaths)
and the newborns with the birth intensity the single simulator samples.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rfs_swarm_env import BatchSimulator
from rfs_swarm_env.swarm.batch import BATCH_INFO_KEYS
from rfs_swarm_env.swarm.config import SwarmConfig, make_config
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator
from rfs_swarm_env.swarm.population import birth_intensity, inside_arena
from rfs_swarm_env.swarm.simulator import SwarmSimulator

# no noise, births, deaths or sensing: the single and the batched simulator are deterministic
DETERMINISTIC = {
    "observer": "none",
    "n_agents": 40,
    "dynamics": {"actuation_noise_std": 0.0},
}

INFO_KEYS = BATCH_INFO_KEYS


def _batch(config: SwarmConfig, n: int, seed: int = 0) -> BatchSimulator:
    sim = BatchSimulator(config, n)
    sim.reset(seeds=[seed + i for i in range(n)])
    return sim


def _zero_command(sim: BatchSimulator) -> np.ndarray:
    return np.zeros((sim.n_swarms, sim.n_groups, 4))


def _initial_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` agents over the arena ``[-10, 10]^2``; the first four start at a wall, moving out."""
    x0 = np.concatenate([rng.uniform(-9.0, 9.0, (n, 2)), rng.normal(0.0, 1.0, (n, 2))], axis=1)
    x0[:4] = [
        [9.95, 0.0, 2.5, 0.0],
        [-9.95, 1.0, -2.5, 0.5],
        [0.0, 9.9, 0.0, 2.8],
        [2, -9.9, 0, -2],
    ]
    return x0


# --------------------------------------------------------------------------- the single law
@pytest.mark.parametrize(
    "overrides",
    [
        {},  # covariance steering, straggler gating (join radius 1 m), re-assignment
        {"steering": {"join_radius": float("inf")}, "dynamics": {"boundary": "clip"}},
        {"steering": {"mode": "mean"}},
        {
            "steering": {"mode": "mean"},
            "groups": {"reassign": False},
            "formation": {"preset": "square", "scale": 3.0, "rotation_rate": 0.2},
        },
        {"reward": {"weight_mode": "unit", "divergence": "cauchy_schwarz"}},
    ],
    ids=["gated", "ungated-clip", "mean", "mean-rotating-noreassign", "unit-cs"],
)
def test_each_swarm_steps_as_the_single_simulator(overrides: dict) -> None:
    base = {**DETERMINISTIC, "dynamics": {**DETERMINISTIC["dynamics"]}}
    for key, value in overrides.items():
        base[key] = {**base.get(key, {}), **value} if isinstance(value, dict) else value
    cfg = make_config("no_birth_death", **base)
    rng = np.random.default_rng(1)
    x0 = _initial_states(rng, cfg.n_agents)
    B, K = 3, cfg.n_groups
    batch = BatchSimulator(cfg, B)
    info0 = batch.reset(seeds=[0, 1, 2], options={"initial_states": x0})
    singles = [SwarmSimulator(cfg) for _ in range(B)]
    single_info0 = [
        s.reset(np.random.default_rng(9), options={"initial_states": x0}) for s in singles
    ]
    for b in range(B):
        for key in INFO_KEYS:
            assert info0[key][b] == pytest.approx(single_info0[b][key], rel=1e-12, abs=1e-12), key
    covariance = cfg.steering.mode == "mean_covariance"
    at_wall = False
    for _ in range(25):
        # a different command per swarm (beyond the bounds, so that clipping is exercised)
        cmd = rng.uniform(-3.0, 3.0, (B, K, 4 if covariance else 2))
        if covariance:
            cmd[..., 2:] = rng.uniform(-1.0, 5.0, (B, K, 2))
            reward, terminated, info = batch.step(group_command=cmd)
        else:
            reward, terminated, info = batch.step(group_accel=cmd)
        assert not terminated.any()
        for b, s in enumerate(singles):
            res = s.step(group_command=cmd[b]) if covariance else s.step(cmd[b])
            np.testing.assert_array_equal(batch.alive[b], s.alive)
            np.testing.assert_array_equal(batch.groups[b], s.groups)
            np.testing.assert_allclose(batch.states[b][s.alive], s.states[s.alive], atol=1e-12)
            for mine, theirs in (
                (batch.group_truth, s.group_truth),
                (batch.group_estimate, s.group_estimate),
            ):
                np.testing.assert_allclose(mine.weights[b], theirs.weights, atol=1e-12)
                np.testing.assert_allclose(mine.means[b], theirs.means, atol=1e-12)
                np.testing.assert_allclose(mine.covs[b], theirs.covs, atol=1e-12)
            np.testing.assert_allclose(batch.group_radii[b], s.group_radii, atol=1e-12)
            np.testing.assert_allclose(batch.targets.means[b], s.targets.means, atol=1e-12)
            np.testing.assert_allclose(batch.targets.covs[b], s.targets.covs, atol=1e-12)
            assert reward[b] == pytest.approx(res.reward, rel=1e-12, abs=1e-12)
            for key in INFO_KEYS:
                assert info[key][b] == pytest.approx(res.info[key], rel=1e-12, abs=1e-12), key
        at_wall |= bool(np.any(np.abs(batch.states[..., :2]) >= 9.9))
    assert at_wall  # the walls were part of the comparison


def test_per_agent_accelerations_step_as_the_single_simulator() -> None:
    cfg = make_config("no_birth_death", **DETERMINISTIC)
    rng = np.random.default_rng(4)
    x0 = _initial_states(rng, cfg.n_agents)
    B, C = 2, cfg.max_agents
    batch = BatchSimulator(cfg, B)
    batch.reset(seeds=[0, 1], options={"initial_states": x0})
    singles = [SwarmSimulator(cfg) for _ in range(B)]
    for s in singles:
        s.reset(np.random.default_rng(0), options={"initial_states": x0})
    for _ in range(10):
        acc = rng.uniform(-3.0, 3.0, (B, C, 2))  # beyond max_accel: clipped
        acc[:, cfg.n_agents :] = np.nan  # slots without an agent are ignored
        reward, _, info = batch.step(agent_accel=acc)
        for b, s in enumerate(singles):
            res = s.step(agent_accel=acc[b, : cfg.n_agents])
            np.testing.assert_allclose(batch.states[b][s.alive], s.states[s.alive], atol=1e-12)
            assert reward[b] == pytest.approx(res.reward, rel=1e-12)
            assert info["control_cost"][b] == pytest.approx(res.info["control_cost"], rel=1e-12)
    bad = np.zeros((B, C, 2))
    bad[0, 0, 0] = np.nan  # an alive agent
    with pytest.raises(ValueError, match="finite"):
        batch.step(agent_accel=bad)
    with pytest.raises(ValueError, match="agent_accel must have shape"):
        batch.step(agent_accel=np.zeros((B, 3, 2)))
    with pytest.raises(ValueError, match="exactly one"):
        batch.step(agent_accel=np.zeros((B, C, 2)), group_accel=np.zeros((B, 4, 2)))


def test_reset_lays_out_the_swarms() -> None:
    cfg = make_config("default", n_agents=30, observer="none")
    sim = _batch(cfg, 3)
    n, C = cfg.n_agents, cfg.max_agents
    assert sim.states.shape == (3, C, 4) and sim.alive.shape == (3, C)
    assert np.all(sim.alive[:, :n]) and not np.any(sim.alive[:, n:])
    np.testing.assert_array_equal(sim.n_ids, [n] * 3)
    np.testing.assert_array_equal(sim.step_count, [0, 0, 0])
    np.testing.assert_array_equal(sim.born_step[:, :n], 0)
    assert np.all(sim.groups[:, n:] == -1) and np.all(sim.groups[:, :n] >= 0)
    np.testing.assert_allclose(sim.group_truth.weights.sum(axis=1), n)
    a = cfg.dynamics.arena
    p = sim.states[:, :n, :2]
    assert np.all((p[..., 0] >= a[0]) & (p[..., 0] <= a[1]) & (p[..., 1] >= a[2]))
    # the initial agents are drawn around the K initial means (std 1 m): 7 or 8 per group
    counts = np.stack([np.bincount(g[:n], minlength=4) for g in sim.groups])
    assert np.all(counts >= 5)
    centre = np.array(cfg.initial.means)[:, :2]
    for b in range(3):
        for k in range(4):
            mine = sim.states[b, :n][sim.groups[b, :n] == k, :2]
            assert np.linalg.norm(mine.mean(axis=0) - centre[k]) < 1.5
    assert not np.array_equal(sim.states[0], sim.states[1])  # own streams, own draws


# --------------------------------------------------------------------------- births and deaths
def test_birth_counts_are_poisson_and_newborns_follow_the_birth_intensity() -> None:
    rate = 2.0
    cfg = make_config(
        "default", observer="none", n_agents=20, birth={"rate": rate}, survival={"enabled": False}
    )
    B, T = 128, 20
    sim = _batch(cfg, B, seed=3)
    assert cfg.max_agents - cfg.n_agents > 3 * rate * T  # no birth is dropped
    counts, newborns = [], []
    for t in range(1, T + 1):
        ids_before, alive_before = sim.n_ids.copy(), sim.n_alive
        _, _, info = sim.step(group_command=_zero_command(sim))
        counts.append(info["births"])
        np.testing.assert_array_equal(sim.n_ids - ids_before, info["births"])
        np.testing.assert_array_equal(sim.n_alive - alive_before, info["births"])
        np.testing.assert_array_equal(info["births_dropped"], 0)
        b, j = np.nonzero(sim.born_step == t)
        np.testing.assert_array_equal(np.bincount(b, minlength=B), info["births"])
        assert np.all(sim.alive[b, j]) and np.all(sim.groups[b, j] >= 0)
        assert np.all(j >= ids_before[b]) and np.all(j < sim.n_ids[b])  # the next free ids
        newborns.append(sim.states[b, j])  # not moved yet: the draw from the birth intensity
    n = np.concatenate(counts)
    assert abs(n.mean() - rate) < 4 * np.sqrt(rate / n.size)
    assert abs(n.var(ddof=1) - rate) < 4 * np.sqrt((rate + 2 * rate**2) / n.size)
    observed = np.bincount(np.minimum(n, 7), minlength=8)
    expected = stats.poisson.pmf(np.arange(8), rate)
    expected[-1] = stats.poisson.sf(6, rate)
    assert stats.chisquare(observed, expected * n.size).pvalue > 1e-4
    # newborn states against the single simulator's sampler of the birth intensity
    x = np.concatenate(newborns)
    ref_rng = np.random.default_rng(0)
    ref = inside_arena(
        birth_intensity(cfg).sample(ref_rng, 4000), cfg, DoubleIntegrator(cfg.dynamics)
    )
    for d in range(4):
        assert stats.ks_2samp(x[:, d], ref[:, d]).pvalue > 1e-4, d
    radius = np.linalg.norm(x[:, :2], axis=1)
    assert stats.ks_2samp(radius, np.linalg.norm(ref[:, :2], axis=1)).pvalue > 1e-4


def test_births_beyond_the_capacity_are_dropped_and_counted() -> None:
    cfg = make_config(
        "default",
        observer="none",
        n_agents=8,
        capacity=12,
        birth={"rate": 3.0},
        survival={"enabled": False},
    )
    sim = _batch(cfg, 4)
    total_born = np.zeros(4, dtype=np.int64)
    total_dropped = np.zeros(4, dtype=np.int64)
    for _ in range(6):
        _, _, info = sim.step(group_command=_zero_command(sim))
        total_born += info["births"]
        total_dropped += info["births_dropped"]
    np.testing.assert_array_equal(sim.n_ids, [12] * 4)
    np.testing.assert_array_equal(total_born, [4] * 4)
    np.testing.assert_array_equal(sim.births_dropped_total, total_dropped)
    assert np.all(total_dropped > 0)  # 18 expected births per swarm, 4 ids free


def test_death_counts_are_binomial() -> None:
    ps = 0.95
    cfg = make_config(
        "default",
        observer="none",
        n_agents=40,
        survival={"survival_prob": ps},
        birth={"enabled": False},
    )
    B, T = 64, 15
    sim = _batch(cfg, B, seed=11)
    deaths, at_risk = [], []
    for t in range(1, T + 1):
        alive_before = sim.alive.copy()
        _, _, info = sim.step(group_command=_zero_command(sim))
        deaths.append(info["deaths"])
        at_risk.append(alive_before.sum(axis=1))
        died = alive_before & ~sim.alive
        np.testing.assert_array_equal(died.sum(axis=1), info["deaths"])
        assert np.all(sim.death_step[died] == t)
        assert not np.any(sim.alive & ~alive_before)  # no births
        np.testing.assert_array_equal(info["n_alive"], sim.alive.sum(axis=1))
    d, n = np.concatenate(deaths), np.concatenate(at_risk)
    q = 1.0 - ps
    # total deaths: sum of independent Binomial(n_i, q)
    z = (d.sum() - q * n.sum()) / np.sqrt(n.sum() * q * ps)
    assert abs(z) < 4
    # dispersion: sum (d - n q)^2 / (n q p) has mean N and variance sum(2 + (1 - 6 q p) / (n q p))
    used = n > 0
    chi = ((d - n * q) ** 2 / (n * q * ps))[used]
    var = np.sum(2.0 + (1.0 - 6.0 * q * ps) / (n[used] * q * ps))
    assert abs(chi.sum() - used.sum()) < 5 * np.sqrt(var)


def _doomed_config(observer: str) -> SwarmConfig:
    """12 agents that all die in the first step, no births."""
    return make_config(
        "default",
        observer=observer,
        n_agents=12,
        survival={"survival_prob": 0.0},
        birth={"enabled": False},
    )


def test_extinction_terminates_only_the_extinct_swarms() -> None:
    cfg = _doomed_config("central")
    sim = _batch(cfg, 3)
    sim.reset(mask=np.array([False, True, False]), options={"n_agents": 0})
    assert sim.n_alive.tolist() == [12, 0, 12]
    reward, terminated, info = sim.step(group_command=_zero_command(sim))
    assert terminated.tolist() == [True, True, True] and info["n_alive"].tolist() == [0, 0, 0]
    assert info["deaths"].tolist() == [12, 0, 12] and np.all(np.isfinite(reward))


@pytest.mark.parametrize("options", [{}, {"n_agents": 5}, {"n_agents": 0}])
def test_an_extinct_swarm_is_rewarded_as_in_the_single_simulator(options: dict) -> None:
    # extinct after one step (p_s = 0): the reward is that of the formation alone, whose
    # "counts" weights fall back to a mass the single simulator defines (SwarmSimulator.target_mass)
    cfg = _doomed_config("none")
    single = SwarmSimulator(cfg)
    single.reset(np.random.default_rng(0), options=options)
    res = single.step(group_command=np.zeros((4, 4)))
    batch = BatchSimulator(cfg, 2)
    batch.reset(seeds=[0, 1], options=options)
    reward, terminated, info = batch.step(group_command=np.zeros((2, 4, 4)))
    assert res.terminated and terminated.all()
    np.testing.assert_allclose(reward, res.reward, rtol=1e-12)
    np.testing.assert_allclose(info["divergence"], res.info["divergence"], rtol=1e-12)
    np.testing.assert_allclose(batch.target_mass(), single.target_mass())


# --------------------------------------------------------------------------- streams and masks
def _trajectory(sim: BatchSimulator, rows: list[int], commands: np.ndarray) -> list[tuple]:
    out = []
    for cmd in commands:
        reward, _, info = sim.step(group_command=cmd)
        central = sim.central.intensity
        out.append(
            tuple(
                (
                    sim.states[b].copy(),
                    sim.alive[b].copy(),
                    sim.groups[b].copy(),
                    central.weights[b].copy(),
                    central.means[b].copy(),
                    reward[b],
                    info["divergence_estimate"][b],
                )
                for b in rows
            )
        )
    return out


def _same(a: list[tuple], b: list[tuple]) -> bool:
    return all(
        all(np.array_equal(x, y) for x, y in zip(ra, rb, strict=True))
        for sa, sb in zip(a, b, strict=True)
        for ra, rb in zip(sa, sb, strict=True)
    )


def test_a_swarm_alone_is_the_same_swarm_inside_a_batch() -> None:
    cfg = make_config("default", n_agents=25, birth={"rate": 1.0}, survival={"survival_prob": 0.99})
    rng = np.random.default_rng(4)
    T = 8
    commands = rng.uniform(-2.0, 3.0, (T, 3, cfg.n_groups, 4))
    batch = BatchSimulator(cfg, 3)
    batch.reset(seeds=[21, 5, 8])
    together = _trajectory(batch, [0, 1, 2], commands)
    for b, seed in enumerate([21, 5, 8]):
        alone = BatchSimulator(cfg, 1)
        alone.reset(seeds=[seed])
        mine = _trajectory(alone, [0], commands[:, b : b + 1])
        assert _same([(s[b],) for s in together], mine), b


def test_masked_reset_leaves_the_other_swarms_untouched() -> None:
    cfg = make_config("default", n_agents=25, birth={"rate": 1.0}, survival={"survival_prob": 0.99})
    rng = np.random.default_rng(5)
    commands = rng.uniform(-2.0, 3.0, (12, 3, cfg.n_groups, 4))
    runs = []
    for reset_middle in (False, True):
        sim = BatchSimulator(cfg, 3)
        sim.reset(seeds=[1, 2, 3])
        _trajectory(sim, [0, 1, 2], commands[:4])
        if reset_middle:
            before = {
                name: np.array(getattr(sim, name), copy=True)
                for name in ("states", "alive", "groups", "n_ids", "step_count", "streams")
            }
            w = sim.central.intensity.weights.copy()
            info = sim.reset(seeds=[None, 7, None], mask=np.array([False, True, False]))
            for name, value in before.items():
                now = getattr(sim, name)
                np.testing.assert_array_equal(now[[0, 2]], value[[0, 2]], err_msg=name)
            np.testing.assert_array_equal(sim.central.intensity.weights[[0, 2]], w[[0, 2]])
            assert sim.step_count.tolist() == [4, 0, 4] and info["step"][1] == 0
            assert info["n_alive"][1] == cfg.n_agents
            assert sim.central.intensity.weights[1].sum() == pytest.approx(cfg.n_agents)
        runs.append(_trajectory(sim, [0, 2], commands[4:]))
    assert _same(runs[0], runs[1])
    # the reset swarm is the swarm of a fresh batch seeded with 7
    fresh = BatchSimulator(cfg, 1)
    fresh.reset(seeds=[7])
    sim2 = BatchSimulator(cfg, 3)
    sim2.reset(seeds=[1, 2, 3])
    _trajectory(sim2, [0, 1, 2], commands[:4])
    sim2.reset(seeds=[None, 7, None], mask=np.array([False, True, False]))
    assert _same(
        [(s[0],) for s in _trajectory(sim2, [1], commands[4:])],
        _trajectory(fresh, [0], commands[4:, 1:2]),
    )


def test_seedless_reset_continues_the_stream() -> None:
    cfg = make_config("default", observer="none", n_agents=20)
    a, b = _batch(cfg, 2, seed=4), _batch(cfg, 2, seed=4)
    first = a.states.copy()
    a.reset(seeds=[None, None])
    b.reset()
    np.testing.assert_array_equal(a.states, b.states)  # reproducible from the seeded start
    assert not np.array_equal(a.states[:, :20], first[:, :20])  # a new draw, not a replay


# --------------------------------------------------------------------------- bad inputs
def test_bad_construction_and_inputs() -> None:
    cfg = make_config("default", observer="none", n_agents=20)
    for mode in ("per_agent", "both"):  # every observer mode is batched
        sim = BatchSimulator(cfg.replace(observer=mode), 2)
        assert sim.agents is not None and (sim.central is not None) == (mode == "both")
    with pytest.raises(ValueError, match="n_swarms"):
        BatchSimulator(cfg, 0)
    with pytest.raises(TypeError, match="n_swarms"):
        BatchSimulator(cfg, True)
    with pytest.raises(TypeError, match="SwarmConfig"):
        BatchSimulator({"n_agents": 20}, 2)
    sim = BatchSimulator(cfg, 2)
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(group_command=np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match="seeds"):
        sim.reset(seeds=[1, 2, 3])
    with pytest.raises(ValueError, match="reset_mask"):
        sim.reset(mask=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="unknown reset option"):
        sim.reset(options={"initial_state": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="capacity"):
        sim.reset(options={"initial_states": np.zeros((cfg.max_agents + 1, 2))})
    with pytest.raises(ValueError, match="finite"):
        sim.reset(options={"initial_states": np.full((3, 2), np.nan)})
    sim.reset(seeds=[0, 1])
    with pytest.raises(ValueError, match="exactly one"):
        sim.step()
    with pytest.raises(ValueError, match="exactly one"):
        sim.step(group_command=np.zeros((2, 4, 4)), group_accel=np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="shape"):
        sim.step(group_command=np.zeros((4, 4)))
    with pytest.raises(ValueError, match="shape"):
        sim.step(group_accel=np.zeros((3, 4, 2)))
    bad = np.zeros((2, 4, 4))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"NaN|finite"):
        sim.step(group_command=bad)
    np.testing.assert_array_equal(sim.step_count, [0, 0])  # nothing was stepped


def test_info_holds_exactly_the_documented_keys() -> None:
    sim = _batch(make_config("default", observer="none", n_agents=20), 2)
    _, _, info = sim.step(group_command=_zero_command(sim))
    assert set(info) == set(BATCH_INFO_KEYS)
    assert all(np.shape(v) == (2,) for v in info.values())
