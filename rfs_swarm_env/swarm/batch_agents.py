"""The batched simulator's per-agent observers: one GM-PHD filter per agent of ``B`` swarms.

:class:`BatchAgentPHD` is :class:`~rfs_swarm_env.swarm.observers.AgentPHDObservers` with a
leading swarm axis: every alive agent of every swarm scans its own sensing disc
(:func:`agent_scans`, the model of :func:`rfs_swarm_env.swarm.sensing.agent_scan`) and all the
agents' filters step in one call of the compiled GM-PHD scan
(:class:`rfs_swarm_env.gm.phd.PHDFilter`, the same model
:func:`~rfs_swarm_env.swarm.observers.agent_model`, gate and measurement-driven birth).

Design
------
**Row layout.** One :class:`~rfs_swarm_env.gm.phd.PHDFilter` holds ``B C`` filters
(``C = config.max_agents`` ids per swarm): agent ``i`` of swarm ``b`` is row ``b C + i``. Rows
of dead or unborn ids have zero weight; a scan's rows are the alive agents in (swarm, id)
order, which is increasing in ``b C + i``, as :meth:`PHDFilter.step` needs.

**Neighbour pairs without a loop over swarms.** One k-d tree (``scipy.spatial.cKDTree``) holds
every scanning agent as the point ``(x, y, 3 r b)``: two agents of one swarm differ by exactly
zero in the third coordinate, two agents of different swarms by at least ``3 r``, so no pair
crosses swarms. The tree is queried at a radius slightly above ``r`` and the pairs are then
kept by ``dx^2 + dy^2 <= r^2`` computed from the swarm's own positions, so which pairs a swarm
has never depends on the rest of the batch (nor on the tree's rounding).

**Canonical order and per-swarm streams.** The pairs are sorted by (observer, target) flat
index, so swarm ``b``'s pairs come as one block in an order fixed by swarm ``b`` alone. Every
number of swarm ``b`` comes from its own stream (:mod:`rfs_swarm_env._kernels.random`) through
ragged draws whose counts are swarm ``b``'s own: one uniform per pair (detection), two normals
per detection (noise), one Poisson count per alive agent (clutter), two uniforms per clutter
point (radius and angle). A swarm's scan, and therefore its filters, are thus the same bits
whether it runs alone or inside any batch, and a reset of one swarm never changes another's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from rfs_swarm_env._kernels import random_ragged
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd import PHDFilter
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.observers import SCAN_GATE, agent_model
from rfs_swarm_env.swarm.sensing import Scan, check_sensor, disc_points, pack

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.batch import BatchSimulator

__all__ = ["BatchAgentPHD", "agent_scans"]

_QUERY_SLACK = 1e-9
"""Relative margin of the k-d tree query over the sensing range (the exact test follows)."""


def _pairs(
    positions: np.ndarray, swarm: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ordered pairs (observer, target) of sensors of one swarm within ``radius``, sorted by
    observer then target (indices into ``positions (n, 2)``; ``swarm (n,)`` non-decreasing)."""
    n = positions.shape[0]
    if n < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    points = np.column_stack([positions, (3.0 * radius) * swarm])
    found = cKDTree(points).query_pairs(radius * (1.0 + _QUERY_SLACK), output_type="ndarray")
    a, b = found[:, 0].astype(np.int64), found[:, 1].astype(np.int64)
    d = positions[a] - positions[b]
    near = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= radius * radius) & (swarm[a] == swarm[b])
    a, b = a[near], b[near]
    obs, tgt = np.concatenate([a, b]), np.concatenate([b, a])
    order = np.argsort(obs * n + tgt)
    return obs[order], tgt[order]


