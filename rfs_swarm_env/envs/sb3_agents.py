"""A stable-baselines3 ``VecEnv`` of agent slots over the batched multi-agent env.

:class:`AgentSlotVecEnv` is the batched successor of
:class:`~rfs_swarm_env.envs.sb3.ParallelSlotVecEnv` for parameter-shared PPO: ``B`` swarms of
:class:`~rfs_swarm_env.envs.multiagent_vector.RFSSwarmMultiAgentVectorEnv` times ``S`` slots
per swarm (``num_envs = B S``), with the same slot rules, all applied to arrays (no Python loop
over swarms, slots or agents except building SB3's list of per-slot ``info`` dicts):

* a slot holds one agent for the agent's whole life; a newborn (or an agent of a new episode)
  takes the lowest free slot of its swarm; empty slots report a zero observation and reward 0
  and their actions are discarded (``alive_mask``, ``info["alive"]``);
* an agent that leaves (died, or truncated at the time limit) makes its slot report
  ``done=True`` with ``info["terminal_observation"]`` (its last observation),
  ``info["TimeLimit.truncated"] = truncated and not terminated`` and ``info["episode"] = {"r",
  "l", "t"}`` (its return and life length, as SB3's ``Monitor``);
* a slot that was empty and gets an agent reports ``done=True`` with a zero terminal
  observation, so no value is bootstrapped across owners;
* a swarm whose episode ended is reset at once (SB3's same-step reset: the batched env's
  ``reset_mask``), so its slots hold the new episode's agents in the same step;
* more alive agents than slots: the agents without a slot apply zero acceleration and take
  slots as slots free up (``info["n_overflow"]``, per swarm).

One ``step`` is one step of every swarm: ``B S`` agent-slot samples for SB3.

This module needs stable-baselines3 (the ``train`` extra).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from rfs_swarm_env.envs.sb3_vector import OneVenvAttributes, batch_options
from rfs_swarm_env.utils.extras import require_extra

require_extra("train", "rfs_swarm_env.envs.sb3_agents")

from stable_baselines3.common.vec_env.base_vec_env import (  # noqa: E402
    VecEnv,
    VecEnvObs,
    VecEnvStepReturn,
)

__all__ = ["AgentSlotVecEnv", "assign_slots"]


def assign_slots(owner: np.ndarray, want: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give the agents of ``want (B, C)`` the lowest free slots of their swarm, in id order.

    Parameters
    ----------
    owner : int array, shape (B, S)
        The agent id of each slot, -1 when free (updated in place).
    want : bool array, shape (B, C)
        Agents that need a slot.

    Returns
    -------
    taken : bool array, shape (B, S)
        The slots that got an agent.
    overflow : int array, shape (B,)
        Agents left without a slot.
    """
    B, S = owner.shape
    free = owner < 0
    agent_rank = np.cumsum(want, axis=1) - 1  # rank of each waiting agent in its swarm
    n_free = free.sum(axis=1)
    b, a = np.nonzero(want & (agent_rank < n_free[:, None]))
    # the k-th waiting agent of swarm b takes swarm b's k-th free slot
    _, fs = np.nonzero(free)  # the free slots, swarm after swarm
    first = np.concatenate([[0], np.cumsum(n_free)[:-1]])
    s = fs[first[b] + agent_rank[b, a]]
    taken = np.zeros((B, S), dtype=bool)
    owner[b, s] = a
    taken[b, s] = True
    overflow = np.maximum(want.sum(axis=1) - n_free, 0)
    return taken, overflow


