"""Tests of the Gymnasium env and its registration: API, checkers, vector envs, pickling."""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import rfs_swarm_env
from rfs_swarm_env.envs.gymnasium_env import RFSSwarmEnv
from rfs_swarm_env.envs.registration import ENV_IDS, register_envs

FAST = {"observer": "none"}


def test_check_env_passes_without_warnings() -> None:
    from gymnasium.utils.env_checker import check_env

    for kwargs in ({}, {"observer": "per_agent", "n_agents": 30}):
        env = gym.make("RFSSwarm-v0", **kwargs)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped)
        env.close()


def test_sb3_check_env() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(RFSSwarmEnv(**FAST), warn=True)


def test_make_without_importing_the_package_first() -> None:
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'rfs_swarm_env' not in sys.modules\n"
        "env = gym.make('rfs_swarm_env:RFSSwarm-v0', observer='none')\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(env.unwrapped.config.max_steps, obs.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "200"


def test_registration_is_idempotent_and_all_ids_work() -> None:
    register_envs()
    register_envs()
    for env_id in ENV_IDS:
        assert env_id in gym.registry
    for env_id in ("RFSSwarmPaperCase2-v0", "RFSSwarmRing-v0", "RFSSwarmRotating-v0"):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=0)
        obs, r, _term, _trunc, _info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(r)
    assert gym.make("RFSSwarmPaperCase1-v0").unwrapped.config.max_steps == 50
    assert gym.spec("RFSSwarmPaperCase1-v0").max_episode_steps is None  # the env truncates
    assert rfs_swarm_env.RFSSwarmEnv is RFSSwarmEnv


def test_spaces_and_attributes() -> None:
    env = gym.make("RFSSwarm-v0")
    u = env.unwrapped
    k = u.config.n_groups
    assert env.action_space.shape == (k, 4) and env.action_space.dtype == np.float32
    mean_only = gym.make("RFSSwarmMeanOnly-v0")
    assert mean_only.action_space.shape == (k, 2)
    np.testing.assert_array_equal(mean_only.unwrapped.zero_action(), np.zeros((k, 2)))
    zero = u.zero_action()
    np.testing.assert_array_equal(zero, np.tile([0.0, 0.0, -1.0, -1.0], (k, 1)))
    assert env.action_space.contains(zero)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    space = env.observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert space.shape == (u.observation_layout.size,)
    assert u.simulator.config is u.config
    assert env.metadata["render_modes"] == ["human", "rgb_array"]


def test_seeded_trajectories_are_bit_identical() -> None:
    def rollout(seed: int) -> list[np.ndarray]:
        env = gym.make("RFSSwarm-v0", n_agents=40)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for k in range(15):
            obs, r, *_ = env.step(np.full((4, 4), np.sin(k), dtype=np.float32))
            out.append(obs)
            out.append(np.array([r]))
        return out

    a, b, c = rollout(3), rollout(3), rollout(4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_observation_decodes_to_the_commander_view() -> None:
    env = RFSSwarmEnv(n_agents=40)
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
    dec = env.observation_layout.decode(obs)
    g = env.simulator.group_estimate
    np.testing.assert_allclose(dec.groups.weights, g.weights, rtol=1e-5)
    np.testing.assert_allclose(dec.groups.means, g.means, atol=1e-4)
    np.testing.assert_allclose(dec.groups.covs, g.covs, atol=1e-4)
    assert dec.time == pytest.approx(env.simulator.time)
    np.testing.assert_allclose(dec.targets.means, env.simulator.reward_targets().means, atol=1e-5)


def test_bad_actions_and_kwargs() -> None:
    env = RFSSwarmEnv(**FAST)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((4, 2)))  # a mean-only action on the steering env
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full((4, 4), np.nan))
    gains = np.zeros((4, 4))
    gains[:, 2] = np.inf  # an infinite gain is as bad as an infinite acceleration
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(gains)
    _, r, *_ = env.step(np.full((4, 4), 5.0))  # out of range: clipped, not an error
    assert np.isfinite(r)
    with pytest.raises(TypeError, match="bogus"):
        gym.make("RFSSwarm-v0", bogus=1)
    with pytest.raises(ValueError, match=r"sensing\.detection_prob"):
        gym.make("RFSSwarm-v0", sensing={"detection_prob": 1.2})
    with pytest.raises(ValueError, match="render_mode"):
        RFSSwarmEnv(render_mode="ascii")


def test_termination_on_extinction_and_truncation_by_time_limit() -> None:
    env = gym.make(
        "RFSSwarm-v0", observer="none", survival={"survival_prob": 0.0}, birth={"enabled": False}
    )
    env.reset(seed=0)
    _, _, term, trunc, info = env.step(env.action_space.sample())
    assert term and not trunc and info["n_alive"] == 0
    env = gym.make("RFSSwarm-v0", observer="none", max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])


