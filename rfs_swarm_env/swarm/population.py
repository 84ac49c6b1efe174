"""Who is in the swarm at the start and who is born: the initial swarm and the birth intensity.

Pure functions of the configuration (and the episode's generator), used by
:class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator` and by the central observer's model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig

__all__ = [
    "RESET_OPTIONS",
    "as_prior",
    "birth_intensity",
    "draw_agents",
    "initial_mixture",
    "initial_states",
    "inside_arena",
    "reset_options",
]

RESET_OPTIONS = ("targets", "initial_states", "initial_swarm", "n_agents")
"""The options of a reset, of both simulators: a formation (``"targets"``) and the initial
swarm (:func:`initial_states`)."""

_MIN_VAR = 1e-6
"""A tiny variance keeps a covariance positive definite when a configured std is zero."""


def birth_intensity(config: SwarmConfig) -> GaussianMixture:
    """The birth intensity (4-D): ``birth.active_rate`` spread evenly over ``birth.means``."""
    b = config.birth
    means = np.asarray(b.means, dtype=np.float64)
    n = means.shape[0]
    cov = np.diag([b.position_std**2] * 2 + [b.velocity_std**2] * 2)
    return GaussianMixture(
        np.full(n, b.active_rate / n), means, np.broadcast_to(cov, (n, 4, 4)).copy()
    )


def initial_mixture(config: SwarmConfig) -> GaussianMixture:
    """The initial swarm's prior (K, 4): ``initial.n_agents`` over the K blobs of ``initial``."""
    ini = config.initial
    means = np.asarray(ini.means, dtype=np.float64)
    k = means.shape[0]
    var = [max(ini.position_std**2, _MIN_VAR)] * 2 + [max(ini.velocity_std**2, _MIN_VAR)] * 2
    cov = np.broadcast_to(np.diag(var), (k, 4, 4)).copy()
    return GaussianMixture(np.full(k, ini.n_agents / k), means, cov)


def as_prior(mix: object, config: SwarmConfig) -> GaussianMixture:
    """``reset(options={"initial_swarm": mix})`` as a 4-D prior of ``n_groups`` components (a
    2-D mixture gets the configured velocity spread)."""
    k = config.n_groups
    if not isinstance(mix, GaussianMixture) or mix.batch_shape:
        raise TypeError("initial_swarm must be an unbatched GaussianMixture")
    if mix.n_components != k:
        raise ValueError(
            f"initial_swarm has {mix.n_components} components, expected n_groups = {k}"
        )
    if mix.dim == 2:
        means = np.concatenate([mix.means, np.zeros((k, 2))], axis=1)
        covs = np.zeros((k, 4, 4))
        covs[:, :2, :2] = mix.covs
        covs[:, 2:, 2:] = max(config.initial.velocity_std**2, _MIN_VAR) * np.eye(2)
        mix = GaussianMixture(mix.weights, means, covs)
    elif mix.dim != 4:
        raise ValueError(f"initial_swarm must be 2-D or 4-D, got dimension {mix.dim}")
    return mix


def draw_agents(
    prior: GaussianMixture, n: int, rng: np.random.Generator | None = None, *, z=None
) -> np.ndarray:
    """``n`` agent states (n, 4) split as evenly as possible over the prior's components.

    The standard normals come from ``rng`` or are given as ``z (..., n, 4)`` (the batched
    simulator's per-swarm streams: a batch ``(..., n, 4)`` of swarms).
    """
    k = prior.n_components
    comp = np.repeat(np.arange(k), [n // k + (1 if i < n % k else 0) for i in range(k)])
    L = np.linalg.cholesky(prior.covs)
    if z is None:
        z = rng.standard_normal((n, 4))
    if z.ndim == 2:
        return prior.means[comp] + np.einsum("nij,nj->ni", L[comp], z)
    flat = z.reshape(math.prod(z.shape[:-2]), n, 4)
    return prior.means[comp] + np.einsum("nij,bnj->bni", L[comp], flat).reshape(z.shape)


def initial_states(
    options: dict[str, Any],
    config: SwarmConfig,
    rng: np.random.Generator | None = None,
    *,
    normals: Any = None,
) -> tuple[GaussianMixture, np.ndarray]:
    """The prior (K, 4) and the initial states (n, 4) of ``reset(options=...)``:
    ``"initial_states"`` (n, 4) / (n, 2) as given, else ``"n_agents"`` (default
    ``initial.n_agents``) drawn from ``"initial_swarm"`` (default the configured prior), with
    the normals of ``rng`` or of ``normals(n)`` (a callable returning ``(..., n, 4)``: the
    batched simulator draws a batch of swarms, states ``(..., n, 4)``)."""
    prior = initial_mixture(config)
    if options.get("initial_states") is not None:
        x0 = np.asarray(options["initial_states"], dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] not in (2, 4):
            raise ValueError(f"initial_states must have shape (n, 2) or (n, 4), got {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise ValueError("initial_states must be finite")
        if x0.shape[1] == 2:
            x0 = np.concatenate([x0, np.zeros_like(x0)], axis=1)
        return prior, x0
    if options.get("initial_swarm") is not None:
        prior = as_prior(options["initial_swarm"], config)
    n0 = options.get("n_agents", config.n_agents)
    if isinstance(n0, bool) or not isinstance(n0, (int, np.integer)) or n0 < 0:
        raise ValueError(f"n_agents must be a non-negative integer, got {n0!r}")
    n0 = int(n0)
    z = None if normals is None else normals(n0)
    return prior, draw_agents(prior, n0, rng, z=z)


def reset_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """A copy of a reset's ``options`` (None: empty); ``ValueError`` for a key not in
    :data:`RESET_OPTIONS`."""
    options = dict(options or {})
    unknown = set(options) - set(RESET_OPTIONS)
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
    return options


def inside_arena(x: np.ndarray, config: SwarmConfig, dynamics) -> np.ndarray:
    """A copy of states ``x (..., n, 4)`` with positions clipped into the arena and speeds limited
    (initial states, newborns)."""
    x = x.copy()
    a = config.dynamics.arena
    np.clip(x[..., 0], a[0], a[1], out=x[..., 0])
    np.clip(x[..., 1], a[2], a[3], out=x[..., 1])
    dynamics.limit_speed(x)
    return x


class AliveQueries:
    """Queries of one swarm's alive agents, shared by
    :class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator` and
    :class:`~rfs_swarm_env.swarm.batch_view.SwarmView`: the class provides ``alive (C,)``,
    ``states (C, 4)`` and ``require_reset(what)``."""

    alive: np.ndarray
    states: np.ndarray
    require_reset: Callable[[str], None]

    @property
    def n_alive(self) -> int:
        """Number of alive agents."""
        self.require_reset("n_alive")
        return int(np.count_nonzero(self.alive))

    def alive_ids(self) -> np.ndarray:
        """Ids of the alive agents, increasing, shape (n_alive,)."""
        self.require_reset("alive_ids()")
        return np.flatnonzero(self.alive)

    def positions(self) -> np.ndarray:
        """Positions of the alive agents (order of :meth:`alive_ids`), shape (n_alive, 2), m."""
        self.require_reset("positions()")
        return self.states[self.alive, :2]
