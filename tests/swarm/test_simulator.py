"""Tests of rfs_swarm_env.swarm.simulator: swarm life cycle, commands, births, deaths, observers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig, make_config
from rfs_swarm_env.swarm.groups import assign_groups
from rfs_swarm_env.swarm.reward import reward_divergence
from rfs_swarm_env.swarm.simulator import SwarmSimulator

QUIET = {"observer": "none", "dynamics": {"actuation_noise_std": 0.0}}


def _sim(seed: int = 0, **overrides: object) -> SwarmSimulator:
    sim = SwarmSimulator(SwarmConfig().replace(**{**QUIET, **overrides}))
    sim.reset(np.random.default_rng(seed))
    return sim


def _zeros(sim: SwarmSimulator) -> np.ndarray:
    return np.zeros((sim.n_groups, 2))


# --------------------------------------------------------------------------- helpers
# --------------------------------------------------------------------------- life cycle
def test_reset_state_and_ids() -> None:
    sim = _sim()
    assert sim.n_alive == 100 and sim.n_ids == 100
    np.testing.assert_array_equal(sim.alive_ids(), np.arange(100))
    assert sim.capacity == sim.config.max_agents
    counts = np.bincount(sim.groups[:100], minlength=4)
    assert counts.sum() == 100 and np.all(counts > 15)  # 25 drawn around each component
    assert sim.group_truth.weights.sum() == 100
    a = sim.config.dynamics.arena
    assert np.all((sim.positions()[:, 0] >= a[0]) & (sim.positions()[:, 0] <= a[1]))


def test_determinism_bit_for_bit() -> None:
    a, b = _sim(7, observer="none"), _sim(7, observer="none")
    c = _sim(8, observer="none")
    rng = np.random.default_rng(0)
    for _ in range(30):
        u = rng.uniform(-2, 2, (4, 2))
        ra, rb, rc = a.step(u), b.step(u), c.step(u)
        assert ra.reward == rb.reward
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.alive, b.alive)
    assert not np.array_equal(a.states[:100], c.states[:100])
    del rc


def test_group_commands_move_only_their_group() -> None:
    sim = _sim(
        birth={"enabled": False},
        survival={"enabled": False},
        dynamics={"actuation_noise_std": 0.0, "max_speed": 100.0},
    )
    v0 = sim.states[:100, 2:].copy()
    u = np.zeros((4, 2))
    u[2] = [1.0, -0.5]
    sim.step(u)
    dv = (sim.states[:100, 2:] - v0) / sim.config.dt
    g = sim.groups[:100]
    np.testing.assert_allclose(
        dv[g == 2], np.broadcast_to([1.0, -0.5], dv[g == 2].shape), atol=1e-9
    )
    # other groups unchanged except for wall reflections (none this close to the centre)
    np.testing.assert_allclose(dv[g != 2], 0.0, atol=1e-9)


def test_agent_accelerations_by_id_or_alive_order() -> None:
    a, b = _sim(3), _sim(3)
    rng = np.random.default_rng(1)
    full = rng.uniform(-1, 1, (a.capacity, 2))
    full[~a.alive] = np.nan  # rows of non-alive ids are ignored
    ra = a.step(agent_accel=full)
    rb = b.step(agent_accel=full[b.alive_ids()])
    np.testing.assert_array_equal(a.states, b.states)
    assert ra.reward == rb.reward


def test_bad_actions() -> None:
    sim = _sim()
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        sim.step(np.array([[np.nan, 0]] * 4))
    with pytest.raises(ValueError, match="exactly one"):
        sim.step()
    with pytest.raises(ValueError, match="exactly one"):
        sim.step(np.zeros((4, 2)), agent_accel=np.zeros((100, 2)))
    with pytest.raises(ValueError, match="agent_accel"):
        sim.step(agent_accel=np.zeros((7, 2)))
    with pytest.raises(RuntimeError, match="reset"):
        SwarmSimulator(SwarmConfig()).step(np.zeros((4, 2)))
    with pytest.raises(TypeError, match="Generator"):
        SwarmSimulator(SwarmConfig()).reset(0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="reset option"):
        SwarmSimulator(SwarmConfig()).reset(np.random.default_rng(0), {"bogus": 1})


def test_birth_counts_are_poisson() -> None:
    rate = 1.5
    sim = _sim(11, birth={"rate": rate}, survival={"enabled": False}, max_steps=2000)
    births = []
    seen = set(range(100))
    for _ in range(1500):
        r = sim.step(_zeros(sim))
        births.append(r.info["births"])
        new = set(r.info["born_ids"].tolist())
        assert not (new & seen)  # ids are never reused
        seen |= new
    births = np.array(births)
    assert births.mean() == pytest.approx(rate, abs=4 * np.sqrt(rate / births.size))
    # dispersion test: (n-1) s^2 / lambda ~ chi2(n-1)
    chi = (births.size - 1) * births.var(ddof=1) / rate
    assert stats.chi2.sf(chi, births.size - 1) > 1e-3
    assert stats.chi2.cdf(chi, births.size - 1) > 1e-3
    assert sim.n_alive == 100 + births.sum() == sim.n_ids
    np.testing.assert_array_equal(sorted(seen), np.arange(sim.n_ids))


def test_death_counts_are_binomial() -> None:
    ps = 0.97
    sim = _sim(
        12,
        birth={"enabled": False},
        survival={"survival_prob": ps},
        initial={"n_agents": 400},
        n_groups=4,
    )
    z = []
    for _ in range(40):
        n = sim.n_alive
        r = sim.step(_zeros(sim))
        d = r.info["deaths"]
        assert d == n - r.info["n_alive"] == len(r.info["dead_ids"])
        assert not sim.alive[r.info["dead_ids"]].any()
        z.append((d - n * (1 - ps)) / np.sqrt(n * ps * (1 - ps)))
    z = np.array(z)
    assert abs(z.mean()) < 4 / np.sqrt(z.size)  # standardised binomial counts
    assert stats.chi2.sf((z**2).sum(), z.size) > 1e-3


def test_capacity_limits_births() -> None:
    sim = _sim(13, birth={"rate": 5.0}, survival={"enabled": False}, capacity=110)
    dropped = 0
    for _ in range(20):
        dropped += sim.step(_zeros(sim)).info["births_dropped"]
    assert sim.n_ids == sim.n_alive == 110 and dropped > 0
    assert sim.births_dropped_total == dropped


def test_newborns_join_nearest_group() -> None:
    sim = _sim(
        14,
        birth={"rate": 3.0, "means": [(6.0, 6.0)], "position_std": 0.2},
        survival={"enabled": False},
    )
    r = sim.step(_zeros(sim))
    est = sim.group_estimate
    ids = r.info["born_ids"]
    assert ids.size > 0
    expect = assign_groups(sim.states[ids, :2], est.means, est.covs)
    np.testing.assert_array_equal(sim.groups[ids], expect)
    assert np.all(sim.groups[ids] == 0)  # the blob at (6, 6) is group 0's


def test_reward_formula_and_info() -> None:
    sim = _sim(15)
    u = np.array([[1.0, 0.0], [0.0, -1.0], [0.5, 0.5], [0.0, 0.0]])
    r = sim.step(u)
    cfg = sim.config
    d = reward_divergence(sim.group_truth, sim.reward_targets(), cfg)
    assert r.info["divergence"] == pytest.approx(d)
    assert r.info["control_cost"] == pytest.approx(cfg.reward.control_cost * np.sum(u * u))
    assert r.reward == pytest.approx(-cfg.reward.scale * d - r.info["control_cost"])
    assert r.info["n_alive"] == sim.n_alive and r.info["time"] == pytest.approx(cfg.dt)
    assert sim.reward_targets().weights.sum() == pytest.approx(sim.n_alive)


def test_extinction_and_empty_swarm() -> None:
    for name in ("l2", "cauchy_schwarz"):
        sim = _sim(16, survival={"survival_prob": 0.0}, birth={"enabled": False}, divergence=name)
        r = sim.step(_zeros(sim))
        assert r.terminated and sim.n_alive == 0 and r.info["deaths"] == 100
        assert np.isfinite(r.reward)
        r2 = sim.step(_zeros(sim))  # stepping an extinct swarm is harmless
        assert r2.terminated and np.isfinite(r2.reward)
    empty = SwarmSimulator(
        SwarmConfig().replace(n_agents=0, n_groups=1, observer="none", birth={"enabled": False})
    )
    info = empty.reset(np.random.default_rng(0))
    assert info["n_alive"] == 0 and np.isfinite(info["divergence"])
    assert empty.step(np.zeros((1, 2))).terminated


def test_reset_options() -> None:
    sim = SwarmSimulator(SwarmConfig().replace(observer="none"))
    rng = np.random.default_rng(0)
    sim.reset(rng, {"targets": np.array([[0.0, 0.0], [1.0, 1.0]])})
    assert sim.targets.n_components == 2
    states = np.zeros((10, 4))
    states[:, 0] = np.linspace(-5, 5, 10)
    sim.reset(rng, {"initial_states": states})
    assert sim.n_alive == 10
    np.testing.assert_array_equal(sim.positions()[:, 0], states[:, 0])
    blob = GaussianMixture(
        np.ones(4),
        np.array([[1.0, 1], [2, 2], [3, 3], [4, 4]]),
        np.broadcast_to(0.01 * np.eye(2), (4, 2, 2)).copy(),
    )
    sim.reset(rng, {"initial_swarm": blob, "n_agents": 40})
    assert sim.n_alive == 40
    np.testing.assert_allclose(np.sort(sim.group_truth.means[:, 0]), [1, 2, 3, 4], atol=0.1)
    with pytest.raises(ValueError, match="components"):
        sim.reset(
            rng, {"initial_swarm": GaussianMixture(np.ones(1), np.zeros((1, 2)), np.eye(2)[None])}
        )
    with pytest.raises(ValueError, match="capacity"):
        sim.reset(rng, {"n_agents": sim.capacity + 1})
    with pytest.raises(ValueError, match="initial_states"):
        sim.reset(rng, {"initial_states": np.zeros((3, 3))})


def test_paper_case_runs_open_loop_with_reassignment() -> None:
    sim = SwarmSimulator(make_config("paper_case2"))
    sim.reset(np.random.default_rng(0))
    r = sim.step(np.zeros((4, 2)))
    assert sim.n_alive == 400 and r.info["births"] == 0 and r.info["deaths"] == 0
    # with zero command the components drift outward at (+-2, +-2) m/s
    np.testing.assert_allclose(np.abs(sim.group_truth.means[:, 2:]), 2.0, atol=0.01)


# --------------------------------------------------------------------------- observers
@pytest.mark.parametrize("steering", ["mean", "mean_covariance"])
def test_central_observer_tracks_cardinality_with_births_and_deaths(steering: str) -> None:
    """Seeded run, 60 agents, births 1/step, p_s = 0.99, 60 steps, random commands.

    Stated tolerance: mean |E[N] - N| <= 3 agents and max <= 9 agents; OSPA (c = 1 m, p = 1)
    of the extracted states below 0.3 m on average. Under covariance steering the commander's
    group weights are the cores' (stragglers left out): at most the intensity's mass.
    """
    cfg = SwarmConfig().replace(
        observer="central",
        n_agents=60,
        birth={"rate": 1.0},
        survival={"survival_prob": 0.99},
        steering=steering,
    )
    sim = SwarmSimulator(cfg)
    sim.reset(np.random.default_rng(0))
    rng = np.random.default_rng(1)
    err, ospa, births, deaths = [], [], 0, 0
    for _ in range(60):
        r = sim.step(rng.uniform(-1, 1, (4, 2)))
        err.append(r.info["expected_count"] - r.info["n_alive"])
        ospa.append(r.info["ospa"])
        births += r.info["births"]
        deaths += r.info["deaths"]
    assert births > 30 and deaths > 15  # the cardinality really changed
    err = np.abs(err)
    assert err.mean() <= 3.0 and err.max() <= 9.0
    assert np.mean(ospa) < 0.3
    est = sim.central_intensity
    assert est.weights.sum() == pytest.approx(r.info["expected_count"])
    # the commander's group weights are the intensity's mass (or the cores' part of it)
    if steering == "mean":
        assert sim.group_estimate.weights.sum() == pytest.approx(est.weights.sum())
    else:
        assert 0 < sim.group_estimate.weights.sum() <= est.weights.sum() + 1e-9
    assert r.info["divergence_estimate"] != r.info["divergence_truth"]


def test_per_agent_observers_track_their_neighbourhood() -> None:
    """Each agent's own GM-PHD mass within its sensing disc matches its neighbour count.

    Stated tolerance after 40 steps: total relative error <= 20 %; mean per-agent OSPA
    (neighbourhood, c = 1 m) <= 0.45 m.
    """
    cfg = SwarmConfig().replace(
        observer="per_agent", n_agents=60, birth={"rate": 0.5}, survival={"survival_prob": 0.995}
    )
    sim = SwarmSimulator(cfg)
    sim.reset(np.random.default_rng(2))
    rng = np.random.default_rng(3)
    ospa = []
    for _ in range(40):
        r = sim.step(rng.uniform(-1, 1, (4, 2)))
        ospa.append(r.info["ospa_agents"])
    assert np.mean(ospa[5:]) <= 0.45
    ids = sim.alive_ids()
    p = sim.positions()
    rad = cfg.sensing.sensing_range
    nn = (np.linalg.norm(p[:, None] - p[None], axis=-1) <= rad).sum(1) - 1
    mix = sim.agent_intensity[ids]
    inside = np.linalg.norm(mix.means[..., :2] - p[:, None], axis=-1) <= rad
    mass = (mix.weights * inside).sum(1)
    assert np.abs(mass - nn).sum() <= 0.2 * nn.sum()
    one = sim.agent_estimate(int(ids[0]))
    assert one.batch_shape == () and one.dim == 4
    np.testing.assert_array_equal(one.weights, sim.agent_intensity.weights[ids[0]])
    dead = np.flatnonzero(~sim.alive[: sim.n_ids])
    assert np.all(sim.agent_intensity.weights[dead] == 0)
    with pytest.raises(KeyError):
        sim.agent_estimate(sim.capacity + 5)
    assert sim.last_agent_scan is not None and sim.last_agent_scan.n_sensors == ids.size


def test_observers_are_deterministic() -> None:
    cfg = SwarmConfig().replace(observer="both", n_agents=30)
    runs = []
    for _ in range(2):
        sim = SwarmSimulator(cfg)
        sim.reset(np.random.default_rng(5))
        out = [sim.step(np.full((4, 2), 0.3)).reward for _ in range(5)]
        runs.append((out, sim.central_intensity.weights.copy(), sim.agent_intensity.means.copy()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


def test_reward_on_the_estimate() -> None:
    cfg = SwarmConfig().replace(observer="central", reward={"source": "estimate"}, n_agents=40)
    sim = SwarmSimulator(cfg)
    sim.reset(np.random.default_rng(6))
    r = sim.step(np.zeros((4, 2)))
    assert r.info["divergence"] == r.info["divergence_estimate"]
    assert r.reward == pytest.approx(-cfg.reward.scale * r.info["divergence_estimate"])


# --------------------------------------------------------------------------- fused GM-PHD step
def test_commander_group_estimate_stays_consistent_under_mpc() -> None:
    """Closed loop on the default env: the commander's groups (from the central GM-PHD) must
    not collapse into one group (the bare-Mahalanobis failure) and must agree with the truth.

    Stated tolerance over steps 20..120: every estimated group keeps >= 5 agents' weight and the
    estimated weights are within 10 agents of the true ones on average.
    """
    import gymnasium as gym

    from rfs_swarm_env.control.policies import RFSMPCPolicy

    env = gym.make("RFSSwarm-v0")
    policy = RFSMPCPolicy(env)
    obs, _ = env.reset(seed=0)
    sim = env.unwrapped.simulator
    gaps, mins = [], []
    for t in range(120):
        action, _ = policy.predict(obs)
        obs, *_ = env.step(action)
        if t >= 20:
            gaps.append(np.abs(sim.group_estimate.weights - sim.group_truth.weights).mean())
            mins.append(sim.group_estimate.weights.min())
    assert min(mins) >= 5.0
    assert np.mean(gaps) <= 10.0


# --------------------------------------------------------------------------- leave one out
