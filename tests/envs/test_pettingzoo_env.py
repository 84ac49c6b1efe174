"""Tests of the PettingZoo ParallelEnv (envs.pettingzoo_env) and its module envs.rfs_swarm_v0."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest

pettingzoo = pytest.importorskip("pettingzoo")

with warnings.catch_warnings():
    # pettingzoo.test imports PettingZoo's deprecated env modules (a DeprecationWarning of its own)
    warnings.simplefilter("ignore", DeprecationWarning)
    from pettingzoo.test import (
        api_test,
        max_cycles_test,
        parallel_api_test,
        parallel_seed_test,
        render_test,
    )

from rfs_swarm_env.envs import rfs_swarm_v0  # noqa: E402
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv  # noqa: E402
from rfs_swarm_env.gm.divergence import divergence  # noqa: E402
from rfs_swarm_env.gm.metrics import ospa  # noqa: E402
from rfs_swarm_env.gm.mixture import GaussianMixture  # noqa: E402
from rfs_swarm_env.gm.phd import extract  # noqa: E402

# small swarm with frequent births and deaths (tests stay fast)
SMALL = {
    "n_agents": 16,
    "birth": {"rate": 0.6},
    "survival": {"survival_prob": 0.97},
    "initial": {"position_std": 0.8},
}

# pettingzoo's API tests warn when the pool has names that were never used (births cap)
POOL_WARNING = "ignore:No agents present but not all possible_agents"


def small_env(**kw):
    return RFSSwarmParallelEnv(**{**SMALL, **kw})


def zero_actions(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


# --------------------------------------------------------------------------- PettingZoo tests
@pytest.mark.filterwarnings(POOL_WARNING)
@pytest.mark.filterwarnings("error::UserWarning")
def test_parallel_api_test():
    parallel_api_test(small_env(max_cycles=40), num_cycles=40)


def test_parallel_seed_test():
    parallel_seed_test(lambda: small_env(max_cycles=25), num_cycles=25)


@pytest.mark.filterwarnings(POOL_WARNING)
@pytest.mark.filterwarnings("error::UserWarning")  # api_test's reset(options={"options": 1})
def test_api_test_aec():
    api_test(rfs_swarm_v0.env(max_cycles=15, **SMALL), num_cycles=15)


def test_max_cycles_test():
    max_cycles_test(rfs_swarm_v0)


def test_render_test():
    import os

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    render_test(lambda render_mode=None: rfs_swarm_v0.env(render_mode=render_mode, **SMALL))


def test_reset_options_unknown_ignored_near_miss_raises():
    env = small_env(max_cycles=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0, options={"options": 1})  # PettingZoo's API tests pass this
    with pytest.raises(ValueError, match=r"'target'.*did you mean 'targets'"):
        env.reset(seed=0, options={"target": np.zeros((2, 2))})


def _n_cycles(env) -> int:
    env.reset(seed=0)
    n = 0
    while env.agents:
        env.step(zero_actions(env))
        n += 1
    return n


def test_max_steps_and_max_cycles_are_the_episode_length():
    kw = {"n_agents": 6, "birth": {"enabled": False}, "survival": {"enabled": False}}
    assert _n_cycles(rfs_swarm_v0.parallel_env(max_steps=7, **kw)) == 7
    assert _n_cycles(rfs_swarm_v0.parallel_env(max_cycles=9, **kw)) == 9
    assert _n_cycles(pettingzoo.make("parallel", rfs_swarm_v0.ENV_ID, max_steps=6, **kw)) == 6
    # a preset's episode length is kept by pettingzoo.make (no registered max_cycles)
    env = pettingzoo.make("parallel", rfs_swarm_v0.ENV_ID, preset="paper_case2", n_agents=8)
    assert env.max_cycles == 50
    with pytest.raises(ValueError, match="max_cycles = 5 and max_steps = 6"):
        rfs_swarm_v0.parallel_env(max_cycles=5, max_steps=6, **kw)


def test_registry_make():
    env = pettingzoo.make("parallel", rfs_swarm_v0.ENV_ID, n_agents=8, max_cycles=5)
    assert isinstance(env, RFSSwarmParallelEnv)
    assert env.max_cycles == 5
    aec = pettingzoo.make("aec", rfs_swarm_v0.ENV_ID, n_agents=8)
    assert isinstance(aec.unwrapped, RFSSwarmParallelEnv)


def test_package_export_and_native_parallel():
    import rfs_swarm_env

    env = rfs_swarm_env.parallel_env(n_agents=8)
    assert isinstance(env, pettingzoo.ParallelEnv)
    assert isinstance(env, RFSSwarmParallelEnv)


# --------------------------------------------------------------------------- agents, births, deaths
def test_births_and_deaths_seeded_run():
    env = small_env(max_cycles=60)
    obs, _ = env.reset(seed=3)
    sim = env.simulator
    seen = set(env.agents)
    finished: set[str] = set()
    assert env.agents == [f"agent_{i}" for i in range(16)]
    n_born = n_dead = 0
    next_id = 16
    while env.agents:
        before = list(env.agents)
        obs, rew, term, trunc, info = env.step(zero_actions(env))
        keys = set(obs)
        assert keys == set(rew) == set(term) == set(trunc) == set(info)
        newborn = [a for a in obs if a not in before]
        # newborns take the next never-used names, in order
        assert newborn == [f"agent_{i}" for i in range(next_id, next_id + len(newborn))]
        next_id += len(newborn)
        assert not (set(newborn) & seen)
        seen |= set(newborn)
        n_born += len(newborn)
        assert set(before) <= keys
        dead = {a for a in keys if term[a]}
        n_dead += len(dead)
        assert not (dead & finished), "an agent was reported dead twice"
        assert all(not trunc[a] for a in dead)
        finished |= dead
        # agents is exactly the alive set (empty after truncation, where the agents that acted
        # and are alive are truncated; a newborn of the truncating step is not reported)
        alive = {f"agent_{i}" for i in sim.alive_ids()}
        if any(trunc.values()):
            assert env.agents == [] and {a for a in keys if trunc[a]} == alive & set(before)
            assert not newborn
        else:
            assert set(env.agents) == alive
            assert not (set(env.agents) & finished)
        for a in newborn:
            assert rew[a] == 0.0
    assert n_born > 5 and n_dead > 5  # the seeded run really has births and deaths
    assert sim.step_count == 60


def test_extinction_terminates_everyone():
    env = RFSSwarmParallelEnv(n_agents=6, birth={"enabled": False}, survival_prob=0.5)
    env.reset(seed=0)
    reported: list[str] = []
    for _ in range(100):
        if not env.agents:
            break
        _, _, term, trunc, _ = env.step(zero_actions(env))
        reported += [a for a, t in term.items() if t]
        assert not any(trunc.values())
    assert env.agents == []
    assert sorted(reported) == sorted(f"agent_{i}" for i in range(6))
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step({})


def test_pool_cap_documented_behaviour():
    # a pool of 10 names for 8 agents: births beyond it are dropped and counted
    env = RFSSwarmParallelEnv(n_agents=8, capacity=10, birth={"rate": 3.0}, max_cycles=10)
    env.reset(seed=0)
    assert len(env.possible_agents) == 10
    dropped = 0
    for _ in range(10):
        _, _, _, _, info = env.step(zero_actions(env))
        dropped += next(iter(info.values()))["births_dropped"]
    assert env.simulator.n_ids == 10
    assert dropped > 0


def test_pool_size_formula():
    env = RFSSwarmParallelEnv(n_agents=50, birth={"rate": 0.5}, max_cycles=100)
    m = 0.5 * 100
    assert len(env.possible_agents) == 50 + int(np.ceil(m + 6 * np.sqrt(m) + 8))


# --------------------------------------------------------------------------- observations
def test_observations_inside_spaces_and_layout():
    env = small_env(max_cycles=20)
    obs, _ = env.reset(seed=1)
    lay = env.observation_layout
    for _ in range(20):
        for a, o in obs.items():
            space = env.observation_space(a)
            assert space.contains(o), a
            assert space is env.observation_space(a)
            assert env.action_space(a) is env.action_space(a)
        if not env.agents:
            break
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    # decode one alive agent's observation and compare with the simulator's arrays
    sim = env.simulator
    i = int(sim.alive_ids()[0])
    o = env.observations_array(np.array([i]))[0]
    dec = lay.decode(o)
    np.testing.assert_allclose(dec.state, sim.states[i], atol=1e-5)
    assert dec.group == sim.groups[i]
    est = sim.agent_intensity[i]
    top = np.sort(est.weights)[::-1][: lay.n_components]
    np.testing.assert_allclose(dec.estimate.weights, top, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(dec.targets.means, sim.targets.means, atol=1e-4)


def test_spaces_created_once_and_seeded_by_reset():
    e1, e2 = small_env(max_cycles=10), small_env(max_cycles=10)
    spaces_before = [e1.action_space(a) for a in e1.possible_agents]
    e1.reset(seed=5)
    e2.reset(seed=5)
    assert all(
        e1.action_space(a) is s for a, s in zip(e1.possible_agents, spaces_before, strict=True)
    )
    # every name's space, the not-yet-born ones included, samples the same after equal seeds
    last = e1.possible_agents[-1]
    np.testing.assert_array_equal(e1.action_space(last).sample(), e2.action_space(last).sample())
    np.testing.assert_array_equal(
        e1.observation_space(last).sample(), e2.observation_space(last).sample()
    )
    # names get independent streams
    first = e1.possible_agents[0]
    assert not np.array_equal(e1.action_space(first).sample(), e1.action_space(last).sample())
    e1.reset(seed=6)
    e2.reset(seed=5)
    assert not np.array_equal(e1.action_space(last).sample(), e2.action_space(last).sample())


def test_observation_space_unknown_agent():
    env = small_env()
    with pytest.raises(KeyError, match="unknown agent"):
        env.observation_space("agent_99999")


def test_same_seed_same_rollout():
    def rollout():
        env = small_env(max_cycles=15)
        obs, _ = env.reset(seed=11)
        rng = np.random.default_rng(5)
        out = []
        while env.agents:
            act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            obs, rew, *_ = env.step(act)
            out.append((sorted(obs), np.stack([obs[a] for a in sorted(obs)]), rew))
        return out

    r1, r2 = rollout(), rollout()
    assert len(r1) == len(r2) == 15
    for (k1, o1, w1), (k2, o2, w2) in zip(r1, r2, strict=True):
        assert k1 == k2
        np.testing.assert_array_equal(o1, o2)
        assert w1 == w2


def test_unseeded_resets_continue_the_seeded_sequence():
    def episodes():
        env = small_env(max_cycles=3)
        out = []
        for seed in (7, None, None):
            obs, _ = env.reset(seed=seed)
            out.append(np.stack([obs[a] for a in env.agents]))
            while env.agents:
                obs, *_ = env.step(zero_actions(env))
            out.append(np.stack([obs[a] for a in sorted(obs)]))
        return out

    a, b = episodes(), episodes()
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], a[2]) and not np.array_equal(a[2], a[4])


# --------------------------------------------------------------------------- observers
def test_every_agent_observer_tracks_its_neighbourhood():
    """OSPA (c = 1 m, p = 1) of every agent's estimate vs the truth within its range < 0.5 m."""
    env = RFSSwarmParallelEnv(
        n_agents=40, birth={"rate": 0.3}, survival={"survival_prob": 0.995}, max_cycles=25
    )
    env.reset(seed=2)
    for _ in range(25):
        env.step(zero_actions(env))
    sim = env.simulator
    ids = sim.alive_ids()
    pos = sim.states[ids, :2]
    r = env.config.sensing.sensing_range
    # agents within 80 % of the range (the filter needs a few scans of a track near the edge)
    inner = 0.8 * r
    est, mask = extract(sim.agent_intensity[ids], env.config.observer.extract_threshold)
    d2 = np.sum((pos[:, None] - pos[None]) ** 2, axis=-1)
    values = []
    for row in range(ids.size):  # evaluation only, not a hot path
        truth = pos[(d2[row] <= inner**2) & (np.arange(ids.size) != row)]
        e = est[row][mask[row]][:, :2]
        e = e[np.sum((e - pos[row]) ** 2, axis=1) <= inner**2]
        values.append(ospa(truth, e, 1.0, 1.0))
    values = np.array(values)
    assert np.mean(values) < 0.3, np.mean(values)
    assert np.quantile(values, 0.9) < 0.5, np.quantile(values, 0.9)


