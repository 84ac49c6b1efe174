"""Tests of rfs_swarm_env.envs.vector_env: the native vector env against Gymnasium's contract and
against independent single envs (bit for bit where nothing is random, statistically where it is).

Gymnasium 1.2 has no checker for vector envs (``gymnasium.utils.env_checker.check_env`` takes a
single ``gymnasium.Env``; it runs on the single env in test_gymnasium_env.py), so its checks are
written out here: batched spaces, observations in the space, dtypes, vector info with ``_key``
masks, seeding, ``metadata["autoreset_mode"]`` and the NEXT_STEP semantics, compared with
Gymnasium's own ``SyncVectorEnv`` over single envs and exercised through Gymnasium's vector
wrappers (``RecordEpisodeStatistics``, ``DictInfoToList``).
"""

from __future__ import annotations

import gc
import os
import sys
import tracemalloc

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import rfs_swarm_env
from rfs_swarm_env import MemoryLimitError, RFSSwarmVectorEnv
from rfs_swarm_env.envs.registration import ENV_IDS
from rfs_swarm_env.swarm.batch import BATCH_INFO_KEYS

FAST = {"observer": "none", "n_agents": 20}
INFO_KEYS = BATCH_INFO_KEYS


def _vec(num_envs: int, **kwargs) -> RFSSwarmVectorEnv:
    env = gym.make_vec("RFSSwarm-v0", num_envs=num_envs, **kwargs)
    assert isinstance(env, RFSSwarmVectorEnv)
    return env


