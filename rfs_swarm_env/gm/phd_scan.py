"""The compiled GM-PHD scan behind :mod:`rfs_swarm_env.gm.phd`: ``reduce``, the fused update
and reduction of a predicted intensity, and a full scan (predict + update + reduce).

All three call the compiled kernels (one merge, :mod:`rfs_swarm_env._kernels.phd_merge`; one
scan, :mod:`rfs_swarm_env._kernels.phd`), batched over
filters (leading dimension ``B``), with the thread policy of
:mod:`rfs_swarm_env._kernels.threads`. Equations: :mod:`rfs_swarm_env.gm.phd`.
"""

from __future__ import annotations

import numpy as np

from rfs_swarm_env._kernels import phd as _k
from rfs_swarm_env._kernels.phd_merge import prune_merge
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd_model import (
    DetectionProb,
    PHDModel,
    as_measurements,
    check_intensity,
    clutter_array,
    contiguous,
    flat_batch,
    nonneg,
    update_input,
)
from rfs_swarm_env.gm.phd_reference import predict, predict_newborn
from rfs_swarm_env.utils.arrays import broadcast

__all__ = ["reduce", "scan", "update_and_reduce"]


def _reduction(T: object, U: object, jmax: object) -> tuple[float, float, int]:
    """Checked ``(prune_threshold, merge_threshold, max_components)``."""
    if isinstance(jmax, bool) or not isinstance(jmax, (int, np.integer)):
        raise TypeError("max_components must be an int")
    if jmax < 1:
        raise ValueError(f"max_components must be >= 1, got {jmax}")
    return nonneg("prune_threshold", T), nonneg("merge_threshold", U), int(jmax)


# ---------------------------------------------------------------------------- reduce
def reduce(
    intensity: GaussianMixture,
    *,
    prune_threshold: float = 1e-5,
    merge_threshold: float = 4.0,
    max_components: int = 100,
) -> GaussianMixture:
    """Prune, merge and cap a batch of mixtures (Vo & Ma 2006, Table II).

    Drop components with ``w <= T``; repeatedly take the heaviest remaining component ``m_l``
    (lowest index on ties), merge every remaining ``i`` with
    ``(m_i - m_l)^T P_i^{-1} (m_i - m_l) <= U`` into

    .. math::  \\tilde w = \\sum_i w_i,\\quad \\tilde m = \\sum_i w_i m_i / \\tilde w,\\quad
               \\tilde P = \\sum_i w_i (P_i + (\\tilde m - m_i)(\\tilde m - m_i)^T) / \\tilde w,

    and keep the ``J_max`` heaviest merged components. Total weight (a merged weight may exceed
    1), weighted mean and weighted covariance including the spread of the means are preserved.
    Compiled kernel (:func:`rfs_swarm_env._kernels.phd_merge.merge`, the merge of the scan).

    Parameters
    ----------
    intensity : GaussianMixture, batch shape (B,) or unbatched, J components
    prune_threshold, merge_threshold : float
        ``T >= 0`` and ``U >= 0``.
    max_components : int
        ``J_max >= 1``.

    Returns
    -------
    GaussianMixture, batch shape as the input, exactly ``max_components`` components sorted by
    decreasing weight, zero-weight padded (zero mean, identity covariance).

    Raises
    ------
    ValueError
        Invalid thresholds, non-finite input, or a surviving covariance not positive definite.
    """
    w, mu, P, squeeze = flat_batch(intensity)
    T, U, jmax = _reduction(prune_threshold, merge_threshold, max_components)
    d = intensity.dim
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(P))):
        raise ValueError("intensity must be finite (found NaN or inf)")
    if np.any(w < 0):
        raise ValueError("intensity weights must be non-negative")
    B = w.shape[0]
    out_w = np.empty((B, jmax))
    out_m = np.empty((B, jmax, d))
    out_P = np.empty((B, jmax, d, d))
    ok = np.ones(B, dtype=bool)
    prune_merge(
        contiguous(w),
        contiguous(mu),
        contiguous(P),
        T,
        U,
        jmax,
        out_w,
        out_m,
        out_P,
        ok,
        work=w.size,
        tasks=B,
    )
    if not np.all(ok):
        raise ValueError(
            f"a component covariance is not positive definite (observers {np.flatnonzero(~ok)})"
        )
    out = GaussianMixture(out_w, out_m, out_P, validate=False)
    return out[0] if squeeze else out