# --------------------------------------------------------------------------- rewards
def test_reward_team_plus_own_control_cost():
    env = small_env(max_cycles=5)
    env.reset(seed=4)
    ids = env.simulator.alive_ids()
    acts = {a: np.array([0.5, -0.25], dtype=np.float32) * (k % 3) for k, a in enumerate(env.agents)}
    _, rew, _, _, info = env.step(acts)
    cfg = env.config
    sim = env.simulator
    d = divergence(
        cfg.reward.divergence,
        sim.group_truth,
        sim.reward_targets(),
        dims=(0, 1),
        attraction_weight=cfg.reward.attraction_weight,
    )
    for i in ids:
        a = f"agent_{i}"
        u = acts[a].astype(np.float64) * cfg.max_accel
        expect = -cfg.reward.scale * float(d) - cfg.reward.control_cost * float(u @ u)
        assert rew[a] == pytest.approx(expect, rel=1e-9, abs=1e-9)
        assert info[a]["control_cost"] == pytest.approx(cfg.reward.control_cost * float(u @ u))


def test_local_reward_term():
    env = small_env(max_cycles=5, local_reward_weight=0.5)
    base = small_env(max_cycles=5)
    env.reset(seed=6)
    base.reset(seed=6)
    _, rew, _, _, info = env.step(zero_actions(env))
    _, rew0, *_ = base.step(zero_actions(base))
    sim = env.simulator
    cfg = env.config
    a = env.agents[0]
    i = int(a.split("_")[1])
    # independent computation of D(own estimate + self, formation rescaled to its mass)
    est = sim.agent_intensity[i]
    keep = est.weights > 0
    own = GaussianMixture(
        np.concatenate([est.weights[keep], [1.0]]),
        np.concatenate([est.means[keep], sim.states[i][None]]),
        np.concatenate([est.covs[keep], np.diag([0.01] * 4)[None]]),
    )
    g = sim.targets
    g = GaussianMixture(g.weights * own.mass / g.weights.sum(), g.means, g.covs)
    d = divergence(
        cfg.reward.divergence, own, g, dims=(0, 1), attraction_weight=cfg.reward.attraction_weight
    )
    assert info[a]["local_divergence"] == pytest.approx(float(d), rel=1e-9)
    assert rew[a] == pytest.approx(rew0[a] - 0.5 * cfg.reward.scale * float(d), rel=1e-9)


