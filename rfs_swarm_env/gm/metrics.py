"""Multi-object estimation errors between finite point sets (OSPA, GOSPA), and two physical
measures of a swarm's formation: :func:`fraction_within` (share of agents near a target) and
:func:`group_spread` (mean size of the groups).

- OSPA (Schuhmacher, Vo & Vo, IEEE Trans. Signal Process. 56(8), 2008), for ``|X| = n <= |Y| = m``:

  .. math::  \\bar d_p^{(c)}(X, Y) = \\Big( \\frac{1}{m} \\big( \\min_{\\pi}
             \\sum_{i=1}^{n} d^{(c)}(x_i, y_{\\pi(i)})^p + c^p (m - n) \\big) \\Big)^{1/p},
             \\qquad d^{(c)} = \\min(c, \\|x - y\\|).

- GOSPA (Rahmani, Garcia-Fernandez & Svensson, IEEE Trans. Signal Process. 65(6), 2017):

  .. math::  d_p^{(c, \\alpha)}(X, Y) = \\Big( \\min_{\\pi} \\sum_{i=1}^{n}
             d^{(c)}(x_i, y_{\\pi(i)})^p + \\frac{c^p}{\\alpha} (m - n) \\Big)^{1/p}.

  For ``alpha = 2`` it equals
  ``(sum over assigned pairs ||x - y||^p + c^p / 2 (missed + false))^{1/p}``, where a pair at
  distance ``>= c`` counts as one missed and one false target.

The optimal assignment minimises the sum of ``min(c, d)^p``
(``scipy.optimize.linear_sum_assignment`` on that cost matrix); minimising the sum of ``d``
instead gives wrong values whenever some distances exceed ``c``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["GOSPADecomposition", "fraction_within", "gospa", "group_spread", "ospa"]


@dataclass(frozen=True)
class GOSPADecomposition:
    """Parts of the ``alpha = 2`` GOSPA value: ``value^p = localisation + c^p/2 (missed + false)``.

    ``localisation`` is the sum of ``||x - y||^p`` over assigned pairs closer than ``c``;
    ``missed`` counts points of ``X`` (ground truth) without such a partner, ``false`` points
    of ``Y`` (estimates) without one.
    """

    value: float
    localisation: float
    missed: int
    false: int


def _points(name: str, X: object) -> np.ndarray:
    a = np.asarray(X, dtype=np.float64)
    if a.ndim == 1 and a.size == 0:
        return a.reshape(0, 0)
    if a.ndim != 2:
        raise ValueError(f"{name} must have shape (n, d), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return a


def _params(c: float, p: float) -> tuple[float, float]:
    for name, v in (("c", c), ("p", p)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise TypeError(f"{name} must be a real number")
    c, p = float(c), float(p)
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"cut-off c must be finite and > 0, got {c}")
    if not (math.isfinite(p) and p >= 1):
        raise ValueError(f"order p must be finite and >= 1, got {p}")
    return c, p


def _assignment(X: np.ndarray, Y: np.ndarray, c: float, p: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal pairs on ``min(c, d)^p``: returns the cut costs and the raw distances, shape (k,)."""
    if X.shape[0] == 0 or Y.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    if X.shape[1] != Y.shape[1]:
        raise ValueError(f"X and Y must have the same dimension, got {X.shape[1]} and {Y.shape[1]}")
    dist = np.sqrt(np.sum((X[:, None, :] - Y[None, :, :]) ** 2, axis=-1))
    cost = np.minimum(dist, c) ** p
    rows, cols = linear_sum_assignment(cost)
    return cost[rows, cols], dist[rows, cols]


def ospa(X: np.ndarray, Y: np.ndarray, c: float, p: float = 1.0) -> float:
    """OSPA distance of order ``p`` with cut-off ``c`` between point sets.

    Parameters
    ----------
    X : array, shape (n, d)
    Y : array, shape (m, d)
        Point sets (``(0, d)`` or ``(0,)`` for the empty set).
    c : float
        Cut-off > 0 (same unit as the points).
    p : float
        Order >= 1.

    Returns
    -------
    float in ``[0, c]``: 0 for two empty sets, ``c`` if exactly one is empty.
    """
    X, Y = _points("X", X), _points("Y", Y)
    c, p = _params(c, p)
    n, m = X.shape[0], Y.shape[0]
    if n == 0 and m == 0:
        return 0.0
    if n == 0 or m == 0:
        return c
    cut, _ = _assignment(X, Y, c, p)
    total = (float(cut.sum()) + c**p * abs(m - n)) / max(n, m)
    return min(c, total ** (1.0 / p))