# ---------------------------------------------------------------------------- the compiled scan
def _run_scan(
    model: PHDModel,
    sources: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    sensing: tuple[np.ndarray, np.ndarray],
    meas: tuple[np.ndarray, np.ndarray, np.ndarray],
    reduction: tuple[float, float, int],
    gate: float,
) -> tuple[GaussianMixture, np.ndarray]:
    """Call the compiled scan (:data:`rfs_swarm_env._kernels.phd.scan`) on checked arrays.

    ``sources = (w (B, S), m, P, kind (B, S), pd (B, S))``, ``sensing = (sensors (B, m),
    rng2 (B,))``, ``meas = (Z (B, M, m), mask (B, M), kappa (B,))``, ``reduction = (T, U,
    jmax)``. Returns the posterior and ``u (B, M)``; raises on a non-PD covariance.
    """
    w = sources[0]
    B, S = w.shape
    d = model.dim
    M = meas[0].shape[1]
    T, U, jmax = reduction
    out = (
        np.empty((B, jmax)),
        np.empty((B, jmax, d)),
        np.empty((B, jmax, d, d)),
        np.empty((B, M)),
        np.zeros(B, dtype=np.int64),
    )
    _k.scan(
        tuple(contiguous(a) for a in sources),
        np.full(B, S, dtype=np.int64),
        tuple(contiguous(a) for a in (model.F, model.Q, model.H, model.R)),
        tuple(contiguous(a) for a in sensing),
        tuple(contiguous(a) for a in meas),
        (float(model.survival_prob), float(T), float(U), float(gate)),
        jmax,
        out,
        work=B * S * max(M, 1),
        tasks=B,
    )
    status = out[4]
    for code, what in (
        (_k.BAD_INNOVATION, "an innovation covariance H P H^T + R is not positive definite"),
        (_k.BAD_COMPONENT, "a component covariance is not positive definite"),
    ):
        if np.any(status == code):
            raise ValueError(f"{what} (observers {np.flatnonzero(status == code)})")
    return GaussianMixture(out[0], out[1], out[2], validate=False), out[3]


def update_and_reduce(
    model: PHDModel,
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    detection_prob: DetectionProb = None,
    clutter_intensity: float | np.ndarray | None = None,
    newborn: np.ndarray | None = None,
    prune_threshold: float | None = None,
    merge_threshold: float | None = None,
    max_components: int | None = None,
    return_unexplained: bool = False,
) -> GaussianMixture | tuple[GaussianMixture, np.ndarray]:
    """``reduce(update(...))`` of a *predicted* intensity in one compiled scan.

    Same arguments as :func:`update`; the reduction parameters default to the model's. The
    result equals ``reduce(update(...), ...)`` (tested) without building the ``(B, J (M + 1))``
    posterior: the gain ``K_j`` and posterior covariance of predicted component ``j`` are
    computed once and only components with weight ``> T`` get a mean. Zero-weight predicted
    components are skipped.

    Returns
    -------
    GaussianMixture, batch shape (B,), ``max_components`` slots sorted by decreasing weight;
    with ``return_unexplained`` also ``u (B, M)``: ``u(z) = kappa / L(z)``, the probability that
    ``z`` is not explained by the predicted components (1 if nothing can explain it, 0 for
    masked slots; see :func:`unexplained_prob`), the input of :func:`birth_from_measurements`.
    """
    reduction = _reduction(
        model.prune_threshold if prune_threshold is None else prune_threshold,
        model.merge_threshold if merge_threshold is None else merge_threshold,
        model.max_components if max_components is None else max_components,
    )
    inp = update_input(
        model, intensity, measurements, mask, detection_prob, clutter_intensity, newborn
    )
    intensity = inp.intensity
    B = intensity.weights.shape[0]
    kind = np.where(inp.newborn, _k.PREDICTED_NEWBORN, _k.PREDICTED)
    sources = (intensity.weights, intensity.means, intensity.covs, kind, inp.detection_prob)
    sensing = (np.zeros((B, model.measurement_dim)), np.full(B, np.inf))
    meas = (inp.measurements, inp.mask, inp.clutter_intensity)
    out, u = _run_scan(model, sources, sensing, meas, reduction, np.inf)
    if inp.squeeze:
        out, u = out[0], u[0]
    return (out, u) if return_unexplained else out


