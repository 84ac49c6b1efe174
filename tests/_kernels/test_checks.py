"""_kernels.checks against numpy's isfinite / min on random arrays and views."""

import numpy as np
import pytest

from rfs_swarm_env._kernels.checks import finite_nonnegative_mixture


def _numpy(w, m, P):
    if not (np.isfinite(w).all() and np.isfinite(m).all() and np.isfinite(P).all()):
        return 1
    return 2 if w.size and w.min() < 0 else 0


@pytest.mark.parametrize("seed", range(40))
def test_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    B, J = rng.integers(0, 4, size=2)
    w = rng.uniform(0, 2, (B, J))
    m = rng.normal(size=(B, J, 4))
    P = rng.normal(size=(B, J, 4, 4))
    for k in rng.permutation(3)[: rng.integers(0, 3)]:
        arr = (w, m, P)[k]
        if arr.size:
            arr.flat[rng.integers(arr.size)] = rng.choice([np.nan, np.inf, -np.inf, -1.0])
    assert finite_nonnegative_mixture(w, m, P) == _numpy(w, m, P)
    # views: transposed and strided
    assert finite_nonnegative_mixture(w.T, m[:, ::2], P[..., ::-1]) == _numpy(
        w.T, m[:, ::2], P[..., ::-1]
    )


def test_nan_before_negative_and_empty():
    w = np.array([-1.0, 1.0])
    m = np.array([[0.0, np.nan], [0.0, 0.0]])
    assert finite_nonnegative_mixture(w, m, np.zeros((2, 2, 2))) == 1
    assert finite_nonnegative_mixture(w, np.zeros((2, 2)), np.zeros((2, 2, 2))) == 2
    e = np.zeros((0,))
    assert finite_nonnegative_mixture(e, np.zeros((0, 2)), np.zeros((0, 2, 2))) == 0


@pytest.mark.parametrize("seed", range(20))
def test_first_outside_and_first_zero_row_equal_numpy(seed):
    from rfs_swarm_env._kernels.checks import first_outside, first_zero_row

    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 3.0, rng.integers(0, 12))
    if x.size and seed % 3 == 0:
        x[rng.integers(x.size)] = np.nan
    bad = np.flatnonzero(~((x >= 0.0) & (x <= 2.0)))
    assert first_outside(x, 0.0, 2.0) == (bad[0] if bad.size else -1)
    s = rng.integers(0, 2, (rng.integers(0, 8), 4)).astype(np.uint64)
    s[s.sum(axis=1) > 1] *= np.uint64(2**63)  # large entries: no float rounding to zero
    zero = np.flatnonzero(~s.any(axis=1))
    assert first_zero_row(s) == (zero[0] if zero.size else -1)
