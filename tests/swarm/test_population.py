"""Tests of rfs_swarm_env.swarm.population: the initial swarm and the birth intensity."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.dynamics import DoubleIntegrator
from rfs_swarm_env.swarm.population import (
    as_prior,
    birth_intensity,
    draw_agents,
    initial_mixture,
    inside_arena,
)


def test_birth_intensity_spreads_the_rate() -> None:
    cfg = SwarmConfig()
    b = birth_intensity(cfg)
    assert b.weights.sum() == pytest.approx(cfg.birth.active_rate)
    assert b.n_components == len(cfg.birth.means) and b.dim == 4


def test_initial_draw_splits_evenly_and_stays_inside() -> None:
    cfg = SwarmConfig()
    prior = initial_mixture(cfg)
    assert prior.weights.sum() == pytest.approx(cfg.n_agents)
    x = draw_agents(prior, 10, np.random.default_rng(0))
    assert x.shape == (10, 4)
    far = np.full((3, 4), 1e3)
    inside = inside_arena(far, cfg, DoubleIntegrator(cfg.dynamics))
    a = cfg.dynamics.arena
    assert np.all(inside[:, 0] == a[1]) and np.all(inside[:, 1] == a[3])
    assert np.all(np.hypot(inside[:, 2], inside[:, 3]) <= cfg.dynamics.max_speed + 1e-12)
    assert np.all(far == 1e3)  # a copy


def test_as_prior_lifts_a_2d_mixture_and_rejects_bad_ones() -> None:
    cfg = SwarmConfig()
    k = cfg.n_groups
    mix2 = GaussianMixture(np.ones(k), np.zeros((k, 2)), np.broadcast_to(np.eye(2), (k, 2, 2)))
    p = as_prior(mix2, cfg)
    assert p.dim == 4 and np.all(p.covs[:, [2, 3], [2, 3]] > 0)
    with pytest.raises(ValueError, match="n_groups"):
        as_prior(GaussianMixture(np.ones(1), np.zeros((1, 4)), np.eye(4)[None]), cfg)
    with pytest.raises(TypeError):
        as_prior("swarm", cfg)
