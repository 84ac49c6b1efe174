"""RFS-MPC: receding-horizon control of the swarm's Gaussian-mixture components.

The swarm intensity ``f = sum_i w_i N(m_i, P_i)`` is steered toward the desired formation
``g = sum_j v_j N(n_j, S_j)`` by one acceleration per component (Doerr & Linares, ACC 2018;
``docs/MATH.md`` §3–§5). Over a horizon ``H`` the controller solves

.. math::  \\min_{u_0..u_{H-1}} \\; \\sum_{k=0}^{H-1} u_k^T R u_k + \\sum_{k=1}^{H} D(f_k, g),
           \\qquad m_{k+1} = A m_k + B u_k, \\quad P_{k+1} = A P_k A^T + Q,

for the planar double integrator (zero-order hold, step ``dt``), applies ``u_0`` and repeats at
the next step (warm-started from the shifted previous solution). ``D`` is any divergence of
:mod:`rfs_swarm_env.gm.divergence`, restricted to the state dimensions ``dims``:

* ``"l2"``: ``cost_scale * D_L2``;
* ``"cauchy_schwarz"``: ``cost_scale * D_CS``;
* ``"l2_quadratic"``: ``cost_scale * D_L2 + attraction_weight * Q`` (the paper's modified L2);
* ``"l2_softmin"``: ``cost_scale * D_L2 + attraction_weight * A`` (soft-min attraction).

The authors' setting (MATH.md §7) is ``cost_scale = 600``, ``attraction_weight = 1``,
``control_weight = 8e-7``, ``dims = (0, 1)`` (positions), ``H = 1``.

The gradient of the whole-horizon objective is exact (one adjoint pass through the horizon with
the analytic pair gradients, :mod:`rfs_swarm_env._kernels.mpc`); the optimiser is scipy's
L-BFGS-B (optionally with box bounds on the accelerations) or BFGS. A finite-difference mode
(``gradient="finite_difference"``), what the paper's ``fminunc`` did, is kept for comparison.

The optimiser works in preconditioned controls ``z_i = L_i^T u_i`` per component, with
``L_i L_i^T = 2R + sum_k c_ki Psi_k`` a model of the Hessian over the horizon (``Psi_k``:
Gram matrix of the response of the cost dimensions at step ``k`` to the controls; ``c_ki``:
attraction curvature along the initial guess); ``preconditioner="diagonal"`` uses
``z = sqrt(2 r) u``.

Cost: one evaluation is ``O(H K (K + J))`` pair terms (one quadratic form and at most one
``exp`` each; the pair covariances are factorised once per solve, a single one when all
components share a covariance); the number of quasi-Newton iterations grows with ``H``.
See ``benchmarks/bench_mpc.py``.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from rfs_swarm_env._kernels import mpc as kern
from rfs_swarm_env.gm.divergence import DIVERGENCES
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.steering import command_bounds, to_action

__all__ = [
    "RFSMPC",
    "MPCConfig",
    "MPCResult",
    "RFSMPCPolicy",
    "double_integrator",
]

_KINDS = {
    "l2": kern.KIND_L2,
    "cauchy_schwarz": kern.KIND_CS,
    "l2_quadratic": kern.KIND_L2_QUADRATIC,
    "l2_softmin": kern.KIND_L2_SOFTMIN,
}
_SOLVERS = ("L-BFGS-B", "BFGS")
_GRADIENTS = ("analytic", "finite_difference")
_PRECONDITIONERS = ("horizon", "diagonal")
STATE_DIM = 4  # planar double integrator [p_x, p_y, v_x, v_y]
CONTROL_DIM = 2  # [a_x, a_y], m/s^2


def double_integrator(dt: float, accel_noise_std: float = 0.0) -> tuple[np.ndarray, ...]:
    """Zero-order-hold planar double integrator.

    .. math::  A = \\begin{bmatrix} I & dt I \\\\ 0 & I \\end{bmatrix}, \\quad
               B = \\begin{bmatrix} dt^2/2 \\, I \\\\ dt \\, I \\end{bmatrix}, \\quad
               Q = \\sigma^2 B B^T

    Parameters
    ----------
    dt : float
        Time step (s), > 0.
    accel_noise_std : float
        Standard deviation ``sigma`` of a white acceleration disturbance (m/s^2) held over a
        step; ``Q`` is its covariance contribution.

    Returns
    -------
    A : array, shape (4, 4)
    B : array, shape (4, 2)
    Q : array, shape (4, 4)
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    eye = np.eye(2)
    A = np.block([[eye, dt * eye], [np.zeros((2, 2)), eye]])
    B = np.vstack([0.5 * dt * dt * eye, dt * eye])
    Q = accel_noise_std**2 * (B @ B.T)
    return A, B, Q


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class MPCConfig:
    """Settings of :class:`RFSMPC` (defaults: the paper's authors' choices, MATH.md §7).

    Attributes
    ----------
    divergence : str
        ``"l2"``, ``"cauchy_schwarz"``, ``"l2_quadratic"`` or ``"l2_softmin"``.
    horizon : int
        Prediction horizon ``H >= 1`` (steps).
    dt : float
        Time step (s).
    control_weight : float
        ``r > 0`` in ``R = r I`` (cost per (m/s^2)^2 per component and step).
    cost_scale : float
        Multiplies the divergence (for the attraction variants: its L2 part only); ``>= 0``
        (``0`` with ``"l2_quadratic"`` leaves the pure quadratic attraction).
    attraction_weight : float
        Weight of the quadratic / soft-min attraction term (not multiplied by ``cost_scale``).
    dims : tuple of int or None
        State indices the divergence sees; ``(0, 1)`` = position only, ``None`` = full state.
    max_accel : float or None
        Box bound ``|u_c| <= max_accel`` on each acceleration axis (m/s^2); ``None``: free.
    propagate_covariance : bool
        Predict ``P_{k+1} = A P_k A^T + Q`` over the horizon (else ``P`` is held fixed).
    accel_noise_std : float
        Acceleration noise (m/s^2) defining ``Q`` when covariances are propagated.
    solver : str
        ``"L-BFGS-B"`` (default; supports bounds) or ``"BFGS"`` (unbounded only).
    gradient : str
        ``"analytic"`` (adjoint) or ``"finite_difference"`` (comparison only).
    max_iterations : int
        Quasi-Newton iterations per solve.
    gtol : float
        Tolerance on the (projected) gradient in the scaled controls ``z = sqrt(2 r) u``.
    ftol : float
        Relative objective-decrease tolerance (L-BFGS-B only).
    warm_start : bool
        Start each solve from the previous solution shifted by one step (else from zero).
    preconditioner : str
        Variables of the optimiser: ``"horizon"`` (``z_i = L_i^T u_i`` with
        ``L_i L_i^T = 2R + sum_k c_ki Psi_k``, see :class:`_Preconditioner`: few iterations for long
        horizons) or ``"diagonal"`` (``z = sqrt(2 r) u``; slower on long horizons, but on
        strongly non-convex problems it may end in a different, sometimes better, local
        minimum).
    memory : int
        Number of correction pairs of L-BFGS-B (``maxcor``).
    parallel : bool or None
        Evaluate the horizon steps in parallel threads (numba); ``None``: when ``H > 1`` and
        ``H K (K + J) >= 20000`` pair terms (below that the thread start-up costs more). Off
        by default: 1.9x faster per evaluation on 2 idle cores (K = 64, H = 10), but on a
        machine shared with other jobs the threads wait for each other and the median solve
        was 3-4x *slower*.
    single_thread_blas : bool
        Run the OpenBLAS bundled with scipy and numpy on one thread during the solve (restored
        afterwards): its threads only add latency on the optimiser's small matrices.
    steer_covariance : bool
        Optimise the feedback gains of covariance steering too (:mod:`..swarm.steering`):
        the controls become ``(u_x, u_y, k_p, k_v)`` per step and component, and the component
        covariances are propagated under the gains, ``P_{k+1} = (A - B K_k) P_k (A - B K_k)^T
        + sigma^2 B B^T`` (``sigma = accel_noise_std``), with exact gradients in ``u`` and
        ``K``. Needs ``dims = (0, 1)``, ``max_accel`` and ``solver = "L-BFGS-B"``; the
        optimiser then works in the box-scaled controls ``z = c / c_max``.
    kp_max, kv_max : float
        Bounds ``0 <= k_p <= kp_max`` (1/s^2) and ``kv_min <= k_v <= kv_max`` (1/s) of the
        gains.
    kv_min : float
        Lower bound of the velocity gain (1/s). The model sees each group's core only; the
        stragglers outside it are pulled in with the gain ``k_v^2 / 4``
        (:mod:`rfs_swarm_env.swarm.steering`), which the model does not see, so a floor on ``k_v``
        keeps them coming. ``0``: none.
    """

    divergence: str = "l2_quadratic"
    horizon: int = 1
    dt: float = 0.008  # s
    control_weight: float = 8e-7  # cost per (m/s^2)^2
    cost_scale: float = 600.0
    attraction_weight: float = 1.0
    dims: tuple[int, ...] | None = (0, 1)
    max_accel: float | None = None  # m/s^2
    propagate_covariance: bool = False
    accel_noise_std: float = 0.0  # m/s^2
    solver: str = "L-BFGS-B"
    gradient: str = "analytic"
    max_iterations: int = 200
    gtol: float = 1e-5
    ftol: float = 1e-10
    warm_start: bool = True
    single_thread_blas: bool = True
    preconditioner: str = "horizon"
    memory: int = 10
    parallel: bool | None = False
    steer_covariance: bool = False
    kp_max: float = 4.0  # 1/s^2
    kv_max: float = 4.0  # 1/s
    kv_min: float = 0.0  # 1/s

    def __post_init__(self) -> None:
        def real(name: str, *, positive: bool, allow_zero: bool = False) -> None:
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float, np.floating)):
                raise TypeError(f"MPCConfig.{name} must be a real number, got {val!r}")
            ok = math.isfinite(val) and (val > 0 or (allow_zero and val == 0) or not positive)
            if not ok:
                need = ">= 0" if allow_zero else "> 0"
                raise ValueError(f"MPCConfig.{name} must be finite and {need}, got {val!r}")
            object.__setattr__(self, name, float(val))

        def integer(name: str, minimum: int) -> None:
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)):
                raise TypeError(f"MPCConfig.{name} must be an int, got {val!r}")
            if val < minimum:
                raise ValueError(f"MPCConfig.{name} must be >= {minimum}, got {val}")
            object.__setattr__(self, name, int(val))

        def flag(name: str) -> None:
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"MPCConfig.{name} must be a bool, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))

        if self.divergence not in _KINDS:
            raise ValueError(
                f"MPCConfig.divergence must be one of {sorted(DIVERGENCES)}, got "
                f"{self.divergence!r}"
            )
        if self.solver not in _SOLVERS:
            raise ValueError(f"MPCConfig.solver must be one of {_SOLVERS}, got {self.solver!r}")
        if self.preconditioner not in _PRECONDITIONERS:
            raise ValueError(
                f"MPCConfig.preconditioner must be one of {_PRECONDITIONERS}, got "
                f"{self.preconditioner!r}"
            )
        if self.gradient not in _GRADIENTS:
            raise ValueError(
                f"MPCConfig.gradient must be one of {_GRADIENTS}, got {self.gradient!r}"
            )
        integer("horizon", 1)
        integer("max_iterations", 1)
        integer("memory", 1)
        real("dt", positive=True)
        real("control_weight", positive=True)
        real("cost_scale", positive=True, allow_zero=True)
        real("attraction_weight", positive=True, allow_zero=True)
        real("accel_noise_std", positive=True, allow_zero=True)
        real("gtol", positive=True)
        real("ftol", positive=True)
        flag("propagate_covariance")
        flag("warm_start")
        flag("single_thread_blas")
        if self.max_accel is not None:
            real("max_accel", positive=True)
            if self.solver == "BFGS":
                raise ValueError(
                    "MPCConfig.max_accel (acceleration bounds) needs solver='L-BFGS-B'; "
                    "BFGS is unconstrained"
                )
        if self.parallel is not None:
            flag("parallel")
        if self.dims is not None:
            try:
                dims = tuple(int(d) for d in self.dims)
            except TypeError:
                raise TypeError("MPCConfig.dims must be a sequence of ints or None") from None
            if (
                not dims
                or len(set(dims)) != len(dims)
                or any(d < 0 or d >= STATE_DIM for d in dims)
            ):
                raise ValueError(
                    f"MPCConfig.dims must be distinct state indices in [0, {STATE_DIM}), "
                    f"got {self.dims!r}"
                )
            object.__setattr__(self, "dims", dims)
        flag("steer_covariance")
        real("kp_max", positive=True)
        real("kv_max", positive=True)
        real("kv_min", positive=True, allow_zero=True)
        if self.kv_min > self.kv_max:
            raise ValueError(f"MPCConfig.kv_min = {self.kv_min} exceeds kv_max = {self.kv_max}")
        if self.steer_covariance:
            if tuple(self.dims or ()) != (0, 1):
                raise ValueError(
                    "MPCConfig.steer_covariance needs dims=(0, 1) (the position marginals), "
                    f"got dims={self.dims!r}"
                )
            if self.max_accel is None or self.solver != "L-BFGS-B":
                raise ValueError(
                    "MPCConfig.steer_covariance needs max_accel and solver='L-BFGS-B' (the "
                    "gains are box-bounded)"
                )

    def replace(self, **changes: Any) -> MPCConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------- result
