"""Tests of the covariance-steering RFS-MPC kernel (``_mpc_kernels.steered_objective``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import central_difference

from rfs_swarm_env._kernels import mpc as kern
from rfs_swarm_env.control.mpc import RFSMPC, double_integrator
from rfs_swarm_env.gm.mixture import GaussianMixture

KINDS = {
    "l2": kern.KIND_L2,
    "cauchy_schwarz": kern.KIND_CS,
    "l2_quadratic": kern.KIND_L2_QUADRATIC,
    "l2_softmin": kern.KIND_L2_SOFTMIN,
}
DT, SIGMA, R, SCALE, ATTR = 0.3, 0.4, 0.05, 2.5, 0.7


def random_mixture(
    rng: np.random.Generator, n: int, spread: float = 1.5, zero: int | None = None
) -> GaussianMixture:
    means = rng.normal(scale=spread, size=(n, 4))
    L = rng.normal(scale=0.3, size=(n, 4, 4))
    covs = L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(4)
    w = rng.uniform(0.5, 2.0, size=n)
    if zero is not None:
        w[zero] = 0.0
    return GaussianMixture(w, means, covs)


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def kernel_args(f: GaussianMixture, g: GaussianMixture, log_gg: float) -> dict:
    """Position-marginal target data and weights in the kernel's layout."""
    return {
        "w": np.ascontiguousarray(f.weights),
        "logw": _log(f.weights),
        "tx": np.ascontiguousarray(g.means[:, :2]),
        "v": np.ascontiguousarray(g.weights),
        "logv": _log(g.weights),
        "S": np.ascontiguousarray(g.covs[:, :2, :2]),
        "log_gg": float(log_gg),
    }


def log_gg_of(g: GaussianMixture) -> float:
    """``ln <g, g>`` of the target position marginals, by hand."""
    tot = 0.0
    for j in range(g.n_components):
        for m in range(g.n_components):
            C = g.covs[j, :2, :2] + g.covs[m, :2, :2]
            d = g.means[j, :2] - g.means[m, :2]
            q = d @ np.linalg.solve(C, d)
            tot += (
                g.weights[j]
                * g.weights[m]
                * math.exp(-0.5 * q)
                / (2 * math.pi * math.sqrt(np.linalg.det(C)))
            )
    return math.log(tot)


def evaluate(u, gains, f, A, B, Qn, kind, args, need_grad=True):
    grad_u = np.full(u.shape, np.nan)
    grad_g = np.full(u.shape, np.nan)
    val = kern.steered_objective(
        u, gains, np.ascontiguousarray(f.means), np.ascontiguousarray(f.covs), A, B, Qn, R,
        args["w"], args["logw"], args["tx"], args["v"], args["logv"], args["S"], kind, SCALE,
        ATTR, args["log_gg"], need_grad, grad_u, grad_g,
    )  # fmt: skip
    return val, grad_u, grad_g


# ------------------------------------------------------------------ (1) zero gains = existing
@pytest.mark.parametrize("name", list(KINDS))
@pytest.mark.parametrize("horizon", [1, 3])
@pytest.mark.parametrize("zero", [None, 1])
def test_zero_gains_match_horizon_objective(name, horizon, zero):
    rng = np.random.default_rng(10 + horizon)
    f, g = random_mixture(rng, 4, zero=zero), random_mixture(rng, 3)
    mpc = RFSMPC(
        divergence=name, horizon=horizon, dt=DT, control_weight=R, cost_scale=SCALE,
        attraction_weight=ATTR, dims=(0, 1), propagate_covariance=True, accel_noise_std=SIGMA,
    )  # fmt: skip
    prob = mpc.prepare(f, g)
    assert prob.log_gg == pytest.approx(log_gg_of(g), rel=1e-12)
    u = rng.normal(scale=0.5, size=(horizon, 4, 2))
    ref_val, ref_grad = mpc.objective(u, f, g, return_grad=True)
    args = kernel_args(f, g, np.asarray(prob.log_gg).reshape(-1)[0])
    val, grad_u, grad_g = evaluate(u, np.zeros_like(u), f, mpc.A, mpc.B, mpc.Q, KINDS[name], args)
    assert val == pytest.approx(ref_val, rel=1e-10)
    np.testing.assert_allclose(grad_u, ref_grad, rtol=1e-10, atol=1e-12 * np.abs(ref_grad).max())
    assert np.all(np.isfinite(grad_g))
    if zero is not None:
        np.testing.assert_array_equal(grad_g[:, zero], 0.0)
        np.testing.assert_array_equal(grad_u[:, zero], 2 * R * u[:, zero])


