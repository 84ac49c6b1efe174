"""The commander's observation as one flat float32 vector with finite bounds.

With ``K`` groups and ``T`` target slots, :class:`ObservationLayout` packs (all in SI units):

==========================  ==========  =====================================================
slice                       size        content
==========================  ==========  =====================================================
``[0, K)``                  K           group weights (expected number of agents per group)
``[K, 5K)``                 4K          group means ``[p_x, p_y, v_x, v_y]``, group-major
``[5K, 15K)``               10K         group covariance Cholesky factors ``L`` (``P = L L^T``),
                                        lower triangle row by row: ``L00, L10, L11, L20, L21,
                                        L22, L30, L31, L32, L33`` (m and m/s)
``[15K, 15K+T)``            T           target weights
``[15K+T, 15K+5T)``         4T          target means
``[15K+5T, 15K+15T)``       10T         target covariance Cholesky factors
``15K+15T``                 1           time since reset, s
==========================  ==========  =====================================================

Bounds: weights in ``[0, max_weight]``; positions in the arena; velocities in
``[-max_speed, max_speed]``; a Cholesky entry of a position row in ``[-s_p, s_p]`` (diagonal
``[0, s_p]``) with ``s_p`` the larger arena side, of a velocity row in ``[-s_v, s_v]`` with
``s_v = 2 max_speed``; time in ``[0, t_max]``. Values outside are clipped on encoding (e.g. a
PHD mean slightly outside the arena). The Cholesky factor (rather than the covariance entries)
is used because clipping it keeps ``L L^T`` positive semi-definite.

Target slots beyond the formation's size are padded with zero weight (and identity covariance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rfs_swarm_env._kernels.linalg import cholesky_batch
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.utils.arrays import broadcast

__all__ = ["BoundedLayout", "DecodedObservation", "ObservationLayout"]

_TRIL = np.tril_indices(4)  # row-major lower triangle: (0,0),(1,0),(1,1),(2,0),...


def arena_scales(
    arena: tuple[float, float, float, float], max_speed: float, max_weight: float, t_max: float
) -> np.ndarray:
    """Checked bound scales ``(s_p, s_p, s_v, s_v)``: ``s_p`` the arena's longer side (m),
    ``s_v = 2 v_max`` (m/s); raises when ``max_speed``, ``max_weight`` or ``t_max`` is not > 0."""
    if not (max_speed > 0 and max_weight > 0 and t_max > 0):
        raise ValueError("max_speed, max_weight and t_max must be > 0")
    x0, x1, y0, y1 = arena
    s_p = max(x1 - x0, y1 - y0)
    s_v = 2.0 * max_speed
    return np.array([s_p, s_p, s_v, s_v])


def state_bounds(
    arena: tuple[float, float, float, float], max_speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)``, shape ``(4,)`` each, of an absolute state ``[p_x, p_y, v_x, v_y]``:
    the position in the arena, each velocity component in ``[-max_speed, max_speed]``."""
    x0, x1, y0, y1 = arena
    v = max_speed
    return np.array([x0, y0, -v, -v]), np.array([x1, y1, v, v])


