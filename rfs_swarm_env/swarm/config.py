"""Typed, frozen, validated configuration of the swarm simulator and its environments.

Every default lives here, once. A :class:`SwarmConfig` nests one small dataclass per concern
(dynamics, initial swarm, birth, survival, sensing, observer, groups, formation, reward); each
validates itself on construction and raises a :class:`ValueError` (bad value) or
:class:`TypeError` (bad type, unknown key) that names the parameter, e.g.
``sensing.detection_prob``.

Building configurations
-----------------------
- ``SwarmConfig()``: the default (``RFSSwarm-v0``).
- ``SwarmConfig.preset("paper_case2")`` or :func:`make_config`: a registered configuration
  (:data:`PRESETS`; presets are override dictionaries applied to the default, not subclasses).
- ``config.replace(n_agents=50, sensing={"detection_prob": 0.9}, **{"reward.scale": 2.0})``:
  a modified copy. Keys are field names of :class:`SwarmConfig`, nested dictionaries, dotted
  paths (``"sensing.detection_prob"``) or the shortcuts of :data:`SHORTCUTS` (``n_agents``,
  ``n_groups``, ``observer``, ``divergence``, ``dt``, ``max_accel``, ...).
- ``SwarmConfig.from_dict(d)``: the same from a (nested) dictionary, e.g. gymnasium kwargs.

Units: metres (m), seconds (s), control steps; rates are per control step unless stated.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from rfs_swarm_env.utils.memory import DEFAULT_LIMIT_GB, check_limit, format_bytes

__all__ = [
    "PLAUSIBLE",
    "PRESETS",
    "SHORTCUTS",
    "BirthConfig",
    "DynamicsConfig",
    "FormationConfig",
    "GroupConfig",
    "InitialSwarmConfig",
    "ObserverConfig",
    "RewardConfig",
    "SensingConfig",
    "SteeringConfig",
    "SurvivalConfig",
    "SwarmConfig",
    "estimate_memory",
    "expected_neighbours",
    "make_config",
    "register_preset",
]

ObserverMode = Literal["none", "central", "per_agent", "both"]
OBSERVER_MODES = ("none", "central", "per_agent", "both")
DIVERGENCE_NAMES = ("l2", "cauchy_schwarz", "l2_quadratic", "l2_softmin")
FORMATION_PRESETS = ("square", "triangle", "square_center", "ring", "line", "random", "custom")
FIXED_TARGET_COUNTS = {"square": 4, "triangle": 3, "square_center": 5}
"""Number of targets of the formation presets whose count is fixed by their shape."""

PLAUSIBLE: dict[str, float] = {
    "time": 1e3,  # s: dynamics.dt
    "length": 1e6,  # m: arena coordinates, every configured position and extent
    "speed": 1e6,  # m/s: dynamics.max_speed, configured velocities
    "accel": 1e6,  # m/s^2: dynamics.max_accel, noise and process-noise stds
    "reward_weight": 1e6,  # reward.scale, weights, control cost, extinction divergence
    "rate": 1e9,  # agents or false alarms per step: birth.rate, clutter rates
    "duration": 1e15,  # s: max_steps * dt (the observed time stays finite in float32)
}
"""Upper bounds of the physical parameters (a larger value raises ``ValueError`` naming it).

