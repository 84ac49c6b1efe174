"""What every adapter of the simulator shares: config resolution, option checks, layouts, scene.

The Gymnasium env (:mod:`~rfs_swarm_env.envs.gymnasium_env`), the PettingZoo env
(:mod:`~rfs_swarm_env.envs.pettingzoo_env`) and any further adapter (a batched vector env, the
RLlib wrapper) build on these, so an adapter only adds its own spaces and step bookkeeping.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rfs_swarm_env.envs.agent_observation import AgentObservationLayout
from rfs_swarm_env.envs.observation import ObservationLayout
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig, make_config
from rfs_swarm_env.swarm.formation import as_formation, make_formation
from rfs_swarm_env.swarm.steering import command_from_action, command_width
from rfs_swarm_env.utils.validation import real_array

__all__ = [
    "MultiAgentStep",
    "agent_layout",
    "as_action_repeat",
    "as_step_count",
    "check_near_misses",
    "check_render_mode",
    "commander_command",
    "commander_layout",
    "commander_observations",
    "commander_setup",
    "commander_spaces",
    "n_targets",
    "render_fps",
    "repeat_step",
    "resolve_config",
    "scene",
    "set_render_options",
    "targets_option",
    "view_bounds",
]


MultiAgentStep = tuple[
    dict[str, np.ndarray],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]
"""A multi-agent ``step``: ``(observations, rewards, terminations, truncations, infos)``, each
a dict by agent name (PettingZoo's parallel API, RLlib's ``MultiAgentEnv``)."""


def resolve_config(
    config: SwarmConfig | Mapping[str, Any] | None,
    preset: str | None,
    overrides: Mapping[str, Any],
) -> SwarmConfig:
    """The :class:`SwarmConfig` of an adapter's ``config``, ``preset`` and ``**overrides``.

    ``config``: a SwarmConfig (then no ``preset``), a nested dict (``preset`` its base) or None
    (the ``preset``, default the default configuration); ``overrides`` any key of
    :meth:`SwarmConfig.replace`.
    """
    if config is None:
        cfg = make_config(preset)
    elif isinstance(config, SwarmConfig):
        if preset is not None:
            raise ValueError("give either config or preset, not both")
        cfg = config
    elif isinstance(config, Mapping):
        cfg = SwarmConfig.from_dict(dict(config), **({"preset": preset} if preset else {}))
    else:
        raise TypeError(f"config must be a SwarmConfig or dict, got {type(config).__name__}")
    if overrides:
        cfg = cfg.replace(**overrides)
    return cfg


def check_render_mode(render_mode: str | None, modes: Sequence[str]) -> None:
    """``ValueError`` unless ``render_mode`` is None or one of ``modes``."""
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {list(modes)} or None, got {render_mode!r}")


def set_render_options(
    env: Any, render_mode: str | None, width: int, height: int, show_heatmap: bool
) -> None:
    """Check ``render_mode`` against ``env.metadata["render_modes"]`` (:func:`check_render_mode`)
    and store the settings that :class:`~rfs_swarm_env.render.renderer.SceneRendering` reads:
    ``env.render_mode``, ``env._render_size = (width, height)`` (px), ``env._show_heatmap``."""
    check_render_mode(render_mode, env.metadata["render_modes"])
    env.render_mode = render_mode
    env._render_size = (int(width), int(height))
    env._show_heatmap = bool(show_heatmap)


def n_targets(cfg: SwarmConfig) -> int:
    """Number of targets of the configured formation (the observation's target slots)."""
    # the generator only fixes the positions of a "random" formation, not their number
    return make_formation(cfg.formation, np.random.default_rng(0)).n_targets


def _layout_sizes(cfg: SwarmConfig, capacity: int) -> dict[str, Any]:
    """The keywords every observation layout of ``cfg`` shares: groups, target slots and the
    bounds (arena, speed, weights up to ``capacity`` agents, time up to the episode's end)."""
    return {
        "n_groups": cfg.n_groups,
        "n_targets": n_targets(cfg),
        "arena": cfg.dynamics.arena,
        "max_speed": cfg.dynamics.max_speed,
        "max_weight": float(max(capacity, 1)),
        "t_max": cfg.max_steps * cfg.dt,
    }


def commander_layout(cfg: SwarmConfig, capacity: int) -> ObservationLayout:
    """The commander's observation layout (groups, targets, time) of ``cfg``: the Gymnasium
    env's observation and the PettingZoo env's global state."""
    return ObservationLayout(**_layout_sizes(cfg, capacity))


def commander_spaces(cfg: SwarmConfig) -> tuple[ObservationLayout, spaces.Box, spaces.Box]:
    """The commander task's observation layout (capacity ``cfg.max_agents``) and one env's
    observation and action spaces: ``Box(low, high, (15 K + 15 T + 1,))`` and
    ``Box(-1, 1, (K, w))`` (``w``: :func:`~rfs_swarm_env.swarm.steering.command_width`), float32.
    """
    lay = commander_layout(cfg, cfg.max_agents)
    observation = spaces.Box(lay.low, lay.high, dtype=np.float32)
    action = spaces.Box(-1.0, 1.0, shape=(cfg.n_groups, command_width(cfg)), dtype=np.float32)
    return lay, observation, action


def commander_setup(
    env: Any,
    config: SwarmConfig | Mapping[str, Any] | None,
    preset: str | None,
    overrides: Mapping[str, Any],
    render_mode: str | None,
    width: int,
    height: int,
    show_heatmap: bool,
) -> tuple[SwarmConfig, ObservationLayout, spaces.Box, spaces.Box]:
    """What a commander env (the Gymnasium env and its vector env) sets up from its keywords.

    The config (:func:`resolve_config`), the render settings (:func:`set_render_options`),
    ``env.config``, ``env.metadata["render_fps"]`` (:func:`render_fps`) and the rendered region
    ``env._view`` (:func:`view_bounds`). Returns the config and :func:`commander_spaces` (the
    layout, one env's observation space, one env's action space).
    """
    cfg = resolve_config(config, preset, overrides)
    set_render_options(env, render_mode, width, height, show_heatmap)
    env.config = cfg
    env.metadata = {**env.metadata, "render_fps": render_fps(cfg)}
    env._view = view_bounds(cfg)
    return (cfg, *commander_spaces(cfg))


def commander_command(
    action: Any, cfg: SwarmConfig, shape: tuple[int, ...], name: str
) -> dict[str, np.ndarray]:
    """The simulator's ``step`` keyword of a commander action: ``{"group_command": ...}``
    (``w = 4``, covariance steering) or ``{"group_accel": ...}`` (``w = 2``).

    ``action`` of ``shape`` ``(..., K, w)`` in ``[-1, 1]`` (clipped), or ``(..., K w)``, each
    command flat row-major; any other shape and NaN / inf raise ``ValueError`` naming ``name``,
    a non-real dtype ``TypeError``.
    """
    a = real_array(name, action)
    if a.shape != shape:
        if a.shape == shape[:-2] + (shape[-2] * shape[-1],):
            a = a.reshape(shape)
        else:
            raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} {'contain' if name.endswith('s') else 'contains'} NaN or inf")
    command = command_from_action(a, cfg)  # clips to [-1, 1] first
    return {"group_command" if shape[-1] == 4 else "group_accel": command}


