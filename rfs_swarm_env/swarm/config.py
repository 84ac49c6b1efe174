"""Typed, frozen, validated configuration of the swarm simulator and its environments.

A :class:`SwarmConfig` nests one small dataclass per concern, each with its defaults
(:mod:`.config_world`: dynamics, initial swarm, birth, survival, sensing, observer;
:mod:`.config_task`: groups, steering, formation, reward; all re-exported here); each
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
from typing import Any, TypeVar

from rfs_swarm_env.swarm.config_task import (
    FormationConfig,
    GroupConfig,
    RewardConfig,
    SteeringConfig,
)
from rfs_swarm_env.swarm.config_world import (
    PLAUSIBLE,
    BirthConfig,
    DynamicsConfig,
    InitialSwarmConfig,
    ObserverConfig,
    SensingConfig,
    SurvivalConfig,
)
from rfs_swarm_env.swarm.footprint import check_memory, estimate_memory, expected_neighbours
from rfs_swarm_env.swarm.presets import PRESETS
from rfs_swarm_env.utils.attributes import ReadOnly
from rfs_swarm_env.utils.memory import DEFAULT_LIMIT_GB
from rfs_swarm_env.utils.validation import Section, integer, real_number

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

_T = TypeVar("_T")


class _Shortcut(ReadOnly[_T]):
    """Read-only attribute of a :class:`SwarmConfig`: the field its name stands for in
    :data:`SHORTCUTS` (``config.dt`` is ``config.dynamics.dt``, the key ``replace(dt=...)``
    sets)."""

    def __set_name__(self, owner: type, name: str) -> None:
        super().__set_name__(owner, name)
        self.section, _, self.key = SHORTCUTS[name].partition(".")

    def read(self, config: SwarmConfig) -> _T:
        return getattr(getattr(config, self.section), self.key)


@dataclass(frozen=True)
class SwarmConfig(Section):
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
                self._set(name, _build_section(name, value))
            elif not isinstance(value, cls):
                raise TypeError(
                    f"{name} must be a {cls.__name__} or a dict, got {type(value).__name__}"
                )
        self._set("max_steps", integer("max_steps", self.max_steps, lo=1))
        n, k = self.initial.n_agents, self.groups.n_groups
        if k > max(n, 1):
            raise ValueError(f"groups.n_groups = {k} exceeds initial.n_agents = {n}")
        if len(self.initial.means) != k:
            raise ValueError(
                f"initial.means has {len(self.initial.means)} rows but groups.n_groups = {k}; "
                "give one initial component per group"
            )
        if self.capacity is not None:
            cap = integer("capacity", self.capacity, lo=1)
            if cap < n:
                raise ValueError(f"capacity = {cap} is smaller than initial.n_agents = {n}")
            self._set("capacity", cap)
        if self.memory_limit_gb is not None:
            limit = real_number("memory_limit_gb", self.memory_limit_gb, lo=0.0, lo_open=True)
            self._set("memory_limit_gb", limit)
        _check_plausible(self)
        if self.observer.central and self.observer.max_components < k:
            raise ValueError(
                f"observer.max_components = {self.observer.max_components} is smaller than "
                f"groups.n_groups = {k}: the central GM-PHD filter starts with one component "
                "per group; raise observer.max_components (or use observer.mode 'none' or "
                "'per_agent')"
            )
        check_memory(self)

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

    dt = _Shortcut[float]("Control step, s.")
    max_accel = _Shortcut[float]("Per-axis acceleration bound, m/s^2.")
    n_groups = _Shortcut[int]("K.")
    n_agents = _Shortcut[int]("Initial number of agents.")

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
