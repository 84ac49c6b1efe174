"""Configuration sections of the commander's task: groups, steering, formation and reward
(part of :class:`rfs_swarm_env.swarm.config.SwarmConfig`; see :mod:`.config_world`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from rfs_swarm_env.swarm.config_world import DIVERGENCE_NAMES, FORMATION_PRESETS, PLAUSIBLE
from rfs_swarm_env.swarm.shapes import FIXED_TARGET_COUNTS
from rfs_swarm_env.utils.validation import Section, boolean, choice, integer, points, real_number

__all__ = ["FormationConfig", "GroupConfig", "RewardConfig", "SteeringConfig"]


@dataclass(frozen=True)
class GroupConfig(Section, section="groups"):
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
        self._check("n_groups", integer, lo=1)
        self._check("reassign", boolean)
        choice("groups.rule", self.rule, ("likelihood", "mahalanobis"))
        if self.assignment_var is not None:
            self._check("assignment_var", real_number, lo=0.0, lo_open=True)
        self._check("cov_floor", real_number, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class SteeringConfig(Section, section="steering"):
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
        choice("steering.mode", self.mode, ("mean_covariance", "mean"))
        self._check("kp_max", real_number, lo=0.0, lo_open=True)
        self._check("kv_max", real_number, lo=0.0, lo_open=True)
        self._check("join_radius", real_number, lo=0.0, lo_open=True, allow_inf=True)
        self._check("join_sigmas", real_number, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class FormationConfig(Section, section="formation"):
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
        choice("formation.preset", self.preset, FORMATION_PRESETS)
        self._check("scale", real_number, lo=0.0)
        center = points("formation.center", (self.center,), (2,))[0]
        self._set("center", center)
        derived = FIXED_TARGET_COUNTS.get(self.preset)
        if self.means is not None:
            if self.preset != "custom":
                raise ValueError(
                    f"formation.means is only used by formation.preset 'custom', got preset "
                    f"{self.preset!r} (set preset='custom' or drop the means)"
                )
            means = points("formation.means", self.means, (2, 4))
            if not means:
                raise ValueError("formation.means must contain at least one target")
            self._set("means", tuple(m if len(m) == 4 else (*m, 0.0, 0.0) for m in means))
            derived = len(means)
        elif self.preset == "custom":
            raise ValueError("formation.means is required when formation.preset is 'custom'")
        if self.n_targets is None:
            self._set("n_targets", 4 if derived is None else derived)
        else:
            n = integer("formation.n_targets", self.n_targets, lo=1)
            if derived is not None and n != derived:
                source = "formation.means" if self.preset == "custom" else "the shape"
                raise ValueError(
                    f"formation.n_targets = {n}, but preset {self.preset!r} has {derived} "
                    f"targets (fixed by {source}); n_targets is a choice only for 'ring', "
                    "'line' and 'random': omit it or change the preset"
                )
            self._set("n_targets", n)
        if self.weights is not None:
            w = tuple(real_number("formation.weights", v, lo=0.0) for v in self.weights)
            if not any(v > 0 for v in w):
                raise ValueError("formation.weights must contain a positive weight")
            if len(w) != self.n_targets:
                raise ValueError(
                    f"formation.weights has {len(w)} entries but the formation has "
                    f"{self.n_targets} targets"
                )
            self._set("weights", w)
        self._check("position_var", real_number, lo=0.0, lo_open=True)
        self._check("velocity_var", real_number, lo=0.0, lo_open=True)
        self._check("rotation_rate", real_number)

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
class RewardConfig(Section, section="reward"):
    """Reward ``r = -scale * D(f, g) - control_cost * sum_k ||u_k||^2``.

    Attributes
    ----------
    divergence : str
        A name of :data:`rfs_swarm_env.gm.divergence.REGISTRY` (``"l2"``, ``"cauchy_schwarz"``,
        ``"l2_quadratic"``, ``"l2_softmin"``, ...): D (MATH.md §3).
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
        ``"unit"``: weight 1 per existing group (expected count >= 1/2) and the targets' own
        weights (the paper); see :func:`rfs_swarm_env.swarm.reward.cost_mixtures`.
    component_var : float or None
        If set, every group and target position covariance in the cost is
        ``component_var * I`` (the authors use 0.25 m^2), the position-velocity blocks zero,
        velocity blocks unchanged.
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
        choice("reward.divergence", self.divergence, DIVERGENCE_NAMES)
        choice("reward.dims", self.dims, ("position", "state"))
        hi = PLAUSIBLE["reward_weight"]
        self._check(
            ("scale", "quadratic_weight", "attraction_weight", "control_cost"),
            real_number,
            lo=0.0,
            hi=hi,
        )
        choice("reward.weight_mode", self.weight_mode, ("counts", "unit"))
        if self.component_var is not None:
            self._check("component_var", real_number, lo=0.0, lo_open=True)
        choice("reward.source", self.source, ("truth", "estimate"))
        self._check("extinction_divergence", real_number, lo=0.0, hi=hi)
