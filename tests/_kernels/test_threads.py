"""The one thread policy (rfs_swarm_env._kernels.threads)."""

from __future__ import annotations

import os

import numba
import numpy as np
import pytest
from numba import prange

from rfs_swarm_env._kernels import threads


def _row_sums(x, out):
    for i in prange(x.shape[0]):
        s = 0.0
        for j in range(x.shape[1]):
            s += x[i, j]
        out[i] = s


ROW_SUMS = threads.ParallelKernel(_row_sums)


def test_small_work_and_single_task_run_serial() -> None:
    limit = threads.PARALLEL_MIN_WORK
    assert limit is not None
    assert not threads.use_threads(limit - 1, 100)
    assert not threads.use_threads(10 * limit, 1)
    assert threads.use_threads(limit, 100) == (numba.get_num_threads() > 1)


def test_the_policy_depends_on_sizes_only(monkeypatch) -> None:
    """Not on the machine's load: the same call is threaded or serial on every run."""
    monkeypatch.setattr(os, "getloadavg", lambda: (64.0, 64.0, 64.0), raising=False)
    limit = threads.PARALLEL_MIN_WORK
    assert threads.use_threads(10 * limit, 100) == (numba.get_num_threads() > 1)


def test_both_builds_give_identical_results() -> None:
    x = np.random.default_rng(0).normal(size=(64, 1000))
    a, b = np.empty(64), np.empty(64)
    ROW_SUMS.serial(x, a)
    ROW_SUMS.parallel(x, b)
    np.testing.assert_array_equal(a, b)
    c = np.empty(64)
    ROW_SUMS(x, c, work=x.size, tasks=x.shape[0])
    np.testing.assert_array_equal(a, c)


def test_set_policy_none_means_never_threaded() -> None:
    previous = threads.set_policy(None)
    try:
        assert not threads.use_threads(10**12, 1000)
    finally:
        threads.set_policy(previous)
    assert threads.PARALLEL_MIN_WORK == previous


@pytest.mark.parametrize("bad", [-1, 1.5, True, "10"])
def test_set_policy_rejects_bad_thresholds(bad: object) -> None:
    with pytest.raises(ValueError, match="min_work"):
        threads.set_policy(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(("given", "expected"), [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")])
def test_idle_threads_sleep_unless_the_user_chose(given, expected) -> None:
    """Importing the package sets OMP_WAIT_POLICY=PASSIVE for numba's OpenMP pool, and keeps a
    value the user set; the variable is in the C environment when the pool starts."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if given is not None:
        env["OMP_WAIT_POLICY"] = given
    code = (
        "import ctypes, ctypes.util, numpy as np, rfs_swarm_env\n"
        "from rfs_swarm_env._kernels.threads import ParallelKernel\n"
        "libc = ctypes.CDLL(ctypes.util.find_library('c'))\n"
        "libc.getenv.restype = ctypes.c_char_p\n"
        "print(libc.getenv(b'OMP_WAIT_POLICY').decode())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == expected
