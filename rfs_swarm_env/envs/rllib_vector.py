"""RLlib sampling over the batched core: ``num_envs`` swarms in one batched step per env runner.

Needs the ``rllib`` extra (``pip install -e ".[rllib]"``); ``import rfs_swarm_env`` never
imports this module or Ray.

RLlib's ``MultiAgentEnvRunner`` wraps ``num_envs_per_env_runner`` copies of a ``MultiAgentEnv``
(here :class:`~rfs_swarm_env.envs.rllib.RFSSwarmMultiAgentEnv`) in a
``SyncVectorMultiAgentEnv``, which steps them one after the other in Python.
:class:`RFSSwarmVectorMultiAgentEnv` is that vector env built natively instead: its ``num_envs``
swarms are the rows of one
:class:`~rfs_swarm_env.envs.multiagent_vector.RFSSwarmMultiAgentVectorEnv` (one batched
simulator step, one batched filter update, one batched observation encoding for every swarm
and agent), and only the final dicts that RLlib's episodes need are built per swarm.
:class:`RFSSwarmEnvRunner` is the ``MultiAgentEnvRunner`` that builds it::

    config.env_runners(env_runner_cls=RFSSwarmEnvRunner, num_envs_per_env_runner=8)

What the runner sees is what it sees from ``SyncVectorMultiAgentEnv`` over
``RFSSwarmMultiAgentEnv``, dict for dict:

* ``reset`` returns ``(list of B observation dicts, list of B info dicts)``; ``step(list of B
  action dicts)`` returns ``(observations list, rewards, terminations, truncations, infos)``,
  the last four object arrays of ``B`` dicts, with ``"__all__"`` in terminations and
  truncations. Agent names, spaces, the newborns' entry (reward 0), the dead agents' single
  ``terminateds[a] = True`` report, ``truncateds`` at the time limit, ``"__all__"`` and the
  per-agent infos (``env_config["infos"]``) are the adapter's.
* Autoreset ``"next_step"``: in the step after a swarm's episode ended, its row holds the new
  episode's reset observations and infos, rewards 0 and terminations / truncations ``False``
  for every possible agent and ``"__all__"`` ``False``; its actions are ignored.
* Seeding: sub-env ``i`` of a runner of ``worker_index`` ``w`` is seeded as the adapter of
  ``vector_index`` ``i`` would be (``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``, mixed
  with ``w``; without a seed ``env_config["seed"] + i``; later episodes draw their seed from
  the sub-env's own generator, as the PettingZoo env's unseeded ``reset`` does). So the swarm
  of row ``i`` equals ``RFSSwarmMultiAgentEnv(EnvContext(env_config, worker_index=w,
  vector_index=i))`` under the same actions, bit for bit, across autoresets too. (RLlib's own
  ``make_env`` gives every sub-env ``vector_index`` 0.) The core's own next-step reset
  continues a swarm's random stream; an ended row is therefore reset once more in the same
  step with the seed the adapter would draw (``core.reset`` with a ``reset_mask``: one extra
  reset per ended episode).

``envs`` holds one lightweight :class:`SwarmSlot` per swarm (a ``MultiAgentEnv`` with the
possible agents, spaces and current ``agents`` of its row; it cannot be reset or stepped on
its own), which is what the runner reads (``envs[i].unwrapped.possible_agents``,
``get_observation_space``, ``get_action_space``). RLlib's env checker resets and steps each
``envs[i].unwrapped``; :class:`RFSSwarmEnvRunner` runs it on one
``RFSSwarmMultiAgentEnv`` of the same ``env_config`` instead (unless
``disable_env_checking``).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from rfs_swarm_env.utils.extras import require_extra

require_extra("rllib", "rfs_swarm_env.envs.rllib_vector")  # one line naming the extra

from ray.rllib.env.env_context import EnvContext  # noqa: E402
from ray.rllib.env.multi_agent_env import MultiAgentEnv  # noqa: E402
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner  # noqa: E402
from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv  # noqa: E402

from rfs_swarm_env.envs._common import known_options  # noqa: E402
from rfs_swarm_env.envs.multiagent_vector import RFSSwarmMultiAgentVectorEnv  # noqa: E402
from rfs_swarm_env.envs.pettingzoo_env import (  # noqa: E402
    EXTRA_INFO,
    SHARED_INFO,
    agent_name,
)
from rfs_swarm_env.envs.rllib import (  # noqa: E402
    ENV_NAME,
    RFSSwarmMultiAgentEnv,
    _context,
    _mixed_seed,
    adapter_options,
    env_creator,
)
from rfs_swarm_env.envs.vector_env import seed_list  # noqa: E402
from rfs_swarm_env.swarm.batch import BATCH_RESET_OPTIONS  # noqa: E402

__all__ = ["RFSSwarmEnvRunner", "RFSSwarmVectorMultiAgentEnv", "SwarmSlot"]

logger = logging.getLogger(__name__)

RENDER_KEYS = ("render_mode", "render_agent", "render_width", "render_height", "show_heatmap")
"""Keywords of the PettingZoo env that the batched env does not take (it does not render)."""


def _adapter_options(cfg: dict[str, Any]) -> tuple[int | None, bool]:
    """:func:`~rfs_swarm_env.envs.rllib.adapter_options` (the adapter's own keys), and no
    rendering keys: the batched env does not render."""
    options = adapter_options(cfg)
    rendering = [k for k in RENDER_KEYS if k in cfg]
    if rendering:
        raise ValueError(
            f"env_config keys {rendering} render, which the batched env does not; use the "
            "sync vectorization (RFSSwarmMultiAgentEnv) to render"
        )
    return options


class SwarmSlot(MultiAgentEnv):
    """Row ``index`` of a :class:`RFSSwarmVectorMultiAgentEnv` as a ``MultiAgentEnv``.

    Holds what RLlib's runner reads per sub-env: ``possible_agents``, ``observation_spaces``,
    ``action_spaces`` (the vector env's dicts, shared by every slot), ``get_observation_space``,
    ``get_action_space`` and ``agents`` (the agents of the row's last reported dicts, as the
    adapter's ``agents``). The row is stepped by the vector env: ``reset`` and ``step`` raise.
    """

    def __init__(self, parent: RFSSwarmVectorMultiAgentEnv, index: int) -> None:
        self.possible_agents = parent.possible_agents
        self.agents: list[str] = []
        super().__init__()
        self.index = int(index)
        self.metadata = parent.metadata
        self.render_mode = None
        self.observation_spaces = parent.single_observation_spaces
        self.action_spaces = parent.single_action_spaces
        self.observation_space = parent.agent_observation_space
        self.action_space = parent.agent_action_space
        self._agent_ids = set(self.possible_agents)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        raise RuntimeError(
            f"SwarmSlot {self.index} is a row of a batched env: reset the "
            "RFSSwarmVectorMultiAgentEnv (or use RFSSwarmMultiAgentEnv for a single swarm)"
        )

    def step(self, action_dict: Mapping[str, Any]) -> Any:
        raise RuntimeError(
            f"SwarmSlot {self.index} is a row of a batched env: step the "
            "RFSSwarmVectorMultiAgentEnv (or use RFSSwarmMultiAgentEnv for a single swarm)"
        )

    def get_observation_space(self, agent_id: str) -> spaces.Box:
        return self.observation_spaces[agent_id]

    def get_action_space(self, agent_id: str) -> spaces.Box:
        return self.action_spaces[agent_id]


class RFSSwarmVectorMultiAgentEnv(VectorMultiAgentEnv):
    """``num_envs`` swarms of :class:`~rfs_swarm_env.envs.rllib.RFSSwarmMultiAgentEnv` in one
    batched :class:`~rfs_swarm_env.envs.multiagent_vector.RFSSwarmMultiAgentVectorEnv`.

    Parameters
    ----------
    num_envs : int
        Swarms ``B`` (RLlib's ``num_envs_per_env_runner``).
    env_config : dict or ray.rllib.env.EnvContext, optional
        As :class:`~rfs_swarm_env.envs.rllib.RFSSwarmMultiAgentEnv`'s (``"seed"``, ``"infos"``
        and the PettingZoo env's keywords), without the rendering keywords
        (:data:`RENDER_KEYS`, ``ValueError``). Its ``worker_index`` mixes the seeds; its
        ``vector_index`` ``v`` (0 from RLlib) makes row ``i`` the sub-env of vector index
        ``v + i``.

    Attributes
    ----------
    core : RFSSwarmMultiAgentVectorEnv
        The batched env (its ``config``, ``sim``, ``state()``, ``(B, C)`` arrays).
    envs : list of SwarmSlot
        One per swarm.
    possible_agents : list of str
        ``agent_0 .. agent_{C-1}``, ``C = core.capacity`` (the adapter's names).
    single_observation_spaces, single_action_spaces : dict
        Every possible agent -> its ``Box`` (one object for all agents).
    single_observation_space, single_action_space : gymnasium.spaces.Dict
        The same, as ``Dict`` spaces (RLlib's connectors need them).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": [],
        "name": "rfs_swarm_rllib_vector_v0",
        "autoreset_mode": "next_step",
    }

    def __init__(self, num_envs: int, env_config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an int, got {num_envs!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        cfg, self.worker_index, self.vector_index = _context(env_config)
        self._base_seed, self._full_infos = _adapter_options(cfg)
        self.core = RFSSwarmMultiAgentVectorEnv(int(num_envs), **cfg)
        self.num_envs = B = self.core.num_envs
        C = self.core.capacity
        self.possible_agents = [agent_name(i) for i in range(C)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._names = np.array(self.possible_agents, dtype=object)
        self.agent_observation_space = self.core.single_observation_space
        self.agent_action_space = self.core.single_action_space
        self.single_observation_spaces = dict.fromkeys(
            self.possible_agents, self.agent_observation_space
        )
        self.single_action_spaces = dict.fromkeys(self.possible_agents, self.agent_action_space)
        self.single_observation_space = spaces.Dict(self.single_observation_spaces)
        self.single_action_space = spaces.Dict(self.single_action_spaces)
        # the autoreset row's dicts (SyncVectorMultiAgentEnv's), copied per use
        self._zero_rewards = dict.fromkeys(self.possible_agents, 0.0)
        self._no_dones = {**dict.fromkeys(self.possible_agents, False), "__all__": False}
        self.envs = [SwarmSlot(self, b) for b in range(B)]
        self._rngs: list[np.random.Generator | None] = [None] * B
        self._first_reset = True
        self._autoreset = np.zeros(B, dtype=bool)

    # ------------------------------------------------------------------ passthrough
    @property
    def config(self) -> Any:
        """The batched env's :class:`~rfs_swarm_env.SwarmConfig` (every swarm's)."""
        return self.core.config

    def state(self) -> np.ndarray:
        """Every swarm's global state ``(B, S)`` (the adapter's ``state()`` per row)."""
        return self.core.state()

    # ------------------------------------------------------------------ reset / step
    def _seeds(self, seed: int | Sequence[int | None] | None, rows: np.ndarray) -> list[Any]:
        """The core's seed of every row of ``rows`` (None elsewhere), as the adapter of
        vector index ``vector_index + b`` and its PettingZoo env would seed its reset."""
        B = self.num_envs
        given = seed_list(seed, B)  # SyncVectorMultiAgentEnv's convention
        if seed is None and self._first_reset and self._base_seed is not None:
            given = [self._base_seed + self.vector_index + b for b in range(B)]
        out: list[Any] = [None] * B
        for b in np.flatnonzero(rows).tolist():
            s = given[b]
            if s is not None:  # RFSSwarmMultiAgentEnv.reset, then RFSSwarmParallelEnv.reset
                s = _mixed_seed(s, self.worker_index)
                self._rngs[b] = seeding.np_random(s)[0]
            else:
                if self._rngs[b] is None:
                    self._rngs[b] = seeding.np_random()[0]
                s = int(self._rngs[b].integers(2**63))
            out[b] = s
        return out

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[list[dict[str, np.ndarray]], list[dict[str, dict[str, Any]]]]:
        """Reset every swarm (``seed`` ``s``: sub-env ``i`` gets ``s + i``, or one entry per
        env); returns ``(observations, infos)``, one dict per swarm."""
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
            self.agent_action_space.seed(int(seed))  # random_actions: one stream, reproducible
        rows = np.ones(self.num_envs, dtype=bool)
        seeds = self._seeds(seed, rows)
        self._first_reset = False
        core_options = known_options(options, BATCH_RESET_OPTIONS)  # as the PettingZoo env
        obs, info = self.core.reset(seed=seeds, options=core_options)
        self._autoreset[:] = False
        born = info["born"]
        b, i = np.nonzero(born)
        observations, infos = self._dicts(b, i, obs[b, i], born.sum(axis=1), info, (), None)
        for slot, d in zip(self.envs, observations, strict=True):
            slot.agents = list(d)
        return observations, infos

    def step(self, actions: Sequence[Mapping[str, Any]]) -> tuple[Any, ...]:
        """One batched step; ``actions[b]`` holds exactly the alive agents of swarm ``b``
        (ignored for a swarm that restarts in this step)."""
        B = self.num_envs
        if len(actions) != B:
            raise ValueError(f"actions must hold one dict per env ({B}), got {len(actions)}")
        pending = self._autoreset
        core = self.core
        step = core.step(self._action_array(actions, pending))
        obs, rew, term, trunc, info = step
        report = info["acted"] | info["born"]
        if pending.any():  # next_step: the ended swarms restart, seeded as the adapter's reset
            seeds = self._seeds(None, pending)
            robs, rinfo = core.reset(seed=seeds, options={"reset_mask": pending})
            report = np.where(pending[:, None], rinfo["born"], report)
        b, i = np.nonzero(report)
        counts = report.sum(axis=1)
        obs_sel = obs[b, i]
        if pending.any():
            p = pending[b]
            obs_sel[p] = robs[b[p], i[p]]
            info = dict(info)
            info.update({k: np.where(pending, rinfo[k], info[k]) for k, _ in SHARED_INFO})
        sim = core.sim
        over = (sim.step_count >= core.max_cycles) | (sim.n_alive == 0)
        trunc_all = over & trunc.any(axis=1)
        term_all = over & ~trunc_all
        extra = tuple(k for k in EXTRA_INFO if k in info)
        observations, infos = self._dicts(b, i, obs_sel, counts, info, extra, pending)
        names = self._names[i].tolist()
        rew_l, term_l, trunc_l = rew[b, i].tolist(), term[b, i].tolist(), trunc[b, i].tolist()
        ends = np.cumsum(counts).tolist()
        rewards = np.empty(B, dtype=object)
        terminateds = np.empty(B, dtype=object)
        truncateds = np.empty(B, dtype=object)
        start = 0
        for row, end in enumerate(ends):
            if pending[row]:
                rewards[row] = dict(self._zero_rewards)
                terminateds[row] = dict(self._no_dones)
                truncateds[row] = dict(self._no_dones)
            else:
                n = names[start:end]
                rewards[row] = dict(zip(n, rew_l[start:end], strict=True))
                terminateds[row] = dict(zip(n, term_l[start:end], strict=True))
                terminateds[row]["__all__"] = bool(term_all[row])
                truncateds[row] = dict(zip(n, trunc_l[start:end], strict=True))
                truncateds[row]["__all__"] = bool(trunc_all[row])
            start = end
        for slot, d in zip(self.envs, observations, strict=True):
            slot.agents = list(d)
        self._autoreset = over & ~pending
        infos_arr = np.empty(B, dtype=object)
        for row, d in enumerate(infos):
            infos_arr[row] = d
        return observations, rewards, terminateds, truncateds, infos_arr

    # ------------------------------------------------------------------ pieces
    def _action_array(
        self, actions: Sequence[Mapping[str, Any]], pending: np.ndarray
    ) -> np.ndarray:
        """The core's ``(B, C, 2)`` actions from one dict per swarm; checks that every swarm
        not restarting holds an action for exactly its alive agents (``ValueError``)."""
        B, C = self.num_envs, self.core.capacity
        u = np.zeros((B, C, 2))
        lens = [len(d) for d in actions]
        keys = [k for d in actions for k in d]
        if not keys:
            ids = np.zeros(0, dtype=np.int64)
        else:
            try:
                ids = np.fromiter(map(self._index.__getitem__, keys), np.int64, len(keys))
            except (KeyError, TypeError):
                bad = [k for k in keys if k not in self._index][:10]
                raise ValueError(f"unknown agents {bad} (not in possible_agents)") from None
        rows = np.repeat(np.arange(B), lens)
        given = np.zeros((B, C), dtype=bool)
        given[rows, ids] = True
        need = self.core.sim.alive & ~pending[:, None]
        if not np.array_equal(given & ~pending[:, None], need):
            row = int(np.flatnonzero(np.any((given & ~pending[:, None]) != need, axis=1))[0])
            missing = self._names[need[row] & ~given[row]].tolist()[:10]
            extra = self._names[given[row] & ~need[row]].tolist()[:10]
            raise ValueError(
                f"env {row}: actions must hold exactly the alive agents; missing {missing}, "
                f"not alive {extra}"
            )
        if keys:
            try:
                vals = np.asarray([v for d in actions for v in d.values()], dtype=np.float64)
            except (ValueError, TypeError):
                vals = None
            if vals is None or vals.shape != (len(keys), 2):
                raise ValueError("every action must be a numeric array of shape (2,)")
            keep = ~pending[rows]
            bad = keep & ~np.all(np.isfinite(vals), axis=1)
            if bad.any():
                names = [keys[j] for j in np.flatnonzero(bad)[:10]]
                raise ValueError(f"actions of {names} contain NaN or inf")
            u[rows[keep], ids[keep]] = vals[keep]
        return u

    def _dicts(
        self,
        b: np.ndarray,
        i: np.ndarray,
        obs: np.ndarray,
        counts: np.ndarray,
        info: Mapping[str, Any],
        extra: Sequence[str],
        restart: np.ndarray | None,
    ) -> tuple[list[dict[str, np.ndarray]], list[dict[str, dict[str, Any]]]]:
        """Per swarm, the observation and info dicts of the agents ``(b, i)`` (row-major, as
        ``np.nonzero`` gives them), ``obs (n, D)`` theirs; the PettingZoo env's info dicts (or
        empty ones, ``infos="none"``), ``extra`` keys only for the rows not in ``restart`` (bool
        ``(B,)``, the swarms that restarted in the step; None at a reset)."""
        names = self._names[i].tolist()
        ends = np.cumsum(counts).tolist()
        rows_obs = list(obs)
        observations = []
        start = 0
        for end in ends:
            observations.append(dict(zip(names[start:end], rows_obs[start:end], strict=True)))
            start = end
        if not self._full_infos:
            return observations, [{a: {} for a in d} for d in observations]
        shared_cols = [np.asarray(info[k]).astype(t).tolist() for k, t in SHARED_INFO]
        keys = [k for k, _ in SHARED_INFO]
        ids = i.tolist()
        groups = self.core.sim.groups[b, i].tolist()
        cost = np.asarray(info["control_cost"])[b, i].tolist()
        extra_cols = [np.asarray(info[k])[b, i].tolist() for k in extra]
        infos = []
        start = 0
        for row, end in enumerate(ends):
            shared = dict(zip(keys, (col[row] for col in shared_cols), strict=True))
            with_extra = bool(extra) and not (restart is not None and restart[row])
            d = {}
            for j in range(start, end):
                entry = {"id": ids[j], "group": groups[j], "control_cost": cost[j], **shared}
                if with_extra:
                    entry.update(zip(extra, (col[j] for col in extra_cols), strict=True))
                d[names[j]] = entry
            infos.append(d)
            start = end
        return observations, infos

    def close_extras(self, **kwargs: Any) -> None:
        core = getattr(self, "core", None)  # None: the constructor raised
        if core is not None:
            core.close()


class RFSSwarmEnvRunner(MultiAgentEnvRunner):
    """``MultiAgentEnvRunner`` whose env is one :class:`RFSSwarmVectorMultiAgentEnv` of
    ``config.num_envs_per_env_runner`` swarms (``config.env_config``, this runner's
    ``worker_index``), instead of a ``SyncVectorMultiAgentEnv`` of as many
    :class:`~rfs_swarm_env.envs.rllib.RFSSwarmMultiAgentEnv`.

    ``config.env`` must be the swarm's multi-agent env (:data:`~rfs_swarm_env.envs.rllib.
    ENV_NAME`, ``env_creator``, ``RFSSwarmMultiAgentEnv``) or unset. Unless
    ``config.disable_env_checking``, RLlib's ``check_multiagent_environments`` runs on one
    ``RFSSwarmMultiAgentEnv`` of the same ``env_config`` (the batch's rows cannot be stepped
    one by one; the dicts are the same).

    Threads: a remote runner (``worker_index > 0``) given one CPU
    (``num_cpus_per_env_runner``, default 1) runs the compiled kernels serially
    (:func:`rfs_swarm_env._kernels.threads.set_policy` ``(None)`` in its process): a batch of
    swarms is large enough for the threaded builds, whose threads would compete with the other
    runners for the cores Ray gave them.
    """

    def make_env(self) -> None:
        self._limit_threads()
        self._make_env()

    def _limit_threads(self) -> None:
        """Serial kernels in a remote runner of one CPU (see the class docstring)."""
        if (self.worker_index or 0) > 0 and float(self.config.num_cpus_per_env_runner or 1) <= 1:
            from rfs_swarm_env._kernels.threads import set_policy

            set_policy(None)

    def _make_env(self) -> None:
        # as MultiAgentEnvRunner.make_env (ray 2.61), with the batched env built directly
        from ray.rllib.callbacks.utils import make_callback
        from ray.rllib.utils.pre_checks.env import check_multiagent_environments

        if self.env is not None:
            try:
                self.env.close()
            except Exception as e:
                logger.warning(
                    "Tried closing the existing env (multi-agent), but failed with "
                    f"error: {e.args[0]}"
                )
            del self.env

        env_ctx = self.config.env_config
        if not isinstance(env_ctx, EnvContext):
            env_ctx = EnvContext(
                env_ctx,
                worker_index=self.worker_index,
                num_workers=self.config.num_env_runners,
                remote=self.config.remote_worker_envs,
            )
        env = self.config.env
        if env not in (None, ENV_NAME, env_creator, RFSSwarmMultiAgentEnv):
            raise ValueError(
                f"RFSSwarmEnvRunner builds the swarm's multi-agent env only (config.env "
                f"{ENV_NAME!r}), got config.env={env!r}"
            )
        self.env = RFSSwarmVectorMultiAgentEnv(self.config.num_envs_per_env_runner, env_ctx)
        self.num_envs: int = self.env.num_envs
        assert self.num_envs == self.config.num_envs_per_env_runner
        if not self.config.disable_env_checking:
            probe = RFSSwarmMultiAgentEnv(env_ctx)
            try:
                check_multiagent_environments(probe)
            finally:
                probe.close()

        # Set the flag to reset all envs upon the next `sample()` call.
        self._needs_initial_reset = True

        make_callback(
            "on_environment_created",
            callbacks_objects=self._callbacks,
            callbacks_functions=self.config.callbacks_on_environment_created,
            kwargs=dict(
                env_runner=self,
                metrics_logger=self.metrics,
                env=self.env.unwrapped,
                env_context=env_ctx,
            ),
        )
