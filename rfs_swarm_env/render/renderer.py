"""Frames of the swarm: agents, targets, the observer's PHD estimate and the group statistics.

The renderer is a thin layer over numpy: every primitive (agent dots, ellipse outlines, target
crosses, the intensity heat map) is rasterised by vectorised pixel writes into a padded canvas of
packed ``0xRRGGBB`` pixels, with no Python loop over agents or components. pygame-ce only renders
the legend text, upscales the heat map (bilinear) and drives the ``"human"`` window; it is
imported lazily (the first time a :class:`SwarmRenderer` draws), never when this module is
imported, and a ``"human"`` window on a machine without a display uses SDL's dummy driver.

What a frame shows (drawn in this order):

* the arena ``Scene.bounds`` on a white background below a two-line legend band, with a light
  1-2-5 grid and a grey letterbox outside the arena (aspect ratio kept, y pointing up);
* optionally the intensity as a heat map (a sequential colour map, :data:`HEATMAP_COLOURS`:
  white at zero through yellow, orange, red and purple to dark violet at the frame's peak; the
  intensity smoothed at the heat-map resolution, evaluated by :func:`grid_intensity`), with a
  colour scale from 0 to the peak in agents/m^2 on a third legend line;
* the target formation's covariance ellipses (black, ``ellipse_sigma``-sigma);
* the group statistics the commander sees as ellipses in the group's colour (component ``k`` of
  ``Scene.groups`` is group ``k``; weight-zero groups are skipped);
* the observer's PHD components as dark purple ellipses (dashed when longer than 48 px) whose
  opacity ``0.15 + 0.85 min(w, 1)`` grows with the component weight ``w``;
* the agents as dots coloured by group (Okabe-Ito palette, colour-blind safe; grey for
  unassigned agents), with a dark rim so that they stay visible on the heat map;
* the targets' means as black crosses;
* the legend: time, number of agents, groups, divergence, caption; and a key to the symbols
  (black: targets, thick rings: groups, thin purple rings: PHD components).

Points outside the frame (agents that left the arena, far or huge ellipses, even ``1e308``) are
clipped, never an error. :func:`write_video` and the streaming :class:`VideoWriter` encode frames
to mp4 with imageio-ffmpeg (the ``video`` extra).
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any, ClassVar

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture

__all__ = [
    "GROUP_PALETTE",
    "RENDER_MODES",
    "Scene",
    "SceneRendering",
    "ScreenTransform",
    "SwarmRenderer",
    "VideoWriter",
    "grid_intensity",
    "group_colours",
    "write_video",
]

RENDER_MODES: tuple[str, ...] = ("human", "rgb_array")

#: Group colours (RGB), the Okabe-Ito colour-blind-safe palette without black (black is the
#: targets' colour); group ``k`` gets ``GROUP_PALETTE[k % 7]``.
GROUP_PALETTE: np.ndarray = np.array(
    [
        (0, 114, 178),  # blue
        (230, 159, 0),  # orange
        (0, 158, 115),  # bluish green
        (213, 94, 0),  # vermillion
        (204, 121, 167),  # reddish purple
        (86, 180, 233),  # sky blue
        (240, 228, 66),  # yellow
    ],
    dtype=np.uint8,
)
UNASSIGNED_COLOUR: tuple[int, int, int] = (150, 150, 150)
TARGET_COLOUR: tuple[int, int, int] = (0, 0, 0)
ESTIMATE_COLOUR: tuple[int, int, int] = (70, 40, 90)
BACKGROUND_COLOUR: tuple[int, int, int] = (255, 255, 255)
OUTSIDE_COLOUR: tuple[int, int, int] = (228, 228, 228)
GRID_COLOUR: tuple[int, int, int] = (225, 225, 225)
RIM_COLOUR: tuple[int, int, int] = (40, 40, 40)
HEATMAP_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 255, 255),  # zero intensity: the background
    (252, 236, 160),  # pale yellow
    (253, 174, 97),  # orange
    (240, 98, 82),  # red
    (187, 55, 112),  # magenta
    (113, 31, 129),  # purple
    (40, 12, 80),  # the peak: dark violet
)
"""Anchors of the heat map's sequential colour map (white, then magma-like), low to high."""

_MAX_ELLIPSE_SAMPLES = 4096  # outline samples per ellipse (cap, for ellipses >> the frame)
_HEATMAP_CELL = 10  # px per heat-map grid cell before bilinear upscaling
_MAX_GRID_PAIRS = 1 << 20  # (component, grid point) pairs per chunk of grid_intensity
_ENV_HEADLESS = "SDL_VIDEODRIVER"


def group_colours(groups: np.ndarray) -> np.ndarray:
    """RGB colour of every agent from its group index.

    Parameters
    ----------
    groups : int array, shape (N,)
        Group index per agent; negative means unassigned (grey).

    Returns
    -------
    uint8 array, shape (N, 3)
    """
    groups = np.asarray(groups)
    out = GROUP_PALETTE[np.mod(groups, len(GROUP_PALETTE))]
    out[groups < 0] = UNASSIGNED_COLOUR
    return out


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