def agent_scans(
    states: np.ndarray,
    alive: np.ndarray,
    streams: np.ndarray,
    *,
    detection_prob: float,
    noise_std: float,
    sensing_range: float,
    clutter_rate: float,
    swarms: np.ndarray | None = None,
) -> tuple[Scan, np.ndarray, np.ndarray]:
    """One scan of every alive agent's own sensor in every swarm (or the swarms of ``swarms``).

    The model of :func:`rfs_swarm_env.swarm.sensing.agent_scan` per swarm: an agent detects each
    other alive agent of its own swarm within ``r`` independently with probability ``p_d``; a
    detection is ``z = p + e``, ``e ~ N(0, sigma^2 I_2)``; each agent adds ``Poisson(lambda_c)``
    false alarms uniform over its whole sensing disc (radius ``r sqrt(u_1)``, angle
    ``2 pi u_2``), so ``kappa = lambda_c / (pi r^2)``. Swarm ``b``'s numbers come from
    ``streams[b]`` only, in the order of the module docstring.

    Parameters
    ----------
    states : array, shape (B, C, >= 2)
        Agent states by swarm and id; the first two entries are the position, m.
    alive : bool array, shape (B, C)
    streams : uint64 array, shape (B, 4)
        The swarms' random streams (advanced; rows of swarms that do not scan are untouched).
    detection_prob, noise_std, sensing_range, clutter_rate : float
        ``p_d`` in [0, 1], ``sigma >= 0`` (m), ``r > 0`` (m), ``lambda_c >= 0`` (false alarms
        per agent scan).
    swarms : bool array, shape (B,), optional
        The swarms that scan (default all).

    Returns
    -------
    scan : Scan, ``n`` sensors
        ``measurements (n, M, 2)``, ``mask (n, M)``, ``source (n, M)`` (the target's agent id in
        its swarm, -1 for clutter and padding) for the ``n`` scanning agents in (swarm, id)
        order: per sensor its detections (targets in id order), then its clutter.
    swarm, agent : int arrays, shape (n,)
        The swarm and the id of each sensor (row).
    """
    x = np.asarray(states, dtype=np.float64)
    live = _scanning(x, np.asarray(alive, dtype=bool), streams, swarms)
    check_sensor(detection_prob, noise_std, clutter_rate, sensing_range)
    B = live.shape[0]
    sb, si = np.nonzero(live)
    p = x[sb, si, :2]
    if not np.all(np.isfinite(p)):
        raise ValueError("the alive agents' positions must be finite")
    n, r = sb.size, float(sensing_range)
    # detections: one uniform per pair, two normals per detection (the packed ragged draws
    # come swarm after swarm, which is the order of the pairs and of the sensors)
    obs, tgt = _pairs(p, sb, r)
    u, _ = random_ragged.ragged(streams, np.bincount(sb[obs], minlength=B), 1, 0, packed=True)
    hit = u[:, 0] < detection_prob
    obs, tgt = obs[hit], tgt[hit]
    _, e = random_ragged.ragged(streams, np.bincount(sb[obs], minlength=B), 0, 2, packed=True)
    z_det = p[tgt] + noise_std * e
    c_obs, z_clut = _clutter(streams, p, sb, B, r, clutter_rate)
    sensor = np.concatenate([obs, c_obs])
    values = np.concatenate([z_det, z_clut])
    source = np.concatenate([si[tgt], np.full(c_obs.size, -1, dtype=np.int64)])
    meas, mask, src = pack(sensor, values, source, n)
    return Scan(meas, mask, src, clutter_rate / (np.pi * r * r)), sb, si


def _scanning(
    x: np.ndarray, live: np.ndarray, streams: np.ndarray, swarms: np.ndarray | None
) -> np.ndarray:
    """The agents that scan (``alive (B, C)`` within ``swarms``), after checking the shapes of
    :func:`agent_scans`' arrays."""
    if live.ndim != 2 or x.shape[:2] != live.shape or x.ndim != 3 or x.shape[2] < 2:
        raise ValueError(
            f"states must have shape (B, C, >= 2) and alive (B, C), got {x.shape}, {live.shape}"
        )
    B = live.shape[0]
    if streams.shape != (B, 4):
        raise ValueError(f"streams must have shape ({B}, 4), got {streams.shape}")
    if swarms is None:
        return live
    rows = np.asarray(swarms)
    if rows.dtype != np.bool_ or rows.shape != (B,):
        raise ValueError(f"swarms must be a bool array of shape ({B},)")
    return live & rows[:, None]


def _clutter(
    streams: np.ndarray, p: np.ndarray, sb: np.ndarray, B: int, r: float, clutter_rate: float
) -> tuple[np.ndarray, np.ndarray]:
    """The false alarms of the sensors at ``p (n, 2)`` (swarm ``sb (n,)``): one Poisson count
    per sensor, two uniforms per false alarm from its swarm's stream
    (:func:`~rfs_swarm_env.swarm.sensing.disc_points`). Returns their sensor rows ``(K,)``
    and positions ``(K, 2)``."""
    n = sb.size
    if not (clutter_rate > 0 and n):
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    n_live = np.bincount(sb, minlength=B)
    k = random_ragged.poisson_ragged(streams, n_live, clutter_rate, packed=True)
    c_obs = np.repeat(np.arange(n), k)
    uc, _ = random_ragged.ragged(streams, np.bincount(sb[c_obs], minlength=B), 2, 0, packed=True)
    return c_obs, disc_points(p[c_obs], r, uc[:, 0], uc[:, 1])


