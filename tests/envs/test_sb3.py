"""Tests of the stable-baselines3 slot adapter over PettingZoo parallel envs with births/deaths."""

from __future__ import annotations

import functools
from typing import ClassVar

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

from rfs_swarm_env.envs.sb3 import ParallelSlotVecEnv


class ScriptedParallelEnv(ParallelEnv):
    """A small native ParallelEnv whose agents are born and die on a fixed or random schedule.

    State of agent ``a``: a scalar position ``x``; action in [-1, 1] moves it by ``0.1 * u``;
    reward ``-|x|``; observation ``[x, age / max_cycles, id / pool]`` so that observations of
    different agents differ and can be matched to their owners in tests.
    ``schedule`` maps a step number to ``(births, deaths)`` (counts; deaths take the oldest
    agents); without it births ~ Poisson(birth_rate) and deaths ~ Bernoulli(death_prob).
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "name": "scripted_v0"}

    def __init__(
        self,
        n_initial: int = 3,
        pool: int = 12,
        max_cycles: int = 10,
        schedule: dict[int, tuple[int, int]] | None = None,
        birth_rate: float = 0.3,
        death_prob: float = 0.05,
        render_mode: str | None = None,
    ) -> None:
        self.possible_agents = [f"agent_{i}" for i in range(pool)]
        self.n_initial = n_initial
        self.max_cycles = max_cycles
        self.schedule = schedule
        self.birth_rate = birth_rate
        self.death_prob = death_prob
        self.render_mode = render_mode
        self._obs_space = spaces.Box(-10.0, 10.0, (3,), np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.agents: list[str] = []
        self.rng = np.random.default_rng()
        self.reset_count = 0

    @functools.cache  # noqa: B019
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def _obs(self, a: str) -> np.ndarray:
        k = self.possible_agents.index(a)
        return np.array(
            [self.x[a], self.age[a] / self.max_cycles, k / len(self.possible_agents)], np.float32
        )

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.reset_count += 1
        self.t = 0
        self.next_id = self.n_initial
        self.agents = self.possible_agents[: self.n_initial]
        self.x = {a: float(self.rng.uniform(-1, 1)) for a in self.agents}
        self.age = dict.fromkeys(self.agents, 0)
        return {a: self._obs(a) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        assert set(actions) == set(self.agents), (set(actions), set(self.agents))
        self.t += 1
        for a in self.agents:
            self.x[a] = float(np.clip(self.x[a] + 0.1 * float(actions[a][0]), -10, 10))
            self.age[a] += 1
        rewards = {a: -abs(self.x[a]) for a in self.agents}
        if self.schedule is not None:
            n_birth, n_death = self.schedule.get(self.t, (0, 0))
            dead = self.agents[:n_death]
        else:
            n_birth = int(self.rng.poisson(self.birth_rate))
            dead = [a for a in self.agents if self.rng.random() < self.death_prob]
        n_birth = min(n_birth, len(self.possible_agents) - self.next_id)
        born = self.possible_agents[self.next_id : self.next_id + n_birth]
        self.next_id += n_birth
        truncate = self.t >= self.max_cycles
        terminations = {a: a in dead for a in self.agents}
        truncations = {a: truncate and a not in dead for a in self.agents}
        obs = {a: self._obs(a) for a in self.agents}
        infos = {a: {"x": self.x[a]} for a in self.agents}
        survivors = [a for a in self.agents if a not in dead]
        if not truncate:
            for a in born:
                self.x[a] = float(self.rng.uniform(-1, 1))
                self.age[a] = 0
                obs[a] = self._obs(a)
                rewards[a], terminations[a], truncations[a], infos[a] = 0.0, False, False, {}
            survivors += born
        self.agents = [] if truncate else survivors
        return obs, rewards, terminations, truncations, infos

    def render(self):
        frame = np.zeros((8, 8, 3), np.uint8)
        frame[0, 0] = len(self.agents)
        return frame

    def close(self):
        pass


def make_vec(**kw):
    n_slots = kw.pop("n_slots", None)
    copies = kw.pop("copies", 1)
    return ParallelSlotVecEnv(
        [functools.partial(ScriptedParallelEnv, **kw) for _ in range(copies)], n_slots=n_slots
    )


def test_spaces_and_reset_fill_slots_in_order():
    venv = make_vec(n_initial=3, pool=12, n_slots=5)
    assert venv.num_envs == 5
    assert venv.observation_space.shape == (3,)
    obs = venv.reset()
    assert obs.shape == (5, 3) and obs.dtype == np.float32
    assert venv.slot_agents == ["agent_0", "agent_1", "agent_2", None, None]
    np.testing.assert_array_equal(venv.alive_mask, [True, True, True, False, False])
    np.testing.assert_array_equal(obs[3:], 0.0)
    # the observation in slot i is agent i's (third feature = id / pool)
    np.testing.assert_allclose(obs[:3, 2], np.arange(3) / 12, rtol=1e-6)


def test_time_limit_truncation_is_bootstrapped_with_real_terminal_observation():
    venv = make_vec(n_initial=3, pool=3, max_cycles=4, schedule={}, n_slots=4)
    venv.seed(0)
    venv.reset()
    envs = venv.envs[0]
    for _ in range(3):
        obs, rew, done, infos = venv.step(np.full((4, 1), 0.5, np.float32))
        assert not done.any()
        np.testing.assert_array_equal(obs[3], 0.0)
        assert rew[3] == 0.0 and rew[:3].max() < 0
    x_before = dict(envs.x)
    obs, rew, done, infos = venv.step(np.full((4, 1), 0.5, np.float32))
    assert done.all()
    for i in range(3):
        a = f"agent_{i}"
        assert infos[i]["TimeLimit.truncated"] is True
        term = infos[i]["terminal_observation"]
        # the real last observation: position after the 4th move, age 4 / 4
        assert term[0] == pytest.approx(x_before[a] + 0.05, abs=1e-6)
        assert term[1] == pytest.approx(1.0)
        assert infos[i]["episode"]["l"] == 4
        assert rew[i] == pytest.approx(-abs(term[0]), abs=1e-6)
    # the empty slot ends its empty stretch at the underlying reset without bootstrap
    assert infos[3]["TimeLimit.truncated"] is False
    np.testing.assert_array_equal(infos[3]["terminal_observation"], 0.0)
    assert "episode" not in infos[3]
    # automatic reset: the returned observations are the new episode's first ones (age 0)
    assert envs.reset_count == 2
    np.testing.assert_array_equal(obs[:3, 1], 0.0)


def test_death_terminates_slot_and_newborn_takes_free_slot():
    # step 1: agent_0 dies; step 2: one newborn (agent_3) takes agent_0's slot
    # step 3: two newborns: agent_4 takes the spare slot 3, agent_5 overflows (no slot left)
    sched = {1: (0, 1), 2: (1, 0), 3: (2, 0)}
    venv = make_vec(n_initial=3, pool=8, max_cycles=20, schedule=sched, n_slots=4)
    venv.reset()
    obs, rew, done, infos = venv.step(np.zeros((4, 1), np.float32))
    np.testing.assert_array_equal(done, [True, False, False, False])
    assert infos[0]["TimeLimit.truncated"] is False
    assert infos[0]["terminal_observation"][2] == pytest.approx(0.0)  # agent_0's own obs
    assert infos[0]["terminal_observation"][1] == pytest.approx(1 / 20)
    assert rew[0] < 0  # the dying agent's last reward is kept
    assert venv.slot_agents == [None, "agent_1", "agent_2", None]
    np.testing.assert_array_equal(obs[0], 0.0)
    assert infos[0]["alive"] is False and infos[1]["alive"] is True

    obs, rew, done, infos = venv.step(np.zeros((4, 1), np.float32))
    # slot 0 was empty and gets agent_3: its empty stretch ends, no bootstrap
    np.testing.assert_array_equal(done, [True, False, False, False])
    assert infos[0]["TimeLimit.truncated"] is False
    np.testing.assert_array_equal(infos[0]["terminal_observation"], 0.0)
    assert rew[0] == 0.0
    assert venv.slot_agents == ["agent_3", "agent_1", "agent_2", None]
    assert obs[0][2] == pytest.approx(3 / 8) and obs[0][1] == 0.0

    obs, rew, done, infos = venv.step(np.zeros((4, 1), np.float32))
    assert venv.slot_agents == ["agent_3", "agent_1", "agent_2", "agent_4"]
    np.testing.assert_array_equal(done, [False, False, False, True])
    assert infos[3]["n_overflow"] == 1
    # the overflowing agent is still stepped (zero action) by the underlying env
    assert "agent_5" in venv.envs[0].agents


def test_vanished_agent_is_terminated_with_its_last_observation():
    venv = make_vec(n_initial=2, pool=4, max_cycles=20, schedule={}, n_slots=2)
    venv.reset()
    obs, *_ = venv.step(np.zeros((2, 1), np.float32))
    env = venv.envs[0]
    real_step = env.step

    def step_dropping_agent_1(actions):
        out = real_step(actions)
        env.agents = [a for a in env.agents if a != "agent_1"]
        return tuple({k: v for k, v in d.items() if k != "agent_1"} for d in out)

    env.step = step_dropping_agent_1
    _, _rew, done, infos = venv.step(np.zeros((2, 1), np.float32))
    assert done[1] and not done[0]
    assert infos[1]["TimeLimit.truncated"] is False
    np.testing.assert_array_equal(infos[1]["terminal_observation"], obs[1])
    assert venv.slot_agents == ["agent_0", None]


def test_extinction_resets_underlying_env():
    venv = make_vec(n_initial=2, pool=4, max_cycles=20, schedule={1: (0, 2)}, n_slots=3)
    venv.reset()
    _obs, _, done, infos = venv.step(np.zeros((3, 1), np.float32))
    assert done.all()
    assert [infos[i]["TimeLimit.truncated"] for i in range(3)] == [False] * 3
    assert venv.envs[0].reset_count == 2
    assert venv.slot_agents == ["agent_0", "agent_1", None]


def test_several_copies_and_attribute_access():
    venv = make_vec(n_initial=2, pool=6, n_slots=3, copies=2)
    assert venv.num_envs == 6
    seeds = venv.seed(7)
    assert seeds == [7, 7, 7, 8, 8, 8]
    obs = venv.reset()
    assert venv.slot_agents == ["agent_0", "agent_1", None] * 2
    assert not np.allclose(obs[0], obs[3])  # different seeds per copy
    assert venv.get_attr("max_cycles") == [10] * 6
    venv.set_attr("max_cycles", 5, indices=[3])
    assert venv.get_attr("max_cycles") == [10, 10, 10, 5, 5, 5]
    n_before = venv.envs[0].reset_count
    res = venv.env_method("reset", indices=[0, 1])
    assert len(res) == 2 and venv.envs[0].reset_count == n_before + 1  # called once per copy
    assert venv.env_is_wrapped(Monitor) == [False] * 6
    with pytest.raises(IndexError):
        venv.get_attr("max_cycles", indices=[6])
    with pytest.raises(ValueError, match="actions"):
        venv.step_async(np.zeros((5, 1), np.float32))


def test_render_returns_first_copy_frame():
    venv = make_vec(n_initial=2, pool=4, n_slots=2, render_mode="rgb_array")
    venv.reset()
    frame = venv.render()
    assert frame.shape == (8, 8, 3) and frame[0, 0, 0] == 2
    with pytest.raises(ValueError, match="render mode"):
        venv.render(mode="human")


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_slots"):
        make_vec(n_slots=0)
    with pytest.raises(TypeError, match="n_slots"):
        make_vec(n_slots=2.5)
    with pytest.raises(ValueError, match="env_fns"):
        ParallelSlotVecEnv([])
    env = ScriptedParallelEnv()
    with pytest.raises(ValueError, match="new environment instance"):
        ParallelSlotVecEnv([lambda: env, lambda: env])
    with pytest.raises(ValueError, match="overflow_action"):
        ParallelSlotVecEnv(ScriptedParallelEnv, overflow_action=np.zeros(3))


def test_seeded_runs_are_identical_and_differ_across_seeds():
    def rollout(seed):
        venv = make_vec(n_initial=3, pool=20, max_cycles=15, n_slots=6)
        venv.seed(seed)
        venv.action_space.seed(seed)
        out = [venv.reset()]
        for _ in range(40):
            out.append(venv.step(np.stack([venv.action_space.sample() for _ in range(6)]))[0])
        return np.stack(out)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_sb3_collects_rollouts_and_bootstraps_only_truncations():
    """PPO runs on the adapter; SB3 adds gamma * V(terminal_obs) only to truncated slots."""
    venv = make_vec(n_initial=3, pool=30, max_cycles=8, n_slots=5)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=40, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=160)
    assert len(model.ep_info_buffer) > 0
    assert all(np.isfinite(e["r"]) for e in model.ep_info_buffer)


def test_sb3_bootstraps_truncated_slots_but_not_dead_or_empty_ones():
    """In ``collect_rollouts`` SB3 adds gamma * V(terminal_obs) to the reward of truncated slots
    only: check the rollout buffer against the value network evaluated by hand."""
    import torch as th
    from stable_baselines3.common.callbacks import CallbackList

    # one step: agent_0 dies (terminated), agents 1 and 2 hit the time limit, slot 3 is empty
    venv = make_vec(n_initial=3, pool=3, max_cycles=1, schedule={1: (0, 1)}, n_slots=4)
    model = PPO("MlpPolicy", venv, n_steps=1, batch_size=4, n_epochs=1, seed=0, device="cpu")
    model._setup_learn(total_timesteps=4)
    seen = {}
    real_step_wait = venv.step_wait

    def recording_step_wait():
        out = real_step_wait()
        seen["rew"], seen["done"], seen["infos"] = out[1].copy(), out[2].copy(), out[3]
        return out

    venv.step_wait = recording_step_wait
    cb = CallbackList([])
    cb.init_callback(model)
    model.collect_rollouts(venv, cb, model.rollout_buffer, n_rollout_steps=1)
    infos = seen["infos"]
    assert seen["done"].all()
    assert [infos[i]["TimeLimit.truncated"] for i in range(4)] == [False, True, True, False]
    buf = model.rollout_buffer.rewards[0]
    with th.no_grad():
        for i in range(4):
            expected = seen["rew"][i]
            if infos[i]["TimeLimit.truncated"]:
                term = model.policy.obs_to_tensor(infos[i]["terminal_observation"])[0]
                expected += model.gamma * model.policy.predict_values(term).item()
            assert buf[i] == pytest.approx(expected, rel=1e-5, abs=1e-6)
    assert buf[3] == 0.0 and seen["rew"][0] < 0.0
    assert buf[1] != pytest.approx(seen["rew"][1])  # the bootstrap term is really there


def _params(model) -> np.ndarray:
    return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])


def test_works_under_sb3_wrappers_and_seeded_training_is_deterministic():
    from stable_baselines3.common.vec_env import VecCheckNan, VecNormalize

    def train(seed):
        venv = VecNormalize(VecCheckNan(make_vec(n_initial=3, pool=40, max_cycles=12, n_slots=6)))
        model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=2, seed=seed)
        model.learn(total_timesteps=192)
        return _params(model), venv

    p1, venv = train(5)
    p2, _ = train(5)
    p3, _ = train(6)
    np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(p1, p3)
    assert np.all(np.isfinite(venv.obs_rms.mean)) and venv.obs_rms.count > 100
