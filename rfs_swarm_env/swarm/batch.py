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
actions only, so resetting or reseeding one swarm never changes another's. The streams differ
from the single simulator's ``numpy`` generator: a swarm here follows the same law as a single
env, not the same bits (the tests compare the two statistically).

**Observers.** ``observer.mode`` ``"none"`` (the commander sees the true groups),
``"central"`` (one GM-PHD filter per swarm on the global sensor, all swarms in one batched
scan: :mod:`~rfs_swarm_env.swarm.batch_observers`), ``"per_agent"`` (one GM-PHD filter per
agent of every swarm on its own sensor, all agents of all swarms in one batched scan:
:mod:`~rfs_swarm_env.swarm.batch_agents`) and ``"both"``.

**Resetting.** :meth:`reset` (re)starts the swarms of a mask and leaves the others untouched:
the vector env's autoreset resets the finished swarms in the step after they finished.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator
from rfs_swarm_env.swarm.footprint import estimate_memory
from rfs_swarm_env.swarm.formation import Formation, as_formation, make_formation, rigid_motion
from rfs_swarm_env.swarm.groups import assign_groups, moment_match, present
from rfs_swarm_env.swarm.observers import agent_ospa, core_weights, warn_neighbours
from rfs_swarm_env.swarm.population import birth_intensity, initial_states, inside_arena
from rfs_swarm_env.swarm.reward import formation_divergence, formation_targets, target_mass
from rfs_swarm_env.swarm.steering import clipped_command, feedback_accelerations, join_radii
from rfs_swarm_env.utils.memory import check_limit
from rfs_swarm_env.utils.validation import real_array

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
    "ospa_agents",
    "time",
    "step",
)
"""The keys of :meth:`BatchSimulator.step`'s ``info`` (arrays of shape (B,)): the single
simulator's, without the id lists, the central filter's ``ospa`` and ``ospa_step``.
``ospa_agents`` is the single simulator's per-agent diagnostic
(:func:`rfs_swarm_env.swarm.observers.agent_ospa`, 0 without per-agent filters), computed for
a swarm at its reset and at its steps ``1, 1 + k, ...`` (``k = observer.diagnostics_every``;
the steps in between repeat its last value; ``0``: off, always 0)."""