def _actions(env: RFSSwarmVectorEnv, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    return [rng.uniform(-1.0, 1.0, shape).astype(np.float32) for _ in range(n)]


def _check_info(info: dict, n: int, rows: np.ndarray | None = None) -> None:
    for key in INFO_KEYS:
        assert isinstance(info[key], np.ndarray) and info[key].shape == (n,), key
        mask = info[f"_{key}"]
        assert mask.dtype == np.bool_ and mask.shape == (n,), key
        np.testing.assert_array_equal(mask, np.ones(n, bool) if rows is None else rows)
    assert set(info) == set(INFO_KEYS) | {f"_{k}" for k in INFO_KEYS}


# --------------------------------------------------------------------------- Gymnasium contract
def test_vector_env_contract() -> None:
    B = 3
    env = _vec(B, n_agents=30)
    single = gym.make("RFSSwarm-v0", n_agents=30)
    assert isinstance(env, gym.vector.VectorEnv) and env.unwrapped is env
    assert env.num_envs == B and env.spec is not None and env.spec.id == "RFSSwarm-v0"
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == 10
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space == batch_space(single.observation_space, B)
    assert env.action_space == batch_space(single.action_space, B)
    assert env.observation_space.shape == (B, *single.observation_space.shape)
    assert env.action_space.shape == (B, *single.action_space.shape)
    assert env.zero_action().shape == env.action_space.shape
    np.testing.assert_array_equal(env.zero_action()[1], single.unwrapped.zero_action())
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in env.observation_space
    _check_info(info, B)
    assert info["step"].tolist() == [0] * B and info["n_alive"].tolist() == [30] * B
    env.action_space.seed(0)
    for _ in range(4):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and obs.shape == (B, *single.observation_space.shape)
        assert obs in env.observation_space
        assert all(row in env.single_observation_space for row in obs)
        assert reward.shape == (B,) and reward.dtype == np.float64 and np.all(np.isfinite(reward))
        assert terminated.shape == truncated.shape == (B,)
        assert terminated.dtype == truncated.dtype == np.bool_
        _check_info(info, B)
    assert info["step"].tolist() == [4] * B
    np.testing.assert_allclose(info["time"], 4 * env.config.dt)
    np.testing.assert_allclose(obs[:, -1], 4 * env.config.dt, rtol=1e-6)  # the time entry
    # explicit vector_entry_point mode is the same class
    explicit = gym.make_vec(
        "RFSSwarm-v0", num_envs=2, vectorization_mode="vector_entry_point", **FAST
    )
    assert isinstance(explicit, RFSSwarmVectorEnv)
    for e in (env, explicit, single):
        e.close()
    env.close()  # twice is fine


def test_spaces_metadata_and_info_match_sync_vector_env() -> None:
    native = _vec(1, n_agents=30)
    sync = gym.make_vec("RFSSwarm-v0", num_envs=1, vectorization_mode="sync", n_agents=30)
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    assert native.single_observation_space == sync.single_observation_space
    assert native.single_action_space == sync.single_action_space
    assert native.observation_space == sync.observation_space
    assert native.action_space == sync.action_space
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"]
    assert native.metadata["render_fps"] == sync.metadata["render_fps"]
    assert set(native.metadata) <= set(sync.metadata)
    (o1, i1), (o2, i2) = native.reset(seed=0), sync.reset(seed=0)
    assert o1.shape == o2.shape and o1.dtype == o2.dtype
    a = native.zero_action()
    (o1, r1, t1, u1, i1), (o2, r2, t2, u2, i2) = native.step(a), sync.step(a)
    assert r1.dtype == r2.dtype and t1.dtype == t2.dtype and u1.dtype == u2.dtype
    assert set(i1) <= set(i2)  # the sync env adds ids and OSPA
    for key in i1:
        assert i1[key].dtype == i2[key].dtype and i1[key].shape == i2[key].shape, key
    native.close()
    sync.close()


def test_gymnasium_vector_wrappers() -> None:
    from gymnasium.wrappers.vector import DictInfoToList, RecordEpisodeStatistics

    env = RecordEpisodeStatistics(_vec(2, max_steps=3, **FAST))
    env.reset(seed=0)
    rewards = []
    for _ in range(3):
        _, r, _, truncated, info = env.step(env.unwrapped.zero_action())
        rewards.append(r)
    assert truncated.all() and info["_episode"].all()
    np.testing.assert_array_equal(info["episode"]["l"], [3, 3])
    np.testing.assert_allclose(info["episode"]["r"], np.sum(rewards, axis=0))
    lists = DictInfoToList(_vec(3, **FAST))
    _, infos = lists.reset(seed=0)
    assert isinstance(infos, list) and len(infos) == 3
    _, _, _, _, infos = lists.step(lists.unwrapped.zero_action())
    assert all(set(i) == set(INFO_KEYS) and i["step"] == 1 for i in infos)


# --------------------------------------------------------------------------- seeding
def _rollout(env: RFSSwarmVectorEnv, actions: list[np.ndarray], seed) -> list:
    out = [env.reset(seed=seed)[0]]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out += [obs, reward, terminated, truncated, env.sim.states.copy()]
        out += [info[k] for k in INFO_KEYS]
    return out


def _equal(a: list, b: list) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_seeded_batches_are_bit_identical() -> None:
    kwargs = {"n_agents": 25, "max_steps": 5, "birth": {"rate": 1.0}}
    a, b = _vec(3, **kwargs), _vec(3, **kwargs)
    actions = _actions(a, 12)  # crosses two autoresets
    first = _rollout(a, actions, 5)
    assert _equal(first, _rollout(b, actions, 5))
    assert _equal(first, _rollout(a, actions, [5, 6, 7]))  # an int seed s gives env i s + i
    assert not _equal(first, _rollout(b, actions, 6))
    # reset(seed=s) of B = 4: env i is env 0 of B = 1 reset with seed s + i
    four = _vec(4, **kwargs)
    actions = _actions(four, 12, seed=1)
    together = _rollout(four, actions, 40)
    one = _vec(1, **kwargs)
    for i in range(4):
        alone = _rollout(one, [x[i : i + 1] for x in actions], 40 + i)
        assert _equal([x[i : i + 1] for x in together], alone), i
    # unseeded first resets differ; an unseeded later reset continues the seeded stream
    # (the first observation is the prior's, the same for every seed: compare the agents)
    c, d = _vec(2, **kwargs), _vec(2, **kwargs)
    c.reset()
    d.reset()
    assert not np.array_equal(c.sim.states, d.sim.states)
    c.reset(seed=3)
    d.reset(seed=3)
    c.step(c.zero_action())
    d.step(d.zero_action())
    c.reset()
    d.reset(seed=[None, None])
    np.testing.assert_array_equal(c.sim.states, d.sim.states)
    np.testing.assert_array_equal(c.step(actions[0][:2])[0], d.step(actions[0][:2])[0])


def test_resetting_one_env_leaves_the_others_unchanged() -> None:
    kwargs = {"n_agents": 25, "birth": {"rate": 1.0}, "survival_prob": 0.99}
    B = 3
    runs = []
    for reset_middle in (False, True):
        env = _vec(B, **kwargs)
        actions = _actions(env, 12, seed=2)
        env.reset(seed=[10, 11, 12])
        for a in actions[:4]:
            last = env.step(a)[0]
        if reset_middle:
            mask = np.array([False, True, False])
            obs, info = env.reset(seed=[None, 99, None], options={"reset_mask": mask})
            np.testing.assert_array_equal(obs[[0, 2]], last[[0, 2]])  # the others' current obs
            assert obs[1, -1] == 0.0 and info["step"].tolist() == [4, 0, 4]
            _check_info(info, B, rows=mask)
        trajectory = []
        for a in actions[4:]:
            obs, reward, _, _, info = env.step(a)
            trajectory.append(
                (
                    obs[[0, 2]],
                    reward[[0, 2]],
                    env.sim.states[[0, 2]].copy(),
                    info["n_alive"][[0, 2]],
                )
            )
            if reset_middle:
                trajectory[-1] += (obs[1], reward[1])
        runs.append(trajectory)
    for plain, masked in zip(*runs, strict=True):
        for x, y in zip(plain, masked[:4], strict=True):
            np.testing.assert_array_equal(x, y)
    # the reset env runs as env 0 of a fresh B = 1 env reset with the same seed
    one = _vec(1, **kwargs)
    one.reset(seed=99)
    for a, step in zip(actions[4:], runs[1], strict=True):
        obs, reward, *_ = one.step(a[1:2])
        np.testing.assert_array_equal(obs[0], step[4])
        assert reward[0] == step[5]


# --------------------------------------------------------------------------- autoreset
def test_next_step_autoreset_step_by_step() -> None:
    kwargs = {"max_steps": 3, **FAST}
    B = 2
    envs = [_vec(B, **kwargs), _vec(B, **kwargs)]
    records = []
    for variant, env in enumerate(envs):
        actions = _actions(env, 7, seed=3)
        if variant:  # env 0's action at its autoreset step is ignored
            actions[3][0] = 1.0
        obs0, _ = env.reset(seed=0)
        rec = []
        rec.append(env.step(actions[0]))
        obs, info = env.reset(options={"reset_mask": np.array([False, True])})
        assert info["_step"].tolist() == [False, True] and info["step"].tolist() == [1, 0]
        for a in actions[1:]:
            rec.append(env.step(a))
        records.append(rec)
        steps = [r[4]["step"].tolist() for r in rec]
        assert steps == [[1, 1], [2, 1], [3, 2], [0, 3], [1, 0], [2, 1], [3, 2]]
        truncated = [r[3].tolist() for r in rec]
        terminated = [r[2].tolist() for r in rec]
        assert truncated == [
            [False, False], [False, False], [True, False], [False, True], [False, False],
            [False, False], [True, False],
        ]  # fmt: skip
        assert not any(any(t) for t in terminated)
        for t, b in ((3, 0), (4, 1)):  # the autoreset steps
            obs, reward, _, _, info = rec[t]
            assert reward[b] == 0.0 and obs[b, -1] == 0.0 and obs[b] in env.single_observation_space
            assert info["n_alive"][b] == 20 and info["births"][b] == 0
            assert info["deaths"][b] == 0 and info["control_cost"][b] == 0.0
            assert info["time"][b] == 0.0
            # the targets part of a first observation (a fixed formation, counts weights = 20)
            lay = env.observation_layout
            np.testing.assert_array_equal(
                lay.decode(obs[b]).targets.means, lay.decode(obs0[b]).targets.means
            )
            np.testing.assert_array_equal(
                lay.decode(obs[b]).targets.weights, lay.decode(obs0[b]).targets.weights
            )
            # the commander's groups of the new swarm (their cores: stragglers left out)
            groups = lay.decode(obs[b]).groups
            assert 0 < groups.weights.sum() <= 20
        # the truncating step returns the last observation, not a reset one
        assert rec[2][0][0, -1] == pytest.approx(0.3) and rec[3][0][1, -1] == pytest.approx(0.3)
    for mine, theirs in zip(*records, strict=True):
        for x, y in zip(mine[:4], theirs[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        for key in INFO_KEYS:
            np.testing.assert_array_equal(mine[4][key], theirs[4][key])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_steps": 3, **FAST},
        {
            "n_agents": 10,
            "survival": {"survival_prob": 0.0},
            "birth": {"enabled": False},
            "observer": "central",
        },
    ],
    ids=["truncation", "extinction"],
)
def test_autoreset_flags_match_sync_vector_env(kwargs: dict) -> None:
    native = _vec(1, **kwargs)
    sync = gym.make_vec("RFSSwarm-v0", num_envs=1, vectorization_mode="sync", **kwargs)
    native.reset(seed=0)
    sync.reset(seed=0)
    for _ in range(8):
        a = native.zero_action()
        _, r1, t1, u1, i1 = native.step(a)
        _, r2, t2, u2, i2 = sync.step(a)
        assert (t1[0], u1[0], r1[0] == 0.0) == (t2[0], u2[0], r2[0] == 0.0)
        for key in ("step", "time"):
            assert i1[key][0] == i2[key][0], key
        assert i1["n_alive"][0] == native.sim.n_alive[0]
    native.close()
    sync.close()


def test_extinction_terminates_and_autoresets() -> None:
    kwargs = {"n_agents": 10, "survival": {"survival_prob": 0.0}, "birth": {"enabled": False}}
    env = _vec(2, **kwargs)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(env.zero_action())
    assert terminated.all() and not truncated.any() and info["n_alive"].tolist() == [0, 0]
    assert np.all(np.isfinite(reward)) and info["deaths"].tolist() == [10, 10]
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert not terminated.any() and not truncated.any() and reward.tolist() == [0.0, 0.0]
    assert info["n_alive"].tolist() == [10, 10] and info["step"].tolist() == [0, 0]
    assert obs in env.observation_space and np.all(obs[:, -1] == 0.0)
    # the central filters restart from the prior
    np.testing.assert_allclose(info["expected_count"], [10.0, 10.0])
    _, _, terminated, _, _ = env.step(env.zero_action())
    assert terminated.all()
    # a reset cancels a pending autoreset: the next step is a step of the new episode
    env.reset(options={"reset_mask": np.array([True, False])})
    _, reward, terminated, _, info = env.step(env.zero_action())
    assert info["step"].tolist() == [1, 0] and terminated.tolist() == [True, False]


# --------------------------------------------------------------------------- the single law
def test_observations_and_rewards_equal_the_single_env() -> None:
    kwargs = {
        "preset": "no_birth_death",
        "observer": "none",
        "n_agents": 30,
        "max_steps": 6,
        "dynamics": {"actuation_noise_std": 0.0},
    }
    rng = np.random.default_rng(6)
    x0 = np.concatenate([rng.uniform(-8, 8, (30, 2)), rng.normal(0, 1, (30, 2))], axis=1)
    B = 2
    vec = _vec(B, **kwargs)
    obs, info = vec.reset(seed=0, options={"initial_states": x0})
    singles = [gym.make("RFSSwarm-v0", **kwargs) for _ in range(B)]
    first = [s.reset(seed=1, options={"initial_states": x0}) for s in singles]
    for b, (o, i) in enumerate(first):
        np.testing.assert_allclose(obs[b], o, rtol=1e-6, atol=1e-6)
        assert info["divergence"][b] == pytest.approx(i["divergence"], rel=1e-12)
    for a in _actions(vec, 6, seed=4):
        obs, reward, terminated, truncated, info = vec.step(a)
        for b, s in enumerate(singles):
            o, r, t, u, i = s.step(a[b])
            np.testing.assert_allclose(obs[b], o, rtol=1e-6, atol=1e-6)
            assert reward[b] == pytest.approx(r, rel=1e-12, abs=1e-12)
            assert (terminated[b], truncated[b]) == (t, u)
            for key in INFO_KEYS:
                assert info[key][b] == pytest.approx(i[key], rel=1e-12, abs=1e-12), key
    assert truncated.all()
    for s in singles:
        s.close()


def _divergences(kwargs: dict, action: np.ndarray, n: int, steps: int) -> np.ndarray:
    """(batch, single): ``info["divergence"]`` (steps, n) of ``n`` batched and ``n`` single
    envs under the constant ``action``."""
    vec = _vec(n, **kwargs)
    vec.reset(seed=1000)
    batch = [
        vec.step(np.broadcast_to(action, vec.action_space.shape))[4]["divergence"]
        for _ in range(steps)
    ]
    single = np.zeros((steps, n))
    for i in range(n):
        env = gym.make("RFSSwarm-v0", **kwargs)
        env.reset(seed=i)
        for t in range(steps):
            single[t, i] = env.step(action)[4]["divergence"]
        env.close()
    return np.array(batch), single


_INWARD = 0.25 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float32)