@dataclass(frozen=True)
class MPCResult:
    """Outcome of one :meth:`RFSMPC.solve`.

    Attributes
    ----------
    controls : array, shape (H, K, 2), or (H, K, 4) with ``steer_covariance``
        Optimal acceleration sequence (m/s^2), with the gains ``k_p`` (1/s^2), ``k_v`` (1/s)
        when steering; ``controls[0]`` is applied.
    objective : float
        Objective ``J`` at ``controls``.
    initial_objective : float
        Objective at the initial guess (warm start or zero).
    success : bool
        The optimiser reported convergence.
    status : str
        ``"converged"``, ``"max_iterations"``, ``"stalled"`` (line search could not improve;
        usually at numerical optimum), ``"fallback"`` or ``"no_components"``.
    message : str
        The optimiser's message (or why the fallback was taken).
    iterations : int
        Quasi-Newton iterations.
    evaluations : int
        Objective evaluations (for finite differences: including the gradient probes).
    solve_time : float
        Wall-clock time of the solve (s).
    fallback : bool
        ``True`` if the optimiser failed and the initial guess (warm start) was returned.
    predicted_means : array, shape (H + 1, K, 4)
        Component means over the horizon under ``controls``.
    """

    controls: np.ndarray
    objective: float
    initial_objective: float
    success: bool
    status: str
    message: str
    iterations: int
    evaluations: int
    solve_time: float
    fallback: bool
    predicted_means: np.ndarray = field(repr=False)

    @property
    def action(self) -> np.ndarray:
        """The first control ``u_0``, shape (K, 2) (m/s^2), or (K, 4) with the gains."""
        return self.controls[0]


