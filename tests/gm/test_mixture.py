"""Tests for rfs_swarm_env.gm.mixture against independent computations (scipy, quadrature, MC)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from rfs_swarm_env.gm.mixture import GaussianMixture, log_overlap, overlap


def random_spd(rng: np.random.Generator, shape: tuple[int, ...], d: int, scale=0.5) -> np.ndarray:
    A = rng.normal(size=(*shape, d, d)) * scale
    return A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(d)


def random_mixture(rng, J, d, batch=()):
    return GaussianMixture(
        rng.uniform(0.2, 2.0, (*batch, J)),
        rng.normal(size=(*batch, J, d)),
        random_spd(rng, (*batch, J), d),
    )


@pytest.mark.parametrize("d", [1, 2, 3, 4, 6])
def test_log_overlap_matches_scipy(d):
    rng = np.random.default_rng(d)
    a, b = rng.normal(size=(3, d)), rng.normal(size=(5, d))
    A, B = random_spd(rng, (3,), d), random_spd(rng, (5,), d)
    lp, sol = log_overlap(a, A, b, B, return_solution=True)
    for i in range(3):
        for j in range(5):
            C = A[i] + B[j]
            ref = multivariate_normal(b[j], C).logpdf(a[i])
            assert lp[i, j] == pytest.approx(ref, rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(sol[i, j], np.linalg.solve(C, a[i] - b[j]), rtol=1e-10)


def test_product_identity_by_quadrature():
    """integral N(x; a, A) N(x; b, B) dx = N(a; b, A + B), on a 2-D grid."""
    a, b = np.array([0.3, -0.2]), np.array([-0.5, 0.4])
    A = np.array([[0.4, 0.1], [0.1, 0.3]])
    B = np.array([[0.2, -0.05], [-0.05, 0.5]])
    g = np.linspace(-6, 6, 601)
    X, Y = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel()], axis=-1)
    prod = multivariate_normal(a, A).pdf(pts) * multivariate_normal(b, B).pdf(pts)
    quad = prod.sum() * (g[1] - g[0]) ** 2
    val = overlap(a[None], A[None], b[None], B[None])[0, 0]
    assert val == pytest.approx(quad, rel=1e-8)


def test_log_overlap_batched_equals_loop():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 3, 4, 2)), rng.normal(size=(3, 5, 2))
    A, B = random_spd(rng, (2, 3, 4), 2), random_spd(rng, (3, 5), 2)
    lp = log_overlap(a, A, b, B)
    assert lp.shape == (2, 3, 4, 5)
    for p in range(2):
        for q in range(3):
            np.testing.assert_allclose(lp[p, q], log_overlap(a[p, q], A[p, q], b[q], B[q]))


def test_log_overlap_near_singular_is_finite():
    a = np.zeros((1, 4))
    tiny = np.eye(4)[None] * 1e-12
    lp = log_overlap(a, tiny, a + 1e-7, tiny)
    assert np.all(np.isfinite(lp))


def test_log_overlap_rejects_non_pd_and_shapes():
    a = np.zeros((1, 2))
    with pytest.raises(ValueError, match="positive definite"):
        log_overlap(a, -np.eye(2)[None], a, np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="dimension mismatch"):
        log_overlap(a, np.eye(2)[None], np.zeros((1, 3)), np.eye(3)[None])
    with pytest.raises(ValueError, match="covariances A"):
        log_overlap(a, np.eye(3)[None], a, np.eye(2)[None])


def test_pdf_matches_scipy_and_mass():
    rng = np.random.default_rng(2)
    f = random_mixture(rng, 4, 3)
    x = rng.normal(size=(7, 3))
    ref = sum(f.weights[i] * multivariate_normal(f.means[i], f.covs[i]).pdf(x) for i in range(4))
    np.testing.assert_allclose(f.pdf(x), ref, rtol=1e-12)
    assert f.mass == pytest.approx(f.weights.sum())


def test_pdf_integrates_to_mass_2d():
    rng = np.random.default_rng(3)
    f = random_mixture(rng, 3, 2)
    g = np.linspace(-8, 8, 401)
    X, Y = np.meshgrid(g, g, indexing="ij")
    vals = f.pdf(np.stack([X.ravel(), Y.ravel()], axis=-1))
    assert vals.sum() * (g[1] - g[0]) ** 2 == pytest.approx(f.mass, rel=1e-6)


def test_marginal_matches_integrated_density():
    rng = np.random.default_rng(4)
    f = random_mixture(rng, 2, 2)
    m = f.marginal([1])
    assert m.dim == 1
    # integrate the 2-D density over x0 on a grid and compare with the 1-D marginal at y
    g = np.linspace(-10, 10, 2001)
    y = 0.37
    pts = np.stack([g, np.full_like(g, y)], axis=-1)
    integral = f.pdf(pts).sum() * (g[1] - g[0])
    assert m.pdf(np.array([[y]]))[0] == pytest.approx(integral, rel=1e-6)
    with pytest.raises(ValueError, match="dims"):
        f.marginal([0, 0])
    with pytest.raises(ValueError, match="dims"):
        f.marginal([5])


def test_sample_moments_and_poisson_count():
    rng = np.random.default_rng(5)
    f = GaussianMixture(
        np.array([1.0, 3.0]),
        np.array([[0.0, 0.0], [4.0, -2.0]]),
        np.array([np.eye(2) * 0.5, np.diag([0.2, 0.8])]),
    )
    x = f.sample(np.random.default_rng(0), 200_000)
    w = f.weights / f.mass
    mean = (w[:, None] * f.means).sum(0)
    cov = sum(w[i] * (f.covs[i] + np.outer(f.means[i] - mean, f.means[i] - mean)) for i in range(2))
    np.testing.assert_allclose(x.mean(0), mean, atol=0.02)
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.05)
    counts = [len(f.sample_poisson(rng)) for _ in range(4000)]
    # Poisson(4): mean 4, variance 4; standard error of the mean ~ 0.032
    assert np.mean(counts) == pytest.approx(4.0, abs=0.15)
    assert np.var(counts) == pytest.approx(4.0, abs=0.4)
    # same seed, same draw
    np.testing.assert_array_equal(
        f.sample(np.random.default_rng(9), 10), f.sample(np.random.default_rng(9), 10)
    )


def test_sample_rejects_empty_and_batched():
    f = GaussianMixture(np.zeros(1), np.zeros((1, 2)), np.eye(2)[None])
    with pytest.raises(ValueError, match="zero total weight"):
        f.sample(np.random.default_rng(0), 3)
    assert f.sample_poisson(np.random.default_rng(0)).shape == (0, 2)
    fb = GaussianMixture(
        np.ones((2, 1)), np.zeros((2, 1, 2)), np.broadcast_to(np.eye(2), (2, 1, 2, 2))
    )
    with pytest.raises(ValueError, match="unbatched"):
        fb.sample(np.random.default_rng(0), 3)


def test_pad_truncate_concatenate_preserve_intensity():
    rng = np.random.default_rng(6)
    f = random_mixture(rng, 3, 2, batch=(2,))
    x = rng.normal(size=(2, 5, 2))
    p = f.pad(7)
    assert p.n_components == 7 and p.batch_shape == (2,)
    np.testing.assert_allclose(p.pdf(x), f.pdf(x))
    np.testing.assert_array_equal(p.weights[:, 3:], 0.0)
    with pytest.raises(ValueError, match="truncate"):
        f.pad(2)
    t = p.truncate(3)
    np.testing.assert_allclose(t.pdf(x), f.pdf(x))
    assert np.all(np.diff(t.weights, axis=-1) <= 0)
    g = random_mixture(rng, 2, 2)
    c = GaussianMixture.concatenate([f, g])
    assert c.n_components == 5 and c.batch_shape == (2,)
    np.testing.assert_allclose(c.pdf(x), f.pdf(x) + g.pdf(x))
    e = GaussianMixture.empty(2, (2,))
    np.testing.assert_array_equal(e.pdf(x), 0.0)
    assert f[1].batch_shape == ()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"weights": [1.0, np.nan]}, "weights must be finite"),
        ({"weights": [1.0, -1.0]}, "non-negative"),
        ({"means": np.zeros((3, 2))}, "means must have shape"),
        ({"covs": np.zeros((2, 3, 3))}, "covs must have shape"),
        ({"covs": np.array([[[1, 0.5], [0, 1]], [[1, 0], [0, 1]]])}, "symmetric"),
        ({"covs": np.array([[[1, 2], [2, 1]], [[1, 0], [0, 1]]])}, "positive definite"),
        ({"means": np.array([[0, np.inf], [0, 0]])}, "means must be finite"),
    ],
)
def test_validation_errors_name_the_argument(kwargs, match):
    base = {"weights": [1.0, 2.0], "means": np.zeros((2, 2)), "covs": np.stack([np.eye(2)] * 2)}
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        GaussianMixture(**base)


def test_as_batch_adds_a_leading_axis_of_one_without_copying():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(3, 2, 2))
    g = GaussianMixture(
        rng.random(3), rng.normal(size=(3, 2)), A @ A.transpose(0, 2, 1) + np.eye(2)
    )
    b = g.as_batch()
    assert b.batch_shape == (1,) and b.n_components == 3
    np.testing.assert_array_equal(b[0].weights, g.weights)
    np.testing.assert_array_equal(b[0].means, g.means)
    np.testing.assert_array_equal(b[0].covs, g.covs)
    assert np.shares_memory(b.covs, g.covs)  # a view
    x = rng.normal(size=(5, 2))
    np.testing.assert_array_equal(b[0].pdf(x), g.pdf(x))
    bb = b.as_batch()  # a batch gains another axis in front
    assert bb.batch_shape == (1, 1)


@pytest.mark.parametrize("seed", range(30))
def test_defect_names_the_first_broken_rule(seed: int) -> None:
    """Against numpy: the first array (constructor order) with a NaN / inf entry, else
    "negative" if a weight is below zero, else None."""
    rng = np.random.default_rng(seed)
    B, J = rng.integers(0, 3, size=2)
    w = rng.uniform(0, 2, (B, J))
    m = rng.normal(size=(B, J, 2))
    P = np.broadcast_to(np.eye(2), (B, J, 2, 2)).copy()
    for k in rng.permutation(3)[: rng.integers(0, 3)]:
        arr = (w, m, P)[k]
        if arr.size:
            arr.flat[rng.integers(arr.size)] = rng.choice([np.nan, np.inf, -1.0])
    arrays = zip(GaussianMixture.ARRAYS, (w, m, P), strict=True)
    want = next(
        (n for n, a in arrays if not np.isfinite(a).all()), "negative" if (w < 0).any() else None
    )
    assert GaussianMixture(w, m, P, validate=False).defect() == want
