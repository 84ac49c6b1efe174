"""Covariance steering: the feedback law, its closed-form covariance, the command map, the
simulator's use of it and RFS-MPC driving ``RFSSwarm-v0`` with it."""

from __future__ import annotations

import numpy as np
import pytest
from swarm_helpers import free_dynamics

from rfs_swarm_env.gm.motion import transition_matrices
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.simulator import SwarmSimulator
from rfs_swarm_env.swarm.steering import (
    action_from_command,
    closed_loop_matrix,
    command_from_action,
    feedback_accelerations,
    join_radii,
    propagate_covariance,
    zero_action,
)

DT = 0.1


def _random_cov(rng: np.random.Generator, scale: np.ndarray) -> np.ndarray:
    L = rng.normal(size=(4, 4)) * 0.3 + np.diag(scale)
    return L @ L.T


def _one_step(x: np.ndarray, kp: float, kv: float, noise: float, rng: np.random.Generator):
    """Agents of one group apply the law around the group's sample mean, then move."""
    mean = x.mean(axis=0)
    cmd = np.array([[0.3, -0.2, kp, kv]])
    a = feedback_accelerations(
        x, np.zeros(len(x), dtype=np.int64), mean[None], cmd, join_radius=np.inf, max_accel=1e6
    )
    return free_dynamics(DT, actuation_noise_std=noise).step(x, a, rng)  # the law is exact


# --------------------------------------------------------------------------- closed form
def test_hand_worked_one_axis_case() -> None:
    """dt = 0.1, k_p = 2, k_v = 1, P = diag(1, 1, 0.5, 0.5), sigma_u = 0.3, worked by hand:
    M = [[0.99, 0.095], [-0.2, 0.9]] per axis, P' = M diag(1, 0.5) M^T + sigma^2 B B^T."""
    P = np.diag([1.0, 1.0, 0.5, 0.5])
    out = propagate_covariance(P, 2.0, 1.0, DT, 0.3)
    pp = 0.99**2 + 0.095**2 * 0.5 + 0.09 * 0.005**2  # 0.9846125 + 2.25e-6
    pv = 0.99 * -0.2 + 0.095 * 0.9 * 0.5 + 0.09 * 0.005 * 0.1  # -0.15525 + 4.5e-5
    vv = 0.2**2 + 0.9**2 * 0.5 + 0.09 * 0.1**2  # 0.445 + 9e-4
    expected = np.kron(np.array([[pp, pv], [pv, vv]]), np.eye(2))
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)
    M = closed_loop_matrix(DT, 2.0, 1.0)
    np.testing.assert_allclose(M[:2, :2], 0.99 * np.eye(2), atol=1e-15)
    np.testing.assert_allclose(M[0, 2], 0.095, atol=1e-15)
    np.testing.assert_allclose(M[2, 0], -0.2, atol=1e-15)
    np.testing.assert_allclose(M[2, 2], 0.9, atol=1e-15)
    # zero gains: the plain double integrator
    A, _ = transition_matrices(DT)
    np.testing.assert_array_equal(closed_loop_matrix(DT, 0.0, 0.0), A)


def test_closed_form_matches_a_swarm_without_noise() -> None:
    """The law is linear in the deviations: the sample covariance maps exactly."""
    rng = np.random.default_rng(0)
    P = _random_cov(rng, np.array([1.0, 0.8, 0.4, 0.3]))
    x = rng.multivariate_normal([1.0, -2.0, 0.5, 0.0], P, size=5000)
    for kp, kv in [(0.0, 0.0), (1.5, 2.0), (4.0, 0.5)]:
        x1 = _one_step(x, kp, kv, 0.0, rng)
        np.testing.assert_allclose(
            np.cov(x1.T), propagate_covariance(np.cov(x.T), kp, kv, DT), rtol=1e-9, atol=1e-12
        )


def test_closed_form_matches_a_noisy_swarm_within_sampling_error() -> None:
    """With actuation noise ``sigma_u`` the covariance gains ``sigma_u^2 B B^T``; checked over
    ten steps on 200,000 agents, entry by entry within 5 standard errors."""
    rng = np.random.default_rng(1)
    P = _random_cov(rng, np.array([1.0, 0.8, 0.4, 0.3]))
    n, noise, kp, kv = 200_000, 0.8, 2.0, 1.5
    x = rng.multivariate_normal(np.zeros(4), P, size=n)
    predicted = np.cov(x.T)
    for _ in range(10):
        x = _one_step(x, kp, kv, noise, rng)
        predicted = propagate_covariance(predicted, kp, kv, DT, noise)
    sample = np.cov(x.T)
    d = np.sqrt(np.diag(predicted))
    se = np.sqrt((np.outer(d, d) ** 2 + predicted**2) / n)
    assert np.all(np.abs(sample - predicted) < 5 * se)
    # and the noise term is really there: without it the prediction is off
    no_noise = np.cov(x.T)
    assert not np.allclose(no_noise, propagate_covariance(np.cov(x.T), kp, kv, DT), atol=1e-4)


