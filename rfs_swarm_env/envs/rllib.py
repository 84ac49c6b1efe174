"""Ray RLlib adapters: the decentralized swarm as a native ``MultiAgentEnv``, the commander too.

Needs the ``rllib`` extra (``pip install -e ".[rllib]"``); ``import rfs_swarm_env`` never
imports this module or Ray.

:class:`RFSSwarmMultiAgentEnv` wraps :class:`rfs_swarm_env.RFSSwarmParallelEnv`
(the same swarm core, births, deaths, per-agent GM-PHD observers and rewards; nothing is
re-implemented here) for RLlib's new API stack (``MultiAgentEnvRunner`` / ``MultiAgentEpisode``):

* ``possible_agents`` is the parallel env's whole name pool (``agent_0 .. agent_{C-1}``, fixed
  for the env's lifetime); ``observation_spaces`` / ``action_spaces`` map **every** possible
  agent to its space (the parallel env's own space objects, so ``reset(seed=...)`` seeds them),
  which is what lets a newborn enter an episode mid-way with a proper space. (RLlib's
  ``ParallelPettingZooEnv`` builds them from the agents of the first reset only.)
* A newborn appears in the observation dict of the step in which it is born (reward 0), with a
  never-used name: RLlib starts its ``SingleAgentEpisode`` there. An agent that dies is reported
  once with ``terminateds[a] = True`` and its last observation, and is never seen again; one
  alive at the time limit gets ``truncateds[a] = True`` (bootstrapped, not terminal).
* ``terminateds["__all__"]`` is ``True`` when the swarm is extinct; ``truncateds["__all__"]``
  at the time limit (``max_cycles``).
* ``agents``: the alive agents, plus, until the next ``step``, the agents reported done in the
  last step (RLlib's env checker requires every key of a step's dicts to be in ``agents``). RLlib
  itself reads only ``possible_agents``; actions are expected for the alive agents only.

Seeding. RLlib's env runners call ``reset(seed=config.seed + worker_index + i)`` for sub-env
``i`` on their first reset (later episodes continue the env's generator); those seeds overlap
between runners (runner 1's sub-env 1 and runner 2's sub-env 0 would get the same one), so a
seed ``s`` given to an env of ``env_config.worker_index`` ``w > 0`` is mixed to
``SeedSequence([s, w])`` before it reaches the parallel env. ``w = 0`` (the driver's local
runner, or an env built by hand) passes ``s`` unchanged, so ``RFSSwarmMultiAgentEnv().reset(
seed=s)`` replays ``parallel_env().reset(seed=s)`` exactly. Without any seed from RLlib, an
``env_config["seed"]`` ``b`` seeds the first reset with ``b + vector_index`` (mixed the same
way); with neither, the first episode draws fresh entropy. Runners therefore differ, and a
seeded rerun repeats. RLlib's multi-agent runner (``SyncVectorMultiAgentEnv``) builds all
sub-envs of a runner with one env context, ``vector_index = 0``: with ``env_config["seed"]``
but no ``config.debugging(seed=...)`` they would all replay the same swarm, so seed RLlib itself
(``baselines/train_rllib.py`` always does) or use the native runner
(:class:`rfs_swarm_env.envs.rllib_vector.RFSSwarmEnvRunner`), which numbers its swarms.

Numba. The kernels compile (or load from numba's on-disk cache) in each process that steps an
env, i.e. inside every EnvRunner actor, on its first ``reset``; building an env (what the driver
does to check a configuration) compiles nothing.

Registration: :func:`register` calls ``ray.tune.registry.register_env`` for :data:`ENV_NAME`
(:func:`env_creator`) and :data:`SINGLE_ENV_NAME` (:func:`single_env_creator`, the commander's
Gymnasium task with its ``(K, 4)`` action flattened to ``(4 K,)``, which RLlib's default
distributions need). Both creators and :func:`shared_policy_mapping` are module-level
functions: cloudpickle sends them by reference, and workers import this module.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rfs_swarm_env.utils.extras import require_extra

require_extra("rllib", "rfs_swarm_env.envs.rllib")  # one line naming the extra, not a traceback

from ray.rllib.env.multi_agent_env import MultiAgentEnv  # noqa: E402

from rfs_swarm_env.envs._common import (  # noqa: E402
    MultiAgentStep,
    as_action_repeat,
    repeat_step,
)
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv  # noqa: E402

__all__ = [
    "ENV_NAME",
    "SHARED_MODULE",
    "SINGLE_ENV_NAME",
    "FlatCommanderEnv",
    "RFSSwarmMultiAgentEnv",
    "env_creator",
    "make_env",
    "register",
    "shared_policy_mapping",
    "single_env_creator",
]

ENV_NAME = "rfs_swarm_multi_agent"
"""``register_env`` name of :class:`RFSSwarmMultiAgentEnv`."""
SINGLE_ENV_NAME = "rfs_swarm_commander"
"""``register_env`` name of the commander's Gymnasium task (:class:`FlatCommanderEnv`)."""
SHARED_MODULE = "shared"
"""Module id of the one policy every agent shares (parameter sharing)."""

