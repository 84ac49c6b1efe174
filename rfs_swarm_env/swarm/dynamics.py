"""Planar double-integrator agents in a bounded arena (MATH.md §5).

State ``x = [p_x, p_y, v_x, v_y]`` (m, m/s), input ``u = [a_x, a_y]`` (m/s^2), zero-order hold
over a step ``dt``:

.. math::  x_{k+1} = A x_k + B u_k, \\qquad
           A = \\begin{bmatrix} I_2 & dt\\, I_2 \\\\ 0 & I_2 \\end{bmatrix}, \\quad
           B = \\begin{bmatrix} \\tfrac{dt^2}{2} I_2 \\\\ dt\\, I_2 \\end{bmatrix}.

One step of :meth:`DoubleIntegrator.step`, in order:

1. the commanded acceleration is clipped per axis to ``[-max_accel, max_accel]``;
2. actuation noise ``N(0, actuation_noise_std^2 I)`` is added (a disturbance, not clipped);
3. the exact zero-order-hold update above;
4. the speed is scaled back to ``max_speed`` if it exceeds it;
5. walls: ``"reflect"`` mirrors a position that left the arena back inside and negates that
   velocity component (elastic); ``"clip"`` puts it on the wall and zeroes that velocity
   component (inelastic). Agents therefore never leave the arena.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from rfs_swarm_env._kernels.dynamics import integrate
from rfs_swarm_env.gm.motion import transition_matrices
from rfs_swarm_env.swarm.config_world import DynamicsConfig

__all__ = ["DoubleIntegrator", "transition_matrices"]  # the matrices: rfs_swarm_env.gm.motion


@dataclass(frozen=True)
class DoubleIntegrator:
    """Batched double-integrator dynamics of ``config`` (a :class:`DynamicsConfig`: time step,
    bounds and walls; see the module docstring)."""

    config: DynamicsConfig

    @functools.cached_property
    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A (4, 4), B (4, 2))`` (:func:`rfs_swarm_env.gm.motion.transition_matrices`)."""
        return transition_matrices(self.config.dt)

    def predict_moments(
        self, means: np.ndarray, covs: np.ndarray, accel: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian moments one step ahead under a known mean acceleration, noise-free:
        ``mu <- A mu + B u``, ``Sigma <- A Sigma A^T``.

        Parameters
        ----------
        means : array, shape (..., 4)
        covs : array, shape (..., 4, 4)
        accel : array, shape (..., 2)
            ``u`` (m/s^2), broadcast against ``means``.

        Returns
        -------
        means (..., 4), covs (..., 4, 4)
        """
        A, B = self.matrices
        return means @ A.T + accel @ B.T, A @ covs @ A.T

    def step(
        self,
        states: np.ndarray,
        accel: np.ndarray,
        rng: np.random.Generator | None = None,
        *,
        noise: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance ``states (..., N, 4)`` by one step under ``accel (..., N, 2)`` (m/s^2).

        The actuation noise is ``actuation_noise_std * z`` with ``z`` standard normal: drawn
        from ``rng`` (required when ``actuation_noise_std > 0``), or given as ``noise`` (the
        same shape as ``accel``: the batched simulator's per-swarm streams). Leading axes are a
        batch of swarms; ``mask (..., N)`` moves only those rows (the others are returned
        unchanged). Returns a new array of the shape of ``states``, or ``out`` (a C-contiguous
        float64 array of that shape, which may be ``states`` itself: an in-place step).

        Raises
        ------
        ValueError
            For mismatched shapes or non-finite accelerations.
        """
        x = np.asarray(states, dtype=np.float64)
        u = np.asarray(accel, dtype=np.float64)
        if x.ndim < 2 or x.shape[-1] != 4:
            raise ValueError(f"states must have shape (..., N, 4), got {x.shape}")
        if u.shape != x.shape[:-1] + (2,):
            raise ValueError(f"accel must have shape {x.shape[:-1] + (2,)}, got {u.shape}")
        cfg = self.config
        z = np.zeros((0, 2))
        if cfg.actuation_noise_std > 0:
            if noise is None:
                if rng is None:
                    raise ValueError("an rng is required when actuation_noise_std > 0")
                noise = rng.standard_normal(u.shape)
            elif np.shape(noise) != u.shape:
                raise ValueError(f"noise must have shape {u.shape}, got {np.shape(noise)}")
            z = np.ascontiguousarray(noise, dtype=np.float64).reshape(-1, 2)
        every = np.zeros(0, dtype=np.bool_)
        m = every if mask is None else np.ascontiguousarray(mask, dtype=np.bool_).reshape(-1)
        if m.size not in (0, x.size // 4):
            raise ValueError(f"mask must have shape {x.shape[:-1]}, got {np.shape(mask)}")
        if out is None:
            out = np.array(x, dtype=np.float64, order="C", copy=True)
        else:
            if out.shape != x.shape or out.dtype != np.float64 or not out.flags.c_contiguous:
                raise ValueError(f"out must be a C-contiguous float64 array of shape {x.shape}")
            if out is not x:
                out[...] = x
        x_min, x_max, y_min, y_max = cfg.arena
        ok = integrate(  # clip, noise and move in one pass (bad input: nothing moves)
            out.reshape(-1, 4),
            np.ascontiguousarray(u).reshape(-1, 2),
            z,
            cfg.actuation_noise_std,
            cfg.max_accel,
            cfg.dt,
            cfg.max_speed,
            np.array([x_min, y_min]),
            np.array([x_max, y_max]),
            cfg.boundary == "reflect",
            m,
        )
        if not ok:
            raise ValueError("accel must be finite (found NaN or inf)")
        return out

    def limit_speed(self, x: np.ndarray) -> None:
        """Scale velocities of ``x (..., n, 4)`` with speed above ``max_speed`` back to it (in
        place)."""
        vmax = self.config.max_speed
        speed2 = x[..., 2] * x[..., 2] + x[..., 3] * x[..., 3]
        fast = speed2 > vmax * vmax
        if np.any(fast):
            x[fast, 2:] *= (vmax / np.sqrt(speed2[fast]))[:, None]