def test_difference_team_reward():
    from rfs_swarm_env.swarm.groups import moment_match

    env = small_env(max_cycles=5, team_reward="difference")
    base = small_env(max_cycles=5)
    env.reset(seed=4)
    base.reset(seed=4)
    acts = {a: np.array([0.5, -0.25], dtype=np.float32) * (k % 3) for k, a in enumerate(env.agents)}
    _, rew, _, _, info = env.step(acts)
    _, rew0, _, _, info0 = base.step(dict(acts))
    sim, cfg = env.simulator, env.config
    ids = sim.alive_ids()
    assert ids.size >= 3
    kw = {"dims": (0, 1), "attraction_weight": cfg.reward.attraction_weight}
    d_full = float(divergence(cfg.reward.divergence, sim.group_truth, sim.reward_targets(), **kw))
    g = sim.targets
    g_minus = GaussianMixture(g.weights * (ids.size - 1) / g.weights.sum(), g.means, g.covs)
    diffs = []
    for i in ids:
        a = f"agent_{i}"
        if a not in acts:
            continue
        keep = ids[ids != i]
        f_minus = moment_match(
            sim.groups[keep],
            sim.states[keep],
            cfg.n_groups,
            floor=cfg.groups.cov_floor,
            fallback_means=sim.group_truth.means,
            fallback_covs=sim.group_truth.covs,
        )
        d_minus = float(divergence(cfg.reward.divergence, f_minus, g_minus, **kw))
        assert info[a]["difference_divergence"] == pytest.approx(d_full - d_minus, rel=1e-9)
        # only the team term changes: the control cost is the same in both modes
        team0 = -cfg.reward.scale * info0[a]["divergence_truth"]
        expect = rew0[a] - team0 - cfg.reward.scale * (d_full - d_minus)
        assert rew[a] == pytest.approx(expect, rel=1e-9, abs=1e-9)
        assert "difference_divergence" not in info0[a]
        diffs.append(d_full - d_minus)
    # the metric is unchanged, the per-agent terms differ between agents
    assert info[next(iter(info))]["divergence_truth"] == pytest.approx(d_full, rel=1e-9)
    assert np.ptp(diffs) > 0
    with pytest.raises(ValueError, match="team_reward"):
        small_env(team_reward="local")
    with pytest.raises(ValueError, match=r"reward\.source"):
        small_env(team_reward="difference", reward={"source": "estimate"})


