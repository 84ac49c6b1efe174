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
from rfs_swarm_env.gm.phd_model import PHDModel, as_measurements, nonneg
from rfs_swarm_env.utils.arrays import identities

__all__ = ["birth_from_measurements", "births_for_rows", "compact_births"]


def birth_from_measurements(
    model: PHDModel,
    measurements: np.ndarray,
    mask: np.ndarray | None,
    unexplained: np.ndarray,
    *,
    empty: np.ndarray | None = None,
    threshold: float | None = None,
) -> GaussianMixture:
    """Measurement-driven birth components for the next scan (Ristic et al. 2012, adapted).

    One component per measurement slot: weight ``u(z) min(1, nu_b / sum_z' u(z'))`` (0 for
    masked slots), mean ``H^+ z`` and covariance ``H^+ R H^{+T} + sigma_u^2 (I - H^+ H)``.
    With ``threshold`` only the components of weight ``> threshold`` are made, packed as
    :func:`compact_births` packs them (the same bits as ``compact_births(birth_from_measurements(
    ...), threshold)``, without the means of the dropped slots).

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
    threshold : float, optional
        ``>= 0``: keep the births of weight ``> threshold`` only (see above).

    Returns
    -------
    GaussianMixture, batch shape (B,), M components (with ``threshold``: as many as the row
    with the most kept; at the time of ``measurements``, pass through :func:`predict_newborn`
    before the next update).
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
    if threshold is not None:
        thr = nonneg("threshold", threshold)
        rows, cols, slot, width = _packing(weights > thr)
        return _packed(
            weights.shape[0], width, rows, slot,
            (weights[rows, cols], Z[rows, cols] @ model._birth_map.T, model._birth_cov),
        )  # fmt: skip
    means = Z @ model._birth_map.T
    covs = np.broadcast_to(model._birth_cov, Z.shape[:2] + model._birth_cov.shape)
    return GaussianMixture(weights, means, covs, validate=False)


def _packing(keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """``rows, cols`` of the kept slots of ``keep (B, M)`` (row-major), their ``slot`` in the
    packed rows and the packed width (the largest count of a row)."""
    counts = keep.sum(axis=1)
    rows, cols = np.nonzero(keep)
    slot = np.arange(rows.size) - (np.cumsum(counts) - counts)[rows]
    return rows, cols, slot, int(counts.max(initial=0))


def _packed(
    b: int,
    width: int,
    rows: np.ndarray,
    slot: np.ndarray,
    values: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> GaussianMixture:
    """The mixture ``(b, width)`` holding ``values = (w (K,), means (K, d), covs)`` at
    ``[rows, slot]`` (``covs``: ``(K, d, d)`` or one ``(d, d)`` for all); zero weight, zero
    mean and identity covariance elsewhere."""
    weights, means, covs = values
    d = means.shape[-1]
    w = np.zeros((b, width))
    m = np.zeros((b, width, d))
    P = identities((b, width), d)
    w[rows, slot] = weights
    m[rows, slot] = means
    P[rows, slot] = covs
    return GaussianMixture(w, m, P, validate=False)


def compact_births(births: GaussianMixture, threshold: float) -> GaussianMixture:
    """Drop components with ``w <= threshold`` of a batch ``(B, M)`` and repack every row to
    the longest row's count (zero weight, zero mean, identity covariance padding).

    Measurement-driven births are one per measurement, most of them explained by existing
    components and of negligible weight; the order of the kept components is preserved.
    """
    if births.weights.ndim != 2:
        raise ValueError(f"births must have batch shape (B,), got {births.batch_shape}")
    rows, cols, slot, width = _packing(births.weights > threshold)
    return _packed(
        births.weights.shape[0], width, rows, slot,
        (births.weights[rows, cols], births.means[rows, cols], births.covs[rows, cols]),
    )  # fmt: skip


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
    GaussianMixture, batch (len(ids),), the components of ``births`` (``births`` itself when
    ``ids`` equals ``rows``)
    """
    rows = np.asarray(rows)
    ids = np.asarray(ids)
    if births.weights.shape[0] != rows.shape[0]:
        raise ValueError(f"births has {births.weights.shape[0]} rows, rows {rows.shape[0]}")
    if rows.shape == ids.shape and np.array_equal(rows, ids):
        return births
    if rows.size == 0:
        d = births.dim
        J = births.n_components
        return GaussianMixture(
            np.zeros((ids.size, J)),
            np.zeros((ids.size, J, d)),
            identities((ids.size, J), d),
            validate=False,
        )
    pos = np.minimum(np.searchsorted(rows, ids), rows.size - 1)
    has = rows[pos] == ids
    w = np.where(has[:, None], births.weights[pos], 0.0)
    return GaussianMixture(w, births.means[pos], births.covs[pos], validate=False)
