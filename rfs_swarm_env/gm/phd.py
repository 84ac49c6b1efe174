"""Batched Gaussian-mixture PHD filter (Vo & Ma, IEEE Trans. Signal Process. 54(11), 2006).

The filter propagates the intensity (PHD) ``v(x) = sum_j w_j N(x; m_j, P_j)`` of a random finite
set of targets for ``B`` independent observers at once: every mixture has shape ``(B, J)`` and
every observer has its own measurement set, passed as a padded array ``(B, M, m)`` with a
boolean mask ``(B, M)`` (ragged sets, no Python loop over observers, components or
measurements).

Recursion (linear Gaussian model ``F, Q, H, R``; survival ``p_S``; detection ``p_D``; Poisson
clutter with intensity ``kappa``; Gaussian-mixture birth ``gamma``; optional spawning):

- :func:`predict`:  ``w <- p_S w, m <- F m, P <- F P F^T + Q``; spawned components
  ``(w_j w_b, m_j + d_b, P_j + Q_b)`` (``F_b = I`` as in Vo & Ma's example, applied to the
  previous posterior component); birth components appended.
- :func:`update`: for predicted component ``j`` and measurement ``z``

  .. math::  q_j(z) = \\mathcal N(z; H m_j, S_j),\\quad S_j = H P_j H^T + R,\\qquad
             w_j(z) = \\frac{p_{D,j} w_j q_j(z)}{\\kappa(z) + \\sum_l p_{D,l} w_l q_l(z)}

  with Kalman mean ``m_j + K_j (z - H m_j)`` and covariance ``(I - K_j H) P_j``,
  ``K_j = P_j H^T S_j^{-1}``; plus the missed-detection terms ``((1 - p_{D,j}) w_j, m_j, P_j)``.
- :func:`reduce`: prune ``w <= T``, merge within squared Mahalanobis distance ``U`` of the
  heaviest remaining component (moment matching: total weight, weighted mean, weighted
  covariance plus the spread of the means; a merged weight may exceed 1), keep the ``J_max``
  heaviest (Vo & Ma, Table II).
- :func:`extract`: every component with ``w > 0.5`` is reported ``round(w)`` times.

**State-dependent detection.** A sensor with a limited range has ``p_D(x) = 0`` outside it. The
closed form above needs a constant ``p_D``; as is common, ``p_D`` is evaluated at each predicted
component mean, ``p_{D,j} = p_D(m_j)`` (pass ``detection_prob`` of shape ``(B, J)`` or a callable
of the means; see :func:`detection_prob_in_range`). A component outside the range then keeps its
full weight (its missed-detection term is ``1 * w_j``) instead of being wiped out. The
approximation is poor for components straddling the range boundary.

**Measurement-driven (adaptive) birth** (``PHDModel.adaptive_birth = True``), after Ristic, Clark,
Vo & Vo, "Adaptive target birth intensity for PHD and CPHD filters", IEEE Trans. AES 48(2),
2012. What is implemented, exactly:

1. The predicted intensity is split into persistent components and *newborn* components
   (``newborn`` mask in :func:`update`). Both enter the denominator
   ``L(z) = kappa(z) + sum_l p_{D,l} w_l q_l(z)``; newborn components get **no
   missed-detection term** (a newborn target exists only because it was detected).
2. After the update at scan ``k``, each measurement gets its probability of *not* being
   explained by the predicted targets, ``u(z) = 1 - sum_j w_j(z) = kappa(z) / L(z)``
   (:func:`update_and_reduce` returns it).
3. The birth intensity for scan ``k + 1`` (:func:`birth_from_measurements`) has one component
   per measurement of scan ``k``: weight ``u(z) * min(1, nu_b / sum_z' u(z'))``, mean
   ``H^+ z`` (position from ``z``, zero velocity), covariance ``H^+ R H^{+T} + sigma_u^2 N``
   where ``N = I - H^+ H`` projects on the unobserved subspace (velocity for the CV model) and
   ``sigma_u = adaptive_birth_velocity_std``. Ristic et al. share the expected birth mass
   ``nu_b`` among the measurements in proportion to their probability of not being associated
   with a persisting target, ``nu_b u(z) / sum u``; the ``min(1, .)`` cap (no measurement
   spawns more than its own unexplained probability) is our deviation, which keeps
   well-explained measurements from receiving all of ``nu_b`` when there is little clutter.
   Here ``u(z)`` counts newborn components as explaining ``z`` too (a target seen at the last
   scan is not born twice).
4. At scan ``k + 1`` these components are propagated by ``F, Q`` (no survival factor) and
   updated as newborn components (step 1). Using the births of scan ``k`` only at scan
   ``k + 1`` avoids using one measurement twice. A target thus appears in the posterior one
   scan after its first detection.

:class:`PHDFilter` wires this up. The static ``model.birth`` mixture is used as well (as
persistent-style birth with missed-detection term), so both mechanisms can be combined.

Performance: :func:`update` is the readable numpy reference and returns the full
``(B, J (M + 1))`` posterior. :func:`update_and_reduce` (used by :class:`PHDFilter`) is a fused
numba kernel, parallel over observers, that never materialises the posterior: the Kalman gain
and posterior covariance depend only on ``j``, the ``J M`` weights are computed in the log domain
and only the survivors of pruning get a mean. See ``benchmarks/bench_phd.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rfs_swarm_env._kernels import phd as _k
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.motion import process_noise, transition_matrices
from rfs_swarm_env.utils.memory import DEFAULT_LIMIT_GB, check_limit

__all__ = [
    "PHDFilter",
    "PHDModel",
    "birth_from_measurements",
    "detection_prob_in_range",
    "extract",
    "predict",
    "predict_newborn",
    "reduce",
    "unexplained_prob",
    "update",
    "update_and_reduce",
]

DetectionProb = float | np.ndarray | Callable[[np.ndarray], np.ndarray] | None
_TOL = 1e-9


# ---------------------------------------------------------------------------- validation helpers
def _real(name: str, x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(x).__name__}")
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _prob(name: str, x: object) -> float:
    v = _real(name, x)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {v}")
    return v


def _nonneg(name: str, x: object) -> float:
    v = _real(name, x)
    if v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v}")
    return v


def _matrix(name: str, x: object, shape: tuple[int, ...] | None = None) -> np.ndarray:
    a = np.array(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    a.setflags(write=False)
    return a


def _covariance(name: str, a: np.ndarray, *, definite: bool) -> None:
    if np.max(np.abs(a - a.T), initial=0.0) > _TOL * max(1.0, float(np.max(np.abs(a)))):
        raise ValueError(f"{name} must be symmetric")
    eig = np.linalg.eigvalsh(a)
    scale = max(1.0, float(np.max(np.abs(eig), initial=0.0)))
    if definite and not np.all(eig > 0.0):
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {eig.min():g})")
    if not definite and np.any(eig < -_TOL * scale):
        raise ValueError(f"{name} must be positive semi-definite (eigenvalue {eig.min():g})")


# ---------------------------------------------------------------------------- model
@dataclass(frozen=True, eq=False)
class PHDModel:
    """Linear Gaussian multi-target model of the GM-PHD filter (all fields validated).

    Parameters
    ----------
    F : array, shape (d, d)
        Motion matrix ``x_k = F x_{k-1} + noise``.
    Q : array, shape (d, d)
        Process noise covariance (symmetric positive semi-definite).
    H : array, shape (m, d)
        Measurement matrix ``z = H x + noise`` (full row rank).
    R : array, shape (m, m)
        Measurement noise covariance (symmetric positive definite).
    survival_prob : float
        ``p_S`` in [0, 1].
    detection_prob : float
        Peak ``p_D`` in [0, 1]; state dependence through ``update(detection_prob=...)``.
    clutter_intensity : float
        ``kappa >= 0``: expected clutter returns per unit measurement-space volume (e.g. per m^2).
    birth : GaussianMixture
        Unbatched static birth intensity ``gamma`` on the state space (may have 0 components).
    prune_threshold : float
        ``T``: components with weight ``<= T`` are dropped (Vo & Ma: 1e-5).
    merge_threshold : float
        ``U``: squared Mahalanobis merging distance (Vo & Ma: 4).
    max_components : int
        ``J_max``: components kept after merging (Vo & Ma: 100).
    extract_threshold : float
        Components with weight above it are reported as targets (0.5).
    spawn : GaussianMixture or None
        Unbatched spawn intensity ``beta(x | zeta) = sum_b w_b N(x; zeta + d_b, Q_b)`` given as a
        mixture of weights ``w_b``, offsets ``d_b`` (means) and covariances ``Q_b``
        (``F_b = I``); ``zeta`` is the parent's state at the previous scan. None: no spawning.
    adaptive_birth : bool
        Enable measurement-driven birth (module docstring) in :class:`PHDFilter`.
    adaptive_birth_rate : float
        ``nu_b``: expected number of new targets per scan for the adaptive birth.
    adaptive_birth_velocity_std : float
        ``sigma_u``: standard deviation of the state components that ``H`` does not observe
        (velocity for the CV model, in m/s) in a measurement-driven birth component.
    """

    F: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    R: np.ndarray
    survival_prob: float
    detection_prob: float
    clutter_intensity: float
    birth: GaussianMixture
    prune_threshold: float = 1e-5
    merge_threshold: float = 4.0
    max_components: int = 100
    extract_threshold: float = 0.5
    spawn: GaussianMixture | None = None
    adaptive_birth: bool = False
    adaptive_birth_rate: float = 0.1
    adaptive_birth_velocity_std: float = 10.0
    _birth_map: np.ndarray = field(init=False, repr=False)  # H^+, (d, m)
    _birth_cov: np.ndarray = field(init=False, repr=False)  # (d, d)

    def __post_init__(self) -> None:
        F = _matrix("F", self.F)
        d = F.shape[0]
        if F.shape != (d, d):
            raise ValueError(f"F must be square, got shape {F.shape}")
        Q = _matrix("Q", self.Q, (d, d))
        H = _matrix("H", self.H)
        if H.shape[1] != d:
            raise ValueError(f"H must have shape (m, {d}) to match F, got {H.shape}")
        m = H.shape[0]
        if m < 1 or np.linalg.matrix_rank(H) != m:
            raise ValueError(f"H must have full row rank (shape {H.shape})")
        R = _matrix("R", self.R, (m, m))
        _covariance("Q", Q, definite=False)
        _covariance("R", R, definite=True)
        for name, value in (("F", F), ("Q", Q), ("H", H), ("R", R)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "survival_prob", _prob("survival_prob", self.survival_prob))
        object.__setattr__(self, "detection_prob", _prob("detection_prob", self.detection_prob))
        object.__setattr__(
            self, "clutter_intensity", _nonneg("clutter_intensity", self.clutter_intensity)
        )
        for name in ("birth", "spawn"):
            mix = getattr(self, name)
            if mix is None and name == "spawn":
                continue
            if not isinstance(mix, GaussianMixture):
                raise TypeError(f"{name} must be a GaussianMixture, got {type(mix).__name__}")
            if mix.batch_shape != () or mix.dim != d:
                raise ValueError(
                    f"{name} must be an unbatched mixture of dimension {d}, got batch shape "
                    f"{mix.batch_shape} and dimension {mix.dim}"
                )
            # re-validate (the mixture may have been built with validate=False)
            GaussianMixture(mix.weights, mix.means, mix.covs)
        object.__setattr__(
            self, "prune_threshold", _nonneg("prune_threshold", self.prune_threshold)
        )
        object.__setattr__(
            self, "merge_threshold", _nonneg("merge_threshold", self.merge_threshold)
        )
        if isinstance(self.max_components, bool) or not isinstance(
            self.max_components, (int, np.integer)
        ):
            raise TypeError("max_components must be an int")
        if self.max_components < 1:
            raise ValueError(f"max_components must be >= 1, got {self.max_components}")
        object.__setattr__(self, "max_components", int(self.max_components))
        object.__setattr__(
            self, "extract_threshold", _nonneg("extract_threshold", self.extract_threshold)
        )
        if not isinstance(self.adaptive_birth, (bool, np.bool_)):
            raise TypeError("adaptive_birth must be a bool")
        object.__setattr__(self, "adaptive_birth", bool(self.adaptive_birth))
        object.__setattr__(
            self, "adaptive_birth_rate", _nonneg("adaptive_birth_rate", self.adaptive_birth_rate)
        )
        sig = _real("adaptive_birth_velocity_std", self.adaptive_birth_velocity_std)
        if not sig > 0.0:
            raise ValueError(f"adaptive_birth_velocity_std must be > 0, got {sig}")
        object.__setattr__(self, "adaptive_birth_velocity_std", sig)
        H_pinv = np.linalg.pinv(H)
        null = np.eye(d) - H_pinv @ H
        cov = H_pinv @ R @ H_pinv.T + sig**2 * null
        cov = 0.5 * (cov + cov.T)
        H_pinv.setflags(write=False)
        cov.setflags(write=False)
        object.__setattr__(self, "_birth_map", H_pinv)
        object.__setattr__(self, "_birth_cov", cov)

    @property
    def dim(self) -> int:
        """State dimension ``d``."""
        return int(self.F.shape[0])

    @property
    def measurement_dim(self) -> int:
        """Measurement dimension ``m``."""
        return int(self.H.shape[0])

    @classmethod
    def constant_velocity(
        cls,
        dt: float,
        sigma_accel: float,
        sigma_meas: float,
        survival_prob: float,
        detection_prob: float,
        clutter_intensity: float,
        birth: GaussianMixture | None = None,
        **options: object,
    ) -> PHDModel:
        """Planar constant-velocity model, state ``[p_x, p_y, v_x, v_y]``, position measured.

        ``F`` and ``Q = sigma_accel^2 B B^T`` from :mod:`rfs_swarm_env.gm.motion`
        (piecewise-constant white acceleration, as in Vo & Ma 2006), ``H = [I 0]``,
        ``R = sigma_meas^2 I``.

        Parameters
        ----------
        dt : float
            Scan period (s), > 0.
        sigma_accel : float
            Acceleration noise standard deviation (m/s^2), >= 0.
        sigma_meas : float
            Position measurement noise standard deviation (m), > 0.
        survival_prob, detection_prob, clutter_intensity
            See :class:`PHDModel`.
        birth : GaussianMixture or None
            Static birth intensity (4-D); None for no static birth.
        **options
            Any other :class:`PHDModel` field (thresholds, spawn, adaptive birth).
        """
        F, _ = transition_matrices(dt)
        Q = process_noise(dt, sigma_accel)
        sm = _real("sigma_meas", sigma_meas)
        if not sm > 0.0:
            raise ValueError(f"sigma_meas must be > 0, got {sm}")
        I2 = np.eye(2)
        H = np.hstack([I2, np.zeros((2, 2))])
        R = sm**2 * I2
        if birth is None:
            birth = GaussianMixture.empty(4)
        return cls(
            F=F,
            Q=Q,
            H=H,
            R=R,
            survival_prob=survival_prob,
            detection_prob=detection_prob,
            clutter_intensity=clutter_intensity,
            birth=birth,
            **options,  # type: ignore[arg-type]
        )


# ---------------------------------------------------------------------------- input helpers
def _c(x: np.ndarray) -> np.ndarray:
    """C-contiguous, writeable float/bool array (one compiled kernel signature for all inputs)."""
    if x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, order="C")


def _check_intensity(model: PHDModel, intensity: GaussianMixture, *, batched: bool) -> None:
    if not isinstance(intensity, GaussianMixture):
        raise TypeError(f"intensity must be a GaussianMixture, got {type(intensity).__name__}")
    if intensity.dim != model.dim:
        raise ValueError(f"intensity has dimension {intensity.dim}, the model {model.dim}")
    if batched and len(intensity.batch_shape) != 1:
        raise ValueError(f"intensity must have batch shape (B,), got {intensity.batch_shape}")
    if not (
        np.all(np.isfinite(intensity.weights))
        and np.all(np.isfinite(intensity.means))
        and np.all(np.isfinite(intensity.covs))
    ):
        raise ValueError("intensity must be finite (found NaN or inf)")
    if np.any(intensity.weights < 0):
        raise ValueError("intensity weights must be non-negative")


def _measurements(
    model: PHDModel, measurements: np.ndarray, mask: np.ndarray | None, n_batch: int
) -> tuple[np.ndarray, np.ndarray]:
    Z = np.asarray(measurements, dtype=np.float64)
    m = model.measurement_dim
    if Z.ndim != 3 or Z.shape[0] != n_batch or Z.shape[2] != m:
        raise ValueError(f"measurements must have shape ({n_batch}, M, {m}), got {Z.shape}")
    if mask is None:
        mk = np.ones(Z.shape[:2], dtype=bool)
    else:
        mk = np.asarray(mask)
        if mk.dtype != np.bool_:
            raise ValueError(f"mask must be a bool array, got dtype {mk.dtype}")
        if mk.shape != Z.shape[:2]:
            raise ValueError(f"mask must have shape {Z.shape[:2]}, got {mk.shape}")
    if not np.all(np.isfinite(Z[mk])):
        raise ValueError("measurements must be finite where mask is True (found NaN or inf)")
    Z = np.where(mk[..., None], Z, 0.0)  # padded slots may hold anything (NaN included)
    return Z, mk


def _detection(model: PHDModel, detection_prob: DetectionProb, means: np.ndarray) -> np.ndarray:
    shape = means.shape[:-1]
    if detection_prob is None:
        return np.full(shape, model.detection_prob)
    if callable(detection_prob):
        pd = np.asarray(detection_prob(means), dtype=np.float64)
    else:
        pd = np.asarray(detection_prob, dtype=np.float64)
    try:
        pd = np.broadcast_to(pd, shape)
    except ValueError:
        raise ValueError(
            f"detection_prob must broadcast to the predicted components' shape {shape}, "
            f"got shape {pd.shape}"
        ) from None
    if not np.all((pd >= 0.0) & (pd <= 1.0)):
        raise ValueError("detection_prob must lie in [0, 1] (and not be NaN)")
    return pd


def _clutter(model: PHDModel, clutter_intensity: float | np.ndarray | None, n: int) -> np.ndarray:
    if clutter_intensity is None:
        return np.full(n, model.clutter_intensity)
    kappa = np.asarray(clutter_intensity, dtype=np.float64)
    if kappa.ndim > 1 or (kappa.ndim == 1 and kappa.shape[0] != n):
        raise ValueError(
            f"clutter_intensity must be a scalar or have shape ({n},), got {kappa.shape}"
        )
    if not np.all(np.isfinite(kappa) & (kappa >= 0.0)):
        raise ValueError("clutter_intensity must be finite and >= 0")
    return np.broadcast_to(kappa, (n,)).astype(np.float64)


def _newborn(newborn: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    if newborn is None:
        return np.zeros(shape, dtype=bool)
    nb = np.asarray(newborn)
    if nb.dtype != np.bool_:
        raise ValueError(f"newborn must be a bool array, got dtype {nb.dtype}")
    try:
        return np.broadcast_to(nb, shape)
    except ValueError:
        raise ValueError(f"newborn must broadcast to {shape}, got shape {nb.shape}") from None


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
    _check_intensity(model, intensity, batched=False)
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
    _check_intensity(model, birth, batched=False)
    P = model.F @ birth.covs @ model.F.T + model.Q
    return GaussianMixture(
        birth.weights, birth.means @ model.F.T, 0.5 * (P + np.swapaxes(P, -1, -2)), validate=False
    )


# ---------------------------------------------------------------------------- update (reference)
def _unbatched_wrapper(
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None,
    detection_prob: DetectionProb,
    newborn: np.ndarray | None,
) -> tuple[GaussianMixture, np.ndarray, np.ndarray | None, DetectionProb, np.ndarray | None, bool]:
    """Add a batch axis of size 1 to unbatched input; returns the arguments and a flag."""
    if intensity.batch_shape != ():
        return intensity, measurements, mask, detection_prob, newborn, False
    intensity = GaussianMixture(
        intensity.weights[None], intensity.means[None], intensity.covs[None], validate=False
    )
    measurements = np.asarray(measurements, dtype=np.float64)[None]
    mask = None if mask is None else np.asarray(mask)[None]
    if detection_prob is not None and not callable(detection_prob):
        detection_prob = np.asarray(detection_prob, dtype=np.float64)
        if detection_prob.ndim == 1:
            detection_prob = detection_prob[None]
    if newborn is not None:
        newborn = np.asarray(newborn)[None]
    return intensity, measurements, mask, detection_prob, newborn, True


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
    intensity, measurements, mask, detection_prob, newborn, squeeze = _unbatched_wrapper(
        intensity, measurements, mask, detection_prob, newborn
    )
    _check_intensity(model, intensity, batched=True)
    B, J = intensity.weights.shape
    d = model.dim
    Z, mk = _measurements(model, measurements, mask, B)
    M = Z.shape[1]
    pd = _detection(model, detection_prob, intensity.means)
    kappa = _clutter(model, clutter_intensity, B)
    nb = _newborn(newborn, (B, J))
    w = intensity.weights
    w_miss = np.where(nb, 0.0, (1.0 - pd) * w)
    if J == 0:
        out = GaussianMixture.empty(d, (B,))
        return out[0] if squeeze else out
    log_q, nu, K, P_post = _log_likelihoods(model, intensity, Z)
    with np.errstate(divide="ignore"):
        log_num = np.log(pd * w)[:, None, :] + log_q  # (B, M, J), -inf for zero weight
        log_kappa = np.log(kappa)  # -inf for kappa = 0
    top = np.maximum(np.max(log_num, axis=-1), log_kappa[:, None])  # (B, M)
    finite = np.isfinite(top)
    shift = np.where(finite, top, 0.0)
    denom = np.exp(log_kappa[:, None] - shift) + np.exp(log_num - shift[..., None]).sum(-1)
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
    _check_intensity(model, intensity, batched=True)
    B, J = intensity.weights.shape
    Z, mk = _measurements(model, measurements, mask, B)
    pd = _detection(model, detection_prob, intensity.means)
    kappa = _clutter(model, clutter_intensity, B)
    if J == 0:
        return mk.astype(np.float64)
    log_q, _, _, _ = _log_likelihoods(model, intensity, Z)
    with np.errstate(divide="ignore"):
        log_num = np.log(pd * intensity.weights)[:, None, :] + log_q
        log_kappa = np.log(kappa)
    top = np.maximum(np.max(log_num, axis=-1), log_kappa[:, None])
    finite = np.isfinite(top)
    shift = np.where(finite, top, 0.0)
    denom = np.exp(log_kappa[:, None] - shift) + np.exp(log_num - shift[..., None]).sum(-1)
    u = np.where(finite, np.exp(log_kappa[:, None] - shift) / np.where(finite, denom, 1.0), 1.0)
    return np.where(mk, u, 0.0)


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
    Compiled kernel, parallel over observers.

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
    if not isinstance(intensity, GaussianMixture):
        raise TypeError(f"intensity must be a GaussianMixture, got {type(intensity).__name__}")
    T = _nonneg("prune_threshold", prune_threshold)
    U = _nonneg("merge_threshold", merge_threshold)
    if isinstance(max_components, bool) or not isinstance(max_components, (int, np.integer)):
        raise TypeError("max_components must be an int")
    if max_components < 1:
        raise ValueError(f"max_components must be >= 1, got {max_components}")
    squeeze = intensity.batch_shape == ()
    if len(intensity.batch_shape) > 1:
        raise ValueError(f"intensity must have batch shape (B,) or (), got {intensity.batch_shape}")
    w = np.atleast_2d(intensity.weights)
    d = intensity.dim
    mu = intensity.means.reshape(w.shape + (d,))
    P = intensity.covs.reshape(w.shape + (d, d))
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(P))):
        raise ValueError("intensity must be finite (found NaN or inf)")
    if np.any(w < 0):
        raise ValueError("intensity weights must be non-negative")
    B = w.shape[0]
    jmax = int(max_components)
    out_w = np.empty((B, jmax))
    out_m = np.empty((B, jmax, d))
    out_P = np.empty((B, jmax, d, d))
    ok = np.ones(B, dtype=bool)
    _k.prune_merge(_c(w), _c(mu), _c(P), T, U, jmax, out_w, out_m, out_P, ok, work=w.size, tasks=B)
    if not np.all(ok):
        raise ValueError(
            f"a component covariance is not positive definite (observers {np.flatnonzero(~ok)})"
        )
    out = GaussianMixture(out_w, out_m, out_P, validate=False)
    return out[0] if squeeze else out


# ---------------------------------------------------------------------------- fused fast path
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
    """``reduce(update(...))`` in one fused compiled call, parallel over observers.

    Same arguments as :func:`update`; the reduction parameters default to the model's. The
    result equals ``reduce(update(...), ...)`` (tested) without building the ``(B, J (M + 1))``
    posterior: the gain ``K_j`` and posterior covariance of predicted component ``j`` are
    computed once, the ``J M`` weights in the log domain, and only components with weight
    ``> T`` get a mean. Zero-weight predicted components are skipped.

    Returns
    -------
    GaussianMixture, batch shape (B,), ``max_components`` slots sorted by decreasing weight;
    with ``return_unexplained`` also ``u (B, M)``: ``u(z) = kappa / L(z)``, the probability that
    ``z`` is not explained by the predicted components (1 if nothing can explain it, 0 for
    masked slots; see :func:`unexplained_prob`), the input of :func:`birth_from_measurements`.
    """
    T = _nonneg(
        "prune_threshold", model.prune_threshold if prune_threshold is None else prune_threshold
    )
    U = _nonneg(
        "merge_threshold", model.merge_threshold if merge_threshold is None else merge_threshold
    )
    jmax = model.max_components if max_components is None else max_components
    if isinstance(jmax, bool) or not isinstance(jmax, (int, np.integer)):
        raise TypeError("max_components must be an int")
    if jmax < 1:
        raise ValueError(f"max_components must be >= 1, got {jmax}")
    intensity, measurements, mask, detection_prob, newborn, squeeze = _unbatched_wrapper(
        intensity, measurements, mask, detection_prob, newborn
    )
    _check_intensity(model, intensity, batched=True)
    B, J = intensity.weights.shape
    d = model.dim
    Z, mk = _measurements(model, measurements, mask, B)
    M = Z.shape[1]
    pd = _detection(model, detection_prob, intensity.means)
    kappa = _clutter(model, clutter_intensity, B)
    nb = _newborn(newborn, (B, J))
    out_w = np.empty((B, int(jmax)))
    out_m = np.empty((B, int(jmax), d))
    out_P = np.empty((B, int(jmax), d, d))
    u = np.empty((B, M))
    status = np.zeros(B, dtype=np.int64)
    _k.update_reduce(
        _c(intensity.weights),
        _c(intensity.means),
        _c(intensity.covs),
        _c(pd),
        _c(nb),
        _c(kappa),
        _c(Z),
        _c(mk),
        _c(model.H),
        _c(model.R),
        T,
        U,
        int(jmax),
        out_w,
        out_m,
        out_P,
        u,
        status,
        work=B * J * max(M, 1),
        tasks=B,
    )
    if np.any(status == 1):
        raise ValueError(
            "an innovation covariance H P H^T + R is not positive definite "
            f"(observers {np.flatnonzero(status == 1)})"
        )
    if np.any(status == 2):
        raise ValueError(
            "a component covariance is not positive definite "
            f"(observers {np.flatnonzero(status == 2)})"
        )
    out = GaussianMixture(out_w, out_m, out_P, validate=False)
    if squeeze:
        out, u = out[0], u[0]
    return (out, u) if return_unexplained else out


# ---------------------------------------------------------------------------- adaptive birth
def birth_from_measurements(
    model: PHDModel,
    measurements: np.ndarray,
    mask: np.ndarray | None,
    unexplained: np.ndarray,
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
        ``u(z)`` in [0, 1] from :func:`update_and_reduce` / :func:`unexplained_prob`.

    Returns
    -------
    GaussianMixture, batch shape (B,), M components (at the time of ``measurements``; pass
    through :func:`predict_newborn` before the next update).
    """
    Z = np.asarray(measurements, dtype=np.float64)
    if Z.ndim != 3:
        raise ValueError(f"measurements must have shape (B, M, m), got {Z.shape}")
    Z, mk = _measurements(model, Z, mask, Z.shape[0])
    u = np.asarray(unexplained, dtype=np.float64)
    if u.shape != mk.shape:
        raise ValueError(f"unexplained must have shape {mk.shape}, got {u.shape}")
    if not np.all((u >= 0.0) & (u <= 1.0)):
        raise ValueError("unexplained must lie in [0, 1]")
    u = np.where(mk, u, 0.0)
    total = u.sum(axis=1, keepdims=True)
    scale = np.minimum(1.0, model.adaptive_birth_rate / np.where(total > 0, total, 1.0))
    weights = u * scale
    means = Z @ model._birth_map.T
    covs = np.broadcast_to(model._birth_cov, Z.shape[:2] + model._birth_cov.shape)
    return GaussianMixture(weights, means, covs, validate=False)


