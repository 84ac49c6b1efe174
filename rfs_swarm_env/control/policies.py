"""Policies with the stable-baselines3 calling convention over :class:`~rfs_swarm_env.RFSMPC`.

* :class:`RFSMPCPolicy`: the central RFS-MPC for the Gymnasium env (``RFSSwarm-v0``);
* :func:`env_defaults`: the MPC settings matching an environment's reward and dynamics;
* the plumbing the PettingZoo policies share (:class:`~rfs_swarm_env.DecentralizedRFSMPCPolicy`,
  :class:`~rfs_swarm_env.DensityGradientPolicy`): :func:`parallel_env_parts`,
  :func:`stack_agent_observations`, :func:`agent_actions` and their ``predict``
  (:class:`AgentPolicy`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig, MPCResult
from rfs_swarm_env.gm.divergence import REGISTRY
from rfs_swarm_env.swarm.reward import cost_mixtures
from rfs_swarm_env.swarm.steering import command_bounds, command_width, to_action, zero_action

__all__ = [
    "STEERING_HORIZON",
    "STEERING_KV_MIN",
    "AgentPolicy",
    "RFSMPCPolicy",
    "agent_actions",
    "env_defaults",
    "parallel_env_parts",
    "stack_agent_observations",
]


# --------------------------------------------------------------------------- env settings
STEERING_HORIZON = 10
"""Default horizon (steps) of :class:`RFSMPCPolicy` under covariance steering: the gains act on
the position spread through the velocities, which one step barely shows."""
STEERING_KV_MIN = 3.0
"""Default ``kv_min`` (1/s) of :class:`RFSMPCPolicy` under covariance steering: keeps the
stragglers' pull ``k_v^2 / 4 >= 2.25`` 1/s^2, which the MPC's model of the group cores does not
see (the floors tried are in ``docs/results/README.md``)."""


def env_defaults(config: Any, *, steering: bool = True) -> dict[str, Any]:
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
        spec = REGISTRY.get(getattr(reward, "divergence", None))
        if spec is not None:
            out["divergence"] = spec.name
        scale = float(getattr(reward, "scale", 1.0))
        out["cost_scale"] = scale
        # The env's reward is -scale * (L2 + weight * term): our attraction weight is unscaled.
        if spec is not None and spec.weight is not None:
            out["attraction_weight"] = scale * float(getattr(reward, spec.weight, 1.0))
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


# --------------------------------------------------------------------------- PettingZoo plumbing
def parallel_env_parts(env: Any) -> tuple[Any, Any, Any, Any]:
    """``(unwrapped env, observation_layout, config, possible_agents)`` of a PettingZoo
    :class:`~rfs_swarm_env.RFSSwarmParallelEnv` (``TypeError`` for anything else)."""
    base = getattr(env, "unwrapped", env)
    layout = getattr(base, "observation_layout", None)
    config = getattr(base, "config", None)
    names = getattr(base, "possible_agents", None)
    if layout is None or config is None or names is None or not hasattr(layout, "unpack"):
        raise TypeError("env must be an RFSSwarmParallelEnv (observation_layout, config)")
    return base, layout, config, names


def stack_agent_observations(
    observations: Mapping[str, np.ndarray], index: Mapping[str, int], env: Any
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The alive agents' names, pool indices ``(n,)`` and stacked observations ``(n, D)``.

    Observations of agents the env no longer lists in ``env.agents`` (reported dead this step)
    are dropped; an agent outside the name pool raises ``KeyError``.
    """
    names = list(observations)
    unknown = [a for a in names if a not in index]
    if unknown:
        raise KeyError(f"unknown agents {unknown[:10]}")
    alive = getattr(env, "agents", None)
    if alive:
        live = set(alive)
        names = [a for a in names if a in live]
    if not names:
        return [], np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    ids = np.array([index[a] for a in names], dtype=np.int64)
    obs = np.stack([np.asarray(observations[a], dtype=np.float64) for a in names])
    return names, ids, obs