def gospa(
    X: np.ndarray,
    Y: np.ndarray,
    c: float,
    p: float = 1.0,
    alpha: float = 2.0,
    *,
    return_decomposition: bool = False,
) -> float | tuple[float, GOSPADecomposition]:
    """GOSPA distance between ground truth ``X (n, d)`` and estimates ``Y (m, d)``.

    Parameters
    ----------
    X, Y : arrays, shapes (n, d) and (m, d)
    c : float
        Cut-off > 0.
    p : float
        Order >= 1.
    alpha : float
        In (0, 2]; ``alpha = 2`` (default) is the assignment form with missed/false counts.
    return_decomposition : bool
        Also return a :class:`GOSPADecomposition` (only for ``alpha = 2``).

    Returns
    -------
    float (and the decomposition). Two empty sets give 0.
    """
    X, Y = _points("X", X), _points("Y", Y)
    c, p = _params(c, p)
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.integer, np.floating)):
        raise TypeError("alpha must be a real number")
    alpha = float(alpha)
    if not 0.0 < alpha <= 2.0:
        raise ValueError(f"alpha must lie in (0, 2], got {alpha}")
    if return_decomposition and alpha != 2.0:
        raise ValueError("the missed/false decomposition exists only for alpha = 2")
    n, m = X.shape[0], Y.shape[0]
    cut, dist = _assignment(X, Y, c, p)
    value_p = float(cut.sum()) + c**p / alpha * abs(m - n)
    value = value_p ** (1.0 / p)
    if not return_decomposition:
        return value
    close = dist < c
    k = int(close.sum())
    loc = float(np.sum(dist[close] ** p))
    return value, GOSPADecomposition(value=value, localisation=loc, missed=n - k, false=m - k)


def fraction_within(positions: np.ndarray, target_means: np.ndarray, radius: float = 1.0) -> float:
    """Share of the agents within ``radius`` (m) of their nearest target.

    Parameters
    ----------
    positions : (N, 2) or (N, d >= 2)
        Agent positions (extra columns such as velocities are ignored).
    target_means : (T, 2) or (T, d >= 2)
        Target means (the formation's, position columns used).
    radius : float
        Distance in m (``<=`` counts as within).

    Returns
    -------
    float in [0, 1]; 0 when there are no agents or no targets.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, np.shape(positions)[-1])[:, :2]
    t = np.asarray(target_means, dtype=np.float64).reshape(-1, np.shape(target_means)[-1])[:, :2]
    if not radius >= 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if p.shape[0] == 0 or t.shape[0] == 0:
        return 0.0
    d2 = np.min(np.sum((p[:, None, :] - t[None, :, :]) ** 2, axis=-1), axis=1)
    return float(np.mean(d2 <= radius * radius))


def group_spread(groups: object) -> float:
    """Mean over the non-empty groups of ``sqrt(trace)`` of each group's position covariance, m.

    ``groups`` is a :class:`~rfs_swarm_env.gm.mixture.GaussianMixture` of the groups (weights =
    agent counts, covariances with the position block first), e.g. ``simulator.group_truth``;
    groups of weight 0 are left out. For a group of isotropic position std ``s`` the value is
    ``sqrt(2) s``. Returns 0 when every group is empty.
    """
    weights = np.asarray(groups.weights, dtype=np.float64)  # type: ignore[attr-defined]
    covs = np.asarray(groups.covs, dtype=np.float64)  # type: ignore[attr-defined]
    keep = weights > 0
    if not np.any(keep):
        return 0.0
    trace = np.trace(covs[keep, :2, :2], axis1=1, axis2=2)
    return float(np.mean(np.sqrt(np.maximum(trace, 0.0))))
