"""Tests of the batched GM-PHD filter against independent computations.

The independent references are written here with plain Python loops and explicit inverses
(``loop_update``, ``loop_reduce`` follow Vo & Ma 2006, Tables I and II, line by line) and
scipy's multivariate normal density; Stone Soup, an independent library, cross-checks predict +
update in ``test_phd_stonesoup.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.gm.mixture import GaussianMixture

P_BIRTH = np.diag([100.0, 100.0, 25.0, 25.0])


def vo_ma_model(**options) -> phd.PHDModel:
    """Vo & Ma (2006) Section VI model (MATH.md section 6)."""
    birth = GaussianMixture(
        np.array([0.1, 0.1]),
        np.array([[250.0, 250.0, 0.0, 0.0], [-250.0, -250.0, 0.0, 0.0]]),
        np.stack([P_BIRTH, P_BIRTH]),
    )
    spawn = GaussianMixture(
        np.array([0.05]), np.zeros((1, 4)), np.diag([100.0, 100.0, 400.0, 400.0])[None]
    )
    return phd.PHDModel.constant_velocity(
        1.0, 5.0, 10.0, 0.99, 0.98, 12.5e-6, birth, spawn=spawn, **options
    )


def random_mixture(rng, B, J, d=4, spread=50.0, zero_frac=0.0) -> GaussianMixture:
    w = rng.uniform(0.05, 1.0, (B, J))
    w[rng.uniform(size=(B, J)) < zero_frac] = 0.0
    m = rng.normal(0.0, spread, (B, J, d))
    A = rng.normal(size=(B, J, d, d))
    P = A @ np.swapaxes(A, -1, -2) + 5.0 * np.eye(d)
    return GaussianMixture(w, m, P)


# ------------------------------------------------------------------ independent references
def loop_update(model, w, m, P, Z, pd, kappa, newborn=None):
    """Vo & Ma Table I, update step, one observer, plain loops. Returns lists (w, m, P)."""
    J = len(w)
    H, R = model.H, model.R
    newborn = np.zeros(J, bool) if newborn is None else newborn
    out_w = [0.0 if newborn[j] else (1 - pd[j]) * w[j] for j in range(J)]
    out_m = [m[j] for j in range(J)]
    out_P = [P[j] for j in range(J)]
    gains, posts, preds = [], [], []
    for j in range(J):
        S = H @ P[j] @ H.T + R
        K = P[j] @ H.T @ np.linalg.inv(S)
        gains.append(K)
        posts.append((np.eye(len(m[j])) - K @ H) @ P[j])
        preds.append((H @ m[j], S))
    for z in Z:
        num = [
            pd[j] * w[j] * multivariate_normal(preds[j][0], preds[j][1]).pdf(z) for j in range(J)
        ]
        den = kappa + sum(num)
        for j in range(J):
            out_w.append(num[j] / den if den > 0 else 0.0)
            out_m.append(m[j] + gains[j] @ (z - preds[j][0]))
            out_P.append(posts[j])
    return np.array(out_w), np.array(out_m), np.array(out_P)


def loop_reduce(w, m, P, T, U, jmax):
    """Vo & Ma Table II, one observer: prune, merge, cap; output sorted by decreasing weight."""
    I = [i for i in range(len(w)) if w[i] > T]
    merged = []
    while I:
        j = max(I, key=lambda i: (w[i], -i))  # heaviest, lowest index on ties
        L = [i for i in I if (m[i] - m[j]) @ np.linalg.inv(P[i]) @ (m[i] - m[j]) <= U or i == j]
        wt = sum(w[i] for i in L)
        mt = sum(w[i] * m[i] for i in L) / wt
        Pt = sum(w[i] * (P[i] + np.outer(mt - m[i], mt - m[i])) for i in L) / wt
        merged.append((wt, mt, Pt))
        I = [i for i in I if i not in L]
    merged.sort(key=lambda t: -t[0])
    return merged[:jmax]


def assert_matches_reduced(mix, merged, b=None, rtol=1e-8, atol=1e-8):
    w = mix.weights if b is None else mix.weights[b]
    m = mix.means if b is None else mix.means[b]
    P = mix.covs if b is None else mix.covs[b]
    n = len(merged)
    assert np.count_nonzero(w) == n
    np.testing.assert_allclose(w[:n], [t[0] for t in merged], rtol=rtol, atol=atol)
    if n:
        np.testing.assert_allclose(m[:n], np.array([t[1] for t in merged]), rtol=rtol, atol=1e-6)
        np.testing.assert_allclose(P[:n], np.array([t[2] for t in merged]), rtol=rtol, atol=1e-6)
    assert np.all(w[n:] == 0.0)


# ------------------------------------------------------------------ hand-worked update
def test_one_component_one_measurement_matches_hand_kalman_update_with_birth():
    model = phd.PHDModel.constant_velocity(
        1.0,
        2.0,
        3.0,
        0.9,
        0.8,
        1e-3,
        GaussianMixture(np.array([0.2]), np.array([[5.0, 5.0, 0.0, 0.0]]), P_BIRTH[None]),
    )
    prior = GaussianMixture(np.array([0.7]), np.array([[1.0, 2.0, 0.5, -0.3]]), np.eye(4)[None])
    pred = phd.predict(model, prior)
    # predicted: survivor then birth
    F, Q = model.F, model.Q
    np.testing.assert_allclose(pred.weights, [0.9 * 0.7, 0.2])
    np.testing.assert_allclose(pred.means[0], F @ prior.means[0])
    np.testing.assert_allclose(pred.covs[0], F @ np.eye(4) @ F.T + Q)
    np.testing.assert_allclose(pred.means[1], [5.0, 5.0, 0.0, 0.0])
    z = np.array([2.0, 1.5])
    post = phd.update(model, pred, z[None], np.array([True]))
    assert post.n_components == 4  # 2 missed + 2 detected
    H, R = model.H, model.R
    q = [multivariate_normal(H @ pred.means[j], H @ pred.covs[j] @ H.T + R).pdf(z) for j in (0, 1)]
    den = 1e-3 + 0.8 * (pred.weights[0] * q[0] + pred.weights[1] * q[1])
    expected_w = [0.2 * pred.weights[0], 0.2 * pred.weights[1]] + [
        0.8 * pred.weights[j] * q[j] / den for j in (0, 1)
    ]
    np.testing.assert_allclose(post.weights, expected_w, rtol=1e-12)
    for j in (0, 1):
        P = pred.covs[j]
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        np.testing.assert_allclose(post.means[2 + j], pred.means[j] + K @ (z - H @ pred.means[j]))
        np.testing.assert_allclose(post.covs[2 + j], (np.eye(4) - K @ H) @ P, atol=1e-12)
        np.testing.assert_allclose(post.means[j], pred.means[j])
        np.testing.assert_allclose(post.covs[j], P)


def test_predict_spawn_and_birth_terms():
    model = vo_ma_model()
    prior = random_mixture(np.random.default_rng(1), 2, 3)
    pred = phd.predict(model, prior)
    assert pred.weights.shape == (2, 3 + 3 * 1 + 2)
    F, Q = model.F, model.Q
    for b in range(2):
        for j in range(3):
            Pj = F @ prior.covs[b, j] @ F.T + Q
            np.testing.assert_allclose(pred.weights[b, j], 0.99 * prior.weights[b, j])
            np.testing.assert_allclose(pred.covs[b, j], Pj, rtol=1e-12)
            np.testing.assert_allclose(pred.weights[b, 3 + j], 0.05 * prior.weights[b, j])
            np.testing.assert_allclose(pred.means[b, 3 + j], prior.means[b, j])
            np.testing.assert_allclose(
                pred.covs[b, 3 + j], prior.covs[b, j] + np.diag([100.0, 100, 400, 400]), rtol=1e-12
            )
        np.testing.assert_allclose(pred.weights[b, 6:], [0.1, 0.1])


# ------------------------------------------------------------------ against loop references
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_update_matches_loop_reference(seed):
    rng = np.random.default_rng(seed)
    model = vo_ma_model()
    B, J, M = 3, 6, 5
    pred = random_mixture(rng, B, J, spread=30.0, zero_frac=0.2)
    Z = rng.normal(0.0, 30.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.7
    pd = rng.uniform(0.0, 1.0, (B, J))
    kappa = np.array([1e-4, 0.0, 3e-2])
    newborn = rng.uniform(size=(B, J)) < 0.3
    post = phd.update(
        model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa, newborn=newborn
    )
    assert post.weights.shape == (B, J * (M + 1))
    for b in range(B):
        w, m, P = loop_update(
            model,
            pred.weights[b],
            pred.means[b],
            pred.covs[b],
            Z[b][mask[b]],
            pd[b],
            kappa[b],
            newborn[b],
        )
        keep = np.concatenate([np.ones(J, bool), np.repeat(mask[b], J)])
        np.testing.assert_allclose(post.weights[b][keep], w, rtol=1e-10, atol=1e-300)
        np.testing.assert_allclose(post.means[b][keep], m, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(post.covs[b][keep], P, rtol=1e-10, atol=1e-9)
        assert np.all(post.weights[b][~keep] == 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_reduce_matches_loop_reference(seed):
    rng = np.random.default_rng(seed)
    mix = random_mixture(rng, 4, 25, spread=4.0, zero_frac=0.1)
    w = mix.weights.copy()
    w[:, :5] = 1e-6  # below T: pruned
    mix = GaussianMixture(w, mix.means, mix.covs)
    out = phd.reduce(mix, prune_threshold=1e-5, merge_threshold=4.0, max_components=7)
    assert out.weights.shape == (4, 7)
    for b in range(4):
        merged = loop_reduce(mix.weights[b], mix.means[b], mix.covs[b], 1e-5, 4.0, 7)
        assert_matches_reduced(out, merged, b)


def test_update_and_reduce_matches_loop_reference():
    rng = np.random.default_rng(7)
    model = vo_ma_model()
    B, J, M = 4, 8, 6
    pred = random_mixture(rng, B, J, spread=20.0)
    Z = rng.normal(0.0, 20.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.8
    pd = rng.uniform(0.5, 1.0, (B, J))
    out = phd.update_and_reduce(model, pred, Z, mask, detection_prob=pd, clutter_intensity=1e-4)
    assert out.weights.shape == (B, model.max_components)
    for b in range(B):
        w, m, P = loop_update(
            model, pred.weights[b], pred.means[b], pred.covs[b], Z[b][mask[b]], pd[b], 1e-4
        )
        assert_matches_reduced(out, loop_reduce(w, m, P, 1e-5, 4.0, 100), b, rtol=1e-7)


def test_batched_update_equals_separate_single_observer_updates():
    rng = np.random.default_rng(3)
    model = vo_ma_model()
    B, J, M = 20, 10, 7  # B >= 16: the multi-threaded kernel path
    pred = random_mixture(rng, B, J, spread=40.0)
    Z = rng.normal(0.0, 40.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.6
    mask[0] = False  # one observer without measurements
    Z[~mask] = np.nan  # padding may hold anything
    pd = rng.uniform(0.0, 1.0, (B, J))
    kappa = rng.uniform(0.0, 1e-3, B)
    batched = phd.update_and_reduce(
        model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa
    )
    full = phd.update(model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa)
    for b in range(B):
        single = phd.update_and_reduce(
            model, pred[b], Z[b][mask[b]], None, detection_prob=pd[b], clutter_intensity=kappa[b]
        )
        np.testing.assert_allclose(batched.weights[b], single.weights, rtol=1e-12, atol=0)
        np.testing.assert_allclose(batched.means[b], single.means, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(batched.covs[b], single.covs, rtol=1e-12, atol=1e-9)
        single_full = phd.update(
            model, pred[b], Z[b][mask[b]], detection_prob=pd[b], clutter_intensity=kappa[b]
        )
        np.testing.assert_allclose(full.mass[b], single_full.mass, rtol=1e-12)


# ------------------------------------------------------------------ merging
def test_merge_preserves_moments_including_spread_of_means():
    rng = np.random.default_rng(5)
    d = 4
    means = rng.normal(0.0, 0.3, (6, d))
    covs = np.stack([np.eye(d) * s for s in rng.uniform(1.0, 2.0, 6)])
    weights = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])  # total 3.9 > 1
    out = phd.reduce(
        GaussianMixture(weights, means, covs),
        prune_threshold=0.0,
        merge_threshold=100.0,
        max_components=5,
    )
    W = weights.sum()
    mean = weights @ means / W
    cov = (
        sum(
            w * (P + np.outer(m - mean, m - mean))
            for w, m, P in zip(weights, means, covs, strict=True)
        )
        / W
    )
    assert np.count_nonzero(out.weights) == 1
    np.testing.assert_allclose(out.weights[0], W, rtol=1e-14)
    np.testing.assert_allclose(out.means[0], mean, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out.covs[0], cov, rtol=1e-12)
    # second moment of the mixture E[x x^T] = sum w (P + m m^T) / W is preserved as well
    second = sum(w * (P + np.outer(m, m)) for w, m, P in zip(weights, means, covs, strict=True))
    np.testing.assert_allclose(
        out.weights[0] * (out.covs[0] + np.outer(out.means[0], out.means[0])), second, rtol=1e-12
    )


def test_merge_uses_each_candidate_covariance_anisotropic():
    """Elongated covariances: the merge test uses P_i of the candidate (Vo & Ma), not a distance
    in the first coordinate; compare with the loop reference."""
    means = np.array(
        [[0.0, 0, 0, 0], [55.0, 0, 0, 0], [0.0, 5.0, 0, 0], [0.0, 1.0, 0, 0], [-90.0, 0, 0, 0]]
    )
    wide_x = np.diag([1000.0, 1.0, 1.0, 1.0])
    covs = np.stack([np.eye(4), wide_x, np.eye(4), np.eye(4), wide_x * 3])
    weights = np.array([1.0, 0.5, 0.4, 0.3, 0.2])
    out = phd.reduce(GaussianMixture(weights, means, covs))
    # 55^2 / 1000 = 3.0 <= 4 merges; 5^2 / 1 = 25 does not; 1^2 merges; 90^2 / 3000 = 2.7 merges
    merged = loop_reduce(weights, means, covs, 1e-5, 4.0, 100)
    assert len(merged) == 2
    assert_matches_reduced(out, merged)
    rng = np.random.default_rng(12)
    A = rng.normal(size=(4, 60, 4, 4)) * np.array([30.0, 1.0, 1.0, 1.0])[:, None]
    mix = GaussianMixture(
        rng.uniform(0.1, 1.0, (4, 60)),
        rng.normal(0.0, 40.0, (4, 60, 4)),
        A @ np.swapaxes(A, -1, -2) + np.eye(4),
    )
    out = phd.reduce(mix)
    for b in range(4):
        ref = loop_reduce(mix.weights[b], mix.means[b], mix.covs[b], 1e-5, 4.0, 100)
        assert_matches_reduced(out, ref, b)


def test_identical_components_merge_into_one():
    covs = np.broadcast_to(np.eye(4), (5, 4, 4))
    mix = GaussianMixture(np.full(5, 0.6), np.ones((5, 4)), covs)
    out = phd.reduce(mix, max_components=3)
    np.testing.assert_allclose(out.weights, [3.0, 0.0, 0.0])
    np.testing.assert_allclose(out.means[0], np.ones(4))
    np.testing.assert_allclose(out.covs[0], np.eye(4))
    np.testing.assert_allclose(out.covs[1], np.eye(4))  # padding: identity, zero weight


def test_cap_keeps_heaviest_components():
    means = np.arange(10.0)[:, None] * np.array([[100.0, 0, 0, 0]])
    weights = np.linspace(0.1, 1.0, 10)
    mix = GaussianMixture(weights, means, np.broadcast_to(np.eye(4), (10, 4, 4)))
    out = phd.reduce(mix, max_components=3)
    np.testing.assert_allclose(out.weights, [1.0, 0.9, 0.8])
    np.testing.assert_allclose(out.means[:, 0], [900.0, 800.0, 700.0])


# ------------------------------------------------------------------ state-dependent detection
def test_range_limited_detection_keeps_out_of_range_components():
    model = vo_ma_model()
    means = np.array([[[0.0, 0.0, 0, 0], [500.0, 0.0, 0, 0]]])
    pred = GaussianMixture(np.array([[0.8, 0.9]]), means, np.broadcast_to(P_BIRTH, (1, 2, 4, 4)))
    pd = phd.detection_prob_in_range(means[..., :2], np.zeros((1, 2)), 100.0, 0.98)
    np.testing.assert_allclose(pd, [[0.98, 0.0]])
    out = phd.update_and_reduce(model, pred, np.zeros((1, 0, 2)), detection_prob=pd)
    np.testing.assert_allclose(np.sort(out.weights[0])[::-1][:2], [0.9, 0.02 * 0.8])
    # the constant-p_d filter wipes the unobserved component out instead
    out_const = phd.update_and_reduce(model, pred, np.zeros((1, 0, 2)))
    np.testing.assert_allclose(np.sort(out_const.weights[0])[::-1][:2], [0.02 * 0.9, 0.02 * 0.8])


def test_detection_prob_callable_equals_array():
    model = vo_ma_model()
    rng = np.random.default_rng(11)
    pred = random_mixture(rng, 2, 5, spread=80.0)
    Z = rng.normal(0.0, 80.0, (2, 4, 2))
    sensors = np.array([[0.0, 0.0], [50.0, 0.0]])

    def pd_fn(means):
        return phd.detection_prob_in_range(means[..., :2], sensors, 90.0, 0.9)

    a = phd.update(model, pred, Z, detection_prob=pd_fn)
    b = phd.update(model, pred, Z, detection_prob=pd_fn(pred.means))
    np.testing.assert_array_equal(a.weights, b.weights)


# ------------------------------------------------------------------ adaptive birth
def test_unexplained_probability_is_one_minus_assigned_weight():
    rng = np.random.default_rng(2)
    model = vo_ma_model()
    pred = random_mixture(rng, 2, 4, spread=20.0)
    Z = rng.normal(0.0, 20.0, (2, 3, 2))
    post = phd.update(model, pred, Z)
    u = phd.unexplained_prob(model, pred, Z)
    assigned = post.weights[:, 4:].reshape(2, 3, 4).sum(-1)
    np.testing.assert_allclose(u, 1.0 - assigned, rtol=1e-10)
    _, u_fused = phd.update_and_reduce(model, pred, Z, return_unexplained=True)
    np.testing.assert_allclose(u_fused, u, rtol=1e-10)


def test_birth_from_measurements_weights_means_covariances():
    model = vo_ma_model(
        adaptive_birth=True, adaptive_birth_rate=0.5, adaptive_birth_velocity_std=7.0
    )
    Z = np.array([[[1.0, 2.0], [3.0, 4.0], [9.0, 9.0]]])
    mask = np.array([[True, True, False]])
    u = np.array([[0.9, 0.3, 0.7]])
    birth = phd.birth_from_measurements(model, Z, mask, u)
    np.testing.assert_allclose(birth.weights, [[0.9 * 0.5 / 1.2, 0.3 * 0.5 / 1.2, 0.0]])
    np.testing.assert_allclose(birth.means[0, :2], [[1.0, 2.0, 0, 0], [3.0, 4.0, 0, 0]])
    np.testing.assert_allclose(birth.covs[0, 0], np.diag([100.0, 100.0, 49.0, 49.0]))
    # sum u below nu_b: capped by u itself
    low = phd.birth_from_measurements(model, Z, mask, np.array([[0.1, 0.05, 0.0]]))
    np.testing.assert_allclose(low.weights, [[0.1, 0.05, 0.0]])


def _range_limited_run(adaptive: bool, steps: int = 6):
    """One observer at the origin, range 200 m, no static birth; a target sits at (120, -40)."""
    model = phd.PHDModel.constant_velocity(
        1.0,
        1.0,
        5.0,
        0.99,
        0.95,
        1e-6,
        None,
        adaptive_birth=adaptive,
        adaptive_birth_rate=0.2,
        adaptive_birth_velocity_std=5.0,
    )
    rng = np.random.default_rng(4)
    filt = phd.PHDFilter(model, n_observers=1)
    sensor = np.zeros((1, 2))

    def pd_fn(means):
        return phd.detection_prob_in_range(means[..., :2], sensor, 200.0, 0.95)

    for _ in range(steps):
        z = np.array([[120.0, -40.0]]) + rng.normal(0.0, 5.0, (1, 2))
        filt.step(z[None], detection_prob=pd_fn)
    return filt


def test_adaptive_birth_picks_up_a_never_seen_target():
    filt = _range_limited_run(adaptive=True)
    states, mask = filt.estimate()
    assert mask.sum() == 1
    np.testing.assert_allclose(states[0, 0, :2], [120.0, -40.0], atol=10.0)
    assert 0.8 < filt.expected_count[0] < 1.3
    blind = _range_limited_run(adaptive=False)
    assert blind.expected_count[0] == 0.0
    assert blind.estimate()[1].sum() == 0


# ------------------------------------------------------------------ robustness
def test_degenerate_inputs_give_no_nan():
    model = vo_ma_model()
    rng = np.random.default_rng(9)
    pred = random_mixture(rng, 3, 5)
    cases = {
        "no measurements": (pred, np.zeros((3, 0, 2)), None, {}),
        "all masked": (pred, np.full((3, 4, 2), np.nan), np.zeros((3, 4), bool), {}),
        "all weights zero": (
            GaussianMixture(np.zeros((3, 5)), pred.means, pred.covs),
            rng.normal(size=(3, 4, 2)),
            None,
            {"clutter_intensity": 0.0},
        ),
        "huge clutter": (pred, rng.normal(size=(3, 4, 2)), None, {"clutter_intensity": 1e300}),
        "far measurements, no clutter": (
            pred,
            np.full((3, 2, 2), 1e8),
            None,
            {"clutter_intensity": 0.0},
        ),
        "single component": (
            GaussianMixture(pred.weights[:, :1], pred.means[:, :1], pred.covs[:, :1]),
            rng.normal(size=(3, 2, 2)),
            None,
            {},
        ),
        "identical components": (
            GaussianMixture(
                np.full((3, 4), 0.5),
                np.zeros((3, 4, 4)),
                np.broadcast_to(np.eye(4) * 10, (3, 4, 4, 4)),
            ),
            rng.normal(size=(3, 3, 2)),
            None,
            {},
        ),
        "no components": (GaussianMixture.empty(4, (3,)), rng.normal(size=(3, 3, 2)), None, {}),
    }
    for name, (mix, Z, mask, kw) in cases.items():
        full = phd.update(model, mix, Z, mask, **kw)
        out, u = phd.update_and_reduce(model, mix, Z, mask, return_unexplained=True, **kw)
        for arr in (full.weights, full.means, full.covs, out.weights, out.means, out.covs, u):
            assert np.all(np.isfinite(arr)), name
        assert np.all((u >= 0) & (u <= 1)), name
        np.testing.assert_allclose(out.mass, phd.reduce(full, prune_threshold=1e-5).mass)
    # huge clutter: every measurement is explained by clutter
    out = phd.update(model, pred, rng.normal(size=(3, 4, 2)), clutter_intensity=1e300)
    assert np.all(out.weights[:, 5:] < 1e-290)
    np.testing.assert_allclose(out.weights[:, :5], 0.02 * pred.weights)
    # no clutter, zero intensity: nothing explains z, so u = 1
    _, u = phd.update_and_reduce(
        model,
        GaussianMixture(np.zeros((3, 5)), pred.means, pred.covs),
        rng.normal(size=(3, 2, 2)),
        clutter_intensity=0.0,
        return_unexplained=True,
    )
    np.testing.assert_array_equal(u, 1.0)


def test_extract_repeats_components_by_rounded_weight():
    mix = GaussianMixture(
        np.array([[0.3, 0.7, 1.6, 2.4], [0.0, 0.2, 0.51, 0.0]]),
        np.arange(32.0).reshape(2, 4, 4),
        np.broadcast_to(np.eye(4), (2, 4, 4, 4)),
    )
    states, mask = phd.extract(mix)
    assert states.shape == (2, 5, 4)
    np.testing.assert_array_equal(mask, [[True] * 5, [True, False, False, False, False]])
    np.testing.assert_allclose(states[0, :, 0], [4.0, 8.0, 8.0, 12.0, 12.0])
    np.testing.assert_allclose(states[1, 0], [24.0, 25.0, 26.0, 27.0])
    assert np.all(states[1, 1:] == 0.0)
    s1, m1 = phd.extract(mix[1])
    assert s1.shape == (1, 4) and m1.all()


# ------------------------------------------------------------------ validation
def _cv(**kw):
    args = {
        "dt": 1.0,
        "sigma_accel": 1.0,
        "sigma_meas": 1.0,
        "survival_prob": 0.9,
        "detection_prob": 0.9,
        "clutter_intensity": 0.0,
    }
    args.update(kw)
    return phd.PHDModel.constant_velocity(**args)


def test_model_validation_names_the_field():
    base = _cv()
    good = {
        "F": base.F,
        "Q": base.Q,
        "H": base.H,
        "R": base.R,
        "survival_prob": 0.9,
        "detection_prob": 0.9,
        "clutter_intensity": 0.0,
        "birth": base.birth,
    }
    bad = [
        ({"F": np.eye(3)}, "Q must have shape"),
        ({"F": np.ones((4, 3))}, "F must be square"),
        ({"F": np.full((4, 4), np.nan)}, "F must be finite"),
        ({"H": np.ones((2, 3))}, "H must have shape"),
        ({"H": np.ones((2, 4))}, "H must have full row rank"),
        ({"R": -np.eye(2)}, "R must be positive definite"),
        ({"R": np.array([[1.0, 2.0], [0.0, 1.0]])}, "R must be symmetric"),
        ({"Q": -np.eye(4)}, "Q must be positive semi-definite"),
        ({"survival_prob": 1.5}, "survival_prob"),
        ({"detection_prob": -0.1}, "detection_prob"),
        ({"clutter_intensity": -1.0}, "clutter_intensity"),
        ({"clutter_intensity": float("nan")}, "clutter_intensity"),
        ({"birth": GaussianMixture.empty(2)}, "birth"),
        ({"max_components": 0}, "max_components"),
        ({"prune_threshold": -1.0}, "prune_threshold"),
        ({"adaptive_birth_velocity_std": 0.0}, "adaptive_birth_velocity_std"),
        (
            {
                "birth": GaussianMixture(
                    np.ones(1), np.zeros((1, 4)), -np.eye(4)[None], validate=False
                )
            },
            "positive definite",
        ),
    ]
    for change, message in bad:
        with pytest.raises(ValueError, match=message):
            phd.PHDModel(**{**good, **change})
    with pytest.raises(TypeError, match="survival_prob"):
        phd.PHDModel(**{**good, "survival_prob": "high"})
    with pytest.raises(ValueError, match="dt"):
        _cv(dt=0.0)
    with pytest.raises(ValueError, match="sigma_meas"):
        _cv(sigma_meas=-1.0)


def test_bad_filter_inputs_raise_clear_errors():
    model = vo_ma_model()
    pred = random_mixture(np.random.default_rng(0), 2, 3)
    Z = np.zeros((2, 4, 2))
    with pytest.raises(ValueError, match="measurements must have shape"):
        phd.update(model, pred, np.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match="measurements must have shape"):
        phd.update(model, pred, np.zeros((3, 4, 2)))
    bad = Z.copy()
    bad[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="measurements must be finite"):
        phd.update(model, pred, bad)
    with pytest.raises(ValueError, match="mask must be a bool"):
        phd.update(model, pred, Z, np.ones((2, 4)))
    with pytest.raises(ValueError, match="mask must have shape"):
        phd.update(model, pred, Z, np.ones((2, 3), bool))
    with pytest.raises(ValueError, match="detection_prob must lie"):
        phd.update(model, pred, Z, detection_prob=1.5)
    with pytest.raises(ValueError, match="detection_prob must broadcast"):
        phd.update(model, pred, Z, detection_prob=np.ones((2, 5)))
    with pytest.raises(ValueError, match="clutter_intensity"):
        phd.update(model, pred, Z, clutter_intensity=np.ones(3))
    with pytest.raises(ValueError, match="dimension"):
        phd.predict(model, GaussianMixture.empty(2, (2,)))
    nan_mix = GaussianMixture(pred.weights, np.full((2, 3, 4), np.nan), pred.covs, validate=False)
    with pytest.raises(ValueError, match="finite"):
        phd.update(model, nan_mix, Z)
    not_pd = GaussianMixture(pred.weights, pred.means, -pred.covs, validate=False)
    with pytest.raises(ValueError, match="positive definite"):
        phd.reduce(not_pd)
    with pytest.raises(ValueError, match="positive definite"):
        phd.update_and_reduce(model, not_pd, Z)
    with pytest.raises(ValueError, match="sensing_range"):
        phd.detection_prob_in_range(np.zeros((1, 2, 2)), np.zeros((1, 2)), -1.0, 0.9)
    with pytest.raises(ValueError, match="sensor_positions"):
        phd.detection_prob_in_range(np.zeros((1, 2, 2)), np.zeros((2, 2)), 1.0, 0.9)
    with pytest.raises(ValueError, match="n_observers"):
        phd.PHDFilter(model, n_observers=0)
    with pytest.raises(ValueError, match="initial"):
        phd.PHDFilter(model, n_observers=3, initial=pred)


# ------------------------------------------------------------------ Vo & Ma Section VI
def simulate_vo_ma(steps: int, seed: int):
    """Ground truth and measurements of the Vo & Ma (2006) Section VI scenario.

    Targets 1 and 2 are born at k = 1 at the two birth locations; target 3 is spawned from
    target 1 at k = 66. Truth follows the CV model with process noise; detection p_D = 0.98,
    measurement noise 10 m, 50 Poisson clutter returns uniform on [-1000, 1000]^2.
    """
    model = vo_ma_model()
    rng = np.random.default_rng(seed)
    x = {1: np.array([250.0, 250.0, 2.5, -11.5]), 2: np.array([-250.0, -250.0, 11.5, -2.5])}
    truths, scans = [], []
    L = np.linalg.cholesky(model.Q + 1e-12 * np.eye(4))
    for k in range(1, steps + 1):
        if k > 1:
            x = {i: model.F @ s + L @ rng.normal(size=4) for i, s in x.items()}
        if k == 66:
            x[3] = x[1] + np.array([0.0, 0.0, -20.0, 3.0])
        X = np.array(list(x.values()))
        det = rng.uniform(size=len(X)) < 0.98
        Zt = X[det][:, :2] + rng.normal(0.0, 10.0, (int(det.sum()), 2))
        Zc = rng.uniform(-1000.0, 1000.0, (rng.poisson(50), 2))
        truths.append(X)
        scans.append(np.vstack([Zt, Zc]))
    return model, truths, scans


def run_vo_ma(steps: int, seed: int = 2006):
    model, truths, scans = simulate_vo_ma(steps, seed)
    filt = phd.PHDFilter(model)
    card, errs, n_true = [], [], []
    for X, Z in zip(truths, scans, strict=True):
        filt.step(Z[None])
        states, mask = filt.estimate()
        card.append(float(filt.expected_count[0]))
        n_true.append(len(X))
        errs.append(ospa(X[:, :2], states[0][mask[0]][:, :2], c=100.0, p=1.0))
    return np.array(card), np.array(n_true), np.array(errs)


def _check_vo_ma(card, n_true, errs):
    # Stated bounds (OSPA with c = 100 m, p = 1; seed 2006). The GM-PHD has no
    # one-measurement-per-target constraint, so a clutter return within ~30 m of a target takes
    # up to ~0.9 extra mass for a scan: the per-scan cardinality error reaches ~1.6.
    # Every scan: |E[N] - N| < 2. Over the run: mean |E[N] - N| < 0.6, |mean bias| < 0.4,
    # OSPA mean < 30 m and median < 16 m (an empty or clutter-driven estimate scores ~100 m).
    err = card - n_true
    assert np.all(np.abs(err) < 2.0), np.round(err, 2)
    assert np.abs(err).mean() < 0.6
    assert abs(err.mean()) < 0.4
    assert errs.mean() < 30.0, np.round(errs, 1)
    assert np.median(errs) < 16.0


def test_vo_ma_scenario_full_run():
    card, n_true, errs = run_vo_ma(100)
    _check_vo_ma(card, n_true, errs)
    # the spawned target (k = 66) is tracked: three targets on average from k = 70 on
    assert abs(card[69:].mean() - 3.0) < 0.5
    assert abs(card[:65].mean() - 2.0) < 0.5


# ------------------------------------------------------------------ fused kernel vs reference
@pytest.mark.parametrize(
    ("T", "U", "jmax"), [(1e-5, 4.0, 100), (0.0, 4.0, 100), (1e-3, 0.0, 100), (1e-5, 50.0, 3)]
)
def test_fused_update_and_reduce_equals_reduce_of_update(T, U, jmax):
    rng = np.random.default_rng(21)
    model = vo_ma_model()
    B, J, M = 8, 12, 9
    pred = random_mixture(rng, B, J, spread=30.0, zero_frac=0.2)
    Z = rng.normal(0.0, 30.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.7
    pd = rng.uniform(0.0, 1.0, (B, J))
    kappa = rng.uniform(0.0, 1e-3, B)
    newborn = rng.uniform(size=(B, J)) < 0.2
    kw = {"detection_prob": pd, "clutter_intensity": kappa, "newborn": newborn}
    fused, u = phd.update_and_reduce(
        model, pred, Z, mask, prune_threshold=T, merge_threshold=U, max_components=jmax,
        return_unexplained=True, **kw,
    )  # fmt: skip
    ref = phd.reduce(
        phd.update(model, pred, Z, mask, **kw),
        prune_threshold=T, merge_threshold=U, max_components=jmax,
    )  # fmt: skip
    np.testing.assert_allclose(fused.weights, ref.weights, rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(fused.means, ref.means, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(fused.covs, ref.covs, rtol=1e-10, atol=1e-8)
    u_ref = phd.unexplained_prob(model, pred, Z, mask, detection_prob=pd, clutter_intensity=kappa)
    np.testing.assert_allclose(u, u_ref, rtol=1e-10)


@pytest.mark.parametrize("m_dim", [1, 3])
def test_generic_measurement_dimension_matches_loop_reference(m_dim):
    """Kernels' generic (m != 2) path: a 3-D state observed through an arbitrary H."""
    rng = np.random.default_rng(m_dim)
    d = 3
    H = rng.normal(size=(m_dim, d))
    A = rng.normal(size=(m_dim, m_dim))
    model = phd.PHDModel(
        F=np.eye(d) + 0.1 * rng.normal(size=(d, d)), Q=0.5 * np.eye(d), H=H,
        R=A @ A.T + np.eye(m_dim), survival_prob=0.95, detection_prob=0.9,
        clutter_intensity=1e-3, birth=GaussianMixture.empty(d),
    )  # fmt: skip
    pred = random_mixture(rng, 2, 5, d=d, spread=3.0)
    Z = rng.normal(0.0, 3.0, (2, 4, m_dim))
    out = phd.update_and_reduce(model, pred, Z)
    for b in range(2):
        pd = np.full(5, 0.9)
        w, m, P = loop_update(model, pred.weights[b], pred.means[b], pred.covs[b], Z[b], pd, 1e-3)
        assert_matches_reduced(out, loop_reduce(w, m, P, 1e-5, 4.0, 100), b, rtol=1e-7)