def scan(
    model: PHDModel,
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    births: GaussianMixture | None = None,
    sensors: np.ndarray | None = None,
    sensing_range: float = np.inf,
    clutter_intensity: float | np.ndarray | None = None,
    gate: float = np.inf,
) -> tuple[GaussianMixture, np.ndarray]:
    """One GM-PHD scan of ``B`` filters from their last posteriors: predict, update, reduce.

    Equals ``update_and_reduce(model, predict(model, intensity) (+ predict_newborn(births)),
    ..., detection_prob=detection_prob_in_range(..., sensors, sensing_range,
    model.detection_prob), newborn=..., return_unexplained=True)`` (tested), with the
    prediction in the compiled kernel (no spawning; with ``model.spawn`` the numpy
    :func:`predict` runs first). Sources, in this order: the posterior (survival ``p_S``), the
    measurement-driven ``births`` of the last scan (no survival factor, no missed-detection
    term), the static ``model.birth``.

    Parameters
    ----------
    model : PHDModel
    intensity : GaussianMixture, batch (B,)
        Posteriors of the last scan.
    measurements : array, shape (B, M, m); mask : bool array, shape (B, M), optional
    births : GaussianMixture, batch (B,), optional
        Measurement-driven births of the last scan (:func:`birth_from_measurements`).
    sensors : array, shape (B, m), optional
        Filter positions in measurement space for the range-limited detection probability
        ``p_D(x) = p_D 1{|H x - s| <= sensing_range}`` at the predicted means.
    sensing_range : float
        ``> 0``; ``inf`` (default): no range limit.
    clutter_intensity : float or array (B,), optional
        ``kappa``; default ``model.clutter_intensity``.
    gate : float
        Measurement-component pairs with squared Mahalanobis innovation ``> gate`` count as
        zero (relative contribution ``< exp(-gate / 2)``); ``inf`` (default): exact.

    Returns
    -------
    posterior : GaussianMixture, batch (B,), ``model.max_components`` slots (sorted, padded)
    unexplained : array, shape (B, M)
    """
    check_intensity(model, intensity, batched=True)
    B = intensity.weights.shape[0]
    Z, mk = as_measurements(model, measurements, mask, B)
    kappa = clutter_array(model, clutter_intensity, B)
    sensing = _sensing(model, B, sensors, sensing_range)
    g = float(gate)
    if not g > 0.0:  # NaN included
        raise ValueError(f"gate must be > 0, got {gate}")
    if births is not None:
        check_intensity(model, births, batched=True)
        if births.batch_shape != (B,):
            raise ValueError(f"births must have batch shape ({B},), got {births.batch_shape}")
    spawn = model.spawn is not None and model.spawn.n_components > 0
    parts = [(predict(model, intensity), _k.PREDICTED) if spawn else (intensity, _k.SURVIVOR)]
    if births is not None and births.n_components:
        nb = (predict_newborn(model, births), _k.PREDICTED_NEWBORN) if spawn else None
        parts.append(nb or (births, _k.NEWBORN))
    if model.birth.n_components and not spawn:  # predict() already appended it
        jb, d = model.birth.n_components, model.dim
        static = GaussianMixture(
            broadcast(model.birth.weights, (B, jb)),
            broadcast(model.birth.means, (B, jb, d)),
            broadcast(model.birth.covs, (B, jb, d, d)),
            validate=False,
        )
        parts.append((static, _k.PREDICTED))
    w = np.concatenate([p.weights for p, _ in parts], axis=1)
    m = np.concatenate([p.means for p, _ in parts], axis=1)
    P = np.concatenate([p.covs for p, _ in parts], axis=1)
    kind = np.concatenate([np.full(p.weights.shape, k, dtype=np.int64) for p, k in parts], 1)
    pd = np.full(w.shape, model.detection_prob)
    reduction = (model.prune_threshold, model.merge_threshold, model.max_components)
    return _run_scan(model, (w, m, P, kind, pd), sensing, (Z, mk, kappa), reduction, g)


def _sensing(
    model: PHDModel, B: int, sensors: np.ndarray | None, sensing_range: float
) -> tuple[np.ndarray, np.ndarray]:
    """Checked ``(sensors (B, m), rng2 (B,))`` of :func:`scan`."""
    r = float(sensing_range)
    if not r > 0.0:
        raise ValueError(f"sensing_range must be > 0, got {sensing_range}")
    rng2 = r**2 if np.isfinite(r) else np.inf
    if sensors is None:
        return np.zeros((B, model.measurement_dim)), np.full(B, rng2)
    s = np.asarray(sensors, dtype=np.float64)
    if s.shape != (B, model.measurement_dim) or not np.all(np.isfinite(s)):
        raise ValueError(
            f"sensors must be finite with shape ({B}, {model.measurement_dim}), got {s.shape}"
        )
    return s, np.full(B, rng2)