@pytest.mark.parametrize(
    ("kwargs", "action"),
    [
        ({"n_agents": 40}, np.tile(np.float32([0.0, 0.0, -1.0, -1.0]), (4, 1))),  # zero control
        (
            {"n_agents": 40, "observer": "none"},
            np.concatenate([_INWARD, np.full((4, 2), -0.5, np.float32)], axis=1),
        ),
    ],
    ids=["central-zero", "truth-inward"],
)
def test_divergence_trajectories_match_single_envs(kwargs: dict, action: np.ndarray) -> None:
    n, steps = 16, 30
    batch, single = _divergences(kwargs, action, n, steps)
    for t in (5, 15, 30):
        b, s = batch[t - 1], single[t - 1]
        se = np.sqrt(b.var(ddof=1) / n + s.var(ddof=1) / n)
        assert abs(b.mean() - s.mean()) < 4 * se, t
    assert not np.allclose(batch[-1], batch[0])  # the policy moves the divergence


# --------------------------------------------------------------------------- the B = 1 view
RANDOM = {
    "n_agents": 25,
    "max_steps": 30,
    "birth": {"rate": 1.0},
    "survival": {"survival_prob": 0.97},
    "observer": {"diagnostics_every": 4, "ospa_max_points": 10},  # OSPA on discs, step 1, 5, ..
}


