"""The compiled adjoint (backward) pass of the MPC horizon (numba, cached on disk;
``docs/MATH.md`` §4): :func:`adjoint` turns the per-step derivatives of the divergence
(:func:`rfs_swarm_env._kernels.divergence.terms`) into the gradient of the whole-horizon
objective with respect to every control and, with covariance steering, every feedback gain;
:func:`gain_matrix` is the closed-loop matrix ``M = A - B [kp I, kv I]`` that the forward
covariance rollout (:mod:`rfs_swarm_env._kernels.mpc`) and the backward pass share.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rfs_swarm_env._kernels.linalg import _NJIT, matmul


@njit(**_NJIT)
def adjoint(u, G, GP, gains, MP, A, B, r, live, steer, grad_u, grad_g):
    """Backward pass of a horizon objective ``J = sum_k r |u_k|^2 + sum_{k=1}^H D_k``.

    With ``m_{k+1} = A m_k + B u_k`` and (``steer``) ``P_{k+1} = M_k P_k M_k^T + Q_n``,
    ``M_k = A - B [kp I, kv I]``:

    .. math::  \\lambda_k = \\partial D_k/\\partial m_k + A^T \\lambda_{k+1}, \\quad
               \\partial J/\\partial u_{k-1} = 2 r u_{k-1} + B^T \\lambda_k,

    .. math::  \\Lambda_k = \\partial D_k/\\partial P_k + M_k^T \\Lambda_{k+1} M_k, \\quad
               \\partial J/\\partial M_{k-1} = 2 \\Lambda_k M_{k-1} P_{k-1},

    ``dJ/dkp = <dJ/dM, -B [I 0]>``, ``dJ/dkv = <dJ/dM, -B [0 I]>``.

    ``u (H, K, p)``; ``G (H, K, n)`` = ``dD_k/dm_k`` (full state); ``GP (H, K, 3)`` =
    ``dD_k/dP_k`` position-block entries (00, 01, 11), ``gains (H, K, 2)``, ``MP (H, K, n, n)``
    = ``M_k P_k`` (read only if ``steer``); ``live (K,)``: groups without cost get only the
    control penalty. Writes ``grad_u (H, K, p)`` and (``steer``) ``grad_g (H, K, 2)``.
    """
    n_h, n_k, n_u = u.shape
    n = A.shape[0]
    M = np.empty((n, n))
    lam = np.empty(n)
    tmp = np.empty(n)
    Lam = np.empty((n, n))
    T = np.empty((n, n))
    for i in range(n_k):
        if not live[i]:
            for k in range(n_h):
                for c in range(n_u):
                    grad_u[k, i, c] = 2.0 * r * u[k, i, c]
                    if steer:
                        grad_g[k, i, c] = 0.0
            continue
        for a in range(n):
            lam[a] = 0.0
            for b in range(n):
                Lam[a, b] = 0.0
        for k in range(n_h, 0, -1):
            for c in range(n):
                acc = G[k - 1, i, c]
                for a in range(n):
                    acc += A[a, c] * lam[a]
                tmp[c] = acc
            for c in range(n):
                lam[c] = tmp[c]
            for c in range(n_u):
                acc = 2.0 * r * u[k - 1, i, c]
                for a in range(n):
                    acc += B[a, c] * lam[a]
                grad_u[k - 1, i, c] = acc
            if steer:  # Lam: Lambda_{k+1} -> Lambda_k; writes grad_g[k - 1, i]. Written out
                # here: as an inlined helper, numba's reference counting of its arrays in
                # this loop cost as much as the pass itself
                if k < n_h:
                    gain_matrix(A, B, gains[k, i, 0], gains[k, i, 1], M)
                    matmul(Lam, M, T)
                    for a in range(n):
                        for b in range(a, n):
                            acc = 0.0
                            for c in range(n):
                                acc += M[c, a] * T[c, b]
                            Lam[a, b] = acc
                            Lam[b, a] = acc
                Lam[0, 0] += GP[k - 1, i, 0]
                Lam[0, 1] += GP[k - 1, i, 1]
                Lam[1, 0] += GP[k - 1, i, 1]
                Lam[1, 1] += GP[k - 1, i, 2]
                dkp = 0.0
                dkv = 0.0
                for a in range(n):
                    for c in range(n_u):
                        y_p = 0.0
                        y_v = 0.0
                        for b in range(n):
                            y_p += Lam[a, b] * MP[k - 1, i, b, c]
                            y_v += Lam[a, b] * MP[k - 1, i, b, c + n_u]
                        dkp -= y_p * B[a, c]
                        dkv -= y_v * B[a, c]
                grad_g[k - 1, i, 0] = 2.0 * dkp
                grad_g[k - 1, i, 1] = 2.0 * dkv
    return None


@njit(inline="always", **_NJIT)
def gain_matrix(A, B, kp, kv, M):
    """``M = A - B [kp I_p, kv I_p]`` (``A (n, n)``, ``B (n, p)``, ``n = 2p``) into ``M``."""
    n, p = B.shape
    for a in range(n):
        for c in range(p):
            M[a, c] = A[a, c] - kp * B[a, c]
            M[a, c + p] = A[a, c + p] - kv * B[a, c]