# --------------------------------------------------------------------------- problem data
@dataclass(frozen=True)
class _Problem:
    """Everything a kernel evaluation needs; the covariances are factorised once here."""

    m0: np.ndarray  # (K, 4)
    A: np.ndarray
    B: np.ndarray
    dims: np.ndarray  # (dd,) intp
    r: float
    logw: np.ndarray
    w: np.ndarray
    tx: np.ndarray  # (J, dd)
    logv: np.ndarray
    v: np.ndarray
    prec_ff: np.ndarray
    lnorm_ff: np.ndarray
    prec_fg: np.ndarray
    lnorm_fg: np.ndarray
    kind: int
    scale: float
    attr: float
    log_gg: float
    horizon: int
    parallel: bool = False

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.horizon, self.m0.shape[0], CONTROL_DIM)

    @property
    def _kernel(self) -> Any:
        return kern.horizon_objective_parallel if self.parallel else kern.horizon_objective

    def value(self, u: np.ndarray) -> float:
        return self._kernel(
            u, self.m0, self.A, self.B, self.dims, self.r, self.logw, self.w, self.tx,
            self.logv, self.v, self.prec_ff, self.lnorm_ff, self.prec_fg, self.lnorm_fg,
            self.kind, self.scale, self.attr, self.log_gg, False, _NO_GRAD,
        )  # fmt: skip

    def value_and_grad(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        grad = np.empty(self.shape)
        val = self._kernel(
            u, self.m0, self.A, self.B, self.dims, self.r, self.logw, self.w, self.tx,
            self.logv, self.v, self.prec_ff, self.lnorm_ff, self.prec_fg, self.lnorm_fg,
            self.kind, self.scale, self.attr, self.log_gg, True, grad,
        )  # fmt: skip
        return val, grad


_NO_GRAD = np.zeros((1, 1, CONTROL_DIM))


@dataclass(frozen=True)
class _SteeredProblem:
    """Covariance-steering objective: controls ``(H, K, 4)`` = ``(u_x, u_y, k_p, k_v)``.

    The pair covariances change with the gains, so nothing is factorised ahead: the kernel
    (:func:`~rfs_swarm_env._kernels.mpc.steered_objective`) inverts every 2 x 2 pair covariance
    per evaluation.
    """

    m0: np.ndarray  # (K, 4)
    P0: np.ndarray  # (K, 4, 4)
    A: np.ndarray
    B: np.ndarray
    Qn: np.ndarray
    r: float
    logw: np.ndarray
    w: np.ndarray
    tx: np.ndarray  # (J, 2)
    logv: np.ndarray
    v: np.ndarray
    S: np.ndarray  # (J, 2, 2)
    kind: int
    scale: float
    attr: float
    log_gg: float
    horizon: int

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.horizon, self.m0.shape[0], 2 * CONTROL_DIM)

    def _eval(self, c: np.ndarray, need_grad: bool) -> tuple[float, np.ndarray | None]:
        u = np.ascontiguousarray(c[..., :CONTROL_DIM])
        k = np.ascontiguousarray(c[..., CONTROL_DIM:])
        gu = np.empty_like(u) if need_grad else _NO_GRAD
        gk = np.empty_like(k) if need_grad else _NO_GRAD
        val = kern.steered_objective(
            u, k, self.m0, self.P0, self.A, self.B, self.Qn, self.r, self.w, self.logw,
            self.tx, self.v, self.logv, self.S, self.kind, self.scale, self.attr, self.log_gg,
            need_grad, gu, gk,
        )  # fmt: skip
        return float(val), (np.concatenate([gu, gk], axis=-1) if need_grad else None)

    def value(self, c: np.ndarray) -> float:
        return self._eval(c, False)[0]

    def value_and_grad(self, c: np.ndarray) -> tuple[float, np.ndarray]:
        val, grad = self._eval(c, True)
        return val, grad  # type: ignore[return-value]


