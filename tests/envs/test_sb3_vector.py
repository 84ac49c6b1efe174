"""Tests of envs.sb3_vector.SB3VectorEnv: SB3's VecEnv over the native Gymnasium vector env.

Every decision is compared with a twin native vector env (same seeds, same actions) stepped by
hand under SB3's conventions: ``action_repeat`` env steps per decision with summed rewards, the
envs that ended reset at once with ``reset(options={"reset_mask": ...})`` (same-step reset), the
last observation in ``terminal_observation``, ``TimeLimit.truncated`` for the time limit only,
``episode`` as SB3's ``Monitor`` writes it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from gymnasium.vector import AutoresetMode
from sb3_helpers import assert_same_episode, assert_vec_step
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

import rfs_swarm_env  # noqa: F401  (registers the ids)
from rfs_swarm_env.envs.sb3_vector import SB3VectorEnv

ENV_ID = "RFSSwarmGroundTruth-v0"
SMALL = {"n_agents": 20}


def _native(num_envs: int, **kw):
    return gym.make_vec(ENV_ID, num_envs=num_envs, **{**SMALL, **kw})


class ManualSB3:
    """SB3's conventions applied by hand to a native vector env (the reference)."""

    def __init__(self, venv, action_repeat: int) -> None:
        self.venv, self.m = venv, action_repeat
        self.ret = np.zeros(venv.num_envs)
        self.len = np.zeros(venv.num_envs, dtype=np.int64)

    def reset(self, seed: int) -> np.ndarray:
        return self.venv.reset(seed=seed)[0]

    def step(self, actions: np.ndarray):
        B = self.venv.num_envs
        reward = np.zeros(B)
        done = np.zeros(B, dtype=bool)
        timelimit = np.zeros(B, dtype=bool)
        final = [None] * B
        last = [None] * B
        for _ in range(self.m):
            running = ~done  # an env that ended earlier in this decision: its rest is dropped
            obs, r, term, trunc, info = self.venv.step(actions)
            over = term | trunc
            ended = running & over
            for i in np.flatnonzero(running):
                reward[i] += r[i]
                last[i] = {k: info[k][i] for k in info if not k.startswith("_")}
                if ended[i]:
                    final[i] = obs[i].copy()
                    timelimit[i] = bool(trunc[i] and not term[i])
            if over.any():  # same-step reset, also of an episode that ends in a dropped rest
                obs = self.venv.reset(options={"reset_mask": over})[0]
            done |= ended
        self.ret += reward
        self.len += 1
        infos = []
        for i in range(B):
            d = dict(last[i])
            if done[i]:
                d["terminal_observation"] = final[i]
                d["TimeLimit.truncated"] = bool(timelimit[i])
                d["episode"] = {"r": self.ret[i], "l": int(self.len[i])}
                self.ret[i], self.len[i] = 0.0, 0
            infos.append(d)
        return obs, reward, done, infos


def _check_info(got, want):
    """An env's info: exactly the reference's keys and values."""
    assert set(got) == set(want)
    for k, v in want.items():
        if k == "episode":
            assert_same_episode(got[k], v)
        elif k == "TimeLimit.truncated":
            assert got[k] is v
        else:
            np.testing.assert_array_equal(got[k], v, err_msg=k)


@pytest.mark.parametrize(
    ("action_repeat", "max_steps", "survival"),
    [(1, 5, 0.99), (3, 6, 0.99), (3, 7, 0.99), (2, 20, 0.0)],
)
def test_decisions_match_manual_stepping_of_the_vector_env(action_repeat, max_steps, survival):
    B = 3
    kw = {"max_steps": max_steps, "survival": {"survival_prob": survival}}
    env = SB3VectorEnv(_native(B, **kw), action_repeat=action_repeat)
    ref = ManualSB3(_native(B, **kw), action_repeat)
    assert isinstance(env, VecEnv) and env.num_envs == B
    assert env.observation_space == ref.venv.single_observation_space
    assert env.action_space == ref.venv.single_action_space
    env.seed(10)
    np.testing.assert_array_equal(env.reset(), ref.reset(10))
    rng = np.random.default_rng(0)
    n_done = n_trunc = 0
    for _ in range(8):
        a = rng.uniform(-1, 1, (B, *env.action_space.shape)).astype(np.float32)
        out = env.step(a)
        assert_vec_step(out, ref.step(a), _check_info)
        n_done += out[2].sum()
        n_trunc += sum(info.get("TimeLimit.truncated", False) for info in out[3])
    assert n_done > 0
    assert (n_trunc > 0) == (survival > 0)  # extinction is a termination, not a truncation


