"""Native Gymnasium vector env: ``B`` commander envs in one batched simulator step."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from rfs_swarm_env.envs._common import (
    as_step_count,
    commander_command,
    commander_observations,
    commander_setup,
    scene,
    targets_option,
)
from rfs_swarm_env.swarm.batch import BatchSimulator
from rfs_swarm_env.swarm.batch_view import SwarmView
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.steering import zero_action

__all__ = ["RFSSwarmVectorEnv"]


class RFSSwarmVectorEnv(gym.vector.VectorEnv):
    """
    ## Description

    ``num_envs`` independent copies of :class:`~rfs_swarm_env.envs.gymnasium_env.RFSSwarmEnv`
    (the commander task) stepped together by one
    :class:`~rfs_swarm_env.swarm.batch.BatchSimulator`: one step of all swarms is one batched
    pass, with no Python loop over envs. ``gymnasium.make_vec("RFSSwarm-v0", num_envs=B)``
    returns it for every registered id (``vectorization_mode="sync"`` gives Gymnasium's
    ``SyncVectorEnv`` over single envs instead).

    Each env follows the single env's dynamics, observation, reward and episode end; its
    random numbers come from its own stream (xoshiro256**, seeded by ``reset(seed=...)``), so
    an env's trajectory depends only on its seed and its actions. The single env is this
    simulator's batch of one: env ``b`` reset with seed ``s`` is, bit for bit, the single env
    reset with ``seed=s`` under the same actions (until the vector env's autoreset).

    ## Spaces

    ``single_observation_space`` / ``single_action_space``: those of the single env
    (``Box(low, high, (15 K + 15 T + 1,), float32)`` and ``Box(-1, 1, (K, w), float32)``,
    ``w = 4`` under covariance steering, 2 mean-only); ``observation_space`` /
    ``action_space``: the batched ``(B, ...)`` boxes. An action batch ``(B, K, w)``, or
    ``(B, K w)`` flat per env, is accepted; any other shape and NaN / inf raise
    ``ValueError``.

    ## Autoreset

    ``metadata["autoreset_mode"]`` is ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): the
    step after an env terminated or truncated resets it (its action is ignored) and returns
    its first observation with reward 0 and ``terminated = truncated = False``.
    ``reset(seed=[...], options={"reset_mask": mask})`` resets only the envs of ``mask``;
    ``seed`` is None, an int (env ``i`` gets ``seed + i``) or a list of ``B`` ints / None.

    ## Info

    Gymnasium's vector convention: for each key an array of shape ``(B,)`` and a ``"_key"``
    bool mask (every env reports every key at every step): ``divergence``,
    ``divergence_truth``, ``divergence_estimate``, ``control_cost``, ``n_alive``,
    ``births``, ``deaths``, ``births_dropped``, ``expected_count``, ``ospa``,
    ``ospa_agents``, ``ospa_step``, ``time``, ``step``
    (:data:`~rfs_swarm_env.swarm.batch.BATCH_INFO_KEYS`): the single env's info without its
    variable-length ``born_ids`` / ``dead_ids`` (``env.sim.born_mask()`` and
    ``env.sim.dead_mask()``, bool ``(B, C)``, give them).

    ## Arguments

    ``gymnasium.make_vec(env_id, num_envs=B, render_mode=None, **kwargs)`` with every keyword
    of ``gymnasium.make`` (``preset``, ``config``, any override of
    :meth:`~rfs_swarm_env.SwarmConfig.replace`, ``render_width``, ``render_height``,
    ``show_heatmap``, ``max_episode_steps``: a time limit that, as ``gym.make``'s
    ``TimeLimit``, can only end episodes earlier than ``max_steps``) plus ``render_envs`` (the
    env indices :meth:`render` draws, default all). ``render_mode`` ``"rgb_array"``:
    :meth:`render` returns a tuple of frames, :meth:`render_env` one env's frame.

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 30,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int,
        config: SwarmConfig | dict[str, Any] | None = None,
        *,
        preset: str | None = None,
        render_mode: str | None = None,
        render_width: int = 640,
        render_height: int = 640,
        show_heatmap: bool = False,
        render_envs: Sequence[int] | None = None,
        max_episode_steps: int | None = None,
        **overrides: Any,
    ) -> None:
        self._renderer: Any = None  # first: close() must work if construction fails
        cfg, lay, self.single_observation_space, self.single_action_space = commander_setup(
            self, config, preset, overrides, render_mode, render_width, render_height, show_heatmap
        )
        self.observation_layout = lay
        self.sim = BatchSimulator(cfg, num_envs)
        self.num_envs = self.sim.n_swarms
        self._render_envs = _indices(render_envs, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.max_episode_steps = cfg.max_steps
        if max_episode_steps is not None:  # gym.make's TimeLimit: it can only end earlier
            limit = as_step_count(max_episode_steps, "max_episode_steps")
            self.max_episode_steps = min(cfg.max_steps, limit)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._divergence = np.zeros(self.num_envs)
        self._started = False

    # ------------------------------------------------------------------ vector API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all envs, or those of ``options["reset_mask"]`` (bool, shape (B,)).

        ``seed``: None, an int (env ``i`` gets ``seed + i``) or a list of ``B`` ints / None.
        The other ``options`` are the single env's (``"targets"``, ``"initial_states"``,
        ``"initial_swarm"``, ``"n_agents"``), applied to every env that is reset.
        """
        info, rows = batch_reset(
            self.sim, seed, options, self._started, self.observation_layout.n_targets
        )
        self._started = True
        self._autoreset[rows] = False
        self._divergence = np.where(rows, info["divergence"], self._divergence)
        return self._observation(), _vector_info(info, rows)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env with ``actions (B, K, w)`` in ``[-1, 1]`` (NEXT_STEP autoreset)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        command = commander_command(actions, self.config, self.action_space.shape, "actions")
        reward, terminated, info = self.sim.step(**command)
        truncated = ~terminated & (self.sim.step_count >= self.max_episode_steps)
        auto = self._autoreset.copy()
        if auto.any():  # NEXT_STEP: the envs that ended last step start again instead
            info = next_step_reset(self.sim, auto, info)
            reward = np.where(auto, 0.0, reward)
            terminated = terminated & ~auto
            truncated = truncated & ~auto
        self._autoreset = terminated | truncated
        self._divergence = info["divergence"]
        every = np.ones(self.num_envs, dtype=bool)
        return self._observation(), reward, terminated, truncated, _vector_info(info, every)

    def zero_action(self) -> np.ndarray:
        """The action batch of zero control: ``action_space.shape``, float32."""
        return np.broadcast_to(zero_action(self.config), self.action_space.shape).copy()

    def _observation(self) -> np.ndarray:
        return commander_observations(self.observation_layout, self.sim)

    # ------------------------------------------------------------------ rendering
    def render(self) -> tuple[np.ndarray, ...] | None:
        """``"rgb_array"``: a tuple of ``(H, W, 3)`` uint8 frames, one per env of
        ``render_envs`` (default all)."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode; pass render_mode='rgb_array'")
            return None
        return tuple(self.render_env(b) for b in self._render_envs)

    def render_env(self, index: int) -> np.ndarray:
        """Env ``index``'s current frame, ``(H, W, 3)`` uint8."""
        from rfs_swarm_env.render.renderer import SwarmRenderer

        if not self._started:
            raise RuntimeError("call reset() before render()")
        b = _indices([index], self.num_envs)[0]
        if self._renderer is None:
            w, h = self._render_size
            self._renderer = SwarmRenderer(
                "rgb_array", w, h, fps=self.metadata["render_fps"], show_heatmap=self._show_heatmap
            )
        view = SwarmView(self.sim, b)
        frame = scene(
            view,
            bounds=self._view,
            groups=view.group_estimate,
            estimate=view.central_intensity,
            divergence=float(self._divergence[b]),
            caption=f"env {b} of {self.num_envs}, observer={self.config.observer.mode}",
        )
        return self._renderer.render(frame)

    def close_extras(self, **kwargs: Any) -> None:
        """Close the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --------------------------------------------------------------------------- helpers
def _indices(values: Sequence[int] | None, n: int) -> list[int]:
    """Env indices in ``[0, n)`` (default all); ``ValueError`` / ``TypeError`` otherwise."""
    if values is None:
        return list(range(n))
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"env indices must be ints, got {v!r}")
        if not 0 <= v < n:
            raise ValueError(f"env index {v} is outside [0, {n})")
        out.append(int(v))
    return out


def reset_arguments(
    seed: int | Sequence[int | None] | None,
    options: dict[str, Any] | None,
    n: int,
    started: bool,
) -> tuple[dict[str, Any], np.ndarray | None, np.ndarray, list[Any]]:
    """A batched env's ``reset`` arguments checked: ``(options without "reset_mask", mask or
    None, the rows reset (bool (n,)), one seed per env)``.

    ``seed``: Gymnasium's convention (None, ``seed + i`` for an int, or one entry per env); the
    first reset (``started`` False) must reset every env, and an env without a seed then
    starts from fresh entropy.
    """
    options = dict(options or {})
    mask = options.pop("reset_mask", None)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (n,):
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({n},), got "
                f"{mask.dtype} {mask.shape}"
            )
        if not started and not mask.all():
            raise ValueError("the first reset must reset every env (no reset_mask)")
    seeds = seed_list(seed, n)
    if not started:
        seeds = [s if s is not None else np.random.SeedSequence() for s in seeds]
    rows = np.ones(n, dtype=bool) if mask is None else mask
    return options, mask, rows, seeds


def seed_list(seed: int | Sequence[int | None] | None, n: int) -> list[Any]:
    """One seed per env of a vector env's ``reset(seed)``, Gymnasium's convention: None (every
    env None), an int ``s`` (env ``i`` gets ``s + i``) or a sequence of ``n`` entries
    (``TypeError`` / ``ValueError`` otherwise)."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(n)]
    if isinstance(seed, (str, bytes)) or not isinstance(seed, Sequence | np.ndarray):
        raise TypeError(f"seed must be None, an int or a list of {n} ints, got {seed!r}")
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must have one entry per env ({n}), got {len(seeds)}")
    return seeds


