"""Tests of swarm.batch_view.SwarmView (one swarm of a batch with a SwarmSimulator's read-only
interface), of the batch's OSPA diagnostics (``info["ospa"]``, ``info["ospa_agents"]``,
``info["ospa_step"]``) and of its born / dead id masks (the single env's ``born_ids`` /
``dead_ids``)."""

from __future__ import annotations

import inspect
import pydoc

import numpy as np
import pytest

from rfs_swarm_env import BatchSimulator
from rfs_swarm_env.gm.phd import extract
from rfs_swarm_env.swarm.batch_view import SwarmView
from rfs_swarm_env.swarm.config import make_config
from rfs_swarm_env.swarm.diagnostics import agent_ospa, disc_ospa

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


def test_view_rows_are_read_only_and_documented():
    sim = _stepped(mode="none", steps=1)
    view = SwarmView(sim, 2)
    for name in ("states", "alive", "n_ids", "time", "is_reset", "group_truth"):
        with pytest.raises(AttributeError, match=f"SwarmView.{name} is read-only"):
            setattr(view, name, None)
        with pytest.raises(AttributeError, match="read-only"):
            delattr(view, name)
    assert type(view.n_ids) is int and type(view.time) is float and type(view.is_reset) is bool
    assert inspect.getdoc(SwarmView.alive) == "Alive mask by id, bool (C,)."
    assert "Alive mask by id" in pydoc.render_doc(SwarmView, renderer=pydoc.plaintext)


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


def _central_reference(sim: BatchSimulator, b: int) -> float:
    """The single simulator's central OSPA (as CentralPHDObserver.diagnostics computed it
    before the rule moved to diagnostics.central_ospa), for swarm ``b``."""
    obs = sim.config.observer
    est, mask = extract(sim.central.intensity[b], obs.extract_threshold)
    truth = sim.states[b][sim.alive[b], :2]
    k = (int(sim.step_count[b]) + obs.diagnostics_every - 1) // max(obs.diagnostics_every, 1)
    centre = truth[(7919 * k) % truth.shape[0]] if truth.shape[0] else np.zeros(2)
    return disc_ospa(truth, est[mask][:, :2], centre, np.inf, obs)


@pytest.mark.parametrize("points", [256, 6])  # 6: the disc around one agent
def test_ospa_is_the_single_simulators_diagnostic_on_its_schedule(points):
    every = 3
    observer = {"mode": "both", "diagnostics_every": every, "ospa_max_points": points}
    cfg = make_config("default", observer=observer, **SMALL)
    sim = BatchSimulator(cfg, 3)
    info = sim.reset(seeds=[4, 5, 6])
    rng = np.random.default_rng(2)
    last = step = None
    for t in range(9):
        if t:
            _, _, info = sim.step(group_command=rng.uniform(-1, 1, (3, sim.n_groups, 4)))
        if t == 0 or (t - 1) % every == 0:
            for b in range(3):
                assert info["ospa"][b] == _central_reference(sim, b)
            last, step = info["ospa"].copy(), t
        else:  # between evaluations: the last values and the step they were computed at
            np.testing.assert_array_equal(info["ospa"], last)
        np.testing.assert_array_equal(info["ospa_step"], [step] * 3)
    assert np.all((last > 0) & (last <= cfg.observer.ospa_cutoff))
    # a masked reset evaluates the reset swarm only
    before = info["ospa"].copy()
    info = sim.reset(seeds=[None, 9, None], mask=np.array([False, True, False]))
    np.testing.assert_array_equal(info["ospa"][[0, 2]], before[[0, 2]])
    assert info["ospa"][1] == _central_reference(sim, 1)
    assert info["ospa_step"].tolist() == [step, 0, step]


@pytest.mark.parametrize(("mode", "every"), [("central", 0), ("none", 20), ("per_agent", 20)])
def test_ospa_off(mode, every):
    sim = _stepped(mode=mode, steps=2, diagnostics_every=every)
    _, _, info = sim.step(agent_accel=np.zeros(sim.states.shape[:2] + (2,)))
    np.testing.assert_array_equal(info["ospa"], np.zeros(3))
    assert info["ospa_step"].tolist() == [-1 if every == 0 else 1] * 3


def test_born_and_dead_masks_are_the_steps_ids():
    cfg = make_config("default", observer={"mode": "none"}, **SMALL)
    sim = BatchSimulator(cfg, 4)
    sim.reset(seeds=[1, 2, 3, 4])
    assert not sim.born_mask().any() and not sim.dead_mask().any()  # none after a reset
    births = deaths = 0
    for _ in range(12):
        alive, n_ids = sim.alive.copy(), sim.n_ids.copy()
        _, _, info = sim.step(group_accel=np.zeros((4, sim.n_groups, 2)))
        born, dead = sim.born_mask(), sim.dead_mask()
        assert born.shape == dead.shape == alive.shape
        np.testing.assert_array_equal(born.sum(axis=1), info["births"])
        np.testing.assert_array_equal(dead.sum(axis=1), info["deaths"])
        assert np.all(alive[dead] & ~sim.alive[dead])  # a dead id was alive and is not now
        ids = np.arange(sim.capacity)
        np.testing.assert_array_equal(born, (ids >= n_ids[:, None]) & (ids < sim.n_ids[:, None]))
        assert np.all(sim.alive[born])
        births, deaths = births + born.sum(), deaths + dead.sum()
    assert births > 3 and deaths > 3
    sim.reset(seeds=[None, 7, None, None], mask=np.array([False, True, False, False]))
    assert not sim.born_mask()[1].any() and not sim.dead_mask()[1].any()
