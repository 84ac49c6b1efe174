"""Tests of rfs_swarm_env._kernels.dynamics: the double-integrator step."""

from __future__ import annotations

import numpy as np

from rfs_swarm_env._kernels.dynamics import integrate


def test_integrate_is_the_zero_order_hold_inside_and_reflects_at_walls() -> None:
    dt = 0.1
    x = np.array([[0.0, 0.0, 1.0, -1.0], [9.99, 0.0, 1.0, 0.0]])
    u = np.array([[2.0, 0.0], [0.0, 0.0]])
    every, quiet = np.zeros(0, dtype=np.bool_), np.zeros((0, 2))
    lo, hi = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    assert integrate(x, u, quiet, 0.0, 5.0, dt, 10.0, lo, hi, True, every)
    np.testing.assert_allclose(x[0], [0.1 + 0.5 * dt * dt * 2.0, -0.1, 1.2, -1.0])
    assert x[1, 0] <= 10.0 and x[1, 2] < 0.0  # bounced off the wall at x = 10


def test_integrate_moves_only_the_masked_rows() -> None:
    x = np.array([[0.0, 0.0, 1.0, -1.0], [1.0, 2.0, 0.5, 0.5], [3.0, 0.0, -1.0, 0.0]])
    u = np.array([[2.0, 0.0], [1.0, 1.0], [0.0, -1.0]])
    lo, hi = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    mask = np.array([True, False, True])
    full, part = x.copy(), x.copy()
    quiet = np.zeros((0, 2))
    integrate(full, u, quiet, 0.0, 5.0, 0.1, 3.0, lo, hi, True, np.zeros(0, dtype=np.bool_))
    integrate(part, u, quiet, 0.0, 5.0, 0.1, 3.0, lo, hi, True, mask)
    np.testing.assert_array_equal(part[mask], full[mask])
    np.testing.assert_array_equal(part[~mask], x[~mask])


def test_integrate_clips_adds_the_noise_and_refuses_non_finite_input() -> None:
    lo, hi = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    x = np.zeros((2, 4))
    u = np.array([[5.0, -0.5], [0.0, 0.0]])
    z = np.array([[1.0, 2.0], [-1.0, 0.5]])
    every = np.zeros(0, dtype=np.bool_)
    assert integrate(x, u, z, 0.1, 2.0, 0.1, 10.0, lo, hi, True, every)
    a = np.array([[2.0 + 0.1, -0.5 + 0.2], [-0.1, 0.05]])  # clip to 2 first, then the noise
    np.testing.assert_allclose(x[:, 2:], 0.1 * a, rtol=1e-15)
    np.testing.assert_allclose(x[:, :2], 0.005 * a, rtol=1e-15)
    before = x.copy()
    bad = np.array([[0.0, 0.0], [np.nan, 0.0]])
    assert not integrate(x, bad, np.zeros((0, 2)), 0.0, 2.0, 0.1, 10.0, lo, hi, True, every)
    np.testing.assert_array_equal(x, before)  # nothing moved
    masked = np.array([True, False])  # the bad row does not move: accepted
    assert integrate(x, bad, np.zeros((0, 2)), 0.0, 2.0, 0.1, 10.0, lo, hi, True, masked)
