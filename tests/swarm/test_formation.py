"""Tests of rfs_swarm_env.swarm.formation: preset shapes, rotation, coercion."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import FormationConfig
from rfs_swarm_env.swarm.formation import Formation, as_formation, formation_means, make_formation


def test_preset_shapes() -> None:
    sq = formation_means("square", scale=1.0)
    assert {tuple(p) for p in sq} == {(1, 1), (-1, 1), (-1, -1), (1, -1)}
    tri = formation_means("triangle", scale=1.0)
    assert {tuple(p) for p in tri} == {(1, 1), (-1, 1), (-1, -1)}  # paper Case 3
    sc = formation_means("square_center", scale=1.0)
    assert sc.shape == (5, 2) and (0, 0) in {tuple(p) for p in sc}  # paper Case 4
    ring = formation_means("ring", n_targets=7, scale=3.0, center=(1.0, -2.0))
    assert ring.shape == (7, 2)
    np.testing.assert_allclose(np.linalg.norm(ring - [1.0, -2.0], axis=1), 3.0)
    gaps = np.diff(np.sort(np.arctan2(ring[:, 1] + 2, ring[:, 0] - 1)))
    np.testing.assert_allclose(gaps, 2 * np.pi / 7)
    line = formation_means("line", n_targets=5, scale=2.0)
    np.testing.assert_allclose(line[:, 0], [-2, -1, 0, 1, 2])
    np.testing.assert_allclose(line[:, 1], 0)


def test_random_needs_rng_and_is_reproducible() -> None:
    with pytest.raises(ValueError, match="rng"):
        formation_means("random", n_targets=3)
    a = formation_means("random", n_targets=50, scale=2.0, rng=np.random.default_rng(3))
    b = formation_means("random", n_targets=50, scale=2.0, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(a) <= 2.0)
    with pytest.raises(ValueError, match="unknown formation"):
        formation_means("hexagon")


def test_make_formation_covariances_and_weights() -> None:
    cfg = FormationConfig(preset="square", scale=2.0, position_var=0.3, velocity_var=0.7)
    f = make_formation(cfg)
    g = f.at(5.0)
    assert g is f.base and f.is_static
    np.testing.assert_allclose(g.covs[0], np.diag([0.3, 0.3, 0.7, 0.7]))
    np.testing.assert_allclose(g.weights, 1.0)
    np.testing.assert_allclose(g.means[:, 2:], 0.0)
    w = make_formation(FormationConfig(preset="custom", means=((0, 0), (1, 1)), weights=(2, 3)))
    np.testing.assert_allclose(w.base.weights, [2, 3])


def test_rotation_is_rigid_and_velocity_is_the_time_derivative() -> None:
    omega = 0.3
    cfg = FormationConfig(preset="square", scale=2.0, center=(1.0, 0.5), rotation_rate=omega)
    f = make_formation(cfg)
    t = 2.0
    g = f.at(t)
    c, s = np.cos(omega * t), np.sin(omega * t)
    R = np.array([[c, -s], [s, c]])
    expected = (f.base.means[:, :2] - [1.0, 0.5]) @ R.T + [1.0, 0.5]
    np.testing.assert_allclose(g.means[:, :2], expected, atol=1e-12)
    h = 1e-6  # independent check: central finite difference of the positions
    fd = (f.at(t + h).means[:, :2] - f.at(t - h).means[:, :2]) / (2 * h)
    np.testing.assert_allclose(g.means[:, 2:], fd, atol=1e-6)
    # an anisotropic covariance rotates as R P R^T
    P = np.diag([1.0, 0.2, 0.5, 0.5])
    base = GaussianMixture(np.ones(1), np.array([[2.0, 0, 0, 0]]), P[None])
    rot = Formation(base, np.zeros(2), omega).at(t)
    np.testing.assert_allclose(rot.covs[0, :2, :2], R @ P[:2, :2] @ R.T, atol=1e-12)


def test_as_formation_coercions() -> None:
    cfg = FormationConfig(velocity_var=0.9)
    f2 = as_formation(np.array([[0.0, 1.0], [2.0, 3.0]]), config=cfg)
    assert f2.n_targets == 2 and f2.base.dim == 4
    mix2 = GaussianMixture(np.ones(3), np.zeros((3, 2)), np.broadcast_to(np.eye(2), (3, 2, 2)))
    f3 = as_formation(mix2, config=cfg)
    np.testing.assert_allclose(f3.base.covs[0, 2:, 2:], 0.9 * np.eye(2))
    assert as_formation("triangle").n_targets == 3
    assert as_formation({"preset": "ring", "n_targets": 8}).n_targets == 8
    assert as_formation(f3) is f3
    with pytest.raises(ValueError, match="shape"):
        as_formation(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        as_formation(np.array([[np.nan, 0.0]]))
    zero = GaussianMixture(np.zeros(1), np.zeros((1, 4)), np.eye(4)[None])
    with pytest.raises(ValueError, match="positive weight"):
        Formation(zero, np.zeros(2))
