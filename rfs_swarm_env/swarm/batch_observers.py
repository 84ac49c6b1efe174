"""The batched simulator's central observers: one GM-PHD filter per swarm, one batched scan.

:class:`BatchCentralPHD` is :class:`~rfs_swarm_env.swarm.observers.CentralPHDObserver` with a
leading swarm axis: the same model (:func:`~rfs_swarm_env.swarm.observers.central_model`), the
same global sensor (missed detections, Gaussian noise, Poisson clutter uniform over the arena,
:mod:`~rfs_swarm_env.swarm.sensing`), the same known-input prediction and the same commander's
group statistics, for all ``B`` swarms in one call of the compiled GM-PHD scan
(:func:`rfs_swarm_env.gm.phd.scan`). Each swarm's draws come from its own stream
(:mod:`rfs_swarm_env._kernels.random`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env._kernels import random_ragged
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd import scan as phd_scan
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.observers import (
    SCAN_GATE,
    central_model,
    filter_groups,
    known_input_means,
    start_intensity,
)
from rfs_swarm_env.swarm.sensing import pack
from rfs_swarm_env.utils.arrays import identities

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.batch import BatchSimulator

__all__ = ["BatchCentralPHD", "global_scans"]


def global_scans(
    positions: np.ndarray,
    alive: np.ndarray,
    streams: np.ndarray,
    *,
    detection_prob: float,
    noise_std: float,
    clutter_rate: float,
    bounds: tuple[float, float, float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One global scan per swarm (the model of :func:`rfs_swarm_env.swarm.sensing.global_scan`).

    Parameters
    ----------
    positions : array, shape (B, C, 2)
        Agent positions, m.
    alive : bool array, shape (B, C)
    streams : uint64 array, shape (B, 4)
        The swarms' random streams (advanced).
    detection_prob, noise_std, clutter_rate
        p_d, sigma (m), lambda_c (false alarms per scan, uniform over the arena).
    bounds : (x_min, x_max, y_min, y_max)

    Returns
    -------
    measurements (B, M, 2), mask (B, M), source (B, M): detections (in id order, source the
    agent id) then clutter (source -1) per swarm, padded to the largest count ``M``.
    """
    B, C = alive.shape
    u = streams_rng.random(streams, np.empty((B, C)))
    e = streams_rng.standard_normal(streams, np.empty((B, C, 2)))
    det_b, det_i = np.nonzero(alive & (u < detection_prob))
    z_det = positions[det_b, det_i] + noise_std * e[det_b, det_i]
    n_c = np.zeros(B, dtype=np.int64)
    if clutter_rate > 0:
        n_c = streams_rng.poisson(streams, np.full(B, clutter_rate), n_c)
    m_c = int(n_c.max()) if B else 0
    x0, x1, y0, y1 = bounds
    clut_b = np.zeros(0, dtype=np.int64)
    z_clut = np.zeros((0, 2))
    if m_c:
        uc, _ = random_ragged.ragged(streams, n_c, 2, 0, m_c)
        clut_b, slot = np.nonzero(np.arange(m_c)[None, :] < n_c[:, None])
        lo, span = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
        z_clut = lo + span * uc[clut_b, slot]
    sensor = np.concatenate([det_b, clut_b])
    values = np.concatenate([z_det, z_clut])
    source = np.concatenate([det_i, np.full(clut_b.size, -1, dtype=np.int64)])
    return pack(sensor, values, source, B)


class BatchCentralPHD:
    """The central GM-PHD filters of ``B`` swarms (see the module docstring).

    Attributes
    ----------
    intensity : GaussianMixture, batch (B,), J = observer.max_components slots
    labels : int array, shape (B, J)
        Group of each component in the last estimate (-1: zero weight or none yet).
    """

    def __init__(self, config: SwarmConfig, n_swarms: int) -> None:
        self.config = config
        self.model = central_model(config)
        j = max(config.observer.max_components, 1)
        self.intensity = GaussianMixture(
            np.zeros((n_swarms, j)),
            np.zeros((n_swarms, j, 4)),
            identities((n_swarms, j), 4),
            validate=False,
        )
        self.labels = np.full((n_swarms, j), -1, dtype=np.int64)

    def reset(self, idx: np.ndarray, prior: GaussianMixture, n0: int) -> None:
        """Start the filters of swarms ``idx`` from ``prior`` (K, 4) scaled to ``n0`` agents."""
        start = start_intensity(prior, n0, self.config)  # as CentralPHDObserver.reset
        self.intensity.weights[idx] = start.weights
        self.intensity.means[idx] = start.means
        self.intensity.covs[idx] = start.covs
        self.labels[idx] = -1

    def observe(self, sim: BatchSimulator) -> None:
        """Scan every swarm with the global sensor and step its filter (one batched scan)."""
        cfg, sen = self.config, self.config.sensing
        meas, mask, _ = global_scans(
            sim.states[..., :2],
            sim.alive,
            sim.streams,
            detection_prob=sen.global_detection_prob,
            noise_std=sen.global_noise_std,
            clutter_rate=sen.global_clutter_rate,
            bounds=cfg.dynamics.arena,
        )
        prev = self.intensity
        means = known_input_means(
            prev.means, self.labels, sim.group_estimate.means, sim.last_command,
            sim.group_radii, cfg,
        )  # fmt: skip
        batch = GaussianMixture(prev.weights, means, prev.covs, validate=False)
        post, _ = phd_scan(self.model, batch, meas, mask, gate=SCAN_GATE)
        self.intensity = GaussianMixture(
            np.ascontiguousarray(post.weights),
            np.ascontiguousarray(post.means),
            np.ascontiguousarray(post.covs),
            validate=False,
        )

    def commander_groups(
        self,
        sim: BatchSimulator,
        previous: GaussianMixture,
        *,
        predict: bool = True,
        rows: np.ndarray | None = None,
    ) -> tuple[GaussianMixture, np.ndarray]:
        """:meth:`CentralPHDObserver.commander_groups` per swarm: the groups (B, K) and the join
        radii (B, K) (:func:`.observers.filter_groups`); only the swarms in ``rows``
        (default all) take the new component labels."""
        groups, labels, radii = filter_groups(sim, self.intensity, previous, predict=predict)
        self.labels = labels if rows is None else np.where(rows[:, None], labels, self.labels)
        return groups, sim.group_radii if radii is None else radii