def test_same_step_reset_and_terminal_observation():
    B, T = 2, 4
    native = _native(B, max_steps=T)
    env = SB3VectorEnv(native)
    twin = _native(B, max_steps=T)
    env.seed(0)
    obs = env.reset()
    twin.reset(seed=0)
    dt = native.config.dt
    np.testing.assert_array_equal(obs[:, -1], 0.0)  # the time entry
    rets = np.zeros(B)
    for t in range(1, 2 * T + 1):
        a = np.zeros((B, *env.action_space.shape), np.float32)
        obs, rew, done, infos = env.step(a)
        o, r, term, trunc, _ = twin.step(a)
        if t <= T:  # the twin's first episode (it resets in its NEXT_STEP afterwards)
            np.testing.assert_array_equal(rew, r.astype(np.float32))
            rets += r
        if t % T:
            assert not done.any()
            np.testing.assert_allclose(obs[:, -1], (t % T) * dt, rtol=1e-6)
            continue
        assert done.all()
        np.testing.assert_array_equal(obs[:, -1], 0.0)  # already the next episode
        for i in range(B):
            assert infos[i]["TimeLimit.truncated"] is True
            assert infos[i]["episode"]["l"] == T
            assert infos[i]["terminal_observation"][-1] == pytest.approx(T * dt)
            if t == T:
                assert trunc[i] and not term[i]
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o[i])
                assert infos[i]["episode"]["r"] == pytest.approx(rets[i], abs=1e-6)


def test_flat_actions_and_bad_shapes():
    B = 2
    env = SB3VectorEnv(_native(B, max_steps=5))
    flat = SB3VectorEnv(_native(B, max_steps=5))
    with pytest.raises(RuntimeError):
        env.step_wait()
    env.seed(3)
    flat.seed(3)
    env.reset()
    flat.reset()
    K, w = env.action_space.shape
    rng = np.random.default_rng(1)
    for _ in range(6):
        a = rng.uniform(-1, 1, (B, K, w)).astype(np.float32)
        x, y = env.step(a), flat.step(a.reshape(B, K * w))
        for u, v in zip(x[:3], y[:3], strict=True):
            np.testing.assert_array_equal(u, v)
    for shape in ((B, K), (B - 1, K, w), (B, K * w + 1), (B * K * w,), (B, w, K + 1)):
        with pytest.raises(ValueError, match="shape"):
            env.step_async(np.zeros(shape, np.float32))
    with pytest.raises(ValueError):
        SB3VectorEnv(_native(1), action_repeat=0)
    same_step = gym.make_vec(
        ENV_ID,
        num_envs=1,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        **SMALL,
    )
    with pytest.raises(ValueError, match="NEXT_STEP"):
        SB3VectorEnv(same_step)


def test_works_under_vec_monitor_and_vec_normalize():
    B, T = 2, 3
    kw = {"max_steps": T}
    env = VecNormalize(VecMonitor(SB3VectorEnv(_native(B, **kw))), clip_obs=1e9, clip_reward=1e9)
    ref = ManualSB3(_native(B, **kw), 1)
    env.seed(5)
    obs = env.reset()
    np.testing.assert_array_equal(env.get_original_obs(), ref.reset(5))
    rng = np.random.default_rng(2)
    episodes = 0
    for _ in range(2 * T):
        a = rng.uniform(-1, 1, (B, *env.action_space.shape)).astype(np.float32)
        obs, rew, done, infos = env.step(a)
        e_obs, e_rew, e_done, e_infos = ref.step(a)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        np.testing.assert_array_equal(env.get_original_obs(), e_obs)
        np.testing.assert_array_equal(env.get_original_reward(), e_rew.astype(np.float32))
        np.testing.assert_array_equal(done, e_done)
        for i in np.flatnonzero(done):
            episodes += 1
            # VecMonitor's own episode statistics agree with SB3VectorEnv's
            assert infos[i]["episode"]["l"] == e_infos[i]["episode"]["l"] == T
            assert infos[i]["episode"]["r"] == pytest.approx(e_infos[i]["episode"]["r"], rel=1e-5)
            # VecNormalize normalizes the terminal observation too
            raw = env.unnormalize_obs(infos[i]["terminal_observation"])
            np.testing.assert_allclose(
                raw, e_infos[i]["terminal_observation"], rtol=1e-4, atol=1e-4
            )
            assert infos[i]["TimeLimit.truncated"] is True
    assert episodes == 2 * B


def test_ppo_learns_for_exactly_the_budget():
    env = SB3VectorEnv(_native(4, max_steps=6), action_repeat=2)
    n_steps = 8
    budget = 3 * n_steps * env.num_envs
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=budget)
    assert model.num_timesteps == budget
    assert model.ep_info_buffer and all(ep["l"] == 3 for ep in model.ep_info_buffer)


def test_an_episode_ending_in_the_dropped_rest_of_a_decision_is_reset_at_once():
    nat = _native(1, n_agents=20, birth={"enabled": False}, survival={"survival_prob": 0.0})
    env = SB3VectorEnv(nat, action_repeat=2)
    env.seed(0)
    env.reset()
    obs, _, done, _ = env.step(np.zeros((1, *env.action_space.shape), np.float32))
    assert done.all()  # extinct in the first sub-step, the next episode too in the second
    assert nat.sim.n_alive[0] > 0 and not nat._autoreset.any()  # reset again: no pending one
    assert obs[0, -1] == 0.0


def test_set_options_reach_the_batched_reset():
    env = SB3VectorEnv(_native(2, n_agents=20))
    env.set_options({"n_agents": 5})
    env.reset()
    assert env.venv.sim.n_alive.tolist() == [5, 5]
    env.set_options([{"n_agents": 5}, {"n_agents": 6}])
    with pytest.raises(ValueError, match="same options"):
        env.reset()
