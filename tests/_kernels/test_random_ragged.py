"""Tests of rfs_swarm_env._kernels.random_ragged: ragged draws against the scalar draws of
each stream, row by row (the reference), threaded against serial, and the Poisson law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from test_random import _normals  # the fillers' normals of one stream, from scalar pairs

from rfs_swarm_env._kernels import random as rnd
from rfs_swarm_env._kernels import random_ragged as rr
from rfs_swarm_env._kernels import threads


def test_ragged_draws_use_only_each_streams_own_count() -> None:
    streams = rnd.seed_streams([5, 6, 7])
    counts = np.array([2, 0, 3])
    s = streams.copy()
    u, z = rr.ragged(s, counts, 1, 2, 4)
    ref = streams.copy()
    for b in range(3):
        for j in range(counts[b]):
            assert u[b, j, 0] == rnd.uniform(ref, b)
            np.testing.assert_array_equal(z[b, j], _normals(ref, b, 2))
        assert np.all(u[b, counts[b] :] == 0.0) and np.all(z[b, counts[b] :] == 0.0)
    np.testing.assert_array_equal(s, ref)  # every stream advanced by its own records only
    with pytest.raises(ValueError, match="counts"):
        rr.ragged(streams, np.array([5, 0, 0]), 1, 2, 4)


def test_ragged_poisson_counts_use_only_each_streams_own_count() -> None:
    streams = rnd.seed_streams([8, 9, 10, 11])
    counts = np.array([3, 0, 5, 1])
    lam = np.array([0.7, 2.0, 25.0, 0.0])
    s = streams.copy()
    out = rr.poisson_ragged(s, counts, lam, 6)
    assert out.shape == (4, 6) and out.dtype == np.int64
    ref = streams.copy()
    for b in range(4):
        want = [rnd.poisson_one(ref, b, lam[b]) for _ in range(counts[b])]
        np.testing.assert_array_equal(out[b, : counts[b]], want)
        assert np.all(out[b, counts[b] :] == 0)
    np.testing.assert_array_equal(s, ref)  # every stream advanced by its own draws only
    np.testing.assert_array_equal(out[3], 0)  # lam = 0: zero counts
    # a scalar mean is every stream's; threaded == serial
    big = rnd.seed_streams(np.random.SeedSequence(7).spawn(64))
    n = np.random.default_rng(0).integers(0, 2000, 64)
    previous = threads.set_policy(0)
    try:
        threaded = rr.poisson_ragged(big.copy(), n, 1.5, 2000)
    finally:
        threads.set_policy(previous)
    previous = threads.set_policy(None)
    try:
        serial = rr.poisson_ragged(big.copy(), n, np.full(64, 1.5), 2000)
    finally:
        threads.set_policy(previous)
    np.testing.assert_array_equal(threaded, serial)
    # the law: Poisson(1.5) (chi-square against the pmf)
    valid = np.arange(2000)[None, :] < n[:, None]
    draws = threaded[valid]
    assert np.all(threaded[~valid] == 0)
    observed = np.bincount(np.minimum(draws, 6), minlength=7)
    expected = stats.poisson.pmf(np.arange(7), 1.5)
    expected[-1] = stats.poisson.sf(5, 1.5)
    assert stats.chisquare(observed, expected * draws.size).pvalue > 1e-4
    with pytest.raises(ValueError, match="counts"):
        rr.poisson_ragged(streams, np.array([7, 0, 0, 0]), 1.0, 6)
    with pytest.raises(ValueError, match="lam"):
        rr.poisson_ragged(streams, counts, np.array([1.0, -1.0, 1.0, 1.0]), 6)
    with pytest.raises(ValueError, match="lam"):
        rr.poisson_ragged(streams, counts, np.ones(3), 6)


def test_packed_ragged_draws_are_the_padded_records_in_order() -> None:
    streams = rnd.seed_streams([12, 13, 14])
    counts = np.array([3, 0, 2])
    valid = np.arange(4)[None, :] < counts[:, None]
    u, z = rr.ragged(streams.copy(), counts, 2, 3, 4)
    up, zp = rr.ragged(streams.copy(), counts, 2, 3, packed=True)
    assert up.shape == (5, 2) and zp.shape == (5, 3)
    np.testing.assert_array_equal(up, u[valid])
    np.testing.assert_array_equal(zp, z[valid])
    k = rr.poisson_ragged(streams.copy(), counts, 4.0, 4)
    kp = rr.poisson_ragged(streams.copy(), counts, 4.0, packed=True)
    np.testing.assert_array_equal(kp, k[valid])
    # the padded width defaults to the largest count
    assert rr.ragged(streams.copy(), counts, 1, 0)[0].shape == (3, 3, 1)
    empty_u, empty_z = rr.ragged(streams.copy(), np.zeros(3, np.int64), 1, 2, packed=True)
    assert empty_u.shape == (0, 1) and empty_z.shape == (0, 2)


def test_ragged_poisson_names_a_bad_mean() -> None:
    streams = rnd.seed_streams([1, 2])  # the check of rnd.poisson, by index and value
    with pytest.raises(ValueError, match=r"lam\[0\] = -1\.0"):
        rr.poisson_ragged(streams, np.array([2, 1]), np.array([-1.0, 1.0]))
    with pytest.raises(ValueError, match=r"lam\[1\] = inf"):
        rr.poisson_ragged(streams, np.array([2, 1]), np.array([1.0, math.inf]))
