"""The stateful GM-PHD filter and the estimate (rfs_swarm_env.gm.phd): adaptive birth, the Vo &
Ma (2006) Section VI scenario, batches of filters run by rows."""

from __future__ import annotations

import numpy as np
import pytest
from phd_loops import (
    simulate_vo_ma,
    vo_ma_model,
)

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.metrics import ospa
from rfs_swarm_env.gm.mixture import GaussianMixture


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


def test_filter_step_equals_pure_function_chain():
    """step == scan + birth_from_measurements + compact_births (bit for bit); == the numpy
    prediction chain up to rounding."""
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.3)
    rng = np.random.default_rng(8)
    filt = phd.PHDFilter(model, n_observers=3)
    post = ref = filt.intensity
    pending = ref_pending = None
    for _ in range(4):
        Z = rng.uniform(-300.0, 300.0, (3, 6, 2))
        mask = rng.uniform(size=(3, 6)) < 0.8
        filt.step(Z, mask)
        post, u = phd.scan(model, post, Z, mask, births=pending)
        pending = phd.compact_births(phd.birth_from_measurements(model, Z, mask, u), 0.0)
        np.testing.assert_array_equal(filt.intensity.weights, post.weights)
        np.testing.assert_array_equal(filt.intensity.means, post.means)
        np.testing.assert_array_equal(filt.pending_birth.weights, pending.weights)
        pred = phd.predict(model, ref)
        newborn = np.zeros(pred.weights.shape, bool)
        if ref_pending is not None:
            nb = phd.predict_newborn(model, ref_pending)
            pred = GaussianMixture.concatenate([pred, nb])
            newborn = np.concatenate([newborn, np.ones(nb.weights.shape, bool)], axis=1)
        ref, u_ref = phd.update_and_reduce(
            model, pred, Z, mask, newborn=newborn, return_unexplained=True
        )
        ref_pending = phd.birth_from_measurements(model, Z, mask, u_ref)
        np.testing.assert_allclose(filt.intensity.weights, ref.weights, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-12)
    assert filt.intensity.weights.shape == (3, model.max_components)


def test_filter_rows_run_a_subset_with_their_pending_births():
    """Filters that do not run keep their state; births follow their filter across subsets;
    an empty filter (seed_empty) gives every measurement birth weight u(z)."""
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.2)
    rng = np.random.default_rng(3)
    filt = phd.PHDFilter(model, n_observers=6, birth_threshold=1e-4, seed_empty=True)
    full = phd.PHDFilter(model, n_observers=6, birth_threshold=1e-4, seed_empty=True)
    target = rng.uniform(-200, 200, (6, 3, 2))
    for rows in ([0, 2, 3, 5], [2, 3, 4], [0, 2, 3, 4, 5], [3, 4]):
        ids = np.array(rows)
        Z = target[ids] + rng.normal(0.0, 10.0, (ids.size, 3, 2))
        before = filt.intensity.weights.copy()
        post = filt.step(Z, rows=ids)
        np.testing.assert_array_equal(filt.intensity.weights[ids], post.weights)
        others = np.setdiff1d(np.arange(6), ids)
        np.testing.assert_array_equal(filt.intensity.weights[others], before[others])
        np.testing.assert_array_equal(filt.pending_rows, ids)
        # the same scan on a filter that holds only these rows
        one = phd.PHDFilter(model, n_observers=ids.size, birth_threshold=1e-4, seed_empty=True)
        one.intensity = GaussianMixture(
            before[ids], full.intensity.means[ids], full.intensity.covs[ids], validate=False
        )
        if full.pending_birth is not None:
            rows_before = full.pending_rows
            one.pending_birth = phd.births_for_rows(full.pending_birth, rows_before, ids)
        ref = one.step(Z)
        np.testing.assert_array_equal(post.weights, ref.weights)
        np.testing.assert_array_equal(post.means, ref.means)
        full.intensity = GaussianMixture(
            filt.intensity.weights.copy(),
            filt.intensity.means.copy(),
            filt.intensity.covs.copy(),
            validate=False,
        )
        full.pending_birth, full.pending_rows = filt.pending_birth, filt.pending_rows
    fresh = phd.PHDFilter(model, n_observers=1, seed_empty=True)
    Z = np.array([[[0.0, 0.0], [50.0, 0.0]]])
    fresh.step(Z)
    np.testing.assert_array_equal(fresh.pending_birth.weights, [[1.0, 1.0]])
    filt.clear(np.array([3]))
    assert filt.expected_count[3] == 0.0
    with pytest.raises(ValueError, match="rows"):
        filt.step(Z, rows=np.array([4, 2]))
    with pytest.raises(ValueError, match="sensors or detection_prob"):
        filt.step(Z, rows=np.array([1]), sensors=np.zeros((1, 2)), detection_prob=0.5)


