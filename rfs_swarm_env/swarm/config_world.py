"""Configuration sections of the swarm's world: dynamics, initial swarm, birth, survival,
sensing and the observers (part of :class:`rfs_swarm_env.swarm.config.SwarmConfig`).

Each section is a frozen dataclass that validates itself on construction and raises a
:class:`ValueError` (bad value) or :class:`TypeError` (bad type) naming the parameter, e.g.
``sensing.detection_prob`` (:mod:`rfs_swarm_env.utils.validation`). Units: metres (m), seconds
(s), control steps; rates are per control step unless stated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from rfs_swarm_env.gm.divergence import REGISTRY
from rfs_swarm_env.swarm.shapes import FIXED_TARGET_COUNTS, SHAPES
from rfs_swarm_env.utils.validation import Section, boolean, choice, integer, points, real_number

__all__ = [
    "DIVERGENCE_NAMES",
    "FIXED_TARGET_COUNTS",
    "FORMATION_PRESETS",
    "OBSERVER_MODES",
    "PLAUSIBLE",
    "BirthConfig",
    "DynamicsConfig",
    "InitialSwarmConfig",
    "ObserverConfig",
    "SensingConfig",
    "SurvivalConfig",
]

ObserverMode = Literal["none", "central", "per_agent", "both"]
OBSERVER_MODES = ("none", "central", "per_agent", "both")
DIVERGENCE_NAMES = tuple(REGISTRY)
"""The registered divergences (:data:`rfs_swarm_env.gm.divergence.REGISTRY`)."""
FORMATION_PRESETS = (*SHAPES, "custom")
"""``formation.preset`` names: the registered shapes (:mod:`rfs_swarm_env.swarm.shapes`)."""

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


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class DynamicsConfig(Section, section="dynamics"):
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
        self._check("dt", real_number, lo=0.0, lo_open=True, hi=b["time"])
        for name, unit in (("max_accel", "accel"), ("max_speed", "speed")):
            self._check(name, real_number, lo=0.0, lo_open=True, hi=b[unit])
        self._check("actuation_noise_std", real_number, lo=0.0, hi=b["accel"])
        try:
            arena = tuple(
                real_number("dynamics.arena", v, lo=-b["length"], hi=b["length"])
                for v in self.arena
            )
        except TypeError:
            raise TypeError("dynamics.arena must be (x_min, x_max, y_min, y_max)") from None
        if len(arena) != 4 or not (arena[0] < arena[1] and arena[2] < arena[3]):
            raise ValueError(
                f"dynamics.arena must be (x_min, x_max, y_min, y_max) with min < max, got {arena}"
            )
        self._set("arena", arena)
        choice("dynamics.boundary", self.boundary, ("reflect", "clip"))


@dataclass(frozen=True)
class InitialSwarmConfig(Section, section="initial"):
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
        self._check("n_agents", integer, lo=0)
        means = points("initial.means", self.means, (2, 4))
        self._set("means", tuple(m if len(m) == 4 else (*m, 0.0, 0.0) for m in means))
        self._check("position_std", real_number, lo=0.0)
        self._check("velocity_std", real_number, lo=0.0)


@dataclass(frozen=True)
class BirthConfig(Section, section="birth"):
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
        self._check("enabled", boolean)
        self._check("rate", real_number, lo=0.0)
        means = points("birth.means", self.means, (2, 4))
        if not means:
            raise ValueError("birth.means must contain at least one component")
        self._set("means", tuple(m if len(m) == 4 else (*m, 0.0, 0.0) for m in means))
        self._check("position_std", real_number, lo=0.0, lo_open=True)
        self._check("velocity_std", real_number, lo=0.0, lo_open=True)

    @property
    def active_rate(self) -> float:
        """Birth rate actually used: ``rate`` if enabled, else 0 (agents/step)."""
        return self.rate if self.enabled else 0.0


@dataclass(frozen=True)
class SurvivalConfig(Section, section="survival"):
    """Independent deaths: each alive agent survives a step with probability ``survival_prob``."""

    enabled: bool = True
    survival_prob: float = 0.998  # per step

    def __post_init__(self) -> None:
        self._check("enabled", boolean)
        self._check("survival_prob", real_number, lo=0.0, hi=1.0)

    @property
    def active_prob(self) -> float:
        """Survival probability actually used: ``survival_prob`` if enabled, else 1."""
        return self.survival_prob if self.enabled else 1.0


@dataclass(frozen=True)
class SensingConfig(Section, section="sensing"):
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
        self._check(
            ("detection_prob", "global_detection_prob"),
            real_number,
            lo=0.0,
            hi=1.0,
        )
        self._check(
            ("noise_std", "global_noise_std", "sensing_range"),
            real_number,
            lo=0.0,
            lo_open=True,
        )
        self._check(("clutter_rate", "global_clutter_rate"), real_number, lo=0.0)


@dataclass(frozen=True)
class ObserverConfig(Section, section="observer"):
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
        choice("observer.mode", self.mode, OBSERVER_MODES)
        self._check("sigma_accel", real_number, lo=0.0, lo_open=True)
        self._check("adaptive_birth_rate", real_number, lo=0.0)
        self._check("birth_velocity_std", real_number, lo=0.0, lo_open=True)
        thresholds = ("birth_threshold", "prune_threshold", "merge_threshold")
        self._check(thresholds, real_number, lo=0.0)
        self._check(("max_components", "per_agent_max_components"), integer, lo=1)
        self._check("extract_threshold", real_number, lo=0.0)
        self._check("ospa_cutoff", real_number, lo=0.0, lo_open=True)
        self._check("ospa_order", real_number, lo=1.0)
        self._check(("ospa_observers", "diagnostics_every"), integer, lo=0)
        self._check("ospa_max_points", integer, lo=1)

    @property
    def central(self) -> bool:
        """Whether the central (global-sensor) filter runs."""
        return self.mode in ("central", "both")

    @property
    def per_agent(self) -> bool:
        """Whether the per-agent filters run."""
        return self.mode in ("per_agent", "both")
