"""Desired formations (targets) as Gaussian mixtures over the 4-D state ``[p_x, p_y, v_x, v_y]``.

A :class:`Formation` is a base mixture ``g_0 = sum_j v_j N(n_j, S_j)`` that may rotate rigidly
about a centre ``c`` with angular rate ``omega`` (rad/s). At time ``t`` with rotation
``R = R(omega t)`` and ``J = [[0, -1], [1, 0]]`` each target becomes

.. math::  p_j(t) = c + R (p_j - c), \\qquad v_j(t) = R v_j + \\omega J (p_j(t) - c),
           \\qquad S_j(t) = \\mathrm{diag}(R, R) \\, S_j \\, \\mathrm{diag}(R, R)^T,

i.e. the targets move with the rotating formation (their velocity is the rigid-body velocity).
``omega = 0`` gives a static formation.

The target layouts (``formation.preset``) are the registered shapes of
:mod:`rfs_swarm_env.swarm.shapes` (adding one is one function there).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config_task import FormationConfig
from rfs_swarm_env.swarm.shapes import SHAPES, formation_means

__all__ = [
    "FORMATION_SHAPES",
    "Formation",
    "as_formation",
    "formation_means",
    "make_formation",
    "rigid_motion",
]

FORMATION_SHAPES = (*SHAPES, "custom")
"""The names ``formation.preset`` accepts: the registered shapes and ``"custom"``."""


def rigid_motion(
    base: GaussianMixture,
    center: np.ndarray,
    omega: float | np.ndarray,
    t: float | np.ndarray,
) -> GaussianMixture:
    """A formation ``base`` rotated rigidly by ``omega t`` about ``center`` (module docstring).

    Parameters
    ----------
    base : GaussianMixture, batch (...), T components, 4-D
    center : array, shape (..., 2)
        m.
    omega, t : float or array, shape (...)
        rad/s and s; leading axes are a batch of formations (the batched simulator's swarms,
        each at its own time).

    Returns
    -------
    GaussianMixture, batch (...), T components
    """
    omega = np.asarray(omega, dtype=np.float64)
    angle = omega * np.asarray(t, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)
    Rt = np.swapaxes(R, -1, -2)
    if R.ndim > 2:  # one rotation per formation of the batch, applied to its T targets
        Rt = Rt[..., None, :, :]
    rel = base.means[..., :2] - np.asarray(center, dtype=np.float64)[..., None, :]
    pos = (rel[..., None, :] @ Rt)[..., 0, :]
    vel = (base.means[..., None, 2:] @ Rt)[..., 0, :] + omega[..., None, None] * np.stack(
        [-pos[..., 1], pos[..., 0]], axis=-1
    )
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :2, :2] = R
    T[..., 2:, 2:] = R
    if T.ndim > 2:
        T = T[..., None, :, :]
    covs = T @ base.covs @ np.swapaxes(T, -1, -2)
    covs = 0.5 * (covs + np.swapaxes(covs, -1, -2))
    means = np.concatenate([pos + np.asarray(center)[..., None, :], vel], axis=-1)
    return GaussianMixture(base.weights, means, covs, validate=False)


@dataclass(frozen=True, eq=False)
class Formation:
    """A (possibly rotating) desired formation.

    Attributes
    ----------
    base : GaussianMixture
        Unbatched 4-D target mixture at ``t = 0``: weights (J,), means (J, 4), covs (J, 4, 4).
    center : array, shape (2,)
        Rotation centre, m.
    rotation_rate : float
        omega, rad/s (0: static).
    """

    base: GaussianMixture
    center: np.ndarray
    rotation_rate: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.base, GaussianMixture):
            raise TypeError("Formation.base must be a GaussianMixture")
        if self.base.batch_shape or self.base.dim != 4:
            raise ValueError(
                "Formation.base must be an unbatched 4-D mixture, got batch "
                f"{self.base.batch_shape} and dimension {self.base.dim}"
            )
        if self.base.n_components == 0 or not float(self.base.mass) > 0:
            raise ValueError("a formation needs at least one target with positive weight")
        c = np.asarray(self.center, dtype=np.float64)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError("Formation.center must be a finite (2,) array")
        object.__setattr__(self, "center", c)
        if not np.isfinite(self.rotation_rate):
            raise ValueError("Formation.rotation_rate must be finite")
        object.__setattr__(self, "rotation_rate", float(self.rotation_rate))

    @property
    def n_targets(self) -> int:
        """Number of targets J."""
        return self.base.n_components

    @property
    def is_static(self) -> bool:
        """Whether the formation does not move."""
        return self.rotation_rate == 0.0

    def at(self, t: float) -> GaussianMixture:
        """The 4-D target mixture at time ``t`` (s); see the module docstring."""
        if self.is_static:
            return self.base
        return rigid_motion(self.base, self.center, self.rotation_rate, float(t))

    @classmethod
    def from_positions(
        cls,
        positions: np.ndarray,
        *,
        weights: Sequence[float] | np.ndarray | None = None,
        position_var: float = 0.25,
        velocity_var: float = 1.0,
        center: Sequence[float] | None = None,
        rotation_rate: float = 0.0,
    ) -> Formation:
        """Targets at ``positions (J, 2)`` or states ``(J, 4)`` with isotropic covariances.

        ``center`` defaults to the weighted centroid of the targets.
        """
        pts = np.asarray(positions, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] not in (2, 4) or pts.shape[0] == 0:
            raise ValueError(f"target positions must have shape (J, 2) or (J, 4), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("target positions must be finite")
        if pts.shape[1] == 2:
            pts = np.concatenate([pts, np.zeros_like(pts)], axis=1)
        n = pts.shape[0]
        w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (n,):
            raise ValueError(f"target weights must have shape ({n},), got {w.shape}")
        if not position_var > 0 or not velocity_var > 0:
            raise ValueError("position_var and velocity_var must be > 0")
        cov = np.diag([position_var, position_var, velocity_var, velocity_var])
        base = GaussianMixture(w, pts, np.broadcast_to(cov, (n, 4, 4)).copy())
        if center is None:
            center = (w @ pts[:, :2]) / w.sum() if w.sum() > 0 else np.zeros(2)
        return cls(base, np.asarray(center, dtype=np.float64), rotation_rate)


def make_formation(config: FormationConfig, rng: np.random.Generator | None = None) -> Formation:
    """The formation described by ``config`` (``rng`` is needed by the ``"random"`` preset)."""
    if not isinstance(config, FormationConfig):
        raise TypeError("config must be a FormationConfig")
    if config.means is not None:
        pts = np.asarray(config.means, dtype=np.float64)
    else:
        pts = formation_means(
            config.preset,
            n_targets=config.n_targets,
            scale=config.scale,
            center=config.center,
            rng=rng,
        )
    weights = None if config.weights is None else np.asarray(config.weights)
    return Formation.from_positions(
        pts,
        weights=weights,
        position_var=config.position_var,
        velocity_var=config.velocity_var,
        center=config.center,
        rotation_rate=config.rotation_rate,
    )


def as_formation(
    obj: object,
    *,
    config: FormationConfig | None = None,
    rng: np.random.Generator | None = None,
) -> Formation:
    """Coerce ``obj`` into a :class:`Formation` (for ``reset(options={"targets": ...})``).

    Accepts a :class:`Formation`, a 4-D :class:`GaussianMixture` (a 2-D one is lifted with the
    config's velocity variance), an array of positions ``(J, 2)`` / states ``(J, 4)``, a preset
    name (with the other settings of ``config``) or a :class:`FormationConfig` / dict.
    """
    cfg = config if config is not None else FormationConfig()
    if isinstance(obj, Formation):
        return obj
    if isinstance(obj, FormationConfig):
        return make_formation(obj, rng)
    if isinstance(obj, dict):
        return make_formation(cfg.replace(**obj), rng)
    if isinstance(obj, str):
        return make_formation(cfg.replace(preset=obj, weights=None), rng)
    if isinstance(obj, GaussianMixture):
        if obj.batch_shape:
            raise ValueError("targets must be an unbatched mixture")
        if obj.dim == 2:
            n = obj.n_components
            means = np.concatenate([obj.means, np.zeros((n, 2))], axis=1)
            covs = np.zeros((n, 4, 4))
            covs[:, :2, :2] = obj.covs
            covs[:, 2:, 2:] = cfg.velocity_var * np.eye(2)
            obj = GaussianMixture(obj.weights, means, covs)
        elif obj.dim != 4:
            raise ValueError(f"targets must be a 2-D or 4-D mixture, got dimension {obj.dim}")
        return Formation(obj, np.asarray(cfg.center, dtype=np.float64), cfg.rotation_rate)
    arr = np.asarray(obj, dtype=np.float64)
    return Formation.from_positions(
        arr,
        position_var=cfg.position_var,
        velocity_var=cfg.velocity_var,
        rotation_rate=cfg.rotation_rate,
    )
