"""The MPC horizon's closed-loop matrix (rfs_swarm_env._kernels.adjoint.gain_matrix) and the
dense product it is propagated with (rfs_swarm_env._kernels.linalg.matmul) against numpy; the
adjoint pass itself is checked against finite differences in tests/control."""

from __future__ import annotations

import numpy as np

from rfs_swarm_env._kernels.adjoint import gain_matrix
from rfs_swarm_env._kernels.linalg import matmul


def test_gain_matrix_is_a_minus_b_times_the_gains():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    M = np.empty((4, 4))
    gain_matrix(A, B, 0.7, 1.3, M)
    K = np.hstack([0.7 * np.eye(2), 1.3 * np.eye(2)])
    np.testing.assert_allclose(M, A - B @ K, rtol=1e-14, atol=1e-15)


def test_matmul_equals_numpy():
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(3, 5)), rng.normal(size=(5, 2))
    out = np.empty((3, 2))
    matmul(A, B, out)
    np.testing.assert_allclose(out, A @ B, rtol=1e-13, atol=1e-14)