def batch_reset(
    sim: BatchSimulator,
    seed: int | Sequence[int | None] | None,
    options: dict[str, Any] | None,
    started: bool,
    slots: int,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Reset ``sim`` for a batched env's ``reset(seed=seed, options=options)``
    (:func:`reset_arguments`; ``options["targets"]`` of at most ``slots`` targets, see
    :func:`~rfs_swarm_env.envs._common.targets_option`).

    Returns the simulator's reset info (``(B,)`` arrays) and the rows reset, bool ``(B,)``.
    """
    options, mask, rows, seeds = reset_arguments(seed, options, sim.n_swarms, started)
    options = targets_option(options, sim.config, slots)
    return sim.reset(seeds, mask, options), rows


def next_step_reset(
    sim: BatchSimulator, auto: np.ndarray, info: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """``AutoresetMode.NEXT_STEP``: reset the swarms of ``auto`` (bool ``(B,)``, the episodes
    that ended in the previous step; each continues its own random stream) and return the
    step's ``info`` with their rows taken from the reset's."""
    reset_info = sim.reset(None, auto)
    return {k: np.where(auto, reset_info[k], v) for k, v in info.items()}


def _vector_info(info: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, Any]:
    """Gymnasium's vector info: each key's array and its ``"_key"`` mask ``rows``."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        out[key] = np.asarray(value)
        out[f"_{key}"] = rows.copy()
    return out
