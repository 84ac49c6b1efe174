"""Tests of rfs_swarm_env.swarm.observers: the observer registry, the OSPA diagnostics in
``info`` and the neighbours-per-agent warning (issue 13, classes 2 and 3; the scan kernel's
dense-scene test is tests/gm/test_phd_scan.py)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.swarm.config import ObserverConfig, SwarmConfig, expected_neighbours
from rfs_swarm_env.swarm.diagnostics import disc_ospa
from rfs_swarm_env.swarm.observers import Observer, observers_for
from rfs_swarm_env.swarm.simulator import SwarmSimulator


def _run(observer: dict, n: int = 60, steps: int = 8) -> tuple[SwarmSimulator, list[dict]]:
    sim = SwarmSimulator(SwarmConfig().replace(n_agents=n, observer=observer))
    infos = [sim.reset(np.random.default_rng(0))]
    rng = np.random.default_rng(1)
    for _ in range(steps):
        infos.append(sim.step(group_accel=rng.uniform(-1, 1, (sim.n_groups, 2))).info)
    return sim, infos


def test_diagnostics_off() -> None:
    _, infos = _run({"mode": "both", "diagnostics_every": 0})
    assert all(i["ospa"] == 0.0 and i["ospa_agents"] == 0.0 for i in infos)
    assert all(i["ospa_step"] == -1 for i in infos)


def test_diagnostics_every_k_repeats_the_last_values() -> None:
    _, infos = _run({"mode": "both", "diagnostics_every": 3})
    assert [i["ospa_step"] for i in infos] == [0, 1, 1, 1, 4, 4, 4, 7, 7]
    for i in infos:
        same = [j for j in infos if j["ospa_step"] == i["ospa_step"]]
        assert all(j["ospa"] == i["ospa"] and j["ospa_agents"] == i["ospa_agents"] for j in same)


def test_every_step_on_small_sets_is_the_full_ospa() -> None:
    from rfs_swarm_env.gm.phd import extract

    cfg = {"mode": "central", "diagnostics_every": 1, "ospa_max_points": 10_000}
    sim = SwarmSimulator(SwarmConfig().replace(n_agents=60, observer=cfg))
    sim.reset(np.random.default_rng(0))
    for _ in range(3):
        info = sim.step(group_accel=np.zeros((sim.n_groups, 2))).info
        est, mask = extract(sim.central_intensity, sim.config.observer.extract_threshold)
        assert info["ospa"] == ospa(sim.positions(), est[mask][:, :2], 1.0, 1.0)
        assert info["ospa_step"] == sim.step_count


def test_disc_ospa_caps_the_points() -> None:
    rng = np.random.default_rng(3)
    truth = rng.uniform(-10, 10, (2000, 2))
    est = truth + 0.05 * rng.normal(size=truth.shape)
    full = ObserverConfig(ospa_max_points=5000)
    capped = ObserverConfig(ospa_max_points=100)
    centre = truth[0]
    assert disc_ospa(truth, est, centre, np.inf, full) == ospa(truth, est, 1.0)
    assert disc_ospa(truth, truth, centre, np.inf, capped) == 0.0
    value = disc_ospa(truth, est, centre, np.inf, capped)
    assert 0.0 <= value <= 1.0 and abs(value - ospa(truth, est, 1.0)) < 0.1
    # the disc of radius r alone, when it holds fewer points than the cap
    r = 1.5
    inside = np.sum((truth - centre) ** 2, axis=1) <= r * r
    inside_e = np.sum((est - centre) ** 2, axis=1) <= r * r
    assert disc_ospa(truth, est, centre, r, full) == ospa(truth[inside], est[inside_e], 1.0)


def test_config_validates_diagnostic_fields() -> None:
    with pytest.raises(ValueError, match=r"observer\.diagnostics_every"):
        ObserverConfig(diagnostics_every=-1)
    with pytest.raises(ValueError, match=r"observer\.ospa_max_points"):
        ObserverConfig(ospa_max_points=0)


def test_neighbours_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        SwarmSimulator(SwarmConfig().replace(observer={"mode": "per_agent"}))  # N = 100: ~19
        SwarmSimulator(SwarmConfig().replace(n_agents=2000, observer={"mode": "central"}))
    cfg = SwarmConfig().replace(n_agents=1000, observer={"mode": "per_agent"})
    assert 150 < expected_neighbours(cfg) < 250  # 200 measured at reset
    with pytest.warns(UserWarning, match="per_agent_max_components"):
        SwarmSimulator(cfg)
    big = cfg.replace(observer={"per_agent_max_components": 400})
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        SwarmSimulator(big)


def test_seeded_births_are_capped_at_the_filter_size() -> None:
    """At reset every per-agent filter is empty and seeds one birth per measurement; with more
    measurements than ``per_agent_max_components`` they are reduced to that many, so the first
    step updates as many components as a later one and not one per neighbour."""
    cap = 5
    cfg = SwarmConfig().replace(observer={"mode": "per_agent", "per_agent_max_components": cap})
    with pytest.warns(UserWarning, match="per_agent_max_components"):
        sim = SwarmSimulator(cfg)
    sim.reset(np.random.default_rng(0))
    obs = sim.observers["per_agent"]
    ids = sim.alive_ids()
    seen = obs.last_scan.mask.sum(axis=1)
    births = obs.filter.births(ids).weights
    live = (births > 0).sum(axis=1)
    assert seen.max() > cap  # the reduction is exercised
    np.testing.assert_array_equal(live, np.minimum(live, cap))
    assert np.all(live == np.where(seen > cap, live, seen))  # fewer: one each, weight 1
    assert np.all(births.sum(axis=1) <= seen + 1e-9)  # merging keeps mass, the cap drops some
    sim.step(group_accel=np.zeros((sim.n_groups, 2)))
    assert np.all((obs.intensity.weights[sim.alive_ids()] > 0).sum(axis=1) <= cap)


# --------------------------------------------------------------------------- the registry
@pytest.mark.parametrize(
    ("mode", "names"),
    [
        ("none", ["truth"]),
        ("central", ["truth", "central"]),
        ("per_agent", ["truth", "per_agent"]),
        ("both", ["truth", "central", "per_agent"]),
    ],
)
def test_observers_of_each_mode(mode: str, names: list[str]) -> None:
    cfg = SwarmConfig().replace(observer=mode)
    assert [o.name for o in observers_for(cfg)] == names
    sim = SwarmSimulator(cfg)
    assert list(sim.observers) == names
    sim.reset(np.random.default_rng(0))
    assert (sim.central_intensity is None) == ("central" not in names)
    assert (sim.agent_intensity is None) == ("per_agent" not in names)


def test_a_new_observer_is_one_class() -> None:
    from rfs_swarm_env.swarm import observers as obs_module

    class CountingObserver(Observer):
        name = "counting"
        modes = ("none",)

        def reset(self, sim, prior, n0):
            self.seen = [n0]

        def observe(self, sim):
            self.seen.append(sim.n_alive)

        def diagnostics(self, sim):
            return {"counted": float(len(self.seen))}

    try:
        sim = SwarmSimulator(SwarmConfig().replace(observer="none"))
        sim.reset(np.random.default_rng(1))
        sim.step(np.zeros((sim.n_groups, 2)))
        counter = sim.observers["counting"]
        assert counter.seen == [sim.config.n_agents, sim.n_alive]
    finally:
        obs_module._REGISTRY.remove(CountingObserver)
