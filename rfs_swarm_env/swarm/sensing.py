"""Vectorized detection with missed detections, Gaussian position noise and Poisson clutter.

Measurement model (the GM-PHD filter's, MATH.md §6): a sensor at ``s`` with range ``r`` detects
each agent at ``p`` with ``||p - s|| <= r`` independently with probability ``p_d``; a detection
is ``z = p + e``, ``e ~ N(0, sigma^2 I_2)``. Each scan adds ``Poisson(lambda_c)`` false alarms
uniform over the sensed region, so the clutter intensity is ``kappa = lambda_c / |region|``
(:attr:`Scan.clutter_intensity`).

- :func:`agent_scan`: every agent is a sensor; its region is its sensing disc (the whole disc,
  even where it crosses a wall, so ``kappa = lambda_c / (pi r^2)`` exactly). An agent does not
  detect itself. Neighbour pairs come from a k-d tree (``scipy.spatial.cKDTree.query_pairs``),
  so no ``N x N`` distance matrix is built.
- :func:`global_scan`: the commander's sensor; its region is the arena rectangle.

The output is padded for :func:`rfs_swarm_env.gm.phd.update`: ``measurements (B, M, 2)`` and
``mask (B, M)`` with ``M`` the largest count of any sensor, plus ground-truth labels (``source``:
the index of the detected agent, ``-1`` for clutter) for evaluation and tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Scan", "agent_scan", "global_scan", "neighbour_pairs", "pack"]


@dataclass(frozen=True, eq=False)
class Scan:
    """Padded measurements of ``B`` sensors.

    Attributes
    ----------
    measurements : array, shape (B, M, 2)
        Measured positions, m (zero in padding slots).
    mask : array of bool, shape (B, M)
        Which slots hold a measurement.
    source : array of int, shape (B, M)
        Index (into the ``positions`` given to the scan) of the detected agent; ``-1`` for clutter
        and padding.
    clutter_intensity : float
        kappa, false alarms per m^2 (uniform over each sensor's region).
    """

    measurements: np.ndarray
    mask: np.ndarray
    source: np.ndarray
    clutter_intensity: float

    @property
    def counts(self) -> np.ndarray:
        """Number of measurements per sensor, shape (B,)."""
        return self.mask.sum(axis=1)

    @property
    def n_sensors(self) -> int:
        """B."""
        return int(self.mask.shape[0])


def pack(
    sensor: np.ndarray, values: np.ndarray, source: np.ndarray, n_sensors: int, min_slots: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scatter a flat list of measurements into padded per-sensor rows (no Python loop).

    Parameters
    ----------
    sensor : int array, shape (T,)
        Sensor index of each measurement.
    values : array, shape (T, 2)
    source : int array, shape (T,)
    n_sensors : int
        B.
    min_slots : int
        Minimum row length M.

    Returns
    -------
    measurements (B, M, 2), mask (B, M), source (B, M); rows keep the input order.
    """
    counts = np.bincount(sensor, minlength=n_sensors) if sensor.size else np.zeros(n_sensors, int)
    m = max(int(counts.max()) if n_sensors else 0, min_slots)
    out = np.zeros((n_sensors, m, 2))
    mask = np.zeros((n_sensors, m), dtype=bool)
    src = np.full((n_sensors, m), -1, dtype=np.int64)
    if sensor.size:
        order = np.argsort(sensor, kind="stable")
        s_sorted = sensor[order]
        start = np.cumsum(counts) - counts
        slot = np.arange(sensor.size) - start[s_sorted]
        out[s_sorted, slot] = values[order]
        mask[s_sorted, slot] = True
        src[s_sorted, slot] = source[order]
    return out, mask, src


def neighbour_pairs(positions: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs ``(i, j)``, ``i != j``, with ``||p_i - p_j|| <= radius``.

    Uses a k-d tree; cost ~ O(N log N + pairs). Returns ``(observer i, target j)`` int arrays.
    """
    n = positions.shape[0]
    if n < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    return i.astype(np.int64), j.astype(np.int64)


def _check(
    positions: np.ndarray,
    detection_prob: float,
    noise_std: float,
    clutter: float,
    sensing_range: float | None = None,
) -> None:
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions must be finite")
    check_sensor(detection_prob, noise_std, clutter, sensing_range)


def check_sensor(
    detection_prob: float,
    noise_std: float,
    clutter_rate: float,
    sensing_range: float | None = None,
) -> None:
    """``ValueError`` for sensor parameters outside their ranges: ``p_D`` in [0, 1], noise std
    and clutter rate finite and >= 0, and (for a sensor with a range; ``None``: the global
    sensor, which has none) the sensing range finite and > 0."""
    if not 0.0 <= detection_prob <= 1.0:
        raise ValueError(f"detection_prob must be in [0, 1], got {detection_prob}")
    if not noise_std >= 0 or not np.isfinite(noise_std):
        raise ValueError(f"noise_std must be finite and >= 0, got {noise_std}")
    if not clutter_rate >= 0 or not np.isfinite(clutter_rate):
        raise ValueError(f"clutter_rate must be finite and >= 0, got {clutter_rate}")
    if sensing_range is not None and not (np.isfinite(sensing_range) and sensing_range > 0):
        raise ValueError(f"sensing_range must be finite and > 0, got {sensing_range}")


def disc_points(
    centres: np.ndarray, radius: float, u_radius: np.ndarray, u_angle: np.ndarray
) -> np.ndarray:
    """Points uniform on the discs of ``radius`` around ``centres (K, 2)`` from two uniforms
    each, ``u_radius, u_angle (K,)``: ``c + radius sqrt(u_r) (cos 2 pi u_a, sin 2 pi u_a)``
    (the false alarms of a sensor)."""
    rad = radius * np.sqrt(u_radius)
    ang = 2.0 * np.pi * u_angle
    return centres + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)


def agent_scan(
    positions: np.ndarray,
    rng: np.random.Generator,
    *,
    detection_prob: float,
    noise_std: float,
    sensing_range: float,
    clutter_rate: float,
    min_slots: int = 0,
) -> Scan:
    """One scan of every agent's own sensor.

    Parameters
    ----------
    positions : array, shape (N, 2)
        Alive agents' positions, m (each is a sensor and a possible target).
    rng : numpy.random.Generator
    detection_prob : float
        p_d within range.
    noise_std : float
        sigma, m.
    sensing_range : float
        r, m.
    clutter_rate : float
        lambda_c, expected false alarms per agent scan.
    min_slots : int
        Minimum padded row length.

    Returns
    -------
    Scan with B = N; ``clutter_intensity = lambda_c / (pi r^2)``.
    """
    p = np.asarray(positions, dtype=np.float64)
    _check(p, detection_prob, noise_std, clutter_rate, sensing_range)
    n = p.shape[0]
    obs, tgt = neighbour_pairs(p, sensing_range)
    hit = rng.random(obs.size) < detection_prob
    obs, tgt = obs[hit], tgt[hit]
    z_det = p[tgt] + noise_std * rng.standard_normal((tgt.size, 2))
    n_clutter = rng.poisson(clutter_rate, size=n) if clutter_rate > 0 else np.zeros(n, int)
    c_obs = np.repeat(np.arange(n), n_clutter)
    u_radius = rng.random(c_obs.size)
    z_clut = disc_points(p[c_obs], sensing_range, u_radius, rng.random(c_obs.size))
    sensor = np.concatenate([obs, c_obs])
    values = np.concatenate([z_det, z_clut])
    source = np.concatenate([tgt, np.full(c_obs.size, -1, dtype=np.int64)])
    meas, mask, src = pack(sensor, values, source, n, min_slots)
    return Scan(meas, mask, src, clutter_rate / (np.pi * sensing_range**2))


def global_scan(
    positions: np.ndarray,
    rng: np.random.Generator,
    *,
    detection_prob: float,
    noise_std: float,
    clutter_rate: float,
    bounds: tuple[float, float, float, float],
    min_slots: int = 0,
) -> Scan:
    """One scan of the commander's global sensor over the arena ``bounds``.

    Parameters
    ----------
    positions : array, shape (N, 2)
        Alive agents' positions, m.
    rng : numpy.random.Generator
    detection_prob, noise_std, clutter_rate
        p_d, sigma (m), lambda_c (false alarms per scan, uniform over the arena).
    bounds : (x_min, x_max, y_min, y_max)
        Arena, m.

    Returns
    -------
    Scan with B = 1; ``clutter_intensity = lambda_c / area``.
    """
    p = np.asarray(positions, dtype=np.float64)
    _check(p, detection_prob, noise_std, clutter_rate)
    x_min, x_max, y_min, y_max = bounds
    area = (x_max - x_min) * (y_max - y_min)
    if not area > 0:
        raise ValueError(f"bounds must have positive area, got {bounds}")
    det = np.flatnonzero(rng.random(p.shape[0]) < detection_prob)
    z_det = p[det] + noise_std * rng.standard_normal((det.size, 2))
    n_c = int(rng.poisson(clutter_rate)) if clutter_rate > 0 else 0
    z_clut = rng.uniform((x_min, y_min), (x_max, y_max), size=(n_c, 2))
    values = np.concatenate([z_det, z_clut])
    source = np.concatenate([det, np.full(n_c, -1, dtype=np.int64)])
    sensor = np.zeros(values.shape[0], dtype=np.int64)
    meas, mask, src = pack(sensor, values, source, 1, min_slots)
    return Scan(meas, mask, src, clutter_rate / area)
