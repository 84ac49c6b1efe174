"""Shared by the tests of several subpackages (``from helpers import ...``; not a test module)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def central_difference(fun: Callable[[np.ndarray], float], x: np.ndarray, h: float) -> np.ndarray:
    """Central differences of the scalar ``fun`` in every entry of ``x``.

    Returns an array of the shape of ``x`` whose entry ``i`` is
    ``(fun(x + h e_i) - fun(x - h e_i)) / (2 h)``; ``x`` is not modified.
    """
    out = np.empty_like(x)
    for idx in np.ndindex(x.shape):
        xp, xm = x.copy(), x.copy()
        xp[idx] += h
        xm[idx] -= h
        out[idx] = (fun(xp) - fun(xm)) / (2 * h)
    return out


def assert_same_padded(wide: tuple[np.ndarray, ...], narrow: tuple[np.ndarray, ...]) -> None:
    """Two padded batches of the same rows hold the same entries.

    Each is ``(mask, *arrays)``: a mask ``(R, M)`` of the valid entries and arrays
    ``(R, M, ...)``, padded to a width ``M`` that may differ. The narrower (width ``m``) equals
    the wider's first ``m`` columns, mask and arrays, and the wider has no valid entry beyond.
    """
    assert len(wide) == len(narrow)
    m = narrow[0].shape[1]
    assert not np.any(wide[0][:, m:])
    for i, (w, n) in enumerate(zip(wide, narrow, strict=True)):
        np.testing.assert_array_equal(w[:, :m], n, err_msg=f"entry {i}")
