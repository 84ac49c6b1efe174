"""Reproduction of the paper's Cases 1–4 in its authors' setup (``docs/MATH.md`` §7).

Doerr & Linares (ACC 2018) steer four swarm components on the plane with RFS-MPC. Their public
MATLAB code (``MPC_ACC/``) fixes what the paper leaves out; :func:`reproduce` runs the same
experiment with :class:`~rfs_swarm_env.RFSMPC`:

* planar double integrator, ``dt = 0.008 s``, 50 control steps (``t = 0 .. 0.4 s``);
* component means at ``(+-s, +-s)`` (``s = start``, 3 m by default), numbered counter-clockwise
  from the first quadrant, with velocities ``(+-2, +-2) m/s`` pointing **away** from the origin;
* targets: Case 2 (and Case 1) ``(+-1, +-1)``; Case 3 ``(1, 1), (-1, 1), (-1, -1)``; Case 4 the
  four corners and ``(0, 0)``; zero velocity;
* weight 1 for every component and target, covariance ``0.25 I`` for both in the cost, not
  propagated;
* cost ``600 (<f,f> - 2<f,g>) + Q + u^T R u`` with ``R = 8e-7 I``, where for L2 and L2 +
  quadratic the divergence sees **positions only** (``dims = (0, 1)``), while the authors'
  Cauchy–Schwarz cost ``0.5 ln<f,f> - ln<f,g>`` (no scale) uses the **full 4-D state** with
  ``0.25 I_4``. With positions only, L2 from ``(+-3, +-3)`` has a gradient of order
  ``e^{-8}`` (pair covariance ``0.5 I``, squared distance 8): the controls stay near zero and
  the components drift outward — the paper's Case 1 failure;
* one-step look-ahead (``fminunc`` over a 3-step vector of which only the first control enters
  the cost), zero initial guess each step;
* 400 agents drawn around the components with covariance ``0.5 I`` (position), assigned to the
  nearest component (Mahalanobis distance), given their component's initial velocity, each
  applying its component's control open-loop.

Everything can be overridden (``horizon``, ``warm_start``, ``distance="l2_softmin"``,
``match_total_weight``, ``gradient="finite_difference"``, ...) for the rows that go beyond the
paper. The numbers of the setup come from the registered ``paper_case*`` configurations
(:data:`CASE_PRESETS`); :mod:`rfs_swarm_env.experiments.feedback` runs a case closed loop on
the library's simulator (a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` of one swarm).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig
from rfs_swarm_env.gm.divergence import REGISTRY
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig, make_config
from rfs_swarm_env.swarm.shapes import SHAPES

__all__ = [
    "CASES",
    "CASE_PRESETS",
    "DISTANCES",
    "PaperResult",
    "PaperSetup",
    "case_targets",
    "initial_components",
    "reproduce",
    "simulate",
]

CASE_PRESETS = {"case2": "paper_case2", "case3": "paper_case3", "case4": "paper_case4"}
"""The registered configuration of each case (:mod:`rfs_swarm_env.swarm.presets`): the one home
of the authors' numbers; :class:`PaperSetup` takes its defaults from ``paper_case2``."""
_PAPER: SwarmConfig = make_config(CASE_PRESETS["case2"])


def _case_positions(preset: str) -> tuple[tuple[float, float], ...]:
    form = make_config(preset).formation
    pos = SHAPES[form.preset](0, form.scale, None)
    return tuple((float(x), float(y)) for x, y in pos)


CASES: dict[str, tuple[tuple[float, float], ...]] = {
    case: _case_positions(preset) for case, preset in CASE_PRESETS.items()
}
"""Target positions of each case (its preset's formation)."""
DISTANCES = tuple(REGISTRY)  # every registered divergence
_QUADRANTS = np.sign(np.asarray(_PAPER.initial.means)[:, :2])  # the components' quadrants


_L2_SCALE = _PAPER.reward.scale  # the authors' 600 of the L2 family (Cauchy-Schwarz: 1)


