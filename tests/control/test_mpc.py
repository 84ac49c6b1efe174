"""Tests of rfs_swarm_env.control.mpc: objective, adjoint gradient, optimum, bounds, fallback."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from mpc_fixtures import paper_mixtures

import rfs_swarm_env.gm.divergence  # noqa: F401
from rfs_swarm_env._kernels.threads import use_threads
from rfs_swarm_env.control import mpc_solver
from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig, double_integrator
from rfs_swarm_env.gm.mixture import GaussianMixture

dv = sys.modules["rfs_swarm_env.gm.divergence"]


def random_mixture(rng: np.random.Generator, n: int, spread: float = 2.0) -> GaussianMixture:
    means = rng.normal(scale=spread, size=(n, 4))
    L = rng.normal(scale=0.3, size=(n, 4, 4))
    covs = L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(4)
    return GaussianMixture(rng.uniform(0.5, 2.0, size=n), means, covs)


def reference_objective(
    ctrl: MPCConfig, u: np.ndarray, f: GaussianMixture, g: GaussianMixture
) -> float:
    """Independent evaluation with rfs_swarm_env.gm.divergence on the rolled-out mixtures."""
    A, B, Q = double_integrator(ctrl.dt, ctrl.accel_noise_std)
    m, P = f.means.copy(), f.covs.copy()
    total = ctrl.control_weight * float(np.sum(u**2))
    for k in range(u.shape[0]):
        m = m @ A.T + u[k] @ B.T
        if ctrl.propagate_covariance:
            P = A @ P @ A.T + Q
        fk = GaussianMixture(f.weights, m, P)
        kw = {"dims": ctrl.dims}
        base = float(dv.l2(fk, g, **kw))
        if ctrl.divergence == "cauchy_schwarz":
            total += ctrl.cost_scale * float(dv.cauchy_schwarz(fk, g, **kw))
            continue
        total += ctrl.cost_scale * base
        if ctrl.divergence == "l2_quadratic":
            total += ctrl.attraction_weight * float(dv.quadratic_term(fk, g, **kw))
        elif ctrl.divergence == "l2_softmin":
            total += ctrl.attraction_weight * float(dv.softmin_term(fk, g, **kw))
    return total


CASES = [
    ("l2", (0, 1), False),
    ("l2", None, True),
    ("cauchy_schwarz", None, False),
    ("cauchy_schwarz", (0, 1), True),
    ("l2_quadratic", (0, 1), False),
    ("l2_quadratic", None, True),
    ("l2_softmin", (0, 1), True),
    ("l2_softmin", None, False),
]


@pytest.mark.parametrize(("name", "dims", "propagate"), CASES)
def test_objective_matches_divergence_module(name, dims, propagate):
    rng = np.random.default_rng(1)
    f, g = random_mixture(rng, 3), random_mixture(rng, 2)
    cfg = MPCConfig(
        divergence=name, horizon=3, dt=0.3, control_weight=0.05, cost_scale=2.5,
        attraction_weight=0.7, dims=dims, propagate_covariance=propagate, accel_noise_std=0.4,
    )  # fmt: skip
    u = rng.normal(size=(3, 3, 2))
    got = RFSMPC(cfg).objective(u, f, g)
    assert got == pytest.approx(reference_objective(cfg, u, f, g), rel=1e-10, abs=1e-10)


@pytest.mark.parametrize(("name", "dims", "propagate"), CASES)
def test_adjoint_gradient_matches_central_differences(name, dims, propagate):
    rng = np.random.default_rng(2)
    f, g = random_mixture(rng, 4, spread=1.0), random_mixture(rng, 3, spread=1.0)
    mpc = RFSMPC(
        divergence=name, horizon=4, dt=0.3, control_weight=0.05, cost_scale=3.0,
        attraction_weight=0.5, dims=dims, propagate_covariance=propagate, accel_noise_std=0.3,
    )  # fmt: skip
    prob = mpc.prepare(f, g)
    assert prob.shape == (1, 4, 4, 2)  # a batch of one
    u = rng.normal(size=prob.shape)
    _, _, grad = prob.evaluate(u, True)
    h = 1e-5
    fd = np.empty_like(u)
    for idx in np.ndindex(u.shape):
        e = np.zeros_like(u)
        e[idx] = h
        fd[idx] = (prob.evaluate(u + e, False)[0] - prob.evaluate(u - e, False)[0]) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("name", ["l2_quadratic", "cauchy_schwarz"])
def test_parallel_horizon_kernel_matches_serial(name):
    rng = np.random.default_rng(7)
    f, g = random_mixture(rng, 5), random_mixture(rng, 4)
    kw = {"divergence": name, "horizon": 6, "dt": 0.2, "control_weight": 0.1,
          "propagate_covariance": True, "accel_noise_std": 0.2}  # fmt: skip
    serial = RFSMPC(parallel=False, **kw)
    threads = RFSMPC(parallel=True, **kw)
    assert not serial.prepare(f, g).parallel and threads.prepare(f, g).parallel
    u = rng.normal(size=(6, 5, 2))
    v1, g1 = serial.objective(u, f, g, return_grad=True)
    v2, g2 = threads.objective(u, f, g, return_grad=True)
    assert v2 == pytest.approx(v1, rel=1e-12)
    np.testing.assert_allclose(g2, g1, rtol=1e-12, atol=1e-12)
    # the automatic choice: the package's thread policy (large horizons x pairs); off by default
    assert not RFSMPC(horizon=1, parallel=None).prepare(f, g).parallel
    big_f, big_g = random_mixture(rng, 60), random_mixture(rng, 60)  # 10 * 60 * 120 pairs
    auto = RFSMPC(horizon=10, parallel=None).prepare(big_f, big_g).parallel
    assert auto == use_threads(10 * 60 * 120, 10)
    assert not RFSMPC(horizon=10).prepare(big_f, big_g).parallel


def test_shared_and_distinct_covariances_agree():
    # Shared covariances take the one-entry fast path; jittering one covariance by 1e-13 takes
    # the per-pair path: same objective and gradient.
    f, g = paper_mixtures()
    mpc = RFSMPC(horizon=2)
    u = np.random.default_rng(3).normal(scale=500.0, size=(2, 4, 2))
    v1, g1 = mpc.objective(u, f, g, return_grad=True)
    P = f.covs.copy()
    P[2] += 1e-13 * np.eye(4)
    f2 = GaussianMixture(f.weights, f.means, P)
    assert mpc.prepare(f2, g).prec_ff.shape[2] == 4  # (n, S, K', K', dd, dd)
    assert mpc.prepare(f, g).prec_ff.shape[2] == 1
    v2, g2 = mpc.objective(u, f2, g, return_grad=True)
    assert v2 == pytest.approx(v1, rel=1e-9)
    np.testing.assert_allclose(g2, g1, rtol=1e-6, atol=1e-9)


def test_zero_divergence_optimum_is_zero_control():
    # Components sitting at rest exactly on their targets: D = 0 at u = 0 and D >= 0, so the
    # optimum of J = sum u'Ru + sum D is u = 0 (L2 and CS are divergences).
    rng = np.random.default_rng(4)
    g = random_mixture(rng, 3)
    g = GaussianMixture(g.weights, g.means * np.array([1, 1, 0, 0]), g.covs)
    for name in ("l2", "cauchy_schwarz"):
        mpc = RFSMPC(divergence=name, horizon=3, dt=0.1, control_weight=1e-2, cost_scale=5.0,
                     dims=None)  # fmt: skip
        start = rng.normal(scale=3.0, size=(3, 3, 2))
        res = mpc.solve(g, g, initial_controls=start)
        assert res.success and not res.fallback
        assert np.abs(res.controls).max() < 1e-4
        assert res.objective == pytest.approx(0.0, abs=1e-8)
    # zero-weight swarm: D does not depend on u at all
    empty = GaussianMixture(np.zeros(3), g.means, g.covs)
    res = RFSMPC(horizon=2).solve(empty, g, initial_controls=np.ones((2, 3, 2)))
    assert np.abs(res.controls).max() < 1e-6


def _riccati_tracking(A, B, Qc, r, x0, xstar, n_h):
    """Finite-horizon LQ tracking by dynamic programming on the augmented state [x; 1]."""
    n = A.shape[0]
    Aa = np.block([[A, np.zeros((n, 1))], [np.zeros((1, n)), np.ones((1, 1))]])
    Ba = np.vstack([B, np.zeros((1, B.shape[1]))])
    # stage cost (x - x*)' Qc (x - x*) = z' Qa z with z = [x; 1]
    E = np.hstack([np.eye(n), -xstar[:, None]])
    Qa = E.T @ Qc @ E
    S = Qa.copy()  # cost-to-go at step H
    gains = []
    for _ in range(n_h):
        Rm = r * np.eye(B.shape[1]) + Ba.T @ S @ Ba
        Kk = np.linalg.solve(Rm, Ba.T @ S @ Aa)
        gains.append(Kk)
        S = Qa + Aa.T @ S @ (Aa - Ba @ Kk)
    gains = gains[::-1]  # gain k: u_k = -K_k z_k; the stage cost of z_0 is a constant
    z = np.append(x0, 1.0)
    us = []
    for k in range(n_h):
        u = -gains[k] @ z
        us.append(u)
        z = Aa @ z + Ba @ u
    return np.array(us)


def test_quadratic_only_cost_matches_lq_closed_form():
    # One component, one target, cost_scale = 0: J = sum r|u|^2 + sum w v (x-n)'C^{-1}(x-n)/2.
    H, dt, r, a = 6, 0.2, 0.03, 1.7
    P = np.diag([0.3, 0.2, 0.5, 0.5])
    S = np.diag([0.1, 0.4, 0.5, 0.5])
    x0 = np.array([2.0, -1.0, 0.5, 1.0])
    xs = np.array([-0.5, 0.8, 0.0, 0.0])
    f = GaussianMixture(np.array([1.5]), x0[None], P[None])
    g = GaussianMixture(np.array([2.0]), xs[None], S[None])
    mpc = RFSMPC(divergence="l2_quadratic", horizon=H, dt=dt, control_weight=r, cost_scale=0.0,
                 attraction_weight=a, dims=(0, 1), gtol=1e-10)  # fmt: skip
    res = mpc.solve(f, g)
    res_diag = RFSMPC(mpc.config.replace(preconditioner="diagonal", gtol=1e-12)).solve(f, g)
    Qc = np.zeros((4, 4))
    Qc[:2, :2] = 0.5 * a * 1.5 * 2.0 * np.linalg.inv(P[:2, :2] + S[:2, :2])
    want = _riccati_tracking(mpc.A, mpc.B, Qc, r, x0, xs, H)
    np.testing.assert_allclose(res.controls[:, 0, :], want, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(res_diag.controls[:, 0, :], want, rtol=1e-4, atol=1e-3)
    # and the solver's point is at least as good as the exact optimum, to rounding
    assert res.objective <= mpc.objective(want[:, None, :], f, g) + 1e-9


def test_paper_step_and_finite_difference_mode_agree():
    f, g = paper_mixtures()
    a = RFSMPC(warm_start=False).solve(f, g)
    b = RFSMPC(warm_start=False, gradient="finite_difference", solver="BFGS").solve(f, g)
    assert a.success and a.status == "converged"
    assert a.objective <= b.objective + 1e-6
    np.testing.assert_allclose(a.action, b.action, rtol=1e-3, atol=0.5)
    # symmetry of the problem: equal magnitude, inward-pointing corrections
    assert np.allclose(np.abs(a.action), np.abs(a.action[0, 0]), rtol=1e-6)
    assert np.all(np.sign(a.action) == -np.sign(f.means[:, :2]))
    assert a.predicted_means.shape == (2, 4, 4)
    np.testing.assert_allclose(
        a.predicted_means[1], f.means @ a_matrix().T + a.action @ b_matrix().T
    )


def a_matrix() -> np.ndarray:
    return double_integrator(0.008)[0]


def b_matrix() -> np.ndarray:
    return double_integrator(0.008)[1]


def test_double_integrator_zero_order_hold():
    A, B, Q = double_integrator(0.5, accel_noise_std=2.0)
    # exact for constant acceleration: p' = p + v dt + a dt^2 / 2, v' = v + a dt
    x, u = np.array([1.0, 2.0, 3.0, 4.0]), np.array([-1.0, 0.5])
    np.testing.assert_allclose(A @ x + B @ u, [1 + 1.5 - 0.125, 2 + 2 + 0.0625, 2.5, 4.25])
    np.testing.assert_allclose(Q, 4.0 * B @ B.T)
    with pytest.raises(ValueError, match="dt"):
        double_integrator(0.0)


def test_warm_start_is_shifted_previous_solution():
    f, g = paper_mixtures()
    mpc = RFSMPC(horizon=4)
    first = mpc.solve(f, g)
    guess = mpc.initial_guess(first.controls.shape)
    np.testing.assert_array_equal(guess[:3], first.controls[1:])
    np.testing.assert_array_equal(guess[3], first.controls[3])
    again = mpc.solve(f, g, initial_controls=first.controls)
    assert again.iterations <= 2
    assert again.objective == pytest.approx(first.objective, rel=1e-9)
    mpc.reset()
    assert mpc.previous_controls is None
    assert np.all(mpc.initial_guess(first.controls.shape) == 0)
    cold = RFSMPC(horizon=4, warm_start=False)
    cold.solve(f, g)
    assert np.all(cold.initial_guess(first.controls.shape) == 0)


def test_acceleration_bounds_are_respected():
    f, g = paper_mixtures()
    free = RFSMPC(horizon=3).solve(f, g)
    bounded_mpc = RFSMPC(horizon=3, max_accel=300.0)
    bounded = bounded_mpc.solve(f, g)
    assert np.abs(free.controls).max() > 300.0
    assert np.abs(bounded.controls).max() <= 300.0 + 1e-9
    assert np.isclose(np.abs(bounded.controls).max(), 300.0)
    clipped = np.clip(free.controls, -300.0, 300.0)
    assert bounded.objective <= bounded_mpc.objective(clipped, f, g) + 1e-9
    # a warm start outside the bounds is clipped
    res = bounded_mpc.solve(f, g, initial_controls=np.full((3, 4, 2), 1e6))
    assert np.abs(res.controls).max() <= 300.0 + 1e-9


def test_no_components_and_zero_weight_targets():
    g = paper_mixtures()[1]
    res = RFSMPC().solve(GaussianMixture.empty(4), g)
    assert res.controls.shape == (1, 0, 2) and res.status == "no_components"
    f = paper_mixtures()[0]
    g0 = GaussianMixture(np.zeros(4), g.means, g.covs)
    r = RFSMPC(divergence="l2").solve(f, g0)  # D = <f,f>: the components spread out
    assert np.all(np.isfinite(r.controls))
    with pytest.raises(ValueError, match="total weight"):
        RFSMPC(divergence="cauchy_schwarz", dims=None).solve(f, g0)
    with pytest.raises(ValueError, match="total weight"):
        RFSMPC(divergence="l2_softmin").solve(f, g0)


def test_far_apart_mixtures_stay_finite():
    # CS and soft-min work in the log domain: a swarm 1e3 m away still has finite cost/gradient.
    f, g = paper_mixtures()
    far = GaussianMixture(f.weights, f.means + 1e3, f.covs)
    for name in ("cauchy_schwarz", "l2_softmin", "l2_quadratic", "l2"):
        mpc = RFSMPC(divergence=name, horizon=2)
        val, grad = mpc.objective(np.zeros((2, 4, 2)), far, g, return_grad=True)
        assert np.isfinite(val) and np.all(np.isfinite(grad))
        assert np.all(np.isfinite(mpc.solve(far, g).controls))


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"divergence": "kl"}, ValueError, "divergence"),
        ({"horizon": 0}, ValueError, "horizon"),
        ({"horizon": 1.5}, TypeError, "horizon"),
        ({"control_weight": 0.0}, ValueError, "control_weight"),
        ({"max_accel": 0.0}, ValueError, "max_accel"),  # infeasible bound
        ({"max_accel": -1.0}, ValueError, "max_accel"),
        ({"max_accel": 10.0, "solver": "BFGS"}, ValueError, "max_accel"),
        ({"dt": float("nan")}, ValueError, "dt"),
        ({"dims": (0, 4)}, ValueError, "dims"),
        ({"dims": (1, 1)}, ValueError, "dims"),
        ({"solver": "newton"}, ValueError, "solver"),
        ({"gradient": "exact"}, ValueError, "gradient"),
        ({"warm_start": "yes"}, TypeError, "warm_start"),
        ({"not_a_field": 1}, TypeError, "not_a_field"),
    ],
)
def test_config_validation(kwargs, error, match):
    with pytest.raises(error, match=match):
        MPCConfig(**kwargs)


def test_rfsmpc_unknown_keyword_and_config_normalisation():
    with pytest.raises(TypeError, match="not_a_field"):
        RFSMPC(not_a_field=1)
    cfg = MPCConfig(dims=[0, 1])
    assert cfg.dims == (0, 1)
    assert cfg.replace(horizon=3).horizon == 3


def test_bad_mixtures_raise():
    f, g = paper_mixtures()
    mpc = RFSMPC()
    g2 = g.marginal((0, 1))
    with pytest.raises(ValueError, match="dimension"):
        mpc.solve(f, g2)
    with pytest.raises(ValueError, match="dimension"):
        mpc.solve(f.marginal((0, 1)), g)
    bad = GaussianMixture(f.weights, np.where(np.eye(4, dtype=bool), np.nan, f.means), f.covs,
                          validate=False)  # fmt: skip
    with pytest.raises(ValueError, match="finite"):
        mpc.solve(bad, g)
    with pytest.raises(TypeError, match="GaussianMixture"):
        mpc.solve(f.means, g)
    batched = GaussianMixture(f.weights[None], f.means[None], f.covs[None])
    with pytest.raises(ValueError, match="unbatched"):
        mpc.solve(batched, g)
    notpd = GaussianMixture(f.weights, f.means, -f.covs, validate=False)
    with pytest.raises(ValueError, match="positive definite"):
        mpc.solve(notpd, g)
    with pytest.raises(ValueError, match="shape"):
        mpc.solve(f, g, initial_controls=np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="finite"):
        mpc.solve(f, g, initial_controls=np.full((1, 4, 2), np.inf))


def test_failing_solver_falls_back_to_warm_start(monkeypatch):
    f, g = paper_mixtures()
    mpc = RFSMPC(horizon=2)
    good = mpc.solve(f, g)

    def broken(*args, **kwargs):
        raise ValueError("solver exploded")

    monkeypatch.setattr(mpc_solver, "minimize", broken)
    res = mpc.solve(f, g)
    assert res.fallback and res.status == "fallback" and not res.success
    assert "exploded" in res.message
    np.testing.assert_array_equal(res.controls[0], good.controls[1])
    assert np.all(np.isfinite(res.controls))

    class NaNResult:
        x = np.full(16, np.nan)
        message = "nan"
        success = True
        nit = 3

    monkeypatch.setattr(mpc_solver, "minimize", lambda *a, **k: NaNResult())
    res = mpc.solve(f, g)
    assert res.fallback and np.all(np.isfinite(res.controls))