class BatchAgentPHD:
    """The per-agent GM-PHD filters of ``B = n_swarms`` swarms of ``config`` (see the module
    docstring), as :class:`~rfs_swarm_env.swarm.batch_observers.BatchCentralPHD` for the central
    filters.

    Attributes
    ----------
    filter : PHDFilter
        ``B C`` filters, row ``b C + i`` for agent ``i`` of swarm ``b``.
    last_scan : Scan or None
        The latest scan (of :meth:`observe`, or of the swarms of the latest :meth:`reset`);
        its rows are the agents ``(last_swarm[k], last_agent[k])``.
    last_swarm, last_agent : int arrays, shape (n,), or None
    """

    def __init__(self, config: SwarmConfig, n_swarms: int) -> None:
        self.config = config
        self.n_swarms = int(n_swarms)
        self.capacity = config.max_agents
        self.model = agent_model(config)
        self.filter = PHDFilter(
            self.model,
            self.n_swarms * self.capacity,
            birth_threshold=config.observer.birth_threshold,
            seed_empty=True,
        )
        self.last_scan: Scan | None = None
        self.last_swarm: np.ndarray | None = None
        self.last_agent: np.ndarray | None = None

    @property
    def intensity(self) -> GaussianMixture:
        """The posteriors of every swarm and agent id, batch ``(B C,)`` (row ``b C + i``)."""
        return self.filter.intensity

    def rows(self, b: int | np.ndarray, ids: np.ndarray) -> np.ndarray:
        """The filter rows ``b C + ids`` of agents ``ids`` of swarm(s) ``b`` (int array)."""
        return np.asarray(b, dtype=np.int64) * self.capacity + np.asarray(ids, dtype=np.int64)

    def swarm_intensity(self, b: int) -> GaussianMixture:
        """Swarm ``b``'s posteriors, batch ``(C,)`` by agent id (a copy)."""
        lo = int(b) * self.capacity
        mix = self.filter.intensity
        return GaussianMixture(
            mix.weights[lo : lo + self.capacity].copy(),
            mix.means[lo : lo + self.capacity].copy(),
            mix.covs[lo : lo + self.capacity].copy(),
            validate=False,
        )

    def reset(self, sim: BatchSimulator, idx: np.ndarray) -> None:
        """Restart the filters of swarms ``idx`` (int array; their agents already drawn).

        Their filters forget intensity and pending births, then every alive agent of those
        swarms scans once and its filter starts from that scan (the single observer's reset).
        The other swarms' filters and pending births are untouched.
        """
        idx = np.asarray(idx, dtype=np.int64)
        C = self.capacity
        rows = (idx[:, None] * C + np.arange(C)).ravel()
        self.filter.clear(rows)
        swarms = np.zeros(self.n_swarms, dtype=bool)
        swarms[idx] = True
        self._scan_and_step(sim, swarms)

    def observe(self, sim: BatchSimulator) -> None:
        """Scan with every alive agent of every swarm and step their filters (one batched
        scan); the filters of ids that are not alive (dead or unborn) are forgotten.

        Forgetting them first (:meth:`PHDFilter.clear`) gives the single observer's result,
        which clears them after the step: a step reads and writes the alive rows only. The
        pending births then all belong to the rows that run, and nothing is merged.
        """
        self.filter.clear(np.flatnonzero(~sim.alive.ravel()))
        self._scan_and_step(sim, None)

    def _scan_and_step(self, sim: BatchSimulator, swarms: np.ndarray | None) -> None:
        """One :func:`agent_scans` of ``swarms`` (default all) and the step of their rows."""
        sen = self.config.sensing
        scan, sb, si = agent_scans(
            sim.states,
            sim.alive,
            sim.streams,
            detection_prob=sen.detection_prob,
            noise_std=sen.noise_std,
            sensing_range=sen.sensing_range,
            clutter_rate=sen.clutter_rate,
            swarms=swarms,
        )
        self.last_scan, self.last_swarm, self.last_agent = scan, sb, si
        if sb.size == 0:
            return
        self.filter.step(
            scan.measurements,
            scan.mask,
            rows=sb * self.capacity + si,
            sensors=sim.states[sb, si, :2],
            sensing_range=sen.sensing_range,
            gate=SCAN_GATE,
            keep_other_pending=True,
        )