# --------------------------------------------------------------------------- the law
def test_feedback_law_agent_by_agent() -> None:
    rng = np.random.default_rng(2)
    n, k = 40, 3
    x = rng.normal(size=(n, 4)) * [3.0, 3.0, 1.0, 1.0]
    g = rng.integers(0, k, n)
    means = rng.normal(size=(k, 4))
    cmd = np.column_stack([rng.normal(size=(k, 2)), rng.uniform(0, 4, k), rng.uniform(0, 4, k)])
    radii = np.array([0.5, 1.0, 2.0])
    out = feedback_accelerations(x, g, means, cmd, join_radius=radii, max_accel=2.0)
    for i in range(n):
        u, kp, kv = cmd[g[i], :2], cmd[g[i], 2], cmd[g[i], 3]
        e = means[g[i]] - x[i]
        a = u + kp * e[:2] + kv * e[2:]
        d = np.hypot(*e[:2])
        if d > radii[g[i]]:
            a = a + kv**2 / 4 * (1 - radii[g[i]] / d) * e[:2]
        np.testing.assert_allclose(out[i], np.clip(a, -2.0, 2.0), atol=1e-12)
    # zero command: no acceleration at all, stragglers included
    zero = feedback_accelerations(x, g, means, np.zeros((k, 4)), join_radius=0.1, max_accel=2.0)
    np.testing.assert_array_equal(zero, 0.0)


def test_join_radii_floor_and_spread() -> None:
    covs = np.stack([np.diag([0.01, 0.01, 1, 1]), np.diag([4.0, 4.0, 1, 1])])
    np.testing.assert_allclose(join_radii(covs, 1.0, 1.5), [1.0, 3.0])


def test_command_map_roundtrip_zero_and_clipping() -> None:
    cfg = SwarmConfig()
    st = cfg.steering
    a = np.array([[1.0, -1.0, 1.0, -1.0], [0.0, 0.5, 0.0, 0.0]])
    c = command_from_action(a, cfg)
    np.testing.assert_allclose(c[0], [cfg.max_accel, -cfg.max_accel, st.kp_max, 0.0])
    np.testing.assert_allclose(c[1], [0.0, 0.5 * cfg.max_accel, st.kp_max / 2, st.kv_max / 2])
    np.testing.assert_allclose(action_from_command(c, cfg), a, atol=1e-15)
    np.testing.assert_array_equal(command_from_action(zero_action(cfg), cfg), 0.0)
    top = [cfg.max_accel, cfg.max_accel, st.kp_max, st.kv_max]
    np.testing.assert_array_equal(command_from_action(np.full((1, 4), 7.0), cfg), [top])
    mean_only = SwarmConfig(steering={"mode": "mean"})
    assert zero_action(mean_only).shape == (4, 2)
    np.testing.assert_array_equal(zero_action(mean_only), 0.0)


# --------------------------------------------------------------------------- simulator
def _sim(**overrides) -> SwarmSimulator:
    sim = SwarmSimulator(SwarmConfig().replace(n_agents=40, **overrides))
    sim.reset(np.random.default_rng(5))
    return sim


def test_out_of_range_gains_are_clipped_and_bad_commands_raise() -> None:
    big, capped = _sim(), _sim()
    cmd = np.tile([1.0, 0.0, 100.0, -3.0], (4, 1))
    ok = cmd.copy()
    ok[:, 2], ok[:, 3] = big.config.steering.kp_max, 0.0
    for _ in range(5):
        r1, r2 = big.step(group_command=cmd), capped.step(group_command=ok)
        assert r1.reward == r2.reward
    np.testing.assert_array_equal(big.states, capped.states)
    for bad in (np.nan, np.inf):
        c = ok.copy()
        c[1, 3] = bad
        with pytest.raises(ValueError, match="finite"):
            big.step(group_command=c)
    with pytest.raises(ValueError, match="shape"):
        big.step(group_command=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="exactly one"):
        big.step(np.zeros((4, 2)), group_command=ok)


