"""Ragged per-stream draws: a count of records per stream of :mod:`rfs_swarm_env._kernels.random`
(a swarm's newborns, detections or clutter), padded to a common width or packed.

:func:`ragged` draws uniforms and normals per record, :func:`poisson_ragged` Poisson counts.
Stream ``b`` advances by exactly what its own records use (the scalar draws of
:mod:`~rfs_swarm_env._kernels.random`, record after record), so a swarm's numbers never depend
on another swarm's count, threaded or serial.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.random import (
    check_means,
    check_streams,
    fill_normals,
    poisson_one,
    uniform,
)
from rfs_swarm_env._kernels.threads import parallel_kernel
from rfs_swarm_env.utils.arrays import broadcast

__all__ = ["poisson_ragged", "ragged"]


@parallel_kernel(cache=True)
def _ragged_rows(streams, counts, offsets, u_out, z_out):
    """Records ``offsets[b] + j``, ``j < counts[b]``: ``u_out[r, :]`` uniforms then
    ``z_out[r, :]`` normals (2-D outputs), record after record, from stream ``b`` only."""
    for b in prange(counts.shape[0]):
        for j in range(counts[b]):
            r = offsets[b] + j
            for a in range(u_out.shape[1]):
                u_out[r, a] = uniform(streams, b)
            if z_out.shape[1]:
                fill_normals(streams, b, z_out, r)


def _ragged_layout(
    streams: np.ndarray, counts: np.ndarray, rows: int | None, packed: bool
) -> tuple[np.ndarray, np.ndarray, int, int, int]:
    """Checked ``counts (B,)`` of a ragged draw and its layout: the record offset of each
    stream, the number of records, the padded width and the number of records drawn (see
    :func:`ragged`)."""
    check_streams(streams)
    B = streams.shape[0]
    c = np.ascontiguousarray(counts, dtype=np.int64)
    offsets = np.empty(B, dtype=np.int64)
    lo = hi = total = 0
    if c.shape == (B,):
        lo, hi, total = _layout(c, offsets)  # offsets: the packed ones
    width = hi if rows is None else int(rows)
    if c.shape != (B,) or lo < 0 or hi > width:
        width = int(c.max(initial=0)) if rows is None else int(rows)
        raise ValueError(f"counts must have shape ({B},) with entries in [0, {width}]")
    if packed:
        return c, offsets, total, width, total
    return c, np.arange(B, dtype=np.int64) * width, B * width, width, total


@njit(cache=True)
def _layout(counts, offsets):
    """``(min, max, sum)`` of ``counts (B,)`` (min and max 0 for B = 0), and
    ``offsets[b] = sum(counts[:b])``."""
    lo = hi = total = 0
    for b in range(counts.shape[0]):
        v = counts[b]
        lo, hi = min(lo, v), max(hi, v)
        offsets[b] = total
        total += v
    return lo, hi, total


def ragged(
    streams: np.ndarray,
    counts: np.ndarray,
    n_uniform: int,
    n_normal: int,
    rows: int | None = None,
    *,
    packed: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Ragged draws: ``counts[b]`` records of ``n_uniform`` uniforms and ``n_normal`` normals
    from stream ``b`` (a swarm's newborns or clutter), padded to ``rows`` records or packed.

    Stream ``b`` advances by exactly what its ``counts[b]`` records use, so a swarm's numbers
    never depend on another swarm's count.

    Parameters
    ----------
    streams : uint64 array, shape (B, 4)
    counts : int array, shape (B,)
        ``0 <= counts[b] <= rows``.
    n_uniform, n_normal : int
        Entries per record.
    rows : int, optional
        The padded width (default ``max(counts)``).
    packed : bool
        Return the records back to back, stream after stream (no padding).

    Returns
    -------
    u : array, shape (B, rows, n_uniform), z : array, shape (B, rows, n_normal)
        Zero beyond each swarm's count. With ``packed``: ``u (sum(counts), n_uniform)``,
        ``z (sum(counts), n_normal)``, stream ``b``'s records at ``sum(counts[:b]) + j``: the
        padded result's records in C order (``u_padded[np.arange(rows) < counts[:, None]]``).
    """
    c, offsets, n_rec, width, drawn = _ragged_layout(streams, counts, rows, packed)
    alloc = np.empty if packed else np.zeros
    u = alloc((n_rec, n_uniform))
    z = alloc((n_rec, n_normal))
    _ragged_rows(streams, c, offsets, u, z, work=drawn * (n_uniform + n_normal), tasks=c.size)
    if packed:
        return u, z
    return u.reshape(c.size, width, n_uniform), z.reshape(c.size, width, n_normal)


@parallel_kernel(cache=True)
def _poisson_ragged_rows(streams, counts, offsets, lam, out):
    """``out[offsets[b] + j]`` for ``j < counts[b]``: successive :func:`poisson_one` draws of
    stream ``b`` with mean ``lam[b]``; the other entries are left as they are (zero)."""
    for b in prange(counts.shape[0]):
        for j in range(counts[b]):
            out[offsets[b] + j] = poisson_one(streams, b, lam[b])


def poisson_ragged(
    streams: np.ndarray,
    counts: np.ndarray,
    lam: float | np.ndarray,
    rows: int | None = None,
    *,
    packed: bool = False,
) -> np.ndarray:
    """Ragged Poisson counts: ``counts[b]`` draws of Poisson(``lam[b]``) from stream ``b`` (e.g.
    one clutter count per alive agent of swarm ``b``), padded with zeros to ``rows``.

    Equal to ``out[b, j] = poisson_one(streams, b, lam[b])`` for ``j < counts[b]`` row by row;
    stream ``b`` advances by what its own ``counts[b]`` draws use, so a swarm's counts never
    depend on another swarm's.

    Parameters
    ----------
    streams : uint64 array, shape (B, 4)
    counts : int array, shape (B,)
        ``0 <= counts[b] <= rows``.
    lam : float or array, shape (B,)
        Poisson means, finite, in ``[0, POISSON_LAM_MAX]`` (a float: the same for every stream).
    rows : int, optional
        The padded width (default ``max(counts)``).
    packed : bool
        Return the draws back to back, stream after stream, as :func:`ragged` does.

    Returns
    -------
    out : int64 array, shape (B, rows)
        Zero beyond each stream's count; with ``packed`` shape ``(sum(counts),)``.
    """
    c, offsets, n_rec, width, drawn = _ragged_layout(streams, counts, rows, packed)
    B = c.size
    means = np.asarray(lam, dtype=np.float64)
    if means.shape not in ((), (B,)):
        raise ValueError(f"lam must be a float or have shape ({B},), got {means.shape}")
    means = np.ascontiguousarray(broadcast(means, (B,)))
    check_means(means)
    out = np.zeros(n_rec, dtype=np.int64)
    _poisson_ragged_rows(streams, c, offsets, means, out, work=drawn, tasks=B)
    return out if packed else out.reshape(B, width)
