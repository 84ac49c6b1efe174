"""Tests of envs.multiagent_vector.RFSSwarmMultiAgentVectorEnv: B swarms of the PettingZoo task.

* Without randomness (no actuation noise, births or deaths, every agent detected, no clutter,
  noiseless sensors) a swarm of the batch and the PettingZoo parallel env are the same
  deterministic system: observations, rewards (shared, difference, local), terminations,
  truncations, per-agent infos and ``state()`` are compared agent by agent.
* With randomness: births and deaths against their Poisson / binomial laws, the id and slot
  bookkeeping (fresh ids, newborns with reward 0, zeros outside the reported agents), the time
  limit and the NEXT_STEP autoreset step by step, extinction.
* Seeds: bit-identical batches, swarm ``i`` of ``reset(seed=s)`` equal to a batch of one with
  ``seed=s + i``, masked resets that leave the other swarms' trajectories bit-identical.
* The parallel env is the batch of one: with randomness (births, deaths, noise, clutter) it is
  swarm ``b`` of a batch reset with the same seed, bit for bit (shared, difference and local
  rewards, dicts, infos, ``state()``). (The single ``SwarmSimulator`` is compared with the
  batched simulator in ``tests/swarm/test_batch.py`` and ``test_batch_agents.py``.)
* Bad inputs.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import rfs_swarm_env.swarm.batch_agents as batch_agents
import rfs_swarm_env.swarm.batch_observers as batch_observers
import rfs_swarm_env.swarm.observers as observers
from rfs_swarm_env.envs.multiagent_vector import RFSSwarmMultiAgentVectorEnv
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv

# no randomness in the world: no actuation noise, births or deaths; every neighbour detected,
# no clutter (the sensors' position noise is switched off by the `noiseless_sensors` fixture:
# the config's noise_std must stay > 0, it is the filters' measurement covariance)
DETERMINISTIC = {
    "n_agents": 16,
    "dynamics": {"actuation_noise_std": 0.0},
    "birth": {"enabled": False},
    "survival": {"enabled": False},
    "sensing": {
        "detection_prob": 1.0,
        "clutter_rate": 0.0,
        "global_detection_prob": 1.0,
        "global_clutter_rate": 0.0,
    },
}
# small swarm with frequent births and deaths
RANDOM = {
    "n_agents": 12,
    "birth": {"rate": 0.5},
    "survival": {"survival_prob": 0.97},
    "initial": {"position_std": 1.0},
}
PER_AGENT_INFO = ("control_cost", "difference_divergence", "local_divergence")
SWARM_INFO = ("divergence_truth", "divergence_estimate", "n_alive", "births", "deaths")


def _noiseless(scan):
    @functools.wraps(scan)
    def wrapped(*args, **kwargs):
        kwargs["noise_std"] = 0.0
        return scan(*args, **kwargs)

    return wrapped


@pytest.fixture
def noiseless_sensors(monkeypatch):
    """Both simulators' sensors without position noise (the filters keep their model)."""
    monkeypatch.setattr(observers, "agent_scan", _noiseless(observers.agent_scan))
    monkeypatch.setattr(observers, "global_scan", _noiseless(observers.global_scan))
    monkeypatch.setattr(batch_agents, "agent_scans", _noiseless(batch_agents.agent_scans))
    monkeypatch.setattr(batch_observers, "global_scans", _noiseless(batch_observers.global_scans))


def _initial_states(n: int, seed: int = 0) -> np.ndarray:
    """``n`` agents in four blobs at the default initial means (+-6, +-6), a few per group."""
    rng = np.random.default_rng(seed)
    centres = np.array([[6.0, 6.0], [-6.0, 6.0], [-6.0, -6.0], [6.0, -6.0]])
    pos = centres[np.arange(n) % 4] + rng.normal(0.0, 0.8, (n, 2))
    return np.column_stack([pos, rng.normal(0.0, 0.2, (n, 2))])


def _index(name: str) -> int:
    return int(name.split("_")[1])


