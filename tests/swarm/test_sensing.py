"""Tests of rfs_swarm_env.swarm.sensing: neighbour search, detection and clutter statistics."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.swarm.sensing import agent_scan, disc_points, global_scan, neighbour_pairs, pack


def _brute_pairs(p: np.ndarray, r: float) -> set[tuple[int, int]]:
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    i, j = np.nonzero((d <= r) & ~np.eye(len(p), dtype=bool))
    return set(zip(i.tolist(), j.tolist(), strict=True))


def test_neighbour_pairs_match_brute_force() -> None:
    p = np.random.default_rng(0).uniform(-5, 5, size=(300, 2))
    i, j = neighbour_pairs(p, 1.3)
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == _brute_pairs(p, 1.3)
    assert len(i) == len(_brute_pairs(p, 1.3))  # no duplicates
    assert neighbour_pairs(p[:1], 1.0)[0].size == 0


def test_pack_rows_by_sensor() -> None:
    sensor = np.array([2, 0, 2, 2, 0])
    vals = np.arange(10.0).reshape(5, 2)
    src = np.array([10, 11, 12, 13, 14])
    m, mask, s = pack(sensor, vals, src, 4, min_slots=1)
    assert m.shape == (4, 3, 2)
    np.testing.assert_array_equal(mask.sum(1), [2, 0, 3, 0])
    np.testing.assert_array_equal(m[2, :3], vals[[0, 2, 3]])  # input order kept
    np.testing.assert_array_equal(s[0, :2], [11, 14])
    assert np.all(s[~mask] == -1) and np.all(m[~mask] == 0)


def test_agent_scan_detection_rate_noise_and_labels() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(-4, 4, size=(200, 2))
    pd, sigma, r = 0.7, 0.05, 1.0
    n_pairs = len(_brute_pairs(p, r))
    hits = 0
    errors = []
    scans = 30
    for _ in range(scans):
        scan = agent_scan(
            p, rng, detection_prob=pd, noise_std=sigma, sensing_range=r, clutter_rate=0.0
        )
        real = scan.mask & (scan.source >= 0)
        hits += real.sum()
        obs, slot = np.nonzero(real)
        tgt = scan.source[obs, slot]
        assert np.all(tgt != obs)  # an agent does not detect itself
        assert np.all(np.linalg.norm(p[tgt] - p[obs], axis=1) <= r)
        errors.append(scan.measurements[obs, slot] - p[tgt])
    n = n_pairs * scans
    assert abs(hits - pd * n) < 4 * np.sqrt(n * pd * (1 - pd))  # binomial, 4 sigma
    err = np.concatenate(errors)
    assert err.std() == pytest.approx(sigma, rel=0.03)
    assert np.all(np.abs(err.mean(0)) < 4 * sigma / np.sqrt(len(err)))


def test_agent_scan_clutter_rate_and_uniformity() -> None:
    rng = np.random.default_rng(2)
    p = np.stack([np.arange(50) * 10.0, np.zeros(50)], axis=1)  # far apart: clutter only
    lam, r = 3.0, 2.0
    counts, radii = [], []
    for _ in range(40):
        scan = agent_scan(
            p, rng, detection_prob=1.0, noise_std=0.1, sensing_range=r, clutter_rate=lam
        )
        assert np.all(scan.source[scan.mask] == -1)
        counts.append(scan.counts)
        obs, slot = np.nonzero(scan.mask)
        radii.append(np.linalg.norm(scan.measurements[obs, slot] - p[obs], axis=1))
        assert scan.clutter_intensity == pytest.approx(lam / (np.pi * r * r))
    c = np.concatenate(counts)
    assert c.mean() == pytest.approx(lam, abs=4 * np.sqrt(lam / c.size))
    assert c.var() == pytest.approx(lam, rel=0.15)  # Poisson: variance = mean
    rad = np.concatenate(radii)
    assert rad.max() <= r
    # uniform over the disc: P(rho <= r/2) = 1/4
    frac = np.mean(rad <= r / 2)
    assert frac == pytest.approx(0.25, abs=4 * np.sqrt(0.25 * 0.75 / rad.size))


def test_global_scan_rates() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-5, 5, size=(100, 2))
    bounds = (-10.0, 10.0, -5.0, 5.0)
    det, clut = 0, []
    for _ in range(200):
        s = global_scan(p, rng, detection_prob=0.8, noise_std=0.1, clutter_rate=6.0, bounds=bounds)
        assert s.measurements.shape[0] == 1
        real = s.mask & (s.source >= 0)
        det += real.sum()
        c = s.measurements[s.mask & (s.source < 0)]
        clut.append(len(c))
        assert np.all((c[:, 0] >= -10) & (c[:, 0] <= 10) & (c[:, 1] >= -5) & (c[:, 1] <= 5))
    n = 100 * 200
    assert abs(det - 0.8 * n) < 4 * np.sqrt(n * 0.8 * 0.2)
    assert np.mean(clut) == pytest.approx(6.0, abs=4 * np.sqrt(6.0 / 200))
    assert s.clutter_intensity == pytest.approx(6.0 / 200.0)


_AGENT = dict(detection_prob=0.5, noise_std=0.1, sensing_range=1.0, clutter_rate=0.0)
_GLOBAL = dict(detection_prob=0.5, noise_std=0.1, clutter_rate=0.0, bounds=(0, 1, 0, 1))


def test_empty_swarm() -> None:
    rng = np.random.default_rng(4)
    s = agent_scan(np.zeros((0, 2)), rng, **{**_AGENT, "detection_prob": 0.9, "clutter_rate": 1.0})
    assert s.measurements.shape == (0, 0, 2)
    g = global_scan(np.zeros((0, 2)), rng, **{**_GLOBAL, "detection_prob": 0.9})
    assert g.mask.shape == (1, 0)


@pytest.mark.parametrize(
    ("scan", "positions", "bad", "match"),
    [
        (global_scan, np.zeros((3, 2)), {"detection_prob": 1.2}, "detection_prob"),
        (agent_scan, np.zeros((3, 3)), {}, "positions"),
        (agent_scan, np.full((2, 2), np.nan), {}, "finite"),
        (agent_scan, np.zeros((2, 2)), {"sensing_range": 0.0}, "sensing_range"),
        (agent_scan, np.zeros((2, 2)), {"sensing_range": np.inf}, "sensing_range"),
        (global_scan, np.zeros((2, 2)), {"clutter_rate": -1.0}, "clutter_rate"),
    ],
)
def test_bad_inputs_name_the_parameter(scan, positions, bad, match) -> None:
    kwargs = {**(_AGENT if scan is agent_scan else _GLOBAL), **bad}
    with pytest.raises(ValueError, match=match):
        scan(positions, np.random.default_rng(4), **kwargs)


def test_disc_points_are_uniform_on_the_disc() -> None:
    """Monte Carlo: inside the disc, a quarter of the points within half the radius (area
    ratio), mean at the centre, E|x - c|^2 = r^2 / 2, angles uniform over the quadrants."""
    rng = np.random.default_rng(8)
    n, r = 200_000, 2.5
    centre = np.array([[1.0, -3.0]])
    x = disc_points(np.repeat(centre, n, axis=0), r, rng.random(n), rng.random(n))
    d = x - centre
    d2 = np.sum(d * d, axis=1)
    se = 1.0 / np.sqrt(n)
    assert d2.max() <= r * r
    assert abs(np.mean(d2 <= (r / 2) ** 2) - 0.25) < 5 * 0.433 * se
    assert abs(d2.mean() - r * r / 2) < 5 * (r * r / np.sqrt(12)) * se
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=5 * (r / 2) * se)
    quadrant = (d[:, 0] > 0).astype(int) * 2 + (d[:, 1] > 0)
    np.testing.assert_allclose(np.bincount(quadrant) / n, 0.25, atol=5 * 0.433 * se)
