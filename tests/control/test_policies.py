"""Tests of rfs_swarm_env.control.policies: RFSMPCPolicy (layout, batching, closed loop) and the
settings derived from an environment."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_fixtures import paper_mixtures

from rfs_swarm_env.control.mpc import RFSMPC, double_integrator
from rfs_swarm_env.control.policies import RFSMPCPolicy
from rfs_swarm_env.gm import divergence as dv
from rfs_swarm_env.gm.mixture import GaussianMixture


# --------------------------------------------------------------------------- policy
class FakeDecoded:
    def __init__(self, groups: GaussianMixture, targets: GaussianMixture, time: float) -> None:
        self.groups, self.targets, self.time = groups, targets, time


class FakeLayout:
    """Minimal stand-in of ObservationLayout: obs = [w (K), means (K*4), target means (J*4)]."""

    def __init__(self, k: int, j: int, var: float = 0.25) -> None:
        self.n_groups, self.n_targets, self.var = k, j, var

    def encode(self, w: np.ndarray, means: np.ndarray, targets: np.ndarray) -> np.ndarray:
        return np.concatenate([w, means.ravel(), targets.ravel()]).astype(np.float32)

    def decode(self, obs: np.ndarray) -> FakeDecoded:
        k, j = self.n_groups, self.n_targets
        obs = np.asarray(obs, dtype=np.float64)
        w, m, t = obs[:k], obs[k : 5 * k].reshape(k, 4), obs[5 * k :].reshape(j, 4)
        eye = self.var * np.eye(4)
        return FakeDecoded(
            GaussianMixture(w, m, np.broadcast_to(eye, (k, 4, 4))),
            GaussianMixture(np.ones(j), t, np.broadcast_to(eye, (j, 4, 4))),
            0.0,
        )


def test_policy_with_layout_scales_and_batches():
    f, g = paper_mixtures()
    layout = FakeLayout(4, 4)
    obs = layout.encode(np.ones(4), f.means, g.means)
    with pytest.raises(ValueError, match="max_accel"):
        RFSMPCPolicy(layout)
    with pytest.raises(TypeError, match="layout"):
        RFSMPCPolicy(object())
    policy = RFSMPCPolicy(layout, max_accel=2.0e4, weight_mode="unit")
    action, state = policy.predict(obs)
    assert state is None and action.shape == (4, 2) and action.dtype == np.float32
    ref = RFSMPC(max_accel=2.0e4).solve(f, g).action / 2.0e4
    np.testing.assert_allclose(action, ref, rtol=1e-4, atol=1e-6)
    small = RFSMPCPolicy(layout, max_accel=100.0, weight_mode="unit")
    act_small, _ = small.predict(obs)
    assert np.abs(act_small).max() <= 1.0 and np.isclose(np.abs(act_small).max(), 1.0)
    batch = np.stack([obs, layout.encode(np.ones(4), f.means * 0.5, g.means)])
    acts, _ = policy.predict(batch, episode_start=np.array([True, True]))
    assert acts.shape == (2, 4, 2) and acts.dtype == np.float32
    np.testing.assert_allclose(acts[0], action, rtol=1e-6, atol=1e-7)
    assert not np.allclose(acts[1], acts[0])
    with pytest.raises(ValueError, match="episode_start"):
        policy.predict(batch, episode_start=np.array([True]))
    with pytest.raises(ValueError, match="observation"):
        policy.predict(batch[None])


def test_policy_closed_loop_decreases_divergence_on_fake_layout():
    f, g = paper_mixtures()
    layout = FakeLayout(4, 4)
    policy = RFSMPCPolicy(layout, max_accel=2.0e4, weight_mode="unit", horizon=5)
    A, B, _ = double_integrator(0.008)
    x = f.means.copy()
    divs = []
    for _ in range(30):
        obs = layout.encode(np.ones(4), x, g.means)
        action, _ = policy.predict(obs)
        x = x @ A.T + (2.0e4 * action.astype(np.float64)) @ B.T
        divs.append(float(dv.l2(GaussianMixture(np.ones(4), x, f.covs), g, dims=(0, 1))))
    # (one-step MPC overshoots and oscillates: see the paper's Case 2; H = 5 settles)
    assert divs[-1] < 0.01 * divs[0]
    assert max(divs[8:]) < 0.02 * divs[0]
    # without control the components drift outward and the divergence grows
    drift = f.means @ np.linalg.matrix_power(A, 30).T
    assert float(dv.l2(GaussianMixture(np.ones(4), drift, f.covs), g, dims=(0, 1))) > divs[0]


# --------------------------------------------------------------------------- RFSSwarm-v0
def _rollout_env(policy_fn, seed: int, steps: int, env_id: str = "RFSSwarm-v0") -> np.ndarray:
    gym = pytest.importorskip("gymnasium")
    import rfs_swarm_env  # noqa: F401  (registers the environments)

    env = gym.make(env_id)
    obs, info = env.reset(seed=seed)
    divs = [info["divergence"]]
    for _ in range(steps):
        action = policy_fn(env, obs)
        assert env.action_space.contains(action)
        obs, _, term, trunc, info = env.step(action)
        divs.append(info["divergence"])
        if term or trunc:
            break
    env.close()
    return np.asarray(divs)


def test_mean_only_policy_on_rfsswarm_env_decreases_divergence():
    policies: dict[int, RFSMPCPolicy] = {}

    def mpc_action(env, obs):
        if id(env) not in policies:
            policies[id(env)] = RFSMPCPolicy(env, horizon=10)
        action, state = policies[id(env)].predict(obs, deterministic=True)
        assert state is None and action.dtype == np.float32 and action.shape == (4, 2)
        return action

    def zero_action(env, obs):
        return np.zeros(env.action_space.shape, dtype=np.float32)

    d = _rollout_env(mpc_action, seed=0, steps=40, env_id="RFSSwarmMeanOnly-v0")
    d0 = _rollout_env(zero_action, seed=0, steps=40, env_id="RFSSwarmMeanOnly-v0")
    # approach phase: the divergence decreases (5-step trend; per-step noise from the observer)
    assert np.all(np.diff(d[:26:5]) < 0)
    assert d[25] < 0.5 * d[0]
    # and stays far below both the start and doing nothing
    assert np.mean(d[20:]) < 0.6 * d[0]
    assert np.all(d[10::5] < d0[10::5])
    # the policy reads the env: dt, bounds and the reward's divergence
    pol = next(iter(policies.values()))
    assert pol.config.dt == pytest.approx(0.1) and pol.config.max_accel == pytest.approx(2.0)
    assert pol.config.divergence == "l2_softmin"


def test_mean_only_mpc_on_a_steering_env_plans_accelerations_with_zero_gains():
    """``steer_covariance=False`` on a covariance-steering env: the accelerations of the MPC set
    up for the mean-only command (same observations), and the gain entries of k_p = k_v = 0."""
    import gymnasium as gym

    from rfs_swarm_env.swarm.steering import command_from_action

    env = gym.make("RFSSwarmGroundTruth-v0")
    mean_env = gym.make("RFSSwarmGroundTruth-v0", steering={"mode": "mean"})
    mean_only = RFSMPCPolicy(env, steer_covariance=False)
    reference = RFSMPCPolicy(mean_env)
    steering = RFSMPCPolicy(env)
    assert not mean_only.config.steer_covariance and steering.config.steer_covariance
    assert mean_only.config.horizon == reference.config.horizon != steering.config.horizon
    obs, _ = env.reset(seed=3)
    cfg = env.unwrapped.config
    for _ in range(4):
        a, _ = mean_only.predict(obs)
        b, _ = reference.predict(obs)
        assert a.shape == env.action_space.shape == (cfg.n_groups, 4) and a.dtype == np.float32
        assert env.action_space.contains(a)
        np.testing.assert_array_equal(a[:, :2], b)
        command = command_from_action(a, cfg)
        np.testing.assert_allclose(command[:, 2:], 0.0, atol=1e-6)  # k_p = k_v = 0
        assert np.any(np.abs(a[:, :2]) > 0.05)  # it does steer the means
        obs, *_ = env.step(a)
    env.close()
    mean_env.close()
