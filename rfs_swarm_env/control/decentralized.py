"""Decentralized RFS-MPC: every agent solves the MPC on its own estimate of the swarm.

For the PettingZoo env (:class:`rfs_swarm_env.RFSSwarmParallelEnv`). Each agent
``a`` keeps a *belief* of the ``K`` group statistics ``(W_k, mu_k, Sigma_k)`` and, at every
step, with nothing but its own observation:

1. **Predict** its belief: each group mean moves under the control the agent computed for it
   at the previous step, ``mu_k <- A mu_k + B u_k`` (MATH.md §5; covariances held); at the
   first step (or for a newborn) the belief is the common prior, the configured initial swarm
   (``config.initial``: ``n_agents / K`` agents around each initial mean).
2. **Group its intensity the paper's way**: the observed components of its own GM-PHD
   intensity plus a unit component at its own state are each assigned to the group of
   smallest Mahalanobis distance of the belief (position block, groups of weight >= 0.5),

   .. math::  k^*(m) = \\arg\\min_k (m - \\mu_k)^T \\Sigma_k^{-1} (m - \\mu_k),

   and moment-matched per group (weight = expected agents, mean, covariance including the
   spread of the means, plus ``groups.cov_floor``). A group that receives weight ``>= 0.5``
   replaces its belief; the others keep the prediction (groups out of sensing range).
3. **Solve the MPC** of :mod:`rfs_swarm_env.control.mpc` on its ``K`` belief components and the
   formation, with the same cost as :class:`rfs_swarm_env.RFSMPCPolicy` (settings derived
   from the env's reward and dynamics, target weights rescaled to the belief's mass in
   ``"counts"`` mode).
4. **Apply the control of the component it belongs to**: the group of smallest Mahalanobis
   distance of its own position (``membership="mahalanobis"``, the paper's rule) or the group
   in its observation (``membership="observed"``).

Batching: all agents' problems have the same shape (``K`` components, ``T`` targets, horizon
``H``), so the ``n`` problems of a step are **one batch** of the MPC's builder and solver
(:mod:`rfs_swarm_env.control.mpc_problem`, :mod:`rfs_swarm_env.control.mpc_solver`; the
central :class:`RFSMPC` solves a batch of one): one L-BFGS-B call on the stacked controls
``(n, H, K, 2)`` minimises the sum of the agents' objectives (separable, so its minimiser is
every agent's own minimiser), with the exact adjoint gradient and each agent's preconditioner
(diagonal, as the acceleration bounds need). Per step: ``n`` MPC problems (one per agent), one
optimiser call (:attr:`DecentralizedRFSMPCPolicy.last_stats`). An agent whose stacked solution
is worse than its initial guess (warm start) keeps the initial guess.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig
from rfs_swarm_env.control.mpc_solver import clip_controls, solve_batch
from rfs_swarm_env.control.policies import (
    AgentPolicy,
    env_defaults,
    parallel_env_parts,
)
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.groups import assign_groups, group_components, present
from rfs_swarm_env.swarm.reward import cost_mixtures

__all__ = ["DecentralizedRFSMPCPolicy", "batched_objective"]


def batched_objective(
    mpc: RFSMPC,
    controls: np.ndarray,
    weights: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    t_weights: np.ndarray,
    t_means: np.ndarray,
    t_covs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Objectives ``J_a`` and gradients ``dJ_a/du_a`` of ``n`` MPC problems at once.

    Parameters
    ----------
    mpc : RFSMPC
        Supplies the settings (horizon ``H``, divergence, weights, dynamics).
    controls : array, shape (n, H, K, 2)
    weights, means, covs : arrays, shapes (n, K), (n, K, 4), (n, K, 4, 4)
        Each agent's components.
    t_weights, t_means, t_covs : arrays, shapes (n, T), (n, T, 4), (n, T, 4, 4)
        Each agent's targets.

    Returns
    -------
    values : array, shape (n,)
        Equal to ``mpc.objective(controls[a], components_a, targets_a)``.
    grads : array, shape (n, H, K, 2)
    """
    prob = mpc.prepare_batch((weights, means, covs), (t_weights, t_means, t_covs))
    u = np.ascontiguousarray(controls, dtype=np.float64)
    if u.shape != prob.shape:
        raise ValueError(f"controls must have shape {prob.shape}, got {u.shape}")
    _, values, grad = prob.evaluate(u, True)
    return values, grad