# ---------------------------------------------------------------------- rasterisation (numpy)
# The canvas is a (W + 2M, H + 2M) uint32 array of packed 0xRRGGBB pixels in pygame's [x, y]
# layout, with a margin of M px on every side so that a stencil whose centre is within M - reach
# of the frame can be written without per-pixel bounds checks; the frame is its interior.
_MARGIN = 16
_MASKS = (0xFF0000, 0x00FF00, 0x0000FF, 0)


def _pack(rgb: np.ndarray | tuple[int, int, int]) -> np.ndarray:
    """Packed ``0xRRGGBB`` uint32 of RGB triples ``(..., 3)``."""
    c = np.asarray(rgb, dtype=np.uint32)
    return (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]


def _unpack(packed: np.ndarray) -> np.ndarray:
    """RGB float32 ``(..., 3)`` of packed pixels."""
    p = np.asarray(packed, dtype=np.uint32)
    return np.stack([(p >> 16) & 255, (p >> 8) & 255, p & 255], axis=-1).astype(np.float32)


def _blend_packed(dst: np.ndarray, src: np.ndarray, alpha256: np.ndarray) -> np.ndarray:
    """``dst + a (src - dst)`` per channel on packed pixels, ``a = alpha256 / 256``.

    Red and blue are blended together in one uint32 (``0xFF00FF`` lanes: each product stays
    below ``2^8 * 2^8`` within its 16-bit lane), green separately; exact to one unit in 256.
    """
    inv = np.uint32(256) - alpha256
    rb = ((dst & 0xFF00FF) * inv + (src & 0xFF00FF) * alpha256) >> 8
    g = ((dst & 0x00FF00) * inv + (src & 0x00FF00) * alpha256) >> 8
    return (rb & 0xFF00FF) | (g & 0x00FF00)


def _disc_offsets(radius: float) -> np.ndarray:
    """Integer pixel offsets ``(S, 2)`` of a filled disc of the given radius."""
    r = math.ceil(radius)
    g = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(g, g, indexing="ij")
    inside = dx**2 + dy**2 <= radius**2 + 1e-9
    return np.stack([dx[inside], dy[inside]], axis=-1)


def _cross_offsets(half: int, thickness: int) -> np.ndarray:
    """Offsets ``(S, 2)`` of an x-shaped cross with arms of ``half`` px."""
    t = np.arange(-half, half + 1)
    base = np.concatenate([np.stack([t, t], -1), np.stack([t, -t], -1)])
    if thickness > 1:
        base = np.concatenate([base, base + np.array([1, 0])])
    return np.unique(base, axis=0)


