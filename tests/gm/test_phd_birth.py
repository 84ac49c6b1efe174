"""Measurement-driven birth (rfs_swarm_env.gm.phd_birth)."""

from __future__ import annotations

import numpy as np
import pytest
from phd_loops import vo_ma_model

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture


def test_birth_from_measurements_weights_means_covariances():
    model = vo_ma_model(
        adaptive_birth=True, adaptive_birth_rate=0.5, adaptive_birth_velocity_std=7.0
    )
    Z = np.array([[[1.0, 2.0], [3.0, 4.0], [9.0, 9.0]]])
    mask = np.array([[True, True, False]])
    u = np.array([[0.9, 0.3, 0.7]])
    birth = phd.birth_from_measurements(model, Z, mask, u)
    np.testing.assert_allclose(birth.weights, [[0.9 * 0.5 / 1.2, 0.3 * 0.5 / 1.2, 0.0]])
    np.testing.assert_allclose(birth.means[0, :2], [[1.0, 2.0, 0, 0], [3.0, 4.0, 0, 0]])
    np.testing.assert_allclose(birth.covs[0, 0], np.diag([100.0, 100.0, 49.0, 49.0]))
    # sum u below nu_b: capped by u itself
    low = phd.birth_from_measurements(model, Z, mask, np.array([[0.1, 0.05, 0.0]]))
    np.testing.assert_allclose(low.weights, [[0.1, 0.05, 0.0]])


def test_empty_filters_take_every_measurement_as_a_birth():
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.1)
    Z = np.zeros((2, 3, 2))
    mask = np.array([[True, True, False], [True, True, True]])
    u = np.array([[0.9, 0.3, 0.7], [0.5, 0.5, 0.5]])
    birth = phd.birth_from_measurements(model, Z, mask, u, empty=np.array([True, False]))
    np.testing.assert_array_equal(birth.weights[0], [0.9, 0.3, 0.0])
    np.testing.assert_allclose(birth.weights[1], 0.5 * 0.1 / 1.5)
    with pytest.raises(ValueError, match="empty"):
        phd.birth_from_measurements(model, Z, mask, u, empty=np.ones(3, bool))


def test_compact_births_keeps_order_and_pads():
    w = np.array([[0.0, 0.2, 1e-9, 0.3], [0.5, 0.0, 0.0, 0.0]])
    means = np.arange(2 * 4 * 4, dtype=float).reshape(2, 4, 4)
    covs = np.broadcast_to(2.0 * np.eye(4), (2, 4, 4, 4)).copy()
    out = phd.compact_births(GaussianMixture(w, means, covs), 1e-6)
    np.testing.assert_array_equal(out.weights, [[0.2, 0.3], [0.5, 0.0]])
    np.testing.assert_array_equal(out.means[0], means[0, [1, 3]])
    np.testing.assert_array_equal(out.means[1, 1], np.zeros(4))
    np.testing.assert_array_equal(out.covs[1, 1], np.eye(4))


def test_births_for_rows_reindexes_and_zeroes_the_missing():
    w = np.array([[0.1, 0.2], [0.3, 0.4]])
    means = np.arange(16, dtype=float).reshape(2, 2, 4)
    births = GaussianMixture(w, means, np.broadcast_to(np.eye(4), (2, 2, 4, 4)).copy())
    out = phd.births_for_rows(births, np.array([2, 5]), np.array([1, 2, 5, 7]))
    np.testing.assert_array_equal(out.weights, [[0, 0], [0.1, 0.2], [0.3, 0.4], [0, 0]])
    np.testing.assert_array_equal(out.means[2], means[1])
    with pytest.raises(ValueError, match="rows"):
        phd.births_for_rows(births, np.array([2]), np.array([2]))
    assert phd.births_for_rows(births, np.array([2, 5]), np.array([2, 5])) is births  # no copy


def test_births_do_not_depend_on_the_padding_of_the_batch():
    # the unexplained total is a left-to-right sum: padding a row with masked slots (here past
    # numpy's 8-wide pairwise blocks) gives the same bits, so a filter inside a wide batch
    # births exactly what it births alone
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.05)
    rng = np.random.default_rng(3)
    M = 11
    Z = rng.uniform(-50, 50, size=(1, M, 2))
    u = rng.uniform(0.1, 1.0, size=(1, M))
    alone = phd.birth_from_measurements(model, Z, np.ones((1, M), bool), u)
    pad = 13
    Zp = np.concatenate([Z, np.zeros((1, pad, 2))], axis=1)
    up = np.concatenate([u, np.zeros((1, pad))], axis=1)
    mask = np.arange(M + pad)[None, :] < M
    padded = phd.birth_from_measurements(model, Zp, mask, up)
    np.testing.assert_array_equal(padded.weights[:, :M], alone.weights)
    np.testing.assert_array_equal(padded.means[:, :M], alone.means)
    assert np.all(padded.weights[:, M:] == 0.0)
    # the scale is nu_b / sum u (the rate is below the total), in the sequential order
    want = u[0] * min(1.0, 0.05 / sum(u[0].tolist()))
    np.testing.assert_array_equal(alone.weights[0], want)


@pytest.mark.parametrize("threshold", [0.0, 0.02, 0.5, 2.0])
def test_births_made_above_a_threshold_equal_the_compacted_births(threshold):
    # the births of weight > threshold only (PHDFilter.step): the bits of compact_births of
    # the full births, a model with a general H^+ included (nothing kept: width 0)
    rng = np.random.default_rng(8)
    for model in (
        vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.7),
        phd.PHDModel(
            F=np.eye(3), Q=0.1 * np.eye(3), H=rng.normal(size=(2, 3)), R=0.3 * np.eye(2),
            survival_prob=0.9, detection_prob=0.8, clutter_intensity=1e-3,
            birth=GaussianMixture.empty(3), adaptive_birth=True,
        ),
    ):  # fmt: skip
        B, M = 6, 9
        Z = rng.uniform(-50, 50, size=(B, M, 2))
        mask = rng.random((B, M)) < 0.7
        u = rng.uniform(0.0, 1.0, size=(B, M))
        empty = rng.random(B) < 0.3
        full = phd.birth_from_measurements(model, Z, mask, u, empty=empty)
        want = phd.compact_births(full, threshold)
        got = phd.birth_from_measurements(model, Z, mask, u, empty=empty, threshold=threshold)
        for key in ("weights", "means", "covs"):
            a, b = getattr(got, key), getattr(want, key)
            assert a.shape == b.shape
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="threshold"):
        phd.birth_from_measurements(model, Z, mask, u, threshold=-1.0)
