"""Tests of rfs_swarm_env.control.mpc_solver: one optimiser call for a batch of problems."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_fixtures import random_problems

from rfs_swarm_env.control.mpc import RFSMPC
from rfs_swarm_env.control.mpc_solver import BoxScaling, Preconditioner, solve_batch
from rfs_swarm_env.gm.mixture import GaussianMixture


@pytest.mark.parametrize("horizon", [1, 3])
def test_batch_solve_matches_individual_solves(horizon):
    rng = np.random.default_rng(2)
    mpc = RFSMPC(horizon=horizon, max_accel=2.0e4, gtol=1e-9, ftol=1e-15, warm_start=False)
    comps, tgts = random_problems(rng, 6, 4, 4, spread=6.0)
    prob = mpc.prepare_batch(comps, tgts)
    sol = solve_batch(prob, np.zeros(prob.shape), mpc.config, mpc.response_gram)
    assert sol.controls.shape == prob.shape and np.all(np.abs(sol.controls) <= 2.0e4)
    for b in range(6):
        f = GaussianMixture(*(a[b] for a in comps))
        g = GaussianMixture(*(a[b] for a in tgts))
        res = mpc.solve(f, g)
        # the batch optimum is as good as the problem's own solve
        assert sol.values[b] <= res.objective + 1e-6 * max(1.0, abs(res.objective))
        if horizon == 1:  # longer horizons: non-convex, other local minima may be as good
            np.testing.assert_allclose(sol.controls[b], res.controls, atol=2e-3 * 2.0e4)


@pytest.mark.parametrize("kind", ["horizon", "diagonal", "bounded", "steer"])
def test_variables_round_trip(kind):
    rng = np.random.default_rng(3)
    opts = {"bounded": {"max_accel": 5.0}, "diagonal": {"preconditioner": "diagonal"},
            "steer": {"steer_covariance": True, "max_accel": 5.0}}.get(kind, {})  # fmt: skip
    mpc = RFSMPC(horizon=3, **opts)
    prob = mpc.prepare_batch(*random_problems(rng, 2, 3, 2, spread=6.0))
    u = rng.uniform(0.0, 1.0, prob.shape)
    if kind == "steer":
        u[:, 1:, :, 2:] = u[:, :1, :, 2:]  # the gains are held over the horizon
        pre = BoxScaling(mpc.config, prob.shape)
    else:
        pre = Preconditioner(mpc.config, prob, u, mpc.response_gram)
    np.testing.assert_allclose(pre.to_u(pre.to_z(u)), u, rtol=1e-10, atol=1e-12)
    # grad_z is the chain rule of to_u: <grad_z(g), dz> = <g, du>
    g = rng.normal(size=prob.shape)
    dz = rng.normal(size=pre.to_z(u).shape)
    du = pre.to_u(pre.to_z(u) + dz) - u
    assert float(pre.grad_z(g) @ dz) == pytest.approx(float(np.sum(g * du)), rel=1e-9)


def test_a_worse_iterate_keeps_the_initial_guess(monkeypatch):
    from rfs_swarm_env.control import mpc_solver

    rng = np.random.default_rng(4)
    mpc = RFSMPC(max_accel=10.0)
    prob = mpc.prepare_batch(*random_problems(rng, 3, 2, 2, spread=6.0))
    u0 = np.zeros(prob.shape)

    class Far:
        x = np.full(int(np.prod(prob.shape)), 1e3)
        message, success, nit = "far", True, 1

    monkeypatch.setattr(mpc_solver, "minimize", lambda *a, **k: Far())
    sol = solve_batch(prob, u0, mpc.config, mpc.response_gram)
    worse = ~sol.improved
    np.testing.assert_array_equal(sol.controls[worse], u0[worse])
    np.testing.assert_array_equal(sol.values[worse], sol.initial_values[worse])