def _episode_length(env: gym.Env) -> int:
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
    for n in range(1, 10_000):
        _, _, term, trunc, _ = env.step(zero)
        if term or trunc:
            assert trunc and not term
            return n
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize("max_steps", [7, 230])
def test_max_steps_override_is_the_episode_length(max_steps: int) -> None:
    kwargs = {"observer": "none", "n_agents": 8, "birth": {"enabled": False}}
    env = gym.make("RFSSwarm-v0", max_steps=max_steps, **kwargs)
    assert _episode_length(env) == max_steps
    assert env.unwrapped.observation_layout.t_max == pytest.approx(max_steps * 0.1)
    # the preset's own length without an override, and an explicit TimeLimit only shortens it
    assert _episode_length(gym.make("RFSSwarmPaperCase2-v0", n_agents=8)) == 50
    assert _episode_length(gym.make("RFSSwarm-v0", max_episode_steps=4, **kwargs)) == 4


def test_reset_options_change_targets_and_swarm() -> None:
    env = RFSSwarmEnv(**FAST)
    obs, _ = env.reset(seed=0, options={"targets": np.array([[1.0, 2.0], [3.0, 4.0]])})
    dec = env.observation_layout.decode(obs)
    assert dec.targets.weights[2:].sum() == 0  # two targets, padded slots
    np.testing.assert_allclose(dec.targets.means[:2, :2], [[1, 2], [3, 4]])
    obs, info = env.reset(options={"n_agents": 12})
    assert info["n_alive"] == 12
    with pytest.raises(ValueError, match="target slots"):
        env.reset(options={"targets": np.zeros((9, 2))})


def test_info_is_vector_friendly_and_make_vec_works() -> None:
    vec = gym.make_vec(
        "RFSSwarm-v0", num_envs=2, vectorization_mode="sync", observer="none", birth={"rate": 2.0}
    )
    obs, info = vec.reset(seed=0)
    assert obs.shape == (2, vec.single_observation_space.shape[0])
    for _ in range(3):
        obs, r, _term, _trunc, info = vec.step(vec.action_space.sample())
    assert r.shape == (2,) and info["n_alive"].shape == (2,)
    assert isinstance(info["born_ids"][0], tuple)
    vec.close()


INFO_TYPES = {
    **dict.fromkeys(
        ("divergence", "divergence_truth", "divergence_estimate", "control_cost"), float
    ),
    **dict.fromkeys(("n_alive", "births", "deaths", "births_dropped", "ospa_step", "step"), int),
    **dict.fromkeys(("born_ids", "dead_ids"), tuple),
    **dict.fromkeys(("expected_count", "ospa", "ospa_agents", "time"), float),
}


def test_info_keys_and_types_and_the_simulator_view() -> None:
    from rfs_swarm_env.swarm.batch_view import SwarmView

    env = RFSSwarmEnv(n_agents=20, birth={"rate": 1.0}, survival={"survival_prob": 0.95})
    assert isinstance(env.simulator, SwarmView) and env.simulator.batch is env.core
    assert env.core.n_swarms == 1
    _, info = env.reset(seed=3)
    seen = set()
    for t in range(1, 12):
        assert set(info) == set(INFO_TYPES)
        for key, kind in INFO_TYPES.items():
            assert type(info[key]) is kind, key
        _, _, _, _, info = env.step(env.action_space.sample())
        assert len(info["born_ids"]) == info["births"] and len(info["dead_ids"]) == info["deaths"]
        assert all(type(i) is int for i in info["born_ids"] + info["dead_ids"])
        assert not set(info["born_ids"]) & seen  # a newborn takes a fresh id
        seen |= set(info["born_ids"])
        assert set(info["dead_ids"]) <= set(range(env.simulator.n_ids)) - set(
            env.simulator.alive_ids().tolist()
        )
        assert info["ospa_step"] == 1 + 20 * ((t - 1) // 20) and 0 < info["ospa"] <= 1.0
        assert info["n_alive"] == env.simulator.n_alive and info["step"] == t


def test_pickle_roundtrip_continues_identically() -> None:
    env = gym.make("RFSSwarm-v0", n_agents=30)
    env.reset(seed=2)
    env.step(env.action_space.sample())
    clone = pickle.loads(pickle.dumps(env))
    a = np.full((4, 4), 0.25, dtype=np.float32)
    for _ in range(3):
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2


def test_render_rgb_array() -> None:
    pytest.importorskip("pygame")
    env = RFSSwarmEnv(render_mode="rgb_array", render_width=200, render_height=160, **FAST)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (160, 200, 3) and frame.dtype == np.uint8
    assert frame.std() > 0
    clone = pickle.loads(pickle.dumps(env))  # the renderer is dropped, re-created on demand
    assert clone.render().shape == (160, 200, 3)
    env.close()
    scene = env.scene()
    assert scene.agent_positions.shape == (env.simulator.n_alive, 2)
