"""The planar constant-velocity (double-integrator) motion model: the one home of ``F, B, Q``.

State ``x = [p_x, p_y, v_x, v_y]`` (m, m/s), input ``u = [a_x, a_y]`` (m/s^2), zero-order hold
over a step ``dt`` (MATH.md §5):

.. math::  x_{k+1} = F x_k + B u_k, \\qquad
           F = \\begin{bmatrix} I_2 & dt\\, I_2 \\\\ 0 & I_2 \\end{bmatrix}, \\quad
           B = \\begin{bmatrix} \\tfrac{dt^2}{2} I_2 \\\\ dt\\, I_2 \\end{bmatrix}.

A white acceleration ``a ~ N(0, sigma^2 I_2)`` held over the step enters like the input, so the
process noise covariance is ``Q = sigma^2 B B^T`` (piecewise-constant white acceleration, Vo &
Ma 2006, Section VI). The agents' dynamics, the GM-PHD model and the MPC prediction all use
these matrices.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["process_noise", "transition_matrices"]


def _dt(dt: object) -> float:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
        raise TypeError(f"dt must be a real number, got {type(dt).__name__}")
    v = float(dt)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {v}")
    return v


def transition_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold matrices of the planar double integrator.

    Parameters
    ----------
    dt : float
        Time step (s), finite and > 0.

    Returns
    -------
    F : array, shape (4, 4)
        ``[[I, dt I], [0, I]]``.
    B : array, shape (4, 2)
        ``[[dt^2 / 2 I], [dt I]]``.
    """
    dt = _dt(dt)
    I2 = np.eye(2)
    F = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
    B = np.vstack([0.5 * dt * dt * I2, dt * I2])
    return F, B


def process_noise(dt: float, sigma_accel: float) -> np.ndarray:
    """White-noise-acceleration process noise ``Q = sigma^2 B B^T``, shape (4, 4).

    .. math::  Q = \\sigma^2 \\begin{bmatrix} \\tfrac{dt^4}{4} I_2 & \\tfrac{dt^3}{2} I_2 \\\\
               \\tfrac{dt^3}{2} I_2 & dt^2 I_2 \\end{bmatrix}

    Parameters
    ----------
    dt : float
        Time step (s), finite and > 0.
    sigma_accel : float
        Standard deviation ``sigma >= 0`` of the acceleration held over a step (m/s^2).
    """
    if isinstance(sigma_accel, bool) or not isinstance(
        sigma_accel, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"sigma_accel must be a real number, got {type(sigma_accel).__name__}")
    s = float(sigma_accel)
    if not (math.isfinite(s) and s >= 0.0):
        raise ValueError(f"sigma_accel must be finite and >= 0, got {s}")
    _, B = transition_matrices(dt)
    return s**2 * (B @ B.T)
