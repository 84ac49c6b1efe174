"""A stable-baselines3 ``VecEnv`` over PettingZoo ``ParallelEnv``\\ s whose agent set changes.

Parameter-shared PPO treats every agent as one environment of a vector env. With births and
deaths the set of agents is not fixed, so this adapter maps agents onto a fixed number of
*slots* per underlying parallel env (``num_envs = n_copies * n_slots``):

* at reset the agents alive fill the slots in order; the rest of the slots are *empty*;
* an empty slot reports a zero observation and a zero reward, and its action is discarded;
  ``alive_mask`` (and ``info["alive"]``) says which slots hold an agent;
* a newborn takes the first free slot. In SB3's convention the step in which a slot changes owner
  ends the slot's previous "episode": the slot reports ``done=True``, and ``obs`` is the
  newborn's first observation;
* an agent that leaves (``terminations[a]`` or ``truncations[a]``) makes its slot report
  ``done=True`` with ``info["terminal_observation"]`` = the agent's last observation and
  ``info["TimeLimit.truncated"] = truncated and not terminated``. SB3's on-policy algorithms
  bootstrap ``V(terminal_observation)`` for truncated slots only, so the time limit is
  bootstrapped and a death is not. The slot then holds the newborn of that step, if any, else
  it becomes empty (zero observation);
* an agent that disappears from ``env.agents`` without being reported in that step's dicts is
  treated as terminated, with its last observation as terminal observation;
* a slot that was empty and ends its empty stretch (newborn, or underlying reset) reports
  ``done=True`` with a zero ``terminal_observation`` and ``TimeLimit.truncated=False``, so no
  value is bootstrapped across owners;
* when the underlying episode ends (``env.agents`` empty: everybody truncated or the swarm
  extinct) the underlying env is reset at once (automatic reset, as SB3 expects) and every slot
  reports ``done=True``;
* more alive agents than slots (*overflow*): the agents without a slot apply ``overflow_action``
  (zeros by default) and are not trained on; they take slots as slots free up. The number of
  such agents is in ``info["n_overflow"]``; size ``n_slots`` to avoid it (the default,
  ``len(possible_agents)``, never overflows).

Every agent's life that ends yields ``info["episode"] = {"r": return, "l": length, "t": time}``
for its slot, as SB3's ``Monitor`` would write it, so ``model.ep_info_buffer`` (the
``rollout/ep_rew_mean`` log) reports per-agent returns. Empty-slot stretches produce no
``"episode"`` entry.

``seed(s)`` seeds copy ``c`` with ``s + c`` at the next ``reset()`` (later automatic resets
continue the env's own generator, so a seeded run is reproducible) and seeds the agents'
action spaces. ``get_attr``/``set_attr``/``env_method`` address the underlying parallel env of
the slots given by ``indices``; a method is called once per distinct underlying env and its
result repeated for each slot index. ``render()`` returns the first copy's frame.

All agents must share one observation space and one action space (parameter sharing).
Observations must be flat arrays (``Box``); actions ``Box`` (or ``Discrete``).

This module needs stable-baselines3 (the ``train`` extra); the package's ``__init__`` does not
import it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rfs_swarm_env.utils.extras import require_extra

require_extra("train", "rfs_swarm_env.envs.sb3")  # one line naming the extra, not a traceback

from stable_baselines3.common.vec_env.base_vec_env import (  # noqa: E402
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

__all__ = ["ParallelSlotVecEnv"]


class ParallelSlotVecEnv(VecEnv):
    """SB3 ``VecEnv`` with one slot per (potential) agent of one or more PettingZoo parallel envs.

    Parameters
    ----------
    env_fns : callable or sequence of callables
        Each returns a fresh PettingZoo ``ParallelEnv``; one copy per callable. A single callable
        gives one copy.
    n_slots : int, optional
        Slots per copy. Default ``len(env.possible_agents)`` (never overflows).
    overflow_action : np.ndarray, optional
        Action, shape of the agents' action space, applied by alive agents without a slot.
        Default: zeros.

    Attributes
    ----------
    alive_mask : np.ndarray
        ``(num_envs,)`` bool: which slots currently hold an agent.
    slot_agents : list of (str or None)
        ``(num_envs,)`` agent name held by each slot (``None``: empty).
    envs : list
        The underlying parallel envs.
    """

    def __init__(
        self,
        env_fns: Callable[[], Any] | Sequence[Callable[[], Any]],
        n_slots: int | None = None,
        *,
        overflow_action: np.ndarray | None = None,
    ) -> None:
        fns = [env_fns] if callable(env_fns) else list(env_fns)
        if not fns:
            raise ValueError("env_fns: need at least one environment constructor")
        self.envs = [fn() for fn in fns]
        if len({id(e) for e in self.envs}) != len(self.envs):
            raise ValueError("env_fns: every constructor must return a new environment instance")
        env0 = self.envs[0]
        pool = list(env0.possible_agents)
        if not pool:
            raise ValueError("possible_agents of the parallel env is empty")
        obs_space = env0.observation_space(pool[0])
        act_space = env0.action_space(pool[0])
        if not isinstance(obs_space, spaces.Box):
            raise TypeError(
                f"observation space must be a flat gymnasium Box for parameter sharing, got "
                f"{obs_space!r}"
            )
        for env in self.envs:
            for a in env.possible_agents:
                if env.observation_space(a) != obs_space or env.action_space(a) != act_space:
                    raise ValueError(
                        f"agent {a!r}: observation/action spaces differ from those of "
                        f"{pool[0]!r}; parameter sharing needs identical spaces"
                    )
        if n_slots is None:
            n_slots = len(pool)
        if not isinstance(n_slots, (int, np.integer)) or isinstance(n_slots, bool):
            raise TypeError(f"n_slots must be an int, got {type(n_slots).__name__}")
        if n_slots < 1:
            raise ValueError(f"n_slots must be >= 1, got {n_slots}")
        self.n_slots = int(n_slots)
        self.n_copies = len(self.envs)
        if overflow_action is None:
            overflow_action = np.zeros(act_space.shape, dtype=act_space.dtype)
        overflow_action = np.asarray(overflow_action, dtype=act_space.dtype)
        if overflow_action.shape != act_space.shape:
            raise ValueError(
                f"overflow_action: shape {overflow_action.shape} != action space shape "
                f"{act_space.shape}"
            )
        self.overflow_action = overflow_action
        self._zero_obs = np.zeros(obs_space.shape, dtype=obs_space.dtype)
        self._agent_action_space = act_space
        n = self.n_copies * self.n_slots
        self.slot_agents: list[str | None] = [None] * n
        self.alive_mask = np.zeros(n, dtype=bool)
        self._last_obs: list[dict[str, np.ndarray]] = [{} for _ in self.envs]
        self._ep_return = np.zeros(n, dtype=np.float64)
        self._ep_length = np.zeros(n, dtype=np.int64)
        self._t_start = time.time()
        self._actions: np.ndarray | None = None
        self._n_overflow = [0] * self.n_copies
        super().__init__(n, obs_space, act_space)
        self._obs_buf = np.zeros((n, *obs_space.shape), dtype=obs_space.dtype)

    # ----------------------------------------------------------------------------------------
    # slot bookkeeping
    def _slots_of(self, c: int) -> range:
        return range(c * self.n_slots, (c + 1) * self.n_slots)

    def _fill(
        self, c: int, obs: dict[str, np.ndarray], done_flags: np.ndarray, infos: list
    ) -> None:
        """Assign agents of copy ``c`` present in ``obs`` but without a slot to free slots."""
        held = set(self.slot_agents[c * self.n_slots : (c + 1) * self.n_slots])
        waiting = [a for a in self.envs[c].agents if a in obs and a not in held]
        free = [i for i in self._slots_of(c) if self.slot_agents[i] is None]
        for i, a in zip(free, waiting, strict=False):
            if not done_flags[i]:
                # end of an empty stretch: no bootstrap across owners
                done_flags[i] = True
                infos[i]["terminal_observation"] = self._zero_obs.copy()
                infos[i]["TimeLimit.truncated"] = False
            self.slot_agents[i] = a
            self._ep_return[i] = 0.0
            self._ep_length[i] = 0
        self._n_overflow[c] = max(0, len(waiting) - len(free))

    def _write_obs(self, c: int, obs: dict[str, np.ndarray]) -> None:
        lo = c * self.n_slots
        owners = self.slot_agents[lo : lo + self.n_slots]
        mask = np.fromiter((a is not None for a in owners), dtype=bool, count=self.n_slots)
        self.alive_mask[lo : lo + self.n_slots] = mask
        block = self._obs_buf[lo : lo + self.n_slots]
        block[~mask] = 0
        if mask.any():
            block[mask] = np.stack([obs[a] for a in owners if a is not None])

    def _reset_copy(self, c: int, done_flags: np.ndarray, infos: list) -> None:
        seed = self._seeds[c * self.n_slots]
        opts = self._options[c * self.n_slots]
        kwargs: dict[str, Any] = {"seed": seed}
        if opts:
            kwargs["options"] = opts
        obs, reset_infos = self.envs[c].reset(**kwargs)
        if seed is not None:
            for k, a in enumerate(self.envs[c].possible_agents):
                self.envs[c].action_space(a).seed(int(seed) + k)
        self._last_obs[c] = dict(obs)
        for i in self._slots_of(c):
            self.slot_agents[i] = None
            self.reset_infos[i] = {}
        self._fill(c, obs, done_flags, infos)
        for i in self._slots_of(c):
            a = self.slot_agents[i]
            if a is not None:
                self.reset_infos[i] = dict(reset_infos.get(a, {}))
        self._write_obs(c, obs)

    # ----------------------------------------------------------------------------------------
    # VecEnv API
    def reset(self) -> VecEnvObs:
        """Reset every underlying env (with the seeds/options set before, used once)."""
        done_flags = np.ones(self.num_envs, dtype=bool)  # placeholders; not reported
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for c in range(self.n_copies):
            self._reset_copy(c, done_flags, infos)
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        self._reset_seeds()
        self._reset_options()
        return self._obs_buf.copy()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        expected = (self.num_envs, *self._agent_action_space.shape)
        if actions.shape != expected:
            raise ValueError(f"actions: expected shape {expected}, got {actions.shape}")
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for c in range(self.n_copies):
            self._step_copy(c, actions, rewards, dones, infos)
        for i in range(self.num_envs):
            infos[i]["alive"] = bool(self.alive_mask[i])
        return self._obs_buf.copy(), rewards, dones, infos

    def _step_copy(
        self,
        c: int,
        actions: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        env = self.envs[c]
        slots = self._slots_of(c)
        slot_of = {self.slot_agents[i]: i for i in slots if self.slot_agents[i] is not None}
        act = {a: actions[i] for a, i in slot_of.items()}
        for a in env.agents:
            if a not in act:
                act[a] = self.overflow_action
        obs, rew, term, trunc, inf = env.step(act)
        alive = set(env.agents)
        last = {a: o for a, o in self._last_obs[c].items() if a in alive}
        last.update((a, o) for a, o in obs.items() if a in alive)
        now = time.time() - self._t_start
        for a, i in slot_of.items():
            r = float(rew.get(a, 0.0))
            rewards[i] = r
            self._ep_return[i] += r
            self._ep_length[i] += 1
            if a in inf:
                infos[i].update(inf[a])
            t_a, tr_a = bool(term.get(a, False)), bool(trunc.get(a, False))
            if t_a or tr_a or a not in alive:
                # left: terminated, truncated, or vanished without a report (= terminated)
                dones[i] = True
                final = obs.get(a)
                if final is None:
                    final = self._last_obs[c].get(a, self._zero_obs)
                infos[i]["terminal_observation"] = np.array(final, copy=True)
                infos[i]["TimeLimit.truncated"] = tr_a and not t_a
                infos[i]["episode"] = {
                    "r": round(float(self._ep_return[i]), 6),
                    "l": int(self._ep_length[i]),
                    "t": round(now, 6),
                }
                self.slot_agents[i] = None
        self._last_obs[c] = last
        if not alive:
            # underlying episode over: every slot ends, automatic reset
            for i in slots:
                if not dones[i]:
                    dones[i] = True
                    infos[i]["terminal_observation"] = self._zero_obs.copy()
                    infos[i]["TimeLimit.truncated"] = False
            self._reset_copy(c, dones, infos)
            return
        self._fill(c, last, dones, infos)
        for i in slots:
            infos[i]["n_overflow"] = self._n_overflow[c]
        self._write_obs(c, last)

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed copy ``c`` with ``seed + c`` at the next ``reset()``; returns one seed per slot."""
        if seed is None:
            seed = int(np.random.default_rng().integers(0, np.iinfo(np.uint32).max))
        self._seeds = [int(seed) + c for c in range(self.n_copies) for _ in range(self.n_slots)]
        return list(self._seeds)

    # ----------------------------------------------------------------------------------------
    # attributes and methods of the underlying envs
    def _copies(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            idx = list(range(self.num_envs))
        elif isinstance(indices, (int, np.integer)):
            idx = [int(indices)]
        else:
            idx = [int(i) for i in indices]
        for i in idx:
            if not 0 <= i < self.num_envs:
                raise IndexError(f"slot index {i} out of range [0, {self.num_envs})")
        return [i // self.n_slots for i in idx]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if not hasattr(self, "envs"):  # during VecEnv.__init__ probing
            raise AttributeError(attr_name)
        return [getattr(self.envs[c], attr_name) for c in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for c in dict.fromkeys(self._copies(indices)):
            setattr(self.envs[c], attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        copies = self._copies(indices)
        results = {
            c: getattr(self.envs[c], method_name)(*method_args, **method_kwargs)
            for c in dict.fromkeys(copies)
        }
        return [results[c] for c in copies]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        out = []
        for c in self._copies(indices):
            env, found = self.envs[c], False
            while env is not None and not found:
                found = isinstance(env, wrapper_class)
                env = getattr(env, "env", None)
            out.append(found)
        return out

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [env.render() for env in self.envs]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Render the first copy (the whole swarm); ``mode`` must equal ``render_mode``."""
        if mode is not None and mode != self.render_mode:
            raise ValueError(
                f"render mode {mode!r} differs from the env's render_mode {self.render_mode!r}"
            )
        return self.envs[0].render()