# ------------------------------------------------------------------ (2) finite differences
@pytest.mark.parametrize("name", list(KINDS))
@pytest.mark.parametrize("horizon", [1, 4])
def test_gradient_matches_central_differences(name, horizon):
    rng = np.random.default_rng(100 + horizon + 7 * list(KINDS).index(name))
    dt = 0.25
    A, B, Qn = double_integrator(dt, SIGMA)
    f, g = random_mixture(rng, 3), random_mixture(rng, 3)
    args = kernel_args(f, g, log_gg_of(g))
    kind = KINDS[name]
    u = rng.normal(scale=0.5, size=(horizon, 3, 2))
    gains = rng.uniform(0.2, 3.0, size=(horizon, 3, 2))
    val, grad_u, grad_g = evaluate(u, gains, f, A, B, Qn, kind, args)
    assert np.isfinite(val)

    def f_u(x):
        return evaluate(x, gains, f, A, B, Qn, kind, args, need_grad=False)[0]

    def f_g(x):
        return evaluate(u, x, f, A, B, Qn, kind, args, need_grad=False)[0]

    fd_u = central_difference(f_u, u, 1e-5)
    fd_g = central_difference(f_g, gains, 1e-5)
    for fd, an in ((fd_u, grad_u), (fd_g, grad_g)):
        assert np.abs(an).max() > 1e-6  # a non-trivial gradient
        assert np.linalg.norm(fd - an) / np.linalg.norm(an) < 1e-6
        np.testing.assert_allclose(an, fd, rtol=1e-5, atol=1e-7 * np.abs(an).max())


def test_gains_change_the_objective():
    rng = np.random.default_rng(3)
    A, B, Qn = double_integrator(DT, SIGMA)
    f, g = random_mixture(rng, 2), random_mixture(rng, 2)
    args = kernel_args(f, g, log_gg_of(g))
    u = rng.normal(size=(2, 2, 2))
    v0 = evaluate(u, np.zeros_like(u), f, A, B, Qn, kern.KIND_L2, args)[0]
    v1 = evaluate(u, np.full_like(u, 2.0), f, A, B, Qn, kern.KIND_L2, args)[0]
    assert abs(v1 - v0) > 1e-6 * abs(v0)