@pytest.mark.parametrize(
    ("mode", "extra"),
    [("central", {}), ("both", {"n_agents": 15}), ("central", {"preset": "mean_only"})],
    ids=["central-steering", "both", "mean-only"],
)
def test_single_env_is_env_b_of_a_vector_env_bit_for_bit(mode: str, extra: dict) -> None:
    """The Gymnasium env (a batch of one) reset with seed s1 is env 1 of a vector env reset
    with seeds [s0, s1, s2], through births, deaths, the OSPA diagnostics and the time limit,
    under the same actions: observation, reward, flags and every info key (the ids from the
    batch's own masks); and env 0 of ``reset(seed=s)`` is the env reset with ``seed=s``."""
    kw = {**RANDOM, **extra, "observer": {**RANDOM["observer"], "mode": mode}}
    vec = _vec(3, **kw)
    single = gym.make("RFSSwarm-v0", **kw).unwrapped
    seeds = [5, 17, 29]
    obs_v, info_v = vec.reset(seed=seeds)
    obs_s, info_s = single.reset(seed=seeds[1])
    np.testing.assert_array_equal(obs_v[1], obs_s)
    for key in INFO_KEYS:
        assert info_s[key] == info_v[key][1], key
    births = deaths = 0
    for t, a in enumerate(_actions(vec, kw["max_steps"], seed=3)):
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(a)
        obs_s, rew_s, term_s, trunc_s, info_s = single.step(a[1])
        np.testing.assert_array_equal(obs_v[1], obs_s)
        assert (rew_s, term_s, trunc_s) == (rew_v[1], term_v[1], trunc_v[1])
        assert trunc_s == (t == kw["max_steps"] - 1)
        for key in INFO_KEYS:
            assert info_s[key] == info_v[key][1] and type(info_s[key]) in (int, float), key
        assert info_s["born_ids"] == tuple(np.flatnonzero(vec.sim.born_mask()[1]))
        assert info_s["dead_ids"] == tuple(np.flatnonzero(vec.sim.dead_mask()[1]))
        assert len(info_s["born_ids"]) == info_s["births"]
        assert len(info_s["dead_ids"]) == info_s["deaths"]
        np.testing.assert_array_equal(single.simulator.states, vec.sim.states[1])
        births += info_s["births"]
        deaths += info_s["deaths"]
    assert births > 3 and deaths > 3  # the comparison went through births and deaths
    assert single.simulator.n_ids == kw["n_agents"] + births
    # env 0 of an int seed, and the unseeded resets after a seeded one
    vec.reset(seed=41)
    single.reset(seed=41)
    np.testing.assert_array_equal(vec.sim.states[0], single.simulator.states)
    first = single.simulator.states.copy()
    again = gym.make("RFSSwarm-v0", **kw).unwrapped
    again.reset(seed=41)
    for _ in range(2):
        single.reset()
        again.reset()
        np.testing.assert_array_equal(single.simulator.states, again.simulator.states)
        assert not np.array_equal(single.simulator.states, first)