ADAPTER_KEYS = ("seed", "infos")
"""``env_config`` keys read by the multi-agent adapter; every other key goes to the env."""
SINGLE_KEYS = ("seed", "env_id", "action_repeat")
"""``env_config`` keys read by the single-agent creator; the rest are ``gym.make`` kwargs."""


def _mixed_seed(seed: int, worker_index: int) -> int:
    """``seed`` for worker 0, else a 32-bit seed drawn from ``SeedSequence([seed, worker])``."""
    if worker_index == 0:
        return int(seed)
    state = np.random.SeedSequence([int(seed), int(worker_index)]).generate_state(1)
    return int(state[0])


def adapter_options(cfg: dict[str, Any]) -> tuple[int | None, bool]:
    """Pop and check the adapter's own keys (:data:`ADAPTER_KEYS`) from an env config:
    ``(seed or None, whether infos are "full")``; the rest is the env's."""
    base_seed = cfg.pop("seed", None)
    infos = cfg.pop("infos", "full")
    if infos not in ("full", "none"):
        raise ValueError(f"env_config['infos'] must be 'full' or 'none', got {infos!r}")
    if base_seed is not None and (
        isinstance(base_seed, bool) or not isinstance(base_seed, (int, np.integer))
    ):
        raise TypeError(f"env_config['seed'] must be an int, got {base_seed!r}")
    return (None if base_seed is None else int(base_seed)), infos == "full"


def _context(env_config: Mapping[str, Any] | None) -> tuple[dict[str, Any], int, int]:
    """``(plain dict, worker_index, vector_index)`` of an ``EnvContext`` or a plain dict."""
    cfg = dict(env_config or {})
    worker = int(getattr(env_config, "worker_index", 0) or 0)
    vector = int(getattr(env_config, "vector_index", 0) or 0)
    return cfg, worker, vector


class RFSSwarmMultiAgentEnv(MultiAgentEnv):
    """RLlib ``MultiAgentEnv`` over :class:`~rfs_swarm_env.RFSSwarmParallelEnv`.

    Parameters
    ----------
    env_config : dict or ray.rllib.env.EnvContext, optional
        Keywords of :func:`rfs_swarm_env.envs.pettingzoo_env` (``n_agents``, ``max_cycles``,
        ``team_reward``, nested config overrides such as ``{"birth": {"rate": 0.5}}``), plus the
        adapter's own keys:

        * ``"seed"`` (int): base seed of the first reset when RLlib gives none (see the module
          docstring);
        * ``"infos"``: ``"full"`` (default: the parallel env's per-agent info dicts) or
          ``"none"`` (empty dicts; smaller sample batches).

        An unknown or invalid key raises the parallel env's own error (``ValueError`` /
        ``TypeError`` naming the key).

    Attributes
    ----------
    par_env : RFSSwarmParallelEnv
        The wrapped PettingZoo env (its ``config``, ``simulator``, ``state()``, rendering).
    worker_index, vector_index : int
        From ``env_config`` (0 when built by hand).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "rfs_swarm_rllib_v0",
        "render_fps": 30,
    }

    def __init__(self, env_config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        cfg, self.worker_index, self.vector_index = _context(env_config)
        self._base_seed, self._full_infos = adapter_options(cfg)
        self.par_env = RFSSwarmParallelEnv(**cfg)
        self.render_mode = self.par_env.render_mode
        self._first_reset = True
        self.possible_agents = list(self.par_env.possible_agents)
        self.observation_spaces = {
            a: self.par_env.observation_space(a) for a in self.possible_agents
        }
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}
        # old-API attributes RLlib's checker looks for; every agent has the same spaces
        first = self.possible_agents[0]
        self.observation_space = self.observation_spaces[first]
        self.action_space = self.action_spaces[first]
        self._agent_ids = set(self.possible_agents)
        self.agents = []
        self._leaving: list[str] = []

    # ------------------------------------------------------------------ passthrough
    @property
    def config(self) -> Any:
        """The wrapped env's :class:`~rfs_swarm_env.SwarmConfig`."""
        return self.par_env.config

    @property
    def simulator(self) -> Any:
        """The wrapped env's ``simulator`` (:class:`~rfs_swarm_env.swarm.batch_view.SwarmView`:
        its swarm with the read-only attributes of a ``SwarmSimulator``)."""
        return self.par_env.simulator

    def get_observation_space(self, agent_id: str) -> spaces.Box:
        """The agent's observation space (seeded by the last ``reset(seed)``)."""
        return self.par_env.observation_space(agent_id)

    def get_action_space(self, agent_id: str) -> spaces.Box:
        """The agent's action ``Box(-1, 1, (2,))`` (seeded by the last ``reset(seed)``)."""
        return self.par_env.action_space(agent_id)

    # ------------------------------------------------------------------ reset / step
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode (see the module docstring for how ``seed`` is used)."""
        if seed is None and self._first_reset and self._base_seed is not None:
            seed = self._base_seed + self.vector_index
        if seed is not None:
            seed = _mixed_seed(seed, self.worker_index)
        self._first_reset = False
        obs, infos = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        self._leaving = []
        return obs, self._infos(infos)

    def step(self, action_dict: Mapping[str, Any]) -> MultiAgentStep:
        """One step of every alive agent; ``action_dict`` must hold exactly the alive agents."""
        obs, rew, term, trunc, infos = self.par_env.step(action_dict)
        alive = list(self.par_env.agents)
        self._leaving = [a for a in obs if term.get(a) or trunc.get(a)]
        self.agents = alive + self._leaving
        over = not alive
        truncated_all = over and any(trunc.values())
        term["__all__"] = over and not truncated_all
        trunc["__all__"] = truncated_all
        return obs, rew, term, trunc, self._infos(infos)

    def _infos(self, infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        return infos if self._full_infos else {a: {} for a in infos}

    def alive_agents(self) -> list[str]:
        """The agents alive now (``agents`` without those that left in the last step)."""
        return list(self.par_env.agents)

    def state(self) -> np.ndarray:
        """The wrapped env's global state (for centralized critics)."""
        return self.par_env.state()

    def render(self) -> np.ndarray | None:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()


