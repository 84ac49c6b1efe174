"""The numpy recursion of the GM-PHD filter: prediction and the reference measurement update.

:func:`predict` and :func:`predict_newborn` are the filter's prediction; :func:`update` (the
full ``(B, J (M + 1))`` posterior) and :func:`unexplained_prob` are the readable reference of
the compiled scan (:func:`rfs_swarm_env.gm.phd.update_and_reduce`), which is tested against
them. Equations: :mod:`rfs_swarm_env.gm.phd`.
"""

from __future__ import annotations

import math

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd_model import DetectionProb, PHDModel, check_intensity, update_input

__all__ = ["predict", "predict_newborn", "unexplained_prob", "update"]


# ---------------------------------------------------------------------------- predict
def predict(model: PHDModel, intensity: GaussianMixture) -> GaussianMixture:
    """GM-PHD prediction (Vo & Ma 2006, Prop. 1): survival, spawning and birth.

    .. math::  v_{k|k-1}(x) = \\sum_j p_S w_j \\mathcal N(x; F m_j, F P_j F^T + Q)
               + \\sum_{j,b} w_j w_b \\mathcal N(x; m_j + d_b, P_j + Q_b)
               + \\gamma(x)

    (spawning with ``F_b = I``, Vo & Ma 2006 eq. (25)-(26); only if ``model.spawn``).

    Parameters
    ----------
    model : PHDModel
    intensity : GaussianMixture, batch shape (...), J components

    Returns
    -------
    GaussianMixture, batch shape (...), ``J + J J_spawn + J_birth`` components in that order
    (survivors, spawned (parent-major), birth).
    """
    check_intensity(model, intensity, batched=False)
    F = model.F
    m = intensity.means @ F.T
    P = F @ intensity.covs @ F.T + model.Q
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    parts = [GaussianMixture(model.survival_prob * intensity.weights, m, P, validate=False)]
    batch = intensity.batch_shape
    J = intensity.n_components
    if model.spawn is not None and model.spawn.n_components > 0 and J > 0:
        sp = model.spawn
        S = sp.n_components
        d = model.dim
        w = (intensity.weights[..., :, None] * sp.weights).reshape(batch + (J * S,))
        ms = (intensity.means[..., :, None, :] + sp.means).reshape(batch + (J * S, d))
        Ps = (intensity.covs[..., :, None, :, :] + sp.covs).reshape(batch + (J * S, d, d))
        parts.append(GaussianMixture(w, ms, Ps, validate=False))
    if model.birth.n_components > 0:
        parts.append(model.birth)
    return GaussianMixture.concatenate(parts)


def predict_newborn(model: PHDModel, birth: GaussianMixture) -> GaussianMixture:
    """Propagate measurement-driven birth components one scan: ``(w, F m, F P F^T + Q)``.

    No survival factor (the components describe targets born between the two scans).
    """
    check_intensity(model, birth, batched=False)
    P = model.F @ birth.covs @ model.F.T + model.Q
    return GaussianMixture(
        birth.weights, birth.means @ model.F.T, 0.5 * (P + np.swapaxes(P, -1, -2)), validate=False
    )


