"""The decentralized density-gradient policy: gradient, batching, closed loop, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env import DensityGradientPolicy
from rfs_swarm_env.control.density_policy import (
    density_gradient,
    expected_swarm_size,
    own_estimate,
    scaled_formation,
    self_divergence,
)
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv
from rfs_swarm_env.gm.divergence import l2_softmin
from rfs_swarm_env.gm.mixture import GaussianMixture


def _run(env, policy, steps, seed):
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        if not env.agents:
            break
        act = (
            {a: np.zeros(2, np.float32) for a in env.agents}
            if policy is None
            else policy.predict(obs)[0]
        )
        obs, _, _, _, infos = env.step(act)
    return obs, infos


@pytest.fixture(scope="module")
def formed():
    """A 40-agent env after 30 steps under the policy: agents, neighbours and targets mixed."""
    env = RFSSwarmParallelEnv(n_agents=40, max_cycles=100)
    policy = DensityGradientPolicy(env)
    obs, infos = _run(env, policy, 30, seed=3)
    names = [a for a in env.agents if a in obs]
    ids = np.array([infos[a]["id"] for a in names])
    return env, policy, ids, np.stack([obs[a] for a in names])


def _random_problem(rng, n=6, j=7, t=4):
    x = np.concatenate([rng.uniform(-3, 3, (n, 2)), rng.normal(0, 1, (n, 2))], axis=1)
    w = rng.uniform(0.2, 1.5, (n, j))
    w[:, -1] = 0.0  # an unused slot
    m = x[:, None, :] + rng.normal(0, 0.7, (n, j, 4))
    L = rng.normal(0, 0.15, (n, j, 4, 4))
    P = L @ np.swapaxes(L, -1, -2) + 0.02 * np.eye(4)
    f = own_estimate(w, m, P, x, 0.05)
    tm = np.concatenate([rng.uniform(-2, 2, (t, 2)), np.zeros((t, 2))], axis=1)
    g = scaled_formation(
        GaussianMixture(np.ones(t), tm, np.broadcast_to(np.diag([0.25, 0.25, 1, 1]), (t, 4, 4))),
        f.weights.sum(axis=1) * 1.7,
    )
    return f, g


def _with_own_position(f: GaussianMixture, p: np.ndarray) -> GaussianMixture:
    m = f.means.copy()
    m[:, 0, :2] = p
    return GaussianMixture(f.weights, m, f.covs, validate=False)


def _central_differences(
    f: GaussianMixture, g: GaussianMixture, alpha: float, h: float = 1e-5
) -> np.ndarray:
    """``(n, 2)`` central differences of ``self_divergence`` in each agent's own position."""
    p0 = f.means[:, 0, :2]
    fd = np.zeros_like(p0)
    for d in range(2):
        e = np.zeros(2)
        e[d] = h
        up = self_divergence(_with_own_position(f, p0 + e), g, alpha)
        dn = self_divergence(_with_own_position(f, p0 - e), g, alpha)
        fd[:, d] = (up - dn) / (2 * h)
    return fd


@pytest.mark.parametrize("alpha", [0.0, 0.05, 1.0])
def test_gradient_matches_central_differences(alpha: float) -> None:
    f, g = _random_problem(np.random.default_rng(0))
    grad = density_gradient(f, g, alpha)
    # also the full divergence's own analytic gradient (component 0 = the agent)
    _, full = l2_softmin(f, g, dims=(0, 1), attraction_weight=alpha, return_grad=True)
    np.testing.assert_allclose(grad, full.means[:, 0, :2], rtol=1e-10, atol=1e-12)
    fd = _central_differences(f, g, alpha)
    rel = np.linalg.norm(grad - fd, axis=1) / np.linalg.norm(fd, axis=1)
    assert np.all(np.linalg.norm(fd, axis=1) > 1e-3)  # a non-trivial check
    assert rel.max() < 1e-6, rel


def test_gradient_on_env_estimates_matches_central_differences(formed) -> None:
    """The same on the agents' real GM-PHD intensities and the rescaled formation."""
    _, policy, ids, obs = formed
    f, g, _ = policy.problem(ids, obs)
    alpha = policy.attraction_weight
    grad = density_gradient(f, g, alpha)
    fd = _central_differences(f, g, alpha)
    scale = np.maximum(np.linalg.norm(fd, axis=1), 1e-2)
    assert (np.linalg.norm(grad - fd, axis=1) / scale).max() < 1e-6


