"""The reward: cost / reward mixtures and the team, difference and local divergence terms.

One preparation of the mixtures that a reward or a controller's cost compares,
:func:`cost_mixtures`, used by the simulator's reward, the PettingZoo env's per-agent terms
and the controllers (:mod:`rfs_swarm_env.control`). Its rules:

* **weights** ``"counts"``: the groups keep their weights (agent counts, or a PHD estimate's
  expected counts) and the formation is rescaled to a total mass (the number of agents);
  ``"unit"`` (the paper's cost): weight 1 for every group that exists, i.e. whose expected
  count is at least one half (:data:`rfs_swarm_env.swarm.groups.EXISTS_WEIGHT`; a group of
  expected count 0.01 holds no agent and must not pull the formation), the formation as is;
* **component_var** ``s``: the position block of every covariance of both mixtures becomes
  ``s I`` and the position-velocity blocks become zero (a fixed positional shape: keeping the
  cross-covariance of the original, larger or smaller, position block would not in general
  leave a positive definite matrix); the velocity block is kept.

Reward of the commander (:meth:`rfs_swarm_env.swarm.simulator.SwarmSimulator.step`):
``r = -c_D D(f, g) - R sum ||u||^2``; per agent (PettingZoo) the team term may be replaced by
the difference term :func:`difference_divergence` and a local term
:func:`local_divergence` may be added.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rfs_swarm_env._kernels.reward import divergence_value, divergence_values
from rfs_swarm_env.gm.divergence import divergence_spec
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.groups import leave_one_out_groups, present

__all__ = [
    "control_cost",
    "cost_mixtures",
    "difference_divergence",
    "formation_divergence",
    "formation_targets",
    "local_divergence",
    "reward_divergence",
    "reward_divergence_batch",
    "scale_targets",
    "target_mass",
    "with_component_var",
]

OWN_COMPONENT_VAR = 0.01
"""Variance (m^2, m^2/s^2) of the unit component at an agent's own state in the local term,
unless ``reward.component_var`` sets the position block."""


def with_component_var(mix: GaussianMixture, var: float | None) -> GaussianMixture:
    """``mix`` with every position block ``var I`` and zero position-velocity blocks.

    Parameters
    ----------
    mix : GaussianMixture, any batch, dimension 4 (or 2: the position block only)
    var : float or None
        m^2; ``None`` returns ``mix`` unchanged.
    """
    if var is None:
        return mix
    covs = mix.covs.copy()
    covs[..., :2, :2] = var * np.eye(2)
    covs[..., :2, 2:] = 0.0
    covs[..., 2:, :2] = 0.0
    return GaussianMixture(mix.weights, mix.means, covs, validate=False)


def scale_targets(targets: GaussianMixture, mass: float | np.ndarray) -> GaussianMixture:
    """The formation with its weights rescaled to total ``mass``: ``v_j mass / sum_j v_j``.

    Parameters
    ----------
    targets : GaussianMixture, unbatched (T,) or batch (B, T)
    mass : float, or array of shape (B,)
        A batch of masses with unbatched targets gives a batch (B, T) of formations.

    A formation of zero total weight is returned unchanged.
    """
    v = targets.weights
    if v.ndim == 1 and np.ndim(mass) == 0:
        total = float(v.sum())
        w = v * (mass / total) if total > 0 else v
        return GaussianMixture(w, targets.means, targets.covs, validate=False)
    m = np.asarray(mass, dtype=np.float64)
    tot = v.sum(axis=-1, keepdims=True)
    w = np.where(tot > 0, v * (m[..., None] / np.where(tot > 0, tot, 1.0)), v)
    if v.ndim == 1:
        shape = w.shape[:-1]
        return GaussianMixture(
            w,
            np.broadcast_to(targets.means, shape + targets.means.shape),
            np.broadcast_to(targets.covs, shape + targets.covs.shape),
            validate=False,
        )
    return GaussianMixture(w, targets.means, targets.covs, validate=False)


def cost_mixtures(
    groups: GaussianMixture,
    targets: GaussianMixture,
    *,
    component_var: float | None = None,
    weight_mode: str = "counts",
    target_mass: float | np.ndarray | None = None,
) -> tuple[GaussianMixture, GaussianMixture]:
    """``(f, g)``: the groups and the formation as a reward or a cost compares them.

    Parameters
    ----------
    groups : GaussianMixture, batch (...), K components
        Weights are (expected) agent counts.
    targets : GaussianMixture, unbatched (T,) or batch (..., T)
    component_var : float, optional
        See :func:`with_component_var` (applied to both).
    weight_mode : {"counts", "unit"}
        ``"counts"``: ``g`` rescaled to ``target_mass`` (:func:`scale_targets`);
        ``"unit"``: ``f``'s weights ``1[w >= 1/2]`` (:func:`rfs_swarm_env.swarm.groups.present`),
        ``g`` unchanged.
    target_mass : float or array of shape (...), optional
        Default: the groups' total weight (row by row).

    Returns
    -------
    f, g : GaussianMixture
    """
    if weight_mode == "unit":
        f = GaussianMixture(
            present(groups.weights).astype(np.float64), groups.means, groups.covs, validate=False
        )
        g = targets
    elif weight_mode == "counts":
        f = groups
        mass = groups.weights.sum(axis=-1) if target_mass is None else target_mass
        if np.ndim(mass) == 0:
            mass = float(mass) if target_mass is None else mass
        g = scale_targets(targets, mass)
    else:
        raise ValueError(f"weight_mode must be 'counts' or 'unit', got {weight_mode!r}")
    return with_component_var(f, component_var), with_component_var(g, component_var)


def target_mass(n_alive: int | np.ndarray, config: SwarmConfig) -> Any:
    """The formation's total weight in ``"counts"`` mode: the alive agents
    (``config.n_agents`` once a swarm is extinct), at least 1; an int, or an array for the
    swarms of a batch ``n_alive (B,)``."""
    n = np.asarray(n_alive)
    mass = np.maximum(np.where(n > 0, n, config.n_agents), 1)
    return int(mass) if mass.ndim == 0 else mass


def formation_targets(
    targets: GaussianMixture, n_alive: int | np.ndarray, config: SwarmConfig
) -> GaussianMixture:
    """The formation with the weights the reward uses: rescaled to :func:`target_mass` in
    ``"counts"`` mode, as is in ``"unit"`` mode (unbatched, or a batch of swarms)."""
    if config.reward.weight_mode == "counts":
        mass = target_mass(n_alive, config)
        return scale_targets(targets, mass if np.ndim(mass) == 0 else mass.astype(np.float64))
    return targets


def formation_divergence(
    groups: GaussianMixture,
    targets: GaussianMixture,
    n_alive: int | np.ndarray,
    config: SwarmConfig,
) -> Any:
    """``D(f, g)`` of the reward for ``groups`` against the formation ``targets`` (its own
    weights) of a swarm with ``n_alive`` agents: :func:`cost_mixtures` with the configured rules
    and :func:`target_mass`, then :func:`reward_divergence` (a float, or an array of shape (B,)
    for a batch of swarms; ``groups`` of batch (B, R), ``R`` mixtures per swarm against its
    formation: shape (B, R))."""
    rc = config.reward
    f, g = cost_mixtures(
        groups,
        targets,
        component_var=rc.component_var,
        weight_mode=rc.weight_mode,
        target_mass=target_mass(n_alive, config),
    )
    return reward_divergence(f, g, config)


def reward_divergence(f: GaussianMixture, g: GaussianMixture, config: SwarmConfig) -> Any:
    """``D(f, g)`` of ``config.reward`` (name, dims, term weights) on prepared mixtures.

    ``f`` and ``g`` as :func:`cost_mixtures` returns them: unbatched (a float), or of one
    batch ``(B,)`` (the batched simulator's swarms: an array of shape (B,), every row by the
    same kernel, threaded over the rows), or ``f`` of batch ``(B, R)`` and ``g`` of ``(B,)``
    (``R`` mixtures per formation, whose own terms are computed once: shape (B, R)). Same value as
    :func:`rfs_swarm_env.gm.divergence.divergence` on the (position marginals of the)
    mixtures, computed by the one compiled divergence kernel
    (:func:`rfs_swarm_env._kernels.reward.divergence_value`, kind ``spec.kind`` of the
    registry). With an empty swarm the L2 family
    gives ``<g, g>`` and Cauchy–Schwarz gives ``reward.extinction_divergence``.
    """
    rc = config.reward
    if rc.dims == "position":
        fm, fP = f.means[..., :2], f.covs[..., :2, :2]
        gm, gP = g.means[..., :2], g.covs[..., :2, :2]
    else:
        fm, fP, gm, gP = f.means, f.covs, g.means, g.covs
    spec = divergence_spec(rc.divergence)
    attr = 0.0 if spec.weight is None else float(getattr(rc, spec.weight))
    c = np.ascontiguousarray
    if f.batch_shape:
        values, ok = divergence_values(
            c(f.weights), c(fm), c(fP), c(g.weights), c(gm), c(gP), spec.kind, attr
        )
        if "f" in spec.needs_mass:  # undefined for an empty swarm: the extinction value
            empty = ~np.any(f.weights > 0, axis=-1)
            values = np.where(empty, float(rc.extinction_divergence), values)
            ok = ok | empty
        if not np.all(ok):
            raise ValueError(
                "a pair covariance of the reward's divergence is not positive definite"
            )
        return values
    if "f" in spec.needs_mass and not np.any(f.weights > 0):  # undefined: the extinction value
        return float(rc.extinction_divergence)
    value, ok = divergence_value(
        c(f.weights), c(fm), c(fP), c(g.weights), c(gm), c(gP), spec.kind, attr
    )
    if not ok:
        raise ValueError("a pair covariance of the reward's divergence is not positive definite")
    return float(value)


def reward_divergence_batch(
    f: GaussianMixture, g: GaussianMixture, config: SwarmConfig
) -> np.ndarray:
    """:func:`reward_divergence` of a batch ``f`` (B, K) against ``g`` (J or B, J): shape (B,).

    Evaluated by the batched :mod:`rfs_swarm_env.gm.divergence` functions (no loop over the
    batch); the same value as :func:`reward_divergence` row by row,
    ``reward.extinction_divergence`` for an empty row under Cauchy–Schwarz. An unbatched ``g``
    is shared by every row.
    """
    rc = config.reward
    spec = divergence_spec(rc.divergence)
    B = f.weights.shape[0]
    if g.weights.ndim == 1:
        g = GaussianMixture(
            np.broadcast_to(g.weights, (B,) + g.weights.shape),
            np.broadcast_to(g.means, (B,) + g.means.shape),
            np.broadcast_to(g.covs, (B,) + g.covs.shape),
            validate=False,
        )
    kw: dict[str, Any] = {"dims": (0, 1) if rc.dims == "position" else None}
    if spec.weight is not None:
        kw[spec.weight] = getattr(rc, spec.weight)
    if "f" not in spec.needs_mass:
        return np.asarray(spec.value(f, g, **kw), dtype=np.float64)
    value = np.full(B, float(rc.extinction_divergence))
    live = np.flatnonzero(f.weights.sum(axis=-1) > 0)
    if live.size:
        value[live] = spec.value(f[live], g[live], **kw)
    return value


def control_cost(accel: np.ndarray, weight: float, *, axis: int | None = None) -> Any:
    """``R sum ||u||^2``: the control cost of accelerations ``accel (..., 2)`` (m/s^2).

    ``axis=None``: one float over every row (the commander's cost of its group commands, or
    of all agents); ``axis=-1``: one cost per row (an agent's own cost).
    """
    if axis is None:
        return weight * float(np.sum(accel * accel))
    return weight * np.sum(accel * accel, axis=axis)


def difference_divergence(
    groups: GaussianMixture,
    labels: np.ndarray,
    states: np.ndarray,
    targets: GaussianMixture,
    d_full: float | np.ndarray,
    config: SwarmConfig,
    *,
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """``D(f, g) - D(f_{-a}, g_{-a})`` for each of ``m`` members ``a`` (the difference reward).

    ``f_{-a}``: the true groups (:func:`rfs_swarm_env.swarm.groups.moment_match` of the alive
    agents, ``groups``) without member ``a``
    (:func:`rfs_swarm_env.swarm.groups.leave_one_out_groups`); ``g_{-a}``: the formation with
    the weights of ``n - 1`` agents (``"counts"`` mode, ``n`` the groups' total count).

    Parameters
    ----------
    groups : GaussianMixture, unbatched, K components (agent counts)
        Or a batch ``(B,)`` of swarms with ``rows``.
    labels : int array, shape (m,)
        Group of each member.
    states : array, shape (m, d)
    targets : GaussianMixture
        The formation with its own weights (a batch ``(B,)`` with ``rows``: each swarm's).
    d_full : float, or array of shape (B,) with ``rows``
        ``D(f, g)`` of the whole swarm.
    config : SwarmConfig
    rows : int array, shape (m,), optional
        The swarm of each member.

    Returns
    -------
    array, shape (m,)
    """
    rc = config.reward
    if rows is None:
        n = round(float(groups.weights.sum()))
        tg, full = targets, d_full
    else:
        rows = np.asarray(rows, dtype=np.int64)
        n = np.rint(groups.weights.sum(axis=-1))[rows]
        tg = targets[rows] if targets.batch_shape else targets
        full = np.asarray(d_full, dtype=np.float64)[rows]
    f_minus = leave_one_out_groups(groups, labels, states, config.groups.cov_floor, rows=rows)
    f, g = cost_mixtures(
        f_minus,
        tg,
        component_var=rc.component_var,
        weight_mode=rc.weight_mode,
        target_mass=n - 1,
    )
    return full - reward_divergence_batch(f, g, config)


def local_divergence(
    intensity: GaussianMixture,
    own_states: np.ndarray,
    targets: GaussianMixture,
    config: SwarmConfig,
) -> np.ndarray:
    """``D(hat f_a, g_a)`` of each of ``n`` agents: its own estimate plus itself vs the formation.

    ``hat f_a``: the agent's GM-PHD intensity plus a unit component at its own state
    (covariance ``diag(s, s, 0.01, 0.01)``, ``s = reward.component_var`` or 0.01 m^2); ``g_a``:
    the formation rescaled to ``hat f_a``'s mass. An intensity's weights are expected numbers
    of agents, not groups, so the ``"counts"`` rule holds in either ``reward.weight_mode``.

    Parameters
    ----------
    intensity : GaussianMixture, batch (n,), J components (4-D)
    own_states : array, shape (n, 4)
    targets : GaussianMixture, unbatched, or a batch (n,): each agent's formation
    config : SwarmConfig

    Returns
    -------
    array, shape (n,)
    """
    rc = config.reward
    n = own_states.shape[0]
    var = rc.component_var if rc.component_var is not None else OWN_COMPONENT_VAR
    v0 = OWN_COMPONENT_VAR
    own_cov = np.broadcast_to(np.diag([var, var, v0, v0]), (n, 1, 4, 4))
    own = GaussianMixture(np.ones((n, 1)), own_states[:, None, :], own_cov, validate=False)
    f = GaussianMixture.concatenate([intensity, own])
    f, g = cost_mixtures(f, targets, component_var=rc.component_var, weight_mode="counts")
    return reward_divergence_batch(f, g, config)
