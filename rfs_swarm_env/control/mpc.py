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

The problem is built and solved by the same batched builder and solver as the decentralized
policy's ``n`` agents (:mod:`rfs_swarm_env.control.mpc_problem`,
:mod:`rfs_swarm_env.control.mpc_solver`): :class:`RFSMPC` solves a batch of one. The optimiser
works in preconditioned controls ``z_i = L_i^T u_i`` per component, with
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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfs_swarm_env.control.mpc_problem import (
    KINDS,
    STATE_DIM,
    MPCProblem,
    SteeredProblem,
    build_problem,
    response_gram,
)
from rfs_swarm_env.control.mpc_solver import clip_controls, solve_batch
from rfs_swarm_env.gm.divergence import divergence_spec
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.motion import process_noise, transition_matrices

__all__ = [
    "RFSMPC",
    "MPCConfig",
    "MPCResult",
    "double_integrator",
]

_SOLVERS = ("L-BFGS-B", "BFGS")
_GRADIENTS = ("analytic", "finite_difference")
_PRECONDITIONERS = ("horizon", "diagonal")


def double_integrator(dt: float, accel_noise_std: float = 0.0) -> tuple[np.ndarray, ...]:
    """``(A, B, Q)`` of the planar double integrator (:mod:`rfs_swarm_env.gm.motion`).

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
    A, B = transition_matrices(dt)
    return A, B, process_noise(dt, accel_noise_std)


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
        ``L_i L_i^T = 2R + sum_k c_ki Psi_k``, see
        :class:`~rfs_swarm_env.control.mpc_solver.Preconditioner`: few iterations for long
        horizons) or ``"diagonal"`` (``z = sqrt(2 r) u``; slower on long horizons, but on
        strongly non-convex problems it may end in a different, sometimes better, local
        minimum).
    memory : int
        Number of correction pairs of L-BFGS-B (``maxcor``).
    parallel : bool or None
        Evaluate the horizon steps in parallel threads (numba); ``None``: when ``H > 1`` and
        ``H K (K + J) >= 20000`` pair terms (below that the thread start-up costs more). Off
        by default: on a machine shared with other jobs the threads wait for each other
        (``benchmarks/bench_mpc.py``).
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
        _check_choice(self, "divergence", tuple(KINDS), sorted(KINDS))
        _check_choice(self, "solver", _SOLVERS)
        _check_choice(self, "preconditioner", _PRECONDITIONERS)
        _check_choice(self, "gradient", _GRADIENTS)
        for name in ("horizon", "max_iterations", "memory"):
            _integer(self, name, 1)
        for name in ("dt", "control_weight", "gtol", "ftol", "kp_max", "kv_max"):
            _real(self, name, allow_zero=False)
        for name in ("cost_scale", "attraction_weight", "accel_noise_std", "kv_min"):
            _real(self, name, allow_zero=True)
        for name in (
            "propagate_covariance",
            "warm_start",
            "single_thread_blas",
            "steer_covariance",
        ):
            _flag(self, name)
        if self.parallel is not None:
            _flag(self, "parallel")
        if self.max_accel is not None:
            _real(self, "max_accel", allow_zero=False)
            if self.solver == "BFGS":
                raise ValueError(
                    "MPCConfig.max_accel (acceleration bounds) needs solver='L-BFGS-B'; "
                    "BFGS is unconstrained"
                )
        if self.dims is not None:
            object.__setattr__(self, "dims", _state_dims(self.dims))
        self._check_steering()

    def _check_steering(self) -> None:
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


def _check_choice(cfg: MPCConfig, name: str, choices: tuple, shown: Any = None) -> None:
    val = getattr(cfg, name)
    if val not in choices:
        raise ValueError(f"MPCConfig.{name} must be one of {shown or choices}, got {val!r}")


def _real(cfg: MPCConfig, name: str, *, allow_zero: bool) -> None:
    val = getattr(cfg, name)
    if isinstance(val, bool) or not isinstance(val, (int, float, np.floating)):
        raise TypeError(f"MPCConfig.{name} must be a real number, got {val!r}")
    if not (math.isfinite(val) and (val > 0 or (allow_zero and val == 0))):
        need = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"MPCConfig.{name} must be finite and {need}, got {val!r}")
    object.__setattr__(cfg, name, float(val))


def _integer(cfg: MPCConfig, name: str, minimum: int) -> None:
    val = getattr(cfg, name)
    if isinstance(val, bool) or not isinstance(val, (int, np.integer)):
        raise TypeError(f"MPCConfig.{name} must be an int, got {val!r}")
    if val < minimum:
        raise ValueError(f"MPCConfig.{name} must be >= {minimum}, got {val}")
    object.__setattr__(cfg, name, int(val))


def _flag(cfg: MPCConfig, name: str) -> None:
    val = getattr(cfg, name)
    if not isinstance(val, (bool, np.bool_)):
        raise TypeError(f"MPCConfig.{name} must be a bool, got {val!r}")
    object.__setattr__(cfg, name, bool(val))


def _state_dims(dims: Any) -> tuple[int, ...]:
    try:
        out = tuple(int(d) for d in dims)
    except TypeError:
        raise TypeError("MPCConfig.dims must be a sequence of ints or None") from None
    if not out or len(set(out)) != len(out) or any(d < 0 or d >= STATE_DIM for d in out):
        raise ValueError(
            f"MPCConfig.dims must be distinct state indices in [0, {STATE_DIM}), got {dims!r}"
        )
    return out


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


def _check_mixture(name: str, mix: object) -> GaussianMixture:
    if not isinstance(mix, GaussianMixture):
        raise TypeError(f"{name} must be a GaussianMixture, got {type(mix).__name__}")
    if mix.batch_shape:
        raise ValueError(f"{name} must be an unbatched mixture, got batch shape {mix.batch_shape}")
    if mix.dim != STATE_DIM:
        raise ValueError(
            f"{name} must have state dimension {STATE_DIM} ([p_x, p_y, v_x, v_y]), got {mix.dim}"
        )
    defect = mix.defect()
    if defect == "negative":
        raise ValueError(f"{name}.weights must be non-negative")
    if defect is not None:
        raise ValueError(f"{name}.{defect} must be finite (found NaN or inf)")
    return mix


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
        self.response_gram = response_gram(self.A, self.B, config.horizon, config.dims)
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
    def prepare(
        self, components: GaussianMixture, targets: GaussianMixture
    ) -> MPCProblem | SteeredProblem:
        """Validate the inputs and build the batch of one problem (pair covariances
        factorised once); its controls have shape ``(1, H, K, p)``."""
        return self.prepare_batch(*self._validated(components, targets))

    def prepare_batch(
        self, components: tuple[np.ndarray, ...], targets: tuple[np.ndarray, ...]
    ) -> MPCProblem | SteeredProblem:
        """The batch of ``n`` problems of ``(weights, means, covs)`` arrays with a leading
        batch axis: components ``(n, K)``, ``(n, K, 4)``, ``(n, K, 4, 4)``, targets the same
        with ``J``; see :func:`~rfs_swarm_env.control.mpc_problem.build_problem`."""
        return build_problem(self.config, (self.A, self.B, self.Q), components, targets)

    def _validated(
        self, components: GaussianMixture, targets: GaussianMixture
    ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        f = _check_mixture("components", components)
        g = _check_mixture("targets", targets)
        divergence_spec(self.config.divergence).check_mass(f.mass, g.mass, "components", "targets")
        return (
            (f.weights[None], f.means[None], f.covs[None]),
            (g.weights[None], g.means[None], g.covs[None]),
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
        u = self._check_controls(controls, prob.shape[1:], "controls")
        total, _, grad = prob.evaluate(u[None], return_grad)
        return (total, grad[0]) if return_grad else total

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
        return clip_controls(np.concatenate([prev[1:], prev[-1:]], axis=0), self.config)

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
        prob = self.prepare(components, targets)
        shape = prob.shape[1:]
        if initial_controls is not None:
            u0 = self._check_controls(initial_controls, shape, "initial_controls")
            u0 = clip_controls(u0, self.config)
        else:
            u0 = self.initial_guess(shape)
        if shape[1] == 0:
            return MPCResult(
                u0, 0.0, 0.0, True, "no_components", "no components to control", 0, 0,
                time.perf_counter() - t0, False, np.zeros((shape[0] + 1, 0, STATE_DIM)),
            )  # fmt: skip
        sol = solve_batch(prob, np.ascontiguousarray(u0)[None], self.config, self.response_gram)
        result = self._result(sol, prob, time.perf_counter() - t0)
        self._previous = result.controls.copy()
        return result

    def _result(self, sol: Any, prob: MPCProblem | SteeredProblem, elapsed: float) -> MPCResult:
        """The batch-of-one solution as an :class:`MPCResult` (status and fallback)."""
        f0, fc = float(sol.initial_values[0]), float(sol.candidate_values[0])
        message, success = sol.message, sol.success
        fallback = not (sol.iterate and math.isfinite(fc))
        if not fallback and not sol.improved[0]:
            message = f"{message} (no decrease from the initial guess: kept it)"
            success = success and fc <= f0 + 1e-12 * max(1.0, abs(f0))
        if fallback:
            status = "fallback"
        elif success:
            status = "converged"
        elif sol.iterations >= self.config.max_iterations:
            status = "max_iterations"
        else:
            status = "stalled"
        u = sol.controls[0]
        return MPCResult(
            controls=u,
            objective=float(sol.values[0]),
            initial_objective=f0,
            success=success and not fallback,
            status=status,
            message=message,
            iterations=sol.iterations,
            evaluations=sol.evaluations,
            solve_time=elapsed,
            fallback=fallback,
            predicted_means=prob.rollout(sol.controls)[0],
        )
