"""The batched simulator: ``B`` independent swarms of one configuration, stepped together.

:class:`BatchSimulator` holds every swarm's state with a leading swarm axis ``B``: agents
``(B, C, 4)`` with an alive mask ``(B, C)`` (``C = config.max_agents`` ids per episode, an id
is its slot and is never reused within an episode), groups ``(B, K)``, targets ``(B, T)`` and
the central filter's intensity ``(B, J)``. One :meth:`BatchSimulator.step` of all swarms is
a fixed sequence of batched array passes and compiled kernels, with no Python loop over swarms,
agents, components or measurements. The rules are the single simulator's
(:class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator`, whose docstring gives the step's
order), called with the swarm axis in front: the double integrator
(:mod:`~rfs_swarm_env.swarm.dynamics`), the steering law (:mod:`~rfs_swarm_env.swarm.steering`),
group assignment and moment matching (:mod:`~rfs_swarm_env.swarm.groups`), the cost mixtures
and divergences (:mod:`~rfs_swarm_env.swarm.reward`), the formation's rigid motion
(:mod:`~rfs_swarm_env.swarm.formation`) and the central GM-PHD filter
(:mod:`~rfs_swarm_env.swarm.batch_observers`).

**Randomness.** Each swarm draws from its own stream (:mod:`rfs_swarm_env._kernels.random`,
xoshiro256**), seeded by :meth:`reset`; swarm ``b``'s trajectory depends on its seed and its
actions only, so resetting or reseeding one swarm never changes another's. The Gymnasium and
PettingZoo envs are batches of one, so swarm ``b`` seeded ``s`` is, bit for bit, the single
env reset with ``seed=s``. The streams differ from the single
:class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator`'s ``numpy`` generator: a swarm here
follows its law, not its bits (the tests compare the two statistically).

**Observers.** ``observer.mode`` ``"none"`` (the commander sees the true groups),
``"central"`` (one GM-PHD filter per swarm on the global sensor, all swarms in one batched
scan: :mod:`~rfs_swarm_env.swarm.batch_observers`), ``"per_agent"`` (one GM-PHD filter per
agent of every swarm on its own sensor, all agents of all swarms in one batched scan:
:mod:`~rfs_swarm_env.swarm.batch_agents`) and ``"both"``.

**Resetting.** :meth:`reset` (re)starts the swarms of a mask and leaves the others untouched:
the vector env's autoreset resets the finished swarms in the step after they finished.

**Parts.** The class holds the state, the group statistics and the info; the step's world
rules (control, deaths, births) are :mod:`~rfs_swarm_env.swarm.batch_world`, the reset's passes
:mod:`~rfs_swarm_env.swarm.batch_reset`, the per-swarm formations and mixture rows
:mod:`~rfs_swarm_env.swarm.batch_arrays`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env._kernels.groups import (
    ESTIMATE_CORES,
    ESTIMATE_GIVEN,
    ESTIMATE_TRUTH,
    commander_groups,
)
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm import batch_world
from rfs_swarm_env.swarm.batch_arrays import FormationStack, row_mask
from rfs_swarm_env.swarm.batch_reset import (
    place_agents,
    reseed,
    reset_formations,
    reset_states,
    start_groups,
)
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.diagnostics import agent_ospa, central_ospa
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator
from rfs_swarm_env.swarm.footprint import estimate_memory
from rfs_swarm_env.swarm.formation import make_formation
from rfs_swarm_env.swarm.groups import EXISTS_WEIGHT
from rfs_swarm_env.swarm.observers import agent_groups, warn_neighbours
from rfs_swarm_env.swarm.population import RESET_OPTIONS, birth_intensity, reset_options
from rfs_swarm_env.swarm.reward import formation_divergence, formation_targets, target_mass
from rfs_swarm_env.swarm.steering import join_radii
from rfs_swarm_env.utils.arrays import broadcast
from rfs_swarm_env.utils.memory import check_limit

__all__ = ["BATCH_INFO_KEYS", "BATCH_RESET_OPTIONS", "BatchSimulator"]


BATCH_INFO_KEYS = (
    "divergence",
    "divergence_truth",
    "divergence_estimate",
    "control_cost",
    "n_alive",
    "births",
    "deaths",
    "births_dropped",
    "expected_count",
    "ospa",
    "ospa_agents",
    "ospa_step",
    "time",
    "step",
)
"""The keys of :meth:`BatchSimulator.step`'s ``info`` (arrays of shape (B,)): the single
simulator's without the id lists (:meth:`BatchSimulator.born_mask` and
:meth:`BatchSimulator.dead_mask` give them). ``ospa`` and ``ospa_agents`` are the single
simulator's diagnostics (:func:`rfs_swarm_env.swarm.diagnostics.central_ospa`, 0 without the
central filter; :func:`~rfs_swarm_env.swarm.diagnostics.agent_ospa`, 0 without per-agent
filters), computed for a swarm at its reset and at its steps ``1, 1 + k, ...``
(``k = observer.diagnostics_every``; the steps in between repeat its last values, and
``ospa_step`` is the step they were computed at; ``k = 0``: off, both 0 and ``ospa_step``
-1)."""

BATCH_RESET_OPTIONS = RESET_OPTIONS
"""Reset options (the single simulator's, :data:`.population.RESET_OPTIONS`; each applies to
every swarm of the reset)."""

_STEP_BYTES_PER_ID = 320
"""Temporaries of one batched step per agent slot: accelerations, noise, uniforms, labels,
assignment distances (K = 4) and the moment-matching copies."""


class BatchSimulator:
    """``B`` swarms of one configuration in batched arrays (see the module docstring).

    Parameters
    ----------
    config : SwarmConfig
    n_swarms : int
        ``B >= 1``.

    Attributes (valid after the first :meth:`reset`)
    ----------
    states : array, shape (B, C, 4)
        ``[p_x, p_y, v_x, v_y]`` per swarm and agent id (m, m/s); rows of dead or unborn ids
        are stale.
    alive : bool array, shape (B, C)
    groups : int array, shape (B, C)
        Group of each id (-1: never born).
    born_step, death_step : int arrays, shape (B, C)
        Step of birth (0 for the initial agents) and of death (-1: not dead).
    n_ids : int array, shape (B,)
        Ids used so far per swarm.
    step_count : int array, shape (B,)
        Steps since each swarm's reset; ``time = step_count * dt`` (s).
    targets : GaussianMixture, batch (B,), T components
        Each swarm's formation at its current time (formation weights, unscaled).
    group_truth, group_estimate : GaussianMixture, batch (B,), K components
        The true groups and the commander's statistics.
    group_radii : array, shape (B, K)
        The join radii of the steering law.
    last_accel : array, shape (B, K, 2)
        The last mean commands (zero after a reset).
    central : BatchCentralPHD or None
        The central filters (``observer.mode`` ``"central"``, ``"both"``).
    agents : BatchAgentPHD or None
        The per-agent filters (``observer.mode`` ``"per_agent"``, ``"both"``).
    """

    def __init__(self, config: SwarmConfig, n_swarms: int) -> None:
        if not isinstance(config, SwarmConfig):
            raise TypeError(f"config must be a SwarmConfig, got {type(config).__name__}")
        if isinstance(n_swarms, bool) or not isinstance(n_swarms, (int, np.integer)):
            raise TypeError(f"n_swarms must be an int, got {n_swarms!r}")
        if n_swarms < 1:
            raise ValueError(f"n_swarms must be >= 1, got {n_swarms}")
        self.config = config
        self.n_swarms = B = int(n_swarms)
        self.capacity = C = config.max_agents
        self.n_groups = config.n_groups
        per_swarm = estimate_memory(config)["total"] + _STEP_BYTES_PER_ID * C
        check_limit(
            B * per_swarm,
            config.memory_limit_gb,
            f"{B:,} swarms x {C:,} agent ids",
            "lower the number of swarms (num_envs) or the capacity, or raise memory_limit_gb "
            "(None: no limit)",
        )
        self.dynamics = DoubleIntegrator(config.dynamics)
        self.birth = birth_intensity(config)
        self._birth_tables = batch_world.BirthTables(self.birth)
        self.formation = make_formation(config.formation, np.random.default_rng(0))
        self.n_targets = self.formation.n_targets
        self.streams = streams_rng.seed_streams([0] * B)
        self.states = np.zeros((B, C, 4))
        self.alive = np.zeros((B, C), dtype=bool)
        self.groups = np.full((B, C), -1, dtype=np.int64)
        self.born_step = np.full((B, C), -1, dtype=np.int64)
        self.death_step = np.full((B, C), -1, dtype=np.int64)
        self.n_ids = np.zeros(B, dtype=np.int64)
        self.step_count = np.zeros(B, dtype=np.int64)
        self.births_dropped_total = np.zeros(B, dtype=np.int64)
        self.last_accel = np.zeros((B, self.n_groups, 2))
        self.last_command = np.zeros((B, self.n_groups, 4))
        self.group_radii = np.full((B, self.n_groups), config.steering.join_radius)
        self._base = FormationStack([self.formation] * B, self.n_targets)
        self.targets = self._base[0]
        k = self.n_groups
        self.group_truth = GaussianMixture(
            np.zeros((B, k)), np.zeros((B, k, 4)), np.broadcast_to(np.eye(4), (B, k, 4, 4))
        )
        self.group_estimate = self.group_truth
        self.agents: Any = None
        if config.observer.per_agent:
            from rfs_swarm_env.swarm.batch_agents import BatchAgentPHD

            warn_neighbours(config)
            self.agents = BatchAgentPHD(config, B)
        self.central = None
        if config.observer.central:
            from rfs_swarm_env.swarm.batch_observers import BatchCentralPHD

            self.central = BatchCentralPHD(config, B)
        self._is_reset = np.zeros(B, dtype=bool)
        self._ospa = np.zeros(B)
        self._ospa_agents = np.zeros(B)
        self._ospa_step = np.full(B, -1, dtype=np.int64)

    # ------------------------------------------------------------------ queries
    @property
    def is_reset(self) -> np.ndarray:
        """Whether each swarm has been reset, bool (B,) (a copy)."""
        return self._is_reset.copy()

    @property
    def time(self) -> np.ndarray:
        """Each swarm's time since its reset (s), shape (B,)."""
        return self.step_count * self.config.dt

    @property
    def n_alive(self) -> np.ndarray:
        """Alive agents per swarm, shape (B,)."""
        return np.count_nonzero(self.alive, axis=1)

    @property
    def gates_stragglers(self) -> bool:
        """As :attr:`SwarmSimulator.gates_stragglers`."""
        st = self.config.steering
        return st.mode == "mean_covariance" and bool(np.isfinite(st.join_radius))

    def require_reset(self, what: str) -> None:
        """``RuntimeError`` unless every swarm has been reset."""
        if not np.all(self._is_reset):
            raise RuntimeError(f"call reset() before {what}")

    def born_mask(self) -> np.ndarray:
        """The ids born in each swarm's last step, bool (B, C) (none after a reset): the single
        simulator's ``info["born_ids"]`` of swarm ``b`` is ``flatnonzero(born_mask()[b])``."""
        step = self.step_count[:, None]
        return (self.born_step == step) & (step > 0)

    def dead_mask(self) -> np.ndarray:
        """The ids that died in each swarm's last step, bool (B, C) (none after a reset): the
        single simulator's ``info["dead_ids"]``."""
        return self.death_step == self.step_count[:, None]

    def target_mass(self) -> np.ndarray:
        """The formation's total weight in ``"counts"`` mode per swarm, shape (B,)
        (:func:`.reward.target_mass`)."""
        return target_mass(self.n_alive, self.config)

    def reward_divergence(self, groups: GaussianMixture) -> np.ndarray:
        """``D(f, g)`` of the reward per swarm (B,) for ``groups`` (B, K)."""
        return formation_divergence(groups, self.targets, self.n_alive, self.config)

    def reward_targets(self) -> GaussianMixture:
        """The formations with the weights the reward uses, batch (B,), T components."""
        return formation_targets(self.targets, self.n_alive, self.config)

    # ------------------------------------------------------------------ group statistics
    def predicted_groups(
        self, previous: GaussianMixture, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`SwarmSimulator.predicted_groups`, per swarm: (B, K, 4), (B, K, 4, 4)
        (with ``rows``, an int array: those swarms only; ``previous`` is then theirs)."""
        u = self.last_accel if rows is None else self.last_accel[rows]
        return self.dynamics.predict_moments(previous.means, previous.covs, u)

    def truth_groups(
        self,
        fallback: tuple[np.ndarray, np.ndarray],
        centres: np.ndarray | None = None,
        radii: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> GaussianMixture:
        """Moment-matched groups of each swarm's alive agents (B, K); with ``centres`` and
        ``radii`` only each group's core (as :meth:`SwarmSimulator.truth_groups`); with
        ``rows`` (an int array) the groups of those swarms only (the other arguments theirs)."""
        alive, groups, states = self.alive, self.groups, self.states
        if rows is not None:
            alive, groups, states = alive[rows], groups[rows], states[rows]
        labels = np.where(alive, groups, 0)
        return agent_groups(
            states,
            labels,
            alive.astype(np.float64),
            self.config,
            *fallback,
            centres=centres,
            radii=radii,
        )

    def join_radii(self, groups: GaussianMixture) -> np.ndarray:
        """As :meth:`SwarmSimulator.join_radii`, per swarm: (B, K) for ``groups`` (B, K)."""
        st = self.config.steering
        return join_radii(groups.covs, st.join_radius, st.join_sigmas)

    def _update_groups(self) -> None:
        """The true groups, the commander's estimate (the central filter's groups, the true
        groups' cores under straggler gating around the predicted means, or the true groups)
        and the paper's re-assignment of every swarm, in one compiled pass
        (:func:`rfs_swarm_env._kernels.groups.commander_groups`): a swarm where an agent changed
        group gets its groups again with the new labels."""
        previous = self.group_estimate
        cfg = self.config
        c = np.ascontiguousarray
        centres = (previous.means, previous.covs)  # read with ESTIMATE_CORES only
        given = (previous.weights, previous.means, previous.covs)  # ESTIMATE_GIVEN only
        radii = self.group_radii
        if self.central is not None:
            mode = ESTIMATE_GIVEN
            est, radii = self.central.commander_groups(self, previous)
            given = (est.weights, est.means, est.covs)
        elif self.gates_stragglers:
            mode = ESTIMATE_CORES
            centres = self.predicted_groups(previous)
        else:
            mode = ESTIMATE_TRUTH
        gc, st = cfg.groups, cfg.steering
        var = gc.assignment_var
        truth, est_arrays, radii, self.groups, _ = commander_groups(
            self.states,
            self.alive,
            self.groups,
            c(previous.means),
            c(previous.covs),
            mode,
            c(centres[0]),
            c(centres[1]),
            tuple(c(a, dtype=np.float64) for a in given),
            radii,
            (
                gc.cov_floor,
                gc.reassign,
                0.0 if var is None else var,
                gc.rule == "likelihood",
                EXISTS_WEIGHT,
            ),
            (st.join_radius, st.join_sigmas),
        )
        self.group_truth = GaussianMixture(*truth, validate=False)
        self.group_estimate = (
            self.group_truth
            if mode == ESTIMATE_TRUTH
            else GaussianMixture(*est_arrays, validate=False)
        )
        self.group_radii = radii

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        seeds: list[Any] | None = None,
        mask: np.ndarray | None = None,
        options: dict[str, Any] | None = None,
    ) -> dict[str, np.ndarray]:
        """(Re)start the swarms of ``mask`` (default all); the others are left untouched.

        Parameters
        ----------
        seeds : list of length B, optional
            Per swarm an int >= 0 or a ``numpy.random.SeedSequence`` (reseeds its stream), or
            None (the stream goes on: a fresh but not reproducible start unless an earlier reset
            of that swarm was seeded). Entries of swarms outside ``mask`` are ignored.
        mask : bool array, shape (B,), optional
        options : dict, optional
            As :meth:`SwarmSimulator.reset`, applied to every swarm of the mask:
            ``"targets"``, ``"initial_states"``, ``"initial_swarm"``, ``"n_agents"``.

        Returns
        -------
        info : dict of arrays, shape (B,) (see :meth:`step`; rows outside ``mask`` hold the
            swarms' current values).
        """
        B = self.n_swarms
        rows = row_mask(mask, B)
        options = reset_options(options)
        reseed(self.streams, seeds, rows)
        idx = np.flatnonzero(rows)
        if idx.size:
            prior, x0 = reset_states(self, options, idx)
            self._base.set_rows(idx, reset_formations(self, options, idx))
            place_agents(self, idx, prior, x0)
            self.targets = self._base.at(self.time)
            start_groups(self, rows, prior, x0.shape[1])
            self._is_reset[idx] = True
        zeros = np.zeros(B, dtype=np.int64)
        return self._info(zeros, zeros, zeros, np.zeros(B), rows=rows)

    # ------------------------------------------------------------------ step
    def step(
        self,
        *,
        group_command: np.ndarray | None = None,
        group_accel: np.ndarray | None = None,
        agent_accel: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every swarm by one control step.

        Parameters
        ----------
        group_command : array, shape (B, K, 4), optional
            Covariance-steering commands ``(u_x, u_y, k_p, k_v)`` per swarm and group.
        group_accel : array, shape (B, K, 2), optional
            Mean-only commands.
        agent_accel : array, shape (B, C, 2), optional
            Per-agent accelerations by swarm and id (m/s^2; the multi-agent task): rows of
            agents that are not alive are ignored. Give exactly one of the three (as
            :meth:`SwarmSimulator.step`).

        Returns
        -------
        reward : array, shape (B,)
        terminated : bool array, shape (B,)
            The swarm is extinct.
        info : dict of arrays, shape (B,)
            ``divergence``, ``divergence_truth``, ``divergence_estimate``, ``control_cost``,
            ``n_alive``, ``births``, ``deaths``, ``births_dropped``, ``expected_count``,
            ``ospa``, ``ospa_agents``, ``ospa_step``, ``time``, ``step``
            (:data:`BATCH_INFO_KEYS`: the single simulator's ``info`` without the id lists).
        """
        self.require_reset("step()")
        cfg = self.config
        a, cost = batch_world.accelerations(self, group_command, group_accel, agent_accel)
        noise = None
        if cfg.dynamics.actuation_noise_std > 0:
            noise = streams_rng.standard_normal(self.streams, np.empty(a.shape), mask=self.alive)
        self.dynamics.step(self.states, a, noise=noise, mask=self.alive, out=self.states)
        deaths = batch_world.deaths(self)
        births, dropped = batch_world.births(self, self._birth_tables)
        self.step_count += 1
        self.targets = self._base.at(self.time)
        if self.central is not None:
            self.central.observe(self)
        if self.agents is not None:
            self.agents.observe(self)
        self._update_groups()
        self.births_dropped_total += dropped
        info = self._info(births, deaths, dropped, cost)
        reward = -cfg.reward.scale * info["divergence"] - cost
        return reward, info["n_alive"] == 0, info

    # ------------------------------------------------------------------ info
    def _info(
        self,
        births: np.ndarray,
        deaths: np.ndarray,
        dropped: Any,
        cost: np.ndarray,
        rows: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """The step's (or, with ``rows``, the reset's) info (:data:`BATCH_INFO_KEYS`)."""
        n_alive = self.n_alive
        truth = self.group_truth
        if self.central is not None or self.gates_stragglers:  # both against one formation
            est = self.group_estimate
            both = GaussianMixture(
                *(
                    np.stack([getattr(truth, a), getattr(est, a)], axis=1)
                    for a in GaussianMixture.ARRAYS
                ),
                validate=False,
            )
            d = formation_divergence(both, self.targets, n_alive, self.config)
            d_truth, d_est = d[:, 0], d[:, 1]
        else:
            d_truth = d_est = formation_divergence(truth, self.targets, n_alive, self.config)
        central = self.central
        B = self.n_swarms
        ospa, ospa_agents, ospa_step = self._diagnostics(rows)
        return {
            "divergence": d_truth if self.config.reward.source == "truth" else d_est,
            "divergence_truth": d_truth,
            "divergence_estimate": d_est,
            "control_cost": np.asarray(cost, dtype=np.float64),
            "n_alive": n_alive,
            "births": np.asarray(births, dtype=np.int64),
            "deaths": np.asarray(deaths, dtype=np.int64),
            "births_dropped": np.array(broadcast(np.asarray(dropped, dtype=np.int64), (B,))),
            "expected_count": (
                central.intensity.weights.sum(axis=-1)
                if central is not None
                else n_alive.astype(np.float64)
            ),
            "ospa": ospa,
            "ospa_agents": ospa_agents,
            "ospa_step": ospa_step,
            "time": self.time,
            "step": self.step_count.copy(),
        }

    def _diagnostics(self, rows: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``info["ospa"]``, ``info["ospa_agents"]`` and ``info["ospa_step"]`` (B,) each:
        recomputed for the swarms due (at their reset, at steps ``1, 1 + k, ...``; with ``rows``
        only those swarms, the reset ones), otherwise their last values; an OSPA is 0 without
        its filters, both are 0 and ``ospa_step`` -1 with ``diagnostics_every = 0``
        (:func:`~rfs_swarm_env.swarm.diagnostics.central_ospa` and
        :func:`~rfs_swarm_env.swarm.diagnostics.agent_ospa`, as the single simulator's)."""
        every = self.config.observer.diagnostics_every
        B = self.n_swarms
        if every == 0:
            return np.zeros(B), np.zeros(B), np.full(B, -1, dtype=np.int64)
        t = self.step_count
        due = (t == 0) | ((t - 1) % every == 0)
        if rows is not None:
            due &= rows
        if due.any():
            if self.central is not None:
                new = central_ospa(
                    self.states, self.alive, self.central.intensity, t, self.config, swarms=due
                )
                self._ospa = np.where(due, new, self._ospa)
            if self.agents is not None:
                new = agent_ospa(
                    self.states, self.alive, self.agents.intensity, self.config, swarms=due
                )
                self._ospa_agents = np.where(due, new, self._ospa_agents)
            self._ospa_step = np.where(due, t, self._ospa_step)
        return self._ospa.copy(), self._ospa_agents.copy(), self._ospa_step.copy()
