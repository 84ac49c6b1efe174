"""Tests of rfs_swarm_env._kernels.dynamics: the double-integrator step."""

from __future__ import annotations

import numpy as np

from rfs_swarm_env._kernels.dynamics import integrate


def test_integrate_is_the_zero_order_hold_inside_and_reflects_at_walls() -> None:
    dt = 0.1
    x = np.array([[0.0, 0.0, 1.0, -1.0], [9.99, 0.0, 1.0, 0.0]])
    u = np.array([[2.0, 0.0], [0.0, 0.0]])
    integrate(x, u, dt, 10.0, np.array([-10.0, -10.0]), np.array([10.0, 10.0]), True)
    np.testing.assert_allclose(x[0], [0.1 + 0.5 * dt * dt * 2.0, -0.1, 1.2, -1.0])
    assert x[1, 0] <= 10.0 and x[1, 2] < 0.0  # bounced off the wall at x = 10
