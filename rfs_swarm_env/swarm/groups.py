"""Group statistics: assignment of agents / components to groups and moment matching.

The one home of the swarm's group rules, used by the simulator (ground truth and the
commander's estimate), the difference reward (leave-one-out) and the controllers (the groups
of a per-agent PHD intensity):

* :func:`assign_groups`: nearest group of points on position (likelihood or Mahalanobis);
  :func:`assign_agents` with the configured rule (the simulators' agents and newborns);
* :func:`assign_by_likelihood`: group of highest likelihood of Gaussian components;
* :func:`moment_match`: one Gaussian per group of weighted points / components;
* :func:`group_components`: both of the above for a batch of component sets;
* :func:`leave_one_out_groups`: the groups without one member, for many members at once.

Every function accepts leading batch axes where its docstring says so; there is no Python
loop over groups, agents or components.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rfs_swarm_env._kernels.groups import group_moments, nearest_groups
from rfs_swarm_env.gm.mixture import GaussianMixture, log_overlap
from rfs_swarm_env.utils.arrays import broadcast

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.config_task import GroupConfig

__all__ = [
    "EXISTS_WEIGHT",
    "assign_agents",
    "assign_by_likelihood",
    "assign_groups",
    "group_components",
    "leave_one_out_groups",
    "moment_match",
    "present",
]

EXISTS_WEIGHT = 0.5
"""A group *exists* when its weight (an expected number of agents) is at least this.

Group weights are agent counts (ground truth) or expected counts (a PHD estimate); an expected
count below one half rounds to no agent at all, so such a group receives no newborn, no
re-assigned agent and no unit weight in the reward (:func:`present`)."""


def present(weights: np.ndarray) -> np.ndarray:
    """Whether each group exists: ``weights >= EXISTS_WEIGHT`` (bool, the shape of ``weights``)."""
    return np.asarray(weights) >= EXISTS_WEIGHT


def _mask_eligible(score: np.ndarray, eligible: np.ndarray | None, fill: float) -> np.ndarray:
    """``score (..., n, K)`` with ineligible groups set to ``fill``; a row (leading index)
    without any eligible group keeps every group."""
    if eligible is None:
        return score
    el = np.asarray(eligible, dtype=bool)
    el = np.where(el.any(axis=-1, keepdims=True), el, True)
    if np.all(el):
        return score
    return np.where(el[..., None, :], score, fill)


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
    positions : array, shape (..., n, >= 2)
        The first two entries are the position (a state ``(..., n, 4)`` may be passed).
    group_means : array, shape (..., K, >= 2)
        Group means (the first two entries are the position).
    group_covs : array, shape (..., K, >= 2, >= 2)
        Group covariances (the position block is used).
    eligible : bool array, shape (..., K), optional
        Groups that may receive members (default all; all if none is eligible in a row).
    assignment_var : float, optional
        Use ``assignment_var * I`` for every ``P_k`` (nearest mean; both rules agree).
    rule : {"likelihood", "mahalanobis"}
        See :class:`~rfs_swarm_env.swarm.config.GroupConfig`.

    Returns
    -------
    labels : int array, shape (..., n)
    """
    if rule not in ("likelihood", "mahalanobis"):
        raise ValueError(f"rule must be 'likelihood' or 'mahalanobis', got {rule!r}")
    p = np.asarray(positions, dtype=np.float64)
    mu = np.asarray(group_means, dtype=np.float64)[..., :2]
    k = mu.shape[-2]
    if k == 1 or p.shape[-2] == 0:
        return np.zeros(p.shape[:-1], dtype=np.int64)
    batch = np.broadcast_shapes(p.shape[:-2], mu.shape[:-2])
    n = p.shape[-2]
    nb = math.prod(batch)
    if assignment_var is not None:
        P = np.zeros((1, 2, 2))
        P_flat = np.zeros((nb, k, 2, 2))
    else:
        P = np.asarray(group_covs, dtype=np.float64)[..., :2, :2]
        P_flat = broadcast(P, batch + (k, 2, 2)).reshape(nb, k, 2, 2)
    el = np.ones(batch + (k,), dtype=bool) if eligible is None else np.asarray(eligible, bool)
    labels = nearest_groups(  # p keeps its trailing entries: the kernel reads the first two
        np.ascontiguousarray(broadcast(p, batch + p.shape[-2:])).reshape(nb, n, p.shape[-1]),
        np.ascontiguousarray(broadcast(mu, batch + (k, 2)).reshape(nb, k, 2)),
        np.ascontiguousarray(P_flat),
        float(assignment_var) if assignment_var is not None else 0.0,
        rule == "likelihood",
        np.ascontiguousarray(broadcast(el, batch + (k,)).reshape(nb, k)),
    )
    return labels.reshape(batch + (n,))


