r"""Covariance steering: how one group command moves a group's mean *and* shrinks its spread.

With ``steering.mode = "mean_covariance"`` the commander sends each group ``g`` a command
``c_g = (u_x, u_y, k_p, k_v)`` together with the group's mean ``xhat_g = [phat_g, vhat_g]`` as
the commander estimates it. Every agent ``i`` of the group applies

.. math::  a_i = \operatorname{clip}\Big(u_g + k_p (\hat p_g - p_i) + k_v (\hat v_g - v_i)
           + \mathbb 1[d_i > r_j] \, \tfrac{k_v^2}{4} \big(1 - r_j / d_i\big) (\hat p_g - p_i),
           \; \pm a_{max}\Big)

(per axis; ``d_i = ||phat_g - p_i||``). The first three terms are the linear feedback
``u_g + K_g (xhat_g - x_i)`` with
``K_g = [k_p I, k_v I]``; within the *join radius* ``r_j`` of the group mean it is all there is,
and the group's deviations ``e_i = x_i - xhat_g`` then evolve exactly as

.. math::  e' = (A - B K_g) e + B w, \qquad
           P' = (A - B K_g) P (A - B K_g)^T + \sigma_u^2 B B^T

(:func:`propagate_covariance`; ``w ~ N(0, sigma_u^2 I)`` the actuation noise, ``A, B`` the
double integrator of :mod:`rfs_swarm_env.swarm.dynamics`). The linear law is shape-preserving: it
scales every deviation alike, so a straggler (a newborn far from its group) would stay a
straggler while the group's core collapses. The last term treats stragglers apart: an agent
farther than ``r_j`` from its group's mean is pulled in by the extra position gain
``k_v^2 / 4``, the gain that the group's velocity gain damps critically, until it is inside the
radius, and the commander's group statistics leave stragglers out
(:class:`~rfs_swarm_env.SwarmSimulator` gates them), so the spread it regulates is the
core's. Zero control (``u = 0``, ``K = 0``) is zero acceleration for every agent.
``mode = "mean"`` is the paper's command: one acceleration per group, ``a_i = u_g``.

The action of the Gymnasium env maps ``[-1, 1]`` affinely onto the command
(:func:`command_from_action`): ``u = a_{0:2} a_max``, ``k_p = (a_2 + 1)/2 k_{p,max}``,
``k_v = (a_3 + 1)/2 k_{v,max}``; zero control (``u = 0``, ``K = 0``) is the action
``(0, 0, -1, -1)`` (:func:`zero_action`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rfs_swarm_env._kernels.steering import feedback
from rfs_swarm_env.gm.motion import transition_matrices
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.utils.validation import finite_array

__all__ = [
    "action_from_command",
    "clipped_command",
    "closed_loop_matrix",
    "command_bounds",
    "command_from_action",
    "command_width",
    "config_bounds",
    "feedback_accelerations",
    "join_radii",
    "propagate_covariance",
    "to_action",
    "to_command",
    "zero_action",
]


def command_width(config: SwarmConfig) -> int:
    """Entries of one group's command: 2 (``"mean"``) or 4 (``"mean_covariance"``)."""
    return 4 if config.steering.mode == "mean_covariance" else 2


