"""Property-based tests (hypothesis) of the math layer: divergences, PHD merging, OSPA / GOSPA.

Which divergences are non-negative, by definition:

* ``l2`` is ``||f - g||^2`` (an L2 norm): ``>= 0``, zero iff ``f == g``, symmetric, and its square
  root satisfies the triangle inequality.
* ``cauchy_schwarz`` is ``-ln <f,g> / sqrt(<f,f><g,g>) >= 0`` by the Cauchy–Schwarz inequality,
  zero when ``f`` is proportional to ``g``, symmetric and invariant to scaling either argument.
* ``l2_quadratic = l2 + lambda Q`` and ``l2_softmin = l2 + lambda A`` are **not** non-negative:
  ``Q`` and ``A`` contain ``-ln N(.)``, which is negative wherever a Gaussian density exceeds 1
  (small covariances). The properties tested for them are the decomposition into ``l2`` plus the
  term, and bounds on the terms:

  - ``Q(f, g) = sum_ij w_i v_j (1/2 d_ij^T C_ij^-1 d_ij + 1/2 ln det 2 pi C_ij)``, so
    ``Q >= 1/2 sum_ij w_i v_j ln det 2 pi C_ij`` (equality iff every ``d_ij = 0``), and ``Q`` is
    linear in the weights of ``f`` and of ``g``;
  - ``A(f, g) = -sum_i w_i ln sum_j v_j phi_ij`` is a smooth minimum: with ``V = sum_j v_j``,
    ``M = sum_i w_i``,
    ``-M ln V + sum_i w_i min_j(-ln phi_ij) <= A <= -M ln V + Q / V`` (the upper bound is
    Jensen's inequality for the concave ``ln``).

Every analytic gradient is compared with central finite differences. ``phd.reduce`` without
pruning or capping must preserve the total mass, the first moment ``sum w m`` and the second
moment ``sum w (P + m m^T)`` of every batch entry. OSPA and GOSPA (alpha = 2) must satisfy the
metric axioms on random finite sets.

Examples are derandomized (fixed per test), the database is off, so CI is deterministic.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.divergence import (
    DIVERGENCES,
    DivergenceOverflowError,
    cauchy_schwarz,
    l2,
    l2_quadratic,
    l2_softmin,
    quadratic_term,
    softmin_term,
)
from rfs_swarm_env.gm.metrics import gospa, ospa
from rfs_swarm_env.gm.mixture import GaussianMixture

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

_FLOATS = {"allow_nan": False, "allow_infinity": False, "allow_subnormal": False}


# --------------------------------------------------------------------------- strategies
@st.composite
def mixtures(
    draw: st.DrawFn,
    d: int,
    *,
    n_min: int = 1,
    n_max: int = 4,
    w_min: float = 0.0,
    positive_mass: bool = True,
    batch: tuple[int, ...] = (),
    spread: float = 5.0,
    grid: bool = False,
) -> GaussianMixture:
    """A valid mixture: weights in [w_min, 10], means in [-spread, spread]^d (on a 0.01 grid
    with ``grid``), covariances ``A A^T + s I`` with ``A`` entries in [-1, 1], ``s`` in
    [0.05, 2]."""
    J = draw(st.integers(n_min, n_max))
    w = draw(arrays(np.float64, batch + (J,), elements=st.floats(w_min, 10.0, **_FLOATS)))
    if positive_mass:
        w[..., 0] = np.maximum(w[..., 0], 0.1)
    m = draw(arrays(np.float64, batch + (J, d), elements=st.floats(-spread, spread, **_FLOATS)))
    if grid:  # distinct means then differ by >= 0.01 (no underflow of squared distances)
        m = np.round(m * 100.0) / 100.0
    A = draw(arrays(np.float64, batch + (J, d, d), elements=st.floats(-1.0, 1.0, **_FLOATS)))
    s = draw(arrays(np.float64, batch + (J,), elements=st.floats(0.05, 2.0, **_FLOATS)))
    P = A @ np.swapaxes(A, -1, -2) + s[..., None, None] * np.eye(d)
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    return GaussianMixture(w, m, P)


@st.composite
def mixture_pairs(draw: st.DrawFn, **kw: object) -> tuple[GaussianMixture, GaussianMixture]:
    d = draw(st.sampled_from([1, 2, 3, 4]))  # d = 2, 4: vectorised kernels; 1, 3: generic one
    return draw(mixtures(d, **kw)), draw(mixtures(d, **kw))


@st.composite
def mixture_triples(draw: st.DrawFn) -> tuple[GaussianMixture, ...]:
    d = draw(st.sampled_from([1, 2, 4]))
    return tuple(draw(mixtures(d)) for _ in range(3))


def point_sets(d: int = 2, max_size: int = 6) -> st.SearchStrategy[np.ndarray]:
    """Finite sets on a 0.01 grid in [-10, 10]^d (distinct points are at distance >= 0.01)."""
    return st.integers(0, max_size).flatmap(
        lambda n: arrays(np.int64, (n, d), elements=st.integers(-1000, 1000)).map(
            lambda a: a.astype(np.float64) / 100.0
        )
    )


# --------------------------------------------------------------------------- references
def _log_phi(f: GaussianMixture, g: GaussianMixture) -> np.ndarray:
    """``ln N(m_i; n_j, P_i + S_j)`` by plain numpy (independent of the compiled kernels)."""
    C = f.covs[:, None] + g.covs[None, :]
    diff = f.means[:, None] - g.means[None, :]
    sol = np.linalg.solve(C, diff[..., None])[..., 0]
    maha = np.einsum("ijk,ijk->ij", diff, sol)
    _, logdet = np.linalg.slogdet(2.0 * np.pi * C)
    return -0.5 * maha - 0.5 * logdet


def _logdet_2pi_c(f: GaussianMixture, g: GaussianMixture) -> np.ndarray:
    return np.linalg.slogdet(2.0 * np.pi * (f.covs[:, None] + g.covs[None, :]))[1]


def _scaled(f: GaussianMixture, a: float) -> GaussianMixture:
    return GaussianMixture(a * f.weights, f.means, f.covs)


def _inner_scale(f: GaussianMixture, g: GaussianMixture) -> float:
    """``1 + <f,f> + <g,g>``: the magnitude of the terms of an L2 value, for round-off."""

    def inner(p: GaussianMixture, q: GaussianMixture) -> float:
        return float((p.weights[:, None] * q.weights[None, :] * np.exp(_log_phi(p, q))).sum())

    return 1.0 + inner(f, f) + inner(g, g)


# --------------------------------------------------------------------------- L2
@SETTINGS
@given(mixture_pairs(positive_mass=False))
def test_l2_is_finite_non_negative_symmetric_and_zero_on_the_diagonal(pair):
    f, g = pair
    tol = 1e-9 * _inner_scale(f, g)
    v = float(l2(f, g))
    assert np.isfinite(v)
    assert v >= -tol
    assert float(l2(g, f)) == pytest.approx(v, abs=tol)
    assert abs(float(l2(f, f))) <= tol
    # homogeneous of degree 2: ||a f - a g||^2 = a^2 ||f - g||^2
    assert float(l2(_scaled(f, 3.0), _scaled(g, 3.0))) == pytest.approx(9.0 * v, abs=9.0 * tol)


@SETTINGS
@given(mixture_triples())
def test_sqrt_l2_satisfies_the_triangle_inequality(triple):
    f, g, h = triple
    tol = 1e-9 * max(_inner_scale(f, g), _inner_scale(g, h), _inner_scale(f, h))

    def dist(a, b):
        return np.sqrt(max(float(l2(a, b)), 0.0))

    assert dist(f, h) <= dist(f, g) + dist(g, h) + np.sqrt(tol)


# --------------------------------------------------------------------------- Cauchy–Schwarz
@SETTINGS
@given(mixture_pairs(), st.floats(0.01, 100.0), st.floats(0.01, 100.0))
def test_cauchy_schwarz_is_finite_non_negative_symmetric_and_scale_invariant(pair, a, b):
    f, g = pair
    v = float(cauchy_schwarz(f, g))
    assert np.isfinite(v)
    assert v >= 0.0
    assert float(cauchy_schwarz(g, f)) == pytest.approx(v, rel=1e-9, abs=1e-9)
    assert float(cauchy_schwarz(f, f)) == pytest.approx(0.0, abs=1e-9)
    # ignores the number of agents: D(a f, b g) = D(f, g), and D(f, a f) = 0
    assert float(cauchy_schwarz(_scaled(f, a), _scaled(g, b))) == pytest.approx(
        v, rel=1e-9, abs=1e-9
    )
    assert float(cauchy_schwarz(f, _scaled(f, a))) == pytest.approx(0.0, abs=1e-9)

    # reference from plain numpy: -ln <f,g> + 1/2 ln <f,f> + 1/2 ln <g,g>
    def log_inner(p, q):
        t = np.log(p.weights)[:, None] + np.log(q.weights)[None, :] + _log_phi(p, q)
        return float(np.logaddexp.reduce(t.ravel()))

    with np.errstate(divide="ignore"):
        ref = 0.5 * (log_inner(f, f) + log_inner(g, g)) - log_inner(f, g)
    assert v == pytest.approx(max(ref, 0.0), rel=1e-8, abs=1e-8)


# --------------------------------------------------------------------------- L2 + quadratic
@SETTINGS
@given(mixture_pairs(positive_mass=False), st.floats(0.0, 10.0), st.floats(0.01, 10.0))
def test_quadratic_term_bounds_linearity_and_l2_quadratic_decomposition(pair, lam, a):
    f, g = pair
    q = float(quadratic_term(f, g))
    assert np.isfinite(q)
    # Q = sum w v (maha / 2 + ln det(2 pi C) / 2) >= sum w v ln det(2 pi C) / 2
    wv = f.weights[:, None] * g.weights[None, :]
    floor = 0.5 * float((wv * _logdet_2pi_c(f, g)).sum())
    scale = 1.0 + float((wv * np.abs(_log_phi(f, g))).sum())
    assert q >= floor - 1e-9 * scale
    assert q == pytest.approx(-float((wv * _log_phi(f, g)).sum()), rel=1e-8, abs=1e-8 * scale)
    # linear in the weights of either argument
    assert float(quadratic_term(_scaled(f, a), g)) == pytest.approx(a * q, abs=1e-8 * a * scale)
    assert float(quadratic_term(f, _scaled(g, a))) == pytest.approx(a * q, abs=1e-8 * a * scale)
    # l2_quadratic = l2 + lambda Q, with l2 >= 0 (the sum itself is not sign-definite)
    v = float(l2_quadratic(f, g, quadratic_weight=lam))
    assert np.isfinite(v)
    d2 = float(l2(f, g))
    assert v == pytest.approx(d2 + lam * q, abs=1e-9 * (_inner_scale(f, g) + lam * scale))
    assert v >= lam * floor - 1e-9 * (_inner_scale(f, g) + lam * scale)


# --------------------------------------------------------------------------- L2 + soft-min
@SETTINGS
@given(mixture_pairs(), st.floats(0.0, 10.0))
def test_softmin_term_is_a_smooth_minimum_and_l2_softmin_decomposition(pair, lam):
    f, g = pair
    A = float(softmin_term(f, g))
    assert np.isfinite(A)
    M, V = float(f.mass), float(g.mass)
    nlp = -_log_phi(f, g)  # (I, J), -ln phi_ij
    lower = -M * np.log(V) + float((f.weights * nlp.min(axis=1)).sum())
    upper = -M * np.log(V) + float((f.weights[:, None] * g.weights[None, :] * nlp).sum()) / V
    scale = 1.0 + M * (abs(np.log(V)) + float(np.abs(nlp).max()))
    assert lower - 1e-9 * scale <= A <= upper + 1e-9 * scale
    assert upper == pytest.approx(
        -M * np.log(V) + float(quadratic_term(f, g)) / V, abs=1e-8 * scale
    )
    v = float(l2_softmin(f, g, attraction_weight=lam))
    assert np.isfinite(v)
    assert v == pytest.approx(
        float(l2(f, g)) + lam * A, abs=1e-9 * (_inner_scale(f, g) + lam * scale)
    )
    assert v >= lam * lower - 1e-9 * (_inner_scale(f, g) + lam * scale)


def test_l2_quadratic_and_l2_softmin_can_be_negative():
    """Why only L2 and CS are tested for non-negativity: a tight f equal to g gives L2 = 0 and
    ``-ln N(0; 0, 2 P) = ln det(2 pi 2 P) / 2 < 0`` for ``det(4 pi P) < 1``."""
    f = GaussianMixture(np.ones(1), np.zeros((1, 2)), 0.01 * np.eye(2)[None])
    assert float(l2(f, f)) == pytest.approx(0.0, abs=1e-12)
    expected = np.log(4.0 * np.pi * 0.01)  # = -ln N(0; 0, 0.02 I) in 2-D, about -2.07
    assert float(l2_quadratic(f, f)) == pytest.approx(expected, rel=1e-9)
    assert float(l2_softmin(f, f)) == pytest.approx(expected, rel=1e-9)
    assert float(l2_quadratic(f, f)) < 0 and float(l2_softmin(f, f)) < 0


# --------------------------------------------------------------------------- gradients
_GRAD_FNS = {**DIVERGENCES, "quadratic_term": quadratic_term, "softmin_term": softmin_term}


def _fd_gradient(fn, f, g, dims):
    """Central differences of ``fn(., g)`` in the means and weights of ``f``."""

    def val(w, m):
        return float(fn(GaussianMixture(w, m, f.covs, validate=False), g, dims=dims))

    def central(x, value_at):
        out = np.zeros_like(x)
        for idx in np.ndindex(x.shape):
            h = 1e-6 * (1.0 + abs(x[idx]))
            xp, xm = x.copy(), x.copy()
            xp[idx] += h
            xm[idx] -= h
            out[idx] = (value_at(xp) - value_at(xm)) / (2 * h)
        return out

    gm = central(f.means, lambda m: val(f.weights, m))
    gw = central(f.weights, lambda w: val(w, f.means))
    return gm, gw


@pytest.mark.parametrize("name", sorted(_GRAD_FNS))
@settings(SETTINGS, max_examples=25)
@given(pair=mixture_pairs(w_min=0.05, n_max=3, spread=3.0), marginal=st.booleans())
def test_gradients_agree_with_finite_differences(name, pair, marginal):
    f, g = pair
    dims = (0, 1) if marginal and f.dim >= 2 else None
    fn = _GRAD_FNS[name]
    value, grad = fn(f, g, dims=dims, return_grad=True)
    assert np.isfinite(value)
    assert np.all(np.isfinite(grad.means)) and np.all(np.isfinite(grad.weights))
    gm, gw = _fd_gradient(fn, f, g, dims)
    # round-off of a central difference: |value| eps / h; truncation: h^2 f'''
    scale = 1.0 + abs(float(value)) + _inner_scale(f, g)
    np.testing.assert_allclose(grad.means, gm, rtol=1e-4, atol=1e-6 * scale)
    np.testing.assert_allclose(grad.weights, gw, rtol=1e-4, atol=1e-6 * scale)
    if dims is not None:
        assert np.all(grad.means[..., 2:] == 0.0)


@st.composite
def _zero_weight_padded(draw, spread: float, max_pad: int):
    """``(f, padded, g)``: a pair of ``mixture_pairs(spread=spread)`` and ``f`` plus 1 to
    ``max_pad`` zero-weight unit-covariance slots, each at ``(x, ..., x)``, ``|x| <= spread``."""
    f, g = draw(mixture_pairs(n_max=3, spread=spread))
    pad = draw(st.lists(st.floats(-spread, spread, **_FLOATS), min_size=1, max_size=max_pad))
    k, d = len(pad), f.dim
    means = np.repeat(np.asarray(pad)[:, None], d, axis=1)
    zeros = GaussianMixture(np.zeros(k), means, np.broadcast_to(np.eye(d), (k, d, d)))
    return f, GaussianMixture.concatenate([f, zeros]), g


@pytest.mark.parametrize("name", sorted(_GRAD_FNS))
@settings(SETTINGS, max_examples=25)
@given(case=_zero_weight_padded(2.0, 3))
def test_zero_weight_components_are_absent(name, case):
    """Padding ``f`` with zero-weight components changes neither the value nor the means
    gradient, and the padding's own means gradient is exactly zero (moderate separations; see
    the xfail below for far ones)."""
    f, padded, g = case
    fn = _GRAD_FNS[name]
    v, grad = fn(f, g, return_grad=True)
    vp, gradp = fn(padded, g, return_grad=True)
    assert float(vp) == pytest.approx(float(v), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(gradp.means[: f.n_components], grad.means, rtol=1e-10, atol=1e-12)
    assert np.all(gradp.means[f.n_components :] == 0.0)
    assert np.all(np.isfinite(gradp.weights))


@pytest.mark.parametrize("name", sorted(_GRAD_FNS))
@settings(SETTINGS, max_examples=25)
@given(case=_zero_weight_padded(30.0, 2))
def test_far_apart_zero_weight_components_never_give_nan(name, case):
    """Far apart (up to ~190 standard deviations), a zero-weight slot of ``f`` may make a
    weight derivative unrepresentable (it grows like ``N(m_i; n_j, C_ij) / <f, g>``): then
    ``DivergenceOverflowError``, never a silent NaN or inf; otherwise the value and the means
    gradient are those without the slot, and the slot's means gradient is 0."""
    f, padded, g = case
    fn = _GRAD_FNS[name]
    v, grad = fn(f, g, return_grad=True)
    assert np.isfinite(v) and np.all(np.isfinite(grad.means))
    assert float(fn(padded, g)) == pytest.approx(float(v), rel=1e-12, abs=1e-12)
    try:
        _, gradp = fn(padded, g, return_grad=True)
    except DivergenceOverflowError as exc:
        assert "weight" in str(exc)
        return
    assert np.all(np.isfinite(gradp.means)) and np.all(np.isfinite(gradp.weights))
    np.testing.assert_allclose(gradp.means[: f.n_components], grad.means, rtol=1e-10, atol=1e-12)
    assert np.all(gradp.means[f.n_components :] == 0.0)


