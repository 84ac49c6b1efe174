"""Gaussian mixtures as arrays, and the pairwise Gaussian overlap they are all built on.

A (possibly batched) Gaussian mixture intensity

.. math::  \\nu(x) = \\sum_{i=1}^{J} w_i \\, \\mathcal N(x; m_i, P_i)

is stored as three arrays with arbitrary leading batch dimensions ``...`` (one mixture per
observer, per time step, ...): ``weights (..., J)``, ``means (..., J, d)`` and
``covs (..., J, d, d)``. Unused slots carry weight zero (see :meth:`GaussianMixture.pad`); every
routine here treats a zero-weight component as absent. The total mass ``sum_i w_i`` is the
expected number of agents.

The primitive of every closed form in this package is the product identity

.. math::  \\int \\mathcal N(x; a, A) \\mathcal N(x; b, B) \\, dx = \\mathcal N(a; b, A + B),

evaluated for every pair of components by :func:`log_overlap` (compiled kernel, Cholesky per
pair, no explicit inverse).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from rfs_swarm_env._kernels.checks import finite_nonnegative_mixture
from rfs_swarm_env._kernels.overlaps import log_overlap_flat
from rfs_swarm_env.utils.arrays import broadcast, identities

__all__ = ["GaussianMixture", "log_overlap", "overlap"]

_SYM_TOL = 1e-8


def _as_float(name: str, x: object) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return arr


def log_overlap(
    a: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    B: np.ndarray,
    *,
    return_solution: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Pairwise log-overlaps ``ln N(a_i; b_j, A_i + B_j)`` of two sets of Gaussians.

    .. math::  \\ell_{ij} = -\\tfrac12 (a_i-b_j)^T C_{ij}^{-1} (a_i-b_j)
               - \\tfrac12 \\ln\\det(2\\pi C_{ij}), \\qquad C_{ij} = A_i + B_j

    Parameters
    ----------
    a : array, shape (..., I, d)
        Means of the first set.
    A : array, shape (..., I, d, d)
        Covariances of the first set.
    b : array, shape (..., J, d)
        Means of the second set.
    B : array, shape (..., J, d, d)
        Covariances of the second set. Leading dimensions of the two sets broadcast.
    return_solution : bool
        Also return ``C_ij^{-1} (a_i - b_j)``, needed by every gradient.

    Returns
    -------
    log_phi : array, shape (..., I, J)
    solution : array, shape (..., I, J, d), only if ``return_solution``

    Raises
    ------
    ValueError
        If the shapes do not agree or some ``A_i + B_j`` is not positive definite.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if a.ndim < 2 or b.ndim < 2:
        raise ValueError("means must have shape (..., J, d)")
    d = a.shape[-1]
    if b.shape[-1] != d:
        raise ValueError(f"dimension mismatch: first set has d={d}, second set d={b.shape[-1]}")
    if A.shape != a.shape + (d,):
        raise ValueError(f"covariances A have shape {A.shape}, expected {a.shape + (d,)}")
    if B.shape != b.shape + (d,):
        raise ValueError(f"covariances B have shape {B.shape}, expected {b.shape + (d,)}")
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    n_i, n_j = a.shape[-2], b.shape[-2]
    n = math.prod(batch)

    def flat(x: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
        return np.ascontiguousarray(broadcast(x, batch + tail).reshape((n, *tail)))

    af, bf = flat(a, (n_i, d)), flat(b, (n_j, d))
    Af, Bf = flat(A, (n_i, d, d)), flat(B, (n_j, d, d))
    out_log = np.empty((n, n_i, n_j))
    out_sol = np.empty((n, n_i, n_j, d) if return_solution else (1, 1, 1, d))
    if n * n_i * n_j > 0:
        ok = log_overlap_flat(af, Af, bf, Bf, out_log, out_sol, return_solution)
        if not ok:
            raise ValueError("a pair covariance A_i + B_j is not positive definite")
    log_phi = out_log.reshape(batch + (n_i, n_j))
    if return_solution:
        return log_phi, out_sol.reshape(batch + (n_i, n_j, d))
    return log_phi


def overlap(a: np.ndarray, A: np.ndarray, b: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Pairwise overlaps ``N(a_i; b_j, A_i + B_j)``, shape ``(..., I, J)``.

    See :func:`log_overlap`.
    """
    return np.exp(log_overlap(a, A, b, B))


