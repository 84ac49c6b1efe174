"""Tests of swarm.batch_view.SwarmView (one swarm of a batch with a SwarmSimulator's read-only
interface) and of the batch's per-agent OSPA diagnostic (``info["ospa_agents"]``)."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env import BatchSimulator
from rfs_swarm_env.swarm.batch_view import SwarmView
from rfs_swarm_env.swarm.config import make_config
from rfs_swarm_env.swarm.diagnostics import agent_ospa

SMALL = {
    "n_agents": 12,
    "birth": {"rate": 0.5},
    "survival": {"survival_prob": 0.95},
    "initial": {"position_std": 1.0},
}


def _stepped(mode: str = "per_agent", steps: int = 3, **kw) -> BatchSimulator:
    cfg = make_config("default", observer={"mode": mode, **kw}, **SMALL)
    sim = BatchSimulator(cfg, 3)
    sim.reset(seeds=[1, 2, 3])
    rng = np.random.default_rng(0)
    for _ in range(steps):
        sim.step(agent_accel=rng.uniform(-1, 1, sim.states.shape[:2] + (2,)))
    return sim


def test_view_is_row_b_of_the_batch():
    sim = _stepped(mode="both")
    view = SwarmView(sim, 1)
    C = sim.capacity
    for name in ("states", "alive", "groups", "born_step", "death_step"):
        arr = getattr(view, name)
        np.testing.assert_array_equal(arr, getattr(sim, name)[1])
        assert np.shares_memory(arr, getattr(sim, name)), name  # a view, not a copy
    assert view.capacity == C and view.n_groups == sim.n_groups and view.config is sim.config
    assert view.n_ids == sim.n_ids[1] and view.step_count == 3 and view.time == sim.time[1]
    assert view.n_alive == sim.n_alive[1] and view.is_reset
    np.testing.assert_array_equal(view.alive_ids(), np.flatnonzero(sim.alive[1]))
    np.testing.assert_array_equal(view.positions(), sim.states[1][sim.alive[1], :2])
    for name in ("targets", "group_truth", "group_estimate"):
        mix, ref = getattr(view, name), getattr(sim, name)[1]
        assert mix.batch_shape == ()
        np.testing.assert_array_equal(mix.means, ref.means)
        np.testing.assert_array_equal(mix.weights, ref.weights)
    np.testing.assert_array_equal(view.reward_targets().weights, sim.reward_targets().weights[1])
    assert view.target_mass() == sim.target_mass()[1]
    np.testing.assert_array_equal(view.central_intensity.weights, sim.central.intensity.weights[1])
    inten = view.agent_intensity
    assert inten.batch_shape == (C,)
    np.testing.assert_array_equal(inten.weights, sim.agents.intensity.weights[C : 2 * C])
    np.testing.assert_array_equal(view.agent_estimate(2).means, sim.agents.intensity.means[C + 2])
    groups, targets, time = view.commander_view()
    np.testing.assert_array_equal(groups.means, sim.group_estimate.means[1])
    assert time == view.time and targets.n_components == sim.n_targets
    with pytest.raises(KeyError, match="unknown agent id"):
        view.agent_estimate(view.n_ids)


def test_view_errors():
    cfg = make_config("default", observer={"mode": "central"}, **SMALL)
    sim = BatchSimulator(cfg, 2)
    view = SwarmView(sim)
    for query in (view.alive_ids, view.positions, view.reward_targets, lambda: view.n_alive):
        with pytest.raises(RuntimeError, match="call reset"):
            query()
    sim.reset(seeds=[0, 1])
    assert view.agent_intensity is None
    with pytest.raises(RuntimeError, match="per-agent observers are off"):
        view.agent_estimate(0)
    with pytest.raises(ValueError, match="not a swarm"):
        SwarmView(sim, 2)
    with pytest.raises(TypeError, match="BatchSimulator"):
        SwarmView(object())


def test_ospa_agents_is_the_single_simulators_diagnostic_on_its_schedule():
    every = 3
    cfg = make_config(
        "default", observer={"mode": "per_agent", "diagnostics_every": every}, **SMALL
    )
    sim = BatchSimulator(cfg, 3)
    info = sim.reset(seeds=[4, 5, 6])
    C = sim.capacity
    rng = np.random.default_rng(1)
    last = None
    for t in range(9):
        if t:
            _, _, info = sim.step(agent_accel=rng.uniform(-1, 1, (3, C, 2)))
        due = t == 0 or (t - 1) % every == 0
        if due:
            # the function the single simulator's per-agent observers call, swarm by swarm
            for b in range(3):
                alone = agent_ospa(
                    sim.states[b : b + 1],
                    sim.alive[b : b + 1],
                    sim.agents.swarm_intensity(b),
                    cfg,
                )
                assert info["ospa_agents"][b] == alone[0]
            last = info["ospa_agents"].copy()
        else:  # between evaluations: the last values
            np.testing.assert_array_equal(info["ospa_agents"], last)
    assert np.all((last > 0) & (last <= cfg.observer.ospa_cutoff))
    # a masked reset evaluates the reset swarm only
    before = info["ospa_agents"].copy()
    info = sim.reset(seeds=[None, 9, None], mask=np.array([False, True, False]))
    np.testing.assert_array_equal(info["ospa_agents"][[0, 2]], before[[0, 2]])
    alone = agent_ospa(sim.states[1:2], sim.alive[1:2], sim.agents.swarm_intensity(1), cfg)
    assert info["ospa_agents"][1] == alone[0]


@pytest.mark.parametrize(("mode", "every"), [("per_agent", 0), ("central", 20), ("none", 20)])
def test_ospa_agents_off(mode, every):
    sim = _stepped(mode=mode, steps=2, diagnostics_every=every)
    _, _, info = sim.step(agent_accel=np.zeros(sim.states.shape[:2] + (2,)))
    np.testing.assert_array_equal(info["ospa_agents"], np.zeros(3))