# ---------------------------------------------------------------------------- extract
def extract(
    intensity: GaussianMixture,
    threshold: float = 0.5,
    *,
    memory_limit_gb: float | None = DEFAULT_LIMIT_GB,
) -> tuple[np.ndarray, np.ndarray]:
    """Multi-target state estimate: each component with ``w > threshold`` repeated
    ``max(1, round(w))`` times (Vo & Ma 2006, Table III).

    The number of estimates is known from the weights before anything is allocated: the
    result takes ``B K (8 d + 1)`` bytes plus ``24`` per estimate for the indices, and when
    that exceeds ``memory_limit_gb`` (GB = 10^9 bytes; default 8, ``None``: no limit) a
    :class:`~rfs_swarm_env.utils.memory.MemoryLimitError` (``ValueError``) names the heaviest
    weight and the estimate (a component of weight ``1e12`` asks for 10^12 states).

    Parameters
    ----------
    intensity : GaussianMixture, batch shape (B,) (or unbatched), J components
    threshold : float
    memory_limit_gb : float or None

    Returns
    -------
    states : array, shape (B, K, d)
        Padded estimates (zeros where ``mask`` is False), ordered as the components;
        ``K`` is the largest count over observers. Unbatched input gives ``(K, d)``.
    mask : bool array, shape (B, K)
    """
    if not isinstance(intensity, GaussianMixture):
        raise TypeError(f"intensity must be a GaussianMixture, got {type(intensity).__name__}")
    thr = _nonneg("threshold", threshold)
    squeeze = intensity.batch_shape == ()
    if len(intensity.batch_shape) > 1:
        raise ValueError(f"intensity must have batch shape (B,) or (), got {intensity.batch_shape}")
    w = np.atleast_2d(intensity.weights)
    d = intensity.dim
    mu = intensity.means.reshape(w.shape + (d,))
    if not np.all(np.isfinite(w)):
        raise ValueError("intensity weights must be finite")
    B, J = w.shape
    rounded = np.where(w > thr, np.maximum(1.0, np.rint(w)), 0.0)  # (B, J), float: no overflow
    per_obs_f = rounded.sum(axis=1)
    k_f = float(per_obs_f.max(initial=0.0))
    nbytes = B * k_f * (8.0 * d + 1.0) + 24.0 * float(per_obs_f.sum())
    check_limit(
        nbytes,
        memory_limit_gb,
        f"phd.extract of {k_f:.4g} states per observer (round(w) per component, heaviest "
        f"weight {float(w.max(initial=0.0)):.4g})",
        "check the intensity weights (they are expected numbers of targets), or raise "
        "memory_limit_gb (None: no limit)",
    )
    counts = rounded.astype(np.int64)
    per_obs = counts.sum(axis=1)
    K = int(per_obs.max(initial=0))
    states = np.zeros((B, K, d))
    mask = np.zeros((B, K), dtype=bool)
    if K > 0:
        flat = counts.ravel()
        src = np.repeat(np.arange(B * J), flat)  # flat component index of every estimate
        obs = src // J
        start = np.concatenate([[0], np.cumsum(per_obs)[:-1]])
        slot = np.arange(src.size) - start[obs]
        states[obs, slot] = mu.reshape(B * J, d)[src]
        mask[obs, slot] = True
    if squeeze:
        return states[0], mask[0]
    return states, mask


