"""What a frame shows (:class:`Scene`, world units) and the world-to-pixel map."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture

__all__ = ["Scene", "ScreenTransform"]


def _position_mixture(name: str, mix: GaussianMixture | None) -> GaussianMixture | None:
    if mix is None:
        return None
    if not isinstance(mix, GaussianMixture):
        raise TypeError(f"Scene.{name} must be a GaussianMixture or None, got {type(mix).__name__}")
    if mix.batch_shape:
        raise ValueError(f"Scene.{name} must be an unbatched mixture, got batch {mix.batch_shape}")
    if mix.dim < 2:
        raise ValueError(f"Scene.{name} must have dimension >= 2 (position first), got {mix.dim}")
    if mix.dim > 2:
        mix = mix.marginal((0, 1))
    finite = (
        np.all(np.isfinite(mix.weights))
        and np.all(np.isfinite(mix.means))
        and np.all(np.isfinite(mix.covs))
    )
    if not finite:
        raise ValueError(f"Scene.{name} has non-finite weights, means or covariances")
    return mix


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything one frame shows, in world units (m, s).

    Parameters
    ----------
    bounds : (x_min, x_max, y_min, y_max)
        The arena in m; it fills the frame (aspect ratio kept, y up).
    agent_positions : array, shape (N, 2)
        Positions of the alive agents, m. Points outside the frame are clipped.
    agent_groups : int array, shape (N,)
        Group index per agent (``-1``: unassigned).
    n_groups : int
        Number of groups K (for the legend; colours come from the group index).
    targets : GaussianMixture or None
        Desired formation; drawn as crosses with covariance ellipses. A mixture of dimension
        ``d > 2`` is reduced to its position marginal (state dimensions 0 and 1), as are
        ``estimate`` and ``groups``.
    estimate : GaussianMixture or None
        The observer's PHD intensity; components drawn as ellipses with opacity by weight.
    groups : GaussianMixture or None
        Group statistics the commander sees (component ``k`` is group ``k``: weight = number of
        agents, mean, covariance).
    time : float
        Simulation time in s (legend).
    divergence : float or None
        Current divergence between swarm and formation (legend).
    caption : str
        Extra legend text.

    Raises
    ------
    ValueError, TypeError
        Naming the field, for non-finite or misshaped arrays, empty or inverted bounds, or
        mixtures that are batched or not at least 2-D.
    """

    bounds: tuple[float, float, float, float]
    agent_positions: np.ndarray
    agent_groups: np.ndarray
    n_groups: int
    targets: GaussianMixture | None = None
    estimate: GaussianMixture | None = None
    groups: GaussianMixture | None = None
    time: float = 0.0
    divergence: float | None = None
    caption: str = ""

    def __post_init__(self) -> None:
        b = np.asarray(self.bounds, dtype=np.float64)
        if b.shape != (4,) or not np.all(np.isfinite(b)):
            raise ValueError(f"Scene.bounds must be 4 finite numbers, got {self.bounds!r}")
        if not (b[1] > b[0] and b[3] > b[2]):
            raise ValueError(f"Scene.bounds must satisfy x_min < x_max and y_min < y_max, got {b}")
        object.__setattr__(self, "bounds", tuple(float(v) for v in b))
        pos = np.asarray(self.agent_positions, dtype=np.float64)
        if pos.size == 0:
            pos = pos.reshape(0, 2)
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise ValueError(f"Scene.agent_positions must have shape (N, 2), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("Scene.agent_positions must be finite (found NaN or inf)")
        grp = np.asarray(self.agent_groups)
        if grp.size == 0:
            grp = grp.reshape(0).astype(np.int64)
        if grp.shape != (pos.shape[0],):
            raise ValueError(
                f"Scene.agent_groups must have shape ({pos.shape[0]},), got {grp.shape}"
            )
        if not np.issubdtype(grp.dtype, np.integer):
            raise TypeError(f"Scene.agent_groups must be integers, got dtype {grp.dtype}")
        if isinstance(self.n_groups, bool) or not isinstance(self.n_groups, int | np.integer):
            raise TypeError(f"Scene.n_groups must be an int, got {type(self.n_groups).__name__}")
        if self.n_groups < 0:
            raise ValueError(f"Scene.n_groups must be non-negative, got {self.n_groups}")
        if not math.isfinite(float(self.time)):
            raise ValueError(f"Scene.time must be finite, got {self.time}")
        if self.divergence is not None and math.isnan(float(self.divergence)):
            raise ValueError("Scene.divergence is NaN")
        if not isinstance(self.caption, str):
            raise TypeError(f"Scene.caption must be a str, got {type(self.caption).__name__}")
        object.__setattr__(self, "agent_positions", pos)
        object.__setattr__(self, "agent_groups", grp.astype(np.int64, copy=False))
        object.__setattr__(self, "n_groups", int(self.n_groups))
        object.__setattr__(self, "time", float(self.time))
        for name in ("targets", "estimate", "groups"):
            object.__setattr__(self, name, _position_mixture(name, getattr(self, name)))

    @property
    def n_agents(self) -> int:
        """Number of alive agents ``N``."""
        return int(self.agent_positions.shape[0])


@dataclass(frozen=True)
class ScreenTransform:
    """World (m, y up) to pixel (column, row; row down) map keeping the aspect ratio.

    The arena is fitted into the frame below a top band of ``top`` px (the legend) and centred:
    ``col = offset_x + scale (x - x_min)``, ``row = offset_y + scale (y_max - y)`` with
    ``scale = min(W / (x_max - x_min), (H - top) / (y_max - y_min))`` px/m.
    """

    bounds: tuple[float, float, float, float]
    width: int
    height: int
    top: int = 0

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        x0, x1, y0, y1 = self.bounds
        return min(self.width / (x1 - x0), (self.height - self.top) / (y1 - y0))

    @property
    def offset(self) -> tuple[float, float]:
        """Pixel position of the arena's top-left corner ``(x_min, y_max)``."""
        x0, x1, y0, y1 = self.bounds
        s = self.scale
        return (
            0.5 * (self.width - s * (x1 - x0)),
            self.top + 0.5 * (self.height - self.top - s * (y1 - y0)),
        )

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates ``(..., 2)`` = (column, row) of world points ``(..., 2)``.

        Pixel ``(c, r)`` covers ``[c, c+1) x [r, r+1)``, so a point maps to pixel ``floor``.
        """
        xy = np.asarray(xy, dtype=np.float64)
        s = self.scale
        ox, oy = self.offset
        out = np.empty_like(xy)
        out[..., 0] = ox + s * (xy[..., 0] - self.bounds[0])
        out[..., 1] = oy + s * (self.bounds[3] - xy[..., 1])
        return out

    def to_world(self, px: np.ndarray) -> np.ndarray:
        """World coordinates of continuous pixel coordinates ``(..., 2)``."""
        px = np.asarray(px, dtype=np.float64)
        s = self.scale
        ox, oy = self.offset
        out = np.empty_like(px)
        out[..., 0] = self.bounds[0] + (px[..., 0] - ox) / s
        out[..., 1] = self.bounds[3] - (px[..., 1] - oy) / s
        return out

    def linear(self) -> np.ndarray:
        """The 2x2 linear part ``diag(s, -s)`` of the map (for covariances)."""
        s = self.scale
        return np.array([[s, 0.0], [0.0, -s]])