BATCH_RESET_OPTIONS = ("targets", "initial_states", "initial_swarm", "n_agents")
"""Reset options (as the single simulator's; each applies to every swarm of the reset)."""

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
        self._birth_chol = np.linalg.cholesky(self.birth.covs)
        self._birth_cdf = np.cumsum(self.birth.weights) / max(float(self.birth.mass), 1e-300)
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
        self._base = _FormationStack([self.formation] * B, self.n_targets)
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
        self._ospa_agents = np.zeros(B)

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
        fallback_means: np.ndarray,
        fallback_covs: np.ndarray,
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
        weights = alive.astype(np.float64)
        if centres is not None:
            weights *= core_weights(states, labels, centres, radii)
        return moment_match(
            labels,
            states,
            self.n_groups,
            weights=weights,
            floor=self.config.groups.cov_floor,
            fallback_means=fallback_means,
            fallback_covs=fallback_covs,
        )

    def truth_commander_groups(
        self, previous: GaussianMixture, *, predict: bool = True, rows: np.ndarray | None = None
    ) -> tuple[GaussianMixture, np.ndarray]:
        """The commander's groups from the truth (all agents, or the cores under straggler
        gating around the predicted means) and the join radii (B, K); with ``rows`` (an int
        array) those swarms only (``previous`` is still the whole batch's)."""
        truth, radii = self.group_truth, self.group_radii
        if rows is not None:
            previous, truth, radii = previous[rows], truth[rows], radii[rows]
        if not self.gates_stragglers:
            return truth, radii
        mu, cov = (
            self.predicted_groups(previous, rows) if predict else (previous.means, previous.covs)
        )
        radii = self._join_radii(truth)
        return self.truth_groups(mu, cov, centres=mu, radii=radii, rows=rows), radii

    def _join_radii(self, groups: GaussianMixture) -> np.ndarray:
        st = self.config.steering
        return join_radii(groups.covs, st.join_radius, st.join_sigmas)

    def _assign(self, positions: np.ndarray, groups: GaussianMixture, **kw: Any) -> np.ndarray:
        g = self.config.groups
        return assign_groups(
            positions, groups.means, groups.covs, assignment_var=g.assignment_var, rule=g.rule, **kw
        )

    def _commander(self, previous: GaussianMixture, predict: bool = True) -> None:
        """The commander's estimate and join radii from the central filter or the truth."""
        if self.central is not None:
            est, radii = self.central.commander_groups(self, previous, predict=predict)
        else:
            est, radii = self.truth_commander_groups(previous, predict=predict)
        self.group_estimate, self.group_radii = est, radii

    def _update_groups(self) -> None:
        """The true groups, the commander's estimate, the paper's re-assignment (all swarms).

        After the re-assignment only the swarms where an agent changed group are recomputed
        (the others' groups are the same moments of the same members)."""
        previous = self.group_estimate
        self.group_truth = self.truth_groups(previous.means, previous.covs)
        self._commander(previous)
        if self.config.groups.reassign:
            est = self.group_estimate
            new = self._assign(self.states, est, eligible=present(est.weights))
            new = np.where(self.alive, new, self.groups)
            changed = np.flatnonzero(np.any(new != self.groups, axis=1))
            self.groups = new
            if changed.size == 0:
                return
            prev = previous[changed]
            truth = self.truth_groups(prev.means, prev.covs, rows=changed)
            self.group_truth = _set_rows(self.group_truth, changed, truth)
            if self.central is not None:
                return
            if not self.gates_stragglers:
                self.group_estimate = self.group_truth
                return
            est_r, radii_r = self.truth_commander_groups(previous, rows=changed)
            self.group_estimate = _set_rows(self.group_estimate, changed, est_r)
            self.group_radii = self.group_radii.copy()
            self.group_radii[changed] = radii_r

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
        rows = _row_mask(mask, B)
        options = dict(options or {})
        unknown = set(options) - set(BATCH_RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        if seeds is not None:
            if len(seeds) != B:
                raise ValueError(f"seeds must have length {B} (one per swarm), got {len(seeds)}")
            for b in np.flatnonzero(rows):  # reset only: one SeedSequence per reseeded swarm
                if seeds[b] is not None:
                    streams_rng.seed_stream_row(self.streams, int(b), seeds[b])
        idx = np.flatnonzero(rows)
        if idx.size == 0:
            return self._info(
                np.zeros(B, np.int64), np.zeros(B, np.int64), 0, np.zeros(B), rows=rows
            )
        cfg = self.config
        prior, x0 = self._initial_states(options, idx)
        n0 = x0.shape[1]
        if n0 > self.capacity:
            raise ValueError(
                f"{n0} initial agents exceed the capacity {self.capacity} (config.capacity)"
            )
        self._reset_formations(options, idx)
        for arr, fill in (
            (self.states, 0.0),
            (self.alive, False),
            (self.groups, -1),
            (self.born_step, -1),
            (self.death_step, -1),
        ):
            arr[idx] = fill
        self.states[idx, :n0] = inside_arena(x0, cfg, self.dynamics)
        self.alive[idx, :n0] = True
        self.born_step[idx, :n0] = 0
        self.n_ids[idx] = n0
        self.step_count[idx] = 0
        self.births_dropped_total[idx] = 0
        self.last_accel[idx] = 0.0
        self.last_command[idx] = 0.0
        self.groups[idx, :n0] = self._assign(self.states[idx, :n0, :2], _broadcast(prior, idx.size))
        self._targets_now()
        # the reset swarms' groups from the prior; the others keep theirs
        pri = _broadcast(prior, B)
        truth = self.truth_groups(pri.means, pri.covs)
        self.group_truth = _where_rows(rows, truth, self.group_truth)
        estimate, radii = self.group_estimate, self.group_radii
        self.group_estimate = _where_rows(rows, truth, estimate)
        if self.gates_stragglers:
            radii_reset = self._join_radii(self.group_truth)
            core = self.truth_groups(pri.means, pri.covs, centres=pri.means, radii=radii_reset)
            self.group_estimate = _where_rows(rows, core, self.group_estimate)
            self.group_radii = np.where(rows[:, None], radii_reset, radii)
        if self.central is not None:
            self.central.reset(idx, prior, n0)
            est, radii_c = self.central.commander_groups(
                self, self.group_truth, predict=False, rows=rows
            )
            self.group_estimate = _where_rows(rows, est, self.group_estimate)
            self.group_radii = np.where(rows[:, None], radii_c, self.group_radii)
        if self.agents is not None:
            self.agents.reset(self, idx)
        self._is_reset[idx] = True
        zeros = np.zeros(B, dtype=np.int64)
        return self._info(zeros, zeros, zeros, np.zeros(B), rows=rows)

    def _initial_states(
        self, options: dict[str, Any], idx: np.ndarray
    ) -> tuple[GaussianMixture, np.ndarray]:
        """The prior (K, 4) and initial states (len(idx), n, 4) of the reset swarms
        (:func:`.population.initial_states`, the normals from the reset swarms' streams)."""

        def normals(n: int) -> np.ndarray:
            sub = self.streams[idx]  # the reset swarms' streams only
            z = streams_rng.standard_normal(sub, np.empty((idx.size, n, 4)))
            self.streams[idx] = sub
            return z

        prior, x0 = initial_states(options, self.config, normals=normals)
        if x0.ndim == 2:  # given states: the same for every reset swarm
            x0 = np.broadcast_to(x0, (idx.size,) + x0.shape).copy()
        return prior, x0

    def _reset_formations(self, options: dict[str, Any], idx: np.ndarray) -> None:
        """The formation of each reset swarm: ``options["targets"]``, the configured one, or a
        fresh draw of the ``"random"`` preset from the swarm's stream."""
        cfg = self.config
        if options.get("targets") is not None:
            forms = [as_formation(options["targets"], config=cfg.formation)]
        elif cfg.formation.preset == "random" and cfg.formation.means is None:
            forms = [  # reset only: one generator per swarm seeded from its stream
                make_formation(cfg.formation, np.random.default_rng(self.streams[b].copy()))
                for b in idx
            ]
        else:
            forms = [self.formation]  # one formation for every reset swarm
        if max(f.n_targets for f in forms) > self.n_targets:
            raise ValueError(f"options['targets'] has more than the {self.n_targets} target slots")
        new = _FormationStack(forms, self.n_targets)
        for name in ("weights", "means", "covs", "center", "rate"):
            getattr(self._base, name)[idx] = getattr(new, name)  # broadcasts a single one

    def _targets_now(self) -> None:
        """:attr:`targets` of every swarm at its current time."""
        base = self._base
        mix = GaussianMixture(base.weights, base.means, base.covs, validate=False)
        if not np.any(base.rate):
            self.targets = mix
            return
        moved = rigid_motion(mix, base.center, base.rate, self.time)
        static = (base.rate == 0.0)[:, None]
        self.targets = GaussianMixture(
            base.weights,
            np.where(static[..., None], base.means, moved.means),
            np.where(static[..., None, None], base.covs, moved.covs),
            validate=False,
        )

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
            ``time``, ``step`` (as the single simulator's ``info``; no ids, no OSPA).
        """
        self.require_reset("step()")
        cfg = self.config
        a, cost = self._accelerations(group_command, group_accel, agent_accel)
        noise = None
        if cfg.dynamics.actuation_noise_std > 0:
            noise = streams_rng.standard_normal(self.streams, np.empty(a.shape), mask=self.alive)
        self.dynamics.step(self.states, a, noise=noise, mask=self.alive, out=self.states)
        deaths = self._deaths()
        births, dropped = self._births()
        self.step_count += 1
        self._targets_now()
        if self.central is not None:
            self.central.observe(self)
        if self.agents is not None:
            self.agents.observe(self)
        self._update_groups()
        self.births_dropped_total += dropped
        info = self._info(births, deaths, dropped, cost)
        reward = -cfg.reward.scale * info["divergence"] - cost
        return reward, info["n_alive"] == 0, info

    def _accelerations(
        self,
        group_command: np.ndarray | None,
        group_accel: np.ndarray | None,
        agent_accel: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every slot's acceleration (B, C, 2) (zero where not alive) and the control cost per
        swarm (B,): ``R sum_g ||u_g||^2`` of the group commands, or of every alive agent's
        acceleration (as :meth:`SwarmSimulator._accelerations`)."""
        cfg = self.config
        B, r = self.n_swarms, cfg.reward.control_cost
        if sum(x is not None for x in (group_command, group_accel, agent_accel)) != 1:
            raise ValueError(
                "give exactly one of group_accel (B, K, 2), group_command (B, K, 4) or "
                "agent_accel (B, C, 2)"
            )
        if agent_accel is not None:
            acc = real_array("agent_accel", agent_accel)
            if acc.shape != self.states.shape[:2] + (2,):
                raise ValueError(
                    f"agent_accel must have shape {self.states.shape[:2] + (2,)}, got {acc.shape}"
                )
            a = np.where(self.alive[..., None], acc, 0.0)
            if not np.all(np.isfinite(a)):
                raise ValueError("agent_accel must be finite for alive agents (found NaN or inf)")
            a = np.clip(a, -cfg.max_accel, cfg.max_accel)
            self.last_accel = np.zeros((B, self.n_groups, 2))
            self.last_command = np.zeros((B, self.n_groups, 4))  # no group command: no shift
            return a, r * np.sum(a * a, axis=(1, 2))
        u, c = clipped_command(
            cfg, group_accel=group_accel, group_command=group_command, batch_shape=(B,)
        )
        labels = np.where(self.alive, self.groups, 0)
        if group_accel is not None:
            a = np.where(self.alive[..., None], np.take_along_axis(u, labels[..., None], 1), 0.0)
        else:
            a = feedback_accelerations(
                self.states,
                labels,
                self.group_estimate.means,
                c,
                join_radius=self.group_radii,
                max_accel=cfg.max_accel,
                mask=self.alive,
            )
        self.last_accel, self.last_command = u, c
        return a, r * np.sum(u * u, axis=(1, 2))

    def _deaths(self) -> np.ndarray:
        """Each alive agent survives with ``p_s``; the deaths per swarm (B,)."""
        ps = self.config.survival.active_prob
        if ps >= 1.0:
            return np.zeros(self.n_swarms, dtype=np.int64)
        u = streams_rng.random(self.streams, np.empty(self.alive.shape))
        dead = self.alive & (u >= ps)
        self.alive &= ~dead
        self.death_step[dead] = np.broadcast_to(self.step_count[:, None] + 1, dead.shape)[dead]
        return np.count_nonzero(dead, axis=1)

    def _births(self) -> tuple[np.ndarray, np.ndarray]:
        """``Poisson(rate)`` newborns per swarm at the next free ids; (births, dropped) (B,)."""
        B = self.n_swarms
        rate = self.config.birth.active_rate
        zeros = np.zeros(B, dtype=np.int64)
        if rate <= 0:
            return zeros, zeros
        n = streams_rng.poisson(self.streams, np.full(B, rate), np.empty(B, dtype=np.int64))
        take = np.minimum(n, self.capacity - self.n_ids)
        m = int(take.max())
        if m == 0:
            return take, n - take
        u, z = streams_rng.ragged(self.streams, take, 1, 4, m)
        comp = np.minimum(
            np.searchsorted(self._birth_cdf, u[..., 0], side="right"), self._birth_cdf.size - 1
        )
        x = self.birth.means[comp] + np.einsum("bmij,bmj->bmi", self._birth_chol[comp], z)
        x = inside_arena(x, self.config, self.dynamics)
        est = self.group_estimate
        lab = self._assign(x[..., :2], est, eligible=present(est.weights))
        valid = np.arange(m)[None, :] < take[:, None]
        b, j = np.nonzero(valid)
        slot = self.n_ids[b] + j
        self.states[b, slot] = x[b, j]
        self.alive[b, slot] = True
        self.groups[b, slot] = lab[b, j]
        self.born_step[b, slot] = self.step_count[b] + 1
        self.n_ids += take
        return take, n - take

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
        d_truth = self.reward_divergence(self.group_truth)
        d_est = d_truth
        if self.central is not None or self.gates_stragglers:
            d_est = self.reward_divergence(self.group_estimate)
        n_alive = self.n_alive
        central = self.central
        B = self.n_swarms
        return {
            "divergence": d_truth if self.config.reward.source == "truth" else d_est,
            "divergence_truth": d_truth,
            "divergence_estimate": d_est,
            "control_cost": np.asarray(cost, dtype=np.float64),
            "n_alive": n_alive,
            "births": np.asarray(births, dtype=np.int64),
            "deaths": np.asarray(deaths, dtype=np.int64),
            "births_dropped": np.broadcast_to(np.asarray(dropped, dtype=np.int64), (B,)).copy(),
            "expected_count": (
                central.intensity.weights.sum(axis=-1)
                if central is not None
                else n_alive.astype(np.float64)
            ),
            "ospa_agents": self._agent_diagnostics(rows),
            "time": self.time,
            "step": self.step_count.copy(),
        }

    def _agent_diagnostics(self, rows: np.ndarray | None) -> np.ndarray:
        """``info["ospa_agents"]`` (B,): recomputed for the swarms due (at their reset, at
        steps ``1, 1 + k, ...``; with ``rows`` only those swarms, the reset ones), otherwise
        their last values; zeros without per-agent filters or with ``diagnostics_every = 0``
        (:func:`~rfs_swarm_env.swarm.observers.agent_ospa`, as the single simulator's)."""
        every = self.config.observer.diagnostics_every
        if self.agents is None or every == 0:
            return np.zeros(self.n_swarms)
        t = self.step_count
        due = (t == 0) | ((t - 1) % every == 0)
        if rows is not None:
            due &= rows
        if due.any():
            new = agent_ospa(
                self.states, self.alive, self.agents.intensity, self.config, swarms=due
            )
            self._ospa_agents = np.where(due, new, self._ospa_agents)
        return self._ospa_agents.copy()


# --------------------------------------------------------------------------- helpers
class _FormationStack:
    """Per-swarm formations as arrays: weights (B, T), means (B, T, 4), covs (B, T, 4, 4),
    center (B, 2), rate (B,) (rad/s)."""

    def __init__(self, forms: list[Formation], n_slots: int) -> None:
        pads = [f.base.pad(n_slots) for f in forms]
        self.weights = np.stack([p.weights for p in pads])
        self.means = np.stack([p.means for p in pads])
        self.covs = np.stack([p.covs for p in pads])
        self.center = np.stack([f.center for f in forms])
        self.rate = np.array([f.rotation_rate for f in forms], dtype=np.float64)

    def __getitem__(self, index: Any) -> GaussianMixture:
        return GaussianMixture(
            self.weights[index], self.means[index], self.covs[index], validate=False
        )


def _row_mask(mask: np.ndarray | None, n: int) -> np.ndarray:
    """``mask`` as a bool array of shape (n,) (default all True); ``ValueError`` otherwise."""
    if mask is None:
        return np.ones(n, dtype=bool)
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise ValueError(f"reset_mask must be a bool array, got dtype {m.dtype}")
    if m.shape != (n,):
        raise ValueError(f"reset_mask must have shape ({n},), got {m.shape}")
    return m


def _broadcast(mix: GaussianMixture, n: int) -> GaussianMixture:
    """An unbatched mixture repeated as a batch (n,)."""
    return GaussianMixture(
        np.broadcast_to(mix.weights, (n,) + mix.weights.shape),
        np.broadcast_to(mix.means, (n,) + mix.means.shape),
        np.broadcast_to(mix.covs, (n,) + mix.covs.shape),
        validate=False,
    )


def _set_rows(mix: GaussianMixture, rows: np.ndarray, new: GaussianMixture) -> GaussianMixture:
    """A copy of the batch ``mix`` with the rows ``rows`` (int array) replaced by ``new``."""
    w, m, c = mix.weights.copy(), mix.means.copy(), mix.covs.copy()
    w[rows], m[rows], c[rows] = new.weights, new.means, new.covs
    return GaussianMixture(w, m, c, validate=False)


def _where_rows(rows: np.ndarray, a: GaussianMixture, b: GaussianMixture) -> GaussianMixture:
    """Batch (B,) mixture taking row ``i`` from ``a`` where ``rows[i]``, else from ``b``."""
    return GaussianMixture(
        np.where(rows[:, None], a.weights, b.weights),
        np.where(rows[:, None, None], a.means, b.means),
        np.where(rows[:, None, None, None], a.covs, b.covs),
        validate=False,
    )
