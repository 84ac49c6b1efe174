"""Decentralized density-gradient policy: every agent descends its own divergence gradient.

For the PettingZoo env (:class:`rfs_swarm_env.RFSSwarmParallelEnv`). Each agent
``a`` at state ``x_a = (p_a, v_a)`` builds its own picture of the swarm from its own GM-PHD
observer and moves down the gradient, with respect to its own position, of the divergence
between that picture and the formation (MATH.md §3, §4). No group statistics, no optimiser,
no memory between steps: a closed-form feedback law, all agents in one batched evaluation.

**The agent's swarm intensity.** Its own GM-PHD intensity (the neighbours it has detected,
``w_k, m_k, P_k``; it does not detect itself) plus itself as a unit component of small
position covariance ``s I`` (``own_var``, the kernel width of its own component):

.. math::  \\hat f_a = \\mathcal N(p_a, s I) + \\sum_k w_k \\mathcal N(m_k, P_k).

**The formation it compares with.** The formation's targets ``(v_j, n_j, S_j)``, weights
rescaled as the team reward's ``"counts"`` mode does, to the expected number of agents
``\\bar N`` (``mass``): ``"expected"`` (default) uses the expected swarm size at the current
time under the configured birth and death model, ``E[N_k] = N_0 s^k + b (1 - s^k)/(1 - s)``
(``s`` = survival probability per step, ``b`` = births per step, ``k`` = step; every agent
knows the swarm's nominal model, not its current size); ``"local"`` uses the mass of
``\\hat f_a`` (as the env's local reward term does):

.. math::  g_a = \\sum_j \\tilde v_j \\mathcal N(n_j, S_j),\\qquad
           \\tilde v_j = \\bar N \\, v_j / \\textstyle\\sum_l v_l .

**The divergence it descends** (position marginals, as the reward): L2 plus the soft-min
attraction with weight ``alpha`` (``attraction_weight``), i.e.
:func:`rfs_swarm_env.gm.divergence.l2_softmin`,

.. math::  D_a(p_a) = \\langle \\hat f_a, \\hat f_a\\rangle - 2\\langle \\hat f_a, g_a\\rangle
           + \\langle g_a, g_a\\rangle
           - \\alpha \\sum_i \\hat w_i \\ln \\sum_j \\tilde v_j
             \\mathcal N(\\hat m_i; n_j, \\hat P_i + S_j).

Its gradient with respect to the agent's own position (the own component's mean,
``Gradient.means`` of :func:`~rfs_swarm_env.gm.divergence.l2_softmin`) is

.. math::  \\nabla_{p_a} D_a = \\underbrace{-2 \\sum_k w_k \\mathcal N(p_a; m_k, C_k)
           C_k^{-1}(p_a - m_k)}_{\\text{repulsion from the neighbours}}
           + \\underbrace{2 \\sum_j \\tilde v_j \\phi_j C_j^{-1}(p_a - n_j)}_{\\text{attraction
           to the formation}}
           + \\underbrace{\\alpha \\sum_j r_j C_j^{-1}(p_a - n_j)}_{\\text{soft-min}}

with ``C_k = s I + P_k``, ``C_j = s I + S_j``, ``phi_j = N(p_a; n_j, C_j)`` and the soft-min
responsibilities ``r_j = v_j phi_j / sum_l v_l phi_l``. The self term ``<f, f>`` is the
repulsion that spreads the agents over a target (an agent is pushed away from where its
neighbours' density already exceeds the formation's), the cross term ``-2<f, g>`` the
attraction; both vanish far from any agent or target, where the soft-min term (a pull toward
the nearest target, linear in the distance) brings far agents in. In words: each agent moves
toward where the formation's density exceeds its neighbours' (both smoothed by its own
kernel); at a fixed point the smoothed densities agree.

**The control law** (a damped gradient flow with a saturated speed): a reference velocity
down the gradient, at most ``v_max``, tracked with gain ``k_v``, the acceleration clipped to
``max_accel`` in norm (direction kept):

.. math::  v^{ref}_a = -v_{max} \\frac{\\nabla_{p_a} D_a}
           {\\sqrt{\\|\\nabla_{p_a} D_a\\|^2 + \\gamma^2}},\\qquad
           u_a = \\mathrm{sat}_{a_{max}}\\big(k_v (v^{ref}_a - v_a)\\big),\\qquad
           \\mathrm{sat}_c(u) = u \\min(1, c / \\|u\\|).

Near a fixed point this is the PD law ``u = -k_p \\nabla D - k_v v`` with
``k_p = k_v v_max / gamma`` (``gamma``: ``gradient_scale``, the gradient at which the speed
is ``v_max / sqrt 2``); far away it is a speed-limited approach at ``v_max``. ``k_v``
(``damping``, 1/s) makes the agents stop on the formation instead of oscillating through it.

Batching: all agents' mixtures have the same shape (``1 + J`` components, ``T`` targets), so
``D_a`` and its gradients for every agent are one call of the batched divergence
(:func:`rfs_swarm_env.gm.divergence.l2_softmin` on a ``(n,)`` batch), no loop over agents.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rfs_swarm_env.control.policies import (
    AgentPolicy,
    parallel_env_parts,
)
from rfs_swarm_env.gm.divergence import inner_product, l2, l2_softmin
from rfs_swarm_env.gm.mixture import GaussianMixture

__all__ = [
    "DensityGradientPolicy",
    "density_gradient",
    "expected_swarm_size",
    "own_estimate",
    "scaled_formation",
    "self_divergence",
]

_POSITION = (0, 1)


def own_estimate(
    weights: np.ndarray, means: np.ndarray, covs: np.ndarray, states: np.ndarray, own_var: float
) -> GaussianMixture:
    """Each agent's swarm intensity: itself (component 0) plus its own PHD intensity.

    Parameters
    ----------
    weights, means, covs : arrays, shapes (n, J), (n, J, 4), (n, J, 4, 4)
        The agents' GM-PHD intensities (absolute means; a weight ``<= 0`` is an unused slot,
        given an identity covariance here so that every pair covariance is positive definite).
    states : array, shape (n, 4)
        The agents' own states.
    own_var : float
        Position variance ``s`` of the own component (m^2); its velocity block is ``I``.

    Returns
    -------
    GaussianMixture, batch (n,), ``1 + J`` components.
    """
    n = states.shape[0]
    pad = weights <= 0
    w = np.concatenate([np.ones((n, 1)), np.where(pad, 0.0, weights)], axis=1)
    m = np.concatenate([states[:, None, :], np.where(pad[..., None], states[:, None], means)], 1)
    own = np.diag([own_var, own_var, 1.0, 1.0])
    P = np.concatenate(
        [np.broadcast_to(own, (n, 1, 4, 4)), np.where(pad[..., None, None], np.eye(4), covs)], 1
    )
    return GaussianMixture(w, m, P, validate=False)


def scaled_formation(targets: GaussianMixture, mass: np.ndarray) -> GaussianMixture:
    """The targets (batch (n,) or unbatched) with weights rescaled to sum to ``mass (n,)``."""
    mass = np.asarray(mass, dtype=np.float64)
    n = mass.shape[0]
    v = np.broadcast_to(targets.weights, (n, targets.n_components))
    tot = v.sum(axis=1, keepdims=True)
    v = v * (mass[:, None] / np.where(tot > 0, tot, 1.0))
    return GaussianMixture(
        v,
        np.broadcast_to(targets.means, (n,) + targets.means.shape[-2:]),
        np.broadcast_to(targets.covs, (n,) + targets.covs.shape[-3:]),
        validate=False,
    )


def _split(f: GaussianMixture) -> tuple[GaussianMixture, GaussianMixture]:
    """``f``'s component 0 (the agent) and the others, as two batched mixtures."""
    own = GaussianMixture(f.weights[:, :1], f.means[:, :1], f.covs[:, :1], validate=False)
    rest = GaussianMixture(f.weights[:, 1:], f.means[:, 1:], f.covs[:, 1:], validate=False)
    return own, rest


