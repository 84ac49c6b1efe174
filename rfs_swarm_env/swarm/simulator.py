"""The swarm simulator: one core for the Gymnasium env, the PettingZoo env and vector envs.

:class:`SwarmSimulator` knows nothing of gymnasium or pettingzoo. It holds the swarm in arrays of
a fixed capacity (``config.max_agents`` agent ids per episode) with an alive mask; **an agent's id
is its array slot and is never reused** within an episode (a newborn takes the next unused id).

One :meth:`SwarmSimulator.step` (time ``t -> t + dt``), in order:

1. **Control**: each alive agent applies the acceleration of its group (``group_accel (K, 2)``,
   the commander's command, as in the paper), the covariance-steering law of its group
   (``group_command (K, 4)``: acceleration and feedback gains around the group's broadcast
   mean, :mod:`rfs_swarm_env.swarm.steering`) or its own acceleration (``agent_accel``, PettingZoo),
   in m/s^2.
2. **Motion**: double integrator with bounds, actuation noise and walls
   (:mod:`rfs_swarm_env.swarm.dynamics`).
3. **Death**: each alive agent survives with probability ``p_s`` (``survival.survival_prob``).
4. **Birth**: ``Poisson(birth.rate)`` newborns drawn from the birth intensity; each takes the next
   id (births beyond the capacity are dropped and counted) and joins the nearest group
   (Mahalanobis distance to the commander's current group statistics).
5. **Sensing and observers**: the global sensor feeds the central GM-PHD filter; every agent's
   sensor feeds its own GM-PHD filter (one batched update over all alive observers, with
   range-limited detection probability and measurement-driven birth). Both run the fused
   compiled scan :func:`fused_phd_step` (equivalent to :mod:`rfs_swarm_env.gm.phd`'s
   predict → update → reduce, tested against it). The central filter starts from the known
   initial swarm (one component per group) and uses the true birth intensity; a per-agent filter
   starts empty, takes every measurement of its first scan as a possible target and afterwards
   births ``observer.adaptive_birth_rate`` new targets per scan from unexplained measurements.
6. **Groups**: the ground-truth group mixture (weights = agent counts, means, covariances) from
   the agents; the commander's estimate from the central filter's intensity (each PHD component
   assigned to the nearest group by Mahalanobis distance, then moment-matched), or the truth when
   the central filter is off. With ``groups.reassign`` every agent is re-assigned to the nearest
   group of the commander's estimate (the paper's rule). Under covariance steering the
   commander's statistics are the groups' *cores*: members (agents, or PHD components) farther
   than the group's join radius (:func:`rfs_swarm_env.swarm.steering.join_radii`) from its predicted
   mean are stragglers and are left out, so that one newborn far away does not make the
   commander contract the whole group. The reward's ground-truth groups always hold every
   agent.
7. **Reward** ``r = -scale * D(f, g) - R sum ||u||^2`` with ``f`` the true (default) or estimated
   group mixture and ``g`` the formation at ``t + dt``; termination when no agent is alive.

The random generator passed to :meth:`reset` is the only source of randomness (stored and used
by every later step), so equal seeds give bit-identical trajectories.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfs_swarm_env._kernels.world import (
    divergence_terms,
    group_moments,
    phd_step,
    phd_step_serial,
)
from rfs_swarm_env.gm.mixture import GaussianMixture, log_overlap
from rfs_swarm_env.swarm.config import SwarmConfig, expected_neighbours
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator
from rfs_swarm_env.swarm.formation import as_formation, make_formation
from rfs_swarm_env.swarm.sensing import agent_scan, global_scan
from rfs_swarm_env.swarm.steering import feedback_accelerations, join_radii

__all__ = [
    "StepResult",
    "SwarmSimulator",
    "assign_groups",
    "leave_one_out_groups",
    "moment_match",
    "real_array",
    "reward_divergence",
    "reward_divergence_batch",
]

_POS = (0, 1)
PARALLEL_MIN_OBSERVERS: int | None = None
"""Batches of at least this many observers use the threaded GM-PHD kernel (None: never).

