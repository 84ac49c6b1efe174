"""A stable-baselines3 ``VecEnv`` over the native batched vector env (one step of all envs).

:class:`SB3VectorEnv` exposes :class:`~rfs_swarm_env.envs.vector_env.RFSSwarmVectorEnv` (``B``
commander envs in one batched simulator) to SB3's algorithms. What it adds to the Gymnasium
vector env is SB3's conventions:

* **same-step reset**: SB3 expects the observation after ``done`` to be the next episode's
  first one, with the last one in ``info["terminal_observation"]``. Gymnasium's vector envs
  reset in the *next* step (``AutoresetMode.NEXT_STEP``), so the envs that ended are reset at
  once with ``reset(options={"reset_mask": done})``;
* ``info["TimeLimit.truncated"]`` (``truncated and not terminated``: SB3's on-policy
  algorithms bootstrap ``V(terminal_observation)`` for it) and ``info["episode"] = {"r", "l",
  "t"}`` for every finished episode, as SB3's ``Monitor`` writes it (``rollout/ep_rew_mean``);
* **action repeat** (``action_repeat = m``): one decision holds the action for ``m`` env steps
  and returns the summed reward. An env whose episode ends inside a decision reports the
  decision as ``done`` with the rewards up to its end; it is reset at once and runs the rest of
  the decision from its new first state under the same action, with those rewards dropped
  (with ``max_steps`` a multiple of ``m`` only an extinction ends an episode early).

The envs' ``info`` arrays are passed on per env (``info["divergence"]``, ...). ``seed(s)``
seeds env ``i`` with ``s + i`` at the next ``reset()``. No Python loop runs over envs except
building SB3's list of per-env ``info`` dicts.

This module needs stable-baselines3 (the ``train`` extra); the package's ``__init__`` does not
import it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from rfs_swarm_env.envs._common import as_action_repeat
from rfs_swarm_env.utils.extras import require_extra

require_extra("train", "rfs_swarm_env.envs.sb3_vector")

from stable_baselines3.common.vec_env.base_vec_env import (  # noqa: E402
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

__all__ = ["OneVenvAttributes", "SB3VectorEnv", "batch_options"]


class OneVenvAttributes:
    """``get_attr``/``set_attr``/``env_method``/``env_is_wrapped`` of an SB3 ``VecEnv`` whose
    envs are the rows of one batched env ``self.venv``: an attribute or a method is the batched
    env's, repeated once per index asked for."""

    venv: Any
    num_envs: int

    def _count(self, indices: VecEnvIndices) -> int:
        if indices is None:
            return self.num_envs
        return 1 if isinstance(indices, (int, np.integer)) else len(list(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if "venv" not in self.__dict__:  # during VecEnv.__init__ probing
            raise AttributeError(attr_name)
        return [getattr(self.venv, attr_name)] * self._count(indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kw: Any
    ) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **kw)
        return [result] * self._count(indices)

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False] * self._count(indices)


class SB3VectorEnv(OneVenvAttributes, VecEnv):
    """SB3 ``VecEnv`` of a native Gymnasium vector env (see the module docstring).

    Parameters
    ----------
    venv : gymnasium.vector.VectorEnv
        With ``metadata["autoreset_mode"]`` NEXT_STEP and ``reset_mask`` support (the native
        :class:`~rfs_swarm_env.envs.vector_env.RFSSwarmVectorEnv`).
    action_repeat : int
        Env steps per decision (default 1).
    """

    def __init__(self, venv: gym.vector.VectorEnv, action_repeat: int = 1) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode != gym.vector.AutoresetMode.NEXT_STEP:
            raise ValueError(f"venv must autoreset NEXT_STEP, got {mode!r}")
        self.venv = venv
        self.action_repeat = as_action_repeat(action_repeat)
        self._obs: np.ndarray | None = None
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(venv.num_envs)
        self._ep_length = np.zeros(venv.num_envs, dtype=np.int64)
        self._t_start = time.time()
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.render_mode = venv.render_mode

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        """Reset every env (with the seeds set by :meth:`seed`, used once)."""
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        obs, info = self.venv.reset(seed=seeds, options=batch_options(self._options))
        self._obs = obs
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        self.reset_infos = _per_env(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        shape = (self.num_envs, *self.action_space.shape)
        if actions.shape != shape:
            if actions.shape == (self.num_envs, int(np.prod(self.action_space.shape))):
                actions = actions.reshape(shape)
            else:
                raise ValueError(f"actions: expected shape {shape}, got {actions.shape}")
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None or self._obs is None:
            raise RuntimeError("step_wait() needs reset() and step_async() first")
        actions, self._actions = self._actions, None
        B = self.num_envs
        reward = np.zeros(B)
        done = np.zeros(B, dtype=bool)
        term_any = np.zeros(B, dtype=bool)
        trunc_any = np.zeros(B, dtype=bool)
        final = np.zeros_like(self._obs)
        last_info: dict[str, Any] = {}
        for _ in range(self.action_repeat):
            obs, r, term, trunc, info = self.venv.step(actions)
            running = ~done
            reward += np.where(running, r, 0.0)
            over = term | trunc  # an episode ended (the decision's, or a later one's)
            ended = running & over
            final[ended] = obs[ended]
            term_any |= ended & term
            trunc_any |= ended & trunc & ~term
            if not last_info:
                last_info = {k: np.array(v, copy=True) for k, v in info.items()}
            else:  # the values of each env's last step within its episode
                for k, v in info.items():
                    last_info[k] = np.where(running, v, last_info[k])
            if over.any():  # reset now: SB3's same-step reset (no pending autoreset is left)
                obs, _ = self.venv.reset(options={"reset_mask": over})
            done |= ended
        self._ep_return += reward
        self._ep_length += 1
        now = round(time.time() - self._t_start, 6)
        infos = _per_env(last_info, B)
        for i in np.flatnonzero(done):  # only the envs that finished an episode
            infos[i]["terminal_observation"] = final[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(trunc_any[i])
            infos[i]["episode"] = {
                "r": round(float(self._ep_return[i]), 6),
                "l": int(self._ep_length[i]),
                "t": now,
            }
        self._ep_return[done] = 0.0
        self._ep_length[done] = 0
        self._obs = obs
        return obs.copy(), reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed env ``i`` with ``seed + i`` at the next ``reset()``."""
        if seed is None:
            seed = int(np.random.default_rng().integers(0, np.iinfo(np.uint32).max))
        self._seeds = [int(seed) + i for i in range(self.num_envs)]
        return list(self._seeds)

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """The first env's frame (``render_mode="rgb_array"``)."""
        if self.venv.render_mode is None:
            return None
        return self.venv.render_env(0)


def batch_options(options: list[dict[str, Any]]) -> dict[str, Any] | None:
    """SB3's per-env reset options (``set_options``) as the one dict a batched env takes;
    ``ValueError`` when they differ between envs."""
    first = options[0] if options else {}
    if any(o != first for o in options):
        raise ValueError(
            "a batched env resets every env with the same options; set_options() gave "
            "different ones"
        )
    return dict(first) if first else None


def _per_env(info: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Gymnasium's vector info (arrays plus ``_key`` masks) as SB3's list of per-env dicts."""
    keys = [k for k in info if not k.startswith("_")]
    values = [np.asarray(info[k]) for k in keys]
    masks = [np.asarray(info.get(f"_{k}", np.ones(n, dtype=bool))) for k in keys]
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for k, v, m in zip(keys, values, masks, strict=True):
        items = v.tolist()
        for i in np.flatnonzero(m).tolist():
            out[i][k] = items[i]
    return out