@dataclass(frozen=True)
class PaperSetup:
    """One experiment (defaults: the authors' code, MATH.md §7).

    Attributes
    ----------
    case : str
        ``"case2"`` (4 targets; with ``distance="l2"`` this is Case 1), ``"case3"``, ``"case4"``.
    distance : str
        ``"l2"``, ``"l2_quadratic"``, ``"cauchy_schwarz"`` or ``"l2_softmin"`` (ours).
    start : float
        Initial component positions ``(+-start, +-start)`` (m).
    speed : float
        Initial outward velocity per axis (m/s).
    dt : float
        Time step (s).
    steps : int
        Number of control steps.
    horizon : int
        MPC horizon (the authors: 1).
    warm_start : bool
        Warm-start each solve from the shifted previous solution (the authors: zero guess).
    gradient, solver : str
        See :class:`~rfs_swarm_env.MPCConfig`.
    component_var : float
        Variance of every component and target in the cost, per state axis (m^2, m^2/s^2).
    agent_var : float
        Variance of the agents' initial positions around their component (m^2).
    n_agents : int
        Number of agents drawn.
    cost_scale : float or None
        ``None``: 600 for the L2 family, 1 for Cauchy–Schwarz (the authors').
    attraction_weight : float
        Weight of the quadratic / soft-min term.
    control_weight : float
        ``r`` in ``R = r I``.
    dims : tuple of int, None or "auto"
        State dimensions of the cost; ``"auto"``: ``(0, 1)`` for the L2 family, full state for
        Cauchy–Schwarz (the authors').
    match_total_weight : bool
        Scale the target weights so that their total equals the swarm's (ours, Case 4).
    max_iterations : int
        Optimiser iterations per step.
    seed : int
        Seed of the agents' draw.
    """

    case: str
    distance: str
    start: float = abs(_PAPER.initial.means[0][0])  # m
    speed: float = abs(_PAPER.initial.means[0][2])  # m/s
    dt: float = _PAPER.dt  # s
    steps: int = _PAPER.max_steps
    horizon: int = 1
    warm_start: bool = False
    gradient: str = "analytic"
    solver: str = "L-BFGS-B"
    component_var: float = _PAPER.reward.component_var  # m^2
    agent_var: float = round(_PAPER.initial.position_std**2, 12)  # m^2
    n_agents: int = _PAPER.n_agents
    cost_scale: float | None = None
    attraction_weight: float = _PAPER.reward.scale * _PAPER.reward.quadratic_weight
    control_weight: float = _PAPER.reward.control_cost
    dims: tuple[int, ...] | str | None = "auto"
    match_total_weight: bool = False
    max_iterations: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        if self.case not in CASES:
            raise ValueError(f"case must be one of {sorted(CASES)}, got {self.case!r}")
        if self.distance not in DISTANCES:
            raise ValueError(f"distance must be one of {DISTANCES}, got {self.distance!r}")
        for name in ("start", "speed"):
            val = getattr(self, name)
            if not np.isfinite(val):
                raise ValueError(f"PaperSetup.{name} must be finite, got {val!r}")
        for name in ("component_var", "agent_var"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"PaperSetup.{name} must be finite and > 0, got {val!r}")
        for name in ("steps", "n_agents"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 0:
                raise ValueError(f"PaperSetup.{name} must be an int >= 0, got {val!r}")
        if isinstance(self.dims, str) and self.dims != "auto":
            raise ValueError(f"PaperSetup.dims must be a tuple, None or 'auto', got {self.dims!r}")
        self.mpc_config()  # validates every controller setting

    def swarm_config(self, **overrides: Any) -> SwarmConfig:
        """The case's preset with this experiment's numbers (``overrides`` applied last)."""
        s, v = self.start, self.speed
        means = tuple(
            (float(q[0] * s), float(q[1] * s), float(q[0] * v), float(q[1] * v)) for q in _QUADRANTS
        )
        cfg = make_config(
            CASE_PRESETS[self.case],
            dynamics={"dt": self.dt},
            initial={"n_agents": self.n_agents, "means": means,
                     "position_std": float(np.sqrt(self.agent_var))},
            formation={"position_var": self.component_var},
            reward={"divergence": self.distance, "component_var": self.component_var,
                    "control_cost": self.control_weight},
            max_steps=self.steps,
        )  # fmt: skip
        return cfg.replace(**overrides) if overrides else cfg

    def mpc_config(self) -> MPCConfig:
        """The controller's settings for this experiment."""
        cs = self.distance == "cauchy_schwarz"
        dims = self.dims
        if dims == "auto":
            dims = None if cs else (0, 1)
        scale = self.cost_scale if self.cost_scale is not None else (1.0 if cs else _L2_SCALE)
        return MPCConfig(
            divergence=self.distance,
            horizon=self.horizon,
            dt=self.dt,
            control_weight=self.control_weight,
            cost_scale=scale,
            attraction_weight=self.attraction_weight,
            dims=dims,
            solver=self.solver,
            gradient=self.gradient,
            max_iterations=self.max_iterations,
            warm_start=self.warm_start,
        )


def initial_components(start: float, speed: float, var: float) -> GaussianMixture:
    """The four components at ``(+-start, +-start)`` moving outward at ``speed`` per axis."""
    means = np.hstack([start * _QUADRANTS, speed * _QUADRANTS])
    covs = np.broadcast_to(var * np.eye(4), (4, 4, 4)).copy()
    return GaussianMixture(np.ones(4), means, covs)


def case_targets(
    case: str, var: float = 0.25, total_weight: float | None = None
) -> GaussianMixture:
    """Targets of a case (zero velocity), weight 1 each or ``total_weight`` spread evenly."""
    if case not in CASES:
        raise ValueError(f"case must be one of {sorted(CASES)}, got {case!r}")
    pos = np.asarray(CASES[case])
    n = pos.shape[0]
    means = np.hstack([pos, np.zeros((n, 2))])
    w = np.ones(n) if total_weight is None else np.full(n, total_weight / n)
    return GaussianMixture(w, means, np.broadcast_to(var * np.eye(4), (n, 4, 4)).copy())


@dataclass(frozen=True)
class PaperResult:
    """Trajectories and metrics of one run.

    Attributes
    ----------
    setup : PaperSetup
    times : array, shape (T + 1,)
        ``k dt`` (s).
    states : array, shape (T + 1, K, 4)
        Component means ``[p_x, p_y, v_x, v_y]``.
    controls : array, shape (T, K, 2)
        Applied accelerations (m/s^2).
    targets : GaussianMixture
        The desired formation (``J`` components, d = 4).
    agent_positions : array, shape (T + 1, N, 2)
    agent_groups : array, shape (N,)
        Component each agent follows.
    solve_times : array, shape (T,)
        Wall-clock time of each MPC solve (s).
    objectives : array, shape (T,)
    statuses : tuple of str
        Solver status per step.
    """

    setup: PaperSetup
    times: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    targets: GaussianMixture
    agent_positions: np.ndarray = field(repr=False)
    agent_groups: np.ndarray = field(repr=False)
    solve_times: np.ndarray = field(repr=False)
    objectives: np.ndarray = field(repr=False)
    statuses: tuple[str, ...] = field(repr=False)

    # ------------------------------------------------------------------ metrics
    def index_at(self, t: float) -> int:
        """Step index nearest to time ``t`` (s)."""
        if not np.isfinite(t) or t < -1e-12 or t > self.times[-1] + 1e-9:
            raise ValueError(f"t must lie in [0, {self.times[-1]}], got {t}")
        return int(np.argmin(np.abs(self.times - t)))

    def distances(self) -> np.ndarray:
        """Distance of every component mean to its nearest target (position), (T + 1, K)."""
        pos = self.states[..., None, :2]  # (T+1, K, 1, 2)
        tgt = self.targets.means[None, None, :, :2]
        return np.linalg.norm(pos - tgt, axis=-1).min(axis=-1)

    def worst_distance(self, t: float | None = None) -> float:
        """Largest component-to-nearest-target distance at ``t`` (default: final time) (m)."""
        k = -1 if t is None else self.index_at(t)
        return float(self.distances()[k].max())

    def mean_distance(self, t: float | None = None) -> float:
        """Mean component-to-nearest-target distance at ``t`` (default: final time) (m)."""
        k = -1 if t is None else self.index_at(t)
        return float(self.distances()[k].mean())

    def time_to_within(self, tol: float = 0.05) -> float | None:
        """First time from which every component stays within ``tol`` of a target (s).

        ``None`` if that never happens before the end.
        """
        ok = self.distances().max(axis=1) <= tol
        if not ok[-1]:
            return None
        bad = np.flatnonzero(~ok)
        k = 0 if bad.size == 0 else int(bad[-1]) + 1
        return float(self.times[k])

    @property
    def control_effort(self) -> float:
        """``sum_k sum_i |u_k^i|^2`` ((m/s^2)^2)."""
        return float(np.sum(self.controls**2))

    @property
    def peak_accel(self) -> float:
        """Largest acceleration on any axis, ``max |u|`` (m/s^2)."""
        return float(np.max(np.abs(self.controls))) if self.controls.size else 0.0

    @property
    def mean_solve_time(self) -> float:
        """Mean wall-clock time of one MPC step (s)."""
        return float(np.mean(self.solve_times)) if self.solve_times.size else 0.0

    def summary(self) -> dict[str, Any]:
        """The table metrics as a dict."""
        t_mid = min(0.17, float(self.times[-1]))
        return {
            "worst_0.17": self.worst_distance(t_mid),
            "mean_0.17": self.mean_distance(t_mid),
            "worst_final": self.worst_distance(),
            "mean_final": self.mean_distance(),
            "time_to_0.05": self.time_to_within(0.05),
            "effort": self.control_effort,
            "peak_accel": self.peak_accel,
            "solve_ms": 1e3 * self.mean_solve_time,
        }


def _draw_agents(
    rng: np.random.Generator, comps: GaussianMixture, n: int, var: float
) -> tuple[np.ndarray, np.ndarray]:
    """Agents around the components (equal mixture weights, position covariance ``var I``).

    Each is assigned to the nearest component by Mahalanobis distance and given that
    component's velocity. Returns states ``(n, 4)`` and groups ``(n,)``.
    """
    k = comps.n_components
    pos_mix = GaussianMixture(
        comps.weights, comps.means[:, :2], np.broadcast_to(var * np.eye(2), (k, 2, 2)).copy()
    )
    pos = pos_mix.sample(rng, n)
    diff = pos[:, None, :] - comps.means[None, :, :2]  # (n, K, 2)
    maha = np.einsum("nkd,kde,nke->nk", diff, np.linalg.inv(pos_mix.covs), diff)
    groups = np.argmin(maha, axis=1)
    return np.hstack([pos, comps.means[groups, 2:]]), groups


def simulate(setup: PaperSetup) -> PaperResult:
    """Run one experiment (open loop: agents follow their component's control)."""
    cfg = setup.mpc_config()
    mpc = RFSMPC(cfg)
    comps = initial_components(setup.start, setup.speed, setup.component_var)
    total = float(comps.mass) if setup.match_total_weight else None
    targets = case_targets(setup.case, setup.component_var, total)
    rng = np.random.default_rng(setup.seed)
    agents, groups = _draw_agents(rng, comps, setup.n_agents, setup.agent_var)
    n_t, n_k = setup.steps, comps.n_components
    states = np.empty((n_t + 1, n_k, 4))
    controls = np.empty((n_t, n_k, 2))
    agent_pos = np.empty((n_t + 1, agents.shape[0], 2))
    solve_times = np.empty(n_t)
    objectives = np.empty(n_t)
    statuses: list[str] = []
    states[0], agent_pos[0] = comps.means, agents[:, :2]
    x = comps.means.copy()
    for k in range(n_t):
        res = mpc.solve(GaussianMixture(comps.weights, x, comps.covs, validate=False), targets)
        u = res.action
        controls[k], solve_times[k], objectives[k] = u, res.solve_time, res.objective
        statuses.append(res.status)
        x = x @ mpc.A.T + u @ mpc.B.T
        agents = agents @ mpc.A.T + u[groups] @ mpc.B.T
        states[k + 1], agent_pos[k + 1] = x, agents[:, :2]
    return PaperResult(
        setup=setup,
        times=setup.dt * np.arange(n_t + 1),
        states=states,
        controls=controls,
        targets=targets,
        agent_positions=agent_pos,
        agent_groups=groups,
        solve_times=solve_times,
        objectives=objectives,
        statuses=tuple(statuses),
    )


def reproduce(case: str, distance: str, *, start: float = 3.0, **overrides: Any) -> PaperResult:
    """Run a case of the paper in the authors' setup.

    Parameters
    ----------
    case : str
        ``"case2"``, ``"case3"`` or ``"case4"`` (Case 1 is ``"case2"`` with ``distance="l2"``
        and ``start`` 3.0 or 1.5).
    distance : str
        ``"l2"``, ``"l2_quadratic"``, ``"cauchy_schwarz"`` or ``"l2_softmin"``.
    start : float
        Initial component positions ``(+-start, +-start)`` (m).
    **overrides
        Any other :class:`PaperSetup` field (``horizon=10, warm_start=True``, ...).

    Returns
    -------
    PaperResult

    Examples
    --------
    >>> r = reproduce("case2", "l2_quadratic")               # doctest: +SKIP
    >>> round(r.worst_distance(), 3)                          # doctest: +SKIP
    0.013
    """
    fields = {f.name for f in dataclasses.fields(PaperSetup)} - {"case", "distance", "start"}
    unknown = set(overrides) - fields
    if unknown:
        raise TypeError(
            f"unknown reproduce() option(s) {sorted(unknown)}; choose from {sorted(fields)}"
        )
    return simulate(PaperSetup(case=case, distance=distance, start=start, **overrides))