def command_bounds(
    max_accel: float, kp_max: float | None = None, kv_max: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of one group's command, shapes (w,): ``(u_x, u_y)`` in
    ``[-max_accel, max_accel]``, then (when the gain bounds are given) ``k_p`` in
    ``[0, kp_max]`` and ``k_v`` in ``[0, kv_max]``."""
    lo, hi = [-max_accel, -max_accel], [max_accel, max_accel]
    if kp_max is not None and kv_max is not None:
        lo, hi = [*lo, 0.0, 0.0], [*hi, kp_max, kv_max]
    return np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)


def config_bounds(config: SwarmConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`command_bounds` of a configuration's command (its ``steering.mode``)."""
    st = config.steering
    if st.mode == "mean_covariance":
        return command_bounds(config.max_accel, st.kp_max, st.kv_max)
    return command_bounds(config.max_accel)


def to_command(action: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The affine map of ``[-1, 1]`` (clipped first) onto ``[lo, hi]`` per command entry."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return lo + 0.5 * (a + 1.0) * (hi - lo)


def to_action(command: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_command`, clipped to ``[-1, 1]``."""
    c = np.asarray(command, dtype=np.float64)
    return np.clip(2.0 * (c - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def command_from_action(action: np.ndarray, config: SwarmConfig) -> np.ndarray:
    """Physical group commands from an action in ``[-1, 1]`` (clipped first).

    Parameters
    ----------
    action : array, shape (..., K, w)
        ``w = command_width(config)``: ``(a_x, a_y)`` or ``(a_x, a_y, a_p, a_v)``.

    Returns
    -------
    commands : array, shape (..., K, w)
        ``(u_x, u_y) = (a_x, a_y) max_accel`` in m/s^2, then ``k_p = (a_p + 1)/2 kp_max``
        (1/s^2) and ``k_v = (a_v + 1)/2 kv_max`` (1/s).
    """
    return to_command(action, *config_bounds(config))


def action_from_command(commands: np.ndarray, config: SwarmConfig) -> np.ndarray:
    """Inverse of :func:`command_from_action` (the result clipped to ``[-1, 1]``)."""
    return to_action(commands, *config_bounds(config))


def zero_action(config: SwarmConfig) -> np.ndarray:
    """The action of zero control (``u = 0`` and ``K = 0``), shape ``(K, w)``, float32."""
    a = to_action(np.zeros(command_width(config)), *config_bounds(config))
    return np.broadcast_to(a, (config.n_groups, a.size)).astype(np.float32)


def clipped_command(
    config: SwarmConfig,
    *,
    group_accel: np.ndarray | None = None,
    group_command: np.ndarray | None = None,
    batch_shape: tuple[int, ...] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """The commander's command, validated and clipped: ``(u (..., K, 2), command (..., K, 4))``.

    ``group_command (..., K, 4)``: ``(u_x, u_y, k_p, k_v)`` with ``u`` clipped per axis to
    ``max_accel`` and the gains to ``[0, steering.kp_max]``, ``[0, steering.kv_max]``;
    ``group_accel (..., K, 2)``: the mean-only command (zero gains). Give exactly one. The
    leading axes ``...`` are ``batch_shape`` (a batch of swarms: the batched simulator).
    ``TypeError`` for a non-real dtype, ``ValueError`` for a wrong shape or NaN / inf.
    """
    amax, k = config.max_accel, config.n_groups
    if group_command is not None:
        c = finite_array("group_command", group_command, (*batch_shape, k, 4))
        st = config.steering
        c = np.concatenate(
            [
                np.clip(c[..., :2], -amax, amax),
                np.clip(c[..., 2:3], 0.0, st.kp_max),
                np.clip(c[..., 3:4], 0.0, st.kv_max),
            ],
            axis=-1,
        )
        return c[..., :2], c
    a = np.clip(finite_array("group_accel", group_accel, (*batch_shape, k, 2)), -amax, amax)
    return a, np.concatenate([a, np.zeros(a.shape)], axis=-1)


def feedback_accelerations(
    states: np.ndarray,
    groups: np.ndarray,
    group_means: np.ndarray,
    commands: np.ndarray,
    *,
    join_radius: float | np.ndarray,
    max_accel: float,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Per-agent accelerations of the steering law (module docstring), clipped per axis.

    Parameters
    ----------
    states : array, shape (..., n, 4)
        Agent states ``[p_x, p_y, v_x, v_y]`` (m, m/s). Leading axes are a batch of swarms,
        evaluated in one pass (the batched simulator).
    groups : int array, shape (..., n)
        Group of each agent, in ``[0, K)``.
    group_means : array, shape (..., K, 4)
        The broadcast group means ``xhat_g`` (the commander's estimate).
    commands : array, shape (..., K, 4)
        ``(u_x, u_y, k_p, k_v)`` per group (m/s^2, 1/s^2, 1/s).
    join_radius : float or array, shape (K,) or (..., K)
        ``r_j`` (m), one for all groups or one per group (:func:`join_radii`); ``inf``
        switches the stragglers' extra pull off.
    max_accel : float
        Per-axis bound (m/s^2).
    mask : bool array, shape (..., n), optional
        Agents to evaluate (the alive ones); the others get zero (their group may be any).

    Returns
    -------
    accel : array, shape (..., n, 2)

    Computed by the compiled kernel :func:`rfs_swarm_env._kernels.steering.feedback`.
    """
    x = np.asarray(states, dtype=np.float64)
    batch, (n, k) = x.shape[:-2], (x.shape[-2], np.shape(group_means)[-2])
    nb = math.prod(batch)

    def sets(a: Any, tail: tuple[int, ...], dtype: Any = np.float64) -> np.ndarray:
        a = np.asarray(a, dtype=dtype)
        if a.shape != batch + tail:
            a = np.broadcast_to(a, batch + tail)
        return np.ascontiguousarray(a.reshape((nb, *tail)))

    m = np.zeros((nb, 0), dtype=np.bool_) if mask is None else sets(mask, (n,), np.bool_)
    a = feedback(
        sets(x, (n, 4)),
        sets(groups, (n,), np.int64),
        sets(group_means, (k, 4)),
        sets(commands, (k, 4)),
        sets(join_radius, (k,)),
        float(max_accel),
        m,
    )
    return a.reshape(batch + (n, 2))


def join_radii(covs: np.ndarray, join_radius: float, join_sigmas: float) -> np.ndarray:
    """Per-group join radius: ``r_g = max(r_j, n_sigma sqrt(tr P_g^{pos} / 2))`` (m).

    A group broader than the floor ``r_j`` keeps its own members (a group that is still
    spread out is not mistaken for stragglers); a compact group gates at ``r_j``.

    Parameters
    ----------
    covs : array, shape (..., K, >= 2, >= 2)
        Group covariances (the position block is used).

    Returns
    -------
    array, shape (..., K)
    """
    P = np.asarray(covs, dtype=np.float64)
    sigma = np.sqrt(np.maximum(0.5 * (P[..., 0, 0] + P[..., 1, 1]), 0.0))
    return np.maximum(join_radius, join_sigmas * sigma)


def closed_loop_matrix(dt: float, kp: np.ndarray, kv: np.ndarray) -> np.ndarray:
    """``A - B K`` with ``K = [k_p I, k_v I]``, batched over the gains: shape (..., 4, 4)."""
    A, B = transition_matrices(dt)
    kp = np.asarray(kp, dtype=np.float64)
    kv = np.asarray(kv, dtype=np.float64)
    K = np.zeros(np.broadcast(kp, kv).shape + (2, 4))
    K[..., 0, 0] = K[..., 1, 1] = kp
    K[..., 0, 2] = K[..., 1, 3] = kv
    return A - B @ K


def propagate_covariance(
    covs: np.ndarray, kp: np.ndarray, kv: np.ndarray, dt: float, accel_noise_std: float = 0.0
) -> np.ndarray:
    """One step of a group covariance under the linear feedback law.

    .. math::  P' = (A - B K) P (A - B K)^T + \\sigma_u^2 B B^T, \\qquad K = [k_p I, k_v I]

    Parameters
    ----------
    covs : array, shape (..., 4, 4)
    kp, kv : arrays broadcastable to ``covs.shape[:-2]``
        Gains (1/s^2, 1/s).
    dt : float
        Step (s).
    accel_noise_std : float
        ``sigma_u`` (m/s^2).

    Returns
    -------
    array, shape (..., 4, 4)
    """
    M = closed_loop_matrix(dt, kp, kv)
    _, B = transition_matrices(dt)
    P = np.asarray(covs, dtype=np.float64)
    out = M @ P @ np.swapaxes(M, -1, -2) + accel_noise_std**2 * (B @ B.T)
    return 0.5 * (out + np.swapaxes(out, -1, -2))
