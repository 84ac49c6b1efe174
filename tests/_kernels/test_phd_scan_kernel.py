"""Helpers of the compiled GM-PHD scan (rfs_swarm_env._kernels.phd) against plain loops."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from rfs_swarm_env._kernels import linalg
from rfs_swarm_env._kernels import phd as k


@njit(cache=False)
def _sequential_lse(lk, terms):
    """``lse(lk, t_1, t_2, ...)`` by ``lse_add``, one term after the other, none skipped."""
    acc = lk
    for t in terms:
        acc = linalg.lse_add(acc, t)
    return acc


@pytest.mark.parametrize("n_on", [0, 1, 3, 4, 5, 9])
@pytest.mark.parametrize("lk", [-np.inf, -9.2, 0.0, 3.5])
def test_denominators_equal_the_sequential_log_sum_exp_bit_for_bit(n_on, lk):
    rng = np.random.default_rng(n_on)
    n_z = n_on + 2
    zs = rng.permutation(n_z)[:n_on].astype(np.int64)
    cnt = np.zeros(n_z, dtype=np.int64)
    cnt[zs] = rng.integers(0, 12, n_on)
    cnt[zs[:1]] = 0  # a measurement that nothing explains
    zoff = np.zeros(n_z, dtype=np.int64)
    zoff[zs] = np.concatenate([[0], np.cumsum(cnt[zs])[:-1]]) if n_on else []
    # terms from dominant to negligible (skipped by the cut), and gated-in -inf ones
    pt = rng.choice([1.0, -5.0, -30.0, -45.0, -80.0, -800.0], cnt.sum() + 1)
    pt += rng.uniform(-1.0, 1.0, pt.size)
    pt[rng.random(pt.size) < 0.1] = -np.inf
    lden = np.full(n_z, 7.0)
    k._denominators(pt, zoff, cnt, zs, n_on, lk, lden)
    for z in range(n_z):
        if z in zs:
            expect = _sequential_lse(lk, pt[zoff[z] : zoff[z] + cnt[z]])
            assert lden[z] == expect or (np.isneginf(lden[z]) and np.isneginf(expect))
        else:
            assert lden[z] == 7.0  # untouched