def assign_agents(
    positions: np.ndarray,
    groups: GaussianMixture,
    config: GroupConfig,
    *,
    eligible: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`assign_groups` of agents to ``groups`` (batch (...), K components) with the
    configured ``config.rule`` and ``config.assignment_var`` (``SwarmConfig.groups``):
    labels (..., n) for positions (..., n, >= 2)."""
    return assign_groups(
        positions,
        groups.means,
        groups.covs,
        eligible=eligible,
        assignment_var=config.assignment_var,
        rule=config.rule,
    )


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
    means : array, shape (..., n, d)
        Leading axes are a batch of component sets (one compiled pass for all).
    covs : array, shape (..., n, d, d)
    group_means : array, shape (..., K, d)
    group_covs : array, shape (..., K, d, d)
    eligible : bool array, shape (..., K), optional
        Groups that may receive components (default all; all if none is eligible in a row).

    Returns
    -------
    labels : int array, shape (..., n)
    """
    if means.shape[-2] == 0 or group_means.shape[-2] == 1:
        return np.zeros(means.shape[:-1], dtype=np.int64)
    ll = log_overlap(means, covs, group_means, group_covs)  # (..., n, K)
    ll = _mask_eligible(ll, eligible, -np.inf)
    return np.argmax(ll, axis=-1).astype(np.int64)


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
    labels : int array, shape (..., n)
        Leading axes are a batch of independent member sets (one compiled pass for all).
    means : array, shape (..., n, d)
    n_groups : int
    weights : array, shape (..., n), optional
        Default 1 (agent counts).
    covs : array, shape (..., n, d, d), optional
    floor : float
    fallback_means : array, shape (..., K, d), optional
    fallback_covs : array, shape (..., K, d, d), optional

    Returns
    -------
    GaussianMixture, batch (...), K components of dimension d.
    """
    x = np.ascontiguousarray(means, dtype=np.float64)
    batch, d = x.shape[:-2], x.shape[-1]
    lab = np.ascontiguousarray(labels, dtype=np.int64)
    w = (
        np.ones(x.shape[:-1])
        if weights is None
        else np.ascontiguousarray(weights, dtype=np.float64)
    )
    if lab.shape != x.shape[:-1] or w.shape != x.shape[:-1]:
        raise ValueError(f"labels and weights must have shape {x.shape[:-1]}")
    if lab.size and (lab.min() < 0 or lab.max() >= n_groups):
        raise ValueError(f"labels must lie in [0, {n_groups})")
    n = x.shape[-2]
    nb = math.prod(batch)
    if fallback_means is None:
        fallback_means = np.zeros((n_groups, d))
    if fallback_covs is None:
        fallback_covs = floor * np.eye(d)
    fm = broadcast(np.asarray(fallback_means, dtype=np.float64), batch + (n_groups, d))
    fc = broadcast(np.asarray(fallback_covs, dtype=np.float64), batch + (n_groups, d, d))
    C = np.zeros((1, 1, d, d)) if covs is None else np.asarray(covs, dtype=np.float64)
    W, mu, cov = group_moments(  # one member set is a batch of one
        lab.reshape(nb, n),
        x.reshape(nb, n, d),
        n_groups,
        w.reshape(nb, n),
        np.ascontiguousarray(C.reshape((nb if covs is not None else 1), -1, d, d)),
        covs is not None,
        float(floor),
        np.ascontiguousarray(fm.reshape(nb, n_groups, d)),
        np.ascontiguousarray(fc.reshape(nb, n_groups, d, d)),
    )
    shape = batch + (n_groups,)
    return GaussianMixture(
        W.reshape(shape), mu.reshape(shape + (d,)), cov.reshape(shape + (d, d)), validate=False
    )


def group_components(
    weights: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    group_means: np.ndarray,
    group_covs: np.ndarray,
    eligible: np.ndarray | None = None,
    *,
    floor: float,
    rule: str = "mahalanobis",
) -> GaussianMixture:
    """Assign every component to its nearest group on position and moment-match per group.

    :func:`assign_groups` (``rule``) of the component means, then :func:`moment_match` of the
    weighted components; a group that receives no weight keeps ``group_means`` /
    ``group_covs`` with weight 0.

    Parameters
    ----------
    weights : array, shape (..., J)
        Zero weight: an unused slot.
    means : array, shape (..., J, d)
    covs : array, shape (..., J, d, d)
    group_means : array, shape (..., K, d)
    group_covs : array, shape (..., K, d, d)
        The position blocks define the distance.
    eligible : bool array, shape (..., K), optional
        Groups that may receive components (all if none is, row by row).
    floor : float
        ``epsilon`` of :func:`moment_match`.
    rule : {"mahalanobis", "likelihood"}

    Returns
    -------
    GaussianMixture, batch (...), K components of dimension d.
    """
    gm_ = np.asarray(group_means, dtype=np.float64)
    labels = assign_groups(
        np.asarray(means)[..., :2], gm_, group_covs, eligible=eligible, rule=rule
    )
    return moment_match(
        labels,
        means,
        gm_.shape[-2],
        weights=weights,
        covs=covs,
        floor=floor,
        fallback_means=gm_,
        fallback_covs=group_covs,
    )


def leave_one_out_groups(
    groups: GaussianMixture,
    labels: np.ndarray,
    points: np.ndarray,
    floor: float = 1e-3,
    *,
    rows: np.ndarray | None = None,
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
        Or a batch ``(B,)`` (several swarms) with ``rows``.
    labels : int array, shape (m,)
        Group of each removed member.
    points : array, shape (m, d)
        State of each removed member.
    floor : float
        The ``floor`` that ``groups`` was moment-matched with.
    rows : int array, shape (m,), optional
        The swarm of each member (an index of the batch of ``groups``).

    Returns
    -------
    GaussianMixture, batch (m,), K components: row ``a`` is the groups without member ``a``.
    """
    lab = np.asarray(labels, dtype=np.int64)
    x = np.asarray(points, dtype=np.float64)
    m = lab.size
    d = groups.means.shape[-1]
    if x.shape != (m, d):
        raise ValueError(f"points must have shape ({m}, {d}), got {x.shape}")
    gw, gm_, gc = groups.weights, groups.means, groups.covs
    if rows is None:
        if groups.batch_shape:
            raise ValueError("a batch of groups needs rows (the swarm of each member)")
        rows = np.zeros(m, dtype=np.int64)
        gw, gm_, gc = gw[None], gm_[None], gc[None]
    rows = np.asarray(rows, dtype=np.int64)
    if rows.shape != (m,):
        raise ValueError(f"rows must have shape ({m},), got {rows.shape}")
    W = gw[rows, lab]
    W1 = W - 1.0
    alone = W1 <= 0.5  # integer counts: alone in the group
    safe = np.where(alone, 1.0, W1)
    mu = gm_[rows, lab]
    dx = x - mu
    eye = floor * np.eye(d)
    scatter = W[:, None, None] * (gc[rows, lab] - eye) - (W / safe)[:, None, None] * (
        dx[:, :, None] * dx[:, None, :]
    )
    cov1 = scatter / safe[:, None, None] + eye
    cov1 = 0.5 * (cov1 + np.swapaxes(cov1, -1, -2))
    mu1 = mu - dx / safe[:, None]
    mu1[alone] = mu[alone]
    cov1[alone] = gc[rows[alone], lab[alone]]
    i = np.arange(m)
    w = gw[rows]
    means = gm_[rows]
    covs = gc[rows]
    w[i, lab] = np.maximum(W1, 0.0)
    means[i, lab] = mu1
    covs[i, lab] = cov1
    return GaussianMixture(w, means, covs, validate=False)
