"""Tests of rfs_swarm_env.envs._common: what the adapters share."""

from __future__ import annotations

import types

import numpy as np
import pytest

from rfs_swarm_env.envs._common import (
    as_action_repeat,
    as_step_count,
    check_near_misses,
    check_render_mode,
    commander_command,
    commander_layout,
    commander_setup,
    commander_spaces,
    known_options,
    n_targets,
    render_fps,
    resolve_config,
    scene,
    set_render_options,
    targets_option,
    view_bounds,
)
from rfs_swarm_env.envs.observation import state_bounds
from rfs_swarm_env.envs.vector_env import seed_list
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
    known = ("targets", "n_agents")
    assert known_options(None, known) is None and known_options({}, known) is None
    assert known_options({"options": 1, "n_agents": 5, 3: 4}, known) == {"n_agents": 5}
    with pytest.raises(ValueError, match="did you mean 'n_agents'"):
        known_options({"n_agent": 5}, known)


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


def test_commander_spaces_and_command() -> None:
    cfg = SwarmConfig()
    lay, obs_space, act_space = commander_spaces(cfg)
    assert lay == commander_layout(cfg, cfg.max_agents) and obs_space.shape == (lay.size,)
    assert act_space.shape == (cfg.n_groups, 4) and act_space.dtype == np.float32
    shape = act_space.shape
    full = commander_command(np.full(shape, 2.0), cfg, shape, "action")
    assert list(full) == ["group_command"] and full["group_command"].shape == shape
    flat = commander_command(np.full(16, 2.0), cfg, shape, "action")  # (K w,), clipped
    np.testing.assert_array_equal(flat["group_command"], full["group_command"])
    batched = commander_command(np.zeros((3, 16)), cfg, (3, *shape), "actions")
    assert batched["group_command"].shape == (3, *shape)
    mean_only = cfg.replace(**{"steering.mode": "mean"})
    out = commander_command(np.zeros((cfg.n_groups, 2)), mean_only, (cfg.n_groups, 2), "a")
    assert list(out) == ["group_accel"]
    with pytest.raises(ValueError, match=r"action must have shape \(4, 4\)"):
        commander_command(np.zeros(15), cfg, shape, "action")
    with pytest.raises(ValueError, match="action contains NaN"):
        commander_command(np.full(shape, np.nan), cfg, shape, "action")
    with pytest.raises(ValueError, match="actions contain NaN"):
        commander_command(np.full((3, *shape), np.inf), cfg, (3, *shape), "actions")
    with pytest.raises(TypeError, match="real-valued"):
        commander_command(np.zeros(shape, complex), cfg, shape, "action")


def test_render_options_and_fps() -> None:
    env = types.SimpleNamespace(metadata={"render_modes": ["rgb_array"]})
    set_render_options(env, "rgb_array", 320.0, 200, 1)
    assert (env.render_mode, env._render_size, env._show_heatmap) == ("rgb_array", (320, 200), True)
    with pytest.raises(ValueError, match="render_mode"):
        set_render_options(env, "human", 1, 1, False)
    assert render_fps(SwarmConfig()) == 10
    assert render_fps(SwarmConfig().replace(dt=0.001)) == 30
    assert render_fps(SwarmConfig().replace(dt=5.0)) == 1


def test_commander_setup() -> None:
    env = types.SimpleNamespace(metadata={"render_modes": ["rgb_array"], "render_fps": 30})
    cfg, lay, obs_space, act_space = commander_setup(
        env, None, "paper_case2", {"n_agents": 7}, "rgb_array", 320, 200, False
    )
    assert cfg == make_config("paper_case2", n_agents=7) and env.config is cfg
    spaces = commander_spaces(cfg)
    assert lay == spaces[0] and obs_space == spaces[1] and act_space == spaces[2]
    assert env.metadata == {"render_modes": ["rgb_array"], "render_fps": render_fps(cfg)}
    assert env._view == view_bounds(cfg) and env._render_size == (320, 200)


def test_step_counts_seeds_and_state_bounds() -> None:
    assert as_step_count(3.0, "n") == 3 and as_action_repeat(2) == 2
    with pytest.raises(TypeError, match="max_episode_steps must be an int"):
        as_step_count(2.5, "max_episode_steps")
    with pytest.raises(ValueError, match="repeat must be >= 1"):
        as_action_repeat(0, "repeat")
    assert seed_list(None, 2) == [None, None] and seed_list(np.int64(5), 3) == [5, 6, 7]
    assert seed_list([1, None], 2) == [1, None]
    with pytest.raises(TypeError, match="list of 2 ints"):
        seed_list("7", 2)
    with pytest.raises(ValueError, match="one entry per env"):
        seed_list([1], 2)
    lo, hi = state_bounds((-1.0, 2.0, -3.0, 4.0), 0.5)
    np.testing.assert_array_equal(lo, [-1.0, -3.0, -0.5, -0.5])
    np.testing.assert_array_equal(hi, [2.0, 4.0, 0.5, 0.5])
