"""Tests of envs.sb3_agents: assign_slots and AgentSlotVecEnv, the SB3 VecEnv of agent slots.

The slot rules are checked against a Python reference that replays, slot by slot, what the
batched multi-agent env returned (recorded by a proxy around it): which agent holds which slot,
the actions each agent received, rewards, ``done``, ``terminal_observation``,
``TimeLimit.truncated``, ``episode`` and the overflow, through births, deaths, the time limit,
extinction and too few slots.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from sb3_helpers import assert_same_episode, assert_vec_step
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from rfs_swarm_env.envs.multiagent_vector import RFSSwarmMultiAgentVectorEnv
from rfs_swarm_env.envs.sb3_agents import AgentSlotVecEnv, assign_slots

RANDOM = {
    "n_agents": 10,
    "observer": "per_agent",
    "birth": {"rate": 0.6},
    "survival": {"survival_prob": 0.95},
    "initial": {"position_std": 1.0},
}


# --------------------------------------------------------------------------- assign_slots
def _assign_reference(owner: np.ndarray, want: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    owner = owner.copy()
    taken = np.zeros(owner.shape, dtype=bool)
    overflow = np.zeros(owner.shape[0], dtype=np.int64)
    for b in range(owner.shape[0]):
        free = [s for s in range(owner.shape[1]) if owner[b, s] < 0]
        waiting = [a for a in range(want.shape[1]) if want[b, a]]
        for s, a in zip(free, waiting, strict=False):
            owner[b, s] = a
            taken[b, s] = True
        overflow[b] = max(0, len(waiting) - len(free))
    return owner, taken, overflow


@pytest.mark.parametrize("seed", range(40))
def test_assign_slots_matches_a_python_loop(seed):
    rng = np.random.default_rng(seed)
    B, S, C = rng.integers(1, 6), rng.integers(1, 9), rng.integers(1, 14)
    owner = np.full((B, S), -1, dtype=np.int64)
    want = np.zeros((B, C), dtype=bool)
    p_held, p_want = rng.uniform(0, 1, 2)
    for b in range(B):
        held = rng.random(S) < p_held
        ids = rng.permutation(C)[: held.sum()]
        owner[b, np.flatnonzero(held)[: ids.size]] = ids
        others = np.setdiff1d(np.arange(C), owner[b])
        want[b, others[rng.random(others.size) < p_want]] = True
    expect_owner, expect_taken, expect_overflow = _assign_reference(owner, want)
    taken, overflow = assign_slots(owner, want)  # owner updated in place
    np.testing.assert_array_equal(owner, expect_owner)
    np.testing.assert_array_equal(taken, expect_taken)
    np.testing.assert_array_equal(overflow, expect_overflow)


def test_assign_slots_edge_cases():
    owner = np.array([[-1, 4, -1], [0, 1, 2]])
    want = np.zeros((2, 6), dtype=bool)
    want[0, [5, 1, 3]] = True  # three agents, two free slots: ids 1 and 3 get slots 0 and 2
    want[1, 4] = True  # no free slot
    taken, overflow = assign_slots(owner, want)
    np.testing.assert_array_equal(owner, [[1, 4, 3], [0, 1, 2]])
    np.testing.assert_array_equal(taken, [[True, False, True], [False, False, False]])
    np.testing.assert_array_equal(overflow, [1, 1])
    taken, overflow = assign_slots(owner, np.zeros((2, 6), dtype=bool))
    assert not taken.any() and not overflow.any()


# --------------------------------------------------------------------------- the reference
class Recorder:
    """The batched multi-agent env, with every ``step`` and ``reset`` it answers recorded."""

    def __init__(self, venv: RFSSwarmMultiAgentVectorEnv) -> None:
        self._venv = venv
        self.log: list[tuple] = []

    def __getattr__(self, name):
        return getattr(self._venv, name)

    def step(self, actions):
        out = self._venv.step(actions)
        self.log.append(("step", np.array(actions, copy=True), out))
        return out

    def reset(self, **kwargs):
        out = self._venv.reset(**kwargs)
        self.log.append(("reset", kwargs, out))
        return out


class SlotReference:
    """The slot rules of AgentSlotVecEnv's docstring, one swarm and one slot at a time."""

    def __init__(self, n_swarms: int, n_slots: int, capacity: int, obs_dim: int) -> None:
        self.B, self.S, self.C, self.D = n_swarms, n_slots, capacity, obs_dim
        self.owner = [[-1] * n_slots for _ in range(n_swarms)]
        self.ret = np.zeros((n_swarms, n_slots))
        self.len = np.zeros((n_swarms, n_slots), dtype=np.int64)
        self.overflow = np.zeros(n_swarms, dtype=np.int64)

    def _fill(self, b: int, alive: np.ndarray, obs: np.ndarray) -> list[int]:
        """Give swarm ``b``'s alive agents without a slot the lowest free slots (id order)."""
        slotted = {a for a in self.owner[b] if a >= 0}
        waiting = [a for a in np.flatnonzero(alive) if a not in slotted]
        free = [s for s in range(self.S) if self.owner[b][s] < 0]
        for s, a in zip(free, waiting, strict=False):
            self.owner[b][s] = int(a)
        self.overflow[b] = max(0, len(waiting) - len(free))
        return free[: len(waiting)]

    def observations(self, obs: np.ndarray) -> np.ndarray:
        out = np.zeros((self.B * self.S, self.D), dtype=np.float32)
        for b in range(self.B):
            for s, a in enumerate(self.owner[b]):
                if a >= 0:
                    out[b * self.S + s] = obs[b, a]
        return out

    def alive_mask(self) -> np.ndarray:
        return np.array([a >= 0 for row in self.owner for a in row])

    def reset(self, log: list[tuple]) -> np.ndarray:
        (kind, _, (obs, info)) = log[0]
        assert kind == "reset" and len(log) == 1
        self.owner = [[-1] * self.S for _ in range(self.B)]
        self.ret[:] = 0
        self.len[:] = 0
        for b in range(self.B):
            self._fill(b, info["alive"][b], obs)
        return self.observations(obs)

    def step(self, actions: np.ndarray, log: list[tuple], max_cycles: int):
        """Expected (obs, rewards, dones, infos) of one step_wait from what the env answered."""
        kind, act, (obs, rew, term, trunc, info) = log[0]
        assert kind == "step"
        # each slot's agent got its slot's action, every other agent zero
        expect_act = np.zeros((self.B, self.C, 2))
        for b in range(self.B):
            for s, a in enumerate(self.owner[b]):
                if a >= 0:
                    expect_act[b, a] = actions[b * self.S + s]
        np.testing.assert_array_equal(act, expect_act)
        rewards = np.zeros(self.B * self.S)
        dones = np.zeros(self.B * self.S, dtype=bool)
        infos = [{} for _ in range(self.B * self.S)]
        over = ~info["reset"] & ((info["n_alive"] == 0) | (info["step"] >= max_cycles))
        resets = log[1:]
        assert len(resets) == int(over.any())
        if resets:
            kind, kwargs, (obs_r, info_r) = resets[0]
            assert kind == "reset" and set(kwargs) == {"options"}
            np.testing.assert_array_equal(kwargs["options"]["reset_mask"], over)
        for b in range(self.B):
            left = []
            for s, a in enumerate(self.owner[b]):
                if a < 0:
                    continue
                i = b * self.S + s
                rewards[i] = rew[b, a]
                self.ret[b, s] += rew[b, a]
                self.len[b, s] += 1
                if term[b, a] or trunc[b, a]:
                    dones[i] = True
                    infos[i] = {
                        "terminal_observation": obs[b, a],
                        "TimeLimit.truncated": bool(trunc[b, a] and not term[b, a]),
                        "episode": {"r": self.ret[b, s], "l": self.len[b, s]},
                    }
                    left.append(s)
            was_empty = [s for s in range(self.S) if self.owner[b][s] < 0]
            for s in left:
                self.owner[b][s] = -1
                self.ret[b, s] = 0.0
                self.len[b, s] = 0
            alive, o = info["alive"][b], obs
            if over[b]:
                assert all(a < 0 for a in self.owner[b])  # every agent left at the episode end
                alive, o = info_r["alive"][b], obs_r
                obs = np.where(np.arange(self.B)[:, None, None] == b, obs_r, obs)
            for s in self._fill(b, alive, o):
                if s in was_empty:  # an empty stretch ends: done with a zero observation
                    i = b * self.S + s
                    dones[i] = True
                    infos[i] = {
                        "terminal_observation": np.zeros(self.D, np.float32),
                        "TimeLimit.truncated": False,
                    }
        return self.observations(obs), rewards, dones, infos