def agent_actions(names: list[str], accel: np.ndarray, max_accel: float) -> dict[str, np.ndarray]:
    """``{agent: action (2,)}``: accelerations ``(n, 2)`` (m/s^2) scaled to ``[-1, 1]``."""
    act = np.clip(accel / max_accel, -1.0, 1.0).astype(np.float32)
    return dict(zip(names, act, strict=True))


class AgentPolicy:
    """The stable-baselines3 ``predict`` of a per-agent PettingZoo policy.

    A subclass sets ``_index`` (``{agent: pool index}``), ``_env`` (the unwrapped env) and
    ``max_accel`` (m/s^2), and defines ``reset()`` and ``controls(ids (n,), obs (n, D)) ->
    accelerations (n, 2)``.
    """

    _index: Mapping[str, int]
    _env: Any
    max_accel: float

    def reset(self) -> None:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def controls(self, ids: np.ndarray, obs: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def predict(
        self,
        observations: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[dict[str, np.ndarray], Any]:
        """``({agent: action (2,)}, state)`` for ``{agent: observation}``; state passed through.

        ``episode_start`` (truthy) calls :meth:`reset` first.

        Raises
        ------
        TypeError
            If ``observations`` is not a dict.
        ValueError
            If an observation contains NaN or inf or has the wrong shape.
        """
        if not isinstance(observations, Mapping):
            raise TypeError("observations must be a dict {agent: observation}")
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        names, ids, obs = stack_agent_observations(observations, self._index, self._env)
        if not names:
            return {}, state
        return agent_actions(names, self.controls(ids, obs), self.max_accel), state


# --------------------------------------------------------------------------- central policy
class RFSMPCPolicy:
    """RFS-MPC with the stable-baselines3 calling convention, for ``RFSSwarm-v0``.

    ``predict(observation)`` decodes the flat observation with the environment's
    ``observation_layout.decode`` (group statistics ``(K, 4)`` with agent counts as weights,
    desired formation, time), solves :class:`RFSMPC` and returns the first control scaled to
    the action box: ``clip(u_0 / max_accel, -1, 1)``, shape ``(K, w)``, float32, ``w`` the
    env's command width (2 for the mean-only command, 4 under covariance steering, where the
    gains ``k_p``, ``k_v`` are mapped to their action entries too). Batched observations
    ``(n_envs, obs_dim)`` give actions ``(n_envs, K, w)``, with one controller (and warm
    start) per environment.

    ``steer_covariance=False`` on a covariance-steering env is the **mean-only RFS-MPC** on
    that env: the MPC is set up as on the mean-only command (:func:`env_defaults` with
    ``steering=False``), plans the group accelerations only, and the gain entries of its
    action are those of ``k_p = k_v = 0`` (:func:`~rfs_swarm_env.swarm.steering.zero_action`).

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
        options = env_defaults(config, steering=mpc_options.get("steer_covariance") is not False)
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
        self._gains: np.ndarray | None = None  # (K, 2) action entries of k_p = k_v = 0
        if config is not None and command_width(config) == 4 and not cfg.steer_covariance:
            self._gains = zero_action(config)[:, 2:]  # the mean-only MPC on a steering env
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

    def action_for(self, observation: np.ndarray, index: int = 0) -> np.ndarray:
        """Action ``(K, w)`` float32 in ``[-1, 1]`` for one flat observation."""
        decoded = self.layout.decode(observation)
        f, g = cost_mixtures(
            decoded.groups,
            decoded.targets,
            component_var=self.component_var,
            weight_mode=self.weight_mode,
        )  # the env's reward mixtures (rfs_swarm_env.swarm.reward)
        res = self._controller(index).solve(f, g)
        while len(self.last_results) <= index:
            self.last_results.append(res)
        self.last_results[index] = res
        act = to_action(res.action, *self._bounds)  # the env's affine command map, inverted
        if self._gains is not None:
            act = np.concatenate([act, self._gains], axis=-1)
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
