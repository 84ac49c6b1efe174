"""Tests of rfs_swarm_env.render.raster: ellipse outlines, the intensity grid, packed blending."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.render.raster import blend_packed, ellipse_outlines, grid_intensity, pack, unpack
from rfs_swarm_env.render.scene import ScreenTransform

BOUNDS = (0.0, 10.0, 0.0, 10.0)


def test_ellipse_outline_points_are_at_n_sigma() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(5, 2, 2))
    covs = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(2)
    mix = GaussianMixture(np.ones(5), rng.uniform(3, 7, (5, 2)), covs)
    tr = ScreenTransform(BOUNDS, 400, 300, 20)
    pts, owner, k, count = ellipse_outlines(mix, tr, 1.5)
    world = tr.to_world(pts)
    d = world - mix.means[owner]
    maha = np.sqrt(np.einsum("pi,pij,pj->p", d, np.linalg.inv(covs)[owner], d))
    np.testing.assert_allclose(maha, 1.5, rtol=1e-9)
    assert set(owner.tolist()) == set(range(5))
    assert np.all((k >= 0) & (k < count))
    # about one sample per pixel of perimeter (Ramanujan's approximation)
    for j in range(5):
        ring = pts[owner == j]
        length = np.sum(np.hypot(*np.diff(np.vstack([ring, ring[:1]]), axis=0).T))
        assert abs(ring.shape[0] - length) <= 0.02 * length + 1


@pytest.mark.parametrize("n_components", [1, 7, 60])
def test_grid_intensity_matches_gaussian_mixture_pdf(n_components: int) -> None:
    rng = np.random.default_rng(n_components)
    a = rng.normal(0.0, 0.6, (n_components, 2, 2))
    covs = a @ a.transpose(0, 2, 1) + 0.02 * np.eye(2)
    mix = GaussianMixture(
        rng.uniform(0.0, 3.0, n_components), rng.normal(0, 4, (n_components, 2)), covs
    )
    xs, ys = np.linspace(-9.0, 9.0, 47), np.linspace(8.0, -8.0, 39)  # y decreasing, as on screen
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ref = mix.pdf(np.stack([X, Y], axis=-1).reshape(-1, 2)).reshape(47, 39)
    got = grid_intensity(mix, xs, ys)
    assert got.shape == (47, 39)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5 * ref.max())  # cutoff 5 sigma
    exact = grid_intensity(mix, xs, ys, cutoff=40.0)
    np.testing.assert_allclose(exact, ref, rtol=1e-10, atol=1e-14 * ref.max())


def test_grid_intensity_far_huge_and_empty_components() -> None:
    xs, ys = np.linspace(0, 1, 5), np.linspace(0, 1, 4)
    far = GaussianMixture(
        np.ones(2), np.array([[1e300, 0.0], [0.5, 0.5]]), np.eye(2)[None].repeat(2, 0)
    )
    ref = GaussianMixture(np.ones(1), np.array([[0.5, 0.5]]), np.eye(2)[None])
    np.testing.assert_allclose(grid_intensity(far, xs, ys), grid_intensity(ref, xs, ys))
    huge = GaussianMixture(np.ones(1), np.zeros((1, 2)), np.eye(2)[None] * 1e200)
    assert np.all(np.isfinite(grid_intensity(huge, xs, ys)))
    assert not grid_intensity(GaussianMixture.empty(2), xs, ys).any()
    with pytest.raises(ValueError, match="2-D"):
        grid_intensity(GaussianMixture.empty(3), xs, ys)


def test_packed_blend_matches_float_reference() -> None:
    rng = np.random.default_rng(0)
    dst = rng.integers(0, 256, (2000, 3)).astype(np.uint8)
    src = rng.integers(0, 256, (2000, 3)).astype(np.uint8)
    a = rng.integers(0, 257, 2000).astype(np.uint32)
    out = unpack(blend_packed(pack(dst), pack(src), a))
    ref = dst + (a[:, None] / 256.0) * (src.astype(float) - dst)
    assert np.max(np.abs(out - ref)) < 1.0
    np.testing.assert_array_equal(unpack(pack(dst)), dst)