# ---------------------------------------------------------------------------- update
def _log_likelihoods(
    model: PHDModel, intensity: GaussianMixture, Z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Innovation quantities: ``ln q_j(z_i)`` (B, M, J), gain (B, J, d, m), posterior cov."""
    H, R = model.H, model.R
    eta = intensity.means @ H.T  # (B, J, m)
    PHt = intensity.covs @ H.T  # (B, J, d, m)
    S = H @ PHt + R  # (B, J, m, m)
    S = 0.5 * (S + np.swapaxes(S, -1, -2))
    try:
        Lc = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise ValueError("an innovation covariance H P H^T + R is not positive definite") from None
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, -1, -2)), -1, -2)  # P H^T S^-1
    P_post = intensity.covs - K @ np.swapaxes(PHt, -1, -2)
    P_post = 0.5 * (P_post + np.swapaxes(P_post, -1, -2))
    nu = Z[:, :, None, :] - eta[:, None, :, :]  # (B, M, J, m)
    y = np.linalg.solve(Lc[:, None], nu[..., None])[..., 0]  # L^{-1} nu
    logdet = 2.0 * np.log(np.diagonal(Lc, axis1=-2, axis2=-1)).sum(-1)  # (B, J)
    m = model.measurement_dim
    log_q = -0.5 * (np.sum(y**2, axis=-1) + logdet[:, None, :] + m * math.log(2.0 * math.pi))
    return log_q, nu, K, P_post


def _normaliser(
    pw: np.ndarray, log_q: np.ndarray, kappa: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The terms of ``w_j(z)`` in the log domain, from ``p_{D,j} w_j`` (B, J), ``ln q_j(z)``
    (B, M, J) and ``kappa`` (B,): ``ln(p_D w_j q_j(z))`` (B, M, J) (-inf for zero weight),
    ``ln kappa`` (B,) (-inf for 0), the shift (B, M) (the largest term; 0 where none is
    finite), whether it is finite (B, M), and the normaliser ``kappa + sum_l p_{D,l} w_l
    q_l(z)`` divided by ``exp(shift)`` (B, M)."""
    with np.errstate(divide="ignore"):
        log_num = np.log(pw)[:, None, :] + log_q
        log_kappa = np.log(kappa)
    top = np.maximum(np.max(log_num, axis=-1), log_kappa[:, None])
    finite = np.isfinite(top)
    shift = np.where(finite, top, 0.0)
    denom = np.exp(log_kappa[:, None] - shift) + np.exp(log_num - shift[..., None]).sum(-1)
    return log_num, log_kappa, shift, finite, denom


def update(
    model: PHDModel,
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    detection_prob: DetectionProb = None,
    clutter_intensity: float | np.ndarray | None = None,
    newborn: np.ndarray | None = None,
) -> GaussianMixture:
    """GM-PHD measurement update (Vo & Ma 2006, Prop. 2), numpy reference implementation.

    .. math::  v_k(x) = \\sum_j (1 - p_{D,j}) w_j \\mathcal N(x; m_j, P_j)
               + \\sum_{z} \\sum_j w_j(z) \\mathcal N(x; m_j + K_j (z - H m_j), (I - K_j H) P_j),

    .. math::  w_j(z) = \\frac{p_{D,j} w_j q_j(z)}{\\kappa + \\sum_l p_{D,l} w_l q_l(z)}, \\quad
               q_j(z) = \\mathcal N(z; H m_j, H P_j H^T + R).

    Parameters
    ----------
    model : PHDModel
    intensity : GaussianMixture, batch shape (B,), J components
        Predicted intensity (unbatched input with measurements ``(M, m)`` is accepted too).
    measurements : array, shape (B, M, m)
        Padded measurement sets; slots where ``mask`` is False are ignored (may be NaN).
    mask : bool array, shape (B, M), optional
        Valid measurements (default: all).
    detection_prob : float, array broadcastable to (B, J), callable, or None
        ``p_D`` at each predicted component mean; a callable receives the means ``(B, J, d)``.
        None: ``model.detection_prob``.
    clutter_intensity : float, array (B,), or None
        ``kappa`` per observer; None: ``model.clutter_intensity``.
    newborn : bool array broadcastable to (B, J), optional
        Measurement-driven birth components: no missed-detection term (module docstring).

    Returns
    -------
    GaussianMixture, batch shape (B,), ``J (M + 1)`` components: the ``J`` missed-detection
    terms, then ``J`` updated components per measurement slot (weight 0 for masked slots).
    Numerically safe: weights are normalised in the log domain, so zero weights, huge clutter or
    vanishing likelihoods give zeros, never NaN.
    """
    inp = update_input(
        model, intensity, measurements, mask, detection_prob, clutter_intensity, newborn
    )
    intensity, Z, mk, squeeze = inp.intensity, inp.measurements, inp.mask, inp.squeeze
    B, J = intensity.weights.shape
    d = model.dim
    M = Z.shape[1]
    w = intensity.weights
    w_miss = np.where(inp.newborn, 0.0, (1.0 - inp.detection_prob) * w)
    if J == 0:
        out = GaussianMixture.empty(d, (B,))
        return out[0] if squeeze else out
    log_q, nu, K, P_post = _log_likelihoods(model, intensity, Z)
    log_num, _, shift, finite, denom = _normaliser(
        inp.detection_prob * w, log_q, inp.clutter_intensity
    )
    w_det = np.where(
        finite[..., None] & mk[..., None],
        np.exp(log_num - shift[..., None]) / np.where(finite, denom, 1.0)[..., None],
        0.0,
    )  # (B, M, J)
    m_det = intensity.means[:, None] + np.einsum("bjdm,bijm->bijd", K, nu)  # (B, M, J, d)
    weights = np.concatenate([w_miss, w_det.reshape(B, M * J)], axis=1)
    means = np.concatenate([intensity.means, m_det.reshape(B, M * J, d)], axis=1)
    covs = np.concatenate(
        [intensity.covs, np.broadcast_to(P_post[:, None], (B, M, J, d, d)).reshape(B, M * J, d, d)],
        axis=1,
    )
    out = GaussianMixture(weights, means, covs, validate=False)
    return out[0] if squeeze else out


def unexplained_prob(
    model: PHDModel,
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    detection_prob: DetectionProb = None,
    clutter_intensity: float | np.ndarray | None = None,
) -> np.ndarray:
    """``u(z) = kappa / (kappa + sum_j p_{D,j} w_j q_j(z))`` per measurement, shape (B, M).

    The probability that ``z`` is not explained by the predicted intensity (1 if nothing can
    explain it, 0 for masked slots); numpy reference of what :func:`update_and_reduce` returns.
    """
    inp = update_input(
        model,
        intensity,
        measurements,
        mask,
        detection_prob,
        clutter_intensity,
        allow_unbatched=False,
    )
    intensity, mk = inp.intensity, inp.mask
    if intensity.n_components == 0:
        return mk.astype(np.float64)
    log_q, _, _, _ = _log_likelihoods(model, intensity, inp.measurements)
    _, log_kappa, shift, finite, denom = _normaliser(
        inp.detection_prob * intensity.weights, log_q, inp.clutter_intensity
    )
    u = np.where(finite, np.exp(log_kappa[:, None] - shift) / np.where(finite, denom, 1.0), 1.0)
    return np.where(mk, u, 0.0)
