"""One batched RFS-MPC problem builder and solver (``docs/MATH.md`` §3–§5).

A *batch* of ``n`` problems of the same shape (``K`` components, ``J`` targets, horizon ``H``):
the central controller (:class:`~rfs_swarm_env.RFSMPC`) solves a batch of one, the
decentralized policy (:class:`~rfs_swarm_env.DecentralizedRFSMPCPolicy`) a batch of one
problem per agent. Problem ``b`` is

.. math::  J_b(u_b) = \\sum_{k=0}^{H-1} r |u_{b,k}|^2 + \\sum_{k=1}^{H} D(f_{b,k}, g_b),
           \\qquad m_{k+1} = A m_k + B u_k,

and the batch objective is the sum ``sum_b J_b``: it is separable, so its minimiser is every
problem's own minimiser, and **one** quasi-Newton call solves the batch. Its value and exact
adjoint gradient come from one compiled loop over the problems that calls the MPC kernel
(:func:`rfs_swarm_env._kernels.mpc.horizon_objective`, or
:func:`~rfs_swarm_env._kernels.mpc.steered_objective` under covariance steering).

* :func:`build_problem` validates nothing about the caller's objects: it takes arrays with a
  leading batch axis and factorises every pair covariance once (:class:`MPCProblem`), or
  holds the covariances for the steering kernel (:class:`SteeredProblem`).
* :func:`rfs_swarm_env.control.mpc_solver.solve_batch` solves such a batch.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from rfs_swarm_env._kernels import mpc as kern
from rfs_swarm_env._kernels.threads import use_threads
from rfs_swarm_env.gm.divergence import REGISTRY

if TYPE_CHECKING:  # pragma: no cover
    from rfs_swarm_env.control.mpc import MPCConfig

__all__ = [
    "KINDS",
    "MPCProblem",
    "SteeredProblem",
    "build_problem",
    "response_gram",
    "use_parallel",
]

KINDS = {name: spec.kind for name, spec in REGISTRY.items()}
"""Kernel code of each divergence the MPC can optimise (the divergence registry's)."""

STATE_DIM = 4  # planar double integrator [p_x, p_y, v_x, v_y]
CONTROL_DIM = 2  # [a_x, a_y], m/s^2


# --------------------------------------------------------------------------- compiled loops
@njit(cache=True)
def _batch_objective(
    u, m0, A, B, dims, r, logw, w, tx, logv, v, prec_ff, lnorm_ff, prec_fg, lnorm_fg, kind,
    scale, attr, log_gg, want_grad, grad, values, threaded,
):  # fmt: skip
    """``sum_b J_b(u_b)``; ``values[b] = J_b`` and (``want_grad``) ``grad[b] = dJ_b/du_b``.

    ``threaded``: each problem's horizon steps in parallel threads
    (``horizon_objective_parallel``, same result).
    """
    total = 0.0
    for b in range(u.shape[0]):
        if threaded:
            val = kern.horizon_objective_parallel(
                u[b], m0[b], A, B, dims, r, logw[b], w[b], tx[b], logv[b], v[b], prec_ff[b],
                lnorm_ff[b], prec_fg[b], lnorm_fg[b], kind, scale, attr, log_gg[b], want_grad,
                grad[b],
            )  # fmt: skip
        else:
            val = kern.horizon_objective(
                u[b], m0[b], A, B, dims, r, logw[b], w[b], tx[b], logv[b], v[b], prec_ff[b],
                lnorm_ff[b], prec_fg[b], lnorm_fg[b], kind, scale, attr, log_gg[b], want_grad,
                grad[b],
            )  # fmt: skip
        values[b] = val
        total += val
    return total


@njit(cache=True)
def _batch_curvature(u, m0, A, B, dims, logw, w, tx, logv, v, prec_fg, lnorm_fg, kind, scale,
                     attr, out):  # fmt: skip
    """Attraction curvature ``out[b] (H, K)`` of every problem (``attraction_curvature``)."""
    for b in range(u.shape[0]):
        out[b] = kern.attraction_curvature(
            u[b], m0[b], A, B, dims, logw[b], w[b], tx[b], logv[b], v[b], prec_fg[b],
            lnorm_fg[b], kind, scale, attr,
        )  # fmt: skip


@njit(cache=True)
def _batch_log_gg(tx, logv, pg, lg, out):
    """``ln <g_b, g_b>`` of every problem's targets (``-inf`` when empty)."""
    for b in range(tx.shape[0]):
        out[b] = kern.log_self_inner(tx[b], logv[b], pg[b], lg[b])


@njit(cache=True)
def _batch_rollout(u, m0, A, B, out):
    """Predicted means ``out[b] (H + 1, K, 4)`` of every problem under ``u[b]``."""
    for b in range(u.shape[0]):
        out[b] = kern.rollout(u[b], m0[b], A, B)


@njit(cache=True)
def _batch_steered(
    u, gains, m0, P0, A, B, Qn, r, w, logw, tx, v, logv, S, kind, scale, attr, log_gg,
    want_grad, grad_u, grad_g, values,
):  # fmt: skip
    """``sum_b J_b`` of the covariance-steering objective (``steered_objective``)."""
    total = 0.0
    for b in range(u.shape[0]):
        val = kern.steered_objective(
            u[b], gains[b], m0[b], P0[b], A, B, Qn, r, w[b], logw[b], tx[b], v[b], logv[b],
            S[b], kind, scale, attr, log_gg[b], want_grad, grad_u[b], grad_g[b],
        )  # fmt: skip
        values[b] = val
        total += val
    return total


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def _shared(P: np.ndarray, axis: int) -> bool:
    """Whether all covariances of ``P`` are identical along ``axis``."""
    if P.shape[axis] <= 1:
        return True
    first = np.take(P, [0], axis=axis)
    return bool(np.all(P == first))


def _pairs(Pa: np.ndarray, Pb: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and log-normalisers of every pair ``Pa[b, s, i] + Pb[b, s, j]``.

    ``Pa (n, S, I, d, d)``, ``Pb (n, S, J, d, d)`` -> ``(n, S, I, J, d, d)``, ``(n, S, I, J)``.
    """
    n, s, i, d = Pa.shape[0], Pa.shape[1], Pa.shape[2], Pa.shape[3]
    j = Pb.shape[2]
    prec = np.empty((n * s, i, j, d, d))
    lnorm = np.empty((n * s, i, j))
    if i and j and n * s:
        ok = kern.pair_precisions(
            np.ascontiguousarray(Pa.reshape(n * s, i, d, d)),
            np.ascontiguousarray(Pb.reshape(n * s, j, d, d)),
            prec,
            lnorm,
        )
        if not ok:
            raise ValueError(f"{what} is not positive definite")
    return prec.reshape(n, s, i, j, d, d), lnorm.reshape(n, s, i, j)


def _log_gg(t_weights: np.ndarray, tx: np.ndarray, Sm: np.ndarray) -> np.ndarray:
    """``ln <g_b, g_b>`` per problem (a constant of the solve: it only shifts ``J``)."""
    n = t_weights.shape[0]
    S1 = Sm[:, :1]  # (n, 1, J', dd, dd): one horizon slot
    pg, lg = _pairs(S1, S1, "a target pair covariance S_j + S_l")
    out = np.full(n, -np.inf)
    if tx.shape[1]:
        _batch_log_gg(tx, _log(t_weights), pg, lg, out)
    return out


def use_parallel(option: bool | None, n_h: int, n_k: int, n_j: int) -> bool:
    """Threads over the horizon steps: as asked (``H > 1`` only), or (``None``) by the package's
    thread policy (:func:`~rfs_swarm_env._kernels.threads.use_threads`) on the
    ``H K (K + J)`` pair terms of one evaluation over ``H`` tasks."""
    if option is not None:
        return option and n_h > 1
    return use_threads(n_h * n_k * (n_k + n_j), n_h)


# --------------------------------------------------------------------------- problems
@dataclass(frozen=True)
class _Batch:
    """What every batch of problems holds (arrays with a leading batch axis ``n``): current
    means ``m0 (n, K, 4)``, dynamics ``A, B``, control weight ``r``, component weights
    ``logw, w (n, K)``, target means ``tx (n, J, dd)`` and weights ``logv, v (n, J)``, the
    divergence's kernel ``kind``, ``scale`` and ``attr`` weights, ``log_gg = ln <g, g> (n,)``
    and the horizon."""

    m0: np.ndarray
    A: np.ndarray
    B: np.ndarray
    r: float
    logw: np.ndarray
    w: np.ndarray
    tx: np.ndarray
    logv: np.ndarray
    v: np.ndarray
    kind: int
    scale: float
    attr: float
    log_gg: np.ndarray
    horizon: int

    def rollout(self, u: np.ndarray) -> np.ndarray:
        """Predicted means ``(n, H + 1, K, 4)`` under the accelerations of ``u``."""
        n, h, k = u.shape[:3]
        out = np.empty((n, h + 1, k, self.m0.shape[2]))
        _batch_rollout(np.ascontiguousarray(u[..., :CONTROL_DIM]), self.m0, self.A, self.B, out)
        return out


@dataclass(frozen=True)
class MPCProblem(_Batch):
    """``n`` MPC problems, every pair covariance factorised once.

    Beyond :class:`_Batch`: the cost dimensions ``dims (dd,)`` and the pair data
    ``prec_ff (n, S, K', K', dd, dd)``, ``prec_fg (n, S, K', J', dd, dd)`` with their
    log-normalisers (``S = 1`` or ``H`` horizon slots; ``K' = 1`` / ``J' = 1`` when all
    components / targets share one covariance); ``parallel``: threads over the horizon.
    """

    dims: np.ndarray
    prec_ff: np.ndarray
    lnorm_ff: np.ndarray
    prec_fg: np.ndarray
    lnorm_fg: np.ndarray
    parallel: bool = False

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Shape of the controls, ``(n, H, K, 2)``."""
        return (self.m0.shape[0], self.horizon, self.m0.shape[1], CONTROL_DIM)

    @functools.cached_property
    def dims_tuple(self) -> tuple[int, ...]:
        """``dims`` as a tuple: the objective kernel is compiled per ``dd = len(dims)``, its
        pair loops unrolled."""
        return tuple(int(d) for d in self.dims)

    def evaluate(self, u: np.ndarray, want_grad: bool) -> tuple[float, np.ndarray, np.ndarray]:
        """``(sum_b J_b, J (n,), dJ/du (n, H, K, 2))`` at controls ``u (n, H, K, 2)``."""
        shape = self.shape
        n = shape[0]
        grad = np.empty(shape) if want_grad else np.empty((n, 1, 1, CONTROL_DIM))
        values = np.empty(n)
        total = _batch_objective(
            u, self.m0, self.A, self.B, self.dims_tuple, self.r, self.logw, self.w, self.tx,
            self.logv, self.v, self.prec_ff, self.lnorm_ff, self.prec_fg, self.lnorm_fg,
            self.kind, self.scale, self.attr, self.log_gg, want_grad, grad, values, self.parallel,
        )  # fmt: skip
        return float(total), values, grad

    def curvature(self, u: np.ndarray) -> np.ndarray:
        """Attraction curvature ``c >= 0`` per problem, step and component, ``(n, H, K)``."""
        n, h, k, _ = self.shape
        out = np.empty((n, h, k))
        _batch_curvature(
            u, self.m0, self.A, self.B, self.dims, self.logw, self.w, self.tx, self.logv, self.v,
            self.prec_fg, self.lnorm_fg, self.kind, self.scale, self.attr, out,
        )  # fmt: skip
        return np.where(np.isfinite(out), np.maximum(out, 0.0), 0.0)


@dataclass(frozen=True)
class SteeredProblem(_Batch):
    """``n`` covariance-steering problems: controls ``(n, H, K, 4)`` = ``(u_x, u_y, k_p, k_v)``.

    The pair covariances change with the gains, so nothing is factorised ahead: the kernel
    inverts every 2 x 2 pair covariance per evaluation. Beyond :class:`_Batch`: ``P0 (n, K, 4,
    4)``, the process noise ``Qn`` and the target position covariances ``S (n, J, 2, 2)``.
    """

    P0: np.ndarray
    Qn: np.ndarray
    S: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Shape of the controls, ``(n, H, K, 4)``."""
        return (self.m0.shape[0], self.horizon, self.m0.shape[1], 2 * CONTROL_DIM)

    def evaluate(self, c: np.ndarray, want_grad: bool) -> tuple[float, np.ndarray, np.ndarray]:
        """``(sum_b J_b, J (n,), dJ/dc (n, H, K, 4))`` at commands ``c``."""
        u = np.ascontiguousarray(c[..., :CONTROL_DIM])
        k = np.ascontiguousarray(c[..., CONTROL_DIM:])
        n = c.shape[0]
        gu = np.empty_like(u) if want_grad else np.zeros((n, 1, 1, CONTROL_DIM))
        gk = np.empty_like(k) if want_grad else np.zeros((n, 1, 1, CONTROL_DIM))
        values = np.empty(n)
        total = _batch_steered(
            u, k, self.m0, self.P0, self.A, self.B, self.Qn, self.r, self.w, self.logw, self.tx,
            self.v, self.logv, self.S, self.kind, self.scale, self.attr, self.log_gg, want_grad,
            gu, gk, values,
        )  # fmt: skip
        grad = np.concatenate([gu, gk], axis=-1) if want_grad else gu
        return float(total), values, grad


def build_problem(
    config: MPCConfig,
    dynamics: tuple[np.ndarray, np.ndarray, np.ndarray],
    components: tuple[np.ndarray, np.ndarray, np.ndarray],
    targets: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> MPCProblem | SteeredProblem:
    """The batch of MPC problems of ``config`` for components and targets with a batch axis.

    Parameters
    ----------
    config : MPCConfig
        Divergence, weights, horizon, ``dims``, covariance propagation or steering.
    dynamics : (A, B, Q)
        Arrays ``(4, 4)``, ``(4, 2)``, ``(4, 4)`` (see ``double_integrator``).
    components : (weights, means, covs)
        Shapes ``(n, K)``, ``(n, K, 4)``, ``(n, K, 4, 4)``; zero weight = absent component.
    targets : (weights, means, covs)
        Shapes ``(n, J)``, ``(n, J, 4)``, ``(n, J, 4, 4)``.

    Returns
    -------
    MPCProblem or SteeredProblem

    Raises
    ------
    ValueError
        If a pair covariance ``P_i + P_l``, ``P_i + S_j`` or ``S_j + S_l`` is not positive
        definite.
    """
    A, B, Q = dynamics
    w, m, P = (np.asarray(a, dtype=np.float64) for a in components)
    v, n_t, St = (np.asarray(a, dtype=np.float64) for a in targets)
    kind = KINDS[config.divergence]
    if config.steer_covariance:
        pos = np.array([0, 1], dtype=np.intp)
        S = np.ascontiguousarray(St[:, :, :2, :2])
        tx = np.ascontiguousarray(n_t[:, :, :2])
        return SteeredProblem(
            m0=np.ascontiguousarray(m), P0=np.ascontiguousarray(0.5 * (P + np.swapaxes(P, -1, -2))),
            A=A, B=B, Qn=np.ascontiguousarray(Q), r=config.control_weight, logw=_log(w),
            w=np.ascontiguousarray(w), tx=tx, logv=_log(v), v=np.ascontiguousarray(v), S=S,
            kind=kind, scale=config.cost_scale, attr=config.attraction_weight,
            log_gg=_log_gg(v, tx, _share(St[:, None][..., pos[:, None], pos], 2)),
            horizon=config.horizon,
        )  # fmt: skip
    dims = np.arange(STATE_DIM) if config.dims is None else np.asarray(config.dims, np.intp)
    sel = np.ix_(dims, dims)
    if config.propagate_covariance:
        steps = []
        for _ in range(config.horizon):  # H matrix products, batched over problems/components
            P = A @ P @ A.T + Q
            steps.append(P)
        Ph = np.stack(steps, axis=1)  # (n, H, K, 4, 4)
    else:
        Ph = P[:, None]  # (n, 1, K, 4, 4): held over the horizon
    Pm = _share(Ph[..., sel[0], sel[1]], 2)  # (n, S, K', dd, dd)
    Sm = _share(St[:, None][..., sel[0], sel[1]], 2)  # (n, 1, J', dd, dd)
    Sb = np.ascontiguousarray(np.broadcast_to(Sm, (Sm.shape[0], Pm.shape[1]) + Sm.shape[2:]))
    prec_ff, lnorm_ff = _pairs(Pm, Pm, "a component pair covariance P_i + P_l")
    prec_fg, lnorm_fg = _pairs(Pm, Sb, "a pair covariance P_i + S_j")
    tx = np.ascontiguousarray(n_t[:, :, dims])
    return MPCProblem(
        m0=np.ascontiguousarray(m), A=A, B=B, dims=np.ascontiguousarray(dims),
        r=config.control_weight, logw=_log(w), w=np.ascontiguousarray(w), tx=tx, logv=_log(v),
        v=np.ascontiguousarray(v), prec_ff=prec_ff, lnorm_ff=lnorm_ff, prec_fg=prec_fg,
        lnorm_fg=lnorm_fg, kind=kind, scale=config.cost_scale, attr=config.attraction_weight,
        log_gg=_log_gg(v, tx, Sm), horizon=config.horizon,
        parallel=use_parallel(config.parallel, config.horizon, m.shape[1], n_t.shape[1]),
    )  # fmt: skip


def _share(P: np.ndarray, axis: int) -> np.ndarray:
    """``P`` contiguous, reduced to one entry along ``axis`` when all entries are equal."""
    if _shared(P, axis):
        P = np.take(P, [0], axis=axis) if P.shape[axis] else P
    return np.ascontiguousarray(P)


def response_gram(A: np.ndarray, B: np.ndarray, horizon: int, dims: Any) -> np.ndarray:
    """``Psi_k = G_k^T G_k`` for ``k = 1..H``, shape ``(H, 2H, 2H)``.

    ``G_k (dd, 2H)`` maps the stacked controls ``[u_0, .., u_{H-1}]`` to ``m_k[dims]``: the
    blocks ``(A^{k-1-j} B)[dims]`` for ``j < k`` and zeros after (``dims = None``: all).
    """
    n_u = B.shape[1]
    idx = np.arange(A.shape[0]) if dims is None else np.asarray(dims)
    powers = [np.eye(A.shape[0])]
    for _ in range(horizon):
        powers.append(A @ powers[-1])
    psi = np.zeros((horizon, horizon * n_u, horizon * n_u))
    for k in range(1, horizon + 1):
        G = np.zeros((idx.size, horizon * n_u))
        for j in range(k):
            G[:, j * n_u : (j + 1) * n_u] = (powers[k - 1 - j] @ B)[idx]
        psi[k - 1] = G.T @ G
    return psi
