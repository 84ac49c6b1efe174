"""The linear Gaussian multi-target model of the GM-PHD filter, and the checks of filter inputs.

:class:`PHDModel` holds ``F, Q, H, R``, the survival, detection and clutter parameters, the
static birth and spawn intensities, the reduction thresholds and the adaptive-birth settings
(every field validated, a bad one named in the exception). The functions below it turn the
arguments of :mod:`rfs_swarm_env.gm.phd` into checked arrays; they are shared by the filter's
modules and not part of the public API.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.motion import process_noise, transition_matrices

__all__ = ["DetectionProb", "PHDModel", "detection_prob_in_range"]

DetectionProb = float | np.ndarray | Callable[[np.ndarray], np.ndarray] | None
_TOL = 1e-9


# ---------------------------------------------------------------------------- validation helpers
def real(name: str, x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(x).__name__}")
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def probability(name: str, x: object) -> float:
    v = real(name, x)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {v}")
    return v


def nonneg(name: str, x: object) -> float:
    v = real(name, x)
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
        object.__setattr__(self, "survival_prob", probability("survival_prob", self.survival_prob))
        object.__setattr__(
            self, "detection_prob", probability("detection_prob", self.detection_prob)
        )
        object.__setattr__(
            self, "clutter_intensity", nonneg("clutter_intensity", self.clutter_intensity)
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
        object.__setattr__(self, "prune_threshold", nonneg("prune_threshold", self.prune_threshold))
        object.__setattr__(self, "merge_threshold", nonneg("merge_threshold", self.merge_threshold))
        if isinstance(self.max_components, bool) or not isinstance(
            self.max_components, (int, np.integer)
        ):
            raise TypeError("max_components must be an int")
        if self.max_components < 1:
            raise ValueError(f"max_components must be >= 1, got {self.max_components}")
        object.__setattr__(self, "max_components", int(self.max_components))
        object.__setattr__(
            self, "extract_threshold", nonneg("extract_threshold", self.extract_threshold)
        )
        if not isinstance(self.adaptive_birth, (bool, np.bool_)):
            raise TypeError("adaptive_birth must be a bool")
        object.__setattr__(self, "adaptive_birth", bool(self.adaptive_birth))
        object.__setattr__(
            self, "adaptive_birth_rate", nonneg("adaptive_birth_rate", self.adaptive_birth_rate)
        )
        sig = real("adaptive_birth_velocity_std", self.adaptive_birth_velocity_std)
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
        sm = real("sigma_meas", sigma_meas)
        if not sm > 0.0:
            raise ValueError(f"sigma_meas must be > 0, got {sm}")
        I2 = np.eye(2)
        H = np.hstack([I2, np.zeros((2, 2))])
        R = sm**2 * I2
        if birth is None:
            birth = GaussianMixture.empty(4)
        fields = (F, Q, H, R, survival_prob, detection_prob, clutter_intensity, birth)
        return cls(*fields, **options)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- input helpers
def contiguous(x: np.ndarray) -> np.ndarray:
    """C-contiguous, writeable float/bool array (one compiled kernel signature for all inputs)."""
    if x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, order="C")


def flat_batch(intensity: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(w (B, J), mu (B, J, d), P (B, J, d, d), unbatched)`` of an intensity of batch shape
    ``(B,)`` or ``()`` (the latter as ``B = 1``); ``TypeError`` / ``ValueError`` otherwise."""
    if not isinstance(intensity, GaussianMixture):
        raise TypeError(f"intensity must be a GaussianMixture, got {type(intensity).__name__}")
    if len(intensity.batch_shape) > 1:
        raise ValueError(f"intensity must have batch shape (B,) or (), got {intensity.batch_shape}")
    w = np.atleast_2d(intensity.weights)
    d = intensity.dim
    mu = intensity.means.reshape(w.shape + (d,))
    P = intensity.covs.reshape(w.shape + (d, d))
    return w, mu, P, intensity.batch_shape == ()


def check_intensity(model: PHDModel, intensity: GaussianMixture, *, batched: bool) -> None:
    if not isinstance(intensity, GaussianMixture):
        raise TypeError(f"intensity must be a GaussianMixture, got {type(intensity).__name__}")
    if intensity.dim != model.dim:
        raise ValueError(f"intensity has dimension {intensity.dim}, the model {model.dim}")
    if batched and len(intensity.batch_shape) != 1:
        raise ValueError(f"intensity must have batch shape (B,), got {intensity.batch_shape}")
    defect = intensity.defect()
    if defect == "negative":
        raise ValueError("intensity weights must be non-negative")
    if defect is not None:
        raise ValueError("intensity must be finite (found NaN or inf)")


