"""Gymnasium environment: a commander steers a swarm toward a Gaussian-mixture formation."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from rfs_swarm_env.envs._common import (
    commander_command,
    commander_observations,
    commander_setup,
    scene,
    targets_option,
)
from rfs_swarm_env.render.renderer import SceneRendering
from rfs_swarm_env.swarm.batch import BATCH_INFO_KEYS, BatchSimulator
from rfs_swarm_env.swarm.batch_view import SwarmView
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.steering import zero_action

__all__ = ["RFSSwarmEnv"]


class RFSSwarmEnv(SceneRendering, gym.Env):
    """
    ## Description

    Swarm density control with Random Finite Sets (Doerr & Linares, "Control of Large Swarms
    via Random Finite Set Theory", ACC 2018). A swarm of planar double-integrator agents is split
    into ``K`` groups (the components of its intensity). A commander sends one acceleration per
    group; each agent applies the command of its group (assigned by Mahalanobis distance, the
    paper's rule). The goal is to make the swarm's intensity match a desired Gaussian-mixture
    formation. Agents are born (Poisson, from a Gaussian-mixture birth intensity) and die
    (survival probability ``p_s`` per step); the commander does not see the agents but the group
    statistics estimated by a GM-PHD filter on a noisy global sensor (missed detections,
    position noise, Poisson clutter). The env is the ``B = 1`` view of the batched commander
    task: it steps a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` of one swarm
    (``env.core``; the simulator of :class:`~rfs_swarm_env.envs.vector_env.RFSSwarmVectorEnv`),
    whose step computes the reward and the info, and reads row 0 of its arrays; so the env
    equals env ``b`` of a vector env reset with the same seed, bit for bit.
    ``env.simulator`` (:class:`~rfs_swarm_env.swarm.batch_view.SwarmView`) shows the swarm with
    the read-only attributes of a :class:`~rfs_swarm_env.SwarmSimulator` (``states (C, 4)``,
    ``alive``, ``groups``, ``alive_ids()``, ``group_truth``, ``group_estimate``,
    ``central_intensity``, ...), for controllers and baselines.

    The default ``RFSSwarm-v0`` (``SwarmConfig()``): 100 agents in 4 groups starting around
    ``(+-6, +-6)`` m (std 1 m) in a ``[-10, 10]^2`` m arena with reflecting walls; ``dt = 0.1`` s,
    ``|a| <= 2`` m/s^2 per axis, speed <= 3 m/s, actuation noise 0.05 m/s^2; births 0.2 per step
    from four blobs at ``(0, +-8), (+-8, 0)``, survival 0.998 per step; global sensor
    ``p_d = 0.95``, noise 0.1 m, 5 clutter returns per scan; central GM-PHD observer; 4 targets
    at ``(+-2, +-2)`` m (variance 0.25 m^2); reward with the L2 + soft-min divergence on
    positions; 200 steps (20 s).

    ## Action Space

    With covariance steering (``steering.mode = "mean_covariance"``, the default):
    ``Box(-1, 1, (K, 4), float32)``, per group ``(a_x, a_y, a_p, a_v)``, mapped affinely onto
    the command ``(u_x, u_y, k_p, k_v)`` (:mod:`rfs_swarm_env.swarm.steering`):

    | entry | command | range | unit |
    | --- | --- | --- | --- |
    | ``a_x, a_y`` | group acceleration ``u = a max_accel`` | ``[-max_accel, max_accel]`` | m/s^2 |
    | ``a_p`` | position gain ``k_p = (a_p + 1) / 2 kp_max`` | ``[0, steering.kp_max]`` | 1/s^2 |
    | ``a_v`` | velocity gain ``k_v = (a_v + 1) / 2 kv_max`` | ``[0, steering.kv_max]`` | 1/s |

    Each agent of the group applies ``u + k_p (phat - p) + k_v (vhat - v)`` around the group
    mean ``(phat, vhat)`` the commander estimates (the observation's group mean), clipped to
    ``max_accel``; stragglers farther than ``steering.join_radius`` get the extra position gain
    ``k_v^2 / 4``. Zero control (``u = 0``, ``K = 0``: no acceleration at all) is the action
    ``(0, 0, -1, -1)`` per group: ``env.unwrapped.zero_action()``.

    With ``steering.mode = "mean"`` (the paper presets, ``RFSSwarmMeanOnly-v0``):
    ``Box(-1, 1, (K, 2), float32)``, the acceleration of each group in units of
    ``config.max_accel``; zero control is the zero action.

    Values outside ``[-1, 1]`` are clipped. An action of shape ``(K, w)``, or flat with
    ``K w`` entries (the form of learners that flatten a ``Box``), read group by group
    (row-major: ``(a_x, a_y, a_p, a_v)`` of group 0 first), is accepted; any other shape and NaN
    / inf raise ``ValueError``, a non-real dtype (complex, string, non-numeric object)
    ``TypeError``.

    ## Observation Space

    ``Box(low, high, (15 K + 15 T + 1,), float32)`` with finite bounds: the commander's group
    statistics (weights = estimated agent counts, means, covariance Cholesky factors), the
    targets (weights, means, Cholesky factors) and the time. Layout
    (:class:`rfs_swarm_env.ObservationLayout`, ``env.unwrapped.observation_layout``;
    decode with ``layout.decode(obs)``):

    | entries | content |
    | --- | --- |
    | ``[0, K)`` | group weights (agents) |
    | ``[K, 5K)`` | group means ``[p_x, p_y, v_x, v_y]`` (m, m/s) |
    | ``[5K, 15K)`` | group covariance Cholesky factors, lower triangle row by row |
    | ``[15K, 15K+T)`` | target weights |
    | ``[15K+T, 15K+5T)`` | target means |
    | ``[15K+5T, 15K+15T)`` | target covariance Cholesky factors |
    | ``15K+15T`` | time (s) |

    ## Rewards

    With ``f`` the true group mixture (weights = agent counts; ``reward.source="estimate"`` uses
    the observer's) and ``g`` the formation (weights rescaled to the number of alive agents):

    ``r_k = -c_D * D(f_k, g_k) - R * sum_j ||u_j||^2``

    where ``D`` is ``reward.divergence``: ``"l2"`` ``<f,f> - 2<f,g> + <g,g>``,
    ``"cauchy_schwarz"`` ``-ln(<f,g> / sqrt(<f,f><g,g>))``, ``"l2_quadratic"`` (the paper's
    modified L2) or ``"l2_softmin"`` (default: L2 plus ``-w sum_i w_i ln sum_j v_j N(m_i; n_j,
    P_i + S_j)``), with ``<f,g> = sum_ij w_i v_j N(m_i; n_j, P_i + S_j)``; ``c_D =
    reward.scale``, ``R = reward.control_cost``, ``u_j`` in m/s^2. ``info`` carries
    ``divergence_truth``, ``divergence_estimate``, ``n_alive``, ``births``, ``deaths``,
    ``born_ids``, ``dead_ids`` (tuples of ints), ``births_dropped``, ``expected_count``,
    ``control_cost``, ``ospa`` (observer vs
    truth, cut-off ``observer.ospa_cutoff`` m, order ``observer.ospa_order``; computed every
    ``observer.diagnostics_every`` steps on at most ``observer.ospa_max_points`` points, see
    :class:`~rfs_swarm_env.swarm.config.ObserverConfig`), ``ospa_agents``, ``ospa_step`` (the step
    the OSPA values were computed at), ``time``.

    ## Starting State

    ``n_agents`` agents split evenly over ``K`` Gaussian blobs (``config.initial``); each agent
    joins the group of smallest Mahalanobis distance. ``reset(options=...)`` accepts
    ``"targets"`` (Formation, GaussianMixture, ``(T', 2)`` positions with ``T' <= T``, preset
    name or dict), ``"initial_states"`` (``(n, 4)`` or ``(n, 2)``), ``"initial_swarm"`` (a
    K-component GaussianMixture) and ``"n_agents"``.

    ## Episode End

    Termination: the swarm is extinct (no agent alive). Truncation: after ``config.max_steps``
    steps (the episode length: ``gym.make("RFSSwarm-v0", max_steps=50)`` runs 50 steps and also
    sizes the observed time and the agent capacity). The env truncates itself, so the
    registered ids have no ``TimeLimit`` (``spec.max_episode_steps`` is ``None``); passing
    ``max_episode_steps`` to ``gym.make`` adds one, which can only end episodes earlier.

    ## Seeding

    ``reset(seed=s)`` seeds the swarm's own random stream (the batched simulator's
    xoshiro256**, as env ``b`` of ``RFSSwarmVectorEnv.reset(seed=[..., s, ...])``, or env 0 of
    ``reset(seed=s)``): equal seeds give bit-identical rollouts. ``reset()`` without a seed
    draws the stream's seed from ``np_random`` (seeded by the last ``reset(seed)``), so the
    unseeded resets that follow a seeded one are reproducible too.

    ## Arguments

    ``gymnasium.make("RFSSwarm-v0", render_mode=None, preset=None, config=None, **overrides)``:
    ``config`` a :class:`~rfs_swarm_env.SwarmConfig` or nested dict; ``preset`` a name of
    :data:`rfs_swarm_env.swarm.config.PRESETS` (``"paper_case2"``, ``"per_agent"``, ...);
    ``overrides`` any key of :meth:`SwarmConfig.replace` (``n_agents=50``,
    ``observer="per_agent"``, ``sensing={"detection_prob": 0.8}``, ...). Unknown keys raise
    ``TypeError``, invalid values ``ValueError``. ``render_mode`` in ``{"human", "rgb_array"}``;
    ``render_width`` / ``render_height`` (pixels) and ``show_heatmap``.

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 30}

    def __init__(
        self,
        config: SwarmConfig | dict[str, Any] | None = None,
        *,
        preset: str | None = None,
        render_mode: str | None = None,
        render_width: int = 640,
        render_height: int = 640,
        show_heatmap: bool = False,
        **overrides: Any,
    ) -> None:
        cfg, self.observation_layout, self.observation_space, self.action_space = commander_setup(
            self, config, preset, overrides, render_mode, render_width, render_height, show_heatmap
        )
        self.core = BatchSimulator(cfg, 1)
        self.simulator = SwarmView(self.core)
        self._last_divergence: float | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset; ``seed`` gives bit-identical trajectories (the seed of the swarm's stream;
        without one it is drawn from :attr:`np_random`); ``options`` see the class doc."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**63))
        options = targets_option(options, self.config, self.observation_layout.n_targets)
        info = self.core.reset([seed], None, options)
        return self._observation(), self._info(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one group command ``action (K, w)`` in ``[-1, 1]`` (``w`` = 4 or 2).

        A flat action of ``K w`` entries is read row-major (group by group); any other shape or
        NaN / inf raises ``ValueError``, a non-real dtype (e.g. complex) ``TypeError``.
        """
        command = commander_command(action, self.config, self.action_space.shape, "action")
        reward, terminated, info = self.core.step(**{k: v[None] for k, v in command.items()})
        obs, info = self._observation(), self._info(info)
        if self.render_mode == "human":
            self.render()
        term = bool(terminated[0])
        truncated = not term and self.simulator.step_count >= self.config.max_steps
        return obs, float(reward[0]), term, truncated, info

    def zero_action(self) -> np.ndarray:
        """The action of zero control (no acceleration, zero gains): ``action_space.shape``."""
        return zero_action(self.config)

    def _observation(self) -> np.ndarray:
        return commander_observations(self.observation_layout, self.core)[0]

    def _info(self, info: dict[str, np.ndarray]) -> dict[str, Any]:
        """The batch of one's ``info`` (:data:`~rfs_swarm_env.swarm.batch.BATCH_INFO_KEYS`,
        ``(1,)`` arrays) as Python scalars, with the step's ``born_ids`` and ``dead_ids`` as
        tuples of ints (vector envs stack infos)."""
        out: dict[str, Any] = {key: info[key][0].item() for key in BATCH_INFO_KEYS}
        out["born_ids"] = tuple(np.flatnonzero(self.core.born_mask()[0]).tolist())
        out["dead_ids"] = tuple(np.flatnonzero(self.core.dead_mask()[0]).tolist())
        self._last_divergence = out["divergence"]
        return out

    # ------------------------------------------------------------------ rendering
    def scene(self) -> Any:
        """The current frame's :class:`rfs_swarm_env.render.scene.Scene`."""
        sim = self.simulator
        sim.require_reset("render()")
        return scene(
            sim,
            bounds=self._view,
            groups=sim.group_estimate,
            estimate=sim.central_intensity,
            divergence=self._last_divergence,
            caption=f"observer={self.config.observer.mode}",
        )

    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an ``(H, W, 3)`` uint8 frame; ``"human"``: draw the window."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'Set render_mode at initialization, e.g. gym.make("RFSSwarm-v0", '
                'render_mode="rgb_array")'
            )
            return None
        self.simulator.require_reset("render()")
        return self._draw()
