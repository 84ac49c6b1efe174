"""The world rules of one batched step: control, deaths and births of every swarm at once.

Each function is one pass of :meth:`~rfs_swarm_env.swarm.batch.BatchSimulator.step` over every
swarm of a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` (steps 1, 3 and 4 of
:class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator`'s step), with no Python loop over swarms
or agents, and updates the batch's arrays in place:

* :func:`accelerations`: every agent's acceleration from the group commands or its own, and
  the control cost;
* :func:`deaths`: each alive agent survives with ``p_s``;
* :func:`births`: ``Poisson(rate)`` newborns per swarm from the birth intensity, at the next
  free ids, each joining the nearest existing group of the commander's estimate.

The random draws come from the swarms' own streams (:mod:`rfs_swarm_env._kernels.random`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env._kernels import random_ragged
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.groups import assign_agents, present
from rfs_swarm_env.swarm.population import inside_arena
from rfs_swarm_env.swarm.steering import clipped_command, feedback_accelerations
from rfs_swarm_env.utils.validation import real_array

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.batch import BatchSimulator

__all__ = ["BirthTables", "accelerations", "births", "deaths"]


class BirthTables:
    """What a batched birth draw reads of the birth intensity ``(n, 4)``: the components'
    Cholesky factors ``chol (n, 4, 4)`` and their cumulative weight shares ``cdf (n,)``."""

    def __init__(self, birth: GaussianMixture) -> None:
        self.intensity = birth
        self.chol = np.linalg.cholesky(birth.covs)
        self.cdf = np.cumsum(birth.weights) / max(float(birth.mass), 1e-300)

    def draw(self, uniforms: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Newborn states ``(B, m, 4)`` from ``uniforms (B, m)`` (the component) and
        ``normals (B, m, 4)``."""
        comp = np.minimum(np.searchsorted(self.cdf, uniforms, side="right"), self.cdf.size - 1)
        z = np.einsum("bmij,bmj->bmi", self.chol[comp], normals)
        return self.intensity.means[comp] + z


def accelerations(
    sim: BatchSimulator,
    group_command: np.ndarray | None,
    group_accel: np.ndarray | None,
    agent_accel: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Every slot's acceleration (B, C, 2) (zero where not alive) and the control cost per
    swarm (B,): ``R sum_g ||u_g||^2`` of the group commands, or of every alive agent's
    acceleration (as :meth:`SwarmSimulator._accelerations`); sets ``sim.last_accel`` and
    ``sim.last_command``."""
    cfg = sim.config
    B, r = sim.n_swarms, cfg.reward.control_cost
    if sum(x is not None for x in (group_command, group_accel, agent_accel)) != 1:
        raise ValueError(
            "give exactly one of group_accel (B, K, 2), group_command (B, K, 4) or "
            "agent_accel (B, C, 2)"
        )
    if agent_accel is not None:
        acc = real_array("agent_accel", agent_accel)
        if acc.shape != sim.states.shape[:2] + (2,):
            raise ValueError(
                f"agent_accel must have shape {sim.states.shape[:2] + (2,)}, got {acc.shape}"
            )
        a = np.where(sim.alive[..., None], acc, 0.0)
        if not np.all(np.isfinite(a)):
            raise ValueError("agent_accel must be finite for alive agents (found NaN or inf)")
        a = np.clip(a, -cfg.max_accel, cfg.max_accel)
        sim.last_accel = np.zeros((B, sim.n_groups, 2))
        sim.last_command = np.zeros((B, sim.n_groups, 4))  # no group command: no shift
        return a, r * np.sum(a * a, axis=(1, 2))
    u, c = clipped_command(
        cfg, group_accel=group_accel, group_command=group_command, batch_shape=(B,)
    )
    labels = np.where(sim.alive, sim.groups, 0)
    if group_accel is not None:
        a = np.where(sim.alive[..., None], np.take_along_axis(u, labels[..., None], 1), 0.0)
    else:
        a = feedback_accelerations(
            sim.states,
            labels,
            sim.group_estimate.means,
            c,
            join_radius=sim.group_radii,
            max_accel=cfg.max_accel,
            mask=sim.alive,
        )
    sim.last_accel, sim.last_command = u, c
    return a, r * np.sum(u * u, axis=(1, 2))


def deaths(sim: BatchSimulator) -> np.ndarray:
    """Each alive agent survives with ``p_s``; the deaths per swarm (B,)."""
    ps = sim.config.survival.active_prob
    if ps >= 1.0:
        return np.zeros(sim.n_swarms, dtype=np.int64)
    u = streams_rng.random(sim.streams, np.empty(sim.alive.shape))
    dead = sim.alive & (u >= ps)
    n_dead = np.count_nonzero(dead, axis=1)
    if n_dead.any():
        sim.alive &= ~dead
        sim.death_step[dead] = np.broadcast_to(sim.step_count[:, None] + 1, dead.shape)[dead]
    return n_dead


def births(sim: BatchSimulator, tables: BirthTables) -> tuple[np.ndarray, np.ndarray]:
    """``Poisson(rate)`` newborns per swarm at the next free ids, drawn by ``tables``;
    (births, dropped) (B,)."""
    B = sim.n_swarms
    rate = sim.config.birth.active_rate
    zeros = np.zeros(B, dtype=np.int64)
    if rate <= 0:
        return zeros, zeros
    n = streams_rng.poisson(sim.streams, np.full(B, rate), np.empty(B, dtype=np.int64))
    take = np.minimum(n, sim.capacity - sim.n_ids)
    m = int(take.max())
    if m == 0:
        return take, n - take
    u, z = random_ragged.ragged(sim.streams, take, 1, 4, m)
    x = inside_arena(tables.draw(u[..., 0], z), sim.config, sim.dynamics)
    est = sim.group_estimate
    lab = assign_agents(x[..., :2], est, sim.config.groups, eligible=present(est.weights))
    valid = np.arange(m)[None, :] < take[:, None]
    b, j = np.nonzero(valid)
    slot = sim.n_ids[b] + j
    sim.states[b, slot] = x[b, j]
    sim.alive[b, slot] = True
    sim.groups[b, slot] = lab[b, j]
    sim.born_step[b, slot] = sim.step_count[b] + 1
    sim.n_ids += take
    return take, n - take