def test_cauchy_schwarz_zero_weight_slot_at_the_edge_of_float64():
    """Found by the properties above (fixed in d311286): at 40 unit standard deviations the
    slot's weight derivative is -5.2e173, still finite, and its means gradient must be 0, not
    ``0 * exp(...)``; at 54 it was NaN (``0 * inf``) and is now an error about the weight
    gradient (``tests/test_robustness.py``)."""
    g = GaussianMixture(np.ones(1), np.zeros((1, 1)), np.ones((1, 1, 1)))
    padded = GaussianMixture(np.array([1.0, 0.0]), np.array([[40.0], [0.0]]), np.ones((2, 1, 1)))
    v, grad = cauchy_schwarz(padded, g, return_grad=True)
    assert float(v) == pytest.approx(400.0, rel=1e-12)
    np.testing.assert_allclose(grad.means, [[20.0], [0.0]], rtol=1e-12)
    assert grad.weights[0] == pytest.approx(0.0, abs=1e-12)
    # d/dw_1 = sum_k w_k phi_1k / <f,f> - sum_j v_j phi_1j / <f,g>
    #        = N(0; 40, 2) / N(40; 40, 2) - N(0; 0, 2) / N(40; 0, 2) = exp(-400) - exp(400)
    assert grad.weights[1] == pytest.approx(np.exp(-400.0) - np.exp(400.0), rel=1e-9)