# --------------------------------------------------------------------------- bad inputs
def test_bad_actions_raise_value_errors() -> None:
    env = _vec(2, **FAST)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.zero_action())
    with pytest.raises(RuntimeError, match="reset"):
        env.render_env(0)
    env.reset(seed=0)
    good = env.zero_action()
    for shape in ((3, 4, 4), (2, 4, 5), (4, 4), (2, 15), (2, 4, 2), (32,)):
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(shape, dtype=np.float32))
    for bad in (np.nan, np.inf, -np.inf):
        a = good.copy()
        a[1, 2, 0] = bad
        with pytest.raises(ValueError, match="NaN"):
            env.step(a)
    with pytest.raises(TypeError):
        env.step(good.astype(np.complex128))
    # nothing was stepped: the env goes on as an env that never saw the bad actions
    ref = _vec(2, **FAST)
    ref.reset(seed=0)
    flat = good.reshape(2, -1)  # a flat action per env is accepted
    np.testing.assert_array_equal(env.step(flat)[0], ref.step(good)[0])


def test_bad_resets_raise_value_errors() -> None:
    env = _vec(2, **FAST)
    with pytest.raises(ValueError, match="first reset"):
        env.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(TypeError, match="seed"):
        env.reset(seed="7")
    env.reset(seed=0)
    for mask in (
        np.ones(3, dtype=bool),
        np.ones(1, dtype=bool),
        np.array([1, 0]),
        np.array([1.0, 0.0]),
        np.ones((2, 1), dtype=bool),
    ):
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": mask})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"n_agent": 3})
    _, info = env.reset(options={"reset_mask": [False, True]})  # a list of bools is a mask
    assert info["step"].tolist() == [0, 0]