def test_filter_step_equals_pure_function_chain():
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.3)
    rng = np.random.default_rng(8)
    filt = phd.PHDFilter(model, n_observers=3)
    post = filt.intensity
    pending = None
    for _ in range(4):
        Z = rng.uniform(-300.0, 300.0, (3, 6, 2))
        mask = rng.uniform(size=(3, 6)) < 0.8
        filt.step(Z, mask)
        pred = phd.predict(model, post)
        newborn = np.zeros(pred.weights.shape, bool)
        if pending is not None:
            nb = phd.predict_newborn(model, pending)
            pred = GaussianMixture.concatenate([pred, nb])
            newborn = np.concatenate([newborn, np.ones(nb.weights.shape, bool)], axis=1)
        post, u = phd.update_and_reduce(
            model, pred, Z, mask, newborn=newborn, return_unexplained=True
        )
        pending = phd.birth_from_measurements(model, Z, mask, u)
        np.testing.assert_array_equal(filt.intensity.weights, post.weights)
        np.testing.assert_array_equal(filt.pending_birth.weights, pending.weights)
    assert filt.intensity.weights.shape == (3, model.max_components)


def test_same_inputs_same_outputs_bit_for_bit():
    model, _, scans = simulate_vo_ma(10, 5)
    runs = []
    for _ in range(2):
        filt = phd.PHDFilter(model)
        for Z in scans:
            filt.step(Z[None])
        runs.append(filt.intensity)
    np.testing.assert_array_equal(runs[0].weights, runs[1].weights)
    np.testing.assert_array_equal(runs[0].means, runs[1].means)
