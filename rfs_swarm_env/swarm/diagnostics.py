"""The observers' OSPA diagnostics: the central filter's ``info["ospa"]``
(:func:`central_ospa`), the per-agent filters' ``info["ospa_agents"]`` (:func:`agent_ospa`)
and the OSPA on a disc that both use (:func:`disc_ospa`), read by
:class:`~rfs_swarm_env.swarm.observers.CentralPHDObserver`,
:class:`~rfs_swarm_env.swarm.observers.AgentPHDObservers` and the batched simulator.
"""

from __future__ import annotations

import numpy as np

from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd import extract
from rfs_swarm_env.swarm.config import SwarmConfig

__all__ = ["agent_ospa", "central_ospa", "disc_ospa"]


def central_ospa(
    states: np.ndarray,
    alive: np.ndarray,
    intensity: GaussianMixture,
    step_count: np.ndarray,
    config: SwarmConfig,
    swarms: np.ndarray | None = None,
) -> np.ndarray:
    """``info["ospa"]`` of each swarm: the OSPA of the central filter's estimate vs the true
    positions of its alive agents.

    The estimate (:func:`rfs_swarm_env.gm.phd.extract` of the intensity, positions) and the
    alive agents' positions are compared by :func:`disc_ospa` without a range
    (``observer.ospa_cutoff``, ``ospa_order``); when either set holds more than
    ``ospa_max_points`` points, on the disc around alive agent ``(7919 k) mod n`` of the
    swarm's ``n`` (``k = ceil(step / diagnostics_every)``: another agent at each evaluation).
    One extraction for every evaluated swarm; the OSPAs (an optimal assignment each) are
    computed one by one.

    Parameters
    ----------
    states : array, shape (B, C, >= 2)
        Agent states by swarm and id (the first two entries the position, m).
    alive : bool array, shape (B, C)
    intensity : GaussianMixture, batch (B,)
        The central filters' posteriors.
    step_count : int array, shape (B,)
        Each swarm's step.
    config : SwarmConfig
    swarms : bool array, shape (B,), optional
        The swarms evaluated (default all); the others get 0.

    Returns
    -------
    array, shape (B,)
    """
    obs = config.observer
    B = alive.shape[0]
    rows = np.arange(B) if swarms is None else np.flatnonzero(swarms)
    out = np.zeros(B)
    if rows.size == 0:
        return out
    est, mask = extract(intensity[rows], obs.extract_threshold)
    every = max(obs.diagnostics_every, 1)
    k = (np.asarray(step_count)[rows] + obs.diagnostics_every - 1) // every
    for r, b in enumerate(rows.tolist()):  # one assignment per evaluated swarm
        truth = states[b][alive[b], :2]
        centre = truth[(7919 * int(k[r])) % truth.shape[0]] if truth.shape[0] else np.zeros(2)
        out[b] = disc_ospa(truth, est[r][mask[r]][:, :2], centre, np.inf, obs)
    return out


def agent_ospa(
    states: np.ndarray,
    alive: np.ndarray,
    intensity: GaussianMixture,
    config: SwarmConfig,
    swarms: np.ndarray | None = None,
) -> np.ndarray:
    """``info["ospa_agents"]`` of each swarm: the mean OSPA of its ``observer.ospa_observers``
    lowest alive ids' estimates vs the other agents within sensing range.

    Agent ``a``'s estimate (:func:`rfs_swarm_env.gm.phd.extract` of its intensity, positions)
    is compared with the positions of the other alive agents of its swarm within
    ``sensing.sensing_range`` of it by :func:`disc_ospa` on that disc (``observer.ospa_cutoff``,
    ``ospa_order``, at most ``ospa_max_points`` points). One extraction for every evaluated
    agent of every swarm; the OSPAs (an optimal assignment each) are computed one by one, for
    ``ospa_observers`` agents per swarm.

    Parameters
    ----------
    states : array, shape (B, C, >= 2)
        Agent states by swarm and id (the first two entries the position, m).
    alive : bool array, shape (B, C)
    intensity : GaussianMixture, batch (B C,)
        The per-agent posteriors, row ``b C + i`` for agent ``i`` of swarm ``b``.
    config : SwarmConfig
    swarms : bool array, shape (B,), optional
        The swarms evaluated (default all); the others get 0.

    Returns
    -------
    array, shape (B,)
        0 for a swarm without alive agents, or with ``ospa_observers = 0``.
    """
    obs = config.observer
    B, C = alive.shape
    live = alive if swarms is None else alive & swarms[:, None]
    if obs.ospa_observers == 0 or not live.any():
        return np.zeros(B)
    b, i = np.nonzero(live & (np.cumsum(live, axis=1) <= obs.ospa_observers))
    est, mask = extract(intensity[b * C + i], obs.extract_threshold)
    r = config.sensing.sensing_range
    me = states[b, i, :2]
    pos = states[b, :, :2]  # (n, C, 2): each evaluated agent's swarm
    near = alive[b] & (np.sum((pos - me[:, None]) ** 2, axis=-1) <= r * r)
    near &= np.any(pos != me[:, None], axis=-1)  # not itself
    values = [  # a handful of evaluated agents per swarm, every diagnostics_every steps
        disc_ospa(pos[k][near[k]], est[k][mask[k]][:, :2], me[k], r, obs) for k in range(b.size)
    ]
    total = np.bincount(b, weights=values, minlength=B)
    return total / np.maximum(np.bincount(b, minlength=B), 1)


def disc_ospa(truth: np.ndarray, est: np.ndarray, centre: np.ndarray, radius: float, obs) -> float:
    """OSPA of ``truth`` and ``est`` restricted to the disc ``|x - centre| <= R``.

    ``R = radius`` unless one of the restricted sets would then hold more than
    ``obs.ospa_max_points`` points; ``R`` is then the largest radius that holds at most that
    many points of either set (the ``K``-th smallest distance of each set bounds it).
    With ``radius = inf`` and both sets within the limit this is the plain OSPA.
    """
    cap = obs.ospa_max_points
    r2 = radius * radius
    dt = np.sum((truth - centre) ** 2, axis=1)
    de = np.sum((est - centre) ** 2, axis=1)
    if np.isfinite(r2):
        truth, dt = truth[dt <= r2], dt[dt <= r2]
        est, de = est[de <= r2], de[de <= r2]
    if truth.shape[0] > cap or est.shape[0] > cap:
        bound = np.inf
        for d in (dt, de):
            if d.size > cap:  # strictly inside the (cap + 1)-th nearest point of this set
                bound = min(bound, float(np.partition(d, cap)[cap]))
        truth, est = truth[dt < bound], est[de < bound]
    return float(ospa(truth, est, obs.ospa_cutoff, obs.ospa_order))
