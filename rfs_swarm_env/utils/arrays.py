"""Array helpers shared by every layer."""

from __future__ import annotations

import numpy as np

__all__ = ["broadcast", "identities"]


def broadcast(x: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``np.broadcast_to(x, shape)``, at no cost where nothing needs broadcasting.

    ``x`` itself when it has ``shape`` already, a reshaped view when only leading axes of
    length 1 are missing (a batch of one), otherwise :func:`numpy.broadcast_to`'s read-only
    view. The result may share memory with ``x``: read it, never write it.

    Parameters
    ----------
    x : ndarray
    shape : tuple of int
        A shape that ``x`` broadcasts to (``ValueError`` otherwise).
    """
    if x.shape == shape:
        return x
    lead = len(shape) - x.ndim
    if lead > 0 and shape[lead:] == x.shape and shape[:lead] == (1,) * lead:
        return x.reshape(shape)
    return np.broadcast_to(x, shape)


def identities(shape: tuple[int, ...], d: int) -> np.ndarray:
    """A new array ``(*shape, d, d)`` of ``d x d`` identity matrices (the covariance of an
    unused mixture slot)."""
    out = np.empty(shape + (d, d))
    out[...] = np.eye(d)
    return out
