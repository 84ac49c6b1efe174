"""Measurement-driven (adaptive) birth of the GM-PHD filter (Ristic, Clark, Vo & Vo 2012).

:func:`birth_from_measurements` turns the measurements of a scan and their probability ``u(z)``
of not being explained by the predicted targets into the birth components of the next scan;
:func:`compact_births` drops the negligible ones and :func:`births_for_rows` re-indexes them
when the set of filters that run changes between scans (observers that appear and disappear).
:class:`rfs_swarm_env.gm.phd.PHDFilter` chains them; the equations are in
:mod:`rfs_swarm_env.gm.phd`.
"""

from __future__ import annotations

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd_model import PHDModel, as_measurements

__all__ = ["birth_from_measurements", "births_for_rows", "compact_births"]


def birth_from_measurements(
    model: PHDModel,
    measurements: np.ndarray,
    mask: np.ndarray | None,
    unexplained: np.ndarray,
    *,
    empty: np.ndarray | None = None,
) -> GaussianMixture:
    """Measurement-driven birth components for the next scan (Ristic et al. 2012, adapted).

    One component per measurement slot: weight ``u(z) min(1, nu_b / sum_z' u(z'))`` (0 for
    masked slots), mean ``H^+ z`` and covariance ``H^+ R H^{+T} + sigma_u^2 (I - H^+ H)``.

    Parameters
    ----------
    model : PHDModel
        Supplies ``nu_b = adaptive_birth_rate`` and ``sigma_u = adaptive_birth_velocity_std``.
    measurements : array, shape (B, M, m)
    mask : bool array, shape (B, M), or None
    unexplained : array, shape (B, M)
        ``u(z)`` in [0, 1] from :func:`rfs_swarm_env.gm.phd.update_and_reduce` /
        :func:`rfs_swarm_env.gm.phd.scan`.
    empty : bool array, shape (B,), optional
        Filters without any estimate yet (first scan, or a new observer): every measurement
        may be a new target, weight ``u(z)`` itself (``nu_b -> inf``).

    Returns
    -------
    GaussianMixture, batch shape (B,), M components (at the time of ``measurements``; pass
    through :func:`predict_newborn` before the next update).
    """
    Z = np.asarray(measurements, dtype=np.float64)
    if Z.ndim != 3:
        raise ValueError(f"measurements must have shape (B, M, m), got {Z.shape}")
    Z, mk = as_measurements(model, Z, mask, Z.shape[0])
    u = np.asarray(unexplained, dtype=np.float64)
    if u.shape != mk.shape:
        raise ValueError(f"unexplained must have shape {mk.shape}, got {u.shape}")
    if not np.all((u >= 0.0) & (u <= 1.0)):
        raise ValueError("unexplained must lie in [0, 1]")
    u = np.where(mk, u, 0.0)
    # a left-to-right sum (cumsum), not numpy's pairwise one: adding the zero padding of the
    # masked slots then changes nothing, so a filter's births never depend on how wide other
    # rows of the batch made the padding
    total = np.cumsum(u, axis=1)[:, -1:] if u.shape[1] else np.zeros((u.shape[0], 1))
    scale = np.minimum(1.0, model.adaptive_birth_rate / np.where(total > 0, total, 1.0))
    weights = u * scale
    if empty is not None:
        e = np.asarray(empty)
        if e.dtype != np.bool_ or e.shape != (Z.shape[0],):
            raise ValueError(f"empty must be a bool array of shape ({Z.shape[0]},), got {e.shape}")
        if np.any(e):
            weights = np.where(e[:, None] & mk, u, weights)
    means = Z @ model._birth_map.T
    covs = np.broadcast_to(model._birth_cov, Z.shape[:2] + model._birth_cov.shape)
    return GaussianMixture(weights, means, covs, validate=False)


def compact_births(births: GaussianMixture, threshold: float) -> GaussianMixture:
    """Drop components with ``w <= threshold`` of a batch ``(B, M)`` and repack every row to
    the longest row's count (zero weight, zero mean, identity covariance padding).

    Measurement-driven births are one per measurement, most of them explained by existing
    components and of negligible weight; the order of the kept components is preserved.
    """
    if births.weights.ndim != 2:
        raise ValueError(f"births must have batch shape (B,), got {births.batch_shape}")
    keep = births.weights > threshold
    counts = keep.sum(axis=1)
    width = int(counts.max(initial=0))
    b, _ = births.weights.shape
    d = births.dim
    w = np.zeros((b, width))
    m = np.zeros((b, width, d))
    P = np.broadcast_to(np.eye(d), (b, width, d, d)).copy()
    rows, cols = np.nonzero(keep)
    slot = np.arange(rows.size) - (np.cumsum(counts) - counts)[rows]
    w[rows, slot] = births.weights[rows, cols]
    m[rows, slot] = births.means[rows, cols]
    P[rows, slot] = births.covs[rows, cols]
    return GaussianMixture(w, m, P, validate=False)


def births_for_rows(births: GaussianMixture, rows: np.ndarray, ids: np.ndarray) -> GaussianMixture:
    """The births of filters ``rows`` (sorted ids, one per row of ``births``) re-indexed to the
    sorted ids ``ids``: row ``k`` of the result holds the births of filter ``ids[k]``, zero
    weight where that filter had none (it did not run at the last scan).

    Parameters
    ----------
    births : GaussianMixture, batch (len(rows),)
    rows, ids : int arrays, increasing

    Returns
    -------
    GaussianMixture, batch (len(ids),), the components of ``births``
    """
    rows = np.asarray(rows)
    ids = np.asarray(ids)
    if births.weights.shape[0] != rows.shape[0]:
        raise ValueError(f"births has {births.weights.shape[0]} rows, rows {rows.shape[0]}")
    if rows.size == 0:
        d = births.dim
        J = births.n_components
        return GaussianMixture(
            np.zeros((ids.size, J)),
            np.zeros((ids.size, J, d)),
            np.broadcast_to(np.eye(d), (ids.size, J, d, d)).copy(),
            validate=False,
        )
    pos = np.minimum(np.searchsorted(rows, ids), rows.size - 1)
    has = rows[pos] == ids
    w = np.where(has[:, None], births.weights[pos], 0.0)
    return GaussianMixture(w, births.means[pos], births.covs[pos], validate=False)