def test_bad_construction() -> None:
    per_agent = gym.make_vec("RFSSwarmPerAgent-v0", num_envs=2, n_agents=20)
    assert isinstance(per_agent, RFSSwarmVectorEnv)  # per-agent filters are batched too
    per_agent.reset(seed=0)
    per_agent.step(per_agent.action_space.sample())
    per_agent.close()
    with pytest.raises(ValueError, match="n_swarms"):
        RFSSwarmVectorEnv(0, **FAST)
    with pytest.raises(TypeError, match="unknown configuration key"):
        gym.make_vec("RFSSwarm-v0", num_envs=2, n_agentz=20)
    with pytest.raises(ValueError, match="render_mode"):
        gym.make_vec("RFSSwarm-v0", num_envs=2, render_mode="human", **FAST)
    with pytest.raises(ValueError, match="env index"):
        gym.make_vec("RFSSwarm-v0", num_envs=2, render_envs=[2], **FAST)
    with pytest.raises(TypeError, match="env indices"):
        gym.make_vec("RFSSwarm-v0", num_envs=2, render_envs=[True], **FAST)


def test_a_failed_construction_leaves_nothing_to_clean_up() -> None:
    # VectorEnv.__del__ closes the env: a constructor that raised must leave an object that
    # closes without an error of its own (Python reports it through sys.unraisablehook)
    seen: list = []
    hook = sys.unraisablehook
    sys.unraisablehook = seen.append
    try:
        for kwargs in ({"observer": "unknown"}, {"render_envs": [5]}):
            with pytest.raises(ValueError):
                RFSSwarmVectorEnv(2, n_agents=20, **kwargs)
            gc.collect()
    finally:
        sys.unraisablehook = hook
    assert not seen, [f"{u.exc_type.__name__}: {u.exc_value}" for u in seen]


