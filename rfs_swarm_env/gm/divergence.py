"""Closed-form divergences between Gaussian-mixture intensities, with analytic gradients.

Notation (``docs/MATH.md`` §2–§4): the swarm intensity ``f = sum_i w_i N(m_i, P_i)``, the
desired formation ``g = sum_j v_j N(n_j, S_j)``, pair covariances ``C_ij = P_i + S_j``,
``d_ij = m_i - n_j`` and ``phi_ij = N(m_i; n_j, C_ij)``. The L2 inner product is

.. math::  \\langle f, g\\rangle = \\sum_{ij} w_i v_j \\phi_{ij}.

Every divergence here takes two :class:`~rfs_swarm_env.gm.mixture.GaussianMixture` with the same
batch shape (or broadcastable ones), returns an array of the batch shape (a numpy scalar for
unbatched mixtures) and, with ``return_grad=True``, also a :class:`Gradient` with respect to the
means and the weights of ``f`` (analytic, never finite differences). ``dims`` restricts the
computation to a marginal (e.g. ``dims=(0, 1)``: position only, as the paper's authors do); the
gradient is then zero in the other state dimensions.

Products ``w_i v_j phi_ij`` are accumulated in the log domain where a logarithm is taken
(Cauchy–Schwarz, soft-min), so that mixtures far apart give finite values and gradients
instead of ``ln 0``.

Non-finite numbers are never returned:

* the inputs must be finite. A mixture built with ``validate=False`` is checked here (NaN or
  inf in its weights, means or covariances raises ``ValueError`` naming the array; the
  kernels would otherwise skip a NaN pair as if it were absent). Validated mixtures are
  finite by construction and are not checked again.
* the results are finite wherever float64 can hold them: Cauchy–Schwarz and the soft-min and
  quadratic terms grow like the squared Mahalanobis distance ``d^T C^{-1} d`` between
  components, which stays finite (values and gradients) up to separations of about
  ``1e154`` standard deviations. Beyond that the divergence itself exceeds the largest
  float64 (~1.8e308), and :class:`DivergenceOverflowError` (a ``ValueError``) is raised
  instead of returning ``inf`` or a NaN gradient. ``l2`` and ``inner_product`` stay finite at
  any separation.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from rfs_swarm_env._kernels.divergence import KIND_CS, KIND_L2, KIND_L2_QUADRATIC, KIND_L2_SOFTMIN
from rfs_swarm_env._kernels.overlaps import row_stats_flat
from rfs_swarm_env.gm.mixture import GaussianMixture

__all__ = [
    "DIVERGENCES",
    "REGISTRY",
    "DivergenceOverflowError",
    "DivergenceSpec",
    "Gradient",
    "cauchy_schwarz",
    "divergence",
    "divergence_spec",
    "inner_product",
    "l2",
    "l2_quadratic",
    "l2_softmin",
    "quadratic_term",
    "softmin_term",
]


@dataclass(frozen=True)
class Gradient:
    """Gradient of a divergence with respect to the swarm mixture ``f``.

    Attributes
    ----------
    means : array, shape (..., I, d)
        ``dD / dm_i``.
    weights : array, shape (..., I)
        ``dD / dw_i``.
    """

    means: np.ndarray
    weights: np.ndarray

    def __add__(self, other: Gradient) -> Gradient:
        return Gradient(self.means + other.means, self.weights + other.weights)

    def __mul__(self, scale: float) -> Gradient:
        return Gradient(self.means * scale, self.weights * scale)

    __rmul__ = __mul__


class DivergenceOverflowError(ValueError):
    """A divergence or its gradient is beyond the range of float64 (see the module doc)."""


def _check_inputs(mix: GaussianMixture, name: str) -> None:
    """NaN / inf in a mixture that skipped validation raises ``ValueError`` naming it."""
    if mix.validate:
        return  # checked at construction
    part = mix.defect()
    if part not in (None, "negative"):  # NaN / inf only; a negative weight is not checked here
        raise ValueError(
            f"{name}.{part} contains NaN or inf (a GaussianMixture built with "
            "validate=False); the divergences need finite mixtures"
        )


def _finite_result(fn: Callable[..., object]) -> Callable[..., object]:
    """Raise :class:`DivergenceOverflowError` instead of returning a non-finite value or
    gradient from ``fn``."""

    @functools.wraps(fn)
    def wrapper(f: GaussianMixture, g: GaussianMixture, **kwargs: object) -> object:
        out = fn(f, g, **kwargs)
        value, grad = out if isinstance(out, tuple) else (out, None)
        finite = bool(np.isfinite(value).all())
        if finite and grad is not None:
            finite = bool(np.isfinite(grad.means).all() and np.isfinite(grad.weights).all())
        if not finite:
            if not np.isfinite(value).all():
                what = (
                    "value overflows float64 (it grows like the squared Mahalanobis distance "
                    "between components, beyond ~1.8e308 when means are more than ~1e154 "
                    "standard deviations apart, or the weights are too large)"
                )
            else:
                what = (
                    "gradient overflows float64 (a derivative by a weight grows like "
                    "N(m_i; n_j, C_ij) / <f, g>, beyond ~1.8e308 when a component of f, even "
                    "one of weight 0, lies some 50 standard deviations closer to g than the "
                    "mass of f; or the value's bound above is reached)"
                )
            raise DivergenceOverflowError(
                f"{fn.__name__}: the {what}; rescale the problem, drop unused components, or "
                "use l2, which stays finite at any separation"
            )
        return out

    return wrapper


# --------------------------------------------------------------------------- internals
def _scalar(x: np.ndarray) -> np.ndarray:
    return x[()] if np.ndim(x) == 0 else x


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def logsumexp(x: np.ndarray, axis: int | tuple[int, ...] = -1) -> np.ndarray:
    """``ln sum exp(x)`` over ``axis``, stable; ``-inf`` where every entry is ``-inf``.

    (scipy.special.logsumexp computes the same with a far larger fixed cost per call, which
    dominated the divergences of small mixtures.)
    """
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(x - m), axis=axis))
    return out + np.squeeze(m, axis=axis)


def _prepare(
    f: GaussianMixture, g: GaussianMixture, dims: Sequence[int] | None
) -> tuple[GaussianMixture, GaussianMixture, np.ndarray | None, int]:
    if not isinstance(f, GaussianMixture) or not isinstance(g, GaussianMixture):
        raise TypeError("f and g must be GaussianMixture instances")
    if f.dim != g.dim:
        raise ValueError(f"f has state dimension {f.dim} but g has {g.dim}")
    _check_inputs(f, "f")
    _check_inputs(g, "g")
    full_dim = f.dim
    if dims is None:
        return f, g, None, full_dim
    idx = np.asarray(dims, dtype=np.intp)
    return f.marginal(idx), g.marginal(idx), idx, full_dim


@dataclass(frozen=True)
class _Rows:
    """Row reductions of the pairs ``(i, j)`` between the components of ``f`` and ``g``.

    ``lse[i] = ln sum_j v_j phi_ij``; ``gbar[i] = sum_j r_ij C_ij^{-1} d_ij`` with
    ``r_ij = v_j phi_ij / exp(lse_i)``; ``qsum[i] = sum_j v_j ln phi_ij``;
    ``hsum[i] = sum_j v_j C_ij^{-1} d_ij``. No ``(I, J)`` array is stored.
    """

    lse: np.ndarray  # (..., I)
    gbar: np.ndarray  # (..., I, d)
    qsum: np.ndarray  # (..., I)
    hsum: np.ndarray  # (..., I, d)

    @classmethod
    def of(cls, f: GaussianMixture, g: GaussianMixture, grad: bool, quad: bool = False) -> _Rows:
        batch = np.broadcast_shapes(f.batch_shape, g.batch_shape)
        n_i, n_j, d = f.n_components, g.n_components, f.dim
        n = math.prod(batch)

        def flat(x: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
            if x.shape != batch + tail:
                x = np.broadcast_to(x, batch + tail)
            return np.ascontiguousarray(x.reshape((n, *tail)))

        lse = np.full((n, n_i), -np.inf)
        gbar = np.zeros((n, n_i, d))
        qsum = np.zeros((n, n_i))
        hsum = np.zeros((n, n_i, d))
        if n * n_i * n_j > 0:
            ok = row_stats_flat(
                flat(f.means, (n_i, d)),
                flat(f.covs, (n_i, d, d)),
                flat(g.means, (n_j, d)),
                flat(g.covs, (n_j, d, d)),
                flat(_log(g.weights), (n_j,)),
                lse,
                gbar,
                qsum,
                hsum,
                grad,
                quad,
            )
            if not ok:
                raise ValueError("a pair covariance P_i + S_j is not positive definite")
        shape = batch + (n_i,)
        return cls(
            lse.reshape(shape),
            gbar.reshape(shape + (d,)),
            qsum.reshape(shape),
            hsum.reshape(shape + (d,)),
        )

    def log_inner(self, w: np.ndarray) -> np.ndarray:
        """``ln <f, g> = ln sum_i w_i exp(lse_i)``, shape ``(...)``."""
        terms = _log(w) + self.lse
        if terms.shape[-1] == 0:
            return np.full(terms.shape[:-1], -np.inf)
        return logsumexp(terms, axis=-1)

    def inner(self, w: np.ndarray) -> np.ndarray:
        """``<f, g> = sum_i w_i exp(lse_i)``, shape ``(...)``."""
        return (w * np.exp(self.lse)).sum(axis=-1)


def _embed(grad_means: np.ndarray, idx: np.ndarray | None, full_dim: int) -> np.ndarray:
    if idx is None:
        return grad_means
    out = np.zeros(grad_means.shape[:-1] + (full_dim,))
    out[..., idx] = grad_means
    return out


#: ``(value (...), dD/dm (..., I, d) or None, dD/dw (..., I) or None)`` on the marginal.
_Parts = tuple[np.ndarray, np.ndarray | None, np.ndarray | None]


def _evaluate(
    parts: Callable[[GaussianMixture, GaussianMixture, bool], _Parts],
    f: GaussianMixture,
    g: GaussianMixture,
    dims: Sequence[int] | None,
    return_grad: bool,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """The one body of the public divergences: check ``f, g`` and take the marginal ``dims``
    (:func:`_prepare`), evaluate ``parts(f, g, return_grad)`` there, and return the value (a
    numpy scalar when unbatched) and, if ``return_grad``, the :class:`Gradient` with the mean
    gradient embedded back into the full state (zero outside ``dims``)."""
    f, g, idx, full = _prepare(f, g, dims)
    value, gm, gw = parts(f, g, return_grad)
    if not return_grad:
        return _scalar(value)
    return _scalar(value), Gradient(_embed(gm, idx, full), gw)


# --------------------------------------------------------------------------- public API
@_finite_result
def inner_product(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """L2 inner product of two mixture intensities.

    .. math::  \\langle f, g\\rangle = \\int f g \\, dx = \\sum_i\\sum_j w_i v_j
               \\mathcal N(m_i; n_j, P_i + S_j)

    Returns an array of the batch shape; with ``return_grad=True`` also the gradient with
    respect to ``f`` (``g`` held fixed): ``d<f,g>/dm_i = -sum_j w_i v_j phi_ij C_ij^{-1} d_ij``,
    ``d<f,g>/dw_i = sum_j v_j phi_ij``.
    """
    return _evaluate(_inner_parts, f, g, dims, return_grad)


def _inner_parts(f: GaussianMixture, g: GaussianMixture, want_grad: bool) -> _Parts:
    rows = _Rows.of(f, g, grad=want_grad)
    value = rows.inner(f.weights)
    if not want_grad:
        return value, None, None
    e = np.exp(rows.lse)
    return value, -f.weights[..., None] * e[..., None] * rows.gbar, e


def _l2_parts(f: GaussianMixture, g: GaussianMixture, want_grad: bool) -> _Parts:
    rff = _Rows.of(f, f, grad=want_grad)
    rfg = _Rows.of(f, g, grad=want_grad)
    rgg = _Rows.of(g, g, grad=False)
    value = rff.inner(f.weights) - 2.0 * rfg.inner(f.weights) + rgg.inner(g.weights)
    if not want_grad:
        return value, None, None
    eff, efg = np.exp(rff.lse), np.exp(rfg.lse)  # sum_k w_k phi_ik, sum_j v_j phi_ij
    w = f.weights[..., None]
    gm = -2.0 * w * eff[..., None] * rff.gbar + 2.0 * w * efg[..., None] * rfg.gbar
    return value, gm, 2.0 * eff - 2.0 * efg


@_finite_result
def l2(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """Squared L2 distance between two intensities.

    .. math::  D_{L2}(f, g) = \\langle f,f\\rangle - 2\\langle f,g\\rangle + \\langle g,g\\rangle

    For two Poisson point processes with intensities ``f`` and ``g``, the Cauchy–Schwarz
    divergence of the point processes (Hoang, Vo, Vo & Mahler 2015) equals ``D_L2(f, g) / 2``
    (per unit hyper-volume): the L2 cost *is* the RFS Cauchy–Schwarz divergence of the swarm, and
    unlike the density-form :func:`cauchy_schwarz` it sees the number of agents.

    Gradient: ``dD/dm_i = -2 sum_k w_i w_k N(m_i; m_k, P_i+P_k)(P_i+P_k)^{-1}(m_i-m_k)
    + 2 sum_j w_i v_j phi_ij C_ij^{-1} d_ij``.
    """
    return _evaluate(_l2_parts, f, g, dims, return_grad)


@_finite_result
def cauchy_schwarz(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """Cauchy–Schwarz divergence between the two intensities seen as densities.

    .. math::  D_{CS}(f, g) = -\\ln \\frac{\\langle f,g\\rangle}
               {\\sqrt{\\langle f,f\\rangle \\langle g,g\\rangle}} \\;\\ge 0

    (the paper prints it without the minus sign). It is zero iff ``f`` is proportional to ``g``
    and is invariant to scaling either argument: **it ignores the number of agents**. For the
    Cauchy–Schwarz divergence between the Poisson point processes themselves, which is half the
    squared L2 distance of their intensities, use :func:`l2`.

    Computed in the log domain, so it stays finite when the mixtures are far apart.

    Raises
    ------
    ValueError
        If ``f`` or ``g`` has zero total weight (the divergence is undefined).
    """
    return _evaluate(_cauchy_schwarz_parts, f, g, dims, return_grad)


def _cauchy_schwarz_parts(f: GaussianMixture, g: GaussianMixture, want_grad: bool) -> _Parts:
    if np.any(f.mass <= 0):
        raise ValueError("cauchy_schwarz is undefined for f with zero total weight")
    if np.any(g.mass <= 0):
        raise ValueError("cauchy_schwarz is undefined for g with zero total weight")
    rff = _Rows.of(f, f, grad=want_grad)
    rfg = _Rows.of(f, g, grad=want_grad)
    lff, lfg = rff.log_inner(f.weights), rfg.log_inner(f.weights)
    lgg = _Rows.of(g, g, grad=False).log_inner(g.weights)
    value = np.maximum(0.5 * (lff + lgg) - lfg, 0.0)
    if not want_grad:
        return value, None, None
    # d/dm_i [0.5 ln<f,f> - ln<f,g>] and d/dw_i of the same.
    with np.errstate(invalid="ignore", over="ignore"):  # raised by _finite_result
        aff = np.exp(rff.lse - lff[..., None])  # sum_k w_k phi_ik / <f,f>
        afg = np.exp(rfg.lse - lfg[..., None])  # sum_j v_j phi_ij / <f,g>
    w = f.weights[..., None]
    with np.errstate(invalid="ignore"):  # 0 * inf for a zero-weight slot: its term is 0
        gm = -w * aff[..., None] * rff.gbar + w * afg[..., None] * rfg.gbar
    gm = np.where(w > 0, gm, 0.0)  # a zero-weight component does not move anything
    return value, gm, aff - afg


@_finite_result
def quadratic_term(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """The paper's all-pairs quadratic attraction (covariance indices corrected).

    .. math::  Q(f, g) = -\\sum_j \\sum_i v_j w_i \\ln \\mathcal N(n_j; m_i, S_j + P_i)

    a weighted sum of squared Mahalanobis distances (plus log-determinants) over all
    (component, target) pairs. Its gradient, ``dQ/dm_i = sum_j v_j w_i C_ij^{-1} d_ij``, is
    non-zero far from the targets, where L2 is flat, but it also pulls every component toward
    the weighted centroid of all targets (the paper's steady-state error).
    """
    return _evaluate(_quadratic_parts, f, g, dims, return_grad)


def _quadratic_parts(f: GaussianMixture, g: GaussianMixture, want_grad: bool) -> _Parts:
    r = _Rows.of(f, g, grad=False, quad=True)
    value = -(f.weights * r.qsum).sum(axis=-1)
    if not want_grad:
        return value, None, None
    return value, f.weights[..., None] * r.hsum, -r.qsum


@_finite_result
def softmin_term(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """Soft-min attraction: each component is pulled toward its *nearest* targets only.

    .. math::  A(f, g) = -\\sum_i w_i \\ln \\sum_j v_j \\mathcal N(m_i; n_j, P_i + S_j)

    Far from the targets it behaves like the quadratic term toward the closest target (a
    log-sum-exp is a smooth minimum), so it keeps a useful gradient where L2 is flat, without the
    all-pairs centroid bias of :func:`quadratic_term`. Gradient: ``dA/dm_i = w_i sum_j r_ij
    C_ij^{-1} d_ij`` with responsibilities ``r_ij = v_j phi_ij / sum_l v_l phi_il``.

    Raises
    ------
    ValueError
        If ``g`` has zero total weight.
    """
    return _evaluate(_softmin_parts, f, g, dims, return_grad)


def _softmin_parts(f: GaussianMixture, g: GaussianMixture, want_grad: bool) -> _Parts:
    if np.any(g.mass <= 0):
        raise ValueError("softmin_term is undefined for g with zero total weight")
    r = _Rows.of(f, g, grad=want_grad)
    value = -(f.weights * r.lse).sum(axis=-1)
    if not want_grad:
        return value, None, None
    return value, f.weights[..., None] * r.gbar, -r.lse


def _combine(
    f: GaussianMixture,
    g: GaussianMixture,
    extra: Callable[..., object],
    weight: float,
    dims: Sequence[int] | None,
    return_grad: bool,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    if not np.isfinite(weight) or weight < 0:
        raise ValueError(f"the attraction weight must be finite and >= 0, got {weight}")
    if not return_grad:
        return _scalar(
            np.asarray(l2(f, g, dims=dims)) + weight * np.asarray(extra(f, g, dims=dims))
        )
    v1, g1 = l2(f, g, dims=dims, return_grad=True)
    v2, g2 = extra(f, g, dims=dims, return_grad=True)
    return _scalar(np.asarray(v1) + weight * np.asarray(v2)), g1 + g2 * weight


@_finite_result
def l2_quadratic(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    quadratic_weight: float = 1.0,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """The paper's modified L2: ``D_L2(f, g) + quadratic_weight * Q(f, g)``.

    .. math::  D_{L2q}(f, g) = D_{L2}(f, g) - \\sum_j\\sum_i v_j w_i
               \\ln \\mathcal N(n_j; m_i, S_j + P_i)

    See :func:`quadratic_term`. ``D_L2q(f, f) != 0`` in general: the quadratic term is not a
    divergence, only an attraction.
    """
    return _combine(f, g, quadratic_term, quadratic_weight, dims, return_grad)


@_finite_result
def l2_softmin(
    f: GaussianMixture,
    g: GaussianMixture,
    *,
    dims: Sequence[int] | None = None,
    attraction_weight: float = 1.0,
    return_grad: bool = False,
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """L2 plus the soft-min attraction: ``D_L2(f, g) + attraction_weight * A(f, g)``.

    See :func:`softmin_term`; the remedy (MATH.md §7) for the centroid bias of
    :func:`l2_quadratic`.
    """
    return _combine(f, g, softmin_term, attraction_weight, dims, return_grad)


# --------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class DivergenceSpec:
    """One registered divergence ``D = base(f, g) + weight * term(f, g)``.

    Attributes
    ----------
    name : str
        The name every config and policy uses (``SwarmConfig.reward.divergence``,
        ``MPCConfig.divergence``, ``paper.reproduce(distance=...)``).
    value : callable
        ``value(f, g, *, dims=None, return_grad=False, **{weight: w})``: the public function
        (with ``return_grad=True`` it also returns the :class:`Gradient`).
    kind : int
        Its branch of the compiled divergence kernel
        (:mod:`rfs_swarm_env._kernels.divergence`, ``KIND_*``): the reward and the MPC horizon
        objective evaluate it there.
    weight : str or None
        The keyword of ``value`` and the field of the reward config (``RewardConfig``) that
        weights the attraction ``term``; ``None`` when there is no term.
    term : callable or None
        The attraction term alone (same signature as ``value``, without the weight).
    needs_mass : tuple of str
        ``"f"`` / ``"g"``: undefined when that mixture has zero total weight.
    """

    name: str
    value: Callable[..., object]
    kind: int
    weight: str | None = None
    term: Callable[..., object] | None = None
    needs_mass: tuple[str, ...] = ()

    def gradient(
        self, f: GaussianMixture, g: GaussianMixture, **kwargs: object
    ) -> tuple[np.ndarray, Gradient]:
        """``(D(f, g), dD/df)``: :attr:`value` with ``return_grad=True``."""
        return self.value(f, g, return_grad=True, **kwargs)  # type: ignore[return-value]

    def check_mass(
        self, f_mass: float, g_mass: float, f_name: str = "f", g_name: str = "g"
    ) -> None:
        """Raise ``ValueError`` naming the mixture if a mass this divergence needs is not > 0."""
        for key, mass, label in (("f", f_mass, f_name), ("g", g_mass, g_name)):
            if key in self.needs_mass and not float(mass) > 0:
                raise ValueError(f"divergence {self.name!r} needs {label} with total weight > 0")


# To add a divergence: one entry here (its value function, a new kernel kind) and its branch
# in rfs_swarm_env/_kernels/divergence.py (see CONTRIBUTING.md).
REGISTRY: Mapping[str, DivergenceSpec] = MappingProxyType(
    {
        spec.name: spec
        for spec in (
            DivergenceSpec("l2", l2, KIND_L2),
            DivergenceSpec("cauchy_schwarz", cauchy_schwarz, KIND_CS, needs_mass=("f", "g")),
            DivergenceSpec(
                "l2_quadratic", l2_quadratic, KIND_L2_QUADRATIC, "quadratic_weight", quadratic_term
            ),
            DivergenceSpec(
                "l2_softmin",
                l2_softmin,
                KIND_L2_SOFTMIN,
                "attraction_weight",
                softmin_term,
                needs_mass=("g",),
            ),
        )
    }
)

#: ``{name: value function}`` of every registered divergence (derived from :data:`REGISTRY`).
DIVERGENCES: dict[str, Callable[..., object]] = {n: s.value for n, s in REGISTRY.items()}


def divergence_spec(name: str) -> DivergenceSpec:
    """The registry entry of ``name``; ``ValueError`` naming the valid names if unknown."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown divergence {name!r}; choose one of {sorted(REGISTRY)}") from None


def divergence(
    name: str, f: GaussianMixture, g: GaussianMixture, **kwargs: object
) -> np.ndarray | tuple[np.ndarray, Gradient]:
    """Dispatch by name (one of :data:`DIVERGENCES`): ``divergence_spec(name).value(f, g, ...)``."""
    return divergence_spec(name).value(f, g, **kwargs)