def _compare_to_parallel(vec, b, out_v, out_p) -> np.ndarray:
    """Swarm ``b`` of the batch's ``reset`` / ``step`` output ``out_v`` against the parallel
    env's ``out_p``, agent by agent: the observations, and of a step the rewards, terminations
    and truncations; every slot the parallel env does not report holds zeros / False in the
    batch. Returns the ids of the agents the parallel env reports, in its order."""
    obs_v, obs_p = out_v[0], out_p[0]
    ids = np.array([_index(a) for a in obs_p], dtype=np.int64)
    rest = np.setdiff1d(np.arange(vec.capacity), ids)
    np.testing.assert_allclose(obs_v[b, ids], np.stack([obs_p[a] for a in obs_p]), atol=1e-5)
    assert not obs_v[b, rest].any()
    if len(out_v) == 2:  # reset: (obs, infos)
        return ids
    rew_v, rew_p = out_v[1], out_p[1]
    np.testing.assert_allclose(rew_v[b, ids], [rew_p[a] for a in obs_p], rtol=1e-12, atol=1e-12)
    assert not rew_v[b, rest].any()
    for name, v, p in zip(("terminations", "truncations"), out_v[2:4], out_p[2:4], strict=True):
        np.testing.assert_array_equal(v[b, ids], [p[a] for a in obs_p], err_msg=name)
        assert not v[b, rest].any(), name
    return ids


# --------------------------------------------------------------------------- vs parallel env
@pytest.mark.parametrize(
    ("team_reward", "local_weight", "observer"),
    [
        ("shared", 0.0, "per_agent"),
        ("shared", 0.5, "both"),
        ("difference", 0.0, "per_agent"),
        ("difference", 0.5, "both"),
    ],
)
def test_each_swarm_is_the_parallel_env_without_randomness(
    noiseless_sensors, team_reward, local_weight, observer
):
    T, B = 8, 2
    kw = dict(
        DETERMINISTIC,
        max_cycles=T,
        observer=observer,
        team_reward=team_reward,
        local_reward_weight=local_weight,
    )
    vec = RFSSwarmMultiAgentVectorEnv(B, **kw)
    par = RFSSwarmParallelEnv(**kw)
    assert vec.capacity == par.simulator.capacity == 16
    assert vec.single_observation_space == par.observation_space("agent_0")
    assert vec.observation_space.shape == (B, 16, vec.single_observation_space.shape[0])
    x0 = _initial_states(16)
    # different seeds: nothing random is left, so the streams must not matter
    out_v = vec.reset(seed=3, options={"initial_states": x0})
    out_p = par.reset(seed=11, options={"initial_states": x0})
    for b in range(B):
        _compare_to_parallel(vec, b, out_v, out_p)
        np.testing.assert_array_equal(vec.state()[b], par.state())
    np.testing.assert_array_equal(out_v[1]["born"], np.ones((B, 16), bool))
    rng = np.random.default_rng(1)
    for t in range(T):
        a = rng.uniform(-1.2, 1.2, (16, 2)).astype(np.float32)  # some out of the box: clipped
        out_v = vec.step(np.broadcast_to(a, (B, 16, 2)))
        out_p = par.step({n: a[_index(n)] for n in par.agents})
        obs_v, _, term_v, trunc_v, info_v = out_v
        obs_p, info_p = out_p[0], out_p[4]
        assert len(obs_p) == 16
        for b in range(B):
            ids = _compare_to_parallel(vec, b, out_v, out_p)
            for key in PER_AGENT_INFO:
                present = key == "control_cost" or (
                    key == "difference_divergence" and team_reward == "difference"
                )
                present |= key == "local_divergence" and local_weight > 0
                assert (key in info_v) == present, key
                if present:
                    np.testing.assert_allclose(
                        info_v[key][b, ids], [info_p[n][key] for n in obs_p], rtol=1e-12, atol=1e-14
                    )
            for key in SWARM_INFO:
                np.testing.assert_allclose(info_v[key][b], info_p["agent_0"][key], rtol=1e-12)
            np.testing.assert_array_equal(vec.state()[b], par.state())
        assert not info_v["born"].any() and info_v["acted"].all() and not info_v["reset"].any()
        # the agents' own filters see their 3 neighbours (the estimates compared are not empty)
        weights = obs_v[..., vec.observation_layout.slices()["component_weights"]]
        np.testing.assert_allclose(weights.sum(axis=-1), 3.0, atol=0.2)
        # the per-agent infos' values, from the parallel env's own formula
        cost = vec.config.reward.control_cost * np.sum(
            (np.clip(a.astype(np.float64), -1, 1) * vec.config.max_accel) ** 2, axis=1
        )
        np.testing.assert_allclose(info_v["control_cost"][0], cost, rtol=1e-12)
        assert trunc_v.all() == (t == T - 1) and not term_v.any()
    assert par.agents == []
    # the step after the time limit: the NEXT_STEP reset of every swarm
    obs_v, rew_v, term_v, trunc_v, info_v = vec.step(np.zeros((B, 16, 2)))
    assert info_v["reset"].all() and not rew_v.any() and not (term_v | trunc_v).any()
    np.testing.assert_array_equal(info_v["born"], np.ones((B, 16), bool))
    np.testing.assert_array_equal(info_v["episode"], [2, 2])


