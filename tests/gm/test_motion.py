"""The constant-velocity motion model (rfs_swarm_env.gm.motion)."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.motion import process_noise, transition_matrices


@pytest.mark.parametrize("dt", [0.1, 0.5, 1.0, 2.0])
def test_transition_matrices_integrate_constant_acceleration_exactly(dt: float) -> None:
    F, B = transition_matrices(dt)
    assert F.shape == (4, 4) and B.shape == (4, 2)
    x0 = np.array([1.0, -2.0, 0.5, 3.0])
    a = np.array([0.7, -1.1])
    x = F @ x0 + B @ a
    np.testing.assert_allclose(x[:2], x0[:2] + dt * x0[2:] + 0.5 * dt**2 * a, rtol=1e-14)
    np.testing.assert_allclose(x[2:], x0[2:] + dt * a, rtol=1e-14)


def test_process_noise_is_the_white_acceleration_covariance() -> None:
    dt, sigma = 0.4, 1.5
    Q = process_noise(dt, sigma)
    I2 = np.eye(2)
    want = sigma**2 * np.block([[dt**4 / 4 * I2, dt**3 / 2 * I2], [dt**3 / 2 * I2, dt**2 * I2]])
    np.testing.assert_allclose(Q, want, rtol=1e-14)
    np.testing.assert_array_equal(Q, Q.T)
    assert np.all(process_noise(dt, 0.0) == 0.0)


@pytest.mark.parametrize("dt", [0.0, -1.0, np.inf, np.nan])
def test_bad_dt_is_named(dt: float) -> None:
    with pytest.raises(ValueError, match="dt"):
        transition_matrices(dt)
    with pytest.raises(ValueError, match="dt"):
        process_noise(dt, 1.0)


def test_bad_sigma_is_named() -> None:
    with pytest.raises(ValueError, match="sigma_accel"):
        process_noise(0.1, -1.0)
    with pytest.raises(ValueError, match="sigma_accel"):
        process_noise(0.1, np.nan)
    with pytest.raises(TypeError, match="sigma_accel"):
        process_noise(0.1, "1")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="dt"):
        transition_matrices(True)  # type: ignore[arg-type]