# --------------------------------------------------------------------------- bad input
def test_bad_actions_give_clear_errors():
    env = small_env()
    env.reset(seed=0)
    good = zero_actions(env)
    a0 = env.agents[0]
    missing = dict(good)
    del missing[a0]
    with pytest.raises(ValueError, match=f"missing actions for agents \\['{a0}'\\]"):
        env.step(missing)
    with pytest.raises(ValueError, match="unknown agents \\['bogus'\\]"):
        env.step({**good, "bogus": np.zeros(2)})
    unborn = env.possible_agents[-1]
    with pytest.raises(ValueError, match="not alive"):
        env.step({**good, unborn: np.zeros(2)})
    with pytest.raises(ValueError, match=f"action of {a0} must have shape \\(2,\\)"):
        env.step({**good, a0: np.zeros(3)})
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step({**good, a0: np.array([np.nan, 0.0])})
    with pytest.raises(TypeError, match="dict"):
        env.step([np.zeros(2)] * len(env.agents))
    # nothing was applied by the failed calls
    assert env.simulator.step_count == 0
    env.step(good)
    assert env.simulator.step_count == 1


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        small_env().step({})


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"max_cycles": 0}, ValueError, "max_cycles"),
        ({"render_mode": "ansi"}, ValueError, "render_mode"),
        ({"n_observed_components": 0}, ValueError, "n_observed_components"),
        ({"not_a_key": 1}, TypeError, "unknown configuration key"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        small_env(**kwargs)


def test_observer_mode_promoted():
    assert small_env(observer="none").config.observer.mode == "per_agent"
    assert small_env(observer="central").config.observer.mode == "both"


# --------------------------------------------------------------------------- rendering
def test_render_agent_estimate_and_pickle():
    import os

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env = small_env(
        render_mode="rgb_array", render_agent="agent_0", render_width=200, render_height=160
    )
    env.reset(seed=0)
    env.step(zero_actions(env))
    scene = env.scene()
    assert scene.estimate is not None and "agent_0" in scene.caption
    est = env.simulator.agent_estimate(0)
    assert scene.estimate.n_components == int(np.count_nonzero(est.weights > 0))
    frame = env.render()
    assert frame.shape == (160, 200, 3) and frame.dtype == np.uint8
    clone = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(clone.simulator.states, env.simulator.states)
    env.close()


def test_global_state_for_centralized_critics():
    env = small_env(max_cycles=5)
    with pytest.raises(RuntimeError, match="reset"):
        env.state()
    env.reset(seed=0)
    env.step(zero_actions(env))
    s = env.state()
    assert env.state_space.contains(s)
    dec = env.state_layout.decode(s)
    sim = env.simulator
    np.testing.assert_allclose(dec.groups.weights, sim.group_truth.weights, rtol=1e-6)
    np.testing.assert_allclose(dec.groups.means, sim.group_truth.means, atol=1e-5)
    np.testing.assert_allclose(dec.groups.weights.sum(), sim.n_alive, rtol=1e-6)