class DecentralizedRFSMPCPolicy(AgentPolicy):
    """Decentralized RFS-MPC with the stable-baselines3 calling convention (dict in, dict out).

    ``predict(observations)`` takes ``{agent: observation}`` of the PettingZoo env and returns
    ``({agent: action (2,) float32 in [-1, 1]}, state)`` (see the module doc for the steps).
    Observations of agents that are not in ``env.agents`` any more (an agent reported once with
    ``terminations[a] = True``) are ignored, so the whole observation dict of ``env.step`` can
    be passed.
    The policy keeps each agent's belief and warm start between calls (one call per env step);
    ``reset()`` (or ``episode_start=True``) forgets them.

    Parameters
    ----------
    env
        A :class:`~rfs_swarm_env.RFSSwarmParallelEnv` (wrappers allowed:
        ``env.unwrapped``); its ``observation_layout``, ``config`` and ``possible_agents`` are
        read.
    membership : {"mahalanobis", "observed"}
        How an agent picks the component whose control it applies.
    **mpc_options
        :class:`~rfs_swarm_env.MPCConfig` fields (override the env-derived defaults), plus
        ``component_var`` and ``weight_mode`` as in :class:`~rfs_swarm_env.RFSMPCPolicy`.
        ``propagate_covariance`` is not supported (the covariances are held over the horizon).

    Attributes
    ----------
    last_stats : dict
        Of the last call: ``problems`` (MPC problems solved = agents), ``optimizer_calls`` (1),
        ``iterations``, ``evaluations``, ``solve_time`` (s), ``kept_initial`` (agents whose
        initial guess was kept).
    """

    def __init__(self, env: Any, *, membership: str = "mahalanobis", **mpc_options: Any) -> None:
        base, layout, config, names = parallel_env_parts(env)
        if membership not in ("mahalanobis", "observed"):
            raise ValueError(f"membership must be 'mahalanobis' or 'observed', got {membership!r}")
        self.layout = layout
        self._env = base
        self.env_config = config
        self.membership = membership
        reward = config.reward
        self.component_var = mpc_options.pop("component_var", reward.component_var)
        self.weight_mode = mpc_options.pop("weight_mode", reward.weight_mode)
        if self.weight_mode not in ("counts", "unit"):
            raise ValueError(f"weight_mode must be 'counts' or 'unit', got {self.weight_mode!r}")
        options = env_defaults(config, steering=False)  # per-agent accelerations
        options.update(mpc_options)
        self.config = MPCConfig(**options)
        for held in ("propagate_covariance", "steer_covariance"):
            if getattr(self.config, held):
                raise ValueError(f"{held} is not supported by the decentralized policy")
        if self.config.max_accel is None:
            raise ValueError("max_accel (m/s^2) is needed to scale actions to [-1, 1]")
        self.max_accel = float(self.config.max_accel)
        self.mpc = RFSMPC(self.config)
        self._index = {a: i for i, a in enumerate(names)}
        cap, k, h = len(names), config.n_groups, self.config.horizon
        ini = config.initial
        self._prior_w = np.full(k, max(ini.n_agents, 1) / k)
        self._prior_m = np.asarray(ini.means, dtype=np.float64)
        var = [max(ini.position_std**2, 1e-6)] * 2 + [max(ini.velocity_std**2, 1e-6)] * 2
        self._prior_P = np.broadcast_to(
            np.diag(var) + config.groups.cov_floor * np.eye(4), (k, 4, 4)
        )
        self._belief_w = np.zeros((cap, k))
        self._belief_m = np.zeros((cap, k, 4))
        self._belief_P = np.zeros((cap, k, 4, 4))
        self._controls = np.zeros((cap, h, k, 2))
        self._known = np.zeros(cap, dtype=bool)
        self._own_cov = config.groups.cov_floor * np.eye(4)
        self.last_stats: dict[str, Any] = {}

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every belief and warm start (start of an episode)."""
        self._known[:] = False
        self._controls[:] = 0.0

    def beliefs(self, agent: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Agent's current belief of the groups: weights (K,), means (K, 4), covs (K, 4, 4)."""
        i = self._index[agent]
        if not self._known[i]:
            raise KeyError(f"no belief for {agent!r} yet")
        return self._belief_w[i].copy(), self._belief_m[i].copy(), self._belief_P[i].copy()

    # ------------------------------------------------------------------ predict (AgentPolicy)
    def controls(self, ids: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Accelerations ``(n, 2)`` (m/s^2) of agents ``ids`` (pool indices) from ``obs (n, D)``."""
        est, tgt, x, g, _ = self.layout.unpack(obs)
        cfg = self.env_config
        n, k = ids.size, cfg.n_groups
        A, B = self.mpc.A, self.mpc.B

        # 1. belief prediction (dead reckoning under the agent's own last controls) or prior
        known = self._known[ids]
        bm = np.where(
            known[:, None, None],
            self._belief_m[ids] @ A.T + self._controls[ids, 0] @ B.T,
            self._prior_m[None],
        )
        bP = np.where(known[:, None, None, None], self._belief_P[ids], self._prior_P[None])
        bw = np.where(known[:, None], self._belief_w[ids], self._prior_w[None])

        # 2. own intensity (+ itself) grouped the paper's way
        w = np.concatenate([np.ones((n, 1)), est.weights], axis=1)
        m = np.concatenate([x[:, None, :], est.means], axis=1)
        P = np.concatenate([np.broadcast_to(self._own_cov, (n, 1, 4, 4)), est.covs], axis=1)
        obs_groups = group_components(w, m, P, bm, bP, present(bw), floor=cfg.groups.cov_floor)
        seen = present(obs_groups.weights)
        bw = np.where(seen, obs_groups.weights, bw)
        bm = np.where(seen[..., None], obs_groups.means, bm)
        bP = np.where(seen[..., None, None], obs_groups.covs, bP)

        # 3. one stacked solve of the n problems
        f, gt = cost_mixtures(
            GaussianMixture(bw, bm, bP, validate=False),
            GaussianMixture(tgt.weights, tgt.means, tgt.covs, validate=False),
            component_var=self.component_var,
            weight_mode=self.weight_mode,
        )  # the env's reward mixtures (rfs_swarm_env.swarm.reward)
        h = self.config.horizon
        u0 = (
            np.where(
                known[:, None, None, None],
                np.concatenate([self._controls[ids, 1:], self._controls[ids, -1:]], axis=1),
                0.0,
            )
            if self.config.warm_start
            else np.zeros((n, h, k, 2))
        )
        sol = self._solve(
            (f.weights, f.means, f.covs),
            (gt.weights, gt.means, gt.covs),
            clip_controls(u0, self.config),
        )

        # 4. membership and the applied control
        own = assign_groups(x[:, None, :2], bm, bP, eligible=present(bw), rule="mahalanobis")[:, 0]
        if self.membership == "observed":
            own = np.where(g >= 0, g, own)
        self._belief_w[ids], self._belief_m[ids], self._belief_P[ids] = bw, bm, bP
        self._controls[ids] = sol
        self._known[ids] = True
        return sol[np.arange(n), 0, own]

    def _solve(
        self, components: tuple[np.ndarray, ...], targets: tuple[np.ndarray, ...], u0: np.ndarray
    ) -> np.ndarray:
        """The ``n`` agents' problems in one optimiser call; controls ``(n, H, K, 2)``."""
        t0 = time.perf_counter()
        prob = self.mpc.prepare_batch(components, targets)
        sol = solve_batch(prob, np.ascontiguousarray(u0), self.config, self.mpc.response_gram)
        self.last_stats = {
            "problems": prob.shape[0],
            "optimizer_calls": 1,
            "iterations": sol.iterations,
            "evaluations": sol.evaluations,
            "solve_time": time.perf_counter() - t0,
            "kept_initial": int(np.sum(~sol.improved)),
            "initial_objective": sol.initial_total,
            "message": sol.message,
        }
        return sol.controls
