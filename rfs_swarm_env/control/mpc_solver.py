"""The one solver of batched RFS-MPC problems (:mod:`rfs_swarm_env.control.mpc_problem`).

:func:`solve_batch` minimises the sum of the ``n`` problems' objectives with one scipy call
(L-BFGS-B, optionally box-bounded, or BFGS) in preconditioned variables
(:class:`Preconditioner`, or :class:`BoxScaling` under covariance steering) and keeps, per
problem, the better of the iterate and the initial guess (:class:`BatchSolution`). The bundled
OpenBLAS runs on one thread during the call (:class:`SingleThreadedBLAS`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import Bounds, minimize

from rfs_swarm_env.control.mpc_problem import CONTROL_DIM, MPCProblem, SteeredProblem
from rfs_swarm_env.swarm.steering import command_bounds

if TYPE_CHECKING:  # pragma: no cover
    from rfs_swarm_env.control.mpc import MPCConfig

__all__ = [
    "BatchSolution",
    "BoxScaling",
    "Preconditioner",
    "SingleThreadedBLAS",
    "clip_controls",
    "control_bounds",
    "solve_batch",
]


# --------------------------------------------------------------------------- variables
def control_bounds(config: MPCConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-entry bounds ``(lo, hi)`` of one component's control (needs ``max_accel``):
    ``(u_x, u_y)``, and under steering ``(k_p, k_v)`` with ``k_v >= kv_min``."""
    amax = float(config.max_accel)  # type: ignore[arg-type]
    if not config.steer_covariance:
        return command_bounds(amax)
    lo, hi = command_bounds(amax, config.kp_max, config.kv_max)
    lo[3] = config.kv_min
    return lo, hi


def clip_controls(controls: np.ndarray, config: MPCConfig) -> np.ndarray:
    """Controls clipped to their bounds (unchanged without ``max_accel``)."""
    if config.max_accel is None:
        return controls
    return np.clip(controls, *control_bounds(config))


class Preconditioner:
    """Optimiser variables ``z_c = L_c^T u_c`` per problem and component ``c``.

    ``u_c (2H,)`` stacks the component's controls over the horizon (``z`` is laid out
    ``(n, K, H, 2)``). With ``Psi_k`` the Gram matrix of the response of the cost dimensions at
    step ``k`` (:func:`response_gram`) and ``c_kc`` the attraction curvature along the initial
    guess, ``M_c = 2 r I + sum_k c_kc Psi_k = L_c L_c^T`` models the Hessian of ``J`` in
    ``u_c``, so the Hessian in ``z`` is close to identity: few quasi-Newton iterations for long
    horizons. With acceleration bounds the diagonal ``s_c = sqrt(diag M_c)`` is used (boxes stay
    boxes); ``preconditioner="diagonal"``: ``s = sqrt(2 r)``.
    """

    def __init__(
        self, config: MPCConfig, prob: MPCProblem, u0: np.ndarray, gram: np.ndarray
    ) -> None:
        n, h, k, p = prob.shape
        self.shape = prob.shape
        self.diagonal = config.max_accel is not None or config.preconditioner == "diagonal"
        if config.preconditioner == "diagonal":
            self.s = np.full((n * k, h * p), np.sqrt(2.0 * prob.r))
            return
        curv = prob.curvature(u0)  # (n, H, K)
        c = np.ascontiguousarray(curv.transpose(1, 0, 2).reshape(h, n * k))
        M = 2.0 * prob.r * np.eye(h * p) + np.einsum("ki,kab->iab", c, gram)
        if self.diagonal:
            self.s = np.sqrt(np.einsum("kii->ki", M))  # (nK, 2H)
        else:
            self.L = np.linalg.cholesky(M)  # (nK, 2H, 2H)
            self.Linv = np.linalg.inv(self.L)

    def _stack(self, u: np.ndarray) -> np.ndarray:  # (n, H, K, p) -> (nK, Hp)
        n, h, k, p = self.shape
        return u.transpose(0, 2, 1, 3).reshape(n * k, h * p)

    def _unstack(self, v: np.ndarray) -> np.ndarray:  # (nK, Hp) -> (n, H, K, p)
        n, h, k, p = self.shape
        return np.ascontiguousarray(v.reshape(n, k, h, p).transpose(0, 2, 1, 3))

    def bounds(self, config: MPCConfig) -> Bounds | None:
        """Box of ``z`` for ``|u| <= max_accel`` (diagonal variables only), else ``None``."""
        if config.max_accel is None or config.solver != "L-BFGS-B":
            return None
        zb = config.max_accel * self.s.ravel()
        return Bounds(-zb, zb)

    def to_z(self, u: np.ndarray) -> np.ndarray:
        v = self._stack(u)
        if self.diagonal:
            return (self.s * v).ravel()
        return np.einsum("kba,kb->ka", self.L, v).ravel()

    def to_u(self, z: np.ndarray) -> np.ndarray:
        v = z.reshape(self.shape[0] * self.shape[2], -1)
        if self.diagonal:
            return self._unstack(v / self.s)
        return self._unstack(np.einsum("kba,kb->ka", self.Linv, v))

    def grad_z(self, grad_u: np.ndarray) -> np.ndarray:
        g = self._stack(grad_u)
        if self.diagonal:
            return (g / self.s).ravel()
        return np.einsum("kab,kb->ka", self.Linv, g).ravel()