def _bounds(config: MPCConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-entry bounds ``(lo, hi)`` of the optimised controls (needs ``max_accel``)."""
    amax = float(config.max_accel)  # type: ignore[arg-type]
    if not config.steer_covariance:
        return command_bounds(amax)
    lo, hi = command_bounds(amax, config.kp_max, config.kv_max)
    lo[3] = config.kv_min
    return lo, hi


class _BoxScaling:
    """Optimiser variables of the steering controls: ``z = c / c_max`` (bounds stay boxes).

    The accelerations are free per step, ``(H, K, 2)``; the gains are held over the horizon
    (move blocking, ``(K, 2)``): one gain pair per component is what the commander applies
    next, and it conditions the problem far better than ``H`` independent pairs.
    """

    def __init__(self, config: MPCConfig, shape: tuple[int, int, int]) -> None:
        lo, hi = _bounds(config)
        n_h, n_k, _ = shape
        self.shape = shape
        self.n_u = n_h * n_k * CONTROL_DIM
        self.s = np.concatenate(
            [
                np.broadcast_to(hi[:2], (n_h, n_k, 2)).ravel(),
                np.broadcast_to(hi[2:], (n_k, 2)).ravel(),
            ]
        )
        zlo = np.concatenate(
            [
                np.broadcast_to(lo[:2] / hi[:2], (n_h, n_k, 2)).ravel(),
                np.broadcast_to(lo[2:] / hi[2:], (n_k, 2)).ravel(),
            ]
        )
        self.bounds = list(zip(zlo.tolist(), np.ones(zlo.size).tolist(), strict=True))

    def to_z(self, c: np.ndarray) -> np.ndarray:
        return np.concatenate([c[..., :2].ravel(), c[0, :, 2:].ravel()]) / self.s

    def to_u(self, z: np.ndarray) -> np.ndarray:
        n_h, n_k, _ = self.shape
        x = z * self.s
        c = np.empty(self.shape)
        c[..., :2] = x[: self.n_u].reshape(n_h, n_k, 2)
        c[..., 2:] = x[self.n_u :].reshape(n_k, 2)[None]
        return c

    def grad_z(self, grad: np.ndarray) -> np.ndarray:
        g = np.concatenate([grad[..., :2].ravel(), grad[..., 2:].sum(axis=0).ravel()])
        return g * self.s


_PARALLEL_MIN_PAIRS = 20000


def _use_parallel(option: bool | None, n_h: int, n_k: int, n_j: int) -> bool:
    if option is not None:
        return option and n_h > 1
    return n_h > 1 and n_h * n_k * (n_k + n_j) >= _PARALLEL_MIN_PAIRS


def _shared(P: np.ndarray) -> bool:
    """Whether all covariances in ``P (S, N, d, d)`` are identical along ``N``."""
    return P.shape[1] <= 1 or bool(np.all(P == P[:, :1]))


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def _log_target_inner(g: GaussianMixture, dims: np.ndarray) -> float:
    """``ln <g, g>`` on ``dims``: a constant of the solve (it only shifts the objective)."""
    if not g.n_components or not float(g.mass) > 0:
        return -np.inf
    sel = np.ix_(dims, dims)
    Sg = np.ascontiguousarray(g.covs[:, sel[0], sel[1]])[None]
    if _shared(Sg):
        Sg = np.ascontiguousarray(Sg[:, :1])
    dd = dims.size
    pg = np.empty((1, Sg.shape[1], Sg.shape[1], dd, dd))
    lg = np.empty((1, Sg.shape[1], Sg.shape[1]))
    if not kern.pair_precisions(Sg, Sg, pg, lg):
        raise ValueError("a target pair covariance S_j + S_l is not positive definite")
    return float(
        kern.log_self_inner(np.ascontiguousarray(g.means[:, dims]), _log(g.weights), pg, lg)
    )


def _check_mixture(name: str, mix: object) -> GaussianMixture:
    if not isinstance(mix, GaussianMixture):
        raise TypeError(f"{name} must be a GaussianMixture, got {type(mix).__name__}")
    if mix.batch_shape:
        raise ValueError(f"{name} must be an unbatched mixture, got batch shape {mix.batch_shape}")
    if mix.dim != STATE_DIM:
        raise ValueError(
            f"{name} must have state dimension {STATE_DIM} ([p_x, p_y, v_x, v_y]), got {mix.dim}"
        )
    for attr in ("weights", "means", "covs"):
        arr = getattr(mix, attr)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}.{attr} must be finite (found NaN or inf)")
    if np.any(mix.weights < 0):
        raise ValueError(f"{name}.weights must be non-negative")
    return mix


# --------------------------------------------------------------------------- BLAS threads
_BLAS_HANDLES: list[tuple[Any, Any]] | None = None


def _scipy_blas_handles() -> list[tuple[Any, Any]]:
    """``(get, set)`` thread-count functions of the OpenBLAS bundled with scipy's/numpy's wheels.

    L-BFGS-B calls LAPACK/BLAS on tiny (2m x 2m) matrices; a multi-threaded OpenBLAS then
    spends far longer waking and synchronising its threads than computing (measured: 45 ms
    instead of 0.7 ms per K = 4 solve on a loaded 2-core machine). Best effort: an empty list
    where the library is not found (other BLAS builds), and then nothing is changed.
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


class _SingleThreadedBLAS:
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


def _response_gram(
    A: np.ndarray, B: np.ndarray, horizon: int, dims: tuple[int, ...] | None
) -> np.ndarray:
    """``Psi_k = G_k^T G_k`` for ``k = 1..H``, shape ``(H, 2H, 2H)``.

    ``G_k (dd, 2H)`` maps the stacked controls to ``m_k[dims]``: the blocks ``A^{k-1-j} B``
    (rows ``dims``) for ``j < k`` and zeros after.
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


class _Preconditioner:
    """Change of variables ``z_i = L_i^T u_i`` for the optimiser (per component ``i``).

    ``u_i`` stacks the component's controls over the horizon, ``(2H,)``. With ``Psi_k`` the
    Gram matrix of the response of the cost dimensions at step ``k`` to the controls
    (``Psi_k = G_k^T G_k``, ``G_k`` the rows ``dims`` of ``[A^{k-1}B, ..., B, 0..]``) and
    ``c_ki`` the attraction curvature (:func:`~rfs_swarm_env._kernels.mpc.attraction_curvature`)
    along the initial guess, ``M_i = 2 r I + sum_k c_ki Psi_k = L_i L_i^T`` approximates the
    Hessian of
    ``J`` in ``u_i``, so the Hessian in ``z`` is close to identity: far fewer quasi-Newton
    iterations for long horizons. With acceleration bounds the diagonal ``sqrt(diag M_i)`` is
    used instead (box bounds stay boxes).
    """

    def __init__(self, mpc: RFSMPC, prob: _Problem, u0: np.ndarray) -> None:
        n_h, n_k, n_u = prob.shape
        self.shape = prob.shape
        curv = kern.attraction_curvature(
            u0, prob.m0, prob.A, prob.B, prob.dims, prob.logw, prob.w, prob.tx, prob.logv,
            prob.v, prob.prec_fg, prob.lnorm_fg, prob.kind, prob.scale, prob.attr,
        )  # fmt: skip
        curv = np.where(np.isfinite(curv), np.maximum(curv, 0.0), 0.0)  # (H, K)
        M = 2.0 * prob.r * np.eye(n_h * n_u) + np.einsum("ki,kab->iab", curv, mpc.response_gram)
        self.diagonal = mpc.config.max_accel is not None
        if mpc.config.preconditioner == "diagonal":
            self.diagonal = True
            self.s = np.full((n_k, n_h * n_u), np.sqrt(2.0 * prob.r))
        elif self.diagonal:
            self.s = np.sqrt(np.einsum("kii->ki", M))  # (K, 2H)
        else:
            self.L = np.linalg.cholesky(M)  # (K, 2H, 2H)
            self.Linv = np.linalg.inv(self.L)

    def _stack(self, u: np.ndarray) -> np.ndarray:  # (H, K, 2) -> (K, 2H)
        return u.transpose(1, 0, 2).reshape(self.shape[1], -1)

    def _unstack(self, v: np.ndarray) -> np.ndarray:  # (K, 2H) -> (H, K, 2)
        n_h, n_k, n_u = self.shape
        return np.ascontiguousarray(v.reshape(n_k, n_h, n_u).transpose(1, 0, 2))

    @property
    def diag(self) -> np.ndarray:
        """Scale of each ``z`` entry (flat, diagonal mode only)."""
        return self.s.ravel()

    def to_z(self, u: np.ndarray) -> np.ndarray:
        v = self._stack(u)
        if self.diagonal:
            return (self.s * v).ravel()
        return np.einsum("kba,kb->ka", self.L, v).ravel()

    def to_u(self, z: np.ndarray) -> np.ndarray:
        v = z.reshape(self.shape[1], -1)
        if self.diagonal:
            return self._unstack(v / self.s)
        return self._unstack(np.einsum("kba,kb->ka", self.Linv, v))

    def grad_z(self, grad_u: np.ndarray) -> np.ndarray:
        g = self._stack(grad_u)
        if self.diagonal:
            return (g / self.s).ravel()
        return np.einsum("kab,kb->ka", self.Linv, g).ravel()


# --------------------------------------------------------------------------- controller
class RFSMPC:
    """Receding-horizon RFS controller over the K components of the swarm intensity.

    Parameters
    ----------
    config : MPCConfig, optional
        Settings; keyword ``options`` (any :class:`MPCConfig` field) override it.

    Examples
    --------
    >>> mpc = RFSMPC(divergence="l2_quadratic", horizon=1)          # doctest: +SKIP
    >>> result = mpc.solve(components, targets)                      # doctest: +SKIP
    >>> accel = result.action                                        # (K, 2), m/s^2
    """

    def __init__(self, config: MPCConfig | None = None, **options: Any) -> None:
        if config is None:
            config = MPCConfig(**options)
        elif not isinstance(config, MPCConfig):
            raise TypeError(f"config must be an MPCConfig, got {type(config).__name__}")
        elif options:
            config = config.replace(**options)
        self.config: MPCConfig = config
        self.A, self.B, self.Q = double_integrator(config.dt, config.accel_noise_std)
        self.response_gram = _response_gram(self.A, self.B, config.horizon, config.dims)
        self._previous: np.ndarray | None = None

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the warm start (call at the start of an episode)."""
        self._previous = None

    @property
    def previous_controls(self) -> np.ndarray | None:
        """The last solution ``(H, K, 2)`` (``None`` after :meth:`reset`)."""
        return None if self._previous is None else self._previous.copy()

    # ------------------------------------------------------------------ problem
    def prepare(self, components: GaussianMixture, targets: GaussianMixture) -> _Problem:
        """Validate the inputs and factorise every pair covariance of the horizon once."""
        cfg = self.config
        f = _check_mixture("components", components)
        g = _check_mixture("targets", targets)
        dims = np.arange(STATE_DIM) if cfg.dims is None else np.asarray(cfg.dims, dtype=np.intp)
        if cfg.divergence in ("cauchy_schwarz", "l2_softmin") and not float(g.mass) > 0:
            raise ValueError(f"divergence {cfg.divergence!r} needs targets with total weight > 0")
        if cfg.divergence == "cauchy_schwarz" and not float(f.mass) > 0:
            raise ValueError("divergence 'cauchy_schwarz' needs components with total weight > 0")
        n_h = cfg.horizon
        sel = np.ix_(dims, dims)
        if cfg.steer_covariance:
            return self._prepare_steered(f, g)
        if cfg.propagate_covariance:
            P = np.empty((n_h,) + f.covs.shape)
            cur = f.covs
            for k in range(n_h):
                cur = self.A @ cur @ self.A.T + self.Q
                P[k] = cur
        else:
            P = f.covs[None]
        Pm = np.ascontiguousarray(P[..., sel[0], sel[1]])  # (S, K, dd, dd)
        Sm = np.ascontiguousarray(g.covs[:, sel[0], sel[1]])[None]  # (1, J, dd, dd)
        if _shared(Pm):
            Pm = np.ascontiguousarray(Pm[:, :1])
        share_t = _shared(Sm)
        if share_t:
            Sm = np.ascontiguousarray(Sm[:, :1])
        n_s, n_a, dd = Pm.shape[0], Pm.shape[1], Pm.shape[2]
        Sb = np.ascontiguousarray(np.broadcast_to(Sm, (n_s,) + Sm.shape[1:]))
        prec_ff = np.empty((n_s, n_a, n_a, dd, dd))
        lnorm_ff = np.empty((n_s, n_a, n_a))
        prec_fg = np.empty((n_s, n_a, Sb.shape[1], dd, dd))
        lnorm_fg = np.empty((n_s, n_a, Sb.shape[1]))
        if n_a and not kern.pair_precisions(Pm, Pm, prec_ff, lnorm_ff):
            raise ValueError("a component pair covariance P_i + P_l is not positive definite")
        if n_a and Sb.shape[1] and not kern.pair_precisions(Pm, Sb, prec_fg, lnorm_fg):
            raise ValueError("a pair covariance P_i + S_j is not positive definite")
        return _Problem(
            m0=np.ascontiguousarray(f.means),
            A=self.A,
            B=self.B,
            dims=np.ascontiguousarray(dims),
            r=cfg.control_weight,
            logw=_log(f.weights),
            w=np.ascontiguousarray(f.weights),
            tx=np.ascontiguousarray(g.means[:, dims]),
            logv=_log(g.weights),
            v=np.ascontiguousarray(g.weights),
            prec_ff=prec_ff,
            lnorm_ff=lnorm_ff,
            prec_fg=prec_fg,
            lnorm_fg=lnorm_fg,
            kind=_KINDS[cfg.divergence],
            scale=cfg.cost_scale,
            attr=cfg.attraction_weight,
            log_gg=_log_target_inner(g, dims),
            horizon=n_h,
            parallel=_use_parallel(cfg.parallel, n_h, f.n_components, g.n_components),
        )

    def _prepare_steered(self, f: GaussianMixture, g: GaussianMixture) -> _SteeredProblem:
        cfg = self.config
        _, _, Qn = double_integrator(cfg.dt, cfg.accel_noise_std)
        return _SteeredProblem(
            m0=np.ascontiguousarray(f.means),
            P0=np.ascontiguousarray(0.5 * (f.covs + np.swapaxes(f.covs, -1, -2))),
            A=self.A,
            B=self.B,
            Qn=np.ascontiguousarray(Qn),
            r=cfg.control_weight,
            logw=_log(f.weights),
            w=np.ascontiguousarray(f.weights),
            tx=np.ascontiguousarray(g.means[:, :2]),
            logv=_log(g.weights),
            v=np.ascontiguousarray(g.weights),
            S=np.ascontiguousarray(g.covs[:, :2, :2]),
            kind=_KINDS[cfg.divergence],
            scale=cfg.cost_scale,
            attr=cfg.attraction_weight,
            log_gg=_log_target_inner(g, np.array([0, 1], dtype=np.intp)),
            horizon=cfg.horizon,
        )

    def objective(
        self,
        controls: np.ndarray,
        components: GaussianMixture,
        targets: GaussianMixture,
        *,
        return_grad: bool = False,
    ) -> float | tuple[float, np.ndarray]:
        """Whole-horizon objective ``J(u)`` of a control sequence ``(H, K, 2)`` (+ ``dJ/du``)."""
        prob = self.prepare(components, targets)
        u = self._check_controls(controls, prob.shape, "controls")
        if return_grad:
            val, grad = prob.value_and_grad(u)
            return float(val), grad
        return float(prob.value(u))

    @staticmethod
    def _check_controls(controls: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
        u = np.ascontiguousarray(controls, dtype=np.float64)
        if u.shape != shape:
            raise ValueError(f"{name} must have shape (H, K, {shape[2]}) = {shape}, got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"{name} must be finite (found NaN or inf)")
        return u

    def initial_guess(self, shape: tuple[int, int, int]) -> np.ndarray:
        """Warm start: the previous solution shifted by one step (last control repeated).

        Zero if warm starts are off, after :meth:`reset`, or if the number of components
        changed. Clipped to the acceleration bounds.
        """
        prev = self._previous
        if not self.config.warm_start or prev is None or prev.shape != shape:
            return np.zeros(shape)
        return self._clip(np.concatenate([prev[1:], prev[-1:]], axis=0))

    def _clip(self, controls: np.ndarray) -> np.ndarray:
        """Controls clipped to their bounds (accelerations, and gains when steering)."""
        if self.config.max_accel is None:
            return controls
        return np.clip(controls, *_bounds(self.config))

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        components: GaussianMixture,
        targets: GaussianMixture,
        *,
        initial_controls: np.ndarray | None = None,
    ) -> MPCResult:
        """Optimal controls for the current components (means ``(K, 4)``) and targets.

        Parameters
        ----------
        components : GaussianMixture
            Unbatched, ``d = 4``: the swarm's group statistics (weights = agent counts).
        targets : GaussianMixture
            Unbatched, ``d = 4``: the desired formation.
        initial_controls : array, shape (H, K, 2) (``(H, K, 4)`` when steering), optional
            Overrides the warm start.

        Returns
        -------
        MPCResult
            Never contains a non-finite control: if the optimiser fails (exception, non-finite
            iterate or objective) the initial guess is returned with ``fallback=True``.

        Raises
        ------
        ValueError, TypeError
            For invalid inputs (wrong type or dimension, non-finite values, negative weights,
            a pair covariance that is not positive definite).
        """
        t0 = time.perf_counter()
        cfg = self.config
        prob = self.prepare(components, targets)
        shape = prob.shape
        if initial_controls is not None:
            u0 = self._clip(self._check_controls(initial_controls, shape, "initial_controls"))
        else:
            u0 = self.initial_guess(shape)
        if shape[1] == 0:
            return MPCResult(
                u0, 0.0, 0.0, True, "no_components", "no components to control", 0, 0,
                time.perf_counter() - t0, False, np.zeros((shape[0] + 1, 0, STATE_DIM)),
            )  # fmt: skip
        if cfg.steer_covariance:
            pre: _Preconditioner | _BoxScaling = _BoxScaling(cfg, shape)
        else:
            pre = _Preconditioner(self, prob, u0)
        counter = [0]

        def fun_grad(z: np.ndarray) -> tuple[float, np.ndarray]:
            counter[0] += 1
            val, grad = prob.value_and_grad(pre.to_u(z))
            return val, pre.grad_z(grad)

        def fun(z: np.ndarray) -> float:
            counter[0] += 1
            return prob.value(pre.to_u(z))

        f0 = float(prob.value(u0))
        options: dict[str, Any] = {"maxiter": cfg.max_iterations, "gtol": cfg.gtol}
        if cfg.solver == "L-BFGS-B":
            options["maxcor"] = cfg.memory
        bounds = None
        if cfg.solver == "L-BFGS-B":
            options["ftol"] = cfg.ftol
            options["maxfun"] = max(15000, 20 * cfg.max_iterations)
            if isinstance(pre, _BoxScaling):
                bounds = pre.bounds
            elif cfg.max_accel is not None:
                zb = cfg.max_accel * pre.diag
                bounds = list(zip((-zb).tolist(), zb.tolist(), strict=True))
        analytic = cfg.gradient == "analytic"
        message, success, nit = "", False, 0
        x = None
        try:
            with warnings.catch_warnings(), _SingleThreadedBLAS(cfg.single_thread_blas):
                warnings.simplefilter("ignore", RuntimeWarning)
                res = minimize(
                    fun_grad if analytic else fun,
                    pre.to_z(u0),
                    jac=True if analytic else "2-point",
                    method=cfg.solver,
                    bounds=bounds,
                    options=options,
                )
            x, message, success, nit = res.x, str(res.message), bool(res.success), int(res.nit)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            message = f"optimiser raised {type(exc).__name__}: {exc}"
        u, fval, fallback = u0, f0, True
        if x is not None and np.all(np.isfinite(x)):
            cand = self._clip(pre.to_u(x))
            fc = float(prob.value(cand))
            if math.isfinite(fc) and (fc <= f0 or not math.isfinite(f0)):
                u, fval, fallback = cand, fc, False
            elif math.isfinite(fc):
                message = f"{message} (no decrease from the initial guess: kept it)"
                fallback = False  # the initial guess *is* the best point found
                success = success and fc <= f0 + 1e-12 * max(1.0, abs(f0))
        elif x is not None:
            message = f"{message} (non-finite iterate: fell back to the initial guess)"
        if not np.all(np.isfinite(u)):  # only if u0 itself was unusable
            u = np.zeros(shape)
            fval = float(prob.value(u))
        if fallback:
            status = "fallback"
        elif success:
            status = "converged"
        elif nit >= cfg.max_iterations:
            status = "max_iterations"
        else:
            status = "stalled"
        self._previous = u.copy()
        return MPCResult(
            controls=u,
            objective=fval,
            initial_objective=f0,
            success=success and not fallback,
            status=status,
            message=message,
            iterations=nit,
            evaluations=counter[0],
            solve_time=time.perf_counter() - t0,
            fallback=fallback,
            predicted_means=kern.rollout(
                np.ascontiguousarray(u[..., :CONTROL_DIM]), prob.m0, prob.A, prob.B
            ),
        )


# --------------------------------------------------------------------------- SB3-style policy
STEERING_HORIZON = 10
"""Default horizon (steps) of :class:`RFSMPCPolicy` under covariance steering: the gains act on
the position spread through the velocities, which one step barely shows."""
STEERING_KV_MIN = 3.0
"""Default ``kv_min`` (1/s) of :class:`RFSMPCPolicy` under covariance steering: keeps the
stragglers' pull ``k_v^2 / 4 >= 2.25`` 1/s^2, which the MPC's model of the group cores does not
see (the floors tried are in ``docs/results/README.md``)."""


def _env_defaults(config: Any, *, steering: bool = True) -> dict[str, Any]:
    """MPC settings matching an environment's :class:`SwarmConfig` (reward and dynamics; with
    ``steering``, also its covariance-steering command)."""
    out: dict[str, Any] = {}
    if config is None:
        return out
    dt = getattr(config, "dt", None)
    if dt is not None:
        out["dt"] = float(dt)
    max_accel = getattr(config, "max_accel", None)
    if max_accel is not None:
        out["max_accel"] = float(max_accel)
    reward = getattr(config, "reward", None)
    if reward is not None:
        div = getattr(reward, "divergence", None)
        if div in _KINDS:
            out["divergence"] = div
        scale = float(getattr(reward, "scale", 1.0))
        out["cost_scale"] = scale
        # The env's reward is -scale * (L2 + weight * term): our attraction weight is unscaled.
        if div == "l2_quadratic":
            out["attraction_weight"] = scale * float(getattr(reward, "quadratic_weight", 1.0))
        elif div == "l2_softmin":
            out["attraction_weight"] = scale * float(getattr(reward, "attraction_weight", 1.0))
        cost = float(getattr(reward, "control_cost", 0.0))
        if cost > 0:
            out["control_weight"] = cost
        dims = getattr(reward, "dims", "position")
        out["dims"] = (0, 1) if dims == "position" else None
    st = getattr(config, "steering", None) if steering else None
    if st is not None and st.mode == "mean_covariance":
        out["steer_covariance"] = True
        out["kp_max"] = float(st.kp_max)
        out["kv_max"] = float(st.kv_max)
        out["horizon"] = STEERING_HORIZON
        out["kv_min"] = min(STEERING_KV_MIN, float(st.kv_max))
        dyn = getattr(config, "dynamics", None)
        out["accel_noise_std"] = float(getattr(dyn, "actuation_noise_std", 0.0))
    return out


class RFSMPCPolicy:
    """RFS-MPC with the stable-baselines3 calling convention, for ``RFSSwarm-v0``.

    ``predict(observation)`` decodes the flat observation with the environment's
    ``observation_layout.decode`` (group statistics ``(K, 4)`` with agent counts as weights,
    desired formation, time), solves :class:`RFSMPC` and returns the first control scaled to
    the action box: ``clip(u_0 / max_accel, -1, 1)``, shape ``(K, 2)``, float32. Batched
    observations ``(n_envs, obs_dim)`` give actions ``(n_envs, K, 2)``, with one controller
    (and warm start) per environment.

    Parameters
    ----------
    env_or_layout
        A Gymnasium environment (wrappers allowed; ``env.unwrapped.observation_layout`` and
        ``env.unwrapped.config`` are read) or an observation layout object with ``decode``.
    **mpc_options
        :class:`MPCConfig` fields (override the environment-derived defaults: ``dt``,
        ``max_accel``, divergence and weights of the env's reward), plus
        ``component_var`` (m^2, replaces the position covariance of groups and targets, as the
        env's ``reward.component_var``) and ``weight_mode`` (``"counts"`` or ``"unit"``, as the
        env's ``reward.weight_mode``).
    """

    def __init__(self, env_or_layout: Any, **mpc_options: Any) -> None:
        layout = env_or_layout
        config = None
        if not hasattr(layout, "decode"):
            base = getattr(env_or_layout, "unwrapped", env_or_layout)
            layout = getattr(base, "observation_layout", None)
            config = getattr(base, "config", None)
            if layout is None or not hasattr(layout, "decode"):
                raise TypeError(
                    "env_or_layout must be an RFSSwarm environment (with "
                    "unwrapped.observation_layout) or a layout with a decode() method"
                )
        self.layout = layout
        reward = getattr(config, "reward", None)
        self.component_var: float | None = mpc_options.pop(
            "component_var", getattr(reward, "component_var", None)
        )
        self.weight_mode: str = mpc_options.pop(
            "weight_mode", getattr(reward, "weight_mode", "counts")
        )
        if self.weight_mode not in ("counts", "unit"):
            raise ValueError(f"weight_mode must be 'counts' or 'unit', got {self.weight_mode!r}")
        if self.component_var is not None and not (
            np.isfinite(self.component_var) and self.component_var > 0
        ):
            raise ValueError(f"component_var must be finite and > 0, got {self.component_var!r}")
        options = _env_defaults(config)
        options.update(mpc_options)
        if options.get("max_accel") is None:
            raise ValueError(
                "max_accel (m/s^2) is needed to scale actions to [-1, 1]: pass it, or pass the "
                "environment instead of its layout"
            )
        self.config = MPCConfig(**options)
        self.max_accel = float(self.config.max_accel)  # type: ignore[arg-type]
        if self.config.steer_covariance and self.component_var is not None:
            raise ValueError(
                "component_var replaces the covariances that covariance steering controls; "
                "use steer_covariance=False (steering.mode='mean') with it"
            )
        cfg = self.config
        self._bounds = (
            command_bounds(self.max_accel, cfg.kp_max, cfg.kv_max)
            if cfg.steer_covariance
            else command_bounds(self.max_accel)
        )  # the env's action map (steering.command_from_action)
        self._controllers: list[RFSMPC] = []
        self.last_results: list[MPCResult] = []

    def reset(self) -> None:
        """Forget every warm start."""
        for c in self._controllers:
            c.reset()

    def _controller(self, index: int) -> RFSMPC:
        while len(self._controllers) <= index:
            self._controllers.append(RFSMPC(self.config))
        return self._controllers[index]

    def _cost_mixtures(self, decoded: Any) -> tuple[GaussianMixture, GaussianMixture]:
        groups, targets = decoded.groups, decoded.targets
        w, m, P = groups.weights, groups.means, groups.covs
        v, n, S = targets.weights, targets.means, targets.covs
        if self.component_var is not None:
            P, S = P.copy(), S.copy()
            P[..., :2, :2] = self.component_var * np.eye(2)
            S[..., :2, :2] = self.component_var * np.eye(2)
        if self.weight_mode == "unit":
            w = (w > 0).astype(np.float64)
        else:
            total_v = float(np.sum(v))
            if total_v > 0:
                v = v * (float(np.sum(w)) / total_v)
        return (
            GaussianMixture(w, m, P, validate=False),
            GaussianMixture(v, n, S, validate=False),
        )

    def action_for(self, observation: np.ndarray, index: int = 0) -> np.ndarray:
        """Action ``(K, 2)`` float32 in ``[-1, 1]`` for one flat observation."""
        decoded = self.layout.decode(observation)
        f, g = self._cost_mixtures(decoded)
        res = self._controller(index).solve(f, g)
        while len(self.last_results) <= index:
            self.last_results.append(res)
        self.last_results[index] = res
        act = to_action(res.action, *self._bounds)  # the env's affine command map, inverted
        return np.nan_to_num(act, nan=0.0).astype(np.float32)  # res.action is always finite

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3 convention: ``(action, state)``; ``state`` is passed through unchanged.

        ``episode_start`` (bool, one per environment) resets the corresponding warm starts.
        """
        obs = np.asarray(observation)
        if obs.ndim == 1:
            if episode_start is not None and bool(np.asarray(episode_start).reshape(-1)[0]):
                self._controller(0).reset()
            return self.action_for(obs, 0), state
        if obs.ndim != 2:
            raise ValueError(
                f"observation must have shape (obs_dim,) or (n_envs, obs_dim), got {obs.shape}"
            )
        starts = (
            np.zeros(obs.shape[0], dtype=bool)
            if episode_start is None
            else np.asarray(episode_start, dtype=bool).reshape(-1)
        )
        if starts.shape[0] != obs.shape[0]:
            raise ValueError(
                f"episode_start has {starts.shape[0]} entries for {obs.shape[0]} observations"
            )
        for i in np.flatnonzero(starts):
            self._controller(int(i)).reset()
        actions = np.stack([self.action_for(obs[i], i) for i in range(obs.shape[0])])
        return actions, state
