"""PettingZoo ``ParallelEnv``: decentralized agents, each with its own GM-PHD observer."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from rfs_swarm_env.envs._common import (
    MultiAgentStep,
    known_options,
    n_targets,
    resolve_config,
    scene,
    set_render_options,
)
from rfs_swarm_env.envs.multiagent_vector import (
    RFSSwarmMultiAgentVectorEnv,
    _check_agent_options,
    _episode_config,
    slot_bytes,
)
from rfs_swarm_env.render.renderer import SceneRendering
from rfs_swarm_env.swarm.batch import BATCH_RESET_OPTIONS
from rfs_swarm_env.swarm.batch_view import SwarmView
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.utils.memory import check_limit
from rfs_swarm_env.utils.validation import real_array

__all__ = ["RFSSwarmParallelEnv", "agent_name"]


SHARED_INFO = (
    ("divergence_truth", float),
    ("divergence_estimate", float),
    ("n_alive", int),
    ("births", int),
    ("deaths", int),
    ("births_dropped", int),
    ("ospa_agents", float),
)
"""Per-swarm values copied into every agent's info dict, with their Python types."""
EXTRA_INFO = ("local_divergence", "difference_divergence")
"""Per-agent info keys of the step (not of the reset) where enabled."""

_AGENT_BYTES = 2048
"""Per agent name, beyond :func:`rfs_swarm_env.swarm.config.estimate_memory`: its observation-dict
entry, info dict, reward / termination / truncation entries and spaces (about 2 kB)."""


def _check_env_memory(cfg: SwarmConfig, n_observed_components: int) -> None:
    """The configuration's memory estimate plus the env's per-agent dicts and the batch of
    one's per-slot arrays (``C (2048 + slot_bytes(size))`` bytes for ``C`` names and
    observations of ``size`` entries, :func:`.multiagent_vector.slot_bytes`) within
    ``cfg.memory_limit_gb``; checked before the name pool is built."""
    cap = cfg.max_agents
    size = 5 + cfg.n_groups + 15 * n_observed_components + 15 * n_targets(cfg)
    total = cfg.memory_estimate()["total"] + cap * (_AGENT_BYTES + slot_bytes(size))
    check_limit(
        total,
        cfg.memory_limit_gb,
        f"the PettingZoo env's {cap:,} agent names (capacity: initial.n_agents + the births of "
        f"max_cycles = {cfg.max_steps:,} steps x birth.rate = {cfg.birth.active_rate:g}) with "
        f"observations of {size} entries",
        "lower max_cycles, birth.rate or n_observed_components, or set capacity, or raise "
        "memory_limit_gb (None: no limit)",
    )


def agent_name(agent_id: int) -> str:
    """The PettingZoo name of simulator id ``agent_id`` (``"agent_<id>"``)."""
    return f"agent_{int(agent_id)}"


