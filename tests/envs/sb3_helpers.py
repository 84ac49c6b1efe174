"""Shared by the tests of the SB3 vector envs (``from sb3_helpers import ...``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest


def assert_vec_step(
    out: tuple, expect: tuple, check_info: Callable[[dict[str, Any], dict[str, Any]], None]
) -> None:
    """An SB3 ``VecEnv.step`` output ``(obs, rewards, dones, infos)`` against ``expect``.

    ``obs`` ``(N, D)`` and ``rewards`` ``(N,)`` float32, ``dones`` ``(N,)`` bool, each equal to
    the expected one (rewards cast to float32 first); ``check_info(got, want)`` compares the
    ``N`` info dicts pairwise (as many as expected).
    """
    obs, rew, done, infos = out
    e_obs, e_rew, e_done, e_infos = expect
    assert obs.dtype == np.float32 and rew.dtype == np.float32 and done.dtype == np.bool_
    np.testing.assert_array_equal(obs, e_obs)
    np.testing.assert_array_equal(rew, e_rew.astype(np.float32))
    np.testing.assert_array_equal(done, e_done)
    for got, want in zip(infos, e_infos, strict=True):
        check_info(got, want)


def assert_same_episode(got: dict[str, Any], want: dict[str, Any]) -> None:
    """An ``info["episode"]`` as SB3's ``Monitor`` writes it: the same length ``l``, the return
    ``r`` to 1e-6."""
    assert got["l"] == want["l"]
    assert got["r"] == pytest.approx(want["r"], abs=1e-6)