def test_extinction_matches_parallel_env_and_restarts_next_step(noiseless_sensors):
    kw = dict(DETERMINISTIC, survival={"survival_prob": 0.0}, max_cycles=10, observer="per_agent")
    kw["local_reward_weight"] = 0.3
    vec = RFSSwarmMultiAgentVectorEnv(2, **kw)
    par = RFSSwarmParallelEnv(**kw)
    x0 = _initial_states(16, seed=4)
    vec.reset(seed=0, options={"initial_states": x0})
    par.reset(seed=0, options={"initial_states": x0})
    a = np.random.default_rng(2).uniform(-1, 1, (16, 2)).astype(np.float32)
    out_v = vec.step(np.stack([a, a]))
    out_p = par.step({n: a[_index(n)] for n in par.agents})
    obs_p, _, term_p, trunc_p, info_p = out_p
    info_v = out_v[4]
    assert par.agents == [] and all(term_p.values()) and not any(trunc_p.values())
    for b in range(2):
        ids = _compare_to_parallel(vec, b, out_v, out_p)
        np.testing.assert_allclose(
            info_v["local_divergence"][b, ids], [info_p[n]["local_divergence"] for n in obs_p]
        )
        np.testing.assert_array_equal(vec.state()[b], par.state())
    np.testing.assert_array_equal(info_v["n_alive"], [0, 0])
    assert not info_v["alive"].any() and info_v["acted"].all()
    # extinction ends the episode: the next step restarts both swarms
    _, rew_v, term_v, trunc_v, info_v = vec.step(np.zeros((2, 16, 2)))
    assert info_v["reset"].all() and not rew_v.any() and not (term_v | trunc_v).any()
    np.testing.assert_array_equal(info_v["born"], np.ones((2, 16), bool))
    np.testing.assert_array_equal(info_v["episode"], [2, 2])
    assert not info_v["acted"].any() and not info_v["local_divergence"].any()


# --------------------------------------------------------------------------- laws and bookkeeping
@pytest.fixture(scope="module")
def random_rollout():
    """A seeded rollout of 32 swarms x 60 steps (one episode) with births and deaths."""
    B, T = 32, 60
    env = RFSSwarmMultiAgentVectorEnv(B, max_cycles=T, observer="per_agent", **RANDOM)
    obs, info = env.reset(seed=123)
    steps = [(obs, None, None, None, info)]
    rng = np.random.default_rng(5)
    for _ in range(T):
        steps.append(env.step(rng.uniform(-1, 1, env.action_space.shape)))
    return env, steps


def test_births_are_poisson_and_deaths_binomial(random_rollout):
    _env, steps = random_rollout
    rate, ps = RANDOM["birth"]["rate"], RANDOM["survival"]["survival_prob"]
    births = np.stack([s[4]["births"] for s in steps[1:]])  # (T, B)
    deaths = np.stack([s[2].sum(axis=1) for s in steps[1:]])
    at_risk = np.stack([s[4]["acted"].sum(axis=1) for s in steps[1:]])
    assert not any(s[4]["births_dropped"].any() for s in steps[1:])
    # births: Poisson(rate) per swarm and step (mean, dispersion, P(0))
    n = births.size
    assert abs(births.sum() - rate * n) < 4 * np.sqrt(rate * n)
    dispersion = births.var(ddof=1) / births.mean()
    assert abs(dispersion - 1) < 4 * np.sqrt(2 / (n - 1))
    p0 = np.exp(-rate)
    assert abs(np.mean(births == 0) - p0) < 4 * np.sqrt(p0 * (1 - p0) / n)
    # deaths: Binomial(alive before the step, 1 - p_s)
    q = 1 - ps
    m = at_risk.sum()
    assert abs(deaths.sum() - q * m) < 4 * np.sqrt(m * q * ps)
    np.testing.assert_array_equal(deaths, np.stack([s[4]["deaths"] for s in steps[1:]]))