def component_bounds(
    n: int, mean_lo: np.ndarray, mean_hi: np.ndarray, scale: np.ndarray, max_weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)``, shape ``(15 n,)``, of ``n`` packed components.

    The block is ``[weights (n), means (4 n), Cholesky rows (10 n)]``: weights in
    ``[0, max_weight]``, means in ``[mean_lo, mean_hi]`` (shape (4,) each), entry ``L_rc`` of the
    lower Cholesky factor in ``[-scale_r, scale_r]`` off the diagonal and ``[0, scale_r]`` on it
    (``|L_rc| <= sqrt(P_rr)``).
    """
    row_bound = np.asarray(scale)[_TRIL[0]]
    chol_lo = np.where(_TRIL[0] == _TRIL[1], 0.0, -row_bound)
    lo = np.concatenate([np.zeros(n), np.tile(mean_lo, n), np.tile(chol_lo, n)])
    hi = np.concatenate([np.full(n, max_weight), np.tile(mean_hi, n), np.tile(row_bound, n)])
    return lo, hi


def chol_rows(covs: np.ndarray, name: str) -> np.ndarray:
    """Row-major lower triangles ``(..., n, 10)`` of the Cholesky factors of ``covs (..., n, 4,
    4)``.

    Raises ``ValueError`` naming ``name`` when one is not positive definite.
    """
    flat = np.ascontiguousarray(covs).reshape(-1, 4, 4)
    L = np.empty(flat.shape)
    if not cholesky_batch(flat, L):
        raise ValueError(f"{name} covariances must be positive definite")
    return L[:, _TRIL[0], _TRIL[1]].reshape(covs.shape[:-2] + (10,))


def covs_from_chol(rows: np.ndarray) -> np.ndarray:
    """Covariances ``L L^T``, shape ``(..., 4, 4)``, from triangles ``rows (..., 10)``."""
    L = np.zeros(rows.shape[:-1] + (4, 4))
    L[..., _TRIL[0], _TRIL[1]] = rows
    return L @ np.swapaxes(L, -1, -2)


@dataclass(frozen=True)
class DecodedObservation:
    """An observation split into mixtures.

    Attributes
    ----------
    groups : GaussianMixture
        K components, d = 4: weights = agent counts (estimated), means, covariances.
    targets : GaussianMixture
        T components, d = 4: the desired formation (zero-weight padding slots included).
    time : float
        s.
    """

    groups: GaussianMixture
    targets: GaussianMixture
    time: float


@dataclass(frozen=True, kw_only=True)
class BoundedLayout:
    """What every flat observation layout shares: the bounds its entries are clipped to.

    A layout adds its sizes (positional fields), :attr:`size`, :meth:`slices` and
    :meth:`_bounds`; the bound fields are keyword-only.

    Attributes
    ----------
    arena : (x_min, x_max, y_min, y_max)
        m.
    max_speed : float
        m/s.
    max_weight : float
        Upper bound of every weight (agents).
    t_max : float
        Upper bound of the time entry, s.
    low, high : float32 array, shape (size,)
        The bounds of each entry (read-only).
    """

    arena: tuple[float, float, float, float]
    max_speed: float
    max_weight: float
    t_max: float
    low: np.ndarray = field(init=False, repr=False, compare=False)
    high: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        scale = arena_scales(self.arena, self.max_speed, self.max_weight, self.t_max)
        for name, bound in zip(("low", "high"), self._bounds(scale), strict=True):
            b = np.asarray(bound).astype(np.float32)
            b.setflags(write=False)
            object.__setattr__(self, name, b)

    def _bounds(self, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)``, shape (size,) each, from the scales ``(s_p, s_p, s_v, s_v)``."""
        raise NotImplementedError

    @property
    def size(self) -> int:
        """Length of the flat vector."""
        raise NotImplementedError

    def slices(self) -> dict[str, slice]:
        """Named slices of the vector (see the module table)."""
        raise NotImplementedError

    def table(self) -> str:
        """The layout as a Markdown table of :meth:`slices` (with this layout's sizes)."""
        rows = ["| entries | content |", "| --- | --- |"]
        rows += [f"| [{s.start}, {s.stop}) | {name} |" for name, s in self.slices().items()]
        return "\n".join(rows)


