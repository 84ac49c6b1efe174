"""Tests of rfs_swarm_env._kernels.dynamics: the double-integrator step."""

from __future__ import annotations

import numpy as np

from rfs_swarm_env._kernels.dynamics import integrate


def test_integrate_is_the_zero_order_hold_inside_and_reflects_at_walls() -> None:
    dt = 0.1
    x = np.array([[0.0, 0.0, 1.0, -1.0], [9.99, 0.0, 1.0, 0.0]])
    u = np.array([[2.0, 0.0], [0.0, 0.0]])
    every = np.zeros(0, dtype=np.bool_)
    integrate(x, u, dt, 10.0, np.array([-10.0, -10.0]), np.array([10.0, 10.0]), True, every)
    np.testing.assert_allclose(x[0], [0.1 + 0.5 * dt * dt * 2.0, -0.1, 1.2, -1.0])
    assert x[1, 0] <= 10.0 and x[1, 2] < 0.0  # bounced off the wall at x = 10


def test_integrate_moves_only_the_masked_rows() -> None:
    x = np.array([[0.0, 0.0, 1.0, -1.0], [1.0, 2.0, 0.5, 0.5], [3.0, 0.0, -1.0, 0.0]])
    u = np.array([[2.0, 0.0], [1.0, 1.0], [0.0, -1.0]])
    lo, hi = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    mask = np.array([True, False, True])
    full, part = x.copy(), x.copy()
    integrate(full, u, 0.1, 3.0, lo, hi, True, np.zeros(0, dtype=np.bool_))
    integrate(part, u, 0.1, 3.0, lo, hi, True, mask)
    np.testing.assert_array_equal(part[mask], full[mask])
    np.testing.assert_array_equal(part[~mask], x[~mask])