def test_ids_rewards_and_reported_slots(random_rollout):
    env, steps = random_rollout
    B, C = env.num_envs, env.capacity
    ever = steps[0][4]["born"].copy()  # ids used so far
    np.testing.assert_array_equal(ever, np.broadcast_to(np.arange(C) < 12, (B, C)))
    alive = steps[0][4]["alive"]
    for t, (obs, rew, term, trunc, info) in enumerate(steps[1:], start=1):
        last = t == len(steps) - 1
        acted, born = info["acted"], info["born"]
        np.testing.assert_array_equal(acted, alive)
        assert not (born & ever).any()  # an id is never reused within an episode
        # newborns take the next unused ids, in order
        used = ever.sum(axis=1)
        k = born.sum(axis=1)
        expect = (np.arange(C) >= used[:, None]) & (np.arange(C) < (used + k)[:, None])
        np.testing.assert_array_equal(born, expect)
        if not last:  # the truncating step's newborns are not reported
            np.testing.assert_array_equal(k, info["births"])
        ever |= born | info["alive"]
        report = acted | born
        assert not obs[~report].any() and not rew[~report].any()
        assert np.all(np.any(obs[report] != 0, axis=-1))
        assert not rew[born].any() and np.all(rew[acted] < 0)
        np.testing.assert_array_equal(term, acted & ~info["alive"])
        np.testing.assert_array_equal(trunc, acted & info["alive"] & last)
        np.testing.assert_array_equal(info["n_alive"], info["alive"].sum(axis=1))
        np.testing.assert_array_equal(info["episode"], np.ones(B))
        assert not info["reset"].any()
        alive = info["alive"]
    # the time limit truncates every alive agent of every swarm at once
    assert steps[-1][3].any(axis=1).all()


def test_time_limit_and_next_step_autoreset_per_swarm():
    T = 4
    env = RFSSwarmMultiAgentVectorEnv(
        3, max_cycles=T, observer="per_agent", **{**RANDOM, "birth": {"rate": 3.0}}
    )
    twin = RFSSwarmMultiAgentVectorEnv(
        3, max_cycles=T, observer="per_agent", **{**RANDOM, "birth": {"rate": 3.0}}
    )
    for e in (env, twin):
        e.reset(seed=9)
        e.step(np.zeros(e.action_space.shape))
        # swarm 1 restarts one step later than the others: it reaches the limit one step later
        e.reset(options={"reset_mask": np.array([False, True, False])})
    rng = np.random.default_rng(0)
    for t in range(2, T + 1):
        a = rng.uniform(-1, 1, env.action_space.shape)
        obs, rew, term, trunc, info = env.step(a)
        twin.step(a)
        limit = np.array([t == T, False, t == T])
        np.testing.assert_array_equal(trunc, info["acted"] & info["alive"] & limit[:, None])
        if t == T:
            assert info["births"][[0, 2]].sum() > 0  # births in the truncating step ...
            assert not info["born"][[0, 2]].any()  # ... are not reported
    # next step: swarms 0 and 2 restart, swarm 1 truncates (and does not see the others'
    # actions: the twin gives swarms 0 and 2 other actions)
    a = rng.uniform(-1, 1, env.action_space.shape)
    b = a.copy()
    b[[0, 2]] = -a[[0, 2]]
    obs, rew, term, trunc, info = env.step(a)
    obs2, rew2, term2, trunc2, _info2 = twin.step(b)
    for x, y in zip((obs, rew, term, trunc), (obs2, rew2, term2, trunc2), strict=True):
        np.testing.assert_array_equal(x[1], y[1])
    np.testing.assert_array_equal(info["reset"], [True, False, True])
    np.testing.assert_array_equal(info["episode"], [2, 2, 2])
    for s in (0, 2):
        assert not rew[s].any() and not term[s].any() and not trunc[s].any()
        assert not info["acted"][s].any() and not info["control_cost"][s].any()
        np.testing.assert_array_equal(info["born"][s], np.arange(env.capacity) < 12)
        np.testing.assert_array_equal(info["born"][s], info["alive"][s])
        assert info["step"][s] == 0 and info["n_alive"][s] == 12
        assert not obs[s, 12:].any() and np.all(np.any(obs[s, :12] != 0, axis=-1))
    assert trunc[1].any() and np.array_equal(trunc[1], info["acted"][1] & info["alive"][1])
    assert info["step"][1] == T
    # then swarm 1 restarts, and 0 and 2 go on with their new episodes
    obs, rew, term, trunc, info = env.step(np.zeros(env.action_space.shape))
    np.testing.assert_array_equal(info["reset"], [False, True, False])
    np.testing.assert_array_equal(info["episode"], [2, 3, 2])
    np.testing.assert_array_equal(info["step"], [1, 0, 1])