def _check_info(got, want):
    """A slot's info: the reference's keys (and maybe more), the SB3 ones only where expected."""
    assert set(want) <= set(got)
    if "terminal_observation" in want:
        assert got["terminal_observation"].dtype == np.float32
        np.testing.assert_array_equal(got["terminal_observation"], want["terminal_observation"])
        assert got["TimeLimit.truncated"] is want["TimeLimit.truncated"]
    else:
        assert "terminal_observation" not in got and "TimeLimit.truncated" not in got
    if "episode" in want:
        assert_same_episode(got["episode"], want["episode"])
    else:
        assert "episode" not in got


def _run(n_swarms, n_slots, n_steps, seed=0, **kw):
    """Step an AgentSlotVecEnv with random actions and check every step against the reference;
    returns counts of what happened."""
    native = RFSSwarmMultiAgentVectorEnv(n_swarms, **{**RANDOM, **kw})
    rec = Recorder(native)
    env = AgentSlotVecEnv(rec, n_slots=n_slots)
    S = env.n_slots
    assert isinstance(env, VecEnv) and env.num_envs == n_swarms * S
    D = native.single_observation_space.shape[0]
    assert env.observation_space == native.single_observation_space
    assert env.action_space == native.single_action_space
    ref = SlotReference(n_swarms, S, native.capacity, D)
    env.seed(seed)
    obs = env.reset()
    assert obs.shape == (n_swarms * S, D) and obs.dtype == np.float32
    np.testing.assert_array_equal(rec.log[0][1]["seed"], [seed + b for b in range(n_swarms)])
    np.testing.assert_array_equal(obs, ref.reset(rec.log))
    np.testing.assert_array_equal(env.alive_mask, ref.alive_mask())
    np.testing.assert_array_equal(env._overflow, ref.overflow)
    rng = np.random.default_rng(seed)
    counts = dict.fromkeys(("died", "truncated", "filled", "overflow", "swarm_resets"), 0)
    for _ in range(n_steps):
        rec.log.clear()
        actions = rng.uniform(-1, 1, (env.num_envs, 2)).astype(np.float32)
        out = env.step(actions)
        expect = ref.step(actions, rec.log, native.max_cycles)
        assert_vec_step(out, expect, _check_info)
        np.testing.assert_array_equal(env.alive_mask, ref.alive_mask())
        np.testing.assert_array_equal(env._overflow, ref.overflow)
        infos = out[3]
        for i in np.flatnonzero(out[2]):
            if "episode" not in infos[i]:
                counts["filled"] += 1
            elif infos[i]["TimeLimit.truncated"]:
                counts["truncated"] += 1
            else:
                counts["died"] += 1
        assert not out[0][~env.alive_mask].any()
        counts["overflow"] += int(ref.overflow.sum())
        counts["swarm_resets"] += len(rec.log) - 1
    return counts


