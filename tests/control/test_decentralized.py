"""Tests of the decentralized RFS-MPC policy (rfs_swarm_env.control.decentralized)."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_fixtures import random_problems

from rfs_swarm_env.control.decentralized import DecentralizedRFSMPCPolicy, batched_objective
from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.groups import assign_groups, present


@pytest.mark.parametrize("divergence", ["l2", "l2_quadratic", "l2_softmin", "cauchy_schwarz"])
@pytest.mark.parametrize("horizon", [1, 3])
def test_batched_objective_matches_single_problems(divergence, horizon):
    rng = np.random.default_rng(0)
    n, k, t = 5, 3, 4
    mpc = RFSMPC(
        MPCConfig(divergence=divergence, horizon=horizon, dt=0.1, control_weight=1e-3,
                  cost_scale=1.0, attraction_weight=0.05, max_accel=2.0)
    )  # fmt: skip
    (w, m, P), (v, tm, S) = random_problems(rng, n, k, t)
    u = rng.normal(0.0, 1.0, (n, horizon, k, 2))
    values, grads = batched_objective(mpc, u, w, m, P, v, tm, S)
    for a in range(n):
        f = GaussianMixture(w[a], m[a], P[a])
        g = GaussianMixture(v[a], tm[a], S[a])
        val, grad = mpc.objective(u[a], f, g, return_grad=True)
        assert values[a] == pytest.approx(val, rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(grads[a], grad, rtol=1e-9, atol=1e-12)
    # central finite differences of one agent's objective
    a, eps = 2, 1e-6
    for idx in [(0, 0, 0), (horizon - 1, k - 1, 1)]:
        up, um = u.copy(), u.copy()
        up[(a, *idx)] += eps
        um[(a, *idx)] -= eps
        fd = (
            batched_objective(mpc, up, w, m, P, v, tm, S)[0][a]
            - batched_objective(mpc, um, w, m, P, v, tm, S)[0][a]
        ) / (2 * eps)
        assert grads[(a, *idx)] == pytest.approx(fd, rel=1e-5, abs=1e-7)


def test_one_optimizer_call_for_all_agents():
    env = RFSSwarmParallelEnv(n_agents=8)
    pol = DecentralizedRFSMPCPolicy(env)
    obs, _ = env.reset(seed=0)
    act, _ = pol.predict(obs)
    assert pol.last_stats["problems"] == len(act) == env.simulator.n_alive
    assert pol.last_stats["optimizer_calls"] == 1
    with pytest.raises(ValueError, match="steer_covariance"):
        DecentralizedRFSMPCPolicy(env, steer_covariance=True, kv_max=4.0)


def run(env, policy, seed, steps):
    obs, infos = env.reset(seed=seed)
    if policy is not None:
        policy.reset()
    d = [next(iter(infos.values()))["divergence_truth"]]
    for _ in range(steps):
        if not env.agents:
            break
        live = {a: obs[a] for a in env.agents}
        if policy is None:
            act = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
        else:
            act, _ = policy.predict(live)
            assert set(act) == set(env.agents)
            assert policy.last_stats["problems"] == len(act)  # one MPC problem per alive agent
            for a in act:
                assert act[a].shape == (2,) and act[a].dtype == np.float32
                assert np.all(np.abs(act[a]) <= 1.0)
        obs, _, _, _, info = env.step(act)
        d.append(next(iter(info.values()))["divergence_truth"])
    return np.array(d)


@pytest.mark.parametrize("groups", [{}, {"reassign": False, "rule": "mahalanobis"}])
def test_decentralized_mpc_reduces_divergence(groups):
    # The env's MPC settings (horizon 1, position-only cost) do not damp velocities, so every
    # MPC controller (the ground-truth commander too) reaches its lowest divergence after about
    # 2.5 s and then oscillates around the formation; the divergence at one instant depends on
    # the phase of that oscillation and on how the true swarm is split into groups (re-assigned
    # every step by default, fixed labels with ``reassign=False``; the physical rollout is the
    # same). So the checks are over three seeds and against doing nothing on the same seeds.
    kw = {"n_agents": 40, "max_cycles": 60, **({"groups": groups} if groups else {})}
    ends, half, idle = [], [], []
    for seed in range(3):
        env = RFSSwarmParallelEnv(**kw)
        pol = DecentralizedRFSMPCPolicy(env)
        d = run(env, pol, seed=seed, steps=60)
        d0 = run(RFSSwarmParallelEnv(**kw), None, seed=seed, steps=60)
        assert d[0] == d0[0]
        # the divergence of the true swarm from the formation falls by a third on the way ...
        assert np.min(d) < 0.65 * d[0], (seed, d[0], np.min(d))
        # ... and stays far below doing nothing over the second half of the episode
        half.append(np.mean(d[30:]) / np.mean(d0[30:]))
        ends.append(np.mean(d[-10:]) / d[0])
        idle.append(np.mean(d0[-10:]) / d0[0])
    # (per seed the ratio is 0.67-0.71 +- 0.13 over 40 seeds, the same under the single
    # simulator's numpy stream and the batched simulator's streams: one seed in four is above
    # 0.75, so the bound is on the mean of the three, and each of them beats doing nothing)
    assert np.mean(half) < 0.75 and max(half) < 1.0, half
    # doing nothing does not reduce it
    assert np.mean(idle) > 0.95, idle
    # on average the final divergence is a fifth below the initial one
    assert np.mean(ends) < 0.8, ends


def test_policy_determinism_and_beliefs():
    kw = {"n_agents": 16, "max_cycles": 10}
    a = run(RFSSwarmParallelEnv(**kw), DecentralizedRFSMPCPolicy(RFSSwarmParallelEnv(**kw)), 3, 10)
    env = RFSSwarmParallelEnv(**kw)
    pol = DecentralizedRFSMPCPolicy(env)
    b = run(env, pol, 3, 10)
    np.testing.assert_array_equal(a, b)
    w, m, P = pol.beliefs(env.possible_agents[0])
    assert w.shape == (4,) and m.shape == (4, 4) and P.shape == (4, 4, 4)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    # an agent's own group is always seen (it counts itself)
    assert np.max(w) >= 1.0


def test_membership_is_mahalanobis_of_own_belief():
    env = RFSSwarmParallelEnv(n_agents=16, max_cycles=5)
    pol = DecentralizedRFSMPCPolicy(env)
    obs, _ = env.reset(seed=0)
    ids = env.simulator.alive_ids()
    arr = np.stack([obs[a] for a in env.agents]).astype(np.float64)
    u = pol.controls(ids, arr)
    sol = pol._controls[ids, 0]  # (n, K, 2): each agent's solution for every group
    for r, (i, agent) in enumerate(zip(ids, env.agents, strict=True)):
        bw, bm, bP = pol.beliefs(agent)
        pos = env.simulator.states[i : i + 1, :2]
        k = assign_groups(pos, bm, bP, eligible=present(bw), rule="mahalanobis")[0]
        np.testing.assert_array_equal(u[r], sol[r, k])


def test_bad_input():
    env = RFSSwarmParallelEnv(n_agents=8)
    pol = DecentralizedRFSMPCPolicy(env)
    obs, _ = env.reset(seed=0)
    assert pol.predict({})[0] == {}
    with pytest.raises(KeyError, match="unknown agents"):
        pol.predict({"nobody": obs[env.agents[0]]})
    with pytest.raises(TypeError, match="dict"):
        pol.predict(np.zeros(3))
    with pytest.raises(ValueError, match="observations must have shape"):
        pol.predict({env.agents[0]: np.zeros(5)})
    bad = obs[env.agents[0]].copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pol.predict({env.agents[0]: bad})
    with pytest.raises(ValueError, match="membership"):
        DecentralizedRFSMPCPolicy(env, membership="nearest")
    with pytest.raises(TypeError, match="RFSSwarmParallelEnv"):
        DecentralizedRFSMPCPolicy(object())


def test_compare_script_smoke():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "baselines" / "compare_decentralized.py"
    spec = importlib.util.spec_from_file_location("compare_decentralized", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    table = mod.main(["--seeds", "2", "--steps", "6", "--n-agents", "12"])
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) == 1 + len(mod.CONTROLLERS)  # header + one row per controller
    assert "ground truth" in table and "decentralized" in table


def test_predict_ignores_agents_reported_dead():
    env = RFSSwarmParallelEnv(n_agents=12, survival_prob=0.8, birth={"enabled": False})
    pol = DecentralizedRFSMPCPolicy(env)
    obs, _ = env.reset(seed=1)
    saw_death = False
    for _ in range(10):
        act, _ = pol.predict(obs)  # the whole dict, dead agents included
        assert set(act) == set(env.agents)
        obs, _, term, _, _ = env.step(act)
        saw_death |= any(term.values())
        if not env.agents:
            break
    assert saw_death
