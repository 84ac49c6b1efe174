"""The (re)start of some swarms of a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator`.

:meth:`BatchSimulator.reset <rfs_swarm_env.swarm.batch.BatchSimulator.reset>` runs, for the
swarms of its mask and in this order: :func:`reseed` (their streams), :func:`reset_states` (the
prior and the initial agents, :func:`.population.initial_states`), :func:`reset_formations`
(their formations), :func:`place_agents` (their rows of the agent arrays and their first group
assignment) and :func:`start_groups` (their true groups, the commander's estimate, the join
radii and the observers' filters); the other swarms are left untouched.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.batch_arrays import FormationStack, broadcast_rows, where_rows
from rfs_swarm_env.swarm.formation import as_formation, make_formation
from rfs_swarm_env.swarm.groups import assign_agents
from rfs_swarm_env.swarm.population import initial_states, inside_arena

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.batch import BatchSimulator

__all__ = ["place_agents", "reseed", "reset_formations", "reset_states", "start_groups"]


def reseed(streams: np.ndarray, seeds: list[Any] | None, rows: np.ndarray) -> None:
    """Reseed the streams of the swarms ``rows`` (bool (B,)) whose ``seeds`` entry is not None
    (``seeds``: one entry per swarm, or None: no reseeding)."""
    if seeds is None:
        return
    B = rows.shape[0]
    if len(seeds) != B:
        raise ValueError(f"seeds must have length {B} (one per swarm), got {len(seeds)}")
    for b in np.flatnonzero(rows):  # reset only: one SeedSequence per reseeded swarm
        if seeds[b] is not None:
            streams_rng.seed_stream_row(streams, int(b), seeds[b])


def reset_states(
    sim: BatchSimulator, options: dict[str, Any], idx: np.ndarray
) -> tuple[GaussianMixture, np.ndarray]:
    """The prior (K, 4) and initial states (len(idx), n, 4) of the reset swarms ``idx``
    (:func:`.population.initial_states`, the normals from the reset swarms' streams);
    ``ValueError`` when ``n`` exceeds the capacity."""

    def normals(n: int) -> np.ndarray:
        sub = sim.streams[idx]  # the reset swarms' streams only
        z = streams_rng.standard_normal(sub, np.empty((idx.size, n, 4)))
        sim.streams[idx] = sub
        return z

    prior, x0 = initial_states(options, sim.config, normals=normals)
    if x0.ndim == 2:  # given states: the same for every reset swarm
        x0 = np.broadcast_to(x0, (idx.size,) + x0.shape).copy()
    n0 = x0.shape[1]
    if n0 > sim.capacity:
        raise ValueError(
            f"{n0} initial agents exceed the capacity {sim.capacity} (config.capacity)"
        )
    return prior, x0


def reset_formations(
    sim: BatchSimulator, options: dict[str, Any], idx: np.ndarray
) -> FormationStack:
    """The formations of the reset swarms ``idx``: ``options["targets"]``, the configured one,
    or a fresh draw of the ``"random"`` preset from each swarm's stream (its stream is not
    advanced); one row per swarm, or a single row for all of them."""
    cfg = sim.config
    if options.get("targets") is not None:
        forms = [as_formation(options["targets"], config=cfg.formation)]
    elif cfg.formation.preset == "random" and cfg.formation.means is None:
        forms = [  # reset only: one generator per swarm seeded from its stream
            make_formation(cfg.formation, np.random.default_rng(sim.streams[b].copy())) for b in idx
        ]
    else:
        forms = [sim.formation]  # one formation for every reset swarm
    if max(f.n_targets for f in forms) > sim.n_targets:
        raise ValueError(f"options['targets'] has more than the {sim.n_targets} target slots")
    return FormationStack(forms, sim.n_targets)


def place_agents(
    sim: BatchSimulator, idx: np.ndarray, prior: GaussianMixture, x0: np.ndarray
) -> None:
    """Clear the rows ``idx`` of the agent arrays and counters, place the initial agents ``x0
    (len(idx), n0, 4)`` (inside the arena) at ids ``0 .. n0 - 1`` and assign them to the groups
    of ``prior``."""
    n0 = x0.shape[1]
    for arr, fill in (
        (sim.states, 0.0),
        (sim.alive, False),
        (sim.groups, -1),
        (sim.born_step, -1),
        (sim.death_step, -1),
    ):
        arr[idx] = fill
    sim.states[idx, :n0] = inside_arena(x0, sim.config, sim.dynamics)
    sim.alive[idx, :n0] = True
    sim.born_step[idx, :n0] = 0
    sim.n_ids[idx] = n0
    sim.step_count[idx] = 0
    sim.births_dropped_total[idx] = 0
    sim.last_accel[idx] = 0.0
    sim.last_command[idx] = 0.0
    positions = sim.states[idx, :n0, :2]
    sim.groups[idx, :n0] = assign_agents(
        positions, broadcast_rows(prior, idx.size), sim.config.groups
    )


def start_groups(sim: BatchSimulator, rows: np.ndarray, prior: GaussianMixture, n0: int) -> None:
    """The reset swarms' (``rows``, bool (B,)) groups from ``prior`` (K, 4): the true groups,
    the commander's estimate (their cores under straggler gating, the central filter's groups
    with it) and the join radii; the observers' filters restart (with ``n0`` agents). The other
    swarms keep theirs."""
    idx = np.flatnonzero(rows)
    pri = broadcast_rows(prior, sim.n_swarms)
    truth = sim.truth_groups((pri.means, pri.covs))
    sim.group_truth = where_rows(rows, truth, sim.group_truth)
    estimate, radii = sim.group_estimate, sim.group_radii
    sim.group_estimate = where_rows(rows, truth, estimate)
    if sim.gates_stragglers:
        radii_reset = sim.join_radii(sim.group_truth)
        core = sim.truth_groups((pri.means, pri.covs), centres=pri.means, radii=radii_reset)
        sim.group_estimate = where_rows(rows, core, sim.group_estimate)
        sim.group_radii = np.where(rows[:, None], radii_reset, radii)
    if sim.central is not None:
        sim.central.reset(idx, prior, n0)
        est, radii_c = sim.central.commander_groups(sim, sim.group_truth, predict=False, rows=rows)
        sim.group_estimate = where_rows(rows, est, sim.group_estimate)
        sim.group_radii = np.where(rows[:, None], radii_c, sim.group_radii)
    if sim.agents is not None:
        sim.agents.reset(sim, idx)