# --------------------------------------------------------------------------- PHD merging
def _moments(w, m, P):
    """Per batch entry: mass, ``sum w m`` and ``sum w (P + m m^T)``."""
    mass = w.sum(axis=-1)
    first = np.einsum("...j,...jd->...d", w, m)
    second = np.einsum("...j,...jde->...de", w, P + m[..., :, None] * m[..., None, :])
    return mass, first, second


@SETTINGS
@given(
    st.integers(1, 3).flatmap(
        lambda b: st.sampled_from([1, 2, 4]).flatmap(
            lambda d: mixtures(d, n_min=1, n_max=8, batch=(b,), positive_mass=False)
        )
    ),
    st.floats(0.0, 100.0),
)
def test_merging_preserves_mass_and_first_and_second_moments(mix, U):
    J = mix.n_components
    out = phd.reduce(mix, prune_threshold=0.0, merge_threshold=U, max_components=J)
    assert out.batch_shape == mix.batch_shape and out.n_components == J
    assert np.all(out.weights >= 0) and np.all(np.isfinite(out.weights))
    assert np.all(np.diff(out.weights, axis=-1) <= 0)  # sorted by decreasing weight
    m0, m1, m2 = _moments(mix.weights, mix.means, mix.covs)
    o0, o1, o2 = _moments(out.weights, out.means, out.covs)
    scale = 1.0 + m0[..., None] * (1.0 + np.abs(mix.means).max() ** 2 + np.abs(mix.covs).max())
    np.testing.assert_allclose(o0, m0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(o1, m1, atol=1e-10 * scale.max())
    np.testing.assert_allclose(o2, m2, atol=1e-10 * scale.max())
    used = out.weights > 0
    assert used.sum(axis=-1).max() <= (mix.weights > 0).sum(axis=-1).max()
    np.testing.assert_allclose(out.covs, np.swapaxes(out.covs, -1, -2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(out.covs[used]) > 0)


@SETTINGS
@given(
    st.sampled_from([1, 2, 4]).flatmap(
        lambda d: mixtures(d, n_min=1, n_max=6, w_min=0.01, spread=2.0, grid=True)
    ),
    st.booleans(),
)
def test_merge_threshold_zero_merges_only_identical_means(mix, duplicate):
    if duplicate:  # put an exact copy of component 0's mean (other covariance) at the end
        mix = GaussianMixture(
            np.append(mix.weights, 0.5),
            np.concatenate([mix.means, mix.means[:1]]),
            np.concatenate([mix.covs, 2.0 * mix.covs[:1]]),
        )
    J = mix.n_components
    out = phd.reduce(mix, prune_threshold=0.0, merge_threshold=0.0, max_components=J)
    n_distinct = len({tuple(row) for row in mix.means.tolist()})
    assert int((out.weights > 0).sum()) == n_distinct
    assert float(out.mass) == pytest.approx(float(mix.mass), rel=1e-12)


# --------------------------------------------------------------------------- OSPA / GOSPA
_CUTOFF = st.floats(0.1, 20.0)
_ORDER = st.floats(1.0, 3.0)


@settings(SETTINGS, max_examples=100)
@given(point_sets(), point_sets(), point_sets(), _CUTOFF, _ORDER)
def test_ospa_satisfies_the_metric_axioms(X, Y, Z, c, p):
    dxy = ospa(X, Y, c, p)
    assert 0.0 <= dxy <= c
    assert ospa(X, X, c, p) == pytest.approx(0.0, abs=1e-12)
    # identity of indiscernibles: distinct multisets (points on a 0.01 grid) are at d > 0
    same = sorted(map(tuple, X.tolist())) == sorted(map(tuple, Y.tolist()))
    assert (dxy <= 1e-12) == same
    assert ospa(Y, X, c, p) == pytest.approx(dxy, rel=1e-12, abs=1e-12)
    assert ospa(X, Z, c, p) <= dxy + ospa(Y, Z, c, p) + 1e-9 * c
    # invariant to the order of the points
    assert ospa(X[::-1], Y, c, p) == pytest.approx(dxy, rel=1e-12, abs=1e-12)


@settings(SETTINGS, max_examples=100)
@given(point_sets(), point_sets(), point_sets(), _CUTOFF, _ORDER)
def test_gospa_satisfies_the_metric_axioms(X, Y, Z, c, p):
    dxy = gospa(X, Y, c, p)
    assert np.isfinite(dxy) and dxy >= 0.0
    assert gospa(X, X, c, p) == pytest.approx(0.0, abs=1e-12)
    same = sorted(map(tuple, X.tolist())) == sorted(map(tuple, Y.tolist()))
    assert (dxy <= 1e-12) == same
    assert gospa(Y, X, c, p) == pytest.approx(dxy, rel=1e-12, abs=1e-12)
    assert gospa(X, Z, c, p) <= dxy + gospa(Y, Z, c, p) + 1e-9 * c * (1 + len(X) + len(Z))
    # the alpha = 2 decomposition reassembles the value
    value, dec = gospa(X, Y, c, p, return_decomposition=True)
    assert value == pytest.approx(dxy)
    assert dec.localisation + c**p / 2 * (dec.missed + dec.false) == pytest.approx(
        dxy**p, rel=1e-9, abs=1e-12
    )