def test_a_huge_batch_raises_memory_limit_error_before_allocating() -> None:
    tracemalloc.start()
    try:
        with pytest.raises(MemoryLimitError, match="num_envs") as err:
            gym.make_vec("RFSSwarm-v0", num_envs=10**7)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert isinstance(err.value, ValueError)
    assert peak < 50e6  # bytes: nothing of the 10^7 swarms was allocated
    with pytest.raises(MemoryLimitError):
        rfs_swarm_env.BatchSimulator(rfs_swarm_env.SwarmConfig(), 10**7)


# --------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_agents": 30, "steering": "mean"},
        {"n_agents": 30, "max_steps": 50, "birth_rate": 1.0},
        {"preset": "ring", "observer": "none"},
        {"config": {"formation": {"preset": "triangle"}}, "n_agents": 24},
        {"preset": "paper_case2", "n_agents": 40},
    ],
    ids=["mean", "max_steps", "ring", "config-dict", "paper"],
)
def test_config_overrides_change_spaces_as_in_the_single_env(kwargs: dict) -> None:
    vec = _vec(2, **kwargs)
    single = gym.make("RFSSwarm-v0", **kwargs)
    assert vec.config == single.unwrapped.config
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.observation_space == batch_space(single.observation_space, 2)
    assert vec.action_space == batch_space(single.action_space, 2)
    assert vec.metadata["render_fps"] == single.metadata["render_fps"]
    obs, _ = vec.reset(seed=0)
    obs, *_ = vec.step(vec.action_space.sample())
    assert obs in vec.observation_space
    default = _vec(2)
    assert vec.config != default.config  # the override took effect
    single.close()


def test_every_id_gives_the_native_vector_env() -> None:
    for env_id in ENV_IDS:
        vec = gym.make_vec(env_id, num_envs=2)
        single = gym.make(env_id)
        assert isinstance(vec, RFSSwarmVectorEnv), env_id
        assert vec.config == single.unwrapped.config, env_id
        assert vec.single_observation_space == single.observation_space, env_id
        assert vec.single_action_space == single.action_space, env_id
        vec.close()
        single.close()


# --------------------------------------------------------------------------- rendering
def test_render_rgb_array() -> None:
    pytest.importorskip("pygame")
    size = {"render_width": 120, "render_height": 100}
    env = _vec(3, render_mode="rgb_array", **size, n_agents=30)
    env.reset(seed=0)
    env.step(env.zero_action())
    frames = env.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for frame in frames:
        assert frame.shape == (100, 120, 3) and frame.dtype == np.uint8
        colours, counts = np.unique(frame.reshape(-1, 3), axis=0, return_counts=True)
        background = colours[np.argmax(counts)]
        assert np.mean(np.any(frame != background, axis=-1)) > 0.01  # something is drawn
    assert not np.array_equal(frames[0], frames[1])  # different swarms, different frames
    for b in range(3):
        np.testing.assert_array_equal(env.render_env(b), frames[b])
    with pytest.raises(ValueError, match="env index"):
        env.render_env(3)
    one = _vec(3, render_mode="rgb_array", render_envs=[1], **size, n_agents=30)
    one.reset(seed=0)
    one.step(one.zero_action())
    (frame,) = one.render()
    np.testing.assert_array_equal(frame, frames[1])
    env.close()
    one.close()
    silent = _vec(2, **FAST)
    silent.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert silent.render() is None