class FlatCommanderEnv(gym.Wrapper):
    """A Gymnasium swarm env with its ``(K, 4)`` (or ``(K, 2)``) action flattened to ``(4 K,)``.

    RLlib's default action distributions need a one-dimensional ``Box``. ``action_repeat``
    holds each action for that many env steps (rewards summed, as ``train_ppo.py`` does).
    ``reset(seed=s)`` of an env of ``worker_index`` ``w > 0`` uses ``SeedSequence([s, w])``.
    """

    def __init__(self, env: gym.Env, action_repeat: int = 1, worker_index: int = 0) -> None:
        super().__init__(env)
        space = env.action_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"FlatCommanderEnv needs a Box action space, got {space!r}")
        self.action_repeat = as_action_repeat(action_repeat)
        self.inner_shape = space.shape
        self.action_space = spaces.Box(
            space.low.reshape(-1), space.high.reshape(-1), dtype=space.dtype
        )
        self.worker_index = int(worker_index)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seed = _mixed_seed(seed, self.worker_index)
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any):
        a = np.asarray(action, dtype=self.action_space.dtype).reshape(self.inner_shape)
        return repeat_step(self.env, a, self.action_repeat)


# ---------------------------------------------------------------------- creators, registration
def env_creator(env_config: Mapping[str, Any] | None = None) -> RFSSwarmMultiAgentEnv:
    """``register_env`` creator of :data:`ENV_NAME` (an ``EnvContext`` or dict)."""
    return RFSSwarmMultiAgentEnv(env_config)


def single_env_creator(env_config: Mapping[str, Any] | None = None) -> FlatCommanderEnv:
    """``register_env`` creator of :data:`SINGLE_ENV_NAME`.

    ``env_config``: ``"env_id"`` (default ``"RFSSwarm-v0"``, any registered swarm id),
    ``"action_repeat"`` (default 1), ``"seed"`` (ignored here: RLlib seeds single-agent envs
    itself), and ``gym.make`` keyword arguments.
    """
    cfg, worker, _vector = _context(env_config)
    env_id = cfg.pop("env_id", "RFSSwarm-v0")
    repeat = cfg.pop("action_repeat", 1)
    cfg.pop("seed", None)
    import rfs_swarm_env  # noqa: F401  (registers the ids)

    return FlatCommanderEnv(gym.make(env_id, **cfg), action_repeat=repeat, worker_index=worker)


def make_env(setting: str, env_config: Mapping[str, Any] | None = None) -> Any:
    """Build the env of ``setting`` (``"multi"`` or ``"single"``) once, e.g. to check a config
    in the driver before any actor starts; compiles nothing (no reset)."""
    if setting == "multi":
        return env_creator(env_config)
    if setting == "single":
        return single_env_creator(env_config)
    raise ValueError(f"setting must be 'multi' or 'single', got {setting!r}")


def shared_policy_mapping(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    """Every agent maps to :data:`SHARED_MODULE` (parameter sharing)."""
    return SHARED_MODULE


def register() -> None:
    """``ray.tune.registry.register_env`` both creators (idempotent; call in the driver)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, env_creator)
    register_env(SINGLE_ENV_NAME, single_env_creator)