def test_extinction_ends_the_episode_with_randomness():
    env = RFSSwarmMultiAgentVectorEnv(
        8, max_cycles=50, observer="per_agent", **{**RANDOM, "survival": {"survival_prob": 0.0}}
    )
    env.reset(seed=1)
    obs, rew, term, trunc, info = env.step(np.zeros(env.action_space.shape))
    # every agent alive before the step died; newborns of the step may still be alive
    np.testing.assert_array_equal(term, info["acted"])
    assert info["acted"].sum() == 8 * 12 and not trunc.any()
    assert np.all(rew[info["acted"]] < 0) and not rew[info["born"]].any()
    assert not obs[~(info["acted"] | info["born"])].any()
    extinct = info["n_alive"] == 0
    assert extinct.any() and not extinct.all()  # some swarms got a newborn in the step
    _obs, _rew, term, trunc, info = env.step(np.zeros(env.action_space.shape))
    np.testing.assert_array_equal(info["reset"], extinct)
    np.testing.assert_array_equal(info["episode"], 1 + extinct)


# --------------------------------------------------------------------------- seeds
def _rollout(env, seed, n, actions_seed=0):
    out = [env.reset(seed=seed)]
    rng = np.random.default_rng(actions_seed)
    for _ in range(n):
        a = rng.uniform(-1, 1, (env.num_envs, env.capacity, 2))
        out.append(env.step(a))
    return out


def _assert_same(x, y):
    if isinstance(x, dict):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    elif isinstance(x, (tuple, list)):
        assert len(x) == len(y)
        for u, v in zip(x, y, strict=True):
            _assert_same(u, v)
    else:
        np.testing.assert_array_equal(x, y)


def test_same_seed_gives_bit_identical_batches():
    kw = dict(max_cycles=6, **RANDOM)
    a = _rollout(RFSSwarmMultiAgentVectorEnv(3, **kw), 42, 8)
    b = _rollout(RFSSwarmMultiAgentVectorEnv(3, **kw), 42, 8)
    _assert_same(a, b)  # through the time limit and the autoreset
    c = _rollout(RFSSwarmMultiAgentVectorEnv(3, **kw), 43, 8)
    assert not np.array_equal(a[-1][0], c[-1][0])
    # swarms of one batch differ from each other
    assert not np.array_equal(a[3][0][0], a[3][0][1])


def test_swarm_i_of_a_batch_is_a_batch_of_one_with_seed_plus_i():
    kw = dict(max_cycles=20, **RANDOM)
    batch = RFSSwarmMultiAgentVectorEnv(3, **kw)
    singles = [RFSSwarmMultiAgentVectorEnv(1, **kw) for _ in range(3)]
    obs, _ = batch.reset(seed=7)
    for i, s in enumerate(singles):
        np.testing.assert_array_equal(obs[i], s.reset(seed=7 + i)[0][0])
    rng = np.random.default_rng(3)
    events = 0
    for _ in range(6):
        a = rng.uniform(-1, 1, batch.action_space.shape)
        obs, rew, term, _trunc, info = batch.step(a)
        events += info["born"].sum() + term.sum()
        for i, s in enumerate(singles):
            o, r, te, _tr, inf = s.step(a[i : i + 1])
            np.testing.assert_array_equal(obs[i], o[0])
            np.testing.assert_array_equal(rew[i], r[0])
            np.testing.assert_array_equal(term[i], te[0])
            np.testing.assert_array_equal(info["born"][i], inf["born"][0])
        np.testing.assert_array_equal(batch.state(), np.concatenate([s.state() for s in singles]))
    assert events > 0  # the comparison went through births or deaths