@dataclass(frozen=True, eq=False)
class GaussianMixture:
    """A batch of Gaussian-mixture intensities ``sum_i w_i N(x; m_i, P_i)``.

    Parameters
    ----------
    weights : array, shape (..., J)
        Non-negative component weights (expected number of agents per component).
    means : array, shape (..., J, d)
        Component means.
    covs : array, shape (..., J, d, d)
        Symmetric positive-definite component covariances.
    validate : bool
        Check shapes, finiteness, non-negativity, symmetry and positive definiteness (default).
        Hot paths that build mixtures from already-valid arrays pass ``False``.

    Raises
    ------
    ValueError
        Naming the offending argument when ``validate`` is true and a check fails.
    """

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    validate: bool = field(default=True, repr=False, kw_only=True)

    ARRAYS: ClassVar[tuple[str, str, str]] = ("weights", "means", "covs")
    """The names of the three arrays, in the constructor's order."""

    def __post_init__(self) -> None:
        if not self.validate:
            object.__setattr__(self, "weights", np.asarray(self.weights, dtype=np.float64))
            object.__setattr__(self, "means", np.asarray(self.means, dtype=np.float64))
            object.__setattr__(self, "covs", np.asarray(self.covs, dtype=np.float64))
            return
        w = _as_float("weights", self.weights)
        m = _as_float("means", self.means)
        P = _as_float("covs", self.covs)
        if w.ndim < 1:
            raise ValueError(f"weights must have shape (..., J), got {w.shape}")
        if m.ndim < 2 or m.shape[:-1] != w.shape:
            raise ValueError(
                f"means must have shape weights.shape + (d,) = {w.shape} + (d,), got {m.shape}"
            )
        d = m.shape[-1]
        if d < 1:
            raise ValueError("means must have a state dimension d >= 1")
        if P.shape != m.shape + (d,):
            raise ValueError(f"covs must have shape {m.shape + (d,)}, got {P.shape}")
        if np.any(w < 0):
            raise ValueError("weights must be non-negative")
        if P.size and np.max(np.abs(P - np.swapaxes(P, -1, -2))) > _SYM_TOL * max(
            1.0, float(np.max(np.abs(P)))
        ):
            raise ValueError("covs must be symmetric")
        if P.size:
            try:
                np.linalg.cholesky(P)
            except np.linalg.LinAlgError:
                raise ValueError("covs must be positive definite") from None
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "means", m)
        object.__setattr__(self, "covs", P)

    def defect(self) -> str | None:
        """The first broken rule of a mixture's values, in one compiled pass when there is none.

        ``None`` if every entry of the three arrays is finite and every weight is ``>= 0``;
        otherwise the name (:attr:`ARRAYS`) of the first array with a NaN or inf entry, or
        ``"negative"`` if all are finite but a weight is negative. For mixtures built with
        ``validate=False``; the callers raise with their own names.
        """
        code = finite_nonnegative_mixture(self.weights, self.means, self.covs)
        if code == 0:
            return None
        if code == 2:
            return "negative"
        return next(a for a in self.ARRAYS if not np.isfinite(getattr(self, a)).all())

    # ------------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        """State dimension ``d``."""
        return int(self.means.shape[-1])

    @property
    def n_components(self) -> int:
        """Number of component slots ``J`` (including zero-weight padding)."""
        return int(self.weights.shape[-1])

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch dimensions ``...``."""
        return tuple(self.weights.shape[:-1])

    @property
    def mass(self) -> np.ndarray:
        """Total mass ``sum_i w_i`` (expected number of agents), shape ``(...)``."""
        return self.weights.sum(axis=-1)

    def __getitem__(self, index: object) -> GaussianMixture:
        """Index the batch dimensions (never the component axis)."""
        if not self.batch_shape:
            raise IndexError("an unbatched mixture cannot be indexed")
        return GaussianMixture(
            self.weights[index], self.means[index], self.covs[index], validate=False
        )

    # ------------------------------------------------------------------ evaluation
    def log_pdf_components(self, x: np.ndarray) -> np.ndarray:
        """``ln N(x_n; m_i, P_i)`` for points ``x (..., N, d)``: shape ``(..., N, J)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim < 2 or x.shape[-1] != self.dim:
            raise ValueError(f"points must have shape (..., N, {self.dim}), got {x.shape}")
        zero = np.zeros((1, self.dim, self.dim))
        return log_overlap(x, np.broadcast_to(zero, x.shape + (self.dim,)), self.means, self.covs)

    def pdf(self, x: np.ndarray) -> np.ndarray:
        """Intensity ``nu(x_n) = sum_i w_i N(x_n; m_i, P_i)`` at points ``x (..., N, d)``.

        Returns an array of shape ``(..., N)``.
        """
        comp = np.exp(self.log_pdf_components(x))
        return np.einsum("...nj,...j->...n", comp, self.weights)

    def marginal(self, dims: Sequence[int]) -> GaussianMixture:
        """Marginal intensity on the state dimensions ``dims`` (e.g. ``(0, 1)`` for position).

        A Gaussian's marginal keeps the selected entries of the mean and the selected block of
        the covariance; the weights are unchanged.
        """
        idx = np.asarray(dims, dtype=np.intp)
        if idx.ndim != 1 or idx.size == 0:
            raise ValueError("dims must be a non-empty sequence of state indices")
        if np.any(idx < 0) or np.any(idx >= self.dim) or len(set(idx.tolist())) != idx.size:
            raise ValueError(f"dims must be distinct indices in [0, {self.dim}), got {list(dims)}")
        return GaussianMixture(
            self.weights,
            self.means[..., idx],
            self.covs[..., idx[:, None], idx[None, :]],
            validate=False,
        )

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls, dim: int, batch_shape: tuple[int, ...] = ()) -> GaussianMixture:
        """A mixture with no components (zero intensity)."""
        return cls(
            np.zeros(batch_shape + (0,)),
            np.zeros(batch_shape + (0, dim)),
            np.zeros(batch_shape + (0, dim, dim)),
            validate=False,
        )

    @classmethod
    def concatenate(cls, mixtures: Sequence[GaussianMixture]) -> GaussianMixture:
        """Sum of intensities: the components of all ``mixtures`` side by side.

        Batch shapes broadcast; dimensions must agree.
        """
        if len(mixtures) == 0:
            raise ValueError("concatenate needs at least one mixture")
        dims = {mix.dim for mix in mixtures}
        if len(dims) != 1:
            raise ValueError(f"cannot concatenate mixtures of different dimensions {sorted(dims)}")
        batch = np.broadcast_shapes(*(mix.batch_shape for mix in mixtures))
        d = dims.pop()
        w = [np.broadcast_to(mx.weights, batch + (mx.n_components,)) for mx in mixtures]
        m = [np.broadcast_to(mx.means, batch + (mx.n_components, d)) for mx in mixtures]
        P = [np.broadcast_to(mx.covs, batch + (mx.n_components, d, d)) for mx in mixtures]
        return cls(
            np.concatenate(w, axis=-1),
            np.concatenate(m, axis=-2),
            np.concatenate(P, axis=-3),
            validate=False,
        )

    def as_batch(self) -> GaussianMixture:
        """The mixture as a batch of one: a leading axis of size 1 (views, no copy), batch
        shape ``(1, *batch_shape)``."""
        return GaussianMixture(
            self.weights[None], self.means[None], self.covs[None], validate=False
        )

    def pad(self, n_slots: int) -> GaussianMixture:
        """Pad to exactly ``n_slots`` components with zero-weight, identity-covariance slots.

        Raises ``ValueError`` if the mixture already has more than ``n_slots`` components
        (use ``truncate`` first: padding never drops data).
        """
        extra = n_slots - self.n_components
        if extra < 0:
            raise ValueError(
                f"cannot pad {self.n_components} components to {n_slots} slots; truncate() first"
            )
        if extra == 0:
            return self
        b, d = self.batch_shape, self.dim
        filler = GaussianMixture(
            np.zeros(b + (extra,)),
            np.zeros(b + (extra, d)),
            identities(b + (extra,), d),
            validate=False,
        )
        return GaussianMixture.concatenate([self, filler])

    def sorted_by_weight(self) -> GaussianMixture:
        """Components sorted by decreasing weight (stable), per batch entry."""
        order = np.argsort(-self.weights, axis=-1, kind="stable")
        return GaussianMixture(
            np.take_along_axis(self.weights, order, axis=-1),
            np.take_along_axis(self.means, order[..., None], axis=-2),
            np.take_along_axis(self.covs, order[..., None, None], axis=-3),
            validate=False,
        )

    def truncate(self, n_slots: int) -> GaussianMixture:
        """Keep the ``n_slots`` heaviest components (sorted by decreasing weight)."""
        if n_slots < 0:
            raise ValueError("n_slots must be non-negative")
        s = self.sorted_by_weight()
        return GaussianMixture(
            s.weights[..., :n_slots],
            s.means[..., :n_slots, :],
            s.covs[..., :n_slots, :, :],
            validate=False,
        )

    # ------------------------------------------------------------------ sampling
    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Draw ``size`` points i.i.d. from the normalised density ``nu / sum(w)``.

        Only for an unbatched mixture with positive mass. Returns shape ``(size, d)``.
        """
        if self.batch_shape:
            raise ValueError("sample() needs an unbatched mixture; index the batch first")
        if size < 0:
            raise ValueError("size must be non-negative")
        total = float(self.mass)
        if size == 0:
            return np.zeros((0, self.dim))
        if not total > 0:
            raise ValueError("cannot sample from a mixture with zero total weight")
        comp = rng.choice(self.n_components, size=size, p=self.weights / total)
        L = np.linalg.cholesky(self.covs)
        z = rng.standard_normal((size, self.dim))
        return self.means[comp] + np.einsum("nij,nj->ni", L[comp], z)

    def sample_poisson(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a Poisson point process with this intensity: ``Poisson(sum w)`` points.

        Returns shape ``(n, d)``.
        """
        n = int(rng.poisson(float(self.mass))) if self.mass > 0 else 0
        return self.sample(rng, n)