Threads pay off only on an otherwise idle multi-core machine; on a shared 2-core machine the
serial kernel was faster (N = 100 per-agent observers: 7.4 ms vs 15 ms per env step)."""


def real_array(name: str, value: object) -> np.ndarray:
    """``value`` as a float64 array; ``TypeError`` for a non-real dtype.

    Complex numbers would lose their imaginary part silently (numpy only warns), strings,
    dates and arbitrary objects are not accelerations: only bool, integer and real
    floating-point input (or sequences of Python numbers) is accepted.
    """
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        if arr.dtype.kind == "O":
            try:
                return np.asarray(arr.astype(np.float64))
            except (TypeError, ValueError):
                pass
        raise TypeError(f"{name} must be real-valued (int or float), got dtype {arr.dtype}")
    return np.asarray(arr, dtype=np.float64)


# --------------------------------------------------------------------------- group statistics
def assign_groups(
    positions: np.ndarray,
    group_means: np.ndarray,
    group_covs: np.ndarray,
    *,
    eligible: np.ndarray | None = None,
    assignment_var: float | None = None,
    rule: str = "likelihood",
) -> np.ndarray:
    """Nearest group on position, by likelihood (default) or by Mahalanobis distance.

    .. math::  k^*(p) = \\arg\\min_k (p - m_k)^T P_k^{-1} (p - m_k) + \\ln\\det P_k
               \\quad\\text{(likelihood; the paper's Mahalanobis rule drops } \\ln\\det P_k)

    Parameters
    ----------
    positions : array, shape (n, 2)
    group_means : array, shape (K, >= 2)
        Group means (the first two entries are the position).
    group_covs : array, shape (K, >= 2, >= 2)
        Group covariances (the position block is used).
    eligible : bool array, shape (K,), optional
        Groups that may receive agents (default all; all if none is eligible).
    assignment_var : float, optional
        Use ``assignment_var * I`` for every ``P_k`` (nearest mean; both rules agree).
    rule : {"likelihood", "mahalanobis"}
        See :class:`~rfs_swarm_env.swarm.config.GroupConfig`.

    Returns
    -------
    labels : int array, shape (n,)
    """
    p = np.asarray(positions, dtype=np.float64)
    mu = np.asarray(group_means, dtype=np.float64)[:, :2]
    k = mu.shape[0]
    diff = p[:, None, :] - mu[None, :, :]  # (n, K, 2)
    if assignment_var is not None:
        d2 = np.einsum("nkd,nkd->nk", diff, diff) / assignment_var
    else:
        P = np.asarray(group_covs, dtype=np.float64)[:, :2, :2]
        a, b, c = P[:, 0, 0], P[:, 0, 1], P[:, 1, 1]
        det = a * c - b * b
        dx, dy = diff[..., 0], diff[..., 1]
        d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
        if rule == "likelihood":
            d2 = d2 + np.log(det)[None, :]
        elif rule != "mahalanobis":
            raise ValueError(f"rule must be 'likelihood' or 'mahalanobis', got {rule!r}")
    if eligible is not None and np.any(eligible) and not np.all(eligible):
        d2 = np.where(np.asarray(eligible)[None, :], d2, np.inf)
    if k == 1 or p.shape[0] == 0:
        return np.zeros(p.shape[0], dtype=np.int64)
    return np.argmin(d2, axis=1).astype(np.int64)


def assign_by_likelihood(
    means: np.ndarray,
    covs: np.ndarray,
    group_means: np.ndarray,
    group_covs: np.ndarray,
    *,
    eligible: np.ndarray | None = None,
) -> np.ndarray:
    """Group of highest likelihood for Gaussian components (used for the PHD's components).

    .. math::  k^*(i) = \\arg\\max_k \\ln \\mathcal N(m_i; \\mu_k, \\Sigma_k + P_i)

    Parameters
    ----------
    means : array, shape (n, d)
    covs : array, shape (n, d, d)
    group_means : array, shape (K, d)
    group_covs : array, shape (K, d, d)
    eligible : bool array, shape (K,), optional
        Groups that may receive components (default all; all if none is eligible).

    Returns
    -------
    labels : int array, shape (n,)
    """
    if means.shape[0] == 0 or group_means.shape[0] == 1:
        return np.zeros(means.shape[0], dtype=np.int64)
    ll = log_overlap(means, covs, group_means, group_covs)  # (n, K)
    if eligible is not None and np.any(eligible) and not np.all(eligible):
        ll = np.where(np.asarray(eligible)[None, :], ll, -np.inf)
    return np.argmax(ll, axis=1).astype(np.int64)


def moment_match(
    labels: np.ndarray,
    means: np.ndarray,
    n_groups: int,
    *,
    weights: np.ndarray | None = None,
    covs: np.ndarray | None = None,
    floor: float = 1e-3,
    fallback_means: np.ndarray | None = None,
    fallback_covs: np.ndarray | None = None,
) -> GaussianMixture:
    """Moment-matched Gaussian per group of points or components.

    For group ``k`` with members ``i`` (weights ``w_i``, means ``m_i``, covariances ``P_i``, zero
    for points):

    .. math::  W_k = \\sum_i w_i,\\quad \\mu_k = \\frac{1}{W_k}\\sum_i w_i m_i,\\quad
               \\Sigma_k = \\frac{1}{W_k}\\sum_i w_i (P_i + (m_i - \\mu_k)(m_i - \\mu_k)^T)
               + \\epsilon I

    (``epsilon = floor``). A group with ``W_k = 0`` keeps ``fallback_means`` / ``fallback_covs``
    (or zero mean, ``epsilon I``) with weight 0.

    Parameters
    ----------
    labels : int array, shape (n,)
    means : array, shape (n, d)
    n_groups : int
    weights : array, shape (n,), optional
        Default 1 (agent counts).
    covs : array, shape (n, d, d), optional

    Returns
    -------
    GaussianMixture, K components of dimension d.
    """
    x = np.ascontiguousarray(means, dtype=np.float64)
    n, d = x.shape
    w = np.ones(n) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    lab = np.ascontiguousarray(labels, dtype=np.int64)
    if lab.shape != (n,) or w.shape != (n,):
        raise ValueError("labels and weights must have shape (n,)")
    if n and (lab.min() < 0 or lab.max() >= n_groups):
        raise ValueError(f"labels must lie in [0, {n_groups})")
    use_covs = covs is not None
    C = np.ascontiguousarray(covs, dtype=np.float64) if use_covs else np.zeros((1, d, d))
    fm = np.zeros((n_groups, d)) if fallback_means is None else fallback_means
    fc = (
        np.broadcast_to(floor * np.eye(d), (n_groups, d, d))
        if fallback_covs is None
        else fallback_covs
    )
    W, mu, cov = group_moments(
        lab,
        x,
        n_groups,
        w,
        C,
        use_covs,
        float(floor),
        np.ascontiguousarray(fm, dtype=np.float64),
        np.ascontiguousarray(fc, dtype=np.float64),
    )
    return GaussianMixture(W, mu, cov, validate=False)


def leave_one_out_groups(
    groups: GaussianMixture, labels: np.ndarray, points: np.ndarray, floor: float = 1e-3
) -> GaussianMixture:
    r"""The moment-matched groups without one member, for each of ``m`` members at once.

    ``groups`` must be :func:`moment_match` of unit-weight points (agent counts) with
    ``floor``; removing member ``a`` (group ``k = labels[a]``, point ``x_a``) changes only
    component ``k``, by the leave-one-out downdate of its moments:

    .. math::  W' = W_k - 1,\quad \mu' = \mu_k - \frac{x_a - \mu_k}{W'},\quad
               \Sigma' = \frac{1}{W'}\Big[W_k (\Sigma_k - \epsilon I)
               - \frac{W_k}{W'} (x_a - \mu_k)(x_a - \mu_k)^T\Big] + \epsilon I

    (``epsilon = floor``). A member alone in its group leaves the component with weight 0 and
    its mean and covariance unchanged (:func:`moment_match`'s fallback).

    Parameters
    ----------
    groups : GaussianMixture, unbatched, K components of dimension d
    labels : int array, shape (m,)
        Group of each removed member.
    points : array, shape (m, d)
        State of each removed member.
    floor : float
        The ``floor`` that ``groups`` was moment-matched with.

    Returns
    -------
    GaussianMixture, batch (m,), K components: row ``a`` is the groups without member ``a``.
    """
    lab = np.asarray(labels, dtype=np.int64)
    x = np.asarray(points, dtype=np.float64)
    m = lab.size
    d = groups.means.shape[1]
    if x.shape != (m, d):
        raise ValueError(f"points must have shape ({m}, {d}), got {x.shape}")
    W = groups.weights[lab]
    W1 = W - 1.0
    alone = W1 <= 0.5  # integer counts: alone in the group
    safe = np.where(alone, 1.0, W1)
    mu = groups.means[lab]
    dx = x - mu
    eye = floor * np.eye(d)
    scatter = W[:, None, None] * (groups.covs[lab] - eye) - (W / safe)[:, None, None] * (
        dx[:, :, None] * dx[:, None, :]
    )
    cov1 = scatter / safe[:, None, None] + eye
    cov1 = 0.5 * (cov1 + np.swapaxes(cov1, -1, -2))
    mu1 = mu - dx / safe[:, None]
    mu1[alone] = mu[alone]
    cov1[alone] = groups.covs[lab[alone]]
    rows = np.arange(m)
    w = np.repeat(groups.weights[None], m, axis=0)
    means = np.repeat(groups.means[None], m, axis=0)
    covs = np.repeat(groups.covs[None], m, axis=0)
    w[rows, lab] = np.maximum(W1, 0.0)
    means[rows, lab] = mu1
    covs[rows, lab] = cov1
    return GaussianMixture(w, means, covs, validate=False)


def reward_divergence_batch(
    f: GaussianMixture, g: GaussianMixture, config: SwarmConfig
) -> np.ndarray:
    """:func:`reward_divergence` of a batch ``f`` (B, K) against ``g`` (J or B, J): shape (B,).

    Evaluated by the batched :mod:`rfs_swarm_env.gm.divergence` functions (no loop over the batch);
    the same value as :func:`reward_divergence` row by row, ``reward.extinction_divergence``
    for an empty row under Cauchy–Schwarz. An unbatched ``g`` is shared by every row.
    """
    from rfs_swarm_env.gm.divergence import divergence

    rc = config.reward
    f = _with_position_var(f, rc.component_var)
    g = _with_position_var(g, rc.component_var)
    B = f.weights.shape[0]
    if g.weights.ndim == 1:
        g = GaussianMixture(
            np.broadcast_to(g.weights, (B,) + g.weights.shape),
            np.broadcast_to(g.means, (B,) + g.means.shape),
            np.broadcast_to(g.covs, (B,) + g.covs.shape),
            validate=False,
        )
    kw: dict[str, Any] = {"dims": (0, 1) if rc.dims == "position" else None}
    if rc.divergence == "l2_quadratic":
        kw["quadratic_weight"] = rc.quadratic_weight
    elif rc.divergence == "l2_softmin":
        kw["attraction_weight"] = rc.attraction_weight
    if rc.divergence != "cauchy_schwarz":
        return np.asarray(divergence(rc.divergence, f, g, **kw), dtype=np.float64)
    value = np.full(B, float(rc.extinction_divergence))
    live = np.flatnonzero(f.weights.sum(axis=-1) > 0)
    if live.size:
        value[live] = divergence(rc.divergence, f[live], g[live], **kw)
    return value


def reward_divergence(f: GaussianMixture, g: GaussianMixture, config: SwarmConfig) -> float:
    """The reward's divergence ``D(f, g)`` (``config.reward``: name, dims, component_var).

    Same value as :func:`rfs_swarm_env.gm.divergence.divergence` on the (position marginals of the)
    mixtures, computed by one compiled pass over the component pairs
    (:func:`rfs_swarm_env._kernels.world.divergence_terms`). With an empty swarm the L2 family
    gives ``<g, g>`` and Cauchy–Schwarz gives ``reward.extinction_divergence``.
    """
    rc = config.reward
    f = _with_position_var(f, rc.component_var)
    g = _with_position_var(g, rc.component_var)
    if rc.dims == "position":
        fm, fP = f.means[:, :2], f.covs[:, :2, :2]
        gm, gP = g.means[:, :2], g.covs[:, :2, :2]
    else:
        fm, fP, gm, gP = f.means, f.covs, g.means, g.covs
    lff, lfg, lgg, quad, soft, ok = divergence_terms(
        np.ascontiguousarray(f.weights),
        np.ascontiguousarray(fm),
        np.ascontiguousarray(fP),
        np.ascontiguousarray(g.weights),
        np.ascontiguousarray(gm),
        np.ascontiguousarray(gP),
    )
    if not ok:
        raise ValueError("a pair covariance of the reward's divergence is not positive definite")
    if rc.divergence == "cauchy_schwarz":
        if lff == -np.inf:
            return float(rc.extinction_divergence)
        return max(0.5 * (lff + lgg) - lfg, 0.0)
    value = np.exp(lff) - 2.0 * np.exp(lfg) + np.exp(lgg)
    if rc.divergence == "l2_quadratic":
        value += rc.quadratic_weight * quad
    elif rc.divergence == "l2_softmin":
        value += rc.attraction_weight * soft
    return float(value)


def fused_phd_step(
    model: Any,
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray,
    *,
    newborn: GaussianMixture | None = None,
    sensors: np.ndarray | None = None,
    sensing_range: float = np.inf,
    clutter_intensity: float | None = None,
    gate: float = 50.0,
) -> tuple[GaussianMixture, np.ndarray]:
    """One GM-PHD scan (predict, update, prune, merge, cap) for ``B`` observers, compiled.

    Equivalent (up to the gate) to ``phd.predict`` → append ``phd.predict_newborn(newborn)`` →
    ``phd.update_and_reduce(..., detection_prob=phd.detection_prob_in_range(...),
    newborn=..., return_unexplained=True)`` for the planar constant-velocity
    :class:`~rfs_swarm_env.gm.phd.PHDModel` (``H = [I 0]``), fused into one parallel kernel
    (:func:`rfs_swarm_env._kernels.world.phd_step`). Pairs whose squared Mahalanobis innovation
    exceeds ``gate`` (default 50: relative contribution ``< e^-25``) are skipped.

    Parameters
    ----------
    model : PHDModel
        Supplies F, Q, R, p_S, peak p_D, kappa, static birth, thresholds, ``max_components``.
    intensity : GaussianMixture, batch (B,), J components
        Posteriors of the last scan.
    measurements : array, shape (B, M, 2); mask : bool array, shape (B, M)
    newborn : GaussianMixture, batch (B,), optional
        Measurement-driven birth components of the last scan (no survival, no missed term).
    sensors : array, shape (B, 2), optional
        Observer positions for the range-limited detection probability (``sensing_range``).
    clutter_intensity : float, optional
        kappa (default ``model.clutter_intensity``).

    Returns
    -------
    posterior : GaussianMixture, batch (B,), ``model.max_components`` slots (sorted, padded)
    unexplained : array, shape (B, M)
    """
    B = intensity.weights.shape[0]
    parts_w = [intensity.weights]
    parts_m = [intensity.means]
    parts_P = [intensity.covs]
    kinds = [np.zeros(intensity.weights.shape, dtype=np.int64)]
    if newborn is not None and newborn.n_components:
        parts_w.append(newborn.weights)
        parts_m.append(newborn.means)
        parts_P.append(newborn.covs)
        kinds.append(np.ones(newborn.weights.shape, dtype=np.int64))
    birth = model.birth
    if birth.n_components:
        jb = birth.n_components
        parts_w.append(np.broadcast_to(birth.weights, (B, jb)))
        parts_m.append(np.broadcast_to(birth.means, (B, jb, 4)))
        parts_P.append(np.broadcast_to(birth.covs, (B, jb, 4, 4)))
        kinds.append(np.full((B, jb), 2, dtype=np.int64))
    w = np.ascontiguousarray(np.concatenate(parts_w, axis=1))
    m = np.ascontiguousarray(np.concatenate(parts_m, axis=1))
    P = np.ascontiguousarray(np.concatenate(parts_P, axis=1))
    kind = np.ascontiguousarray(np.concatenate(kinds, axis=1))
    n_src = np.full(B, w.shape[1], dtype=np.int64)
    Z = np.ascontiguousarray(measurements, dtype=np.float64)
    mk = np.ascontiguousarray(mask, dtype=np.bool_)
    if Z.shape[:2] != mk.shape or Z.ndim != 3 or Z.shape[0] != B:
        raise ValueError(f"measurements {Z.shape} and mask {mk.shape} do not match B = {B}")
    s = np.zeros((B, 2)) if sensors is None else np.ascontiguousarray(sensors, dtype=np.float64)
    kappa = model.clutter_intensity if clutter_intensity is None else clutter_intensity
    jmax = model.max_components
    out_w = np.empty((B, jmax))
    out_m = np.empty((B, jmax, 4))
    out_P = np.empty((B, jmax, 4, 4))
    out_u = np.zeros(Z.shape[:2])
    ok = np.ones(B, dtype=np.bool_)
    rng2 = float(sensing_range) ** 2 if np.isfinite(sensing_range) else np.inf
    threaded = PARALLEL_MIN_OBSERVERS is not None and B >= PARALLEL_MIN_OBSERVERS
    kernel = phd_step if threaded else phd_step_serial
    kernel(
        w,
        m,
        P,
        n_src,
        kind,
        np.ascontiguousarray(model.F),
        np.ascontiguousarray(model.Q),
        float(model.survival_prob),
        float(model.detection_prob),
        rng2,
        s,
        np.ascontiguousarray(model.R),
        Z,
        mk,
        np.full(B, float(kappa)),
        float(model.prune_threshold),
        float(model.merge_threshold),
        float(gate),
        jmax,
        out_w,
        out_m,
        out_P,
        out_u,
        ok,
    )
    if not np.all(ok):
        raise ValueError(f"a covariance is not positive definite (observers {np.flatnonzero(~ok)})")
    return GaussianMixture(out_w, out_m, out_P, validate=False), out_u


def _compact(mix: GaussianMixture, threshold: float) -> GaussianMixture:
    """Drop components with ``w <= threshold`` of a batch (B, J) and repack to the longest row.

    Used on measurement-driven birth components: one per measurement, most of them explained by
    existing components and with negligible weight.
    """
    keep = mix.weights > threshold
    counts = keep.sum(axis=1)
    width = int(counts.max(initial=0))
    b, _ = mix.weights.shape
    d = mix.dim
    w = np.zeros((b, width))
    m = np.zeros((b, width, d))
    P = np.broadcast_to(np.eye(d), (b, width, d, d)).copy()
    rows, cols = np.nonzero(keep)
    slot = np.arange(rows.size) - (np.cumsum(counts) - counts)[rows]
    w[rows, slot] = mix.weights[rows, cols]
    m[rows, slot] = mix.means[rows, cols]
    P[rows, slot] = mix.covs[rows, cols]
    return GaussianMixture(w, m, P, validate=False)


def _with_position_var(mix: GaussianMixture, var: float | None) -> GaussianMixture:
    if var is None:
        return mix
    covs = mix.covs.copy()
    covs[..., :2, :2] = var * np.eye(2)
    covs[..., :2, 2:] = 0.0
    covs[..., 2:, :2] = 0.0
    return GaussianMixture(mix.weights, mix.means, covs, validate=False)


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
class SwarmSimulator:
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
    central_intensity : GaussianMixture or None
        Central GM-PHD posterior (J components, 4-D), or None.
    agent_intensity : GaussianMixture or None
        Per-agent GM-PHD posteriors, batch (capacity,) indexed by agent id (rows of dead or
        unborn ids have zero weight), or None.
    last_global_scan, last_agent_scan : Scan or None
        The latest scans (agent scan rows follow :meth:`alive_ids` of that step).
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
        self._birth_mix = self._birth_intensity()
        self._central_model = None
        self._agent_model = None
        self._rng: np.random.Generator | None = None
        self._pending_agent_birth: GaussianMixture | None = None
        self._pending_rows: np.ndarray | None = None
        self._last_command: np.ndarray | None = None
        self._central_labels: np.ndarray | None = None
        self.group_radii = np.full(self.n_groups, config.steering.join_radius)
        if config.observer.per_agent:
            _warn_neighbours(config)

    # ------------------------------------------------------------------ construction helpers
    def _birth_intensity(self) -> GaussianMixture:
        b = self.config.birth
        means = np.asarray(b.means, dtype=np.float64)
        n = means.shape[0]
        cov = np.diag([b.position_std**2] * 2 + [b.velocity_std**2] * 2)
        return GaussianMixture(
            np.full(n, b.active_rate / n), means, np.broadcast_to(cov, (n, 4, 4)).copy()
        )

    def _initial_mixture(self) -> GaussianMixture:
        ini = self.config.initial
        means = np.asarray(ini.means, dtype=np.float64)
        k = means.shape[0]
        # a tiny variance keeps the covariance positive definite when a std is zero
        var = [max(ini.position_std**2, 1e-6)] * 2 + [max(ini.velocity_std**2, 1e-6)] * 2
        cov = np.broadcast_to(np.diag(var), (k, 4, 4)).copy()
        return GaussianMixture(np.full(k, ini.n_agents / k), means, cov)

    def _models(self) -> None:
        from rfs_swarm_env.gm.phd import PHDModel

        cfg, obs, sen = self.config, self.config.observer, self.config.sensing
        ps = cfg.survival.active_prob
        if obs.central and self._central_model is None:
            area = (cfg.dynamics.arena[1] - cfg.dynamics.arena[0]) * (
                cfg.dynamics.arena[3] - cfg.dynamics.arena[2]
            )
            birth = self._birth_mix if cfg.birth.active_rate > 0 else None
            self._central_model = PHDModel.constant_velocity(
                cfg.dt,
                obs.sigma_accel,
                sen.global_noise_std,
                ps,
                sen.global_detection_prob,
                sen.global_clutter_rate / area,
                birth,
                prune_threshold=obs.prune_threshold,
                merge_threshold=obs.merge_threshold,
                max_components=obs.max_components,
                extract_threshold=obs.extract_threshold,
            )
        if obs.per_agent and self._agent_model is None:
            kappa = sen.clutter_rate / (np.pi * sen.sensing_range**2)
            common = {
                "prune_threshold": obs.prune_threshold,
                "merge_threshold": obs.merge_threshold,
                "max_components": obs.per_agent_max_components,
                "extract_threshold": obs.extract_threshold,
                "adaptive_birth": True,
                "adaptive_birth_velocity_std": obs.birth_velocity_std,
            }
            self._agent_model = PHDModel.constant_velocity(
                cfg.dt,
                obs.sigma_accel,
                sen.noise_std,
                ps,
                sen.detection_prob,
                kappa,
                None,
                adaptive_birth_rate=obs.adaptive_birth_rate,
                **common,
            )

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

    @property
    def n_alive(self) -> int:
        """Number of alive agents."""
        self.require_reset("n_alive")
        return int(np.count_nonzero(self.alive))

    def alive_ids(self) -> np.ndarray:
        """Ids of the alive agents, increasing, shape (n_alive,)."""
        self.require_reset("alive_ids()")
        return np.flatnonzero(self.alive)

    def positions(self) -> np.ndarray:
        """Positions of the alive agents (order of :meth:`alive_ids`), shape (n_alive, 2), m."""
        self.require_reset("positions()")
        return self.states[self.alive, :2]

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

    def reward_targets(self) -> GaussianMixture:
        """The formation at the current time with the weights the reward uses (4-D)."""
        self.require_reset("reward_targets()")
        g = self.targets
        if self.config.reward.weight_mode == "counts":
            n = self.n_alive if self.n_alive > 0 else self.config.n_agents
            total = float(g.weights.sum())
            g = GaussianMixture(g.weights * (max(n, 1) / total), g.means, g.covs, validate=False)
        return g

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
        options = dict(options or {})
        unknown = set(options) - {"targets", "initial_states", "initial_swarm", "n_agents"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        self._rng = rng
        cfg = self.config
        cap, k = self.capacity, self.n_groups
        self.states = np.zeros((cap, 4))
        self.alive = np.zeros(cap, dtype=bool)
        self.groups = np.full(cap, -1, dtype=np.int64)
        self.born_step = np.full(cap, -1, dtype=np.int64)
        self.death_step = np.full(cap, -1, dtype=np.int64)
        self.time = 0.0
        self.step_count = 0
        self.births_dropped_total = 0

        # formation
        if "targets" in options and options["targets"] is not None:
            self.formation = as_formation(options["targets"], config=cfg.formation, rng=rng)
        else:
            self.formation = make_formation(cfg.formation, rng)
        self.targets = self.formation.at(0.0)

        # initial swarm
        prior = self._initial_mixture()
        if options.get("initial_states") is not None:
            x0 = np.asarray(options["initial_states"], dtype=np.float64)
            if x0.ndim != 2 or x0.shape[1] not in (2, 4):
                raise ValueError(f"initial_states must have shape (n, 2) or (n, 4), got {x0.shape}")
            if not np.all(np.isfinite(x0)):
                raise ValueError("initial_states must be finite")
            if x0.shape[1] == 2:
                x0 = np.concatenate([x0, np.zeros_like(x0)], axis=1)
        else:
            if options.get("initial_swarm") is not None:
                prior = self._as_prior(options["initial_swarm"])
            n0 = options.get("n_agents", cfg.n_agents)
            if isinstance(n0, bool) or not isinstance(n0, (int, np.integer)) or n0 < 0:
                raise ValueError(f"n_agents must be a non-negative integer, got {n0!r}")
            x0 = self._draw(prior, int(n0))
        n0 = x0.shape[0]
        if n0 > cap:
            raise ValueError(f"{n0} initial agents exceed the capacity {cap} (config.capacity)")
        x0 = self._inside(x0)
        self.states[:n0] = x0
        self.alive[:n0] = True
        self.born_step[:n0] = 0
        self.n_ids = n0
        labels = assign_groups(
            x0[:, :2],
            prior.means,
            prior.covs,
            assignment_var=cfg.groups.assignment_var,
            rule=cfg.groups.rule,
        )
        self.groups[:n0] = labels
        self._prior = prior
        self.group_truth = self._truth_groups(prior.means, prior.covs)
        self.group_estimate = self.group_truth
        if self.gates_stragglers:
            self.group_radii = self._join_radii(self.group_truth)
            self.group_estimate = self._truth_groups(
                prior.means, prior.covs, prior.means, self.group_radii
            )

        # observers
        self._models()
        self.central_intensity = None
        self._central_labels = None
        self.agent_intensity = None
        self.last_global_scan = None
        self.last_agent_scan = None
        self._pending_agent_birth = None
        self._pending_rows = None
        if cfg.observer.central:
            self.central_intensity = self._central_prior(prior, n0)
            self.group_estimate = self._estimate_groups(self.group_truth, predict=False)
        if cfg.observer.per_agent:
            jmax = cfg.observer.per_agent_max_components
            self.agent_intensity = GaussianMixture(
                np.zeros((cap, jmax)),
                np.zeros((cap, jmax, 4)),
                np.broadcast_to(np.eye(4), (cap, jmax, 4, 4)).copy(),
                validate=False,
            )
            self._agent_observe(initial=True)
        self._last_accel = np.zeros((k, 2))
        self._last_command = None
        info = self._info(0, 0, np.zeros(0, np.int64), np.zeros(0, np.int64), 0, 0.0)
        return info

    def _as_prior(self, mix: object) -> GaussianMixture:
        if not isinstance(mix, GaussianMixture) or mix.batch_shape:
            raise TypeError("initial_swarm must be an unbatched GaussianMixture")
        if mix.n_components != self.n_groups:
            raise ValueError(
                f"initial_swarm has {mix.n_components} components, expected n_groups = "
                f"{self.n_groups}"
            )
        if mix.dim == 2:
            k = mix.n_components
            means = np.concatenate([mix.means, np.zeros((k, 2))], axis=1)
            covs = np.zeros((k, 4, 4))
            covs[:, :2, :2] = mix.covs
            covs[:, 2:, 2:] = max(self.config.initial.velocity_std**2, 1e-6) * np.eye(2)
            mix = GaussianMixture(mix.weights, means, covs)
        elif mix.dim != 4:
            raise ValueError(f"initial_swarm must be 2-D or 4-D, got dimension {mix.dim}")
        return mix

    def _draw(self, prior: GaussianMixture, n: int) -> np.ndarray:
        """``n`` agents split as evenly as possible over the prior's components."""
        k = prior.n_components
        comp = np.repeat(np.arange(k), [n // k + (1 if i < n % k else 0) for i in range(k)])
        L = np.linalg.cholesky(prior.covs)
        z = self.rng.standard_normal((n, 4))
        return prior.means[comp] + np.einsum("nij,nj->ni", L[comp], z)

    def _inside(self, x: np.ndarray) -> np.ndarray:
        """Clip positions into the arena and speeds to the bound (initial states, newborns)."""
        x = x.copy()
        a = self.config.dynamics.arena
        np.clip(x[:, 0], a[0], a[1], out=x[:, 0])
        np.clip(x[:, 1], a[2], a[3], out=x[:, 1])
        self.dynamics.limit_speed(x)
        return x

    def _central_prior(self, prior: GaussianMixture, n0: int) -> GaussianMixture:
        jmax = self.config.observer.max_components
        mass = float(prior.weights.sum())
        w = prior.weights * (n0 / mass) if mass > 0 else prior.weights
        return GaussianMixture(w, prior.means, prior.covs, validate=False).pad(max(jmax, 1))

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
            1/s): each agent applies the feedback law of :mod:`rfs_swarm_env.swarm.steering` around
            its group's mean in :attr:`group_estimate` (the commander's broadcast). ``u`` is
            clipped to ``max_accel``, the gains to ``[0, steering.kp_max]`` and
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

        # motion
        if ids.size:
            self.states[ids] = self.dynamics.step(self.states[ids], u, rng)

        # death
        ps = cfg.survival.active_prob
        dead_ids = np.zeros(0, dtype=np.int64)
        if ps < 1.0 and ids.size:
            dies = rng.random(ids.size) >= ps
            dead_ids = ids[dies]
            self.alive[dead_ids] = False
            self.death_step[dead_ids] = self.step_count + 1

        # birth
        born_ids, dropped = self._births()
        self.time = (self.step_count + 1) * cfg.dt
        self.step_count += 1
        self.targets = self.formation.at(self.time)

        # observers
        if cfg.observer.central:
            self._central_observe()
        if cfg.observer.per_agent:
            self._agent_observe(initial=False)

        # groups
        previous = self.group_estimate
        self.group_truth = self._truth_groups(previous.means, previous.covs)
        if cfg.observer.central:
            self.group_estimate = self._estimate_groups(previous)
        else:
            self.group_estimate = self._commander_truth(previous)
        if cfg.groups.reassign and self.n_alive:
            alive = self.alive_ids()
            est = self.group_estimate
            self.groups[alive] = assign_groups(
                self.states[alive, :2],
                est.means,
                est.covs,
                eligible=est.weights >= 0.5,
                assignment_var=cfg.groups.assignment_var,
                rule=cfg.groups.rule,
            )
            self.group_truth = self._truth_groups(previous.means, previous.covs)
            if not cfg.observer.central:
                self.group_estimate = self._commander_truth(previous)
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
        amax = cfg.max_accel
        given = sum(x is not None for x in (group_accel, agent_accel, group_command))
        if given != 1:
            raise ValueError(
                "give exactly one of group_accel (K, 2), group_command (K, 4) or agent_accel"
            )
        if group_command is not None:
            c = real_array("group_command", group_command)
            if c.shape != (self.n_groups, 4):
                raise ValueError(
                    f"group_command must have shape ({self.n_groups}, 4), got {c.shape}"
                )
            if not np.all(np.isfinite(c)):
                raise ValueError("group_command must be finite (found NaN or inf)")
            st = cfg.steering
            c = np.column_stack(
                [
                    np.clip(c[:, :2], -amax, amax),
                    np.clip(c[:, 2], 0.0, st.kp_max),
                    np.clip(c[:, 3], 0.0, st.kv_max),
                ]
            )
            self._last_accel = c[:, :2]
            self._last_command = c
            cost = cfg.reward.control_cost * float(np.sum(c[:, :2] ** 2))
            a = feedback_accelerations(
                self.states[ids],
                self.groups[ids],
                self.group_estimate.means,
                c,
                join_radius=self.group_radii,
                max_accel=amax,
            )
            return a, cost
        if group_accel is not None:
            a = real_array("group_accel", group_accel)
            if a.shape != (self.n_groups, 2):
                raise ValueError(f"group_accel must have shape ({self.n_groups}, 2), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError("group_accel must be finite (found NaN or inf)")
            a = np.clip(a, -amax, amax)
            self._last_accel = a
            self._last_command = np.column_stack([a, np.zeros((self.n_groups, 2))])
            cost = cfg.reward.control_cost * float(np.sum(a * a))
            return a[self.groups[ids]], cost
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
        self._last_accel = np.zeros((self.n_groups, 2))
        self._last_command = None
        cost = cfg.reward.control_cost * float(np.sum(rows * rows))
        return rows, cost

    def _births(self) -> tuple[np.ndarray, int]:
        rate = self.config.birth.active_rate
        if rate <= 0:
            return np.zeros(0, dtype=np.int64), 0
        rng = self.rng
        n = int(rng.poisson(rate))
        room = self.capacity - self.n_ids
        take = min(n, room)
        dropped = n - take
        if take == 0:
            return np.zeros(0, dtype=np.int64), dropped
        x = self._inside(self._birth_mix.sample(rng, take))
        new = np.arange(self.n_ids, self.n_ids + take)
        self.n_ids += take
        self.states[new] = x
        self.alive[new] = True
        self.born_step[new] = self.step_count + 1
        est = self.group_estimate
        self.groups[new] = assign_groups(
            x[:, :2],
            est.means,
            est.covs,
            eligible=est.weights >= 0.5,
            assignment_var=self.config.groups.assignment_var,
            rule=self.config.groups.rule,
        )
        return new, dropped

    # ------------------------------------------------------------------ groups
    @property
    def gates_stragglers(self) -> bool:
        """Whether the commander's group statistics leave stragglers out (covariance steering
        with a finite ``steering.join_radius``)."""
        st = self.config.steering
        return st.mode == "mean_covariance" and bool(np.isfinite(st.join_radius))

    def _predicted(self, previous: GaussianMixture) -> tuple[np.ndarray, np.ndarray]:
        """The previous group statistics through the dynamics and the last mean command:
        ``mu <- A mu + B u``, ``Sigma <- A Sigma A^T``."""
        A, B = self.dynamics.matrices
        return previous.means @ A.T + self._last_accel @ B.T, A @ previous.covs @ A.T

    def _join_radii(self, groups: GaussianMixture) -> np.ndarray:
        """Join radii (:func:`.steering.join_radii`) from the spread of the *whole*
        groups, shape (K,). (The core's own spread would shrink the radius step by step: a
        distribution cut at ``2 sigma`` has a smaller ``sigma``.)"""
        st = self.config.steering
        return join_radii(groups.covs, st.join_radius, st.join_sigmas)

    def _core(
        self, positions: np.ndarray, labels: np.ndarray, centres: np.ndarray, radii: np.ndarray
    ) -> np.ndarray:
        """1.0 for members within their group's join radius of its ``centres``, else 0."""
        d = positions - centres[labels, :2]
        r = radii[labels]
        return (np.einsum("nd,nd->n", d, d) <= r * r).astype(np.float64)

    def _truth_groups(
        self,
        fallback_means: np.ndarray,
        fallback_covs: np.ndarray,
        centres: np.ndarray | None = None,
        radii: np.ndarray | None = None,
    ) -> GaussianMixture:
        """Moment-matched groups of the alive agents; with ``centres`` (K, 4) and ``radii``
        (K,) only the members within their group's radius of its centre (the core) count."""
        ids = self.alive_ids()
        labels = self.groups[ids]
        weights = None
        if centres is not None:
            weights = self._core(self.states[ids, :2], labels, centres, radii)
        return moment_match(
            labels,
            self.states[ids],
            self.n_groups,
            weights=weights,
            floor=self.config.groups.cov_floor,
            fallback_means=fallback_means,
            fallback_covs=fallback_covs,
        )

    def _commander_truth(self, previous: GaussianMixture) -> GaussianMixture:
        """The commander's groups without an observer: the truth, or its core when gating."""
        if not self.gates_stragglers:
            return self.group_truth
        mu, cov = self._predicted(previous)
        self.group_radii = self._join_radii(self.group_truth)
        return self._truth_groups(mu, cov, centres=mu, radii=self.group_radii)

    def _estimate_groups(
        self, previous: GaussianMixture, *, predict: bool = True
    ) -> GaussianMixture:
        """The commander's group statistics from the central GM-PHD intensity.

        The previous estimate is first predicted through the known dynamics and the last group
        command (``mu <- A mu + B u``, ``Sigma <- A Sigma A^T``); each PHD component ``i`` then
        joins the group of highest likelihood ``N(m_i; mu_k, Sigma_k + P_i)`` on position, and
        the groups are moment-matched. The likelihood carries the ``ln det`` term that a bare
        Mahalanobis distance lacks; without it a group whose covariance has grown wins every
        component and the estimate collapses into one group (an absorbing state).
        """
        mix = self.central_intensity
        keep = mix.weights > 0
        w, m, P = mix.weights[keep], mix.means[keep], mix.covs[keep]
        pred_means, pred_covs = previous.means, previous.covs
        if predict:
            pred_means, pred_covs = self._predicted(previous)
        labels = assign_by_likelihood(
            m[:, :2],
            P[:, :2, :2],
            pred_means[:, :2],
            pred_covs[:, :2, :2],
            eligible=previous.weights >= 0.5,
        )
        self._central_labels = np.full(keep.shape, -1, dtype=np.int64)
        self._central_labels[keep] = labels
        if self.gates_stragglers:  # stragglers' components leave the core statistics
            full = moment_match(labels, m, self.n_groups, weights=w, covs=P)
            self.group_radii = self._join_radii(full)
            w = w * self._core(m[:, :2], labels, pred_means, self.group_radii)
        return moment_match(
            labels,
            m,
            self.n_groups,
            weights=w,
            covs=P,
            floor=self.config.groups.cov_floor,
            fallback_means=pred_means,
            fallback_covs=pred_covs,
        )

    # ------------------------------------------------------------------ observers
    def _central_observe(self) -> None:
        cfg, sen = self.config, self.config.sensing
        scan = global_scan(
            self.positions(),
            self.rng,
            detection_prob=sen.global_detection_prob,
            noise_std=sen.global_noise_std,
            clutter_rate=sen.global_clutter_rate,
            bounds=cfg.dynamics.arena,
        )
        self.last_global_scan = scan
        prev = self.central_intensity
        means = self._with_known_input(prev.means)
        batch = GaussianMixture(prev.weights[None], means[None], prev.covs[None], validate=False)
        post, _ = fused_phd_step(self._central_model, batch, scan.measurements, scan.mask)
        self.central_intensity = post[0]

    def _with_known_input(self, means: np.ndarray) -> np.ndarray:
        """Component means ``(J, 4)`` shifted so that the filter's prediction ``F m`` becomes
        ``F m + B a_i``: the commander knows what it commanded.

        Each component of the central intensity carries the group label of the last estimate;
        its known acceleration ``a_i`` is the group command applied at the component's mean
        (:func:`rfs_swarm_env.swarm.steering.feedback_accelerations`, the agents' own law; for a
        mean-only command ``a_i = u_g``). ``F^{-1} B = [-dt^2/2 I; dt I]`` gives the shift.
        Without a group command (per-agent accelerations) the means are returned unchanged.
        """
        cmd, labels = self._last_command, self._central_labels
        if cmd is None or labels is None or labels.shape[0] != means.shape[0]:
            return means
        live = labels >= 0
        if not np.any(live):
            return means
        cfg = self.config
        a = feedback_accelerations(
            means[live],
            labels[live],
            self.group_estimate.means,
            cmd,
            join_radius=self.group_radii,
            max_accel=cfg.max_accel,
        )
        dt = cfg.dt
        out = means.copy()
        out[live, :2] -= 0.5 * dt * dt * a
        out[live, 2:] += dt * a
        return out

    def _agent_observe(self, *, initial: bool) -> None:
        from rfs_swarm_env.gm import phd

        sen = self.config.sensing
        ids = self.alive_ids()
        self.last_agent_scan = None
        if ids.size == 0:
            self._pending_agent_birth = None
            return
        sensors = self.states[ids, :2]
        scan = agent_scan(
            sensors,
            self.rng,
            detection_prob=sen.detection_prob,
            noise_std=sen.noise_std,
            sensing_range=sen.sensing_range,
            clutter_rate=sen.clutter_rate,
        )
        self.last_agent_scan = scan
        model = self._agent_model
        all_int = self.agent_intensity
        prev = all_int[ids]
        if initial:
            unexplained = scan.mask.astype(np.float64)
        else:
            newborn = None
            if self._pending_agent_birth is not None:
                pend, rows = self._pending_agent_birth, self._pending_rows
                # pending births of observers still alive, re-indexed to this step's rows
                pos = np.minimum(np.searchsorted(rows, ids), rows.size - 1)
                has = rows[pos] == ids
                w = np.where(has[:, None], pend.weights[pos], 0.0)
                newborn = GaussianMixture(w, pend.means[pos], pend.covs[pos], validate=False)
            post, unexplained = fused_phd_step(
                model,
                prev,
                scan.measurements,
                scan.mask,
                newborn=newborn,
                sensors=sensors,
                sensing_range=sen.sensing_range,
            )
            all_int.weights[ids] = post.weights
            all_int.means[ids] = post.means
            all_int.covs[ids] = post.covs
        # measurement-driven birth for the next scan; an observer without any estimate yet
        # (first scan, or a newborn agent) may take every measurement as a new target
        births = phd.birth_from_measurements(model, scan.measurements, scan.mask, unexplained)
        fresh = prev.weights.sum(axis=1) <= 0
        if np.any(fresh):
            # birth weight u(z) min(1, nu_b / sum u) with nu_b -> infinity: u(z) itself
            births = GaussianMixture(
                np.where(fresh[:, None] & scan.mask, unexplained, births.weights),
                births.means,
                births.covs,
                validate=False,
            )
        self._pending_agent_birth = _compact(births, self.config.observer.birth_threshold)
        self._pending_rows = ids
        dead = ~self.alive[: self.n_ids]
        all_int.weights[: self.n_ids][dead] = 0.0

    # ------------------------------------------------------------------ reward and info
    def _reward_weights(self, groups: GaussianMixture) -> GaussianMixture:
        """The groups with the reward's weights (``"unit"``: 1 per non-empty group)."""
        if self.config.reward.weight_mode != "unit":
            return groups
        w = (groups.weights >= 0.5).astype(np.float64)
        return GaussianMixture(w, groups.means, groups.covs, validate=False)

    def _divergence(self, groups: GaussianMixture, targets: GaussianMixture) -> float:
        """``D(f, g)`` of the reward (one compiled pass; equals :func:`divergence.divergence`)."""
        return reward_divergence(self._reward_weights(groups), targets, self.config)

    def _divergence_batch(self, groups: GaussianMixture, targets: GaussianMixture) -> np.ndarray:
        """:meth:`_divergence` for a batch of group mixtures (B, K): shape (B,)."""
        return reward_divergence_batch(self._reward_weights(groups), targets, self.config)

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
        g = self.reward_targets()
        d_truth = self._divergence(self.group_truth, g)
        d_est = (
            self._divergence(self.group_estimate, g)
            if self.group_estimate is not self.group_truth
            else d_truth
        )
        ospa_value, ospa_agents, ospa_step = self._diagnostics()
        info: dict[str, Any] = {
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
            "expected_count": float(
                self.central_intensity.weights.sum()
                if self.central_intensity is not None
                else self.n_alive
            ),
            "ospa": ospa_value,
            "ospa_agents": ospa_agents,
            "ospa_step": ospa_step,
            "time": self.time,
            "step": self.step_count,
        }
        return info

    def _diagnostics(self) -> tuple[float, float, int]:
        """``(ospa, ospa_agents, ospa_step)``: computed at reset and at steps ``1, 1 + k, ...``
        (``k = observer.diagnostics_every``), otherwise the last values (0, 0, -1 when off)."""
        every = self.config.observer.diagnostics_every
        if every == 0:
            return 0.0, 0.0, -1
        t = self.step_count
        if t == 0 or (t - 1) % every == 0 or getattr(self, "_last_diagnostics", None) is None:
            self._last_diagnostics = (self._central_ospa(), self._agent_ospa(), t)
        return self._last_diagnostics

    def _central_ospa(self) -> float:
        if self.central_intensity is None:
            return 0.0
        from rfs_swarm_env.gm.phd import extract

        obs = self.config.observer
        est, mask = extract(self.central_intensity, obs.extract_threshold)
        truth = self.positions()
        if truth.shape[0] == 0:
            return _disc_ospa(truth, est[mask][:, :2], np.zeros(2), np.inf, obs)
        # the disc's centre when the sets exceed ospa_max_points: a different agent each time
        k = (self.step_count + obs.diagnostics_every - 1) // max(obs.diagnostics_every, 1)
        centre = truth[(7919 * k) % truth.shape[0]]
        return _disc_ospa(truth, est[mask][:, :2], centre, np.inf, obs)

    def _agent_ospa(self) -> float:
        """Mean OSPA of per-agent estimates vs the other agents within sensing range."""
        obs = self.config.observer
        if self.agent_intensity is None or obs.ospa_observers == 0 or self.n_alive == 0:
            return 0.0
        from rfs_swarm_env.gm.phd import extract

        ids = self.alive_ids()[: obs.ospa_observers]
        r = self.config.sensing.sensing_range
        est, mask = extract(self.agent_intensity[ids], obs.extract_threshold)
        pos = self.positions()
        values = []
        for row, i in enumerate(ids):  # a handful of evaluated observers, not a hot loop
            me = self.states[i, :2]
            truth = pos[np.sum((pos - me) ** 2, axis=1) <= r * r]
            truth = truth[np.any(truth != me, axis=1)]
            e = est[row][mask[row]][:, :2]
            values.append(_disc_ospa(truth, e, me, r, obs))
        return float(np.mean(values))


def _warn_neighbours(config: SwarmConfig) -> None:
    """``UserWarning`` when a per-agent filter cannot hold the agents it is expected to see."""
    cap = config.observer.per_agent_max_components
    seen = expected_neighbours(config) * config.sensing.detection_prob
    if seen > cap:
        warnings.warn(
            f"about {seen:.0f} neighbours per agent are expected within sensing.sensing_range = "
            f"{config.sensing.sensing_range:g} m (N = {config.n_agents}), more than the "
            f"{cap} components a per-agent filter holds (observer.per_agent_max_components): "
            "its intensity will miss most of them, and the per-agent step cost grows with "
            "the neighbours (README, Performance). Raise per_agent_max_components, lower the "
            "sensing range or enlarge the arena.",
            UserWarning,
            stacklevel=3,
        )


def _disc_ospa(truth: np.ndarray, est: np.ndarray, centre: np.ndarray, radius: float, obs) -> float:
    """OSPA of ``truth`` and ``est`` restricted to the disc ``|x - centre| <= R``.

    ``R = radius`` unless one of the restricted sets would then hold more than
    ``obs.ospa_max_points`` points; ``R`` is then the largest radius that holds at most that
    many points of either set (the ``K``-th smallest distance of each set bounds it).
    With ``radius = inf`` and both sets within the limit this is the plain OSPA.
    """
    from rfs_swarm_env.gm.metrics import ospa

    cap = obs.ospa_max_points
    r2 = radius * radius
    dt = np.sum((truth - centre) ** 2, axis=1)
    de = np.sum((est - centre) ** 2, axis=1)
    if np.isfinite(r2):
        truth, dt = truth[dt <= r2], dt[dt <= r2]
        est, de = est[de <= r2], de[de <= r2]
    if truth.shape[0] > cap or est.shape[0] > cap:
        bound = np.inf
        for d in (dt, de):
            if d.size > cap:  # strictly inside the (cap + 1)-th nearest point of this set
                bound = min(bound, float(np.partition(d, cap)[cap]))
        truth, est = truth[dt < bound], est[de < bound]
    return float(ospa(truth, est, obs.ospa_cutoff, obs.ospa_order))
