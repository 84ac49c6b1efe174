"""Per-swarm rows of a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator`'s arrays.

:class:`FormationStack` holds ``B`` formations as arrays (the batch's formation state) and gives
each swarm's targets at its own time; the functions select, repeat and replace rows of batched
mixtures (a reset restarts the rows of a mask, a re-assignment recomputes the rows that
changed) and check a swarm mask.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.formation import Formation, rigid_motion

__all__ = ["FormationStack", "broadcast_rows", "row_mask", "where_rows"]


class FormationStack:
    """Per-swarm formations as arrays.

    Parameters
    ----------
    forms : list of Formation
        One per swarm (or one for every swarm of a :meth:`set_rows`).
    n_slots : int
        ``T``: each formation's base mixture is zero-padded to ``T`` components.

    Attributes
    ----------
    weights : array, shape (B, T)
    means : array, shape (B, T, 4)
    covs : array, shape (B, T, 4, 4)
    center : array, shape (B, 2)
        The centre of each formation's rotation (m).
    rate : array, shape (B,)
        Rotation rates (rad/s).
    """

    _FIELDS = ("weights", "means", "covs", "center", "rate")

    def __init__(self, forms: list[Formation], n_slots: int) -> None:
        pads = [f.base.pad(n_slots) for f in forms]
        self.weights = np.stack([p.weights for p in pads])
        self.means = np.stack([p.means for p in pads])
        self.covs = np.stack([p.covs for p in pads])
        self.center = np.stack([f.center for f in forms])
        self.rate = np.array([f.rotation_rate for f in forms], dtype=np.float64)

    def __getitem__(self, index: Any) -> GaussianMixture:
        """The base mixtures (unrotated) of the swarms ``index``."""
        return GaussianMixture(
            self.weights[index], self.means[index], self.covs[index], validate=False
        )

    def set_rows(self, idx: np.ndarray, new: FormationStack) -> None:
        """Replace the swarms ``idx`` (int array) by ``new`` (one row each, or a single row for
        all of them)."""
        for name in self._FIELDS:
            getattr(self, name)[idx] = getattr(new, name)  # broadcasts a single one

    def at(self, time: np.ndarray) -> GaussianMixture:
        """Every swarm's formation at its own ``time (B,)`` (s): batch (B,), T components (the
        base mixture rotated by :func:`~rfs_swarm_env.swarm.formation.rigid_motion`)."""
        mix = GaussianMixture(self.weights, self.means, self.covs, validate=False)
        if not np.any(self.rate):
            return mix
        moved = rigid_motion(mix, self.center, self.rate, time)
        static = (self.rate == 0.0)[:, None]
        return GaussianMixture(
            self.weights,
            np.where(static[..., None], self.means, moved.means),
            np.where(static[..., None, None], self.covs, moved.covs),
            validate=False,
        )


def row_mask(mask: np.ndarray | None, n: int) -> np.ndarray:
    """``mask`` as a bool array of shape (n,) (default all True); ``ValueError`` otherwise."""
    if mask is None:
        return np.ones(n, dtype=bool)
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise ValueError(f"reset_mask must be a bool array, got dtype {m.dtype}")
    if m.shape != (n,):
        raise ValueError(f"reset_mask must have shape ({n},), got {m.shape}")
    return m


def broadcast_rows(mix: GaussianMixture, n: int) -> GaussianMixture:
    """An unbatched mixture repeated as a batch (n,) (read-only views)."""
    return GaussianMixture(
        np.broadcast_to(mix.weights, (n,) + mix.weights.shape),
        np.broadcast_to(mix.means, (n,) + mix.means.shape),
        np.broadcast_to(mix.covs, (n,) + mix.covs.shape),
        validate=False,
    )


def where_rows(rows: np.ndarray, a: GaussianMixture, b: GaussianMixture) -> GaussianMixture:
    """Batch (B,) mixture taking row ``i`` from ``a`` where ``rows[i]`` (bool (B,)), else from
    ``b``."""
    return GaussianMixture(
        np.where(rows[:, None], a.weights, b.weights),
        np.where(rows[:, None, None], a.means, b.means),
        np.where(rows[:, None, None, None], a.covs, b.covs),
        validate=False,
    )