def detection_prob_in_range(
    positions: np.ndarray, sensor_positions: np.ndarray, sensing_range: float, p_d: float
) -> np.ndarray:
    """Range-limited detection probability ``p_D(x) = p_d 1{||pos(x) - s|| <= r}``.

    Parameters
    ----------
    positions : array, shape (B, J, 2)
        Component (mean) positions, m.
    sensor_positions : array, shape (B, 2)
        Observer positions, m.
    sensing_range : float
        ``r > 0``, m.
    p_d : float
        Detection probability inside the range, in [0, 1].

    Returns
    -------
    array, shape (B, J)
    """
    x = np.asarray(positions, dtype=np.float64)
    s = np.asarray(sensor_positions, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 2:
        raise ValueError(f"positions must have shape (B, J, 2), got {x.shape}")
    if s.shape != (x.shape[0], 2):
        raise ValueError(f"sensor_positions must have shape ({x.shape[0]}, 2), got {s.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(s))):
        raise ValueError("positions and sensor_positions must be finite")
    r = _real("sensing_range", sensing_range)
    if not r > 0.0:
        raise ValueError(f"sensing_range must be > 0, got {r}")
    pd = _prob("p_d", p_d)
    dist2 = np.sum((x - s[:, None, :]) ** 2, axis=-1)
    return np.where(dist2 <= r * r, pd, 0.0)


# ---------------------------------------------------------------------------- stateful wrapper
class PHDFilter:
    """Stateful GM-PHD filter for ``B`` observers over the pure functions of this module.

    Each :meth:`step` runs :func:`predict` (plus :func:`predict_newborn` of the pending
    measurement-driven births when ``model.adaptive_birth``), :func:`update_and_reduce`, and
    stores the births of this scan for the next one.

    Parameters
    ----------
    model : PHDModel
    n_observers : int
        ``B >= 1``.
    initial : GaussianMixture or None
        Initial intensity, unbatched (shared by all observers) or batch shape (B,). None: empty.

    Attributes
    ----------
    intensity : GaussianMixture
        Current posterior, batch shape (B,), ``model.max_components`` slots (zero padded).
    pending_birth : GaussianMixture or None
        Measurement-driven birth components from the last scan (batch (B,), M components).
    """

    def __init__(
        self, model: PHDModel, n_observers: int = 1, initial: GaussianMixture | None = None
    ) -> None:
        if not isinstance(model, PHDModel):
            raise TypeError(f"model must be a PHDModel, got {type(model).__name__}")
        if isinstance(n_observers, bool) or not isinstance(n_observers, (int, np.integer)):
            raise TypeError("n_observers must be an int")
        if n_observers < 1:
            raise ValueError(f"n_observers must be >= 1, got {n_observers}")
        self.model = model
        self.n_observers = int(n_observers)
        self.reset(initial)

    def reset(self, initial: GaussianMixture | None = None) -> None:
        """Restart from ``initial`` (or an empty intensity); forget pending births."""
        B, d, jmax = self.n_observers, self.model.dim, self.model.max_components
        if initial is None:
            mix = GaussianMixture.empty(d, (B,))
        else:
            if not isinstance(initial, GaussianMixture):
                raise TypeError("initial must be a GaussianMixture")
            GaussianMixture(initial.weights, initial.means, initial.covs)  # validate
            if initial.dim != d:
                raise ValueError(f"initial has dimension {initial.dim}, the model {d}")
            if initial.batch_shape == ():
                J = initial.n_components
                mix = GaussianMixture(
                    np.broadcast_to(initial.weights, (B, J)).copy(),
                    np.broadcast_to(initial.means, (B, J, d)).copy(),
                    np.broadcast_to(initial.covs, (B, J, d, d)).copy(),
                    validate=False,
                )
            elif initial.batch_shape == (B,):
                mix = initial
            else:
                raise ValueError(
                    f"initial must be unbatched or have batch shape ({B},), "
                    f"got {initial.batch_shape}"
                )
        if mix.n_components > jmax:
            mix = reduce(
                mix,
                prune_threshold=self.model.prune_threshold,
                merge_threshold=self.model.merge_threshold,
                max_components=jmax,
            )
        self.intensity: GaussianMixture = mix.pad(jmax)
        self.pending_birth: GaussianMixture | None = None

    def predicted(self) -> tuple[GaussianMixture, np.ndarray]:
        """The predicted intensity of the next step and its ``newborn`` mask, shape (B, J)."""
        pred = predict(self.model, self.intensity)
        newborn = np.zeros(pred.weights.shape, dtype=bool)
        if self.model.adaptive_birth and self.pending_birth is not None:
            nb = predict_newborn(self.model, self.pending_birth)
            pred = GaussianMixture.concatenate([pred, nb])
            newborn = np.concatenate([newborn, np.ones(nb.weights.shape, dtype=bool)], axis=1)
        return pred, newborn

    def step(
        self,
        measurements: np.ndarray,
        mask: np.ndarray | None = None,
        *,
        detection_prob: DetectionProb = None,
        clutter_intensity: float | np.ndarray | None = None,
    ) -> GaussianMixture:
        """One scan: predict, update with ``measurements (B, M, m)`` / ``mask (B, M)``, reduce.

        ``detection_prob`` is best given as a callable of the predicted means ``(B, J, d)``
        (e.g. wrapping :func:`detection_prob_in_range`); an array must match
        :meth:`predicted`. Returns the new posterior (also stored in :attr:`intensity`).
        """
        pred, newborn = self.predicted()
        out, u = update_and_reduce(
            self.model,
            pred,
            measurements,
            mask,
            detection_prob=detection_prob,
            clutter_intensity=clutter_intensity,
            newborn=newborn,
            return_unexplained=True,
        )
        if self.model.adaptive_birth:
            self.pending_birth = birth_from_measurements(self.model, measurements, mask, u)
        self.intensity = out
        return out

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`extract` of the current intensity with ``model.extract_threshold``."""
        return extract(self.intensity, self.model.extract_threshold)

    @property
    def expected_count(self) -> np.ndarray:
        """Expected number of targets per observer, shape (B,)."""
        return self.intensity.mass