def test_reset_mask_leaves_the_other_swarms_bit_identical():
    kw = dict(max_cycles=30, **RANDOM)
    env = RFSSwarmMultiAgentVectorEnv(3, **kw)
    ref = RFSSwarmMultiAgentVectorEnv(3, **kw)
    one = RFSSwarmMultiAgentVectorEnv(1, **kw)
    env.reset(seed=[1, 2, 3])
    ref.reset(seed=[1, 2, 3])
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-1, 1, env.action_space.shape)
        env.step(a)
        ref.step(a)
    mask = np.array([False, True, False])
    obs, info = env.reset(seed=[None, 99, None], options={"reset_mask": mask})
    o1, _ = one.reset(seed=99)
    np.testing.assert_array_equal(obs[1], o1[0])
    assert not obs[[0, 2]].any()  # only the reset swarm's agents are reported
    np.testing.assert_array_equal(info["born"][1], np.arange(env.capacity) < 12)
    assert not info["born"][[0, 2]].any()
    np.testing.assert_array_equal(env.episode, [1, 2, 1])
    for _ in range(6):
        a = rng.uniform(-1, 1, env.action_space.shape)
        obs, rew, term, _trunc, info = env.step(a)
        obs_r, rew_r, term_r, _trunc_r, info_r = ref.step(a)
        obs_1, rew_1, *_ = one.step(a[1:2])
        for x, y in ((obs, obs_r), (rew, rew_r), (term, term_r), (info["born"], info_r["born"])):
            np.testing.assert_array_equal(x[[0, 2]], y[[0, 2]])
        np.testing.assert_array_equal(obs[1], obs_1[0])
        np.testing.assert_array_equal(rew[1], rew_1[0])
    np.testing.assert_array_equal(env.state()[[0, 2]], ref.state()[[0, 2]])


# --------------------------------------------------------------------------- bad inputs
def test_bad_inputs():
    env = RFSSwarmMultiAgentVectorEnv(2, max_cycles=10, **RANDOM)
    B, C = 2, env.capacity
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((B, C, 2)))
    with pytest.raises(ValueError, match="first reset"):
        env.reset(options={"reset_mask": np.array([True, False])})
    env.reset(seed=0)
    for shape in ((B, C), (B, C, 3), (B - 1, C, 2), (B, C - 1, 2), (B * C, 2)):
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(shape))
    with pytest.raises(TypeError):
        env.step(np.zeros((B, C, 2), dtype=complex))
    for bad in (np.nan, np.inf):
        a = np.zeros((B, C, 2))
        a[1, 3, 0] = bad  # agent 3 of swarm 1 is alive
        with pytest.raises(ValueError, match="NaN"):
            env.step(a)
    for mask in (np.array([True]), np.array([1, 0]), np.ones(3, bool), [[True, True]]):
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": mask})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="option"):
        env.reset(options={"target": None})


def test_actions_of_empty_slots_are_ignored_and_out_of_box_clipped():
    kw = dict(max_cycles=10, **RANDOM)
    env = RFSSwarmMultiAgentVectorEnv(2, **kw)
    twin = RFSSwarmMultiAgentVectorEnv(2, **kw)
    env.reset(seed=5)
    twin.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-3, 3, env.action_space.shape)
        free = ~env.sim.alive  # dead and unborn slots
        assert free.any()
        junk = a.copy()
        junk[free] = np.where(rng.random(junk[free].shape) < 0.5, np.nan, np.inf)
        out = env.step(junk)
        ref = twin.step(np.clip(a, -1, 1))
        _assert_same(out, ref)


