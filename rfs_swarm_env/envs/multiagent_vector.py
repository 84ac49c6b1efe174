"""Batched multi-agent env: ``B`` swarms of the PettingZoo task in one batched simulator step."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from rfs_swarm_env.envs._common import agent_layout, commander_layout, resolve_config
from rfs_swarm_env.envs.vector_env import batch_reset, next_step_reset
from rfs_swarm_env.swarm.batch import BatchSimulator
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.reward import difference_divergence, local_divergence
from rfs_swarm_env.utils.memory import MemoryLimitError, check_limit
from rfs_swarm_env.utils.validation import real_array

__all__ = ["RFSSwarmMultiAgentVectorEnv"]


def slot_bytes(size: int) -> int:
    """Bytes of the env's own per-step arrays per agent slot for observations of ``size``
    entries: the float32 observation, the encoder's float64 copy, rewards and masks."""
    return size * (4 + 8 + 4) + 64


def _episode_config(
    cfg: SwarmConfig, max_cycles: int | None, overrides: Mapping[str, Any]
) -> SwarmConfig:
    """``cfg`` with ``max_steps = max_cycles`` (if given) and per-agent observers on
    (``"none"`` -> ``"per_agent"``, ``"central"`` -> ``"both"``)."""
    if max_cycles is not None:
        if isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)):
            raise TypeError(f"max_cycles must be an int, got {type(max_cycles).__name__}")
        if max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {max_cycles}")
        if "max_steps" in overrides and overrides["max_steps"] != max_cycles:
            raise ValueError(
                f"max_cycles = {max_cycles} and max_steps = {overrides['max_steps']} are the "
                "same setting (the episode length); give one of them"
            )
        try:
            cfg = cfg.replace(max_steps=int(max_cycles))
        except MemoryLimitError as err:  # name the setting as it was given here
            msg = str(err).replace("max_steps", "max_cycles (max_steps)")
            raise MemoryLimitError(msg) from None
    mode = {"none": "per_agent", "central": "both"}.get(cfg.observer.mode, cfg.observer.mode)
    if mode != cfg.observer.mode:
        cfg = cfg.replace(**{"observer.mode": mode})
    return cfg


def _check_agent_options(
    cfg: SwarmConfig, n_observed_components: object, local_reward_weight: object, team_reward: str
) -> float:
    """Validate the per-agent observation and reward options; returns ``local_reward_weight``."""
    if isinstance(n_observed_components, bool) or not isinstance(
        n_observed_components, (int, np.integer)
    ):
        raise TypeError("n_observed_components must be an int")
    if n_observed_components < 1:
        raise ValueError(f"n_observed_components must be >= 1, got {n_observed_components}")
    lam = float(local_reward_weight)  # type: ignore[arg-type]
    if not (np.isfinite(lam) and lam >= 0):
        raise ValueError(f"local_reward_weight must be finite and >= 0, got {local_reward_weight}")
    if team_reward not in ("shared", "difference"):
        raise ValueError(f"team_reward must be 'shared' or 'difference', got {team_reward!r}")
    if team_reward == "difference" and cfg.reward.source != "truth":
        raise ValueError("team_reward='difference' needs reward.source='truth'")
    return lam