def test_slots_follow_the_reference_through_births_deaths_and_time_limits():
    counts = _run(3, None, 30, seed=1, max_cycles=12)
    # every rule was exercised: deaths, truncations with same-step resets, newborns in slots
    assert counts["died"] > 5 and counts["truncated"] > 10 and counts["filled"] > 5
    assert counts["swarm_resets"] == 2 and counts["overflow"] == 0


def test_too_few_slots_overflow_and_fill_as_slots_free_up():
    counts = _run(2, 6, 25, seed=2, max_cycles=10, survival={"survival_prob": 0.85})
    assert counts["overflow"] > 0 and counts["died"] > 5


def test_extinction_done_with_last_observation_and_new_agents_in_the_same_step():
    cfg = {**RANDOM, "birth": {"rate": 0.0}, "survival": {"survival_prob": 0.0}}
    env = AgentSlotVecEnv(RFSSwarmMultiAgentVectorEnv(2, max_cycles=20, **cfg))
    S = env.n_slots
    assert S == env.venv.capacity
    obs = env.reset()
    held = env.alive_mask.copy()
    np.testing.assert_array_equal(held.reshape(2, S), np.broadcast_to(np.arange(S) < 10, (2, S)))
    assert np.all(np.any(obs[held] != 0, axis=1)) and not obs[~held].any()
    dt = env.venv.config.dt
    for _ in range(2):  # every agent dies in every step; each swarm restarts in the same step
        obs, rew, done, infos = env.step(np.zeros((env.num_envs, 2), np.float32))
        np.testing.assert_array_equal(done, held)
        np.testing.assert_array_equal(env.alive_mask, held)
        for i in np.flatnonzero(held):
            assert infos[i]["TimeLimit.truncated"] is False
            # one life of one step (the new agents were slotted at their episode's start)
            assert infos[i]["episode"]["l"] == 1
            assert infos[i]["episode"]["r"] == pytest.approx(float(rew[i]), abs=1e-6)
            # the agent's last observation (time dt), not the new episode's first (time 0)
            assert infos[i]["terminal_observation"][-1] == pytest.approx(dt)
        assert np.all(obs[held, -1] == 0) and np.all(np.any(obs[held] != 0, axis=1))
        assert not obs[~held].any() and not rew[~held].any()
        assert all(infos[i] == {} for i in np.flatnonzero(~held))