def test_the_restarted_episode_does_not_depend_on_the_ignored_actions():
    kw = {**RANDOM, "max_cycles": 3}
    envs = [RFSSwarmMultiAgentVectorEnv(1, **kw) for _ in range(2)]
    rng = np.random.default_rng(0)
    for e in envs:
        e.reset(seed=0)
    for _ in range(3):
        a = rng.uniform(-1, 1, envs[0].action_space.shape)
        for e in envs:
            e.step(a)
    a = rng.uniform(-1, 1, envs[0].action_space.shape)
    nan = np.full_like(a, np.nan)  # even NaN: every action of a restarting swarm is ignored
    out = [envs[0].step(a), envs[1].step(nan)]
    assert out[0][4]["reset"].all() and out[1][4]["reset"].all()
    np.testing.assert_array_equal(out[0][0], out[1][0])


def test_a_batch_beyond_the_memory_limit_is_refused_before_allocating():
    from rfs_swarm_env import MemoryLimitError

    with pytest.raises(MemoryLimitError, match="num_envs"):
        RFSSwarmMultiAgentVectorEnv(10**6, n_agents=20)
    # the env's own observation arrays count too: within the simulator's limit, beyond the env's
    with pytest.raises(MemoryLimitError, match="observations"):
        RFSSwarmMultiAgentVectorEnv(4, n_agents=20, n_observed_components=4000, memory_limit_gb=0.3)


# --------------------------------------------------------------------------- the B = 1 view
@pytest.mark.parametrize(
    ("team_reward", "local_weight"), [("shared", 0.0), ("shared", 0.5), ("difference", 0.5)]
)
def test_parallel_env_is_swarm_b_of_a_batch_bit_for_bit(team_reward, local_weight):
    """The parallel env (a batch of one) reset with seed s1 is swarm 1 of a batch reset with
    seeds [s0, s1, s2], through births, deaths and the time limit, under the same actions."""
    T = 25
    kw = dict(RANDOM, max_cycles=T, team_reward=team_reward, local_reward_weight=local_weight)
    vec = RFSSwarmMultiAgentVectorEnv(3, **kw)
    par = RFSSwarmParallelEnv(**kw)
    seeds = [5, 17, 29]
    obs_v, info_v = vec.reset(seed=seeds)
    obs_p, info_p = par.reset(seed=seeds[1])
    ids = np.flatnonzero(info_v["born"][1])
    assert par.agents == [f"agent_{i}" for i in ids]
    np.testing.assert_array_equal(obs_v[1, ids], np.stack([obs_p[a] for a in par.agents]))
    np.testing.assert_array_equal(vec.state()[1], par.state())
    rng = np.random.default_rng(8)
    births = deaths = 0
    keys = {"control_cost"}
    keys |= {"local_divergence"} if local_weight > 0 else set()
    keys |= {"difference_divergence"} if team_reward == "difference" else set()
    for t in range(T):
        a = rng.uniform(-1.2, 1.2, vec.action_space.shape)
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(a)
        obs_p, rew_p, term_p, trunc_p, info_p = par.step({n: a[1, _index(n)] for n in par.agents})
        report = np.flatnonzero(info_v["acted"][1] | info_v["born"][1])
        names = [f"agent_{i}" for i in report]
        assert list(obs_p) == list(rew_p) == list(term_p) == list(trunc_p) == names
        np.testing.assert_array_equal(obs_v[1, report], np.stack([obs_p[n] for n in names]))
        for v, p in ((rew_v, rew_p), (term_v, term_p), (trunc_v, trunc_p)):
            np.testing.assert_array_equal(v[1, report], [p[n] for n in names])
        assert set(PER_AGENT_INFO) & set(info_v) == keys
        for n, i in zip(names, report, strict=True):
            assert info_p[n]["id"] == i and info_p[n]["group"] == vec.sim.groups[1, i]
            for key in keys:
                assert info_p[n][key] == info_v[key][1, i], key
            for key in SWARM_INFO + ("births_dropped", "ospa_agents"):
                assert info_p[n][key] == info_v[key][1], key
        np.testing.assert_array_equal(vec.state()[1], par.state())
        np.testing.assert_array_equal(par.simulator.states, vec.sim.states[1])
        births += int(info_v["born"][1].sum())
        deaths += int(term_v[1].sum())
        if t < T - 1:
            assert par.agents == [f"agent_{i}" for i in np.flatnonzero(info_v["alive"][1])]
    assert births > 2 and deaths > 2  # the comparison went through births and deaths
    assert par.agents == [] and trunc_v[1].any()
    with pytest.raises(RuntimeError, match="episode is over"):
        par.step({})