def test_batched_call_equals_per_agent(formed) -> None:
    env, policy, ids, obs = formed
    u = policy.controls(ids, obs)
    assert u.shape == (ids.size, 2) and np.all(np.isfinite(u))
    assert np.all(np.linalg.norm(u, axis=1) <= env.config.max_accel * (1 + 1e-12))
    one = np.concatenate([policy.controls(ids[i : i + 1], obs[i : i + 1]) for i in range(ids.size)])
    np.testing.assert_allclose(u, one, rtol=1e-12, atol=1e-12)
    assert np.abs(u).max() > 0.1  # the agents do act


def test_predict_interface(formed) -> None:
    env, policy, ids, obs = formed
    names = [env.possible_agents[i] for i in ids]
    act, state = policy.predict({a: o for a, o in zip(names, obs, strict=True)}, state="s")
    assert state == "s" and list(act) == names
    for a in act.values():
        assert a.shape == (2,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    u = policy.controls(ids, obs)
    np.testing.assert_allclose(np.stack(list(act.values())), u / env.config.max_accel, atol=1e-6)


def test_observation_intensity_runs(formed) -> None:
    env, _, ids, obs = formed
    u = DensityGradientPolicy(env, intensity="observation", mass="local").controls(ids, obs)
    assert np.all(np.isfinite(u))


def test_nan_observation_raises(formed) -> None:
    env, policy, ids, obs = formed
    bad = obs.copy()
    bad[1, 0] = np.nan
    names = [env.possible_agents[i] for i in ids]
    with pytest.raises(ValueError, match="NaN"):
        policy.predict({a: o for a, o in zip(names, bad, strict=True)})
    bad[1, 0] = np.inf
    with pytest.raises(ValueError):
        policy.controls(ids, bad)


def test_bad_arguments_raise() -> None:
    env = RFSSwarmParallelEnv(n_agents=8, max_cycles=5)
    for kw in (
        {"mass": "x"},
        {"intensity": "x"},
        {"gradient_scale": 0.0},
        {"own_var": -1.0},
        {"damping": np.nan},
        {"attraction_weight": -1.0},
        {"max_speed": np.inf},
    ):
        with pytest.raises(ValueError):
            DensityGradientPolicy(env, **kw)
    with pytest.raises(TypeError):
        DensityGradientPolicy(object())


def test_expected_swarm_size() -> None:
    cfg = RFSSwarmParallelEnv(n_agents=100, max_cycles=5).config
    s, b = cfg.survival.survival_prob, cfg.birth.rate
    k = np.array([0, 1, 50])
    want = 100 * s**k + b * (1 - s**k) / (1 - s)
    np.testing.assert_allclose(expected_swarm_size(cfg, k), want)
    plain = cfg.replace(**{"birth.enabled": False, "survival.enabled": False})
    np.testing.assert_allclose(expected_swarm_size(plain, k), 100.0)


def _final_divergences(seed, steps, makers, tail, **env_kw):
    finals = {}
    for name, make in makers.items():
        env = RFSSwarmParallelEnv(max_cycles=steps, **env_kw)
        policy = make(env)
        obs, _ = env.reset(seed=seed)
        d = []
        while env.agents:
            act = (
                {a: np.zeros(2, np.float32) for a in env.agents}
                if policy is None
                else policy.predict(obs)[0]
            )
            obs, _, _, _, infos = env.step(act)
            d.append(next(iter(infos.values()))["divergence_truth"])
        finals[name] = float(np.mean(d[-tail:]))
    return finals


_MAKERS = {
    "zero": lambda e: None,
    "policy": DensityGradientPolicy,
    "no gains": lambda e: DensityGradientPolicy(e, damping=0.0, max_speed=0.0),
}


def test_episode_forms_the_formation_and_fails_without_gains() -> None:
    """3 seeds, 40 agents, 80 steps: final D <= 0.4 x zero's; zeroed gains do not get there.

    Deaths, noisy detection, clutter and per-agent filters on; births off: with 40 agents the
    default 0.2 births per step would be 2.5 times the default's share, and the newborns in
    transit from the arena's edges would dominate a short episode (the default config, births
    included, is measured by the slow test below and ``baselines/compare_decentralized.py``).
    """
    for seed in (0, 1, 2):
        finals = _final_divergences(seed, 80, _MAKERS, 10, n_agents=40, birth={"enabled": False})
        assert finals["policy"] <= 0.4 * finals["zero"], (seed, finals)
        assert finals["no gains"] > 0.4 * finals["zero"], (seed, finals)


@pytest.mark.slow
def test_default_config_episode() -> None:
    """The default env (100 agents, births), 200 steps, 3 seeds: mean final D <= 0.4 x zero's."""
    ratios = []
    for seed in (0, 1, 2):
        finals = _final_divergences(
            seed, 200, {k: _MAKERS[k] for k in ("zero", "policy")}, 20, n_agents=100
        )
        ratios.append(finals["policy"] / finals["zero"])
    assert np.mean(ratios) <= 0.4, ratios
