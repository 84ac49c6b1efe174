"""Shared by the tests of rfs_swarm_env.swarm (imported as ``from swarm_helpers import ...``)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from rfs_swarm_env._kernels import random as streams_rng
from rfs_swarm_env.swarm.config import DynamicsConfig
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator

# no walls, no speed or acceleration bound within reach, no noise: the dynamics are linear
FREE = {
    "max_accel": 1e6,
    "max_speed": 1e6,
    "actuation_noise_std": 0.0,
    "arena": (-1e6, 1e6, -1e6, 1e6),
}


def free_dynamics(dt: float, **overrides: Any) -> DoubleIntegrator:
    """``DoubleIntegrator`` with step ``dt``, ``FREE`` but for the ``DynamicsConfig`` fields in
    ``overrides``."""
    return DoubleIntegrator(DynamicsConfig(dt=dt, **{**FREE, **overrides}))


def seeded_streams(seeds: Iterable[int]) -> tuple[np.ndarray, np.ndarray]:
    """xoshiro256** streams seeded with ``seeds`` and a working copy of them: a batched scan
    advances the copy, and the untouched original replays any swarm alone."""
    start = streams_rng.seed_streams(seeds)
    return start, start.copy()