@dataclass(frozen=True)
class ObservationLayout(BoundedLayout):
    """Sizes and bounds of the flat observation (see the module table and
    :class:`BoundedLayout` for the bound fields).

    Attributes
    ----------
    n_groups : int
        K.
    n_targets : int
        T (target slots).
    """

    n_groups: int
    n_targets: int

    def __post_init__(self) -> None:
        if self.n_groups < 1 or self.n_targets < 1:
            raise ValueError("n_groups and n_targets must be >= 1")
        super().__post_init__()

    def _bounds(self, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean_lo, mean_hi = state_bounds(self.arena, self.max_speed)
        g_lo, g_hi = component_bounds(self.n_groups, mean_lo, mean_hi, scale, self.max_weight)
        t_lo, t_hi = component_bounds(self.n_targets, mean_lo, mean_hi, scale, self.max_weight)
        return np.concatenate([g_lo, t_lo, [0.0]]), np.concatenate([g_hi, t_hi, [self.t_max]])

    @property
    def size(self) -> int:
        """Length of the flat vector, ``15 K + 15 T + 1``."""
        return 15 * (self.n_groups + self.n_targets) + 1

    def slices(self) -> dict[str, slice]:
        """Named slices of the vector (see the module table)."""
        k, t = self.n_groups, self.n_targets
        o = 15 * k
        return {
            "group_weights": slice(0, k),
            "group_means": slice(k, 5 * k),
            "group_chol": slice(5 * k, 15 * k),
            "target_weights": slice(o, o + t),
            "target_means": slice(o + t, o + 5 * t),
            "target_chol": slice(o + 5 * t, o + 15 * t),
            "time": slice(o + 15 * t, o + 15 * t + 1),
        }

    @staticmethod
    def _pack(mix: GaussianMixture, n: int, name: str, batch: tuple[int, ...]) -> np.ndarray:
        if mix.batch_shape != batch or mix.dim != 4:
            what = f"a batch {batch} of" if batch else "an unbatched"
            raise ValueError(f"{name} must be {what} 4-D mixture")
        if mix.n_components > n:
            raise ValueError(f"{name} has {mix.n_components} components, the layout {n}")
        mix = mix.pad(n)
        chol = chol_rows(mix.covs, name)
        flat = batch + (-1,)
        return np.concatenate([mix.weights, mix.means.reshape(flat), chol.reshape(flat)], axis=-1)

    def encode(
        self, groups: GaussianMixture, targets: GaussianMixture, time: float | np.ndarray
    ) -> np.ndarray:
        """Pack ``groups`` (K, 4-D), ``targets`` (<= T, 4-D), ``time`` (s); clipped to the bounds.

        Returns a float32 array of shape ``(size,)``; a batch of mixtures (``groups`` and
        ``targets`` of batch ``(B,)``, ``time`` of shape ``(B,)``: the vector env's swarms)
        gives ``(B, size)``.
        """
        if groups.n_components != self.n_groups:
            raise ValueError(
                f"groups has {groups.n_components} components, the layout {self.n_groups}"
            )
        batch = groups.batch_shape
        t = broadcast(np.asarray(time, dtype=np.float64), batch)[..., None]
        vec = np.concatenate(
            [
                self._pack(groups, self.n_groups, "groups", batch),
                self._pack(targets, self.n_targets, "targets", batch),
                t,
            ],
            axis=-1,
        )
        if not np.all(np.isfinite(vec)):
            raise ValueError("observation contains NaN or inf")
        np.clip(vec, self.low.astype(np.float64), self.high.astype(np.float64), out=vec)
        return vec.astype(np.float32)

    def _unpack(self, v: np.ndarray, n: int) -> GaussianMixture:
        w = v[:n]
        m = v[n : 5 * n].reshape(n, 4)
        P = covs_from_chol(v[5 * n : 15 * n].reshape(n, 10))
        return GaussianMixture(w, m, P, validate=False)

    def decode(self, obs: np.ndarray) -> DecodedObservation:
        """Inverse of :meth:`encode` (covariances ``L L^T``; not re-validated)."""
        v = np.asarray(obs, dtype=np.float64)
        if v.shape != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {v.shape}")
        k = self.n_groups
        groups = self._unpack(v[: 15 * k], k)
        targets = self._unpack(v[15 * k : 15 * k + 15 * self.n_targets], self.n_targets)
        return DecodedObservation(groups, targets, float(v[-1]))