def self_divergence(f: GaussianMixture, g: GaussianMixture, attraction_weight: float) -> np.ndarray:
    """``D_a = l2_softmin(hat f_a, g_a)`` on positions (plain L2 if the weight is 0), ``(n,)``."""
    if attraction_weight > 0:
        return np.asarray(l2_softmin(f, g, dims=_POSITION, attraction_weight=attraction_weight))
    return np.asarray(l2(f, g, dims=_POSITION))


def density_gradient(
    f: GaussianMixture, g: GaussianMixture, attraction_weight: float
) -> np.ndarray:
    """``dD_a / dp_a`` of every agent, ``(n, 2)``; component 0 of ``f`` is the agent itself.

    Only the terms of :func:`self_divergence` that contain the own component ``delta_a``
    depend on ``p_a``: with ``h_a`` the other components,
    ``<f, f> = <delta, delta> + 2 <delta, h> + <h, h>`` (``<delta, delta>`` does not depend on
    ``p_a``), so

    .. math::  \\nabla_{p_a} D_a = \\nabla_{p_a}\\big[\\langle\\delta,\\delta\\rangle
               - 2\\langle\\delta, g\\rangle + \\alpha A(\\delta, g)\\big]
               + 2 \\nabla_{p_a}\\langle \\delta, h\\rangle,

    the first bracket being ``l2_softmin(delta, g)``'s gradient and the second
    ``inner_product(delta, h)``'s (:mod:`rfs_swarm_env.gm.divergence`, batched over agents):
    ``O(n (J + T))`` pairs instead of the ``O(n J^2)`` of the whole divergence, and equal to
    ``l2_softmin(f, g, return_grad=True)[1].means[:, 0]``.
    """
    own, rest = _split(f)
    if attraction_weight > 0:
        _, ga = l2_softmin(
            own, g, dims=_POSITION, attraction_weight=attraction_weight, return_grad=True
        )
    else:
        _, ga = l2(own, g, dims=_POSITION, return_grad=True)
    _, gh = inner_product(own, rest, dims=_POSITION, return_grad=True)
    return ga.means[:, 0, :2] + 2.0 * gh.means[:, 0, :2]