class BoxScaling:
    """Optimiser variables of the steering commands: ``z = c / c_max`` (bounds stay boxes).

    The accelerations are free per step, ``(H, K, 2)``; the gains are held over the horizon
    (move blocking, ``(K, 2)``): one gain pair per component is what the commander applies
    next, and it conditions the problem far better than ``H`` independent pairs. ``z`` is laid
    out per problem: ``[accelerations (H K 2), gains (K 2)]``.
    """

    def __init__(self, config: MPCConfig, shape: tuple[int, int, int, int]) -> None:
        lo, hi = control_bounds(config)
        n, h, k, _ = shape
        self.shape = shape
        self.n_u = h * k * CONTROL_DIM

        def per_problem(a: np.ndarray) -> np.ndarray:
            acc = np.broadcast_to(a[:2], (h, k, 2)).ravel()
            gains = np.broadcast_to(a[2:], (k, 2)).ravel()
            return np.tile(np.concatenate([acc, gains]), n)

        self.s = per_problem(hi)
        self.lower = per_problem(lo / hi)

    def bounds(self, config: MPCConfig) -> Bounds:
        return Bounds(self.lower, np.ones(self.lower.size))

    def to_z(self, c: np.ndarray) -> np.ndarray:
        n = self.shape[0]
        x = np.concatenate([c[..., :2].reshape(n, -1), c[:, 0, :, 2:].reshape(n, -1)], axis=1)
        return x.ravel() / self.s

    def to_u(self, z: np.ndarray) -> np.ndarray:
        n, h, k, _ = self.shape
        x = (z * self.s).reshape(n, -1)
        c = np.empty(self.shape)
        c[..., :2] = x[:, : self.n_u].reshape(n, h, k, 2)
        c[..., 2:] = x[:, self.n_u :].reshape(n, k, 2)[:, None]
        return c

    def grad_z(self, grad: np.ndarray) -> np.ndarray:
        n = self.shape[0]
        g = [grad[..., :2].reshape(n, -1), grad[..., 2:].sum(axis=1).reshape(n, -1)]
        return np.concatenate(g, axis=1).ravel() * self.s


# --------------------------------------------------------------------------- solver
@dataclass(frozen=True)
class BatchSolution:
    """Outcome of :func:`solve_batch` (one optimiser call for the ``n`` problems).

    Attributes
    ----------
    controls : array, shape (n, H, K, p)
        Per problem the optimiser's iterate (clipped to the bounds) where it does not increase
        that problem's objective, else the initial guess.
    values, initial_values, candidate_values : arrays, shape (n,)
        Objectives at ``controls``, at the initial guess and at the iterate (NaN: no iterate).
    initial_total : float
        ``sum_b J_b`` at the initial guess.
    improved : array, shape (n,), bool
        The iterate was taken.
    iterate : bool
        The optimiser returned a finite iterate (no exception).
    success : bool
        The optimiser reported convergence.
    message : str
    iterations, evaluations : int
        Quasi-Newton iterations and objective evaluations (finite differences: with probes).
    """

    controls: np.ndarray
    values: np.ndarray
    initial_values: np.ndarray
    candidate_values: np.ndarray
    initial_total: float
    improved: np.ndarray
    iterate: bool
    success: bool
    message: str
    iterations: int
    evaluations: int


def _options(config: MPCConfig) -> dict[str, Any]:
    options: dict[str, Any] = {"maxiter": config.max_iterations, "gtol": config.gtol}
    if config.solver == "L-BFGS-B":
        options["maxcor"] = config.memory
        options["ftol"] = config.ftol
        options["maxfun"] = max(15000, 20 * config.max_iterations)
    return options


