"""Tests of rfs_swarm_env.control.mpc_problem: the batched problem builder."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_fixtures import random_problems

from rfs_swarm_env.control.mpc import RFSMPC, double_integrator
from rfs_swarm_env.control.mpc_problem import build_problem, response_gram
from rfs_swarm_env.gm.mixture import GaussianMixture


@pytest.mark.parametrize("propagate", [False, True])
@pytest.mark.parametrize("steer", [False, True])
def test_batch_equals_its_problems_one_by_one(propagate, steer):
    rng = np.random.default_rng(4)
    opts = {"steer_covariance": True, "max_accel": 3.0} if steer else {}
    mpc = RFSMPC(horizon=3, dt=0.2, control_weight=0.01, propagate_covariance=propagate,
                 accel_noise_std=0.3, **opts)  # fmt: skip
    comps, tgts = random_problems(rng, 4, 3, 2, max_weight=3.0, spread=2.0, empty=False)
    prob = mpc.prepare_batch(comps, tgts)
    assert prob.shape == (4, 3, 3, 4 if steer else 2)
    u = rng.normal(size=prob.shape)
    if steer:
        u[..., 2:] = np.abs(u[..., 2:])
    total, values, grad = prob.evaluate(u, True)
    assert total == pytest.approx(values.sum(), rel=1e-12)
    for b in range(4):
        one = mpc.prepare(GaussianMixture(*(a[b] for a in comps)),
                          GaussianMixture(*(a[b] for a in tgts)))  # fmt: skip
        val, vals, g1 = one.evaluate(u[b : b + 1], True)
        assert vals[0] == values[b] and val == values[b]
        np.testing.assert_array_equal(g1[0], grad[b])


def test_shared_covariances_are_factorised_once():
    rng = np.random.default_rng(5)
    (w, m, _), (v, tm, S) = random_problems(rng, 3, 4, 2, max_weight=3.0, spread=2.0, empty=False)
    P = np.broadcast_to(0.3 * np.eye(4), (3, 4, 4, 4)).copy()
    mpc = RFSMPC()
    shared = mpc.prepare_batch((w, m, P), (v, tm, S))
    assert shared.prec_ff.shape[:4] == (3, 1, 1, 1) and shared.prec_fg.shape[3] == 1
    P[1, 2] += 1e-13 * np.eye(4)
    distinct = mpc.prepare_batch((w, m, P), (v, tm, S))
    assert distinct.prec_ff.shape[:4] == (3, 1, 4, 4)
    u = rng.normal(size=shared.shape)
    np.testing.assert_allclose(distinct.evaluate(u, False)[1], shared.evaluate(u, False)[1],
                               rtol=1e-9)  # fmt: skip


def test_bad_pair_covariance_names_the_pair():
    rng = np.random.default_rng(6)
    (w, m, P), (v, tm, S) = random_problems(rng, 2, 2, 2, max_weight=3.0, spread=2.0, empty=False)
    S[1, 0] = -np.eye(4)
    mpc = RFSMPC()
    with pytest.raises(ValueError, match="P_i \\+ S_j"):
        build_problem(mpc.config, (mpc.A, mpc.B, mpc.Q), (w, m, P), (v, tm, S))


def test_response_gram_by_simulation():
    A, B, _ = double_integrator(0.1)
    h, dims = 4, (0, 1)
    psi = response_gram(A, B, h, dims)
    # column (j, c) of G_k: position response at step k to a unit control u_j[c]
    G = np.zeros((h, 2, 2 * h))
    for j in range(h):
        for c in range(2):
            x = np.zeros(4)
            for k in range(1, h + 1):
                u = np.zeros(2)
                if k - 1 == j:
                    u[c] = 1.0
                x = A @ x + B @ u
                G[k - 1, :, 2 * j + c] = x[list(dims)]
    np.testing.assert_allclose(psi, np.swapaxes(G, 1, 2) @ G, rtol=1e-12, atol=1e-15)