class RFSSwarmMultiAgentVectorEnv:
    """
    ## Description

    ``num_envs`` swarms of the decentralized task of
    :class:`~rfs_swarm_env.envs.pettingzoo_env.RFSSwarmParallelEnv` (every agent chooses its
    own acceleration and runs its own GM-PHD filter) stepped together by one
    :class:`~rfs_swarm_env.swarm.batch.BatchSimulator`, for parameter-shared training: one
    step of all swarms and all their agents is one batched pass, with no Python loop over
    swarms or agents. Arrays are indexed by swarm and agent id, ``(B, C, ...)`` with
    ``C = config.max_agents`` ids per episode: an id is a slot, a newborn takes the next unused
    id of its swarm, and an id is never reused within an episode (``info["episode"]`` counts the
    episodes of each swarm, so ``(episode, id)`` names an agent for good).

    The parallel env is this env's ``B = 1`` view (it steps one of these with ``num_envs = 1``
    and turns its arrays into dicts): swarm ``b`` here and a parallel env reset with swarm
    ``b``'s seed give the same rollout under the same actions, bit for bit.

    ## Spaces

    Per agent (``single_observation_space``, ``single_action_space``): the parallel env's
    ``Box(low, high, (5 + K + 15 J + 15 T,), float32)`` (:attr:`observation_layout`) and
    ``Box(-1, 1, (2,), float32)``; batched: ``observation_space (B, C, D)``,
    ``action_space (B, C, 2)``. Actions of slots without an alive agent are ignored (any
    value, NaN included); an alive agent's NaN / inf raises ``ValueError``.

    ## Step

    ``step(actions) -> (obs, rewards, terminations, truncations, info)``, each ``(B, C)``
    (``obs (B, C, D)``), exactly as the parallel env's dicts would hold them:

    * ``info["acted"]``: the agents alive before the step; ``info["born"]``: the newborns of
      the step (not in the step that truncates); ``info["alive"]``: alive after it; the
      reported agents are ``acted | born``, the other slots hold zeros;
    * ``terminations``: the agents that died; ``truncations``: the alive agents at the episode's
      time limit;
    * ``rewards``: the parallel env's ``-c_D D(f, g) - R ||u_a||^2`` (or the difference
      reward, ``team_reward="difference"``), minus ``lambda_loc c_D D(hat f_a, g_a)``; 0 for a
      newborn.

    Per-swarm values are in ``info`` as ``(B,)`` arrays (``divergence_truth``,
    ``divergence_estimate``, ``n_alive``, ``births``, ``deaths``, ``births_dropped``,
    ``ospa_agents``, ...: :data:`~rfs_swarm_env.swarm.batch.BATCH_INFO_KEYS`), with
    ``info["control_cost"]``, ``info["difference_divergence"]`` and ``info["local_divergence"]``
    per agent ``(B, C)`` where enabled.

    ## Autoreset

    ``AutoresetMode.NEXT_STEP``: a swarm whose episode ended (every agent dead, or the time
    limit) is reset in the next step, which ignores its actions and reports its new agents as
    ``born`` with reward 0 (``info["reset"]`` flags those swarms).
    ``reset(seed=..., options={"reset_mask": mask})`` resets some swarms only.

    ## Arguments

    ``RFSSwarmMultiAgentVectorEnv(num_envs, config=None, *, preset=None, max_cycles=None,
    n_observed_components=8, local_reward_weight=0.0, team_reward="shared", **overrides)``:
    as :class:`~rfs_swarm_env.envs.pettingzoo_env.RFSSwarmParallelEnv`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": [],
        "name": "rfs_swarm_v0_vector",
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int,
        config: SwarmConfig | dict[str, Any] | None = None,
        *,
        preset: str | None = None,
        max_cycles: int | None = None,
        n_observed_components: int = 8,
        local_reward_weight: float = 0.0,
        team_reward: str = "shared",
        **overrides: Any,
    ) -> None:
        cfg = _episode_config(resolve_config(config, preset, overrides), max_cycles, overrides)
        lam = _check_agent_options(cfg, n_observed_components, local_reward_weight, team_reward)
        self.config = cfg
        self.max_cycles = cfg.max_steps
        self.local_reward_weight = lam
        self.team_reward = team_reward
        self.sim = BatchSimulator(cfg, num_envs)
        self.num_envs = B = self.sim.n_swarms
        self.capacity = C = self.sim.capacity
        self.state_layout = commander_layout(cfg, C)
        self.observation_layout = agent_layout(cfg, n_observed_components, C)
        lay = self.observation_layout
        # the env's own (B, C, ...) arrays per step (observations, the encoder's float64 copy,
        # rewards, masks), beyond the simulator's estimate checked by BatchSimulator
        check_limit(
            B * C * slot_bytes(lay.size),
            cfg.memory_limit_gb,
            f"the batched multi-agent env's observations ({B:,} swarms x {C:,} agent ids x "
            f"{lay.size} entries)",
            "lower num_envs, the capacity or n_observed_components, or raise memory_limit_gb "
            "(None: no limit)",
        )
        self.single_observation_space = spaces.Box(lay.low, lay.high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(
            np.broadcast_to(lay.low, (B, C, lay.size)),
            np.broadcast_to(lay.high, (B, C, lay.size)),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(B, C, 2), dtype=np.float32)
        self.render_mode = None
        self.episode = np.zeros(B, dtype=np.int64)
        self._autoreset = np.zeros(B, dtype=bool)
        self._started = False

    # ------------------------------------------------------------------ reset / step
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every swarm, or those of ``options["reset_mask"]``; ``seed`` as in
        :meth:`RFSSwarmVectorEnv.reset`. Returns ``(obs (B, C, D), info)`` with the new agents
        as ``info["born"]``."""
        info, rows = batch_reset(
            self.sim, seed, options, self._started, self.observation_layout.n_targets
        )
        self._started = True
        self.episode[rows] += 1
        self._autoreset[rows] = False
        born = self.sim.alive & rows[:, None]
        zeros = np.zeros(born.shape)
        return self.observations(born), self._info(info, born, born, zeros, rows)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply every alive agent's acceleration ``actions (B, C, 2)`` in ``[-1, 1]``."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        sim, cfg = self.sim, self.config
        a = real_array("actions", actions)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
        acted = sim.alive.copy()
        # slots without an alive agent, and the swarms that restart this step, ignore theirs
        # (an ended swarm still steps before its reset: with zero actions, so that its new
        # episode does not depend on the ignored actions)
        a = np.where(acted[..., None] & ~self._autoreset[:, None, None], a, 0.0)
        if not np.all(np.isfinite(a)):
            raise ValueError("actions of alive agents contain NaN or inf")
        accel = np.clip(a, -1.0, 1.0) * cfg.max_accel
        _, _, info = sim.step(agent_accel=accel)
        alive = sim.alive
        truncate = sim.step_count >= self.max_cycles
        born = alive & ~acted & ~truncate[:, None]
        term = acted & ~alive
        trunc = acted & alive & truncate[:, None]
        u = np.clip(accel, -cfg.max_accel, cfg.max_accel)
        cost = cfg.reward.control_cost * np.sum(u * u, axis=-1) * acted
        scale = cfg.reward.scale
        extra: dict[str, np.ndarray] = {}
        if self.team_reward == "difference":
            diff = self._difference_divergence(acted, info)
            extra["difference_divergence"] = diff
            rew = (-scale * diff - cost) * acted
        else:
            rew = (-scale * info["divergence"][:, None] - cost) * acted
        report = acted | born
        if self.local_reward_weight > 0:
            local = self._local_divergence(report)
            extra["local_divergence"] = local
            rew = rew - self.local_reward_weight * scale * local * acted
        obs = self.observations(report)
        auto = self._autoreset.copy()
        if auto.any():  # NEXT_STEP: the swarms whose episode ended start again instead
            info = next_step_reset(sim, auto, info)
            self.episode[auto] += 1
            fresh = sim.alive & auto[:, None]
            keep = ~auto[:, None]
            obs = np.where(auto[:, None, None], self.observations(fresh), obs)
            rew, term, trunc = rew * keep, term & keep, trunc & keep
            acted, born = acted & keep, np.where(keep, born, fresh)
            cost = cost * keep
            extra = {k: v * keep for k, v in extra.items()}
        self._autoreset = ~auto & (truncate | (sim.n_alive == 0))
        out = self._info(info, born, acted, cost, auto)
        out.update(extra)
        return obs, rew, term, trunc, out

    # ------------------------------------------------------------------ pieces
    def observations(self, mask: np.ndarray) -> np.ndarray:
        """Observations ``(B, C, D)`` float32 of the slots of ``mask`` (bool (B, C)) in the
        current state, zeros elsewhere (:attr:`observation_layout`)."""
        sim = self.sim
        lay = self.observation_layout
        out = np.zeros((self.num_envs, self.capacity, lay.size), dtype=np.float32)
        b, i = np.nonzero(mask)
        if b.size:
            out[b, i] = lay.encode_batch(
                sim.states[b, i],
                sim.groups[b, i],
                sim.agents.intensity,
                sim.targets[b],
                sim.time[b],
                rows=b * self.capacity + i,
            )
        return out

    def _difference_divergence(self, acted: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The parallel env's difference term per agent ``(B, C)``: 0 for an agent that died in
        the step; ``D(f, g)`` with one agent alive."""
        sim = self.sim
        d_full = info["divergence_truth"]
        out = np.zeros(acted.shape)
        members = acted & sim.alive
        few = sim.n_alive < 2
        out[members & few[:, None]] = np.broadcast_to(d_full[:, None], out.shape)[
            members & few[:, None]
        ]
        b, i = np.nonzero(members & ~few[:, None])
        if b.size:
            out[b, i] = difference_divergence(
                sim.group_truth,
                sim.groups[b, i],
                sim.states[b, i],
                sim.targets,
                d_full,
                self.config,
                rows=b,
            )
        return out

    def _local_divergence(self, mask: np.ndarray) -> np.ndarray:
        """``D(hat f_a, g_a)`` per agent of ``mask`` ``(B, C)`` (zeros elsewhere)."""
        sim = self.sim
        out = np.zeros(mask.shape)
        b, i = np.nonzero(mask)
        if b.size:
            out[b, i] = local_divergence(
                sim.agents.intensity[b * self.capacity + i],
                sim.states[b, i],
                sim.targets[b],
                self.config,
            )
        return out

    def _info(
        self,
        info: dict[str, np.ndarray],
        born: np.ndarray,
        acted: np.ndarray,
        cost: np.ndarray,
        reset: np.ndarray,
    ) -> dict[str, Any]:
        out = dict(info)
        out.update(
            alive=self.sim.alive.copy(),
            born=born,
            acted=acted,
            control_cost=cost,
            reset=reset,
            episode=self.episode.copy(),
        )
        return out

    def state(self) -> np.ndarray:
        """The global state of every swarm ``(B, S)``: the parallel env's ``state()``."""
        sim = self.sim
        return self.state_layout.encode(sim.group_truth, sim.reward_targets(), sim.time)

    def close(self) -> None:
        """Nothing to release (no renderer)."""