class RFSSwarmParallelEnv(SceneRendering, ParallelEnv):
    """
    ## Description

    The multi-agent face of swarm density control with Random Finite Sets (Doerr & Linares,
    ACC 2018). Every agent of the swarm is a PettingZoo agent: a planar double integrator that
    chooses its own acceleration and estimates the swarm around it with its **own GM-PHD
    filter** on its own noisy detections (range-limited, missed detections, position noise,
    Poisson clutter, measurement-driven birth). The team's goal is to make the swarm's
    intensity match a desired Gaussian-mixture formation. Agents are born and die during an
    episode, so the set of agents really changes. The env is the ``B = 1`` view of the batched
    task: it steps a :class:`~rfs_swarm_env.envs.multiagent_vector.RFSSwarmMultiAgentVectorEnv`
    of one swarm (``env.core``, on a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator`), which
    computes the observations, rewards, terminations and truncations as ``(1, C)`` arrays, and
    turns them into PettingZoo dicts; so the env equals swarm ``b`` of a batched env reset with
    the same seed, bit for bit. Observers: per-agent (``observer.mode`` ``"per_agent"``;
    ``"both"`` also runs the commander's central filter; ``"none"`` and ``"central"`` are
    promoted to ``"per_agent"`` and ``"both"``). All agents' filters run in one batched update
    per step. ``env.simulator`` (:class:`~rfs_swarm_env.swarm.batch_view.SwarmView`) shows the
    swarm with the read-only attributes of a :class:`~rfs_swarm_env.SwarmSimulator`
    (``states (C, 4)``, ``alive``, ``groups``, ``alive_ids()``, ``group_truth``,
    ``agent_intensity``, ...), for controllers and baselines.

    ## Agents

    ``possible_agents`` is a fixed pool of names ``"agent_0" .. "agent_{C-1}"``, one per
    simulator id, with ``C = config.max_agents``: the initial swarm plus room for the births of
    an episode of ``max_cycles`` steps (``n_agents + ceil(m + 6 sqrt(m) + 8)``, ``m = birth rate
    * max_cycles`` the expected number of births, unless ``capacity`` is given). The initial
    agents are ``agent_0 .. agent_{n-1}``. A newborn takes the next never-used name and appears
    in the dicts of the step in which it is born (with reward 0: it has not acted yet); an agent
    born in the final, truncating step is not reported (it would never act; its name is used
    up all the same). When the
    pool is exhausted further births are dropped and counted in
    ``infos[a]["births_dropped"]``. An agent that dies is reported once, with
    ``terminations[a] = True`` (and its last observation), and then leaves ``agents``; a name is
    never revived. ``agents`` is always the set of alive agents, in increasing id order.

    ## Action Space

    ``Box(-1, 1, (2,), float32)`` per agent: its own acceleration in units of
    ``config.max_accel`` (m/s^2, per axis). Out-of-box values are clipped. ``step`` needs an
    action for every agent in ``agents`` and nothing else; a missing agent, an unknown or dead
    name, a wrong shape or NaN / inf raises ``ValueError`` naming the agent, a non-real dtype
    (complex, string, non-numeric object) ``TypeError`` naming the agent.

    Spaces: one ``Box`` object per name of ``possible_agents``, created on first use and the
    same object ever after (``action_space(a) is action_space(a)``); ``reset(seed=s)`` gives
    every name's action and observation space its own seed derived from ``s`` (applied when the
    space is next asked for), so ``action_space(a).sample()`` is reproducible, for agents born
    later in the episode too; seeding a space yourself after ``reset`` overrides it.

    ## Observation Space

    ``Box(low, high, (5 + K + 15 J + 15 T,), float32)`` per agent, finite bounds
    (:class:`rfs_swarm_env.envs.agent_observation.AgentObservationLayout`,
    ``env.observation_layout``; decode with ``env.observation_layout.decode(obs)``):

    | entries | content |
    | --- | --- |
    | ``[0, 4)`` | own state ``[p_x, p_y, v_x, v_y]`` (m, m/s) |
    | ``[4, 4+K)`` | own group, one-hot |
    | next ``J`` | weights of the top-``J`` components of the agent's own GM-PHD intensity |
    | next ``4J`` | their means relative to the agent (m, m/s) |
    | next ``10J`` | their covariance Cholesky factors, lower triangle row by row |
    | next ``T`` | target weights (the formation's own weights) |
    | next ``4T`` | target means relative to the agent |
    | next ``10T`` | target covariance Cholesky factors |
    | last | time (s) |

    Top-``J``: the ``J`` heaviest components sorted by decreasing weight, ties by increasing
    distance to the agent; missing slots are zero-weight padding with all entries 0.
    ``J = n_observed_components`` (default 8), ``T`` the formation's number of targets.

    ``state()`` (``state_space``, a flat ``Box``) is the global, privileged state for
    centralized critics: the true group mixture, the formation and the time, in the layout of
    ``RFSSwarm-v0``'s observation (``env.state_layout``).

    ## Rewards

    With ``f`` the true group mixture (weights = agent counts; ``reward.source="estimate"``:
    the commander's estimate), ``g`` the formation (weights rescaled to the number of alive
    agents in ``"counts"`` mode), ``u_a`` the agent's acceleration (m/s^2) and ``D`` the
    configured divergence (``reward.divergence``, see ``RFSSwarm-v0``):

    ``r_a = -c_D D(f, g) - R ||u_a||^2 - lambda_loc c_D D(hat f_a, g_a)``

    The first (team) term is shared by every agent, the second is the agent's own control cost
    (``R = reward.control_cost``), the third (``lambda_loc = local_reward_weight``, default 0)
    is local: ``hat f_a`` is the agent's own PHD intensity plus a unit component at its own
    state (covariance ``diag(s, s, 0.01, 0.01)``, ``s = reward.component_var`` or 0.01 m^2),
    and ``g_a`` the formation rescaled to ``hat f_a``'s mass (``reward.component_var``, when
    set, replaces every position covariance as in the team term). A newborn gets 0 in
    its birth step. ``infos[a]`` carries ``id``, ``group``, ``control_cost``,
    ``divergence_truth``, ``divergence_estimate``, ``n_alive``, ``births``, ``deaths``,
    ``births_dropped``, ``ospa_agents`` and (if enabled) ``local_divergence`` and
    ``difference_divergence``.

    ``team_reward="difference"`` (default ``"shared"``) replaces the shared team term by the
    agent's *difference reward* (Wolpert & Tumer's wonderful-life utility), for credit
    assignment in learning: ``-c_D [D(f, g) - D(f_{-a}, g_{-a})]``, where ``f_{-a}`` is the
    true group mixture moment-matched without agent ``a`` and ``g_{-a}`` the formation with
    the weights of ``n_alive - 1`` agents (``"counts"`` mode). ``D(f_{-a}, g_{-a})`` does not
    depend on what ``a`` does, so the gradient of the term with respect to ``a``'s own motion is
    the team term's, but the part of the team's divergence that the other agents cause is
    removed (``infos[a]["difference_divergence"]`` is ``D(f, g) - D(f_{-a}, g_{-a})``). It
    needs ``reward.source="truth"``; with a single agent alive the term is ``-c_D D(f, g)``.
    The evaluation metric (``divergence_truth``) is the same in both modes.

    ## Starting State

    ``n_agents`` agents split evenly over the ``K`` initial Gaussian blobs of
    ``config.initial``; each joins the group of smallest Mahalanobis distance; each agent's
    filter is initialised from its first scan. ``reset(options=...)`` accepts the simulator's
    options (``"targets"``, ``"initial_states"``, ``"initial_swarm"``, ``"n_agents"``). Other
    keys are ignored without a warning, as PettingZoo's API expects (its ``api_test`` passes
    ``{"options": 1}``), except a near-miss of a known key (``"target"``), which raises
    ``ValueError``. (The Gymnasium env raises for every unknown key.)

    ## Episode End

    An agent terminates when it dies. Every alive agent is truncated after ``max_cycles``
    steps. When the swarm is extinct every agent has terminated and ``agents`` is empty. There is
    no autoreset: ``step`` after the end raises ``RuntimeError`` until ``reset``.

    ## Seeding

    ``reset(seed=s)`` seeds the swarm's own random stream (the batched simulator's, as swarm
    ``b`` of ``RFSSwarmMultiAgentVectorEnv.reset(seed=[..., s, ...])``) and the spaces: equal
    seeds give bit-identical rollouts. ``reset()`` without a seed draws the stream's seed from
    ``np_random`` (seeded by the last ``reset(seed)``), so the unseeded resets that follow a
    seeded one are reproducible too.

    ## Arguments

    ``RFSSwarmParallelEnv(config=None, *, preset=None, max_cycles=None, render_mode=None,
    n_observed_components=8, local_reward_weight=0.0, team_reward="shared",
    render_agent=None, render_width=640,
    render_height=640, show_heatmap=False, **overrides)``: ``config`` a
    :class:`~rfs_swarm_env.SwarmConfig` or nested dict, ``preset`` a name of
    :data:`rfs_swarm_env.swarm.config.PRESETS`, ``overrides`` any key of :meth:`SwarmConfig.replace`
    (``n_agents=50``, ``sensing={"sensing_range": 3.0}``, ...); ``max_cycles`` the episode
    length in steps (default ``config.max_steps``; ``max_steps=`` is the same setting, and
    both with different values raise; it also sizes the name pool);
    ``render_agent`` the name of the agent whose own PHD estimate is drawn (default: none, or
    the central filter's estimate with observer ``"both"``).

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "rfs_swarm_v0",
        "render_fps": 30,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: SwarmConfig | dict[str, Any] | None = None,
        *,
        preset: str | None = None,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        n_observed_components: int = 8,
        local_reward_weight: float = 0.0,
        team_reward: str = "shared",
        render_agent: str | None = None,
        render_width: int = 640,
        render_height: int = 640,
        show_heatmap: bool = False,
        **overrides: Any,
    ) -> None:
        cfg = _episode_config(resolve_config(config, preset, overrides), max_cycles, overrides)
        set_render_options(self, render_mode, render_width, render_height, show_heatmap)
        lam = _check_agent_options(cfg, n_observed_components, local_reward_weight, team_reward)
        _check_env_memory(cfg, int(n_observed_components))
        self.core = RFSSwarmMultiAgentVectorEnv(
            1,
            cfg,
            n_observed_components=n_observed_components,
            local_reward_weight=lam,
            team_reward=team_reward,
        )
        self.config = self.core.config
        self.max_cycles = cfg.max_steps
        self.local_reward_weight = lam
        self.team_reward = team_reward
        self.simulator = SwarmView(self.core.sim)
        self.possible_agents = [agent_name(i) for i in range(self.core.capacity)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        if render_agent is not None and render_agent not in self._index:
            raise ValueError(f"render_agent {render_agent!r} is not one of possible_agents")
        self.render_agent = render_agent
        self.state_layout = self.core.state_layout
        self.observation_layout = self.core.observation_layout
        self.state_space = spaces.Box(
            self.state_layout.low, self.state_layout.high, dtype=np.float32
        )
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        # one space object per name, created on first use and then always the same object;
        # reset(seed) marks every name's spaces to be seeded (from its own stream) on next use
        self._obs_spaces: dict[str, spaces.Box] = {}
        self._act_spaces: dict[str, spaces.Box] = {}
        self._space_seeds: np.ndarray | None = None  # (2, C) uint32
        self._space_pending = np.zeros((2, len(self.possible_agents)), dtype=bool)
        self._divergence: float | None = None
        self.agents: list[str] = []

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation ``Box`` (created once per name, then the same object).

        After ``reset(seed=s)`` a name's space is seeded from its own stream derived from ``s``
        when it is next asked for (sampling is then reproducible, newborns' included).
        """
        space = self._obs_spaces.get(agent) if isinstance(agent, str) else None
        if space is None:
            lay = self.observation_layout
            self._name_index(agent)
            space = self._obs_spaces[agent] = spaces.Box(lay.low, lay.high, dtype=np.float32)
        return self._seeded(space, 1, agent)

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action ``Box(-1, 1, (2,))`` (created once per name; seeded by ``reset``)."""
        space = self._act_spaces.get(agent) if isinstance(agent, str) else None
        if space is None:
            self._name_index(agent)
            space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self._act_spaces[agent] = space
        return self._seeded(space, 0, agent)

    def _name_index(self, agent: str) -> int:
        try:
            return self._index[agent]
        except (KeyError, TypeError):
            raise KeyError(f"unknown agent {agent!r} (not in possible_agents)") from None

    def _seeded(self, space: spaces.Box, kind: int, agent: str) -> spaces.Box:
        """Seed ``space`` if a ``reset(seed)`` since its last use asked for it."""
        if self._space_seeds is not None:
            i = self._index[agent]
            if self._space_pending[kind, i]:
                space.seed(int(self._space_seeds[kind, i]))
                self._space_pending[kind, i] = False
        return space

    def _seed_spaces(self, seed: int) -> None:
        """Give every name's action and observation space its own seed derived from ``seed``.

        Applied lazily (on the next ``action_space(a)`` / ``observation_space(a)``), which is
        the same as seeding all of them now but costs nothing for names never asked for.
        """
        n = len(self.possible_agents)
        state = np.random.SeedSequence(int(seed)).generate_state(2 * n, dtype=np.uint32)
        self._space_seeds = state.reshape(2, n)
        self._space_pending[:] = True

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (seeded by ``reset(seed=...)``): an unseeded ``reset`` draws the
        seed of the swarm's stream from it."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # ------------------------------------------------------------------ reset / step
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; the same ``seed`` gives the same rollout bit for bit.

        ``seed`` seeds the swarm's random stream (as swarm ``b`` of
        ``RFSSwarmMultiAgentVectorEnv.reset(seed=[..., seed, ...])``) and the spaces; without
        one the stream's seed is drawn from :attr:`np_random`, so that the unseeded resets after
        a seeded one continue one reproducible sequence.
        """
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
            self._seed_spaces(seed)
        else:
            seed = int(self.np_random.integers(2**63))
        core_options = known_options(options, BATCH_RESET_OPTIONS)
        obs, info = self.core.reset(seed=[int(seed)], options=core_options)
        ids = np.flatnonzero(info["born"][0])
        self.agents = [self.possible_agents[i] for i in ids]
        self._divergence = float(info["divergence"][0])
        return self._dicts(ids, obs, None, None, None, info)

    def step(self, actions: Mapping[str, np.ndarray]) -> MultiAgentStep:
        """Apply every alive agent's acceleration ``actions[a] (2,)`` in ``[-1, 1]``."""
        sim = self.simulator
        sim.require_reset("step()")
        if not self.agents:
            raise RuntimeError("the episode is over (no agent alive or truncated): call reset()")
        ids = sim.alive_ids()
        u = np.zeros((1, self.core.capacity, 2))
        u[0, ids] = self._actions(actions, ids)
        step = self.core.step(u)
        info = step[4]
        report = np.flatnonzero(info["acted"][0] | info["born"][0])
        self._divergence = float(info["divergence"][0])
        out = self._dicts(report, *step)
        truncated = bool(self.core.sim.step_count[0] >= self.max_cycles)
        self.agents = [] if truncated else [self.possible_agents[i] for i in sim.alive_ids()]
        if self.render_mode == "human":
            self.render()
        return out

    def _actions(self, actions: Mapping[str, np.ndarray], ids: np.ndarray) -> np.ndarray:
        """Validated actions of the alive ``ids`` as an ``(n, 2)`` array in ``[-1, 1]``."""
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"actions must be a dict agent -> (2,) array, got {type(actions).__name__}"
            )
        if len(actions) != len(self.agents) or any(a not in actions for a in self.agents):
            alive = set(self.agents)
            missing = [a for a in self.agents if a not in actions]
            extra = [a for a in actions if a not in alive]
            parts = []
            if missing:
                parts.append(f"missing actions for agents {missing[:10]}")
            unknown = [a for a in extra if a not in self._index]
            gone = [a for a in extra if a in self._index]
            if unknown:
                parts.append(f"unknown agents {unknown[:10]} (not in possible_agents)")
            if gone:
                parts.append(f"actions for agents that are not alive {gone[:10]}")
            raise ValueError("; ".join(parts))
        raw = []
        for a in self.agents:
            r = np.asarray(actions[a])
            if r.dtype.kind not in "biuf":  # complex, strings, objects: TypeError naming a
                r = real_array(f"action of {a}", r)
            raw.append(r)
        try:
            u = np.array(raw, dtype=np.float64)
        except (ValueError, TypeError):
            u = None
        if u is None or u.shape != (ids.size, 2):
            for a in self.agents:
                shape = np.shape(actions[a])
                if shape != (2,):
                    raise ValueError(f"action of {a} must have shape (2,), got {shape}")
            raise ValueError("actions must be numeric arrays of shape (2,)")  # pragma: no cover
        bad = ~np.all(np.isfinite(u), axis=1)
        if np.any(bad):
            names = [self.agents[i] for i in np.flatnonzero(bad)[:10]]
            raise ValueError(f"actions of {names} contain NaN or inf")
        return np.clip(u, -1.0, 1.0)

    # ------------------------------------------------------------------ observations, infos
    def observations_array(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Observations of simulator ids (default: the alive agents) as an ``(n, size)`` array."""
        ids = self.simulator.alive_ids() if ids is None else np.asarray(ids, dtype=np.int64)
        mask = np.zeros((1, self.core.capacity), dtype=bool)
        mask[0, ids] = True
        return self.core.observations(mask)[0, ids]

    def _dicts(
        self,
        ids: np.ndarray,
        obs: np.ndarray,
        rew: np.ndarray | None,
        term: np.ndarray | None,
        trunc: np.ndarray | None,
        info: dict[str, Any],
    ) -> tuple[dict[str, Any], ...]:
        """The batch of one's ``(1, C)`` arrays as PettingZoo dicts of the agents ``ids``
        (increasing): observations, rewards, terminations, truncations and infos (the first and
        the last only at a reset, ``rew is None``)."""
        names = [self.possible_agents[i] for i in ids]
        observations = {a: obs[0, i] for a, i in zip(names, ids.tolist(), strict=True)}
        shared = {k: kind(info[k][0]) for k, kind in SHARED_INFO}
        extra = [k for k in EXTRA_INFO if k in info]
        columns = [self.simulator.groups[ids].tolist(), info["control_cost"][0, ids].tolist()]
        columns += [info[k][0, ids].tolist() for k in extra]
        infos = {}
        for a, i, g, c, *rest in zip(names, ids.tolist(), *columns, strict=True):
            d = {"id": i, "group": g, "control_cost": c, **shared}
            if rest:
                d.update(zip(extra, rest, strict=True))
            infos[a] = d
        if rew is None:
            return observations, infos
        rewards = dict(zip(names, rew[0, ids].tolist(), strict=True))
        terminations = dict(zip(names, term[0, ids].tolist(), strict=True))
        truncations = dict(zip(names, trunc[0, ids].tolist(), strict=True))
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global (privileged) state for centralized critics, in ``state_space``.

        The true group mixture (weights = agent counts, means, covariance Cholesky factors),
        the formation with the reward's weights and the time, packed as the observation of
        ``RFSSwarm-v0`` (:class:`rfs_swarm_env.ObservationLayout`,
        ``env.state_layout``; decode with ``env.state_layout.decode``).
        """
        self.simulator.require_reset("state()")
        return self.core.state()[0]

    # ------------------------------------------------------------------ rendering
    def scene(self) -> Any:
        """The current frame's :class:`rfs_swarm_env.render.scene.Scene`."""
        sim = self.simulator
        sim.require_reset("render()")
        est = None
        caption = f"N={sim.n_alive}"
        agent = self.render_agent
        if agent is not None and sim.alive[self._index[agent]]:
            est = sim.agent_estimate(self._index[agent])
            caption += f" estimate of {agent}"
        elif sim.central_intensity is not None:
            est = sim.central_intensity
            caption += " central estimate"
        return scene(
            sim,
            bounds=self.config.dynamics.arena,
            groups=sim.group_truth,
            estimate=est,
            divergence=self._divergence,
            caption=caption,
        )

    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an ``(H, W, 3)`` uint8 frame; ``"human"``: draw the window."""
        if self.render_mode is None:
            warnings.warn("render() called without a render_mode", stacklevel=2)
            return None
        self.simulator.require_reset("render()")
        return self._draw()
