"""Rasterisation in numpy: vectorised pixel writes of dots, crosses, ellipse outlines and the
intensity grid into a padded canvas of packed ``0xRRGGBB`` pixels (no loop over agents or
components)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.render.scene import ScreenTransform
from rfs_swarm_env.render.style import HEATMAP_COLOURS

__all__ = ["grid_intensity"]

_MAX_ELLIPSE_SAMPLES = 4096  # outline samples per ellipse (cap, for ellipses >> the frame)
HEATMAP_CELL = 10  # px per heat-map grid cell before bilinear upscaling
_MAX_GRID_PAIRS = 1 << 20  # (component, grid point) pairs per chunk of grid_intensity

# The canvas is a (W + 2M, H + 2M) uint32 array of packed 0xRRGGBB pixels in pygame's [x, y]
# layout, with a margin of M px on every side so that a stencil whose centre is within M - reach
# of the frame can be written without per-pixel bounds checks; the frame is its interior.
MARGIN = 16
MASKS = (0xFF0000, 0x00FF00, 0x0000FF, 0)


def pack(rgb: np.ndarray | tuple[int, int, int]) -> np.ndarray:
    """Packed ``0xRRGGBB`` uint32 of RGB triples ``(..., 3)``."""
    c = np.asarray(rgb, dtype=np.uint32)
    return (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]


def unpack(packed: np.ndarray) -> np.ndarray:
    """RGB float32 ``(..., 3)`` of packed pixels."""
    p = np.asarray(packed, dtype=np.uint32)
    return np.stack([(p >> 16) & 255, (p >> 8) & 255, p & 255], axis=-1).astype(np.float32)


def blend_packed(dst: np.ndarray, src: np.ndarray, alpha256: np.ndarray) -> np.ndarray:
    """``dst + a (src - dst)`` per channel on packed pixels, ``a = alpha256 / 256``.

    Red and blue are blended together in one uint32 (``0xFF00FF`` lanes: each product stays
    below ``2^8 * 2^8`` within its 16-bit lane), green separately; exact to one unit in 256.
    """
    inv = np.uint32(256) - alpha256
    rb = ((dst & 0xFF00FF) * inv + (src & 0xFF00FF) * alpha256) >> 8
    g = ((dst & 0x00FF00) * inv + (src & 0x00FF00) * alpha256) >> 8
    return (rb & 0xFF00FF) | (g & 0x00FF00)


def disc_offsets(radius: float) -> np.ndarray:
    """Integer pixel offsets ``(S, 2)`` of a filled disc of the given radius."""
    r = math.ceil(radius)
    g = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(g, g, indexing="ij")
    inside = dx**2 + dy**2 <= radius**2 + 1e-9
    return np.stack([dx[inside], dy[inside]], axis=-1)


def cross_offsets(half: int, thickness: int) -> np.ndarray:
    """Offsets ``(S, 2)`` of an x-shaped cross with arms of ``half`` px."""
    t = np.arange(-half, half + 1)
    base = np.concatenate([np.stack([t, t], -1), np.stack([t, -t], -1)])
    if thickness > 1:
        base = np.concatenate([base, base + np.array([1, 0])])
    return np.unique(base, axis=0)


class Canvas:
    """Padded packed-pixel canvas with vectorised stencil writes."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height, self.margin = width, height, MARGIN
        self.stride = height + 2 * MARGIN
        self.pixels = np.empty((width + 2 * MARGIN, self.stride), dtype=np.uint32)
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
        self.flat[idx] = blend_packed(self.flat[idx], col, a)


def ellipse_outlines(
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
        ix0, nx = grid_box(m[:, 0], np.sqrt(P[:, 0, 0]), xs, cutoff)
        iy0, ny = grid_box(m[:, 1], np.sqrt(P[:, 1, 1]), ys, cutoff)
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


def grid_box(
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


def nice_step(span: float, target_lines: int = 8) -> float:
    """A 1-2-5 grid spacing giving about ``target_lines`` lines over ``span``."""
    raw = span / target_lines
    mag = 10.0 ** math.floor(math.log10(raw))
    for f in (1.0, 2.0, 5.0, 10.0):
        if raw <= f * mag:
            return f * mag
    return 10.0 * mag


def heatmap_lut() -> np.ndarray:
    """(256, 3) uint8: :data:`HEATMAP_COLOURS` interpolated linearly, level 0 to 255."""
    anchors = np.array(HEATMAP_COLOURS, dtype=np.float64)
    at = np.linspace(0.0, 255.0, anchors.shape[0])
    levels = np.arange(256.0)
    lut = np.stack([np.interp(levels, at, anchors[:, c]) for c in range(3)], axis=-1)
    return np.rint(lut).astype(np.uint8)
