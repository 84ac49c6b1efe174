"""Tests of rfs_swarm_env.swarm.observers: the observer registry, the OSPA diagnostics in
``info``, the dense merge of the fused GM-PHD kernel (cell lists, early stop at the cap) and the
neighbours-per-agent warning (issue 13, classes 2 and 3)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import ObserverConfig, SwarmConfig, expected_neighbours
from rfs_swarm_env.swarm.observers import Observer, disc_ospa, observers_for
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


@pytest.mark.parametrize("jmax", [4, 30, 400])
def test_fused_step_dense_scene_matches_the_reference(jmax: int) -> None:
    """Many targets, broad and narrow components (shared list and cell lists of the merge) and
    a small cap (early stop): fused kernel == independent numpy filter."""
    rng = np.random.default_rng(5)
    b, j, n_t = 3, 40, 120
    targets = rng.uniform(-3, 3, (b, n_t, 2))
    means = np.zeros((b, j, 4))
    means[:, :, :2] = targets[:, :j] + 0.05 * rng.normal(size=(b, j, 2))
    var = np.where(rng.random((b, j)) < 0.2, 2.0, 0.01)  # a few broad components
    covs = np.zeros((b, j, 4, 4))
    covs[:, :, 0, 0] = covs[:, :, 1, 1] = var
    covs[:, :, 2, 2] = covs[:, :, 3, 3] = 0.1
    prior = GaussianMixture(rng.uniform(0.3, 1.0, (b, j)), means, covs, validate=False)
    birth = GaussianMixture(np.full(1, 0.05), np.zeros((1, 4)), np.eye(4)[None] * 4.0)
    model = phd.PHDModel.constant_velocity(
        0.1, 1.0, 0.1, 0.97, 0.9, 0.05, birth,
        prune_threshold=1e-3, merge_threshold=4.0, max_components=jmax,
    )  # fmt: skip
    z = targets + 0.1 * rng.normal(size=targets.shape)
    mask = rng.random((b, n_t)) < 0.9
    ref, u_ref = phd.update_and_reduce(
        model, phd.predict(model, prior), z, mask, return_unexplained=True
    )
    got, u = phd.scan(model, prior, z, mask, gate=np.inf)
    np.testing.assert_allclose(u, u_ref, atol=1e-9)
    np.testing.assert_allclose(got.weights, ref.weights, atol=1e-9)
    live = ref.weights > 1e-6
    np.testing.assert_allclose(got.means[live], ref.means[live], atol=1e-6)
    np.testing.assert_allclose(got.covs[live], ref.covs[live], atol=1e-6)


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
