"""Tests of rfs_swarm_env.swarm.dynamics: exact ZOH double integrator, bounds, walls, noise."""

from __future__ import annotations

import numpy as np
import pytest
from swarm_helpers import free_dynamics

from rfs_swarm_env.swarm.config import DynamicsConfig
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator, transition_matrices


def test_matrices_by_hand() -> None:
    A, B = transition_matrices(0.5)
    np.testing.assert_array_equal(A, [[1, 0, 0.5, 0], [0, 1, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(B, [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]])
    with pytest.raises(ValueError, match="dt"):
        transition_matrices(0.0)


def test_step_equals_state_space_form() -> None:
    dyn = free_dynamics(0.1, max_accel=100.0)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 4))
    u = rng.normal(size=(7, 2))
    A, B = dyn.matrices
    np.testing.assert_allclose(dyn.step(x, u), x @ A.T + u @ B.T, atol=1e-14)


def test_predicted_moments_are_those_of_stepped_samples() -> None:
    """``(A mu + B u, A Sigma A^T)`` against Monte Carlo: samples of ``N(mu, Sigma)`` stepped
    by the dynamics (no bound or wall reached) have that mean and covariance."""
    dyn = free_dynamics(0.2, max_accel=100.0)
    rng = np.random.default_rng(4)
    mu = np.array([0.5, -1.0, 0.3, 0.2])
    L = np.tril(rng.normal(size=(4, 4))) * 0.3 + 0.2 * np.eye(4)
    cov = L @ L.T
    u = np.array([1.5, -0.5])
    m, c = dyn.predict_moments(mu[None], cov[None], u[None])
    assert m.shape == (1, 4) and c.shape == (1, 4, 4)
    x = rng.multivariate_normal(mu, cov, size=200_000)
    y = dyn.step(x, np.broadcast_to(u, (x.shape[0], 2)))
    np.testing.assert_allclose(m[0], y.mean(axis=0), atol=5e-3)
    np.testing.assert_allclose(c[0], np.cov(y.T), atol=1e-2)
    # the hand-worked mean: p + dt v + dt^2 u / 2, v + dt u
    dt = 0.2
    np.testing.assert_allclose(
        m[0], np.concatenate([mu[:2] + dt * mu[2:] + 0.5 * dt**2 * u, mu[2:] + dt * u])
    )


def test_hand_integrated_trajectory() -> None:
    """Piecewise-constant acceleration: p(t) = p0 + v0 t + a t^2 / 2 on each piece (exact)."""
    dt = 0.05
    dyn = free_dynamics(dt, max_accel=100.0)
    x = np.array([[1.0, -2.0, 0.5, 0.0]])
    accel = [np.array([[2.0, -1.0]])] * 20 + [np.array([[-3.0, 0.5]])] * 10
    for u in accel:
        x = dyn.step(x, u)
    t1, t2 = 20 * dt, 10 * dt
    p1 = np.array([1.0, -2.0]) + np.array([0.5, 0.0]) * t1 + 0.5 * np.array([2.0, -1.0]) * t1**2
    v1 = np.array([0.5, 0.0]) + np.array([2.0, -1.0]) * t1
    p2 = p1 + v1 * t2 + 0.5 * np.array([-3.0, 0.5]) * t2**2
    v2 = v1 + np.array([-3.0, 0.5]) * t2
    np.testing.assert_allclose(x[0], np.concatenate([p2, v2]), atol=1e-12)


def test_acceleration_and_speed_bounds() -> None:
    arena = (-1e3, 1e3, -1e3, 1e3)
    dyn = free_dynamics(1.0, max_accel=2.0, arena=arena)
    x = dyn.step(np.zeros((1, 4)), np.array([[10.0, -10.0]]))
    np.testing.assert_allclose(x[0, 2:], [2.0, -2.0])  # clipped per axis
    slow = free_dynamics(1.0, max_accel=10.0, max_speed=1.0, arena=arena)
    x = slow.step(np.zeros((1, 4)), np.array([[3.0, 4.0]]))
    np.testing.assert_allclose(x[0, 2:], [0.6, 0.8])  # scaled back to |v| = 1
    np.testing.assert_allclose(x[0, :2], [1.5, 2.0])  # position integrated before the clamp


def test_reflecting_and_clipping_walls() -> None:
    base = {"max_accel": 1.0, "max_speed": 10.0, "arena": (-1.0, 1.0, -1.0, 1.0)}
    x0 = np.array([[0.5, 0.0, 1.0, -0.2]])
    x = free_dynamics(1.0, **base, boundary="reflect").step(x0, np.zeros((1, 2)))
    np.testing.assert_allclose(x[0], [0.5, -0.2, -1.0, -0.2])  # 1.5 mirrored to 0.5
    x = free_dynamics(1.0, **base, boundary="clip").step(x0, np.zeros((1, 2)))
    np.testing.assert_allclose(x[0], [1.0, -0.2, 0.0, -0.2])
    # a very long step never leaves the arena
    far = np.array([[0.0, 0.0, 9.0, -9.0]])
    x = free_dynamics(1.0, **base).step(far, np.zeros((1, 2)))
    assert np.all(np.abs(x[:, :2]) <= 1.0)


def test_actuation_noise_statistics() -> None:
    sigma, dt, n = 0.4, 0.1, 20000
    dyn = free_dynamics(dt, max_accel=1.0, actuation_noise_std=sigma)
    x = dyn.step(np.zeros((n, 4)), np.zeros((n, 2)), np.random.default_rng(1))
    dv = x[:, 2:] / dt  # realised acceleration
    assert abs(dv.mean()) < 5 * sigma / np.sqrt(2 * n)
    assert dv.std() == pytest.approx(sigma, rel=0.03)
    with pytest.raises(ValueError, match="rng"):
        dyn.step(np.zeros((1, 4)), np.zeros((1, 2)))


def test_bad_inputs() -> None:
    dyn = DoubleIntegrator(DynamicsConfig(actuation_noise_std=0.0))
    with pytest.raises(ValueError, match="states"):
        dyn.step(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="accel"):
        dyn.step(np.zeros((3, 4)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        dyn.step(np.zeros((1, 4)), np.array([[np.nan, 0.0]]))
    assert dyn.step(np.zeros((0, 4)), np.zeros((0, 2))).shape == (0, 4)


def test_a_batched_masked_in_place_step_is_the_swarms_step_row_by_row() -> None:
    from rfs_swarm_env.swarm.config_world import DynamicsConfig

    dyn = DoubleIntegrator(DynamicsConfig(actuation_noise_std=0.1))
    rng = np.random.default_rng(6)
    x = rng.normal(scale=4.0, size=(3, 7, 4))
    u = rng.normal(size=(3, 7, 2))
    z = rng.normal(size=(3, 7, 2))
    mask = rng.random((3, 7)) < 0.6
    got = x.copy()
    assert dyn.step(got, u, noise=z, mask=mask, out=got) is got
    for b in range(3):
        ref = dyn.step(x[b][mask[b]], u[b][mask[b]], noise=z[b][mask[b]])
        np.testing.assert_array_equal(got[b][mask[b]], ref)
        np.testing.assert_array_equal(got[b][~mask[b]], x[b][~mask[b]])
    with pytest.raises(ValueError, match="noise"):
        dyn.step(x, u, noise=z[:, :3])
    with pytest.raises(ValueError, match="out"):
        dyn.step(x, u, noise=z, out=np.zeros((3, 7, 4), dtype=np.float32))