def commander_observations(layout: ObservationLayout, sim: Any) -> np.ndarray:
    """The commander's observation of every swarm of a
    :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` ``sim``, ``(B, size)`` float32: its
    group statistics, the reward-weighted targets and the time, encoded by ``layout`` (the
    Gymnasium env's row 0 of its batch of one, the vector env's every row)."""
    return layout.encode(sim.group_estimate, sim.reward_targets(), sim.time)


def render_fps(cfg: SwarmConfig) -> int:
    """The frame rate of the rendered envs: real time where possible (``dt = 0.1`` s ->
    10 fps), in ``[1, 30]``."""
    return int(min(30, max(1, round(1 / cfg.dt))))


def agent_layout(cfg: SwarmConfig, n_components: int, capacity: int) -> AgentObservationLayout:
    """The per-agent observation layout of ``cfg`` (the PettingZoo env's and the batched
    multi-agent env's), with ``n_components`` observed PHD components."""
    return AgentObservationLayout(n_components=int(n_components), **_layout_sizes(cfg, capacity))


def targets_option(options: dict[str, Any] | None, cfg: SwarmConfig, slots: int) -> Any:
    """``options`` with ``"targets"`` as a Formation of at most ``slots`` targets.

    ``ValueError`` when the new formation has more targets than the observation has slots.
    """
    if options is None or options.get("targets") is None:
        return options
    tgt = as_formation(options["targets"], config=cfg.formation)
    if tgt.n_targets > slots:
        raise ValueError(
            f"options['targets'] has {tgt.n_targets} targets but the observation has "
            f"{slots} target slots"
        )
    return {**options, "targets": tgt}