def expected_swarm_size(config: Any, step: np.ndarray) -> np.ndarray:
    """``E[N_k] = N_0 s^k + b (1 - s^k) / (1 - s)`` under ``config``'s birth and death model."""
    k = np.maximum(np.asarray(step, dtype=np.float64), 0.0)
    n0 = float(config.initial.n_agents)
    s = float(config.survival.survival_prob) if config.survival.enabled else 1.0
    b = float(config.birth.rate) if config.birth.enabled else 0.0
    sk = s**k
    grown = b * k if s >= 1.0 else b * (1.0 - sk) / (1.0 - s)
    return np.maximum(n0 * sk + grown, 1.0)


class DensityGradientPolicy(AgentPolicy):
    """Every agent descends the gradient of its own divergence from the formation.

    Same calling convention as :class:`~rfs_swarm_env.DecentralizedRFSMPCPolicy`:
    ``predict(observations)`` takes ``{agent: observation}`` of the PettingZoo env and returns
    ``({agent: action (2,) float32 in [-1, 1]}, state)``; observations of agents no longer in
    ``env.agents`` are ignored. Memoryless (``reset`` is a no-op). The law and its equations
    are in the module docstring.

    Parameters
    ----------
    env
        A :class:`~rfs_swarm_env.RFSSwarmParallelEnv` (wrappers allowed).
    gradient_scale : float
        ``gamma``: the gradient norm (agents^2 / m^3) at which the reference speed is
        ``v_max / sqrt 2``.
    damping : float
        ``k_v`` (1/s): gain of the velocity tracking (0: no control at all).
    max_speed : float or None
        ``v_max`` (m/s) of the reference velocity; default 0.8 x the env's ``max_speed``
        (0: pure velocity damping, no attraction to the formation).
    own_var : float
        ``s`` (m^2): position variance of the agent's own component (its kernel width).
    attraction_weight : float
        ``alpha``: weight of the soft-min attraction in the divergence the agents descend
        (the reward's own weight is ``config.reward.attraction_weight``; a larger one brings
        far agents in faster).
    mass : {"expected", "local"}
        Total weight the targets are rescaled to (see the module docstring).
    intensity : {"filter", "observation"}
        ``"filter"``: the agent's whole GM-PHD intensity (its own filter in the simulator,
        ``env.simulator.agent_intensity``, all ``per_agent_max_components`` slots);
        ``"observation"``: only the ``n_observed_components`` heaviest components encoded in
        its observation (in a formed cluster that is less than half of the neighbours, so the
        agents see the targets under-filled and over-contract).

    Attributes
    ----------
    last_gradient : array, shape (n, 2)
        ``dD_a/dp_a`` of the agents of the last call.
    """

    def __init__(
        self,
        env: Any,
        *,
        gradient_scale: float = 10.0,
        damping: float = 2.0,
        max_speed: float | None = None,
        own_var: float = 0.1,
        attraction_weight: float = 1.0,
        mass: str = "expected",
        intensity: str = "filter",
    ) -> None:
        base, layout, config, names = parallel_env_parts(env)
        if mass not in ("expected", "local"):
            raise ValueError(f"mass must be 'expected' or 'local', got {mass!r}")
        if intensity not in ("filter", "observation"):
            raise ValueError(f"intensity must be 'filter' or 'observation', got {intensity!r}")
        for name, val in (("gradient_scale", gradient_scale), ("own_var", own_var)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be finite and > 0, got {val}")
        if not (np.isfinite(damping) and damping >= 0):
            raise ValueError(f"damping must be finite and >= 0, got {damping}")
        if not (np.isfinite(attraction_weight) and attraction_weight >= 0):
            raise ValueError(f"attraction_weight must be finite and >= 0, got {attraction_weight}")
        self._env = base
        self.layout = layout
        self.env_config = config
        self.max_accel = float(config.max_accel)
        vmax = 0.8 * float(config.dynamics.max_speed) if max_speed is None else float(max_speed)
        if not (np.isfinite(vmax) and vmax >= 0):
            raise ValueError(f"max_speed must be finite and >= 0, got {max_speed}")
        self.gradient_scale = float(gradient_scale)
        self.damping = float(damping)
        self.max_speed = vmax
        self.own_var = float(own_var)
        self.attraction_weight = float(attraction_weight)
        self.mass = mass
        self.intensity = intensity
        self._index = {a: i for i, a in enumerate(names)}
        self.last_gradient = np.zeros((0, 2))

    def reset(self) -> None:
        """Nothing to forget (the law is memoryless); for interface compatibility."""

    # ------------------------------------------------------------------ predict (AgentPolicy)
    def divergences(self, ids: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D_a`` ``(n,)`` and ``dD_a/dp_a`` ``(n, 2)`` of agents ``ids`` from ``obs (n, D)``."""
        f, g, _ = self.problem(ids, obs)
        a = self.attraction_weight
        return self_divergence(f, g, a), density_gradient(f, g, a)

    def problem(
        self, ids: np.ndarray, obs: np.ndarray
    ) -> tuple[GaussianMixture, GaussianMixture, np.ndarray]:
        """Every agent's ``(hat f_a, g_a)`` (batch (n,)) and its state ``(n, 4)``."""
        est, tgt, x, _, t = self.layout.unpack(obs)  # raises ValueError on NaN / inf
        if self.intensity == "filter":
            sim = getattr(self._env, "simulator", None)
            est = None if sim is None else sim.agent_intensity
            if est is None:
                raise ValueError("intensity='filter' needs the env's per-agent observers")
            est = est[np.asarray(ids, dtype=np.int64)]
        f = own_estimate(est.weights, est.means, est.covs, x, self.own_var)
        if self.mass == "expected":
            mass = expected_swarm_size(self.env_config, np.rint(t / self.env_config.dt))
        else:
            mass = f.weights.sum(axis=1)
        return f, scaled_formation(tgt, mass), x

    def controls(self, ids: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Accelerations ``(n, 2)`` (m/s^2) of agents ``ids`` (pool indices) from ``obs (n, D)``."""
        f, g, x = self.problem(np.asarray(ids, dtype=np.int64), np.asarray(obs, np.float64))
        grad = density_gradient(f, g, self.attraction_weight)
        self.last_gradient = grad
        norm = np.sqrt(np.sum(grad * grad, axis=1, keepdims=True) + self.gradient_scale**2)
        v_ref = -self.max_speed * grad / norm
        u = self.damping * (v_ref - x[:, 2:4])
        un = np.sqrt(np.sum(u * u, axis=1, keepdims=True))
        return u * np.minimum(1.0, self.max_accel / np.maximum(un, 1e-300))
