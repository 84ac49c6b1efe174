"""Tests of rfs_swarm_env.envs._common: what the adapters share."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.envs._common import (
    check_near_misses,
    check_render_mode,
    commander_layout,
    n_targets,
    resolve_config,
    scene,
    targets_option,
)
from rfs_swarm_env.swarm.config import SwarmConfig, make_config
from rfs_swarm_env.swarm.formation import Formation
from rfs_swarm_env.swarm.simulator import SwarmSimulator


def test_resolve_config_from_none_preset_dict_and_config() -> None:
    assert resolve_config(None, None, {}) == SwarmConfig()
    assert resolve_config(None, "paper_case2", {}) == make_config("paper_case2")
    assert resolve_config({"initial": {"n_agents": 7}}, None, {}).n_agents == 7
    cfg = resolve_config(SwarmConfig(), None, {"n_agents": 9})
    assert cfg.n_agents == 9
    with pytest.raises(ValueError, match="either config or preset"):
        resolve_config(SwarmConfig(), "default", {})
    with pytest.raises(TypeError, match="SwarmConfig or dict"):
        resolve_config(3, None, {})


def test_option_checks() -> None:
    check_render_mode(None, ["rgb_array"])
    with pytest.raises(ValueError, match="render_mode"):
        check_render_mode("ascii", ["rgb_array"])
    check_near_misses({"options": 1, 3: 4}, ("targets", "n_agents"))
    with pytest.raises(ValueError, match="did you mean 'targets'"):
        check_near_misses({"target": None}, ("targets", "n_agents"))


def test_targets_option_and_layout() -> None:
    cfg = SwarmConfig()
    assert n_targets(cfg) == 4 and commander_layout(cfg, cfg.max_agents).n_targets == 4
    assert targets_option(None, cfg, 4) is None
    out = targets_option({"targets": np.zeros((3, 2)), "n_agents": 5}, cfg, 4)
    assert isinstance(out["targets"], Formation) and out["n_agents"] == 5
    with pytest.raises(ValueError, match="target slots"):
        targets_option({"targets": np.zeros((5, 2))}, cfg, 4)


def test_scene_of_a_simulator() -> None:
    sim = SwarmSimulator(SwarmConfig())
    with pytest.raises(RuntimeError, match="reset"):
        scene(sim, bounds=(0, 1, 0, 1), groups=None, estimate=None, divergence=None, caption="")
    sim.reset(np.random.default_rng(0))
    sc = scene(
        sim,
        bounds=sim.config.dynamics.arena,
        groups=sim.group_truth,
        estimate=sim.central_intensity,
        divergence=1.0,
        caption="x",
    )
    assert sc.agent_positions.shape == (sim.n_alive, 2)
    assert sc.estimate.dim == 2 and np.all(sc.estimate.weights > 0)