def scene(
    sim: Any,
    *,
    bounds: tuple[float, float, float, float],
    groups: GaussianMixture,
    estimate: GaussianMixture | None,
    divergence: float | None,
    caption: str,
) -> Any:
    """The current frame's :class:`rfs_swarm_env.render.scene.Scene` of simulator ``sim``.

    ``groups`` (K, 4) and ``estimate`` (an intensity, zero-weight slots dropped) are drawn as
    their position marginals, with the alive agents and the reward's targets.
    """
    from rfs_swarm_env.render.scene import Scene

    sim.require_reset("render()")
    ids = sim.alive_ids()
    if estimate is not None:
        keep = estimate.weights > 0
        estimate = GaussianMixture(
            estimate.weights[keep], estimate.means[keep], estimate.covs[keep], validate=False
        ).marginal((0, 1))
    return Scene(
        bounds=bounds,
        agent_positions=sim.states[ids, :2],
        agent_groups=sim.groups[ids],
        n_groups=sim.n_groups,
        targets=sim.reward_targets().marginal((0, 1)),
        estimate=estimate,
        groups=groups.marginal((0, 1)),
        time=sim.time,
        divergence=divergence,
        caption=caption,
    )


def known_options(options: Mapping[str, Any] | None, known: Sequence[str]) -> dict[str, Any] | None:
    """The entries of ``options`` that are ``known`` reset options (None without options),
    after :func:`check_near_misses`: the multi-agent adapters' rule for PettingZoo's ``options``."""
    if not options:
        return None
    check_near_misses(options, known)
    return {k: v for k, v in options.items() if k in known}


def check_near_misses(options: Mapping[str, Any], known: Sequence[str]) -> None:
    """Raise for a key of ``options`` that looks like a misspelt one of ``known``.

    PettingZoo's API leaves ``options`` to the environment and its own API tests pass arbitrary
    keys (``{"options": 1}``), so unknown keys are ignored, silently; a key within a typo of one
    of ``known`` (``"target"``, ``"n_agent"``) is a mistake and raises ``ValueError``. (The
    simulator, and so the Gymnasium env, raises for every unknown key.)
    """
    for key in options:
        if key in known or not isinstance(key, str):
            continue
        close = difflib.get_close_matches(key, known, n=1, cutoff=0.8)
        if close:
            raise ValueError(
                f"unknown reset option {key!r}; did you mean {close[0]!r}? "
                f"(reset options: {list(known)})"
            )


def as_action_repeat(value: Any, name: str = "action_repeat") -> int:
    """``value`` as a number of env steps per decision (:func:`as_step_count`)."""
    return as_step_count(value, name)


def as_step_count(value: Any, name: str) -> int:
    """``value`` as a number of env steps: an int >= 1 (an integral float is taken;
    ``TypeError`` / ``ValueError`` naming ``name`` otherwise)."""
    if isinstance(value, bool) or int(value) != value:
        raise TypeError(f"{name} must be an int, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


def repeat_step(env: gym.Env, action: Any, repeat: int) -> tuple[Any, float, bool, bool, dict]:
    """Hold ``action`` for up to ``repeat`` steps of ``env``, stopping at the episode's end.

    Returns the last step's ``(obs, terminated, truncated, info)`` around the summed reward
    ``R = sum_i r_i`` (as ``float``): ``(obs, R, terminated, truncated, info)``.
    """
    total = 0.0
    for _ in range(repeat):
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if terminated or truncated:
            break
    return obs, total, terminated, truncated, info


def view_bounds(cfg: SwarmConfig) -> tuple[float, float, float, float]:
    """The rendered region: the arena, or a square around the initial swarm and the formation
    when those occupy a small part of it (the paper's cases: +-6.6 m inside a +-50 m arena)."""
    x0, x1, y0, y1 = cfg.dynamics.arena
    targets = make_formation(cfg.formation, np.random.default_rng(0)).at(0.0)
    pts = [np.asarray(targets.means)[:, :2]]
    if cfg.initial.means is not None:
        pts.append(np.asarray(cfg.initial.means, dtype=np.float64)[:, :2])
    extent = float(np.abs(np.concatenate(pts)).max()) + 3.0 * cfg.initial.position_std + 1.5
    if 2 * extent >= min(x1 - x0, y1 - y0):
        return cfg.dynamics.arena
    return (-extent, extent, -extent, extent)