Far beyond any swarm this package simulates, and small enough that every product the
simulator forms (squared accelerations times the control cost, squared distances over
covariances in the divergences, the observed time in float32) stays finite."""


# --------------------------------------------------------------------------- validation helpers
def _real(
    path: str,
    value: object,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    allow_inf: bool = False,
) -> float:
    numeric = isinstance(value, (int, float)) or hasattr(value, "__float__")
    if isinstance(value, bool) or not numeric:
        raise TypeError(f"{path} must be a real number, got {type(value).__name__}")
    x = float(value)  # type: ignore[arg-type]
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise ValueError(f"{path} must be finite, got {x}")
    if lo is not None and (x < lo or (lo_open and x <= lo)):
        raise ValueError(f"{path} must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise ValueError(f"{path} must be <= {hi}, got {x}")
    return x


def _int(path: str, value: object, *, lo: int | None = None) -> int:
    if isinstance(value, bool) or not hasattr(value, "__index__"):
        raise TypeError(f"{path} must be an integer, got {type(value).__name__}")
    x = int(value)  # type: ignore[call-overload]
    if lo is not None and x < lo:
        raise ValueError(f"{path} must be >= {lo}, got {x}")
    return x


def _bool(path: str, value: object) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"{path} must be a bool, got {type(value).__name__}")
    return value


def _choice(path: str, value: object, options: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{path} must be one of {list(options)}, got {value!r}")
    return value


def _points(path: str, value: object, dims: tuple[int, ...]) -> tuple[tuple[float, ...], ...]:
    """A sequence of points, each of length in ``dims``, as a tuple of float tuples."""
    try:
        rows = [tuple(row) for row in value]  # type: ignore[union-attr]
    except TypeError:
        raise TypeError(f"{path} must be a sequence of points") from None
    out = []
    for i, row in enumerate(rows):
        if len(row) not in dims:
            raise ValueError(f"{path}[{i}] must have length in {list(dims)}, got {len(row)}")
        out.append(tuple(_real(f"{path}[{i}]", v) for v in row))
    return tuple(out)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class DynamicsConfig:
    """Planar double integrator (MATH.md §5) in a bounded rectangular arena.

    Attributes
    ----------
    dt : float
        Control step, s.
    max_accel : float
        Per-axis acceleration bound, m/s^2 (actions in [-1, 1] are scaled by it).
    max_speed : float
        Speed bound, m/s: after each step the velocity is scaled back to this norm.
    actuation_noise_std : float
        Std of additive Gaussian acceleration noise per axis, m/s^2 (0 = none).
    arena : tuple
        ``(x_min, x_max, y_min, y_max)``, m.
    boundary : {"reflect", "clip"}
        ``"reflect"``: elastic walls (position mirrored into the arena, normal velocity
        negated); ``"clip"``: inelastic walls (position clipped, normal velocity zeroed).

    Every quantity has a plausible range (:data:`PLAUSIBLE`): ``dt <= 1e3`` s, ``max_accel``
    and ``actuation_noise_std <= 1e6`` m/s^2, ``max_speed <= 1e6`` m/s, arena coordinates
    within ``+-1e6`` m; beyond it a ``ValueError`` names the field (squares of larger values
    overflow to ``inf`` in the control cost and the divergences).
    """

    dt: float = 0.1  # s
    max_accel: float = 2.0  # m/s^2, per axis
    max_speed: float = 3.0  # m/s
    actuation_noise_std: float = 0.05  # m/s^2
    arena: tuple[float, float, float, float] = (-10.0, 10.0, -10.0, 10.0)  # m
    boundary: str = "reflect"

    def __post_init__(self) -> None:
        b = PLAUSIBLE
        _set(self, "dt", _real("dynamics.dt", self.dt, lo=0.0, lo_open=True, hi=b["time"]))
        for name, unit in (("max_accel", "accel"), ("max_speed", "speed")):
            path = f"dynamics.{name}"
            _set(self, name, _real(path, getattr(self, name), lo=0.0, lo_open=True, hi=b[unit]))
        _set(
            self,
            "actuation_noise_std",
            _real("dynamics.actuation_noise_std", self.actuation_noise_std, lo=0.0, hi=b["accel"]),
        )
        try:
            arena = tuple(
                _real("dynamics.arena", v, lo=-b["length"], hi=b["length"]) for v in self.arena
            )
        except TypeError:
            raise TypeError("dynamics.arena must be (x_min, x_max, y_min, y_max)") from None
        if len(arena) != 4 or not (arena[0] < arena[1] and arena[2] < arena[3]):
            raise ValueError(
                f"dynamics.arena must be (x_min, x_max, y_min, y_max) with min < max, got {arena}"
            )
        _set(self, "arena", arena)
        _choice("dynamics.boundary", self.boundary, ("reflect", "clip"))


@dataclass(frozen=True)
class InitialSwarmConfig:
    """Initial swarm: ``n_agents`` split evenly over one Gaussian blob per group.

    Attributes
    ----------
    n_agents : int
        Number of agents at reset (>= 0; 0 gives an empty, immediately terminated swarm).
    means : tuple of (px, py) or (px, py, vx, vy)
        One component mean per group, m and m/s (velocity 0 when omitted).
    position_std : float
        Std of each agent's position around its component mean, m.
    velocity_std : float
        Std of each agent's velocity around its component mean, m/s.
    """

    n_agents: int = 100
    means: tuple[tuple[float, ...], ...] = ((6.0, 6.0), (-6.0, 6.0), (-6.0, -6.0), (6.0, -6.0))
    position_std: float = 1.0  # m
    velocity_std: float = 0.1  # m/s

    def __post_init__(self) -> None:
        _set(self, "n_agents", _int("initial.n_agents", self.n_agents, lo=0))
        means = _points("initial.means", self.means, (2, 4))
        _set(self, "means", tuple(m if len(m) == 4 else (*m, 0.0, 0.0) for m in means))
        _set(self, "position_std", _real("initial.position_std", self.position_std, lo=0.0))
        _set(self, "velocity_std", _real("initial.velocity_std", self.velocity_std, lo=0.0))


@dataclass(frozen=True)
class BirthConfig:
    """Poisson births from a Gaussian-mixture birth intensity.

    Each step ``Poisson(rate)`` newborns are drawn, each from one of the (equally weighted)
    components ``N([p, v], diag(position_std^2 I, velocity_std^2 I))``. Births that would exceed
    the simulator's capacity (``SwarmConfig.capacity``: the number of agent ids of an episode)
    are dropped and counted in ``info["births_dropped"]``.

    Attributes
    ----------
    enabled : bool
    rate : float
        Expected newborns per step (the birth intensity's total mass), agents/step.
    means : tuple of (px, py) or (px, py, vx, vy)
        Birth component means, m and m/s.
    position_std : float
        m.
    velocity_std : float
        m/s.
    """

    enabled: bool = True
    rate: float = 0.2  # agents / step
    means: tuple[tuple[float, ...], ...] = ((0.0, 8.0), (0.0, -8.0), (8.0, 0.0), (-8.0, 0.0))
    position_std: float = 1.0  # m
    velocity_std: float = 0.1  # m/s

    def __post_init__(self) -> None:
        _set(self, "enabled", _bool("birth.enabled", self.enabled))
        _set(self, "rate", _real("birth.rate", self.rate, lo=0.0))
        means = _points("birth.means", self.means, (2, 4))
        if not means:
            raise ValueError("birth.means must contain at least one component")
        _set(self, "means", tuple(m if len(m) == 4 else (*m, 0.0, 0.0) for m in means))
        _set(
            self,
            "position_std",
            _real("birth.position_std", self.position_std, lo=0.0, lo_open=True),
        )
        _set(
            self,
            "velocity_std",
            _real("birth.velocity_std", self.velocity_std, lo=0.0, lo_open=True),
        )

    @property
    def active_rate(self) -> float:
        """Birth rate actually used: ``rate`` if enabled, else 0 (agents/step)."""
        return self.rate if self.enabled else 0.0


@dataclass(frozen=True)
class SurvivalConfig:
    """Independent deaths: each alive agent survives a step with probability ``survival_prob``."""

    enabled: bool = True
    survival_prob: float = 0.998  # per step

    def __post_init__(self) -> None:
        _set(self, "enabled", _bool("survival.enabled", self.enabled))
        _set(
            self,
            "survival_prob",
            _real("survival.survival_prob", self.survival_prob, lo=0.0, hi=1.0),
        )

    @property
    def active_prob(self) -> float:
        """Survival probability actually used: ``survival_prob`` if enabled, else 1."""
        return self.survival_prob if self.enabled else 1.0


@dataclass(frozen=True)
class SensingConfig:
    """Detection model of the agents' sensors and of the commander's global sensor.

    An agent detects each other alive agent within ``sensing_range`` independently with
    probability ``detection_prob``; a detection is the true position plus ``N(0, noise_std^2 I)``.
    Each agent scan adds ``Poisson(clutter_rate)`` false alarms uniform over its sensing disc.
    The global sensor sees the whole arena with the same model and its own parameters
    (``global_*``); its clutter is uniform over the arena.

    Attributes
    ----------
    detection_prob : float
        p_d of an agent's sensor, in [0, 1].
    noise_std : float
        Position noise std of an agent's sensor, m.
    sensing_range : float
        Agent sensing radius, m.
    clutter_rate : float
        Expected false alarms per agent scan.
    global_detection_prob, global_noise_std, global_clutter_rate
        The same for the global sensor (p_d, m, false alarms per scan).
    """

    detection_prob: float = 0.95
    noise_std: float = 0.1  # m
    sensing_range: float = 2.5  # m
    clutter_rate: float = 0.5  # false alarms / agent scan
    global_detection_prob: float = 0.95
    global_noise_std: float = 0.1  # m
    global_clutter_rate: float = 5.0  # false alarms / global scan

    def __post_init__(self) -> None:
        for name in ("detection_prob", "global_detection_prob"):
            _set(self, name, _real(f"sensing.{name}", getattr(self, name), lo=0.0, hi=1.0))
        for name in ("noise_std", "global_noise_std", "sensing_range"):
            _set(self, name, _real(f"sensing.{name}", getattr(self, name), lo=0.0, lo_open=True))
        for name in ("clutter_rate", "global_clutter_rate"):
            _set(self, name, _real(f"sensing.{name}", getattr(self, name), lo=0.0))


@dataclass(frozen=True)
class ObserverConfig:
    """GM-PHD observers (MATH.md §6) and their evaluation.

    Attributes
    ----------
    mode : {"none", "central", "per_agent", "both"}
        ``"central"``: one GM-PHD filter on the global sensor, whose estimate the commander sees;
        ``"per_agent"``: every agent runs a GM-PHD filter on its own detections (one batched
        update); ``"both"``: both; ``"none"``: no filter. The commander's group statistics
        come from the central filter when it runs, otherwise from the truth (the per-agent
        filters serve the agents themselves, e.g. in the PettingZoo env).
    sigma_accel : float
        Process-noise std of the filters' constant-velocity model, m/s^2.
    adaptive_birth_rate : float
        Expected new targets per scan of a per-agent filter (agents entering its sensing
        range): the total weight of its measurement-driven birth components.
    birth_velocity_std : float
        Velocity std of a measurement-driven birth component, m/s.
    birth_threshold : float
        Measurement-driven birth components with a smaller weight are dropped (most
        measurements are explained by existing components).
    prune_threshold, merge_threshold, max_components, extract_threshold
        GM-PHD reduction (weight, squared Mahalanobis distance, count) and extraction (weight).
    per_agent_max_components : int
        Component cap of each per-agent filter.
    ospa_cutoff : float
        OSPA cut-off c, m.
    ospa_order : float
        OSPA order p.
    ospa_observers : int
        Number of per-agent observers (lowest alive ids) evaluated by ``info["ospa_agents"]``.
    diagnostics_every : int
        The OSPA diagnostics of ``info`` (``"ospa"``, ``"ospa_agents"``) are computed at reset
        and at steps ``1, 1 + k, 1 + 2k, ...`` for ``k = diagnostics_every``; the steps in
        between repeat the last values (``info["ospa_step"]`` names the step they were
        computed at). ``0`` switches them off (both 0.0, ``ospa_step = -1``). Default 20: with
        ``ospa_max_points`` they cost at most a few per cent of a step at every N <= 10,000
        (README, Performance).
    ospa_max_points : int
        Largest point set an OSPA is computed on. When the truth or the estimate has more
        points, the OSPA is that of both sets restricted to a disc (a spatial sample): centred
        on one alive agent (the central OSPA; a different agent at each evaluation) or on the
        observer (per-agent OSPA), of the largest radius that holds at most this many points of
        either set. Cost ``O(K^3)`` for ``K = ospa_max_points`` instead of ``O(N^3)``.
    """

    mode: str = "central"
    sigma_accel: float = 1.0  # m/s^2
    adaptive_birth_rate: float = 1.0  # new targets / scan
    birth_velocity_std: float = 1.0  # m/s
    birth_threshold: float = 0.01
    prune_threshold: float = 1e-3
    merge_threshold: float = 4.0  # squared Mahalanobis distance
    max_components: int = 200
    per_agent_max_components: int = 40
    extract_threshold: float = 0.5
    ospa_cutoff: float = 1.0  # m
    ospa_order: float = 1.0
    ospa_observers: int = 4
    diagnostics_every: int = 20  # steps; 0 = off
    ospa_max_points: int = 256

    def __post_init__(self) -> None:
        _choice("observer.mode", self.mode, OBSERVER_MODES)
        _set(
            self,
            "sigma_accel",
            _real("observer.sigma_accel", self.sigma_accel, lo=0.0, lo_open=True),
        )
        _set(
            self,
            "adaptive_birth_rate",
            _real("observer.adaptive_birth_rate", self.adaptive_birth_rate, lo=0.0),
        )
        _set(
            self,
            "birth_velocity_std",
            _real("observer.birth_velocity_std", self.birth_velocity_std, lo=0.0, lo_open=True),
        )
        _set(
            self,
            "birth_threshold",
            _real("observer.birth_threshold", self.birth_threshold, lo=0.0),
        )
        _set(
            self, "prune_threshold", _real("observer.prune_threshold", self.prune_threshold, lo=0.0)
        )
        _set(
            self, "merge_threshold", _real("observer.merge_threshold", self.merge_threshold, lo=0.0)
        )
        _set(self, "max_components", _int("observer.max_components", self.max_components, lo=1))
        _set(
            self,
            "per_agent_max_components",
            _int("observer.per_agent_max_components", self.per_agent_max_components, lo=1),
        )
        _set(
            self,
            "extract_threshold",
            _real("observer.extract_threshold", self.extract_threshold, lo=0.0),
        )
        _set(
            self,
            "ospa_cutoff",
            _real("observer.ospa_cutoff", self.ospa_cutoff, lo=0.0, lo_open=True),
        )
        _set(self, "ospa_order", _real("observer.ospa_order", self.ospa_order, lo=1.0))
        _set(self, "ospa_observers", _int("observer.ospa_observers", self.ospa_observers, lo=0))
        _set(
            self,
            "diagnostics_every",
            _int("observer.diagnostics_every", self.diagnostics_every, lo=0),
        )
        _set(
            self,
            "ospa_max_points",
            _int("observer.ospa_max_points", self.ospa_max_points, lo=1),
        )

    @property
    def central(self) -> bool:
        """Whether the central (global-sensor) filter runs."""
        return self.mode in ("central", "both")

    @property
    def per_agent(self) -> bool:
        """Whether the per-agent filters run."""
        return self.mode in ("per_agent", "both")


@dataclass(frozen=True)
class GroupConfig:
    """The K groups (components) the commander controls.

    Agents are assigned to the group of highest likelihood ``N(p; m_k, P_k)`` on position
    (``rule="likelihood"``, default), i.e. the smallest Mahalanobis distance plus ``ln det P_k``,
    or to the group of smallest Mahalanobis distance ``(p - m_k)^T P_k^{-1} (p - m_k)``
    (``rule="mahalanobis"``, the paper's literal rule), with ``P_k`` the group's position
    covariance as the commander sees it (or ``assignment_var * I``, where both rules agree).
    With re-assignment on, the bare Mahalanobis rule has an absorbing state: a group whose
    covariance grows wins the agents of its neighbours, grows further and ends up holding the
    whole swarm; the ``ln det`` term of the likelihood prevents that.

    Attributes
    ----------
    n_groups : int
        K, number of groups (one acceleration command each).
    reassign : bool
        Re-assign every agent at every step (the paper: "as the swarm evolved, this distance
        determined which units belong to a given component"); otherwise agents keep their group
        and only newborns are assigned. With the central observer on, re-assignment keeps the
        agents' groups consistent with the groups the commander estimates from the PHD.
    rule : {"likelihood", "mahalanobis"}
        The assignment rule (see above).
    assignment_var : float or None
        If set, the isotropic position variance used in the assignment distance, m^2
        (equal variances make it nearest-mean); ``None`` uses each group's own covariance.
        Default 1 m^2, nearest mean: with each group's own covariance, a newborn far from every
        group joins the *broadest* group wherever it is (the distance term ``d^2 / sigma^2``
        dominates far away), and crosses the formation to reach it.
    cov_floor : float
        Variance added to every group covariance (position and velocity), so that a group of one
        agent still has a positive-definite covariance, m^2 (and m^2/s^2).
    """

    n_groups: int = 4
    reassign: bool = True
    rule: str = "likelihood"
    assignment_var: float | None = 1.0  # m^2
    cov_floor: float = 1e-3  # m^2

    def __post_init__(self) -> None:
        _set(self, "n_groups", _int("groups.n_groups", self.n_groups, lo=1))
        _set(self, "reassign", _bool("groups.reassign", self.reassign))
        _choice("groups.rule", self.rule, ("likelihood", "mahalanobis"))
        if self.assignment_var is not None:
            _set(
                self,
                "assignment_var",
                _real("groups.assignment_var", self.assignment_var, lo=0.0, lo_open=True),
            )
        _set(self, "cov_floor", _real("groups.cov_floor", self.cov_floor, lo=0.0, lo_open=True))


@dataclass(frozen=True)
class SteeringConfig:
    """What a group command does (:mod:`rfs_swarm_env.swarm.steering`).

    Attributes
    ----------
    mode : {"mean_covariance", "mean"}
        ``"mean_covariance"`` (default): per group an acceleration and two feedback gains
        ``(u_x, u_y, k_p, k_v)``; each agent applies ``u + k_p (phat - p) + k_v (vhat - v)``
        around its group's broadcast mean, which steers the group's covariance as well as its
        mean. ``"mean"``: the paper's command, one acceleration per group.
    kp_max : float
        Largest position gain ``k_p`` (1/s^2); the action maps ``[-1, 1]`` onto ``[0, kp_max]``.
    kv_max : float
        Largest velocity gain ``k_v`` (1/s); ``[-1, 1]`` maps onto ``[0, kv_max]``.
    join_radius : float
        Floor of the join radius ``r_g`` (m): an agent farther than ``r_g`` from its group's
        broadcast mean is a straggler; it gets the extra position gain ``k_v^2 / 4`` and the
        commander's group statistics leave it out. ``inf`` disables both.
    join_sigmas : float
        ``r_g = max(join_radius, join_sigmas sigma_g)`` with ``sigma_g`` the group's position
        standard deviation as the commander estimates it (a broad group keeps its members).
    """

    mode: str = "mean_covariance"
    kp_max: float = 4.0  # 1/s^2
    kv_max: float = 4.0  # 1/s
    join_radius: float = 1.0  # m
    join_sigmas: float = 1.5  # standard deviations

    def __post_init__(self) -> None:
        _choice("steering.mode", self.mode, ("mean_covariance", "mean"))
        _set(self, "kp_max", _real("steering.kp_max", self.kp_max, lo=0.0, lo_open=True))
        _set(self, "kv_max", _real("steering.kv_max", self.kv_max, lo=0.0, lo_open=True))
        _set(
            self,
            "join_radius",
            _real("steering.join_radius", self.join_radius, lo=0.0, lo_open=True, allow_inf=True),
        )
        _set(
            self,
            "join_sigmas",
            _real("steering.join_sigmas", self.join_sigmas, lo=0.0, lo_open=True),
        )


@dataclass(frozen=True)
class FormationConfig:
    """The desired formation (targets); see :mod:`rfs_swarm_env.swarm.formation`.

    Attributes
    ----------
    preset : {"square", "triangle", "square_center", "ring", "line", "random", "custom"}
        Shape; ``"custom"`` uses ``means`` (and only ``"custom"`` accepts them).
    n_targets : int or None
        Number of targets. Chosen for ``"ring"``, ``"line"`` and ``"random"`` (``None``: 4);
        derived for the other presets (``square`` 4, ``triangle`` 3, ``square_center`` 5,
        ``custom`` ``len(means)``): after construction it always holds the formation's target
        count, and a given value that disagrees with the preset raises ``ValueError``.
        :meth:`replace` (used by ``SwarmConfig.replace``) re-derives it when ``preset`` or
        ``means`` change and ``n_targets`` is not given.
    scale : float
        Half side of the square / circumradius / ring radius / half line length /
        half width of the random region, m.
    center : tuple
        Formation centre, m.
    means : tuple or None
        Target means for ``"custom"``, (px, py) or (px, py, vx, vy).
    weights : tuple or None
        Target weights (default 1 each; see ``RewardConfig.weight_mode``).
    position_var : float
        Target position variance, m^2.
    velocity_var : float
        Target velocity variance, m^2/s^2.
    rotation_rate : float
        Angular velocity of a rotating formation about ``center``, rad/s (0: static).
    """

    preset: str = "square"
    n_targets: int | None = None
    scale: float = 2.0  # m
    center: tuple[float, float] = (0.0, 0.0)  # m
    means: tuple[tuple[float, ...], ...] | None = None
    weights: tuple[float, ...] | None = None
    position_var: float = 0.25  # m^2
    velocity_var: float = 1.0  # m^2/s^2
    rotation_rate: float = 0.0  # rad/s

    def __post_init__(self) -> None:
        _choice("formation.preset", self.preset, FORMATION_PRESETS)
        _set(self, "scale", _real("formation.scale", self.scale, lo=0.0))
        center = _points("formation.center", (self.center,), (2,))[0]
        _set(self, "center", center)
        derived = FIXED_TARGET_COUNTS.get(self.preset)
        if self.means is not None:
            if self.preset != "custom":
                raise ValueError(
                    f"formation.means is only used by formation.preset 'custom', got preset "
                    f"{self.preset!r} (set preset='custom' or drop the means)"
                )
            means = _points("formation.means", self.means, (2, 4))
            if not means:
                raise ValueError("formation.means must contain at least one target")
            _set(self, "means", tuple(m if len(m) == 4 else (*m, 0.0, 0.0) for m in means))
            derived = len(means)
        elif self.preset == "custom":
            raise ValueError("formation.means is required when formation.preset is 'custom'")
        if self.n_targets is None:
            _set(self, "n_targets", 4 if derived is None else derived)
        else:
            n = _int("formation.n_targets", self.n_targets, lo=1)
            if derived is not None and n != derived:
                source = "formation.means" if self.preset == "custom" else "the shape"
                raise ValueError(
                    f"formation.n_targets = {n}, but preset {self.preset!r} has {derived} "
                    f"targets (fixed by {source}); n_targets is a choice only for 'ring', "
                    "'line' and 'random': omit it or change the preset"
                )
            _set(self, "n_targets", n)
        if self.weights is not None:
            w = tuple(_real("formation.weights", v, lo=0.0) for v in self.weights)
            if not any(v > 0 for v in w):
                raise ValueError("formation.weights must contain a positive weight")
            if len(w) != self.n_targets:
                raise ValueError(
                    f"formation.weights has {len(w)} entries but the formation has "
                    f"{self.n_targets} targets"
                )
            _set(self, "weights", w)
        _set(
            self,
            "position_var",
            _real("formation.position_var", self.position_var, lo=0.0, lo_open=True),
        )
        _set(
            self,
            "velocity_var",
            _real("formation.velocity_var", self.velocity_var, lo=0.0, lo_open=True),
        )
        _set(self, "rotation_rate", _real("formation.rotation_rate", self.rotation_rate))

    def replace(self, **changes: Any) -> FormationConfig:
        """A copy with ``changes``.

        A new ``preset`` or ``means`` without ``n_targets`` re-derives the count (a count chosen
        for ``"ring"``, ``"line"`` or ``"random"`` is kept when moving among them); a new preset
        other than ``"custom"`` replaces old custom means; ``means`` without a ``preset`` select
        ``"custom"``.
        """
        changes = dict(changes)
        if changes.get("means") is not None:
            changes.setdefault("preset", "custom")
        chosen = ("ring", "line", "random")  # presets whose count is a choice: kept among them
        preset = changes.get("preset", self.preset)
        if (
            ("preset" in changes or "means" in changes)
            and "n_targets" not in changes
            and not (preset in chosen and self.preset in chosen)
        ):
            changes["n_targets"] = None
        if changes.get("preset", "custom") != "custom":
            changes.setdefault("means", None)
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class RewardConfig:
    """Reward ``r = -scale * D(f, g) - control_cost * sum_k ||u_k||^2``.

    Attributes
    ----------
    divergence : {"l2", "cauchy_schwarz", "l2_quadratic", "l2_softmin"}
        D (MATH.md §3).
    dims : {"position", "state"}
        Compare the position marginals (as the paper's authors do) or the full 4-D states.
    scale : float
        Multiplier of D (the authors use 600).
    quadratic_weight : float
        Weight of the quadratic term of ``"l2_quadratic"``.
    attraction_weight : float
        Weight of the soft-min term of ``"l2_softmin"``.
    control_cost : float
        R in ``R * sum_k ||u_k||^2`` with u in m/s^2 (the authors use 8e-7).
    weight_mode : {"counts", "unit"}
        ``"counts"``: group weights are agent counts and the target weights are rescaled to sum
        to the number of alive agents (a density-shape cost that sees every agent);
        ``"unit"``: weight 1 per non-empty group and the targets' own weights (the paper).
    component_var : float or None
        If set, every group and target position covariance in the cost is
        ``component_var * I`` (the authors use 0.25 m^2), velocity blocks unchanged.
    source : {"truth", "estimate"}
        Swarm intensity in the reward: the ground-truth group mixture (default, so that a policy
        cannot win by fooling its observer) or the observer's group estimate.
    extinction_divergence : float
        Value of D when the swarm is empty and D is undefined (Cauchy-Schwarz); the L2 family
        is defined for an empty swarm (``D = <g, g>``).

    ``scale``, ``quadratic_weight``, ``attraction_weight``, ``control_cost`` and
    ``extinction_divergence`` lie in ``[0, 1e6]`` (:data:`PLAUSIBLE`): with the dynamics'
    bounds every reward is then finite (a larger weight raises ``ValueError``).
    """

    divergence: str = "l2_softmin"
    dims: str = "position"
    scale: float = 1.0
    quadratic_weight: float = 1.0
    attraction_weight: float = 0.05
    control_cost: float = 1e-3  # per (m/s^2)^2
    weight_mode: str = "counts"
    component_var: float | None = None  # m^2
    source: str = "truth"
    extinction_divergence: float = 10.0

    def __post_init__(self) -> None:
        _choice("reward.divergence", self.divergence, DIVERGENCE_NAMES)
        _choice("reward.dims", self.dims, ("position", "state"))
        hi = PLAUSIBLE["reward_weight"]
        for name in ("scale", "quadratic_weight", "attraction_weight", "control_cost"):
            _set(self, name, _real(f"reward.{name}", getattr(self, name), lo=0.0, hi=hi))
        _choice("reward.weight_mode", self.weight_mode, ("counts", "unit"))
        if self.component_var is not None:
            _set(
                self,
                "component_var",
                _real("reward.component_var", self.component_var, lo=0.0, lo_open=True),
            )
        _choice("reward.source", self.source, ("truth", "estimate"))
        _set(
            self,
            "extinction_divergence",
            _real("reward.extinction_divergence", self.extinction_divergence, lo=0.0, hi=hi),
        )


_SECTIONS: dict[str, type] = {
    "dynamics": DynamicsConfig,
    "initial": InitialSwarmConfig,
    "birth": BirthConfig,
    "survival": SurvivalConfig,
    "sensing": SensingConfig,
    "observer": ObserverConfig,
    "groups": GroupConfig,
    "steering": SteeringConfig,
    "formation": FormationConfig,
    "reward": RewardConfig,
}

SHORTCUTS: dict[str, str] = {
    "n_agents": "initial.n_agents",
    "n_groups": "groups.n_groups",
    "observer": "observer.mode",
    "divergence": "reward.divergence",
    "dt": "dynamics.dt",
    "max_accel": "dynamics.max_accel",
    "birth_rate": "birth.rate",
    "survival_prob": "survival.survival_prob",
    "detection_prob": "sensing.detection_prob",
    "sensing_range": "sensing.sensing_range",
    "formation_preset": "formation.preset",
    "steering": "steering.mode",
}
"""Flat keys accepted by :meth:`SwarmConfig.replace` / ``gymnasium.make`` kwargs."""


@dataclass(frozen=True)
class SwarmConfig:
    """Complete configuration of :class:`~rfs_swarm_env.SwarmSimulator`.

    Attributes
    ----------
    dynamics, initial, birth, survival, sensing, observer, groups, steering, formation, reward
        The sections (see their classes).
    max_steps : int
        Episode length in control steps (the registered ``max_episode_steps``; also bounds the
        observed time).
    capacity : int or None
        Number of agent ids (array slots) of an episode: the initial agents plus every birth.
        Ids are never reused; births beyond the capacity are dropped (``info["births_dropped"]``).
        ``None`` chooses ``n_agents + ceil(m + 6 sqrt(m) + 8)`` with ``m = rate * max_steps``
        the expected number of births, so that dropping essentially never happens.
    memory_limit_gb : float or None
        Largest accepted :meth:`memory_estimate` (GB = 10^9 bytes; default 8): a configuration
        whose estimated working set is larger raises a ``ValueError``
        (:class:`~rfs_swarm_env.utils.memory.MemoryLimitError`) at construction that names the
        parameter driving it and gives the estimate. Raise it (or pass ``None``: no limit) to
        run a configuration that really needs more memory.

    Validation across sections: ``groups.n_groups <= initial.n_agents``; one initial mean per
    group; ``observer.max_components >= groups.n_groups`` when the central filter runs (it
    starts with one component per group); every configured position, velocity, spread, rate
    and ``max_steps * dt`` within :data:`PLAUSIBLE`; the memory estimate within
    ``memory_limit_gb``.
    """

    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    initial: InitialSwarmConfig = field(default_factory=InitialSwarmConfig)
    birth: BirthConfig = field(default_factory=BirthConfig)
    survival: SurvivalConfig = field(default_factory=SurvivalConfig)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    groups: GroupConfig = field(default_factory=GroupConfig)
    steering: SteeringConfig = field(default_factory=SteeringConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    max_steps: int = 200
    capacity: int | None = None
    memory_limit_gb: float | None = DEFAULT_LIMIT_GB

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            value = getattr(self, name)
            if isinstance(value, Mapping):
                _set(self, name, _build_section(name, value))
            elif not isinstance(value, cls):
                raise TypeError(
                    f"{name} must be a {cls.__name__} or a dict, got {type(value).__name__}"
                )
        _set(self, "max_steps", _int("max_steps", self.max_steps, lo=1))
        n, k = self.initial.n_agents, self.groups.n_groups
        if k > max(n, 1):
            raise ValueError(f"groups.n_groups = {k} exceeds initial.n_agents = {n}")
        if len(self.initial.means) != k:
            raise ValueError(
                f"initial.means has {len(self.initial.means)} rows but groups.n_groups = {k}; "
                "give one initial component per group"
            )
        if self.capacity is not None:
            cap = _int("capacity", self.capacity, lo=1)
            if cap < n:
                raise ValueError(f"capacity = {cap} is smaller than initial.n_agents = {n}")
            _set(self, "capacity", cap)
        if self.memory_limit_gb is not None:
            limit = _real("memory_limit_gb", self.memory_limit_gb, lo=0.0, lo_open=True)
            _set(self, "memory_limit_gb", limit)
        _check_plausible(self)
        if self.observer.central and self.observer.max_components < k:
            raise ValueError(
                f"observer.max_components = {self.observer.max_components} is smaller than "
                f"groups.n_groups = {k}: the central GM-PHD filter starts with one component "
                "per group; raise observer.max_components (or use observer.mode 'none' or "
                "'per_agent')"
            )
        _check_memory(self)

    # ------------------------------------------------------------------ shortcuts
    @property
    def max_agents(self) -> int:
        """Effective capacity: ``capacity`` or the automatic choice (agent ids per episode)."""
        if self.capacity is not None:
            return self.capacity
        m = self.birth.active_rate * self.max_steps
        extra = math.ceil(m + 6.0 * math.sqrt(m) + 8.0) if m > 0 else 0
        return max(self.initial.n_agents + extra, 1)

    def memory_estimate(self) -> dict[str, float]:
        """Estimated working set in bytes, by part, and its ``"total"``
        (:func:`estimate_memory`)."""
        return estimate_memory(self)

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.dynamics.dt

    @property
    def max_accel(self) -> float:
        """Per-axis acceleration bound, m/s^2."""
        return self.dynamics.max_accel

    @property
    def n_groups(self) -> int:
        """K."""
        return self.groups.n_groups

    @property
    def n_agents(self) -> int:
        """Initial number of agents."""
        return self.initial.n_agents

    # ------------------------------------------------------------------ building
    def replace(self, **overrides: Any) -> SwarmConfig:
        """A copy with ``overrides`` applied (nested dicts, dotted keys and shortcuts allowed).

        Raises
        ------
        TypeError
            For an unknown key (naming it).
        ValueError
            For an invalid value (naming the parameter).
        """
        return _apply(self, overrides)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain-dict form (``SwarmConfig.from_dict(c.to_dict()) == c``)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None = None, **kwargs: Any) -> SwarmConfig:
        """Build from a (nested) dictionary on top of the defaults (or ``preset=`` key)."""
        merged = dict(data or {})
        merged.update(kwargs)
        preset = merged.pop("preset", None)
        base = make_config(preset) if preset is not None else cls()
        return _apply(base, merged)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> SwarmConfig:
        """A registered configuration (see :data:`PRESETS`) with ``overrides`` applied."""
        return make_config(name, **overrides)


# --------------------------------------------------------------------------- cross-checks
def _check_plausible(cfg: SwarmConfig) -> None:
    """Every configured position, velocity, spread and rate within :data:`PLAUSIBLE`."""
    b = PLAUSIBLE

    def at_most(path: str, value: float, bound: float, unit: str) -> None:
        if abs(value) > bound:
            raise ValueError(f"{path} must be at most {bound:g} {unit} in magnitude, got {value}")

    for section in ("initial", "birth"):
        sec = getattr(cfg, section)
        for i, m in enumerate(sec.means):
            at_most(f"{section}.means[{i}]", max(abs(m[0]), abs(m[1])), b["length"], "m")
            at_most(f"{section}.means[{i}] velocity", max(abs(m[2]), abs(m[3])), b["speed"], "m/s")
        at_most(f"{section}.position_std", sec.position_std, b["length"], "m")
        at_most(f"{section}.velocity_std", sec.velocity_std, b["speed"], "m/s")
    at_most("birth.rate", cfg.birth.rate, b["rate"], "agents/step")
    sen = cfg.sensing
    for name in ("clutter_rate", "global_clutter_rate"):
        at_most(f"sensing.{name}", getattr(sen, name), b["rate"], "false alarms/scan")
    for name in ("noise_std", "global_noise_std", "sensing_range"):
        at_most(f"sensing.{name}", getattr(sen, name), b["length"], "m")
    at_most("observer.sigma_accel", cfg.observer.sigma_accel, b["accel"], "m/s^2")
    at_most("observer.birth_velocity_std", cfg.observer.birth_velocity_std, b["speed"], "m/s")
    fo = cfg.formation
    cx, cy = fo.center
    at_most("formation.center", max(abs(cx), abs(cy)), b["length"], "m")
    at_most("formation.scale", fo.scale, b["length"], "m")
    for i, m in enumerate(fo.means or ()):
        at_most(f"formation.means[{i}]", max(abs(m[0]), abs(m[1])), b["length"], "m")
        at_most(f"formation.means[{i}] velocity", max(abs(m[2]), abs(m[3])), b["speed"], "m/s")
    at_most("formation.position_var", fo.position_var, b["length"] ** 2, "m^2")
    at_most("formation.velocity_var", fo.velocity_var, b["speed"] ** 2, "m^2/s^2")
    at_most("formation.rotation_rate * scale", fo.rotation_rate * fo.scale, b["speed"], "m/s")
    for w in fo.weights or ():
        at_most("formation.weights", w, b["reward_weight"], "")
    gr = cfg.groups
    at_most("groups.cov_floor", gr.cov_floor, b["length"] ** 2, "m^2")
    if gr.assignment_var is not None:
        at_most("groups.assignment_var", gr.assignment_var, b["length"] ** 2, "m^2")
    if cfg.reward.component_var is not None:
        at_most("reward.component_var", cfg.reward.component_var, b["length"] ** 2, "m^2")
    at_most("max_steps * dynamics.dt", cfg.max_steps * cfg.dt, b["duration"], "s")


_ID_BYTES = 256
"""Per agent id: the simulator's arrays (states 32 B, alive, group, birth and death steps 25 B)
and, in the PettingZoo env, the name pool and its index (about 200 B)."""
_COMPONENT_BYTES = 168
"""One 4-D Gaussian component: weight 8 B, mean 32 B, covariance 128 B."""
_MEASUREMENT_BYTES = 64
"""One measurement of a scan: value 16 B, mask, sensor and source ids, unexplained weight."""
_PAIR_BYTES = 224
"""One (component, measurement) pair in the fused GM-PHD scan's buffers: the emitted
component (weight, mean, covariance index: 48 B) and its merge slot (weight, mean, covariance,
member index: 176 B)."""
_CENTRAL_COPIES = 8
"""Copies of the central intensity alive at once (prior, posterior, the scan's input and
output, the commander's filtered view, rendering)."""
_AGENT_COPIES = 4
"""Copies of the per-agent intensities alive at once (the batch, the alive rows, the scan's
input and output)."""


def _poisson_bound(mean: float) -> float:
    """A count that a Poisson (or binomial) count of mean ``mean`` essentially never exceeds."""
    return mean + 6.0 * math.sqrt(mean) + 8.0 if mean > 0 else 0.0


def expected_neighbours(cfg: SwarmConfig, n: float | None = None) -> float:
    """Expected agents within the sensing range ``r`` of an agent of a swarm of ``n`` (default
    ``initial.n_agents``): the largest of an even spread over the arena (``n pi r^2 / area``),
    the initial blobs (``n / K`` agents each, position std ``s``) and the formation
    (``n w_max / sum w`` agents around a target of position variance ``v``); for a Gaussian blob
    of variance ``s^2`` the fraction of its agents within ``r`` of one of them is
    ``1 - exp(-r^2 / (4 s^2))``. Used by the memory estimate and the simulator's warning."""
    if n is None:
        n = cfg.n_agents
    r2 = cfg.sensing.sensing_range**2
    x0, x1, y0, y1 = cfg.dynamics.arena
    even = n * math.pi * r2 / ((x1 - x0) * (y1 - y0))

    def blob(count: float, var: float) -> float:
        return count * (-math.expm1(-r2 / (4.0 * var)) if var > 0 else 1.0)

    fo = cfg.formation
    weights = fo.weights or (1.0,) * fo.n_targets
    initial = blob(n / cfg.n_groups, cfg.initial.position_std**2)
    formation = blob(n * max(weights) / sum(weights), fo.position_var)
    return max(even, initial, formation)


def estimate_memory(cfg: SwarmConfig, *, capacity: int | None = None) -> dict[str, float]:
    """Estimated working set of a simulator (and its envs) for ``cfg``, in bytes, by part.

    With ``C = cfg.max_agents`` agent ids (the capacity), the parts are

    * ``"agents"``: ``256 C`` (the simulator's per-id arrays and the PettingZoo name pool);
    * ``"central_observer"`` (central filter on): ``J = observer.max_components`` plus the
      birth components, ``M = p_d,global C + global_clutter_rate`` measurements per scan
      (plus 6 standard deviations): ``8 * 168 J + 64 M + 224 J M`` (intensity copies, the
      scan, and the worst case of the fused scan's pair buffers, every component within the
      gate of every measurement);
    * ``"per_agent_observers"`` (per-agent filters on): ``J_a =
      observer.per_agent_max_components``, ``M_a = p_d n_r + clutter_rate`` measurements per
      agent scan (plus 6 standard deviations) with ``n_r`` the neighbours within the sensing
      range ``r`` (at most ``C - 1``): the largest of an even spread over the arena
      (``C pi r^2 / area``), the initial blobs and the formation, where the swarm crowds
      (``C / K`` agents of position std ``s`` around a blob give
      ``(C / K) (1 - exp(-r^2 / 4 s^2))``):
      ``C (4 * 168 J_a + M_a (64 + 3 * 168)) + 224 (J_a + M_a) M_a`` (intensity copies, the
      scans, the measurement-driven birth components, one observer's pair buffers);
    * ``"total"``: their sum.

    ``capacity`` replaces ``C`` (what-if estimates). Not counted: the Python interpreter and
    compiled kernels (about 200 MB, independent of the configuration), the OSPA diagnostics of
    ``info`` (bounded by ``observer.ospa_max_points``) and a policy's own memory. The
    estimate bounds the arrays the simulator allocates for these sizes, except where the swarm
    crowds denser than its initial blobs and its formation (per-agent scans then see more
    neighbours than ``n_r``).
    """
    cap = float(cfg.max_agents if capacity is None else capacity)
    parts: dict[str, float] = {"agents": _ID_BYTES * cap}
    obs, sen = cfg.observer, cfg.sensing
    if obs.central:
        j = float(obs.max_components + (len(cfg.birth.means) if cfg.birth.active_rate else 0))
        m = _poisson_bound(sen.global_detection_prob * cap + sen.global_clutter_rate)
        parts["central_observer"] = (
            _CENTRAL_COPIES * _COMPONENT_BYTES * j + _MEASUREMENT_BYTES * m + _PAIR_BYTES * j * m
        )
    if obs.per_agent:
        ja = float(obs.per_agent_max_components)
        neighbours = min(max(cap - 1.0, 0.0), expected_neighbours(cfg, cap))
        ma = _poisson_bound(sen.detection_prob * neighbours + sen.clutter_rate)
        per_id = _AGENT_COPIES * _COMPONENT_BYTES * ja + ma * (
            _MEASUREMENT_BYTES + 3 * _COMPONENT_BYTES
        )
        parts["per_agent_observers"] = cap * per_id + _PAIR_BYTES * (ja + ma) * ma
    parts["total"] = float(sum(parts.values()))
    return parts


def _check_memory(cfg: SwarmConfig) -> None:
    """Raise :class:`~rfs_swarm_env.utils.memory.MemoryLimitError` naming the largest part."""
    parts = estimate_memory(cfg)
    total = parts["total"]
    if cfg.memory_limit_gb is None or total <= cfg.memory_limit_gb * 1e9:
        return
    limit = cfg.memory_limit_gb * 1e9
    cap = cfg.max_agents
    obs = cfg.observer
    biggest = max((k for k in parts if k != "total"), key=parts.__getitem__)
    share = f"{format_bytes(parts[biggest])} of it"
    initial = max(cfg.n_agents, 1)
    # the capacity drives it when the initial agents alone would fit
    if cap > initial and estimate_memory(cfg, capacity=initial)["total"] <= limit:
        biggest = "agents"
    if biggest == "agents":
        if cfg.capacity is None:
            what = (
                f"capacity {cap:,} agents (initial.n_agents + the births of max_steps = "
                f"{cfg.max_steps:,} steps x birth.rate = {cfg.birth.active_rate:g})"
            )
            fix = "lower max_steps or birth.rate, or set capacity"
        else:
            what = f"capacity {cap:,} agents"
            fix = "lower capacity"
    elif biggest == "central_observer":
        what = (
            f"the central GM-PHD observer (observer.max_components = {obs.max_components:,} "
            f"components against the global scans of up to {cap:,} agents and "
            f"sensing.global_clutter_rate = {cfg.sensing.global_clutter_rate:g}; {share})"
        )
        fix = "lower observer.max_components, initial.n_agents or the clutter rate"
    else:
        what = (
            f"the per-agent GM-PHD observers ({cap:,} observers x "
            f"observer.per_agent_max_components = {obs.per_agent_max_components:,} components, "
            f"sensing.sensing_range = {cfg.sensing.sensing_range:g} m; {share})"
        )
        fix = (
            "lower initial.n_agents, observer.per_agent_max_components, sensing.sensing_range "
            "or sensing.clutter_rate"
        )
    check_limit(
        total,
        cfg.memory_limit_gb,
        what,
        f"{fix}, or raise memory_limit_gb (None: no limit)",
    )


def _build_section(name: str, data: Mapping[str, Any]) -> Any:
    cls = _SECTIONS[name]
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise TypeError(
                f"unknown configuration key {name}.{key!s}; valid keys of {name}: {sorted(names)}"
            )
    return cls(**dict(data))


def _normalise(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Expand shortcuts and dotted keys into a nested dict ``{section: {key: value}}``."""
    top = {f.name for f in dataclasses.fields(SwarmConfig)}
    nested: dict[str, Any] = {}
    for raw_key, value in overrides.items():
        if not isinstance(raw_key, str):
            raise TypeError(f"configuration keys must be strings, got {raw_key!r}")
        is_section = raw_key in _SECTIONS and isinstance(value, (Mapping, _SECTIONS[raw_key]))
        key = raw_key if is_section else SHORTCUTS.get(raw_key, raw_key)
        if "." in key:
            section, _, sub = key.partition(".")
            if section not in _SECTIONS or "." in sub:
                raise TypeError(f"unknown configuration key {raw_key!r}")
            nested.setdefault(section, {})
            if not isinstance(nested[section], dict):
                raise TypeError(f"conflicting keys for section {section!r}")
            nested[section][sub] = value
        elif key in _SECTIONS:
            if isinstance(value, Mapping):
                nested.setdefault(key, {})
                if not isinstance(nested[key], dict):
                    raise TypeError(f"conflicting keys for section {key!r}")
                nested[key].update(value)
            else:
                nested[key] = value
        elif key in top:
            nested[key] = value
        else:
            raise TypeError(
                f"unknown configuration key {raw_key!r}; valid keys: {sorted(top)}, "
                f"shortcuts {sorted(SHORTCUTS)} or dotted 'section.key'"
            )
    return nested


def _circle_means(k: int, radius: float) -> tuple[tuple[float, ...], ...]:
    """``k`` component means evenly on a circle (first at 45 degrees), zero velocity."""
    angles = [math.pi / 4 + 2 * math.pi * i / k for i in range(k)]
    return tuple((radius * math.cos(a), radius * math.sin(a), 0.0, 0.0) for a in angles)


def _apply(base: SwarmConfig, overrides: Mapping[str, Any]) -> SwarmConfig:
    nested = _normalise(overrides)
    groups = nested.get("groups")
    initial = nested.get("initial")
    if (
        isinstance(groups, dict)
        and "n_groups" in groups
        and not (isinstance(initial, dict) and "means" in initial)
    ):
        k = groups["n_groups"]
        if isinstance(k, int) and not isinstance(k, bool) and k >= 1:
            if k != len(base.initial.means):
                # one initial component per group, on the circle of the current ones
                radius = max(math.hypot(m[0], m[1]) for m in base.initial.means) or 1.0
                nested.setdefault("initial", {})
                if isinstance(nested["initial"], dict):
                    nested["initial"]["means"] = _circle_means(k, radius)
    changes: dict[str, Any] = {}
    for key, value in nested.items():
        if key in _SECTIONS and isinstance(value, dict):
            current = getattr(base, key)
            names = {f.name for f in dataclasses.fields(current)}
            for sub in value:
                if sub not in names:
                    raise TypeError(
                        f"unknown configuration key {key}.{sub}; valid keys of "
                        f"{key}: {sorted(names)}"
                    )
            if isinstance(current, FormationConfig):
                changes[key] = current.replace(**value)  # re-derives the target count
            else:
                changes[key] = dataclasses.replace(current, **value)
        else:
            changes[key] = value
    return dataclasses.replace(base, **changes)


# --------------------------------------------------------------------------- presets
_CORNERS3 = (
    (3.0, 3.0, 2.0, 2.0),
    (-3.0, 3.0, -2.0, 2.0),
    (-3.0, -3.0, -2.0, -2.0),
    (3.0, -3.0, 2.0, -2.0),
)
_CORNERS15 = (
    (1.5, 1.5, 2.0, 2.0),
    (-1.5, 1.5, -2.0, 2.0),
    (-1.5, -1.5, -2.0, -2.0),
    (1.5, -1.5, 2.0, -2.0),
)


def _paper(divergence: str, targets: str, start: tuple[tuple[float, ...], ...]) -> dict[str, Any]:
    """The authors' MATLAB setup (MATH.md §7): open loop, no births/deaths, perfect truth."""
    return {
        "dynamics": {
            "dt": 0.008,
            "max_accel": 2.0e4,
            "max_speed": 1.0e3,
            "actuation_noise_std": 0.0,
            "arena": (-50.0, 50.0, -50.0, 50.0),
        },
        "initial": {
            "n_agents": 400,
            "means": start,
            "position_std": math.sqrt(0.5),
            "velocity_std": 0.0,
        },
        "birth": {"enabled": False},
        "survival": {"enabled": False},
        "observer": {"mode": "none"},
        # the authors assign agents to components once, at t = 0 (re-assigning every step mixes
        # agents of different velocities into one component and MPC then diverges)
        "groups": {"n_groups": 4, "reassign": False, "assignment_var": 0.25},
        "steering": {"mode": "mean"},
        "formation": {"preset": targets, "scale": 1.0, "position_var": 0.25},
        "reward": {
            "divergence": divergence,
            "scale": 600.0,
            # 600 * (L2 + Q / 600) = 600 L2 + Q: the quadratic term is not scaled by 600
            "quadratic_weight": 1.0 / 600.0,
            "control_cost": 8e-7,
            "weight_mode": "unit",
            "component_var": 0.25,
        },
        "max_steps": 50,
    }


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper_case1": _paper("l2", "square", _CORNERS3),
    "paper_case1_close": _paper("l2", "square", _CORNERS15),
    "paper_case2": _paper("l2_quadratic", "square", _CORNERS3),
    "paper_case3": _paper("l2_quadratic", "triangle", _CORNERS3),
    "paper_case4": _paper("l2_quadratic", "square_center", _CORNERS3),
    "per_agent": {"observer": {"mode": "per_agent"}},
    "ground_truth": {"observer": {"mode": "none"}},
    "mean_only": {"steering": {"mode": "mean"}},
    "no_birth_death": {"birth": {"enabled": False}, "survival": {"enabled": False}},
    "ring": {"formation": {"preset": "ring", "n_targets": 6, "scale": 4.0}},
    "rotating": {"formation": {"preset": "square", "scale": 3.0, "rotation_rate": 0.2}},
    "large_swarm": {
        "initial": {"n_agents": 1000, "position_std": 1.5},
        "birth": {"rate": 2.0},
        "observer": {"mode": "central", "max_components": 1500},
        "dynamics": {"arena": (-20.0, 20.0, -20.0, 20.0)},
        "formation": {"scale": 5.0},
    },
}
"""Registered configurations: override dictionaries applied to ``SwarmConfig()``."""


def register_preset(name: str, overrides: Mapping[str, Any], *, force: bool = False) -> None:
    """Register a configuration under ``name`` (validated now; ``force`` to overwrite)."""
    if not isinstance(name, str) or not name:
        raise TypeError("preset name must be a non-empty string")
    if name in PRESETS and not force:
        raise ValueError(f"preset {name!r} already exists (pass force=True to replace it)")
    _apply(SwarmConfig(), overrides)  # validate
    PRESETS[name] = dict(overrides)


def make_config(preset: str | None = "default", **overrides: Any) -> SwarmConfig:
    """The configuration ``preset`` (a key of :data:`PRESETS`) with ``overrides`` applied."""
    name = "default" if preset is None else preset
    try:
        base = PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}") from None
    cfg = _apply(SwarmConfig(), base)
    return _apply(cfg, overrides) if overrides else cfg
