"""The observers' OSPA diagnostics: the central filter's ``info["ospa"]``
(:func:`central_ospa`) and the per-agent filters' ``info["ospa_agents"]`` (:func:`agent_ospa`),
both the mean OSPA of some observers' estimates vs the agents each should see
(:func:`observers_ospa`, on a disc: :func:`disc_ospa`), read by
:class:`~rfs_swarm_env.swarm.observers.CentralPHDObserver`,
:class:`~rfs_swarm_env.swarm.observers.AgentPHDObservers` and the batched simulator.
"""

from __future__ import annotations

import numpy as np

from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd import extract
from rfs_swarm_env.swarm.config import SwarmConfig

__all__ = ["agent_ospa", "central_ospa", "disc_ospa", "observers_ospa"]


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

    :func:`observers_ospa` with one observer per swarm, the central filter, that sees all the
    alive agents (no range): the OSPA is the plain one unless either set holds more than
    ``ospa_max_points`` points; it is then taken on the disc around alive agent
    ``(7919 k) mod n`` of the swarm's ``n`` (``k = ceil(step / diagnostics_every)``: another
    agent at each evaluation).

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
    b = np.arange(alive.shape[0]) if swarms is None else np.flatnonzero(swarms)
    live = alive[b]
    every = max(obs.diagnostics_every, 1)
    k = (np.asarray(step_count)[b] + obs.diagnostics_every - 1) // every
    n = np.count_nonzero(live, axis=1)
    nth = np.argmax(np.cumsum(live, axis=1) > ((7919 * k) % np.maximum(n, 1))[:, None], axis=1)
    centres = np.where((n > 0)[:, None], states[b, nth, :2], 0.0)  # the origin for no agents
    return observers_ospa(states, b, live, intensity[b], centres, np.inf, config)


def agent_ospa(
    states: np.ndarray,
    alive: np.ndarray,
    intensity: GaussianMixture,
    config: SwarmConfig,
    swarms: np.ndarray | None = None,
) -> np.ndarray:
    """``info["ospa_agents"]`` of each swarm: the mean OSPA of its ``observer.ospa_observers``
    lowest alive ids' estimates vs the other agents within sensing range.

    :func:`observers_ospa` with those agents as the observers: agent ``a`` sees the other
    alive agents of its swarm within ``sensing.sensing_range`` of it, on that disc around it.

    Parameters
    ----------
    states, alive, config, swarms
        As :func:`central_ospa`.
    intensity : GaussianMixture, batch (B C,)
        The per-agent posteriors, row ``b C + i`` for agent ``i`` of swarm ``b``.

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
    r = config.sensing.sensing_range
    me = states[b, i, :2]
    pos = states[b, :, :2]  # (n, C, 2): each evaluated agent's swarm
    near = alive[b] & (np.sum((pos - me[:, None]) ** 2, axis=-1) <= r * r)
    near &= np.any(pos != me[:, None], axis=-1)  # not itself
    return observers_ospa(states, b, near, intensity[b * C + i], me, r, config)


def observers_ospa(
    states: np.ndarray,
    b: np.ndarray,
    seen: np.ndarray,
    intensity: GaussianMixture,
    centres: np.ndarray,
    radius: float,
    config: SwarmConfig,
) -> np.ndarray:
    """The mean, over each swarm's observers, of the OSPA of an observer's estimate vs the
    agents it should see, shape (B,) (0 for a swarm without observers).

    Observer ``o``'s estimate (:func:`rfs_swarm_env.gm.phd.extract` of its intensity,
    positions) and the positions of the agents ``seen[o]`` of its swarm ``b[o]`` are compared
    by :func:`disc_ospa` on the disc of ``radius`` around ``centres[o]``
    (``observer.ospa_cutoff``, ``ospa_order``, at most ``ospa_max_points`` points). One
    extraction for every observer; the OSPAs (an optimal assignment each) are computed one by
    one (a handful of observers per swarm, every ``diagnostics_every`` steps).

    Parameters
    ----------
    states : array, shape (B, C, >= 2)
        Agent states by swarm and id (the first two entries the position, m).
    b : int array, shape (n,)
        The swarm of each of the ``n`` observers.
    seen : bool array, shape (n, C)
        The agents (ids of its swarm) each observer is compared with.
    intensity : GaussianMixture, batch (n,)
        The observers' posteriors.
    centres : array, shape (n, 2)
        The centres of their discs, m.
    radius : float
        The discs' radius, m (``inf``: no range).
    config : SwarmConfig
    """
    obs = config.observer
    B = states.shape[0]
    est, mask = extract(intensity, obs.extract_threshold)
    values = [
        disc_ospa(states[s][seen[o], :2], est[o][mask[o]][:, :2], centres[o], radius, obs)
        for o, s in enumerate(b.tolist())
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
