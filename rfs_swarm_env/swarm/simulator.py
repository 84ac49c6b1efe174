"""The single-swarm simulator: the unbatched statement of the world's rules.

The envs run on the batched simulator (:class:`~rfs_swarm_env.swarm.batch.BatchSimulator`; the
Gymnasium and PettingZoo envs are its batches of one), which calls the same ``swarm/`` rules
with a swarm axis in front and its own random streams (so does
:func:`rfs_swarm_env.experiments.feedback.simulate_feedback`, on a batch of one).
:class:`SwarmSimulator` is the one-swarm reference the tests compare the batch with. It knows
nothing of gymnasium or pettingzoo. It holds the swarm in
arrays of a fixed capacity (``config.max_agents`` agent ids per episode) with an alive mask;
**an agent's id is its array slot and is never reused** within an episode (a newborn takes the
next unused id).
It orchestrates the world's parts, each in its own module:

* :mod:`~rfs_swarm_env.swarm.dynamics` (motion), :mod:`~rfs_swarm_env.swarm.steering` (the
  agents' control law), :mod:`~rfs_swarm_env.swarm.formation` (the targets);
* :mod:`~rfs_swarm_env.swarm.groups` (assignment, moment matching);
* :mod:`~rfs_swarm_env.swarm.observers` (ground truth, central and per-agent GM-PHD filters);
* :mod:`~rfs_swarm_env.swarm.reward` (cost mixtures and the divergence terms).

One :meth:`SwarmSimulator.step` (time ``t -> t + dt``), in order:

1. **Control**: each alive agent applies the acceleration of its group (``group_accel (K, 2)``,
   the commander's command, as in the paper), the covariance-steering law of its group
   (``group_command (K, 4)``: acceleration and feedback gains around the group's broadcast
   mean) or its own acceleration (``agent_accel``, PettingZoo), in m/s^2.
2. **Motion**: double integrator with bounds, actuation noise and walls.
3. **Death**: each alive agent survives with probability ``p_s`` (``survival.survival_prob``).
4. **Birth**: ``Poisson(birth.rate)`` newborns drawn from the birth intensity; each takes the next
   id (births beyond the capacity are dropped and counted) and joins the nearest existing group
   of the commander's current group statistics.
5. **Sensing and observers**: every observer of ``config.observer.mode`` scans and updates
   (:func:`rfs_swarm_env.swarm.observers.observers_for`).
6. **Groups**: the ground-truth group mixture (weights = agent counts, means, covariances) from
   the agents; the commander's estimate from the central filter's intensity, or the truth when
   the central filter is off. With ``groups.reassign`` every agent is re-assigned to the nearest
   group of the commander's estimate (the paper's rule). Under covariance steering the
   commander's statistics are the groups' *cores*: members farther than the group's join radius
   (:func:`rfs_swarm_env.swarm.steering.join_radii`) from its predicted mean are stragglers and
   are left out, so that one newborn far away does not make the commander contract the whole
   group. The reward's ground-truth groups always hold every agent.
7. **Reward** ``r = -scale * D(f, g) - R sum ||u||^2`` with ``f`` the true (default) or estimated
   group mixture and ``g`` the formation at ``t + dt`` (:func:`rfs_swarm_env.swarm.reward.
   cost_mixtures`); termination when no agent is alive.

The random generator passed to :meth:`reset` is the only source of randomness (stored and used
by every later step), so equal seeds give bit-identical trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator
from rfs_swarm_env.swarm.formation import as_formation, make_formation
from rfs_swarm_env.swarm.groups import assign_agents, present
from rfs_swarm_env.swarm.observers import Observer, agent_groups, observers_for, warn_neighbours
from rfs_swarm_env.swarm.population import (
    RESET_OPTIONS,
    AliveQueries,
    birth_intensity,
    initial_states,
    inside_arena,
    reset_options,
)
from rfs_swarm_env.swarm.reward import (
    control_cost,
    formation_divergence,
    formation_targets,
    target_mass,
)
from rfs_swarm_env.swarm.steering import clipped_command, feedback_accelerations, join_radii
from rfs_swarm_env.utils.validation import real_array

__all__ = ["RESET_OPTIONS", "StepResult", "SwarmSimulator"]


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class StepResult:
    """Outcome of one :meth:`SwarmSimulator.step`.

    Attributes
    ----------
    reward : float
    terminated : bool
        No agent is alive.
    info : dict
        See :meth:`SwarmSimulator.step`.
    """

    reward: float
    terminated: bool
    info: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- simulator
class SwarmSimulator(AliveQueries):
    """Swarm of double-integrator agents with births, deaths, sensing and GM-PHD observers.

    Parameters
    ----------
    config : SwarmConfig

    Attributes (valid after :meth:`reset`)
    ----------
    states : array, shape (capacity, 4)
        ``[p_x, p_y, v_x, v_y]`` per agent id (m, m/s); rows of dead / unborn ids are stale.
    alive : bool array, shape (capacity,)
    groups : int array, shape (capacity,)
        Group of each id (-1: never born).
    born_step, death_step : int arrays, shape (capacity,)
        Step of birth (0 for the initial agents) and of death (-1: not dead).
    n_ids : int
        Ids used so far (the next newborn gets ``n_ids``).
    time : float
        s. ``step_count``: steps since reset.
    formation : Formation
    targets : GaussianMixture
        4-D target mixture at the current time (formation weights, unscaled).
    group_truth : GaussianMixture
        True group mixture (K components, 4-D; weights = agent counts).
    group_estimate : GaussianMixture
        The commander's group statistics (from the central filter, or the truth).
    observers : dict
        The running :class:`~rfs_swarm_env.swarm.observers.Observer` objects by name.
    central_intensity : GaussianMixture or None
        Central GM-PHD posterior (J components, 4-D), or None.
    agent_intensity : GaussianMixture or None
        Per-agent GM-PHD posteriors, batch (capacity,) indexed by agent id (rows of dead or
        unborn ids have zero weight), or None.
    last_global_scan, last_agent_scan : Scan or None
        The latest scans (agent scan rows follow :meth:`alive_ids` of that step).
    last_command : array, shape (K, 4), or None
        The last group command (a mean-only command has zero gains; None: per-agent control).
    """

    def __init__(self, config: SwarmConfig | None = None) -> None:
        if config is None:
            config = SwarmConfig()
        if not isinstance(config, SwarmConfig):
            raise TypeError(f"config must be a SwarmConfig, got {type(config).__name__}")
        self.config = config
        self.capacity = config.max_agents
        self.n_groups = config.n_groups
        self.dynamics = DoubleIntegrator(config.dynamics)
        self.birth_intensity = birth_intensity(config)
        self.observers: dict[str, Observer] = {o.name: o for o in observers_for(config)}
        self._rng: np.random.Generator | None = None
        self.last_command: np.ndarray | None = None
        self.group_radii = np.full(self.n_groups, config.steering.join_radius)
        if config.observer.per_agent:
            warn_neighbours(config)

    # ------------------------------------------------------------------ observer views
    def _observer_attr(self, name: str, attr: str) -> Any:
        obs = self.observers.get(name)
        return None if obs is None else getattr(obs, attr)

    @property
    def central_intensity(self) -> GaussianMixture | None:
        """The central filter's posterior (J, 4), or None without it."""
        return self._observer_attr("central", "intensity")

    @property
    def agent_intensity(self) -> GaussianMixture | None:
        """The per-agent posteriors, batch (capacity,) by agent id, or None without them."""
        return self._observer_attr("per_agent", "intensity")

    @property
    def last_global_scan(self) -> Any:
        """The central filter's latest scan, or None."""
        return self._observer_attr("central", "last_scan")

    @property
    def last_agent_scan(self) -> Any:
        """The agents' latest scans (rows of that step's :meth:`alive_ids`), or None."""
        return self._observer_attr("per_agent", "last_scan")

    @property
    def commander(self) -> Any:
        """The observer that supplies :attr:`group_estimate` (the central filter, or the truth)."""
        return self.observers.get("central", self.observers["truth"])

    # ------------------------------------------------------------------ queries
    @property
    def rng(self) -> np.random.Generator:
        """The episode's random generator (set by :meth:`reset`)."""
        if self._rng is None:
            raise RuntimeError("call reset(rng) before using the simulator")
        return self._rng

    @property
    def is_reset(self) -> bool:
        """Whether :meth:`reset` has been called (the swarm exists)."""
        return self._rng is not None

    def require_reset(self, what: str) -> None:
        """``RuntimeError("call reset() before {what}")`` before the first :meth:`reset`."""
        if self._rng is None:
            raise RuntimeError(f"call reset() before {what}")

    def agent_estimate(self, agent_id: int) -> GaussianMixture:
        """Agent ``agent_id``'s own GM-PHD intensity (unbatched, 4-D; zero-weight padded).

        Raises ``RuntimeError`` before :meth:`reset` or without per-agent observers,
        ``KeyError`` for an unknown id.
        """
        self.require_reset("agent_estimate()")
        if self.agent_intensity is None:
            raise RuntimeError("per-agent observers are off (observer.mode)")
        if not 0 <= int(agent_id) < self.n_ids:
            raise KeyError(f"unknown agent id {agent_id}")
        return self.agent_intensity[int(agent_id)]

    def commander_view(self) -> tuple[GaussianMixture, GaussianMixture, float]:
        """What the commander observes: (group statistics, reward-weighted targets, time s)."""
        self.require_reset("commander_view()")
        return self.group_estimate, self.reward_targets(), self.time

    def target_mass(self) -> int:
        """The formation's total weight in ``"counts"`` mode (:func:`.reward.target_mass`)."""
        return target_mass(self.n_alive, self.config)

    def reward_targets(self) -> GaussianMixture:
        """The formation at the current time with the weights the reward uses (4-D)."""
        self.require_reset("reward_targets()")
        return formation_targets(self.targets, self.n_alive, self.config)

    def reward_divergence(self, groups: GaussianMixture) -> float:
        """``D(f, g)`` of the reward for ``groups`` (K, 4) against the current formation."""
        return formation_divergence(groups, self.targets, self.n_alive, self.config)

    # ------------------------------------------------------------------ group statistics
    @property
    def gates_stragglers(self) -> bool:
        """Whether the commander's group statistics leave stragglers out (covariance steering
        with a finite ``steering.join_radius``)."""
        st = self.config.steering
        return st.mode == "mean_covariance" and bool(np.isfinite(st.join_radius))

    def predicted_groups(self, previous: GaussianMixture) -> tuple[np.ndarray, np.ndarray]:
        """The previous group statistics through the dynamics and the last mean command:
        ``mu <- A mu + B u``, ``Sigma <- A Sigma A^T``; means (K, 4), covariances (K, 4, 4)."""
        return self.dynamics.predict_moments(previous.means, previous.covs, self._last_accel)

    def join_radii(self, groups: GaussianMixture) -> np.ndarray:
        """Join radii (:func:`.steering.join_radii`) from the spread of the *whole*
        groups, shape (K,). (The core's own spread would shrink the radius step by step: a
        distribution cut at ``2 sigma`` has a smaller ``sigma``.)"""
        st = self.config.steering
        return join_radii(groups.covs, st.join_radius, st.join_sigmas)

    def truth_groups(
        self,
        fallback: tuple[np.ndarray, np.ndarray],
        centres: np.ndarray | None = None,
        radii: np.ndarray | None = None,
    ) -> GaussianMixture:
        """Moment-matched groups of the alive agents; a group without members takes the
        ``fallback`` means (K, 4) and covariances (K, 4, 4) (the prior, or
        :meth:`predicted_groups`); with ``centres`` (K, 4) and ``radii`` (K,) only the members
        within their group's radius of its centre (the core) count."""
        ids = self.alive_ids()
        return agent_groups(
            self.states[ids],
            self.groups[ids],
            None,
            self.config,
            *fallback,
            centres=centres,
            radii=radii,
        )

    def _update_groups(self) -> None:
        """Step 6: the true groups, the commander's estimate, the paper's re-assignment."""
        previous = self.group_estimate
        self.group_truth = self.truth_groups((previous.means, previous.covs))
        self.group_estimate = self.commander.commander_groups(self, previous)
        if self.config.groups.reassign and self.n_alive:
            alive = self.alive_ids()
            est = self.group_estimate
            self.groups[alive] = assign_agents(
                self.states[alive, :2], est, self.config.groups, eligible=present(est.weights)
            )
            self.group_truth = self.truth_groups((previous.means, previous.covs))
            if "central" not in self.observers:
                self.group_estimate = self.commander.commander_groups(self, previous)

    # ------------------------------------------------------------------ reset
    def reset(
        self, rng: np.random.Generator, options: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """Start an episode.

        Parameters
        ----------
        rng : numpy.random.Generator
            The only source of randomness of the episode (kept for every :meth:`step`).
        options : dict, optional
            ``"targets"``: a new formation (:func:`~rfs_swarm_env.swarm.formation.as_formation`:
            Formation, GaussianMixture, (J, 2)/(J, 4) positions, preset name, dict);
            ``"initial_states"``: agent states (n, 4) or positions (n, 2) to start from;
            ``"initial_swarm"``: a GaussianMixture with K components (2-D or 4-D) to draw the
            agents from; ``"n_agents"``: number of agents to draw (<= capacity).

        Returns
        -------
        info : dict (as in :meth:`step`, with zero births/deaths).
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        options = reset_options(options)
        self._rng = rng
        cfg = self.config
        cap = self.capacity
        self.states = np.zeros((cap, 4))
        self.alive = np.zeros(cap, dtype=bool)
        self.groups = np.full(cap, -1, dtype=np.int64)
        self.born_step = np.full(cap, -1, dtype=np.int64)
        self.death_step = np.full(cap, -1, dtype=np.int64)
        self.time = 0.0
        self.step_count = 0
        self.births_dropped_total = 0
        if options.get("targets") is not None:
            self.formation = as_formation(options["targets"], config=cfg.formation, rng=rng)
        else:
            self.formation = make_formation(cfg.formation, rng)
        self.targets = self.formation.at(0.0)

        prior, x0 = initial_states(options, cfg, rng)
        n0 = x0.shape[0]
        if n0 > cap:
            raise ValueError(f"{n0} initial agents exceed the capacity {cap} (config.capacity)")
        x0 = inside_arena(x0, self.config, self.dynamics)
        self.states[:n0] = x0
        self.alive[:n0] = True
        self.born_step[:n0] = 0
        self.n_ids = n0
        self.groups[:n0] = assign_agents(x0[:, :2], prior, cfg.groups)
        self._last_accel = np.zeros((self.n_groups, 2))
        self.last_command = None
        self.group_truth = self.truth_groups((prior.means, prior.covs))
        self.group_estimate = self.group_truth
        if self.gates_stragglers:
            self.group_estimate = self.observers["truth"].commander_groups(
                self, prior, predict=False
            )
        for obs in self.observers.values():
            obs.reset(self, prior, n0)
        if "central" in self.observers:
            self.group_estimate = self.observers["central"].commander_groups(
                self, self.group_truth, predict=False
            )
        return self._info(0, 0, np.zeros(0, np.int64), np.zeros(0, np.int64), 0, 0.0)

    # ------------------------------------------------------------------ step
    def step(
        self,
        group_accel: np.ndarray | None = None,
        *,
        agent_accel: np.ndarray | None = None,
        group_command: np.ndarray | None = None,
    ) -> StepResult:
        """Advance the swarm by one control step.

        Parameters
        ----------
        group_accel : array, shape (K, 2), optional
            One acceleration per group, m/s^2 (clipped per axis to ``max_accel``): the paper's
            mean-only command (every agent of the group applies it).
        agent_accel : array, shape (capacity, 2) indexed by agent id, or (n_alive, 2) in the
            order of :meth:`alive_ids`, optional
            Per-agent accelerations (PettingZoo); rows of agents that are not alive are ignored.
        group_command : array, shape (K, 4), optional
            Covariance-steering commands ``(u_x, u_y, k_p, k_v)`` per group (m/s^2, 1/s^2,
            1/s): each agent applies the feedback law of :mod:`rfs_swarm_env.swarm.steering`
            around its group's mean in :attr:`group_estimate` (the commander's broadcast).
            ``u`` is clipped to ``max_accel``, the gains to ``[0, steering.kp_max]`` and
            ``[0, steering.kv_max]``.

            Exactly one of ``group_accel`` / ``agent_accel`` / ``group_command`` must be given.

        Returns
        -------
        StepResult
            ``info`` keys: ``divergence`` (the one in the reward), ``divergence_truth``,
            ``divergence_estimate``, ``control_cost``, ``n_alive``, ``births``, ``deaths``,
            ``born_ids``, ``dead_ids`` (int arrays), ``births_dropped``, ``expected_count``
            (central filter mass, or the truth), ``ospa`` (central filter vs truth, 0 without
            it), ``ospa_agents`` (mean per-agent OSPA over the neighbourhood of the
            ``observer.ospa_observers`` lowest alive ids, 0 without them), ``ospa_step`` (the
            step the two OSPA values were computed at: every ``observer.diagnostics_every``
            steps, on at most ``observer.ospa_max_points`` points, see
            :class:`~rfs_swarm_env.swarm.config.ObserverConfig`; -1 when off), ``time``, ``step``.

        Raises
        ------
        ValueError
            Wrong shapes, NaN / inf accelerations, both or neither of the inputs.
        TypeError
            A non-real dtype (complex, string, object that is not a number).
        RuntimeError
            Before :meth:`reset`.
        """
        rng = self.rng
        cfg = self.config
        ids = self.alive_ids()
        u, cost = self._accelerations(ids, group_accel, agent_accel, group_command)
        if ids.size:  # motion
            self.states[ids] = self.dynamics.step(self.states[ids], u, rng)
        ps = cfg.survival.active_prob  # death
        dead_ids = np.zeros(0, dtype=np.int64)
        if ps < 1.0 and ids.size:
            dead_ids = ids[rng.random(ids.size) >= ps]
            self.alive[dead_ids] = False
            self.death_step[dead_ids] = self.step_count + 1
        born_ids, dropped = self._births()
        self.time = (self.step_count + 1) * cfg.dt
        self.step_count += 1
        self.targets = self.formation.at(self.time)
        for obs in self.observers.values():
            obs.observe(self)
        self._update_groups()
        self.births_dropped_total += dropped
        info = self._info(born_ids.size, dead_ids.size, born_ids, dead_ids, dropped, cost)
        reward = -cfg.reward.scale * info["divergence"] - cost
        return StepResult(float(reward), self.n_alive == 0, info)

    def _accelerations(
        self,
        ids: np.ndarray,
        group_accel: np.ndarray | None,
        agent_accel: np.ndarray | None,
        group_command: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float]:
        """Per-agent accelerations of the alive ``ids`` (n, 2) and the control cost.

        The control cost ``R sum_g ||u_g||^2`` counts the group commands (the commander's
        effort); with ``agent_accel`` it counts every agent's acceleration.
        """
        cfg = self.config
        amax, r, k = cfg.max_accel, cfg.reward.control_cost, self.n_groups
        given = sum(x is not None for x in (group_accel, agent_accel, group_command))
        if given != 1:
            raise ValueError(
                "give exactly one of group_accel (K, 2), group_command (K, 4) or agent_accel"
            )
        if agent_accel is None:
            u, c = clipped_command(cfg, group_accel=group_accel, group_command=group_command)
            self._last_accel, self.last_command = u, c
            if group_accel is not None:
                return u[self.groups[ids]], control_cost(u, r)
            a = feedback_accelerations(
                self.states[ids],
                self.groups[ids],
                self.group_estimate.means,
                c,
                join_radius=self.group_radii,
                max_accel=amax,
            )
            return a, control_cost(u, r)
        a = real_array("agent_accel", agent_accel)
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] not in (self.capacity, ids.size):
            raise ValueError(
                f"agent_accel must have shape (capacity={self.capacity}, 2) or "
                f"(n_alive={ids.size}, 2), got {a.shape}"
            )
        rows = a[ids] if a.shape[0] == self.capacity else a
        if not np.all(np.isfinite(rows)):
            raise ValueError("agent_accel must be finite for alive agents (found NaN or inf)")
        rows = np.clip(rows, -amax, amax)
        self._last_accel = np.zeros((k, 2))
        self.last_command = None
        return rows, control_cost(rows, r)

    def _births(self) -> tuple[np.ndarray, int]:
        rate = self.config.birth.active_rate
        if rate <= 0:
            return np.zeros(0, dtype=np.int64), 0
        rng = self.rng
        n = int(rng.poisson(rate))
        take = min(n, self.capacity - self.n_ids)
        dropped = n - take
        if take == 0:
            return np.zeros(0, dtype=np.int64), dropped
        x = inside_arena(self.birth_intensity.sample(rng, take), self.config, self.dynamics)
        new = np.arange(self.n_ids, self.n_ids + take)
        self.n_ids += take
        self.states[new] = x
        self.alive[new] = True
        self.born_step[new] = self.step_count + 1
        est = self.group_estimate
        self.groups[new] = assign_agents(
            x[:, :2], est, self.config.groups, eligible=present(est.weights)
        )
        return new, dropped

    # ------------------------------------------------------------------ info
    def _info(
        self,
        n_born: int,
        n_dead: int,
        born_ids: np.ndarray,
        dead_ids: np.ndarray,
        dropped: int,
        cost: float,
    ) -> dict[str, Any]:
        cfg = self.config
        d_truth = self.reward_divergence(self.group_truth)
        d_est = (
            self.reward_divergence(self.group_estimate)
            if self.group_estimate is not self.group_truth
            else d_truth
        )
        diag = self._diagnostics()
        central = self.central_intensity
        return {
            "divergence": d_truth if cfg.reward.source == "truth" else d_est,
            "divergence_truth": d_truth,
            "divergence_estimate": d_est,
            "control_cost": cost,
            "n_alive": self.n_alive,
            "births": int(n_born),
            "deaths": int(n_dead),
            "born_ids": born_ids,
            "dead_ids": dead_ids,
            "births_dropped": int(dropped),
            "expected_count": float(central.weights.sum() if central is not None else self.n_alive),
            "ospa": diag.get("ospa", 0.0),
            "ospa_agents": diag.get("ospa_agents", 0.0),
            "ospa_step": diag["ospa_step"],
            "time": self.time,
            "step": self.step_count,
        }

    def _diagnostics(self) -> dict[str, Any]:
        """The observers' diagnostics, computed at reset and at steps ``1, 1 + k, ...``
        (``k = observer.diagnostics_every``), otherwise the last values (``ospa_step`` -1 and
        no values when off)."""
        every = self.config.observer.diagnostics_every
        if every == 0:
            return {"ospa_step": -1}
        t = self.step_count
        if t == 0 or (t - 1) % every == 0 or getattr(self, "_last_diagnostics", None) is None:
            diag: dict[str, Any] = {"ospa_step": t}
            for obs in self.observers.values():
                diag.update(obs.diagnostics(self))
            self._last_diagnostics = diag
        return self._last_diagnostics