def as_measurements(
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
    Z = np.where(mk[..., None], Z, 0.0)  # padded slots may hold anything (NaN included)
    if not np.isfinite(Z).all():
        raise ValueError("measurements must be finite where mask is True (found NaN or inf)")
    return Z, mk


def detection_array(
    model: PHDModel, detection_prob: DetectionProb, means: np.ndarray
) -> np.ndarray:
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


def clutter_array(
    model: PHDModel, clutter_intensity: float | np.ndarray | None, n: int
) -> np.ndarray:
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


def newborn_array(newborn: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    if newborn is None:
        return np.zeros(shape, dtype=bool)
    nb = np.asarray(newborn)
    if nb.dtype != np.bool_:
        raise ValueError(f"newborn must be a bool array, got dtype {nb.dtype}")
    try:
        return np.broadcast_to(nb, shape)
    except ValueError:
        raise ValueError(f"newborn must broadcast to {shape}, got shape {nb.shape}") from None


def unbatched(
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None,
    detection_prob: DetectionProb,
    newborn: np.ndarray | None,
) -> tuple[GaussianMixture, np.ndarray, np.ndarray | None, DetectionProb, np.ndarray | None, bool]:
    """Add a batch axis of size 1 to unbatched input; returns the arguments and a flag."""
    if intensity.batch_shape != ():
        return intensity, measurements, mask, detection_prob, newborn, False
    intensity = intensity.as_batch()
    measurements = np.asarray(measurements, dtype=np.float64)[None]
    mask = None if mask is None else np.asarray(mask)[None]
    if detection_prob is not None and not callable(detection_prob):
        detection_prob = np.asarray(detection_prob, dtype=np.float64)
        if detection_prob.ndim == 1:
            detection_prob = detection_prob[None]
    if newborn is not None:
        newborn = np.asarray(newborn)[None]
    return intensity, measurements, mask, detection_prob, newborn, True


@dataclass(frozen=True)
class UpdateInput:
    """The checked arguments of a measurement update (:func:`update_input`).

    Attributes
    ----------
    intensity : GaussianMixture, batch shape (B,), J components
        The predicted intensity.
    measurements : array, shape (B, M, m)
        Zero at the masked slots.
    mask : bool array, shape (B, M)
    detection_prob : array, shape (B, J)
        ``p_D`` at each predicted component mean.
    clutter_intensity : array, shape (B,)
        ``kappa`` per filter.
    newborn : bool array, shape (B, J)
        The measurement-driven birth components.
    squeeze : bool
        The input was unbatched: the result drops its batch axis.
    """

    intensity: GaussianMixture
    measurements: np.ndarray
    mask: np.ndarray
    detection_prob: np.ndarray
    clutter_intensity: np.ndarray
    newborn: np.ndarray
    squeeze: bool


def update_input(
    model: PHDModel,
    intensity: GaussianMixture,
    measurements: np.ndarray,
    mask: np.ndarray | None,
    detection_prob: DetectionProb,
    clutter_intensity: float | np.ndarray | None,
    newborn: np.ndarray | None = None,
    *,
    allow_unbatched: bool = True,
) -> UpdateInput:
    """The arguments of a measurement update (``update``, ``unexplained_prob``,
    ``update_and_reduce``: see :func:`rfs_swarm_env.gm.phd.update` for their meaning) checked
    and as arrays; unbatched input (with measurements ``(M, m)``) gets a batch axis of size 1
    unless ``allow_unbatched`` is False."""
    squeeze = False
    if allow_unbatched:
        intensity, measurements, mask, detection_prob, newborn, squeeze = unbatched(
            intensity, measurements, mask, detection_prob, newborn
        )
    check_intensity(model, intensity, batched=True)
    B, J = intensity.weights.shape
    Z, mk = as_measurements(model, measurements, mask, B)
    return UpdateInput(
        intensity,
        Z,
        mk,
        detection_array(model, detection_prob, intensity.means),
        clutter_array(model, clutter_intensity, B),
        newborn_array(newborn, (B, J)),
        squeeze,
    )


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
    r = real("sensing_range", sensing_range)
    if not r > 0.0:
        raise ValueError(f"sensing_range must be > 0, got {r}")
    pd = probability("p_d", p_d)
    dist2 = np.sum((x - s[:, None, :]) ** 2, axis=-1)
    return np.where(dist2 <= r * r, pd, 0.0)
