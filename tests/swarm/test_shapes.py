"""Tests of rfs_swarm_env.swarm.shapes: the registry of formation shapes."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.swarm import shapes
from rfs_swarm_env.swarm.shapes import FIXED_TARGET_COUNTS, SHAPES, formation_means


def test_fixed_counts_agree_with_the_shapes() -> None:
    for name, n in FIXED_TARGET_COUNTS.items():
        assert formation_means(name, n_targets=99).shape == (n, 2)


def test_every_shape_is_centred_and_scaled() -> None:
    rng = np.random.default_rng(0)
    for name in SHAPES:
        p = formation_means(name, n_targets=6, scale=2.0, center=(1.0, -1.0), rng=rng)
        assert p.ndim == 2 and p.shape[1] == 2
        assert np.all(np.abs(p - [1.0, -1.0]) <= 2.0 * np.sqrt(2) + 1e-12)


def test_unknown_and_duplicate_shapes_raise() -> None:
    with pytest.raises(ValueError, match="unknown formation shape"):
        formation_means("hexagon")
    with pytest.raises(ValueError, match="already exists"):
        shapes.register_shape("square")(lambda n, s, rng: np.zeros((1, 2)))
    with pytest.raises(ValueError, match="needs an rng"):
        formation_means("random")