def test_stragglers_leave_the_commander_statistics_not_the_reward() -> None:
    compact = {"observer": "none", "initial": {"position_std": 0.2}}
    sim = _sim(birth={"enabled": False}, survival={"enabled": False}, **compact)
    far = sim.alive_ids()[sim.groups[sim.alive_ids()] == 0][0]
    sim.states[far, :2] = sim.group_truth.means[0, :2] + [6.0, 0.0]
    sim.step(group_command=np.zeros((4, 4)))
    core, truth = sim.group_estimate, sim.group_truth
    assert truth.weights[0] == core.weights[0] + 1  # the straggler counts in the reward only
    assert truth.covs[0, 0, 0] > 2 * core.covs[0, 0, 0]
    members = sim.alive_ids()[sim.groups[sim.alive_ids()] == 0]
    inside = members[members != far]
    np.testing.assert_allclose(core.means[0], sim.states[inside].mean(axis=0), atol=1e-12)
    # the mean-only command keeps the paper's statistics: every member counts
    plain = _sim(birth={"enabled": False}, survival={"enabled": False}, steering="mean", **compact)
    plain.states[far, :2] = plain.group_truth.means[0, :2] + [6.0, 0.0]
    plain.step(np.zeros((4, 2)))
    assert plain.group_estimate is plain.group_truth


def test_central_filter_predicts_with_the_known_command() -> None:
    """The prior means are shifted so that the filter's ``F m`` becomes ``F m + B a_i``."""
    sim = _sim()
    cmd = np.tile([1.0, -0.5, 2.0, 1.0], (4, 1))
    sim.step(group_command=cmd)
    mix = sim.central_intensity
    central = sim.observers["central"]
    live = central.labels >= 0
    shifted = central.known_input_means(sim, mix.means)
    a = feedback_accelerations(
        mix.means[live],
        central.labels[live],
        sim.group_estimate.means,
        sim.last_command,
        join_radius=sim.group_radii,
        max_accel=sim.config.max_accel,
    )
    A, B = transition_matrices(sim.config.dt)
    np.testing.assert_allclose(
        shifted[live] @ A.T, mix.means[live] @ A.T + a @ B.T, rtol=1e-12, atol=1e-12
    )
    np.testing.assert_array_equal(shifted[~live], mix.means[~live])


# --------------------------------------------------------------------------- RFS-MPC
def _problem(rng: np.random.Generator):
    from rfs_swarm_env.gm.mixture import GaussianMixture

    k = 3
    means = np.column_stack([rng.uniform(-2, 2, (k, 2)), rng.normal(0, 0.3, (k, 2))])
    covs = np.stack([_random_cov(rng, np.array([0.8, 0.8, 0.3, 0.3])) for _ in range(k)])
    f = GaussianMixture(rng.uniform(5, 15, k), means, covs)
    tm = np.column_stack([rng.uniform(-1, 1, (4, 2)), np.zeros((4, 2))])
    g = GaussianMixture(np.full(4, 8.0), tm, np.stack([np.diag([0.25, 0.25, 1, 1])] * 4))
    return f, g


@pytest.mark.parametrize("divergence", ["l2", "cauchy_schwarz", "l2_quadratic", "l2_softmin"])
def test_mpc_gradient_in_the_gains_matches_finite_differences(divergence: str) -> None:
    from rfs_swarm_env.control.mpc import RFSMPC

    rng = np.random.default_rng(7)
    f, g = _problem(rng)
    mpc = RFSMPC(
        divergence=divergence,
        horizon=4,
        dt=DT,
        control_weight=1e-3,
        cost_scale=1.0,
        attraction_weight=0.05,
        max_accel=2.0,
        steer_covariance=True,
        accel_noise_std=0.1,
    )
    c = np.concatenate([rng.uniform(-1, 1, (4, 3, 2)), rng.uniform(0.5, 3, (4, 3, 2))], axis=-1)
    _, grad = mpc.objective(c, f, g, return_grad=True)
    h = 1e-6
    num = np.zeros_like(c)
    for idx in np.ndindex(c.shape):
        e = np.zeros_like(c)
        e[idx] = h
        num[idx] = (mpc.objective(c + e, f, g) - mpc.objective(c - e, f, g)) / (2 * h)
    gains = (slice(None), slice(None), slice(2, 4))
    rel = np.linalg.norm(grad[gains] - num[gains]) / np.linalg.norm(num[gains])
    assert rel < 1e-6
    assert np.linalg.norm(grad - num) / np.linalg.norm(num) < 1e-6