# ------------------------------------------------------------------ (3) rollout vs numpy
def test_steered_rollout_matches_numpy():
    rng = np.random.default_rng(5)
    n_h, n_k = 4, 3
    A, B, Qn = double_integrator(0.1, 0.7)
    f = random_mixture(rng, n_k)
    u = rng.normal(size=(n_h, n_k, 2))
    gains = rng.uniform(-1.0, 4.0, size=(n_h, n_k, 2))
    means, covs = kern.steered_rollout(u, gains, f.means, f.covs, A, B, Qn)
    assert means.shape == (n_h + 1, n_k, 4)
    assert covs.shape == (n_h + 1, n_k, 4, 4)
    m, P = f.means.copy(), f.covs.copy()
    np.testing.assert_array_equal(means[0], m)
    np.testing.assert_array_equal(covs[0], P)
    for k in range(n_h):
        for i in range(n_k):
            kp, kv = gains[k, i]
            K = np.hstack([kp * np.eye(2), kv * np.eye(2)])
            M = A - B @ K
            m[i] = A @ m[i] + B @ u[k, i]
            P[i] = M @ P[i] @ M.T + Qn
        np.testing.assert_allclose(means[k + 1], m, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(covs[k + 1], P, rtol=1e-12, atol=1e-13)
        np.testing.assert_array_equal(covs[k + 1], np.swapaxes(covs[k + 1], -1, -2))


# ------------------------------------------------------------------ (4) hand-worked case
def test_one_step_closed_form():
    """K = J = 1, L2, H = 1, isotropic P0 and S: every quantity written out per axis."""
    dt, sigma, kp, kv = 0.2, 0.5, 1.5, 0.8
    a, b, s = 0.3, 0.6, 0.25  # position / velocity variance, target variance
    wt, vt = 2.0, 1.5
    m0 = np.array([[1.0, -0.5, 0.4, 0.2]])
    P0 = np.diag([a, a, b, b])[None]
    u = np.array([[[0.7, -1.1]]])
    gains = np.array([[[kp, kv]]])
    n = np.array([[0.2, 0.3]])
    A, B, Qn = double_integrator(dt, sigma)
    # per axis: p' = p + dt v + dt^2/2 u; M = [[1 - kp dt^2/2, dt - kv dt^2/2], [-kp dt, 1 - kv dt]]
    pos = m0[0, :2] + dt * m0[0, 2:] + 0.5 * dt * dt * u[0, 0]
    var = (1 - kp * dt * dt / 2) ** 2 * a + (dt - kv * dt * dt / 2) ** 2 * b
    var += sigma**2 * dt**4 / 4
    d2 = float(np.sum((pos - n[0]) ** 2))
    ff = wt**2 / (4 * math.pi * var)  # N(0; 0, 2 var I) in 2-D
    fg = wt * vt * math.exp(-d2 / (2 * (var + s))) / (2 * math.pi * (var + s))
    gg = vt**2 / (4 * math.pi * s)
    expected = R * float(np.sum(u**2)) + SCALE * (ff - 2 * fg + gg)
    w, v = np.array([wt]), np.array([vt])
    val = kern.steered_objective(
        u, gains, m0, P0, A, B, Qn, R, w, np.log(w), n, v, np.log(v), s * np.eye(2)[None],
        kern.KIND_L2, SCALE, ATTR, math.log(gg), False, np.empty((1, 1, 2)), np.empty((1, 1, 2)),
    )  # fmt: skip
    assert val == pytest.approx(expected, rel=1e-13)


# ------------------------------------------------------------------ degenerate input
def test_singular_pair_covariance_gives_inf():
    A, B, _ = double_integrator(DT)
    Qn = np.zeros((4, 4))
    m0 = np.zeros((2, 4))
    m0[1, 0] = 1.0
    P0 = np.zeros((2, 4, 4))  # no noise: P stays 0 and P_i + P_l is singular
    w = np.ones(2)
    tx, v, S = np.zeros((1, 2)), np.ones(1), 0.3 * np.eye(2)[None]
    u = np.zeros((1, 2, 2))
    grad_u, grad_g = np.zeros_like(u), np.zeros_like(u)
    val = kern.steered_objective(
        u, np.zeros_like(u), m0, P0, A, B, Qn, R, w, np.log(w), tx, v, np.log(v), S,
        kern.KIND_L2, SCALE, ATTR, 0.0, True, grad_u, grad_g,
    )  # fmt: skip
    assert val == np.inf
    assert np.all(np.isnan(grad_u)) and np.all(np.isnan(grad_g))


def test_empty_group_adds_nothing():
    rng = np.random.default_rng(8)
    A, B, Qn = double_integrator(DT, SIGMA)
    f, g = random_mixture(rng, 3, zero=2), random_mixture(rng, 2)
    f2 = GaussianMixture(f.weights[:2], f.means[:2], f.covs[:2])
    u = rng.normal(size=(2, 3, 2))
    gains = rng.uniform(0.0, 2.0, size=(2, 3, 2))
    for kind in KINDS.values():
        args, args2 = kernel_args(f, g, log_gg_of(g)), kernel_args(f2, g, log_gg_of(g))
        val, gu, gg = evaluate(u, gains, f, A, B, Qn, kind, args)
        val2, gu2, gg2 = evaluate(
            np.ascontiguousarray(u[:, :2]), np.ascontiguousarray(gains[:, :2]), f2, A, B, Qn,
            kind, args2,
        )  # fmt: skip
        assert val == pytest.approx(val2 + R * float(np.sum(u[:, 2] ** 2)), rel=1e-13)
        np.testing.assert_allclose(gu[:, :2], gu2, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(gg[:, :2], gg2, rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(gg[:, 2], 0.0)