def test_empty_filter_births_beyond_the_cap_are_reduced_like_an_intensity():
    """An empty filter seeds one birth of weight 1 per measurement; beyond max_components they
    are merged (weight, mean and covariance with the spread of the means, computed here from
    the measurements) and capped; an empty filter with fewer births and a filter with an
    estimate keep theirs as they are."""
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.2, max_components=5)
    rng = np.random.default_rng(7)
    centres = np.array([[-300.0, 0.0], [0.0, 250.0], [300.0, -100.0]])
    clustered = np.repeat(centres, 4, axis=0) + rng.uniform(-2.0, 2.0, (12, 2))
    spread = np.linspace(-400.0, 400.0, 12)
    apart = np.stack([spread, -spread], axis=1)  # 73 m apart: nothing merges
    Z = np.stack([clustered, apart, apart + 1000.0])  # row 2: far from its estimate
    mask = np.ones((3, 12), dtype=bool)
    mask[1, 3:] = False  # three births: within the cap
    initial = GaussianMixture(
        np.array([[0.0], [0.0], [2.0]]),
        np.zeros((3, 1, 4)),
        np.broadcast_to(100.0 * np.eye(4), (3, 1, 4, 4)),
    )
    filt = phd.PHDFilter(model, 3, initial, birth_threshold=1e-4, seed_empty=True)
    filt.step(Z, mask)
    b = filt.births()
    kept = b.weights > 0
    np.testing.assert_array_equal(kept.sum(axis=1), [3, 3, 12])
    # row 0: the three clusters of four, merged
    order = np.argsort(b.means[0, kept[0], 0])
    w0, m0, P0 = b.weights[0, kept[0]][order], b.means[0, kept[0]][order], b.covs[0, kept[0]][order]
    np.testing.assert_allclose(w0, 4.0)
    for c in range(3):
        pts = clustered[4 * c : 4 * c + 4]
        np.testing.assert_allclose(m0[c, :2], pts.mean(axis=0), rtol=0, atol=1e-9)
        np.testing.assert_allclose(m0[c, 2:], 0.0, atol=1e-12)
        spread_cov = np.cov(pts.T, bias=True)
        np.testing.assert_allclose(P0[c, :2, :2], model._birth_cov[:2, :2] + spread_cov, atol=1e-9)
        np.testing.assert_allclose(P0[c, 2:, 2:], model._birth_cov[2:, 2:], atol=1e-9)
    # row 1: three births of weight 1, unmerged; row 2: nu_b in all over all 12 measurements
    np.testing.assert_array_equal(b.weights[1, kept[1]], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(b.means[1, kept[1], :2], apart[:3])
    assert b.weights[2].sum() == pytest.approx(0.2, rel=1e-6)
    # twelve births that do not merge: the cap keeps five (the first five, weights tied)
    lone = phd.PHDFilter(model, 1, birth_threshold=1e-4, seed_empty=True)
    lone.step(apart[None])
    np.testing.assert_array_equal(lone.births().weights, [[1.0] * 5])
    np.testing.assert_array_equal(lone.births().means[0, :, :2], apart[:5])
    # the next scan predicts the posterior's components plus the five capped births
    pred, newborn = lone.predicted()
    assert newborn.sum() == 5
    assert pred.n_components == phd.predict(model, lone.intensity).n_components + 5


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


def _trimmed(Z: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The measurement rows without their trailing all-empty slots."""
    used = np.flatnonzero(mask.any(axis=0))
    m = int(used[-1]) + 1 if used.size else 0
    return Z[:, :m], mask[:, :m]


def _same_births(a: GaussianMixture, b: GaussianMixture) -> None:
    """Equal births up to zero-weight padding slots (compacted alike, compared bit for bit)."""
    a, b = phd.compact_births(a, 0.0), phd.compact_births(b, 0.0)
    for name in ("weights", "means", "covs"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_stepping_disjoint_subsets_keeps_the_pending_births_of_each():
    """keep_other_pending: rows A then rows B == all rows at once (posteriors and births, bit
    for bit, over several scans); without it A's births are lost."""
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.2)
    rng = np.random.default_rng(11)
    n = 7
    subsets = (np.array([0, 2, 3, 6]), np.array([1, 4, 5]))
    target = rng.uniform(-200.0, 200.0, (n, 4, 2))
    whole = phd.PHDFilter(model, n, birth_threshold=1e-4, seed_empty=True)
    parts = phd.PHDFilter(model, n, birth_threshold=1e-4, seed_empty=True)
    for k in range(5):
        Z = target + rng.normal(0.0, 10.0, target.shape)
        mask = rng.uniform(size=(n, 4)) < 0.7
        whole.step(Z, mask)
        for rows in subsets if k % 2 == 0 else subsets[::-1]:
            parts.step(*_trimmed(Z[rows], mask[rows]), rows=rows, keep_other_pending=True)
        for name in ("weights", "means", "covs"):
            np.testing.assert_array_equal(
                getattr(parts.intensity, name), getattr(whole.intensity, name)
            )
        assert parts.births().weights.sum() > 0
        _same_births(parts.births(), whole.births())
        np.testing.assert_array_equal(parts.pending_rows, np.arange(n))
    # without the option the first subset's births are gone
    plain = phd.PHDFilter(model, n, birth_threshold=1e-4, seed_empty=True)
    for rows in subsets:
        plain.step(Z[rows], mask[rows], rows=rows)
    a = subsets[0]
    assert not np.any(plain.births(a).weights)
    assert np.any(whole.births(a).weights)
    # an empty subset keeps every pending birth with the option, drops them without
    before = parts.births()
    parts.step(
        np.zeros((0, 0, 2)), np.zeros((0, 0), bool), rows=np.zeros(0, int), keep_other_pending=True
    )
    _same_births(parts.births(), before)
    parts.step(np.zeros((0, 0, 2)), np.zeros((0, 0), bool), rows=np.zeros(0, int))
    assert parts.births() is None


def test_clear_forgets_the_pending_births_of_its_rows():
    model = vo_ma_model(adaptive_birth=True, adaptive_birth_rate=0.2)
    rng = np.random.default_rng(12)
    n = 5
    target = rng.uniform(-200.0, 200.0, (n, 3, 2))
    filt = phd.PHDFilter(model, n, birth_threshold=1e-4, seed_empty=True)
    for _ in range(2):
        filt.step(target + rng.normal(0.0, 10.0, target.shape))
    before = filt.births()
    assert np.all(before.weights.sum(axis=1) > 0)
    gone = np.array([1, 3])
    filt.clear(gone)
    after = filt.births()
    assert not np.any(after.weights[gone]) and not np.any(filt.intensity.weights[gone])
    kept = np.array([0, 2, 4])
    _same_births(after[kept], before[kept])
    np.testing.assert_array_equal(filt.pending_rows, kept)
    # the cleared filters restart as new ones: their next scan is a fresh filter's first
    Z = target + rng.normal(0.0, 10.0, target.shape)
    post = filt.step(Z[gone], rows=gone, keep_other_pending=True)
    fresh = phd.PHDFilter(model, gone.size, birth_threshold=1e-4, seed_empty=True)
    ref = fresh.step(Z[gone])
    np.testing.assert_array_equal(post.weights, ref.weights)
    live = ref.weights > 0
    np.testing.assert_array_equal(post.means[live], ref.means[live])
    _same_births(filt.births(gone), fresh.births())
    _same_births(filt.births(kept), before[kept])  # the others still hold theirs
    # a bool mask clears too; clearing every pending row leaves none
    mask = np.zeros(n, dtype=bool)
    mask[[0, 2]] = True
    filt.clear(mask)
    np.testing.assert_array_equal(filt.pending_rows, [1, 3, 4])
    filt.clear(np.arange(n))
    assert filt.births() is None and filt.pending_rows is None
    assert not np.any(filt.intensity.weights)


@pytest.mark.parametrize("gate", [9.21, 13.8, 50.0])
def test_gated_scan_differs_from_the_ungated_by_the_gated_out_terms(gate):
    # Mahalanobis gating (scan(..., gate=g), the observers' scans): a pair with
    # nu^T S^-1 nu > g is dropped from L(z) = kappa + sum_j p_D w_j N(z; H m_j, S_j), so
    # 0 <= L(z) - L_g(z) <= sum_j p_D w_j exp(-g / 2) / sqrt(det 2 pi S_j), u_g(z) >= u(z), and
    # without pruning or merging the posterior mass drops by exactly sum_z (u_g(z) - u(z))
    model = phd.PHDModel.constant_velocity(
        1.0, 2.0, 3.0, 0.99, 0.9, 1e-4, None,
        prune_threshold=0.0, merge_threshold=0.0, max_components=2000,
    )  # fmt: skip
    rng = np.random.default_rng(12)
    B, J, M = 3, 25, 20
    m = rng.normal(0.0, 15.0, (B, J, 4))
    A = rng.normal(size=(B, J, 4, 4))
    prior = GaussianMixture(
        rng.uniform(0.05, 1.0, (B, J)), m, A @ np.swapaxes(A, -1, -2) + 5.0 * np.eye(4)
    )
    Z = rng.normal(0.0, 15.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.8
    post, u = phd.scan(model, prior, Z, mask)
    post_g, u_g = phd.scan(model, prior, Z, mask, gate=gate)
    pred = phd.predict(model, prior)
    S = model.H @ pred.covs @ model.H.T + model.R
    bound = (model.detection_prob * pred.weights * np.exp(-gate / 2.0)).sum(axis=1) / np.sqrt(
        np.linalg.det(2.0 * np.pi * S)
    ).min(axis=1)  # (B,): every gated term is below its share of this
    kappa = model.clutter_intensity
    L, L_g = kappa / np.where(mask, u, 1.0), kappa / np.where(mask, u_g, 1.0)
    assert np.all(L_g[mask] <= L[mask] * (1 + 1e-12))
    assert np.all((L - L_g)[mask] <= np.broadcast_to(bound[:, None], mask.shape)[mask] + 1e-15)
    assert np.any((u_g - u)[mask] > 0)  # something was gated out
    np.testing.assert_array_equal(u[~mask], 0.0)
    lost = post.weights.sum(axis=1) - post_g.weights.sum(axis=1)
    np.testing.assert_allclose(
        lost, np.where(mask, u_g - u, 0.0).sum(axis=1), rtol=1e-9, atol=1e-12
    )
