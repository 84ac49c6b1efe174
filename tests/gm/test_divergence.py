"""Tests for rfs_swarm_env.gm.divergence: values against quadrature / Monte Carlo / direct sums,
gradients against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import central_difference
from scipy.stats import multivariate_normal

from rfs_swarm_env.gm.divergence import (
    DIVERGENCES,
    REGISTRY,
    Gradient,
    cauchy_schwarz,
    divergence,
    divergence_spec,
    inner_product,
    l2,
    l2_quadratic,
    l2_softmin,
    quadratic_term,
    softmin_term,
)
from rfs_swarm_env.gm.mixture import GaussianMixture


def random_spd(rng, shape, d, scale=0.4):
    A = rng.normal(size=(*shape, d, d)) * scale
    return A @ np.swapaxes(A, -1, -2) + 0.15 * np.eye(d)


def random_mixture(rng, J, d, batch=(), spread=1.0):
    return GaussianMixture(
        rng.uniform(0.3, 1.7, (*batch, J)),
        rng.normal(size=(*batch, J, d)) * spread,
        random_spd(rng, (*batch, J), d),
    )


def grid_2d(lim=7.0, n=501):
    g = np.linspace(-lim, lim, n)
    X, Y = np.meshgrid(g, g, indexing="ij")
    return np.stack([X.ravel(), Y.ravel()], axis=-1), (g[1] - g[0]) ** 2


def direct_pairs(f, g):
    """ln N(m_i; n_j, P_i + S_j) by scipy, shape (I, J): an independent reference."""
    out = np.empty((f.n_components, g.n_components))
    for i in range(f.n_components):
        for j in range(g.n_components):
            out[i, j] = multivariate_normal(g.means[j], f.covs[i] + g.covs[j]).logpdf(f.means[i])
    return out


# --------------------------------------------------------------------------- values
def test_inner_product_and_l2_against_quadrature_2d():
    rng = np.random.default_rng(0)
    f, g = random_mixture(rng, 3, 2), random_mixture(rng, 2, 2)
    pts, dA = grid_2d()
    fv, gv = f.pdf(pts), g.pdf(pts)
    assert inner_product(f, g) == pytest.approx((fv * gv).sum() * dA, rel=1e-7)
    assert l2(f, g) == pytest.approx(((fv - gv) ** 2).sum() * dA, rel=1e-7)
    ff, gg, fg = (fv * fv).sum() * dA, (gv * gv).sum() * dA, (fv * gv).sum() * dA
    assert cauchy_schwarz(f, g) == pytest.approx(-np.log(fg / np.sqrt(ff * gg)), rel=1e-6)


def test_inner_product_monte_carlo_4d():
    rng = np.random.default_rng(1)
    f, g = random_mixture(rng, 3, 4, spread=0.5), random_mixture(rng, 4, 4, spread=0.5)
    x = f.sample(np.random.default_rng(2), 400_000)
    vals = g.pdf(x) * float(f.mass)  # <f,g> = |f| E_{x ~ f/|f|}[g(x)]
    est, se = vals.mean(), vals.std() / np.sqrt(len(vals))
    assert abs(inner_product(f, g) - est) < 4 * se


def test_quadratic_and_softmin_against_direct_sums():
    rng = np.random.default_rng(3)
    f, g = random_mixture(rng, 3, 4), random_mixture(rng, 5, 4)
    lp = direct_pairs(f, g)
    q = -(f.weights[:, None] * g.weights[None, :] * lp).sum()
    assert quadratic_term(f, g) == pytest.approx(q, rel=1e-12)
    s = -(f.weights * np.log((g.weights[None, :] * np.exp(lp)).sum(1))).sum()
    assert softmin_term(f, g) == pytest.approx(s, rel=1e-12)
    assert l2_quadratic(f, g, quadratic_weight=0.5) == pytest.approx(l2(f, g) + 0.5 * q, rel=1e-12)
    assert l2_softmin(f, g, attraction_weight=2.0) == pytest.approx(l2(f, g) + 2.0 * s, rel=1e-12)


def test_identity_symmetry_and_scale_invariance():
    rng = np.random.default_rng(4)
    f, g = random_mixture(rng, 4, 4), random_mixture(rng, 3, 4)
    assert l2(f, f) == pytest.approx(0.0, abs=1e-12)
    assert cauchy_schwarz(f, f) == pytest.approx(0.0, abs=1e-12)
    assert l2(f, g) == pytest.approx(l2(g, f), rel=1e-12)
    assert cauchy_schwarz(f, g) == pytest.approx(cauchy_schwarz(g, f), rel=1e-12)
    assert cauchy_schwarz(f, g) > 0 and l2(f, g) > 0
    f3 = GaussianMixture(3.0 * f.weights, f.means, f.covs)
    # CS ignores the number of agents, L2 does not
    assert cauchy_schwarz(f3, g) == pytest.approx(cauchy_schwarz(f, g), rel=1e-12)
    assert cauchy_schwarz(f3, f) == pytest.approx(0.0, abs=1e-12)
    assert l2(f3, f) == pytest.approx(4.0 * inner_product(f, f), rel=1e-12)


def test_cs_far_apart_is_finite_and_large():
    f = GaussianMixture(np.ones(1), np.array([[0.0, 0.0]]), 0.01 * np.eye(2)[None])
    g = GaussianMixture(np.ones(1), np.array([[40.0, 0.0]]), 0.01 * np.eye(2)[None])
    v, grad = cauchy_schwarz(f, g, return_grad=True)
    # exact: -ln(N(d; 0, 2 s I) / N(0; 0, 2 s I)) = |d|^2 / (4 s)  (own-term factors cancel)
    assert v == pytest.approx(40.0**2 / (2 * 2 * 0.01), rel=1e-10)
    assert np.all(np.isfinite(grad.means)) and np.all(np.isfinite(grad.weights))


def test_dims_marginal_equals_explicit_marginal():
    rng = np.random.default_rng(5)
    f, g = random_mixture(rng, 3, 4), random_mixture(rng, 2, 4)
    for fn in DIVERGENCES.values():
        v = fn(f, g, dims=(0, 1))
        assert v == pytest.approx(fn(f.marginal([0, 1]), g.marginal([0, 1])), rel=1e-12)
        _, grad = fn(f, g, dims=(0, 1), return_grad=True)
        np.testing.assert_array_equal(grad.means[:, 2:], 0.0)


def test_batched_equals_loop():
    rng = np.random.default_rng(6)
    f, g = random_mixture(rng, 3, 2, batch=(4,)), random_mixture(rng, 2, 2)
    for name, fn in DIVERGENCES.items():
        v, grad = fn(f, g, return_grad=True)
        assert v.shape == (4,), name
        for b in range(4):
            vb, gb = fn(f[b], g, return_grad=True)
            assert v[b] == pytest.approx(vb, rel=1e-12)
            np.testing.assert_allclose(grad.means[b], gb.means, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(grad.weights[b], gb.weights, rtol=1e-12, atol=1e-15)


def test_zero_weight_components_are_absent():
    rng = np.random.default_rng(7)
    f, g = random_mixture(rng, 3, 2), random_mixture(rng, 2, 2)
    fp = f.pad(6)
    for name, fn in DIVERGENCES.items():
        v, grad = fn(fp, g, return_grad=True)
        assert v == pytest.approx(fn(f, g), rel=1e-12), name
        np.testing.assert_array_equal(grad.means[3:], 0.0)
        assert np.all(np.isfinite(grad.weights))
    # padding the target too
    assert l2(f, g.pad(5)) == pytest.approx(l2(f, g), rel=1e-12)


def test_empty_and_zero_mass():
    rng = np.random.default_rng(8)
    g = random_mixture(rng, 2, 2)
    e = GaussianMixture.empty(2)
    assert l2(e, g) == pytest.approx(inner_product(g, g), rel=1e-12)
    z = GaussianMixture(np.zeros(2), g.means, g.covs)
    with pytest.raises(ValueError, match="f with zero total weight"):
        cauchy_schwarz(z, g)
    with pytest.raises(ValueError, match="g with zero total weight"):
        cauchy_schwarz(g, z)
    with pytest.raises(ValueError, match="g with zero total weight"):
        softmin_term(g, z)


def test_bad_inputs():
    rng = np.random.default_rng(9)
    f, g = random_mixture(rng, 2, 2), random_mixture(rng, 2, 4)
    with pytest.raises(ValueError, match="state dimension"):
        l2(f, g)
    with pytest.raises(TypeError):
        l2(f, np.zeros(3))
    with pytest.raises(ValueError, match="unknown divergence"):
        divergence("kl", f, f)
    with pytest.raises(ValueError, match="attraction weight"):
        l2_quadratic(f, f, quadratic_weight=-1.0)
    assert divergence("l2", f, f) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- registry
def test_registry_is_the_one_list_of_divergences():
    assert (
        tuple(DIVERGENCES)
        == tuple(REGISTRY)
        == (
            "l2",
            "cauchy_schwarz",
            "l2_quadratic",
            "l2_softmin",
        )
    )
    assert len({spec.kind for spec in REGISTRY.values()}) == len(REGISTRY)
    for name, spec in REGISTRY.items():
        assert divergence_spec(name) is spec and DIVERGENCES[name] is spec.value
        assert (spec.weight is None) == (spec.term is None)
    with pytest.raises(ValueError, match=r"unknown divergence 'kl'; choose one of \['cauchy"):
        divergence_spec("kl")
    with pytest.raises(TypeError):
        REGISTRY["kl"] = REGISTRY["l2"]  # read-only: entries are added in the source


def test_registry_entry_is_base_plus_weighted_term():
    rng = np.random.default_rng(21)
    f, g = random_mixture(rng, 3, 2), random_mixture(rng, 2, 2)
    for spec in REGISTRY.values():
        value, grad = spec.gradient(f, g)
        assert isinstance(grad, Gradient)
        assert value == pytest.approx(spec.value(f, g), rel=1e-14)
        if spec.term is None:
            continue
        v, gr = spec.gradient(f, g, **{spec.weight: 0.3})
        t, gt = spec.term(f, g, return_grad=True)
        assert v == pytest.approx(l2(f, g) + 0.3 * t, rel=1e-12)
        np.testing.assert_allclose(gr.means, (l2(f, g, return_grad=True)[1] + gt * 0.3).means)


def test_registry_mass_requirements():
    cs, soft, plain = REGISTRY["cauchy_schwarz"], REGISTRY["l2_softmin"], REGISTRY["l2"]
    with pytest.raises(ValueError, match="'cauchy_schwarz' needs components with total"):
        cs.check_mass(0.0, 1.0, f_name="components", g_name="targets")
    with pytest.raises(ValueError, match="'l2_softmin' needs g with total weight > 0"):
        soft.check_mass(1.0, 0.0)
    soft.check_mass(0.0, 1.0)
    plain.check_mass(0.0, 0.0)


# --------------------------------------------------------------------------- gradients
def _fd_grad(fn, f, g, eps=1e-6, **kw):
    gm = central_difference(
        lambda m: fn(GaussianMixture(f.weights, m, f.covs), g, **kw), f.means, eps
    )
    gw = central_difference(
        lambda w: fn(GaussianMixture(w, f.means, f.covs), g, **kw), f.weights, eps
    )
    return gm, gw


@pytest.mark.parametrize("name", sorted(DIVERGENCES))
@pytest.mark.parametrize("dims", [None, (0, 1)])
def test_gradients_match_finite_differences(name, dims):
    rng = np.random.default_rng(10)
    f, g = random_mixture(rng, 3, 4, spread=0.8), random_mixture(rng, 2, 4, spread=0.8)
    fn = DIVERGENCES[name]
    _, grad = fn(f, g, dims=dims, return_grad=True)
    gm, gw = _fd_grad(fn, f, g, dims=dims)
    assert np.abs(grad.means - gm).max() <= 1e-6 * np.abs(gm).max()
    assert np.abs(grad.weights - gw).max() <= 1e-6 * np.abs(gw).max()


def test_gradient_of_quadratic_and_softmin_terms():
    rng = np.random.default_rng(11)
    f, g = random_mixture(rng, 2, 2), random_mixture(rng, 3, 2)
    for fn in (quadratic_term, softmin_term):
        _, grad = fn(f, g, return_grad=True)
        gm, gw = _fd_grad(fn, f, g)
        assert np.abs(grad.means - gm).max() <= 1e-6 * np.abs(gm).max()
        assert np.abs(grad.weights - gw).max() <= 1e-6 * np.abs(gw).max()


def test_gradient_vanishes_at_optimum():
    rng = np.random.default_rng(12)
    f = random_mixture(rng, 3, 2)
    for fn in (l2, cauchy_schwarz):
        _, grad = fn(f, f, return_grad=True)
        np.testing.assert_allclose(grad.means, 0.0, atol=1e-12)


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5])
def test_all_kernel_paths_agree_with_direct_sums(d):
    """d = 2, 4 use the vectorised SoA kernels, other d the generic one."""
    rng = np.random.default_rng(20 + d)
    f, g = random_mixture(rng, 4, d), random_mixture(rng, 3, d)
    lp_fg, lp_ff, lp_gg = direct_pairs(f, g), direct_pairs(f, f), direct_pairs(g, g)
    ip = lambda lp, w, v: (w[:, None] * v[None, :] * np.exp(lp)).sum()  # noqa: E731
    fg, ff, gg = (
        ip(lp_fg, f.weights, g.weights),
        ip(lp_ff, f.weights, f.weights),
        ip(lp_gg, g.weights, g.weights),
    )
    assert l2(f, g) == pytest.approx(ff - 2 * fg + gg, rel=1e-10)
    assert cauchy_schwarz(f, g) == pytest.approx(-np.log(fg / np.sqrt(ff * gg)), rel=1e-10)
    _, grad = l2_softmin(f, g, return_grad=True)
    gm, gw = _fd_grad(l2_softmin, f, g)
    assert np.abs(grad.means - gm).max() <= 1e-6 * np.abs(gm).max()
    assert np.abs(grad.weights - gw).max() <= 1e-6 * np.abs(gw).max()