def test_mpc_config_validates_steering() -> None:
    from rfs_swarm_env.control.mpc import MPCConfig

    with pytest.raises(ValueError, match="dims"):
        MPCConfig(steer_covariance=True, max_accel=2.0, dims=None)
    with pytest.raises(ValueError, match="max_accel"):
        MPCConfig(steer_covariance=True)
    with pytest.raises(ValueError, match="kv_min"):
        MPCConfig(kv_min=5.0, kv_max=4.0)


def _episode(seed: int, policy: str) -> float:
    import gymnasium as gym

    import rfs_swarm_env  # noqa: F401
    from rfs_swarm_env.control.policies import RFSMPCPolicy

    env = gym.make("RFSSwarm-v0")
    obs, info = env.reset(seed=seed)
    pol = RFSMPCPolicy(env) if policy != "zero" else None
    for _ in range(env.unwrapped.config.max_steps):
        if pol is None:
            action = env.unwrapped.zero_action()
        else:
            action, _ = pol.predict(obs)
            if policy == "mpc_no_gains":
                action[:, 2:] = -1.0  # the gains forced to 0: mean-only control
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    return info["divergence_truth"]


SEEDS = (1000, 1001, 1002)


def test_rfs_mpc_with_steering_holds_the_formation() -> None:
    """200 steps of the default env (births, deaths, noisy detection, clutter, central
    GM-PHD): the final true divergence is <= 0.4 x zero control's on each of 3 seeds, and the
    same controller with its gains forced to 0 misses that bound on every seed."""
    for seed in SEEDS:
        zero = _episode(seed, "zero")
        steered = _episode(seed, "mpc")
        assert steered <= 0.4 * zero, (seed, steered, zero)
        assert _episode(seed, "mpc_no_gains") > 0.4 * zero, seed


def test_paper_presets_keep_the_mean_only_command() -> None:
    """The paper's cases use the paper's command (their reproduction tests run unchanged)."""
    import gymnasium as gym

    import rfs_swarm_env  # noqa: F401
    from rfs_swarm_env.swarm.config import PRESETS, make_config

    for name in PRESETS:
        mode = make_config(name).steering.mode
        assert mode == (
            "mean" if name.startswith("paper") or name == "mean_only" else "mean_covariance"
        ), name
    env = gym.make("RFSSwarmPaperCase2-v0")
    assert env.action_space.shape == (4, 2)


def test_feedback_accelerations_of_a_batch_are_the_swarms_row_by_row() -> None:
    rng = np.random.default_rng(11)
    B, n, k = 3, 25, 4
    x = rng.normal(scale=3.0, size=(B, n, 4))
    g = rng.integers(0, k, (B, n))
    mu = rng.normal(size=(B, k, 4))
    cmd = np.concatenate([rng.normal(size=(B, k, 2)), rng.uniform(0, 2, (B, k, 2))], axis=-1)
    radii = rng.uniform(0.5, 3.0, (B, k))
    mask = rng.random((B, n)) < 0.7
    got = feedback_accelerations(x, g, mu, cmd, join_radius=radii, max_accel=1.5, mask=mask)
    for b in range(B):
        ref = feedback_accelerations(x[b], g[b], mu[b], cmd[b], join_radius=radii[b], max_accel=1.5)
        np.testing.assert_array_equal(got[b][mask[b]], ref[mask[b]])
        assert np.all(got[b][~mask[b]] == 0.0)


def test_feedback_accelerations_by_hand_with_a_straggler() -> None:
    # one agent 4 m east of its group mean, at rest; the group mean at rest
    x = np.array([[4.0, 0.0, 0.0, 0.0]])
    mu = np.zeros((1, 4))
    cmd = np.array([[0.1, 0.0, 0.5, 2.0]])
    a = feedback_accelerations(x, np.zeros(1, np.int64), mu, cmd, join_radius=1.0, max_accel=10.0)
    # u + k_p e + k_v^2 / 4 (1 - r / d) e with e = (-4, 0), d = 4, r = 1
    expected = 0.1 + 0.5 * -4.0 + 0.25 * 4.0 * (1.0 - 1.0 / 4.0) * -4.0
    np.testing.assert_allclose(a, [[expected, 0.0]], rtol=1e-15)