def solve_batch(
    problem: MPCProblem | SteeredProblem,
    u0: np.ndarray,
    config: MPCConfig,
    gram: np.ndarray,
) -> BatchSolution:
    """Minimise ``sum_b J_b`` from the (finite, in-bounds) initial guess ``u0``.

    One scipy call (``config.solver``: L-BFGS-B or BFGS) in the variables of
    :class:`Preconditioner` (``gram``: :func:`response_gram` of the horizon) or, under
    steering, :class:`BoxScaling`; the gradient is the kernel's adjoint or, with
    ``gradient="finite_difference"``, forward differences. Exceptions of the optimiser
    (``ValueError``, ``ArithmeticError``, ``LinAlgError``) and non-finite iterates leave every
    problem at its initial guess.
    """
    if isinstance(problem, SteeredProblem):
        pre: Preconditioner | BoxScaling = BoxScaling(config, problem.shape)
    else:
        pre = Preconditioner(config, problem, u0, gram)
    count = [0]

    def fun_grad(z: np.ndarray) -> tuple[float, np.ndarray]:
        count[0] += 1
        total, _, grad = problem.evaluate(pre.to_u(z), True)
        return total, pre.grad_z(grad)

    def fun(z: np.ndarray) -> float:
        count[0] += 1
        return problem.evaluate(pre.to_u(z), False)[0]

    f0, v0, _ = problem.evaluate(u0, False)
    analytic = config.gradient == "analytic"
    x, message, success, nit = None, "", False, 0
    try:
        with warnings.catch_warnings(), SingleThreadedBLAS(config.single_thread_blas):
            warnings.simplefilter("ignore", RuntimeWarning)
            res = minimize(
                fun_grad if analytic else fun,
                pre.to_z(u0),
                jac=True if analytic else "2-point",
                method=config.solver,
                bounds=pre.bounds(config),
                options=_options(config),
            )
        x, message, success, nit = res.x, str(res.message), bool(res.success), int(res.nit)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        message = f"optimiser raised {type(exc).__name__}: {exc}"
    n = u0.shape[0]
    u, values = u0, v0
    vc, improved = np.full(n, np.nan), np.zeros(n, dtype=bool)
    iterate = x is not None and bool(np.all(np.isfinite(x)))
    if iterate:
        cand = clip_controls(pre.to_u(x), config)
        _, vc, _ = problem.evaluate(np.ascontiguousarray(cand), False)
        improved = np.isfinite(vc) & ((vc <= v0) | ~np.isfinite(v0))
        u = np.where(improved[:, None, None, None], cand, u0)
        values = np.where(improved, vc, v0)
    elif x is not None:
        message = f"{message} (non-finite iterate: fell back to the initial guess)"
    bad = ~np.all(np.isfinite(u.reshape(n, -1)), axis=1)
    if bad.any():  # only if an initial guess itself was unusable
        u = np.where(bad[:, None, None, None], 0.0, u)
        values = np.where(bad, problem.evaluate(np.ascontiguousarray(u), False)[1], values)
    return BatchSolution(
        np.ascontiguousarray(u), values, v0, vc, f0, improved, iterate, success, message, nit,
        count[0],
    )  # fmt: skip


# --------------------------------------------------------------------------- BLAS threads
_BLAS_HANDLES: list[tuple[Any, Any]] | None = None


def _scipy_blas_handles() -> list[tuple[Any, Any]]:
    """``(get, set)`` thread-count functions of the OpenBLAS bundled with scipy's/numpy's wheels.

    L-BFGS-B calls LAPACK/BLAS on tiny (2m x 2m) matrices; a multi-threaded OpenBLAS then
    spends far longer waking and synchronising its threads than computing. Best effort: an
    empty list where the library is not found (other BLAS builds), and then nothing changes.
    """
    global _BLAS_HANDLES
    if _BLAS_HANDLES is not None:
        return _BLAS_HANDLES
    handles: list[tuple[Any, Any]] = []
    try:
        import ctypes
        import glob
        import os

        import scipy

        site = os.path.dirname(os.path.dirname(scipy.__file__))
        paths = glob.glob(os.path.join(site, "scipy.libs", "*openblas*"))
        paths += glob.glob(os.path.join(site, "numpy.libs", "*openblas*"))
        for path in sorted(paths):
            lib = ctypes.CDLL(path)
            for suffix in ("", "64_"):
                get = getattr(lib, f"scipy_openblas_get_num_threads{suffix}", None)
                put = getattr(lib, f"scipy_openblas_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype = ctypes.c_int
                    put.argtypes = [ctypes.c_int]
                    handles.append((get, put))
    except (OSError, ImportError, AttributeError):  # pragma: no cover - platform dependent
        handles = []
    _BLAS_HANDLES = handles
    return handles


class SingleThreadedBLAS:
    """Context manager: the bundled OpenBLAS on one thread, the previous count restored after."""

    def __init__(self, active: bool) -> None:
        self.active = active
        self.saved: list[tuple[Any, int]] = []

    def __enter__(self) -> None:
        if self.active:
            for get, put in _scipy_blas_handles():
                n = int(get())
                if n != 1:
                    self.saved.append((put, n))
                    put(1)

    def __exit__(self, *exc: object) -> None:
        for put, n in self.saved:
            put(n)
        self.saved = []
