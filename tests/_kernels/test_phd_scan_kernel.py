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


@pytest.mark.parametrize("gate", [np.inf, 50.0])
def test_scan_pair_table_run_by_run_equals_one_run_bit_for_bit(gate, monkeypatch):
    """The scan's table of gated pairs, filled and finished run by run (``PAIR_TABLE = 0``:
    runs of four measurements, the survivors' arrays grown at every run), gives the bits of one
    run over all measurements (the filter body in Python, its helpers compiled)."""
    from rfs_swarm_env.gm import phd
    from rfs_swarm_env.gm.mixture import GaussianMixture

    rng = np.random.default_rng(3)
    b, j, n_t = 2, 40, 90
    targets = rng.uniform(-3, 3, (b, n_t, 2))
    means = np.zeros((b, j, 4))
    means[:, :, :2] = targets[:, :j] + 0.05 * rng.normal(size=(b, j, 2))
    covs = np.broadcast_to(np.diag([0.05, 0.05, 0.1, 0.1]), (b, j, 4, 4)).copy()
    prior = GaussianMixture(rng.uniform(0.3, 1.0, (b, j)), means, covs, validate=False)
    model = phd.PHDModel.constant_velocity(
        0.1, 1.0, 0.1, 0.97, 0.9, 0.05, prune_threshold=1e-9, max_components=60
    )
    z = targets + 0.1 * rng.normal(size=targets.shape)
    mask = rng.random((b, n_t)) < 0.9
    calls = []
    monkeypatch.setattr(k, "scan", lambda *a, **kw: calls.append(a))
    phd.scan(model, prior, z, mask, gate=gate)  # records the kernel's arguments only
    src, n_src, mdl, sensing, meas, params, jmax, _ = calls[0]

    def run(table):
        monkeypatch.setattr(k, "PAIR_TABLE", table)
        out = (np.zeros((b, jmax)), np.zeros((b, jmax, 4)), np.zeros((b, jmax, 4, 4)),
               np.zeros((b, n_t)), np.zeros(b, dtype=np.int64))  # fmt: skip
        for f in range(b):
            args = (f, src, n_src[f], mdl, sensing, meas, params, jmax, out, 4, 2)
            assert k._scan_filter.py_func(*args) == k.OK
        return out

    one, runs = run(10**9), run(0)
    assert np.count_nonzero(one[0] > 0.0) > 20  # a non-trivial posterior
    for x, y in zip(one, runs, strict=True):
        np.testing.assert_array_equal(x, y)