class _Canvas:
    """Padded packed-pixel canvas with vectorised stencil writes."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height, self.margin = width, height, _MARGIN
        self.stride = height + 2 * _MARGIN
        self.pixels = np.empty((width + 2 * _MARGIN, self.stride), dtype=np.uint32)
        self.flat = self.pixels.reshape(-1)

    @property
    def interior(self) -> np.ndarray:
        """The frame, shape (W, H), a view."""
        m = self.margin
        return self.pixels[m : m + self.width, m : m + self.height]

    def stamp(
        self,
        centres: np.ndarray,
        offsets: np.ndarray,
        colours: np.ndarray,
        alpha: np.ndarray | None = None,
    ) -> None:
        """Write a pixel stencil at every centre, clipped to the frame.

        Parameters
        ----------
        centres : float array, shape (P, 2)
            Continuous pixel coordinates (column, row); any value, finite or not, is allowed:
            centres farther than the margin from the frame are skipped.
        offsets : int array, shape (S, 2)
            The stencil; ``max |offset| < margin``.
        colours : uint32 array, shape () or (P,)
            Packed colours.
        alpha : float array, shape (P,), optional
            Opacity in [0, 1] per centre (blended over the canvas); opaque if omitted.
        """
        if centres.shape[0] == 0 or offsets.shape[0] == 0:
            return
        reach = int(np.max(np.abs(offsets)))
        lo = -(self.margin - reach - 1)
        hi_x, hi_y = self.width + self.margin - reach - 1, self.height + self.margin - reach - 1
        cx, cy = centres[:, 0], centres[:, 1]
        keep = (cx >= lo) & (cx < hi_x) & (cy >= lo) & (cy < hi_y)
        if not np.any(keep):
            return
        ci = np.floor(centres[keep]).astype(np.intp) + self.margin
        base = ci[:, 0] * self.stride + ci[:, 1]
        idx = (base[:, None] + (offsets[:, 0] * self.stride + offsets[:, 1])[None, :]).reshape(-1)
        S = offsets.shape[0]
        col = np.asarray(colours, dtype=np.uint32)
        if col.ndim == 1:
            col = np.repeat(col[keep], S)
        if alpha is None:
            self.flat[idx] = col
            return
        a = np.rint(256.0 * np.clip(np.asarray(alpha, dtype=np.float64)[keep], 0.0, 1.0))
        a = np.repeat(a.astype(np.uint32), S)
        self.flat[idx] = _blend_packed(self.flat[idx], col, a)


def _ellipse_outlines(
    mix: GaussianMixture,
    transform: ScreenTransform,
    n_sigma: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample the ``n_sigma`` covariance ellipses of all components, about one sample per pixel.

    The ellipse of component ``i`` is ``{m_i + n_sigma V_i diag(sqrt(lambda_i)) u : |u| = 1}``
    with ``P_i = V_i diag(lambda_i) V_i^T`` (``eigh``, in pixel coordinates). Zero-weight
    components and ellipses whose bounding box misses the frame are skipped. Each ellipse gets
    ``ceil`` of its pixel perimeter (Ramanujan's approximation) samples, at least 8 and at most
    ``_MAX_ELLIPSE_SAMPLES`` (an ellipse much larger than the frame is then drawn dotted).

    Returns
    -------
    points : float array, shape (P, 2)
        Continuous pixel coordinates (column, row).
    owner : int array, shape (P,)
        Component index of each sample.
    index : int array, shape (P,)
        Sample index along its ellipse (for dashes).
    count : int array, shape (P,)
        Number of samples of its ellipse (about its perimeter in px).
    """
    W, H = transform.width, transform.height
    empty = (np.zeros((0, 2)), np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.intp))
    if mix.n_components == 0:
        return empty
    lin = transform.linear()
    with np.errstate(over="ignore", invalid="ignore"):  # far or huge: inf, dropped below
        centres = transform.to_pixels(mix.means)  # (J, 2)
        P_px = lin @ mix.covs @ lin.T  # (J, 2, 2)
        P_px = 0.5 * (P_px + np.swapaxes(P_px, -1, -2))
        half = n_sigma * np.sqrt(np.clip(np.diagonal(P_px, axis1=-2, axis2=-1), 0.0, None))
    visible = (
        (mix.weights > 0)
        & np.all(np.isfinite(centres), axis=-1)
        & np.all(np.isfinite(half), axis=-1)
        & (centres[:, 0] + half[:, 0] >= -1)
        & (centres[:, 0] - half[:, 0] <= W + 1)
        & (centres[:, 1] + half[:, 1] >= -1)
        & (centres[:, 1] - half[:, 1] <= H + 1)
    )
    idx = np.flatnonzero(visible)
    if idx.size == 0:
        return empty
    lam, V = np.linalg.eigh(P_px[idx])
    ax = n_sigma * np.sqrt(np.clip(lam, 0.0, None))  # (E, 2) semi-axes in px
    L = V * ax[:, None, :]  # (E, 2, 2): columns are the scaled principal axes
    a, b = ax[:, 0], ax[:, 1]
    perim = np.pi * (3.0 * (a + b) - np.sqrt((3.0 * a + b) * (a + 3.0 * b)))
    n = np.clip(np.ceil(perim), 8, _MAX_ELLIPSE_SAMPLES).astype(np.intp)
    owner = np.repeat(np.arange(idx.size), n)
    starts = np.cumsum(n) - n
    k = np.arange(owner.size) - starts[owner]
    t = (2.0 * np.pi / n)[owner] * k
    ct, st = np.cos(t), np.sin(t)
    pts = np.empty((owner.size, 2))
    pts[:, 0] = centres[idx, 0][owner] + L[:, 0, 0][owner] * ct + L[:, 0, 1][owner] * st
    pts[:, 1] = centres[idx, 1][owner] + L[:, 1, 0][owner] * ct + L[:, 1, 1][owner] * st
    return pts, idx[owner], k, n[owner]


