"""Formation shapes: the registry of target layouts that ``formation.preset`` names.

A shape is one function ``shape(n_targets, scale, rng) -> positions (n, 2)`` around the origin,
registered with :func:`register_shape` (``n_targets=`` when the shape fixes the count). Adding a
formation is one decorated function here; :class:`~rfs_swarm_env.swarm.config.FormationConfig`
accepts every registered name (plus ``"custom"``: explicit means) and
:func:`rfs_swarm_env.swarm.formation.make_formation` builds it.

=================  =================================================================
``square``         the four corners ``(+-s, +-s)`` (the paper's Case 2 with s = 1)
``triangle``       ``(s, s), (-s, s), (-s, -s)`` (the paper's Case 3)
``square_center``  the four corners and the centre (the paper's Case 4)
``ring``           ``n_targets`` points evenly on the circle of radius ``s``
``line``           ``n_targets`` points evenly on ``[-s, s]`` along x
``random``         ``n_targets`` points uniform in the square ``[-s, s]^2`` (needs ``rng``)
=================  =================================================================
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["FIXED_TARGET_COUNTS", "SHAPES", "formation_means", "register_shape"]

ShapeFunction = Callable[[int, float, "np.random.Generator | None"], np.ndarray]

SHAPES: dict[str, ShapeFunction] = {}
"""Registered shapes: name -> ``shape(n_targets, scale, rng) -> (n, 2)`` positions (m)."""

FIXED_TARGET_COUNTS: dict[str, int] = {}
"""Number of targets of the shapes whose count is fixed by the shape."""


def register_shape(
    name: str, *, n_targets: int | None = None
) -> Callable[[ShapeFunction], ShapeFunction]:
    """Decorator registering ``shape(n_targets, scale, rng)`` under ``name``."""

    def add(fn: ShapeFunction) -> ShapeFunction:
        if name in SHAPES or name == "custom":
            raise ValueError(f"formation shape {name!r} already exists")
        SHAPES[name] = fn
        if n_targets is not None:
            FIXED_TARGET_COUNTS[name] = n_targets
        return fn

    return add


_CORNERS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


@register_shape("square", n_targets=4)
def _square(n: int, s: float, rng: np.random.Generator | None) -> np.ndarray:
    return _CORNERS * s


@register_shape("triangle", n_targets=3)
def _triangle(n: int, s: float, rng: np.random.Generator | None) -> np.ndarray:
    return _CORNERS[:3] * s


@register_shape("square_center", n_targets=5)
def _square_center(n: int, s: float, rng: np.random.Generator | None) -> np.ndarray:
    return np.concatenate([_CORNERS, np.zeros((1, 2))]) * s


@register_shape("ring")
def _ring(n: int, s: float, rng: np.random.Generator | None) -> np.ndarray:
    a = np.pi / 4 + 2.0 * np.pi * np.arange(n) / n
    return s * np.stack([np.cos(a), np.sin(a)], axis=-1)


@register_shape("line")
def _line(n: int, s: float, rng: np.random.Generator | None) -> np.ndarray:
    x = np.linspace(-s, s, n) if n > 1 else np.zeros(1)
    return np.stack([x, np.zeros_like(x)], axis=-1)


@register_shape("random")
def _random(n: int, s: float, rng: np.random.Generator | None) -> np.ndarray:
    if rng is None:
        raise ValueError("the 'random' formation needs an rng (numpy.random.Generator)")
    return rng.uniform(-s, s, size=(n, 2))


def formation_means(
    shape: str,
    *,
    n_targets: int = 4,
    scale: float = 1.0,
    center: Sequence[float] = (0.0, 0.0),
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Target positions of a registered shape, shifted to ``center``.

    Parameters
    ----------
    shape : str
        A name of :data:`SHAPES`.
    n_targets : int
        Number of targets of the shapes without a fixed count.
    scale : float
        Size ``s`` in m (see the module table).
    center : (2,)
        Centre, m.
    rng : numpy.random.Generator
        Required by ``"random"``.

    Returns
    -------
    positions : array, shape (n, 2)
    """
    fn = SHAPES.get(shape)
    if fn is None:
        raise ValueError(f"unknown formation shape {shape!r}; choose one of {(*SHAPES, 'custom')}")
    return fn(n_targets, float(scale), rng) + np.asarray(center, dtype=np.float64)