class AgentSlotVecEnv(OneVenvAttributes, VecEnv):
    """SB3 ``VecEnv`` of ``S`` agent slots per swarm of a batched multi-agent env.

    Parameters
    ----------
    venv : RFSSwarmMultiAgentVectorEnv
    n_slots : int, optional
        Slots per swarm ``S`` (default: the capacity ``C``, which never overflows).
    """

    def __init__(self, venv: Any, n_slots: int | None = None) -> None:
        C = venv.capacity
        S = C if n_slots is None else n_slots
        if isinstance(S, bool) or not isinstance(S, (int, np.integer)) or S < 1:
            raise ValueError(f"n_slots must be an int >= 1, got {n_slots!r}")
        self.venv = venv
        self.n_slots = int(S)
        self.n_swarms = B = venv.num_envs
        self.owner = np.full((B, self.n_slots), -1, dtype=np.int64)
        self._obs = np.zeros((B, self.n_slots, venv.single_observation_space.shape[0]), np.float32)
        self._ret = np.zeros((B, self.n_slots))
        self._len = np.zeros((B, self.n_slots), dtype=np.int64)
        self._actions: np.ndarray | None = None
        self._overflow = np.zeros(B, dtype=np.int64)
        self._t_start = time.time()
        super().__init__(B * self.n_slots, venv.single_observation_space, venv.single_action_space)

    @property
    def alive_mask(self) -> np.ndarray:
        """``(num_envs,)`` bool: which slots hold an agent."""
        return (self.owner >= 0).reshape(-1)

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        seeds = self._seeds[:: self.n_slots] if any(s is not None for s in self._seeds) else None
        obs, info = self.venv.reset(seed=seeds, options=batch_options(self._options))
        self.owner[:] = -1
        self._ret[:] = 0.0
        self._len[:] = 0
        _, self._overflow = assign_slots(self.owner, info["born"])
        self._write(obs)
        self._reset_seeds()
        self._reset_options()
        return self._obs.reshape(self.num_envs, -1).copy()

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions: expected shape {(self.num_envs, 2)}, got {a.shape}")
        self._actions = a

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions.reshape(self.n_swarms, self.n_slots, 2), None
        B, C = self.n_swarms, self.venv.capacity
        held = self.owner >= 0
        b, s = np.nonzero(held)
        act = np.zeros((B, C, 2))
        act[b, self.owner[b, s]] = actions[b, s]
        obs, rew, term, trunc, info = self.venv.step(act)
        ended_swarm = info["reset"]  # NEXT_STEP resets of swarms that ended earlier
        rewards = np.zeros((B, self.n_slots))
        rewards[b, s] = rew[b, self.owner[b, s]]
        left = np.zeros((B, self.n_slots), dtype=bool)
        left[b, s] = (term | trunc)[b, self.owner[b, s]]
        truncated = np.zeros((B, self.n_slots), dtype=bool)
        truncated[b, s] = (trunc & ~term)[b, self.owner[b, s]]
        final = np.zeros_like(self._obs)
        final[b, s] = obs[b, self.owner[b, s]]
        self._ret += rewards
        self._len += held
        done = left.copy()
        episodes = [(i, self._ret.reshape(-1)[i], self._len.reshape(-1)[i])
                    for i in np.flatnonzero(left.reshape(-1)).tolist()]  # fmt: skip
        self.owner[left] = -1
        self._ret[left] = 0.0
        self._len[left] = 0
        over = ~ended_swarm & (info["n_alive"] == 0) | (
            ~ended_swarm & (self.venv.sim.step_count >= self.venv.max_cycles)
        )
        if over.any():  # same-step reset of the swarms whose episode ended now
            obs_r, info_r = self.venv.reset(options={"reset_mask": over})
            obs = np.where(over[:, None, None], obs_r, obs)
            info = {**info, "born": np.where(over[:, None], info_r["born"], info["born"])}
            self.owner[over] = -1
        # agents without a slot: newborns, a new episode's agents, earlier overflow
        slotted = np.zeros((B, C), dtype=bool)
        hb, hs = np.nonzero(self.owner >= 0)
        slotted[hb, self.owner[hb, hs]] = True
        want = self.venv.sim.alive & ~slotted
        was_empty = self.owner < 0
        taken, self._overflow = assign_slots(self.owner, want)
        # an empty stretch that ends: done, with a zero terminal observation
        done |= taken & was_empty & ~left
        self._write(obs)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        now = round(time.time() - self._t_start, 6)
        flat_final = final.reshape(self.num_envs, -1)
        flat_trunc = truncated.reshape(-1)
        for i, r, n in episodes:
            infos[i]["terminal_observation"] = flat_final[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(flat_trunc[i])
            infos[i]["episode"] = {"r": round(float(r), 6), "l": int(n), "t": now}
        zero = np.zeros(self.observation_space.shape, dtype=np.float32)
        for i in np.flatnonzero((done & ~left).reshape(-1)).tolist():
            infos[i]["terminal_observation"] = zero.copy()
            infos[i]["TimeLimit.truncated"] = False
        alive = (self.owner >= 0).reshape(-1).tolist()
        overflow = np.repeat(self._overflow, self.n_slots).tolist()
        for i, d in enumerate(infos):
            d["alive"] = alive[i]
            d["n_overflow"] = overflow[i]
        return (
            self._obs.reshape(self.num_envs, -1).copy(),
            rewards.reshape(-1).astype(np.float32),
            done.reshape(-1),
            infos,
        )

    def _write(self, obs: np.ndarray) -> None:
        self._obs[:] = 0.0
        b, s = np.nonzero(self.owner >= 0)
        self._obs[b, s] = obs[b, self.owner[b, s]]

    def close(self) -> None:
        self.venv.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed swarm ``c`` with ``seed + c`` at the next ``reset()`` (one entry per slot)."""
        if seed is None:
            seed = int(np.random.default_rng().integers(0, np.iinfo(np.uint32).max))
        self._seeds = [int(seed) + c for c in range(self.n_swarms) for _ in range(self.n_slots)]
        return list(self._seeds)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs
