"""The compiled scan (rfs_swarm_env.gm.phd_scan: reduce, update_and_reduce, scan) against the
numpy and loop references."""

from __future__ import annotations

import numpy as np
import pytest
from phd_loops import (
    P_BIRTH,
    assert_matches_reduced,
    loop_reduce,
    loop_update,
    random_mixture,
    random_scan,
    vo_ma_model,
)

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture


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


@pytest.mark.parametrize(
    ("T", "U", "jmax"), [(1e-5, 4.0, 100), (0.0, 4.0, 100), (1e-3, 0.0, 100), (1e-5, 50.0, 3)]
)
def test_fused_update_and_reduce_equals_reduce_of_update(T, U, jmax):
    rng = np.random.default_rng(21)
    model = vo_ma_model()
    B, J, M = 8, 12, 9
    pred, Z, mask, pd = random_scan(rng, B, J, M)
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


# ------------------------------------------------------------------ scan (prediction in the kernel)
def _scan_model(birth: bool = True, **kw) -> phd.PHDModel:
    static = GaussianMixture(
        np.full(2, 0.1),
        np.array([[0.0, 0, 0, 0], [1.0, 1, 0, 0]]),
        np.broadcast_to(np.diag([0.3, 0.3, 1, 1]), (2, 4, 4)).copy(),
    )
    return phd.PHDModel.constant_velocity(
        0.1, 1.0, 0.1, 0.97, 0.9, 0.05, static if birth else None, **kw
    )


@pytest.mark.parametrize("gate", [np.inf, 50.0])
def test_scan_equals_predict_then_update_and_reduce(gate):
    """scan == predict (+ predict_newborn) -> update_and_reduce with range-limited p_D."""
    rng = np.random.default_rng(21)
    b = 6
    model = _scan_model(prune_threshold=1e-4, merge_threshold=4.0, max_components=15)
    prior = random_mixture(rng, b, 12, spread=2.0, zero_frac=0.15)
    births = random_mixture(rng, b, 4, spread=2.0)
    z = (prior.means @ model.F.T)[:, :7, :2] + 0.1 * rng.normal(size=(b, 7, 2))
    z = np.concatenate([z, rng.uniform(-3, 3, (b, 3, 2))], axis=1)  # clutter
    mask = rng.random((b, 10)) < 0.85
    sensors = rng.uniform(-1, 1, (b, 2))
    pred = phd.predict(model, prior)
    nb = phd.predict_newborn(model, births)
    full = GaussianMixture.concatenate([pred, nb])
    flags = np.arange(full.n_components) >= pred.n_components
    ref, u_ref = phd.update_and_reduce(
        model,
        full,
        z,
        mask,
        newborn=np.broadcast_to(flags, full.weights.shape),
        return_unexplained=True,
        detection_prob=lambda mm: phd.detection_prob_in_range(mm[..., :2], sensors, 2.0, 0.9),
    )
    got, u = phd.scan(
        model, prior, z, mask, births=births, sensors=sensors, sensing_range=2.0, gate=gate
    )
    tol = 1e-9 if np.isinf(gate) else 1e-7
    np.testing.assert_allclose(u, u_ref, atol=tol)
    np.testing.assert_allclose(got.weights, ref.weights, atol=tol)
    live = ref.weights > 1e-6
    np.testing.assert_allclose(got.means[live], ref.means[live], atol=1e-6)
    np.testing.assert_allclose(got.covs[live], ref.covs[live], atol=1e-6)
    assert got.n_components == 15 and np.all(np.diff(got.weights, axis=1) <= 0)


@pytest.mark.parametrize("jmax", [4, 30, 400])
def test_scan_dense_scene_matches_the_numpy_reference(jmax):
    """Many targets, broad and narrow components (shared list and cell lists of the merge) and
    a small cap (early stop of the merge): scan == reduce(update(predict(...)))."""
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
    model = _scan_model(prune_threshold=1e-3, merge_threshold=4.0, max_components=jmax)
    z = targets + 0.1 * rng.normal(size=targets.shape)
    mask = rng.random((b, n_t)) < 0.9
    pred = phd.predict(model, prior)
    full = phd.update(model, pred, z, mask)
    ref = phd.reduce(full, prune_threshold=1e-3, merge_threshold=4.0, max_components=jmax)
    u_ref = phd.unexplained_prob(model, pred, z, mask)
    got, u = phd.scan(model, prior, z, mask)
    np.testing.assert_allclose(u, u_ref, atol=1e-9)
    np.testing.assert_allclose(got.weights, ref.weights, atol=1e-9)
    live = ref.weights > 1e-6
    np.testing.assert_allclose(got.means[live], ref.means[live], atol=1e-6)
    np.testing.assert_allclose(got.covs[live], ref.covs[live], atol=1e-6)


def test_scan_with_spawning_predicts_in_numpy():
    spawn = GaussianMixture(np.array([0.05]), np.zeros((1, 4)), np.diag([1.0, 1, 4, 4])[None])
    model = _scan_model(spawn=spawn)
    rng = np.random.default_rng(2)
    prior = random_mixture(rng, 2, 5, spread=2.0)
    z = rng.uniform(-2, 2, (2, 4, 2))
    got, u = phd.scan(model, prior, z)
    ref, u_ref = phd.update_and_reduce(model, phd.predict(model, prior), z, return_unexplained=True)
    np.testing.assert_array_equal(got.weights, ref.weights)
    np.testing.assert_array_equal(u, u_ref)


def test_scan_rejects_bad_arguments_by_name():
    model = _scan_model()
    prior = random_mixture(np.random.default_rng(0), 2, 3, spread=1.0)
    z = np.zeros((2, 1, 2))
    with pytest.raises(ValueError, match="sensing_range"):
        phd.scan(model, prior, z, sensing_range=0.0)
    with pytest.raises(ValueError, match="sensors"):
        phd.scan(model, prior, z, sensors=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="gate"):
        phd.scan(model, prior, z, gate=np.nan)
    with pytest.raises(ValueError, match="births"):
        phd.scan(model, prior, z, births=random_mixture(np.random.default_rng(1), 3, 2))
    with pytest.raises(ValueError, match="measurements"):
        phd.scan(model, prior, np.zeros((2, 1, 3)))