def grid_intensity(
    mix: GaussianMixture, xs: np.ndarray, ys: np.ndarray, *, cutoff: float = 5.0
) -> np.ndarray:
    """A 2-D mixture's intensity on the grid ``xs x ys``, each component only near its mean.

    .. math::  \\nu(x_a, y_b) = \\sum_{j:\\,|x_a - m_{j,x}| \\le c \\sigma_{j,x},\\;
               |y_b - m_{j,y}| \\le c \\sigma_{j,y}} w_j \\, \\mathcal N((x_a, y_b); m_j, P_j)

    with ``sigma_{j,x} = sqrt(P_j[0, 0])`` (likewise y) and ``c = cutoff``: component ``j`` is
    evaluated only on the grid points inside its ``c``-sigma bounding box, outside of which its
    density is below ``exp(-c^2 / 2)`` of its peak (``3.7e-6`` for ``c = 5``). The
    (component, point) pairs are a ragged batch (``np.repeat``) and the sum is one
    ``np.bincount``, so the cost follows the boxes' total area rather than ``J x grid size``:
    for a swarm estimate of 100 compact components this is 10-20 times less work than
    :meth:`GaussianMixture.pdf` at every grid point (the reference it is tested against).

    Parameters
    ----------
    mix : GaussianMixture
        Unbatched, ``d = 2``, positive-definite covariances.
    xs : array, shape (A,)
        Increasing, evenly spaced x coordinates.
    ys : array, shape (B,)
        Evenly spaced y coordinates (increasing or decreasing).
    cutoff : float
        Box half-width in marginal standard deviations, > 0.

    Returns
    -------
    array, shape (A, B)
        ``nu(xs[a], ys[b])``, agents per unit area.
    """
    if mix.batch_shape or mix.dim != 2:
        raise ValueError("grid_intensity needs an unbatched 2-D mixture")
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    A, B = xs.size, ys.size
    live = mix.weights > 0
    w, m, P = mix.weights[live], mix.means[live], mix.covs[live]
    if w.size == 0 or A == 0 or B == 0:
        return np.zeros((A, B))
    with np.errstate(over="ignore", invalid="ignore"):  # huge or far components: empty boxes
        det = P[:, 0, 0] * P[:, 1, 1] - P[:, 0, 1] ** 2
        if not np.all(det > 0):
            raise ValueError("grid_intensity needs positive-definite covariances")
        ix0, nx = _grid_box(m[:, 0], np.sqrt(P[:, 0, 0]), xs, cutoff)
        iy0, ny = _grid_box(m[:, 1], np.sqrt(P[:, 1, 1]), ys, cutoff)
        coef = np.stack(
            [
                P[:, 1, 1] / det,
                -2.0 * P[:, 0, 1] / det,
                P[:, 0, 0] / det,
                w / (2 * np.pi) / np.sqrt(det),
            ]
        )  # (4, J): quadratic form of P^{-1} and the normalised weight
    n_pairs = nx * ny
    out = np.zeros(A * B)
    # components in chunks of at most _MAX_GRID_PAIRS (component, point) pairs: bounded memory
    ends = np.cumsum(n_pairs)
    cuts = np.searchsorted(ends, np.arange(1, ends[-1] // _MAX_GRID_PAIRS + 1) * _MAX_GRID_PAIRS)
    bounds = np.unique(np.concatenate([[0], cuts + 1, [w.size]]).clip(0, w.size))
    for lo, hi in itertools.pairwise(bounds):
        sel = np.arange(lo, hi)
        owner = np.repeat(sel, n_pairs[sel])
        if owner.size == 0:
            continue
        local = np.arange(owner.size) - (np.cumsum(n_pairs[sel]) - n_pairs[sel])[owner - lo]
        ny_o = ny[owner]
        ix = ix0[owner] + local // ny_o
        iy = iy0[owner] + local % ny_o
        dx = xs[ix] - m[owner, 0]
        dy = ys[iy] - m[owner, 1]
        c = coef[:, owner]
        val = c[3] * np.exp(-0.5 * (c[0] * dx * dx + c[1] * dx * dy + c[2] * dy * dy))
        out += np.bincount(ix * B + iy, weights=val, minlength=A * B)
    return out.reshape(A, B)


def _grid_box(
    mean: np.ndarray, std: np.ndarray, grid: np.ndarray, cutoff: float
) -> tuple[np.ndarray, np.ndarray]:
    """First index and number of the evenly spaced ``grid`` points within ``cutoff * std`` of
    ``mean`` (per component; grid increasing or decreasing)."""
    step = (grid[-1] - grid[0]) / (grid.size - 1) if grid.size > 1 else 1.0
    lo = (mean - cutoff * std - grid[0]) / step
    hi = (mean + cutoff * std - grid[0]) / step
    if step < 0:
        lo, hi = hi, lo
    first = np.clip(np.ceil(np.nan_to_num(lo, posinf=grid.size, neginf=0)), 0, grid.size)
    last = np.clip(np.floor(np.nan_to_num(hi, posinf=grid.size, neginf=-1)) + 1, 0, grid.size)
    first = first.astype(np.intp)
    return first, np.maximum(last.astype(np.intp) - first, 0)


def _nice_step(span: float, target_lines: int = 8) -> float:
    """A 1-2-5 grid spacing giving about ``target_lines`` lines over ``span``."""
    raw = span / target_lines
    mag = 10.0 ** math.floor(math.log10(raw))
    for f in (1.0, 2.0, 5.0, 10.0):
        if raw <= f * mag:
            return f * mag
    return 10.0 * mag


def _heatmap_lut() -> np.ndarray:
    """(256, 3) uint8: :data:`HEATMAP_COLOURS` interpolated linearly, level 0 to 255."""
    anchors = np.array(HEATMAP_COLOURS, dtype=np.float64)
    at = np.linspace(0.0, 255.0, anchors.shape[0])
    levels = np.arange(256.0)
    lut = np.stack([np.interp(levels, at, anchors[:, c]) for c in range(3)], axis=-1)
    return np.rint(lut).astype(np.uint8)


def _import_pygame(headless_display: bool) -> ModuleType:
    """Import pygame-ce lazily; on a machine without a display use SDL's dummy video driver."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if (
        headless_display
        and sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
    ):
        os.environ.setdefault(_ENV_HEADLESS, "dummy")
    try:
        import pygame
    except ImportError as exc:  # pragma: no cover - pygame-ce is a core dependency
        raise ImportError(
            "rendering needs pygame-ce (`pip install pygame-ce`; not the `pygame` package)"
        ) from exc
    return pygame


class SwarmRenderer:
    """Draw :class:`Scene` objects as RGB frames or in a window.

    Parameters
    ----------
    render_mode : {"rgb_array", "human"}
        ``"rgb_array"``: :meth:`render` returns an ``(H, W, 3)`` uint8 frame (no window, no
        display needed). ``"human"``: draws into a pygame window at ``fps`` and returns None;
        without a display (``DISPLAY``/``WAYLAND_DISPLAY`` unset on Linux) SDL's ``dummy`` video
        driver is used, so it runs headless too. pygame has one window per process.
    width, height : int
        Frame size in pixels (>= 64 each).
    fps : int
        Frame rate of the ``"human"`` window (and the ``render_fps`` of videos), > 0.
    show_heatmap : bool
        Draw the intensity (see ``heatmap_source``) as a heat map, evaluated by
        :func:`grid_intensity` at the centres of ``10 x 10`` px cells and bilinearly upscaled;
        the intensity is smoothed by ``N(0, (h/2)^2 I)`` (``h`` the cell size in m, so that
        components narrower than a cell still show) and normalised to its peak in the frame
        (the legend states the peak in agents/m^2).
    show_estimate : bool
        Draw the observer's PHD components (``Scene.estimate``).
    heatmap_source : {"auto", "estimate", "groups", "targets"}
        Which intensity the heat map shows; ``"auto"``: the estimate if the scene has one, else
        the groups. Nothing is drawn when the chosen mixture is absent.
    ellipse_sigma : float
        Ellipses are drawn at this many standard deviations (1 or 2 are usual), > 0.
    agent_radius : float
        Radius of the agent dots in px, >= 0.5.
    show_grid : bool
        Light 1-2-5 grid in world units (spacing in the legend).

    Raises
    ------
    ValueError, TypeError
        Naming the offending argument.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES)}

    def __init__(
        self,
        render_mode: str,
        width: int = 640,
        height: int = 640,
        *,
        fps: int = 30,
        show_heatmap: bool = False,
        show_estimate: bool = True,
        heatmap_source: str = "auto",
        ellipse_sigma: float = 2.0,
        agent_radius: float = 3.0,
        show_grid: bool = True,
    ) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
        for name, val in (("width", width), ("height", height), ("fps", fps)):
            if isinstance(val, bool) or not isinstance(val, int | np.integer):
                raise TypeError(f"{name} must be an int, got {type(val).__name__}")
        if width < 64 or height < 64:
            raise ValueError(f"width and height must be >= 64 px, got {width} x {height}")
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if heatmap_source not in ("auto", "estimate", "groups", "targets"):
            raise ValueError(
                "heatmap_source must be 'auto', 'estimate', 'groups' or 'targets', "
                f"got {heatmap_source!r}"
            )
        if not (math.isfinite(ellipse_sigma) and ellipse_sigma > 0):
            raise ValueError(f"ellipse_sigma must be positive, got {ellipse_sigma}")
        if not (math.isfinite(agent_radius) and agent_radius >= 0.5):
            raise ValueError(f"agent_radius must be >= 0.5 px, got {agent_radius}")
        self.render_mode = render_mode
        self.width = int(width)
        self.height = int(height)
        self.fps = int(fps)
        self.show_heatmap = bool(show_heatmap)
        self.show_estimate = bool(show_estimate)
        self.heatmap_source = heatmap_source
        self.ellipse_sigma = float(ellipse_sigma)
        self.agent_radius = float(agent_radius)
        self.show_grid = bool(show_grid)
        self._dot = _disc_offsets(self.agent_radius)
        rim = _disc_offsets(self.agent_radius + 1.0)
        inner = np.sum(rim**2, axis=1) <= self.agent_radius**2 + 1e-9
        self._rim = rim[~inner]  # the annulus only: the dot is drawn over the rest
        arm = max(3, round(1.7 * self.agent_radius))
        self._cross = _cross_offsets(arm, 2)
        self._thick = np.array([[0, 0], [1, 0], [0, 1]])
        self._thin = np.array([[0, 0], [1, 0]])
        self._packed_lut = _pack(_heatmap_lut())
        self._packed_palette = _pack(GROUP_PALETTE)
        self._canvas = _Canvas(self.width, self.height)
        self._heat_peak = 0.0
        self._font_size = max(16, self.height // 30)
        self._line_pitch = int(0.8 * self._font_size) + 1  # px (pygame's default font)
        # px band above the arena: 2 text lines, a third for the heat map's colour scale
        self.legend_height = (3 if self.show_heatmap else 2) * self._line_pitch + 6
        self._pygame: ModuleType | None = None
        self._font: Any = None
        self._surface: Any = None
        self._window: Any = None
        self._clock: Any = None

    # ------------------------------------------------------------------ pygame state
    def _ensure_pygame(self) -> ModuleType:
        if self._pygame is None:
            pg = _import_pygame(headless_display=self.render_mode == "human")
            pg.font.init()
            self._pygame = pg
            self._font = pg.font.Font(None, self._font_size)
            self._surface = pg.Surface((self.width, self.height), 0, 32, masks=_MASKS)
        return self._pygame

    def _ensure_window(self) -> None:
        pg = self._ensure_pygame()
        if self._window is None:
            pg.display.init()
            pg.display.set_caption("rfs_swarm_env")
            self._window = pg.display.set_mode((self.width, self.height))
            self._clock = pg.time.Clock()

    # ------------------------------------------------------------------ drawing
    def render(self, scene: Scene) -> np.ndarray | None:
        """Draw one frame.

        Parameters
        ----------
        scene : Scene

        Returns
        -------
        uint8 array, shape (H, W, 3), for ``"rgb_array"``; None for ``"human"``.
        """
        if not isinstance(scene, Scene):
            raise TypeError(f"render() needs a Scene, got {type(scene).__name__}")
        pg = self._ensure_pygame()
        self._rasterise(scene)
        surf = self._surface
        pg.surfarray.blit_array(surf, self._canvas.interior)
        self._draw_legend(surf, scene)
        if self.render_mode == "human":
            self._ensure_window()
            self._window.blit(surf, (0, 0))
            for event in pg.event.get():
                if event.type == pg.QUIT:
                    self.close()
                    return None
            pg.display.flip()
            self._clock.tick(self.fps)
            return None
        packed = pg.surfarray.pixels2d(surf).T  # (H, W) view of 0xRRGGBB pixels
        frame = np.empty((self.height, self.width, 3), dtype=np.uint8)
        frame[..., 0] = packed >> 16  # assignment to uint8 keeps the low byte
        frame[..., 1] = packed >> 8
        frame[..., 2] = packed
        del packed  # release the surface lock before the next frame
        return frame

    def transform(self, bounds: tuple[float, float, float, float]) -> ScreenTransform:
        """The world-to-pixel map of a scene with these bounds (below the legend band)."""
        return ScreenTransform(tuple(bounds), self.width, self.height, self.legend_height)

    def _rasterise(self, scene: Scene) -> None:
        """Everything but the legend text, into ``self._canvas`` (packed pixels)."""
        W, H = self.width, self.height
        tr = self.transform(scene.bounds)
        cv = self._canvas
        img = cv.interior
        img[...] = _pack(BACKGROUND_COLOUR)
        (c0, r0), s = tr.offset, tr.scale
        x0, x1, y0, y1 = scene.bounds
        ic0, ir0 = int(np.floor(c0)), int(np.floor(r0))
        ic1 = min(int(np.ceil(c0 + s * (x1 - x0))), W)
        ir1 = min(int(np.ceil(r0 + s * (y1 - y0))), H)

        self._heat_peak = 0.0
        if self.show_heatmap:
            self._draw_heatmap(img, scene, tr)
        if self.show_grid:
            step = _nice_step(max(x1 - x0, y1 - y0))
            gx = np.arange(math.ceil(x0 / step), math.floor(x1 / step) + 1) * step
            gy = np.arange(math.ceil(y0 / step), math.floor(y1 / step) + 1) * step
            cols = np.clip(np.floor(c0 + s * (gx - x0)).astype(np.intp), 0, W - 1)
            rows = np.clip(np.floor(r0 + s * (y1 - gy)).astype(np.intp), 0, H - 1)
            grid = np.array(GRID_COLOUR, dtype=np.float32)
            for sl in (np.s_[cols, ir0:ir1], np.s_[ic0:ic1, rows]):  # vertical, horizontal lines
                img[sl] = _pack(np.minimum(_unpack(img[sl]), grid).astype(np.uint8))
        # letterbox outside the arena, and the arena's border
        out = _pack(OUTSIDE_COLOUR)
        img[:ic0] = out
        img[ic1:] = out
        img[:, :ir0] = out
        img[:, ir1:] = out
        border = _pack((120, 120, 120))
        img[ic0, ir0:ir1] = border
        img[ic1 - 1, ir0:ir1] = border
        img[ic0:ic1, ir0] = border
        img[ic0:ic1, ir1 - 1] = border

        sig = self.ellipse_sigma
        if scene.targets is not None and scene.targets.n_components:
            pts, _, _, _ = _ellipse_outlines(scene.targets, tr, sig)
            cv.stamp(pts, self._thin, _pack(TARGET_COLOUR))
        if scene.groups is not None and scene.groups.n_components:
            pts, owner, _, _ = _ellipse_outlines(scene.groups, tr, sig)
            cv.stamp(pts, self._thick, self._packed_palette[owner % len(GROUP_PALETTE)])
        if self.show_estimate and scene.estimate is not None and scene.estimate.n_components:
            est = scene.estimate
            pts, owner, k, count = _ellipse_outlines(est, tr, sig)
            # dashes of 6 px on ellipses longer than 48 px (small ones would look like noise)
            keep = (count < 48) | ((k // 6) % 2 == 0)
            alpha = 0.15 + 0.85 * np.clip(est.weights[owner[keep]], 0.0, 1.0)
            cv.stamp(pts[keep], self._thin, _pack(ESTIMATE_COLOUR), alpha=alpha)
        if scene.n_agents:
            with np.errstate(over="ignore"):  # agents far away map to +-inf: skipped by stamp
                centres = tr.to_pixels(scene.agent_positions)
            g = scene.agent_groups
            colours = np.where(
                g >= 0, self._packed_palette[g % len(GROUP_PALETTE)], _pack(UNASSIGNED_COLOUR)
            )
            cv.stamp(centres, self._rim, _pack(RIM_COLOUR))
            cv.stamp(centres, self._dot, colours)
        if scene.targets is not None and scene.targets.n_components:
            tgt = scene.targets
            with np.errstate(over="ignore"):
                centres = tr.to_pixels(tgt.means[tgt.weights > 0])
            cv.stamp(centres, self._cross, _pack(TARGET_COLOUR))

    def _heatmap_mixture(self, scene: Scene) -> GaussianMixture | None:
        src = self.heatmap_source
        if src == "auto":
            return scene.estimate if scene.estimate is not None else scene.groups
        return getattr(scene, src)

    def _draw_heatmap(self, img: np.ndarray, scene: Scene, tr: ScreenTransform) -> None:
        """Intensity at coarse cell centres (:func:`grid_intensity`), colour-mapped, upscaled.

        The grid has ``ceil(W / c) x ceil(H / c)`` cells with ``c = _HEATMAP_CELL`` px; pygame's
        ``smoothscale`` interpolates it bilinearly to the frame.
        """
        mix = self._heatmap_mixture(scene)
        if mix is None or mix.n_components == 0:
            return
        live = mix.weights > 0
        if not np.any(live):
            return
        W, H = self.width, self.height
        gw, gh = -(-W // _HEATMAP_CELL), -(-H // _HEATMAP_CELL)
        cx = (np.arange(gw) + 0.5) * (W / gw)  # cell centres, px
        cy = (np.arange(gh) + 0.5) * (H / gh)
        xs = tr.to_world(np.stack([cx, np.zeros(gw)], axis=-1))[:, 0]
        ys = tr.to_world(np.stack([np.zeros(gh), cy], axis=-1))[:, 1]  # decreasing
        # anti-aliasing: the intensity smoothed by N(0, (h/2)^2 I), h = cell size in m, so that
        # components narrower than a cell are not missed between cell centres
        h = _HEATMAP_CELL / tr.scale
        mix = GaussianMixture(
            mix.weights[live],
            mix.means[live],
            mix.covs[live] + (0.25 * h * h) * np.eye(2),
            validate=False,
        )
        try:
            dens = grid_intensity(mix, xs, ys)
        except ValueError:  # a singular covariance (validate=False input): no heat map
            return
        peak = float(np.max(dens))
        if not (peak > 0 and math.isfinite(peak)):
            return
        self._heat_peak = peak
        level = np.clip(np.rint(255.0 * dens / peak), 0, 255).astype(np.intp)
        pg = self._ensure_pygame()
        small = pg.Surface((gw, gh), 0, 32, masks=_MASKS)
        pg.surfarray.blit_array(small, self._packed_lut[level])
        big = pg.transform.smoothscale(small, (W, H))
        img[...] = pg.surfarray.pixels2d(big)

    def _draw_legend(self, surf: Any, scene: Scene) -> None:
        line1, line2 = self.legend_text(scene)
        font, lh = self._font, self._line_pitch
        surf.blit(font.render(line1, True, (0, 0, 0)), (6, 3))
        surf.blit(font.render(line2, True, (70, 70, 70)), (6, 3 + lh))
        if self.show_heatmap:
            self._draw_colour_scale(surf, scene, 3 + 2 * lh)

    def legend_text(self, scene: Scene) -> tuple[str, str]:
        """The legend's two text lines: the scene's state, and the key to the symbols."""
        parts = [f"t = {scene.time:.3f} s", f"agents: {scene.n_agents}"]
        if scene.n_groups:
            parts.append(f"groups: {scene.n_groups}")
        if scene.divergence is not None:
            parts.append(f"D = {float(scene.divergence):.4g}")
        if scene.caption:
            parts.append(scene.caption)
        line1 = "   ".join(parts)
        # the key names what is drawn: colour and line weight (every ellipse is a solid ring,
        # only PHD components larger than 48 px are dashed)
        key = [f"\u00d7 black: targets ({self.ellipse_sigma:g}\u03c3)", "thick: groups"]
        if self.show_estimate and scene.estimate is not None:
            key.append(f"thin purple: PHD (mass {float(scene.estimate.mass):.1f})")
        if self.show_grid:
            x0, x1, y0, y1 = scene.bounds
            key.append(f"grid {_nice_step(max(x1 - x0, y1 - y0)):g} m")
        return line1, "   ".join(key)

    def _draw_colour_scale(self, surf: Any, scene: Scene, y: int) -> None:
        """Third legend line: the heat map's source, its colour bar from 0 to the peak."""
        pg, font = self._ensure_pygame(), self._font
        mix = self._heatmap_mixture(scene)
        source = self.heatmap_source
        if source == "auto":
            source = "estimate" if scene.estimate is not None else "groups"
        label = font.render(f"heat map ({source}, agents/m\u00b2): 0", True, (70, 70, 70))
        surf.blit(label, (6, y))
        x = 6 + label.get_width() + 4
        bar_w = max(16, min(160, self.width // 4))
        bar_h = max(4, self._line_pitch - 4)
        if x + bar_w >= self.width:
            return
        columns = np.rint(np.linspace(0, 255, bar_w)).astype(np.intp)
        bar = np.repeat(self._packed_lut[columns][:, None], bar_h, axis=1)
        small = pg.Surface((bar_w, bar_h), 0, 32, masks=_MASKS)
        pg.surfarray.blit_array(small, bar)
        surf.blit(small, (x, y + 2))
        pg.draw.rect(surf, (120, 120, 120), (x, y + 2, bar_w, bar_h), 1)
        peak = f"{self._heat_peak:.3g}" if mix is not None and self._heat_peak > 0 else "(none)"
        surf.blit(font.render(peak, True, (70, 70, 70)), (x + bar_w + 4, y))

    def close(self) -> None:
        """Close the window (``"human"``); safe to call more than once."""
        if self._window is not None and self._pygame is not None:
            self._pygame.display.quit()
        self._window = None
        self._clock = None


class SceneRendering:
    """Rendering of the API adapters: a :class:`SwarmRenderer` created on the first frame.

    Mixed into :class:`~rfs_swarm_env.envs.gymnasium_env.RFSSwarmEnv` and
    :class:`~rfs_swarm_env.RFSSwarmParallelEnv`, which provide ``render_mode``,
    ``metadata["render_fps"]``, ``_render_size`` (width, height in px), ``_show_heatmap`` and
    ``scene()``. The renderer (pygame surfaces, a window) is dropped when the env is pickled
    and re-created on demand.
    """

    _renderer: SwarmRenderer | None = None

    def _draw(self) -> np.ndarray | None:
        """Draw ``self.scene()``: an ``(H, W, 3)`` uint8 frame (``"rgb_array"``) or None."""
        if self._renderer is None:
            w, h = self._render_size  # type: ignore[attr-defined]
            self._renderer = SwarmRenderer(
                self.render_mode,  # type: ignore[attr-defined]
                w,
                h,
                fps=self.metadata["render_fps"],  # type: ignore[attr-defined]
                show_heatmap=self._show_heatmap,  # type: ignore[attr-defined]
            )
        return self._renderer.render(self.scene())  # type: ignore[attr-defined]

    def close(self) -> None:
        """Close the renderer (window); safe to call more than once."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle
        return state


# ---------------------------------------------------------------------- video
def _import_imageio_ffmpeg() -> ModuleType:
    from rfs_swarm_env.utils.extras import require_extra

    require_extra("video", "writing videos")  # MissingExtraError, one line naming the extra
    import imageio_ffmpeg

    return imageio_ffmpeg


class VideoWriter:
    """Stream RGB frames to an mp4 (H.264, yuv420p) with imageio-ffmpeg; O(1) memory.

    Use as a context manager::

        with VideoWriter("swarm.mp4", fps=30) as video:
            video.append(frame)          # (H, W, 3) uint8, all frames the same size

    Odd frame sizes are padded by one white row/column (H.264 needs even sizes).

    Parameters
    ----------
    path : str or Path
        Output file; its parent directory is created if missing.
    fps : float
        Frames per second, > 0.
    quality : int
        imageio-ffmpeg quality 0..10 (10 best).
    """

    def __init__(self, path: str | os.PathLike[str], fps: float = 30, *, quality: int = 7) -> None:
        if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if not (isinstance(quality, int) and 0 <= quality <= 10):
            raise ValueError(f"quality must be an int in [0, 10], got {quality!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.quality = quality
        self.n_frames = 0
        self._gen: Any = None
        self._shape: tuple[int, int] | None = None

    def append(self, frame: np.ndarray) -> None:
        """Add one ``(H, W, 3)`` uint8 frame."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(
                f"frames must be (H, W, 3) uint8 arrays, got shape {frame.shape} "
                f"dtype {frame.dtype}"
            )
        if frame.shape[0] < 2 or frame.shape[1] < 2:
            raise ValueError(f"frames must be at least 2 x 2 px, got {frame.shape[:2]}")
        if self._shape is None:
            self._start(frame.shape[0], frame.shape[1])
        elif frame.shape[:2] != self._shape:
            raise ValueError(
                f"all frames must have the same size; first was {self._shape}, "
                f"frame {self.n_frames} is {frame.shape[:2]}"
            )
        h, w = frame.shape[0], frame.shape[1]
        if h % 2 or w % 2:
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
        self._gen.send(np.ascontiguousarray(frame))
        self.n_frames += 1

    def _start(self, h: int, w: int) -> None:
        iio = _import_imageio_ffmpeg()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._shape = (h, w)
        self._gen = iio.write_frames(
            str(self.path),
            (w + w % 2, h + h % 2),
            fps=self.fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            quality=self.quality,
            macro_block_size=1,
            ffmpeg_log_level="error",
        )
        self._gen.send(None)

    def close(self) -> Path:
        """Finish the file and return its path. Raises ValueError if no frame was written."""
        if self._gen is not None:
            self._gen.close()
            self._gen = None
        if self.n_frames == 0:
            raise ValueError(f"no frames were written to {self.path}")
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        elif self._gen is not None:
            self._gen.close()
            self._gen = None


def write_video(
    frames: Iterable[np.ndarray], path: str | os.PathLike[str], fps: float = 30
) -> Path:
    """Encode ``(H, W, 3)`` uint8 frames to an mp4 (H.264) at ``fps``; return the path.

    ``frames`` may be any iterable (a list or a generator: frames are streamed, not stored).
    Needs imageio-ffmpeg (the ``video`` extra); raises ImportError naming it otherwise, and
    ValueError for no frames, mismatched sizes or non-uint8 frames.
    """
    with VideoWriter(path, fps) as video:
        for frame in frames:
            video.append(frame)
    return video.path