def test_step_contract_and_bad_inputs():
    env = AgentSlotVecEnv(RFSSwarmMultiAgentVectorEnv(2, max_cycles=8, **RANDOM), n_slots=12)
    env.reset()
    for shape in ((env.num_envs,), (env.num_envs, 3), (env.num_envs - 1, 2), (2, 12, 2)):
        with pytest.raises(ValueError, match="shape"):
            env.step_async(np.zeros(shape))
    with pytest.raises(RuntimeError):
        env.step_wait()
    for bad in (0, -1, 2.5, True, "3"):
        with pytest.raises(ValueError, match="n_slots"):
            AgentSlotVecEnv(env.venv, n_slots=bad)
    assert env.get_attr("max_cycles") == [8] * env.num_envs
    assert env.get_attr("capacity", [0, 3]) == [env.venv.capacity] * 2
    assert env.env_is_wrapped(object) == [False] * env.num_envs
    assert env.get_images() == [None] * env.num_envs


def test_seeded_slot_envs_are_bit_identical():
    def rollout(seed):
        env = AgentSlotVecEnv(RFSSwarmMultiAgentVectorEnv(2, max_cycles=6, **RANDOM))
        env.seed(seed)
        out = [env.reset()]
        rng = np.random.default_rng(0)
        for _ in range(8):
            o, r, d, _ = env.step(rng.uniform(-1, 1, (env.num_envs, 2)))
            out += [o, r, d]
        return out

    a, b, c = rollout(4), rollout(4), rollout(5)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[-3], c[-3])
    # seed(s) seeds swarm c with s + c: the batched env's reset(seed=s)
    native = RFSSwarmMultiAgentVectorEnv(2, max_cycles=6, **RANDOM)
    obs, _ = native.reset(seed=4)
    np.testing.assert_array_equal(a[0].reshape(2, -1, obs.shape[-1]), obs)


def test_ppo_learns_for_exactly_the_budget():
    env = AgentSlotVecEnv(
        RFSSwarmMultiAgentVectorEnv(2, max_cycles=10, **RANDOM), n_slots=12
    )  # 24 slots
    n_steps = 8
    budget = 2 * n_steps * env.num_envs
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=budget)
    assert model.num_timesteps == budget
    # the rollout buffer's episode starts are the slots' done flags of the previous step
    assert model.rollout_buffer.episode_starts.shape == (n_steps, env.num_envs)
    assert model.rollout_buffer.episode_starts.any()


def test_infos_carry_alive_and_overflow_and_set_options_reach_the_reset():
    env = AgentSlotVecEnv(RFSSwarmMultiAgentVectorEnv(2, max_cycles=10, **RANDOM), n_slots=5)
    env.seed(0)
    env.reset()
    _, _, _, infos = env.step(np.zeros((env.num_envs, 2), np.float32))
    assert [d["alive"] for d in infos] == env.alive_mask.tolist()
    # about 10 agents (births and deaths in the step), 5 slots per swarm: the rest overflows
    overflow = np.maximum(env.venv.sim.n_alive - 5, 0)
    assert overflow.min() > 0
    assert [d["n_overflow"] for d in infos] == np.repeat(overflow, 5).tolist()
    env.set_options({"n_agents": 4})
    env.reset()
    assert env.venv.sim.n_alive.tolist() == [4, 4]
