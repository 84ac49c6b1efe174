"""The one divergence kernel (rfs_swarm_env._kernels.divergence, and the reward's calls of it in
rfs_swarm_env._kernels.reward) against the numpy reference
(rfs_swarm_env.gm.divergence): every registered kind, both pair evaluations, the gradient."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env._kernels import divergence as kd
from rfs_swarm_env._kernels import reward as kr
from rfs_swarm_env.gm.divergence import REGISTRY, quadratic_term, softmin_term
from rfs_swarm_env.gm.mixture import GaussianMixture


def _mixture(rng: np.random.Generator, n: int, d: int, zero: int | None = None) -> GaussianMixture:
    A = rng.normal(size=(n, d, d)) * 0.4
    w = rng.uniform(0.5, 2.0, n)
    if zero is not None:
        w[zero] = 0.0
    return GaussianMixture(w, rng.normal(size=(n, d)), A @ A.swapaxes(-1, -2) + 0.3 * np.eye(d))


def _arrays(mix: GaussianMixture) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return mix.weights, mix.means, mix.covs


@pytest.mark.parametrize("d", [2, 4])
@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_divergence_value_matches_the_registry(name, d):
    rng = np.random.default_rng(d)
    f, g = _mixture(rng, 4, d, zero=2), _mixture(rng, 3, d)
    spec = REGISTRY[name]
    attr = 0.7 if spec.weight else 0.0
    value, ok = kr.divergence_value(*_arrays(f), *_arrays(g), spec.kind, attr)
    kw = {spec.weight: attr} if spec.weight else {}
    assert ok
    assert value == pytest.approx(float(spec.value(f, g, **kw)), rel=1e-11, abs=1e-13)


def test_divergence_terms_and_empty_swarm():
    rng = np.random.default_rng(5)
    f, g = _mixture(rng, 3, 2), _mixture(rng, 2, 2)
    lff, lfg, lgg, quad, soft, ok = kr.divergence_terms(*_arrays(f), *_arrays(g))
    assert ok
    assert np.exp(lff) - 2 * np.exp(lfg) + np.exp(lgg) == pytest.approx(
        float(REGISTRY["l2"].value(f, g)), rel=1e-11
    )
    assert quad == pytest.approx(float(quadratic_term(f, g)), rel=1e-12)
    assert soft == pytest.approx(float(softmin_term(f, g)), rel=1e-12)
    empty = GaussianMixture(np.zeros(3), f.means, f.covs)
    lff, lfg, lgg2, quad, soft, ok = kr.divergence_terms(*_arrays(empty), *_arrays(g))
    assert ok and lff == lfg == -np.inf and lgg2 == lgg and quad == soft == 0.0
    value, ok = kr.divergence_value(*_arrays(empty), *_arrays(g), kd.KIND_L2, 0.0)
    assert ok and value == pytest.approx(np.exp(lgg), rel=1e-12)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_several_mixtures_per_formation_equal_one_pair_each(name):
    rng = np.random.default_rng(8)
    spec = REGISTRY[name]
    attr = 0.7 if spec.weight else 0.0
    s, r = 5, 3
    fs = [[_mixture(rng, 4, 2, zero=(a + b) % 4 if b else None) for b in range(r)]
          for a in range(s)]  # fmt: skip
    gs = [_mixture(rng, 3, 2) for _ in range(s)]
    f_arrays = [np.stack([np.stack([x[i] for x in map(_arrays, row)]) for row in fs])
                for i in range(3)]  # fmt: skip
    g_arrays = [np.stack([x[i] for x in map(_arrays, gs)]) for i in range(3)]
    values, ok = kr.divergence_values(*f_arrays, *g_arrays, spec.kind, attr)
    assert values.shape == ok.shape == (s, r) and ok.all()
    for b in range(r):  # the formation's terms, computed once, are the same bits
        one, ok1 = kr.divergence_values(*(x[:, b] for x in f_arrays), *g_arrays, spec.kind, attr)
        np.testing.assert_array_equal(values[:, b], one)
        assert ok1.all()


def test_not_positive_definite_pair_is_reported():
    rng = np.random.default_rng(6)
    f, g = _mixture(rng, 2, 2), _mixture(rng, 2, 2)
    bad = f.covs.copy()
    bad[0] = [[1.0, 0.0], [0.0, -5.0]]
    _, ok = kr.divergence_value(f.weights, f.means, bad, *_arrays(g), kd.KIND_L2, 0.0)
    assert not ok


def _step(mode, f, g, kind, attr, want_grad=True, kernel=kd.terms):
    """``kernel`` (``terms`` or its build ``terms_lean``) on unbatched 2-D mixtures
    (``MODE_GAUSS2`` reads the covariances)."""
    n_k, d = f.means.shape
    logw, logv = np.log(f.weights), np.log(g.weights)
    prec_ff, ln_ff = np.empty((1, n_k, n_k, d, d)), np.empty((1, n_k, n_k))
    prec_fg, ln_fg = np.empty((1, n_k, g.n_components, d, d)), np.empty((1, n_k, g.n_components))
    assert kd.pair_precisions(f.covs[None], f.covs[None], prec_ff, ln_ff)
    assert kd.pair_precisions(f.covs[None], g.covs[None], prec_fg, ln_fg)
    prec_gg = np.empty((1, g.n_components, g.n_components, d, d))
    ln_gg = np.empty((1, g.n_components, g.n_components))
    assert kd.pair_precisions(g.covs[None], g.covs[None], prec_gg, ln_gg)
    log_gg = kd.log_self_inner(g.means, logv, prec_gg, ln_gg)
    nch = d if mode == kd.MODE_PRECISION else 5
    grad = np.zeros((n_k, nch))
    work = np.zeros((3, n_k, nch + 1))
    cost = kernel(
        mode, d, f.means, f.covs, logw, f.weights, g.means, g.covs, logv, g.weights, prec_ff, ln_ff,
        prec_fg, ln_fg, 0, kind, 1.3, attr, log_gg, want_grad, grad,
        np.empty(n_k), np.empty(n_k), work[0], work[1], work[2], np.empty(nch + 1),
        np.empty(nch + 1), np.empty(2),
    )  # fmt: skip
    return cost, grad


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_both_pair_evaluations_agree_and_gradients_match(name):
    rng = np.random.default_rng(7)
    f, g = _mixture(rng, 3, 2), _mixture(rng, 3, 2)
    spec = REGISTRY[name]
    attr = 0.4 if spec.weight else 0.0
    c0, g0 = _step(kd.MODE_PRECISION, f, g, spec.kind, attr)
    c1, g1 = _step(kd.MODE_GAUSS2, f, g, spec.kind, attr)
    assert c1 == pytest.approx(c0, rel=1e-12)
    np.testing.assert_allclose(g1[:, :2], g0, rtol=1e-9, atol=1e-12)
    kw = {spec.weight: attr / 1.3} if spec.weight else {}
    assert c0 == pytest.approx(1.3 * float(spec.value(f, g, **kw)), rel=1e-11)
    _, ref = spec.gradient(f, g, **kw)
    np.testing.assert_allclose(g0, 1.3 * ref.means, rtol=1e-9, atol=1e-12)
    # covariance channels (00, 01, 11) of MODE_GAUSS2 against central differences
    eps = 1e-6
    for c, (r, s) in enumerate(((0, 0), (0, 1), (1, 1))):
        for i in range(3):
            covs = [f.covs.copy(), f.covs.copy()]
            for sign, P in zip((1, -1), covs, strict=True):
                P[i, r, s] += sign * eps
                if r != s:
                    P[i, s, r] += sign * eps
            cp, _ = _step(kd.MODE_GAUSS2, GaussianMixture(f.weights, f.means, covs[0]), g,
                          spec.kind, attr, want_grad=False)  # fmt: skip
            cm, _ = _step(kd.MODE_GAUSS2, GaussianMixture(f.weights, f.means, covs[1]), g,
                          spec.kind, attr, want_grad=False)  # fmt: skip
            fd = (cp - cm) / (2 * eps) / (2.0 if r != s else 1.0)
            assert g1[i, 2 + c] == pytest.approx(fd, rel=1e-5, abs=1e-8)


def test_planar_pair_precisions_equal_the_cholesky_form() -> None:
    from rfs_swarm_env._kernels.divergence import pair_precisions, pair_precisions_2d

    rng = np.random.default_rng(4)
    A = rng.normal(size=(2, 3, 2, 2))
    Pa = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(2)
    Bm = rng.normal(size=(2, 5, 2, 2))
    Pb = Bm @ np.swapaxes(Bm, -1, -2) + 0.1 * np.eye(2)
    out = [(np.empty((2, 3, 5, 2, 2)), np.empty((2, 3, 5))) for _ in range(2)]
    assert pair_precisions(Pa, Pb, *out[0]) and pair_precisions_2d(Pa, Pb, *out[1])
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=1e-13)
    C = Pa[:, :, None] + Pb[:, None, :]
    np.testing.assert_allclose(out[1][0], np.linalg.inv(C), rtol=1e-12)
    bad = Pb.copy()
    bad[1, 2] = -np.eye(2)  # C = Pa - I is not positive definite for some pair
    assert not pair_precisions_2d(Pa - 2.0 * np.eye(2), bad, *out[1])


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_shared_covariance_pair_data_equals_the_full_pair_data(name):
    """Pair data on a size-1 axis (one covariance shared by every component, the MPC's case)
    gives bit for bit the cost and gradient of the same data stored once per pair."""
    rng = np.random.default_rng(8)
    f, g = _mixture(rng, 4, 2, zero=1), _mixture(rng, 3, 2)
    f = GaussianMixture(f.weights, f.means, np.broadcast_to(f.covs[0], f.covs.shape).copy())
    spec = REGISTRY[name]
    with np.errstate(divide="ignore"):  # the zero weight: log-weight -inf, an absent slot
        logw, logv = np.log(f.weights), np.log(g.weights)
    out = []
    for n_a in (4, 1):  # full pair data, then the shared axis
        Pa = f.covs[None, :n_a]
        prec_ff, ln_ff = np.empty((1, n_a, n_a, 2, 2)), np.empty((1, n_a, n_a))
        prec_fg, ln_fg = np.empty((1, n_a, 3, 2, 2)), np.empty((1, n_a, 3))
        assert kd.pair_precisions(Pa, Pa, prec_ff, ln_ff)
        assert kd.pair_precisions(Pa, g.covs[None], prec_fg, ln_fg)
        grad = np.zeros((4, 2))
        work = np.zeros((3, 4, 3))
        cost = kd.terms(
            kd.MODE_PRECISION, 2, f.means, f.covs, logw, f.weights, g.means, g.covs, logv,
            g.weights, prec_ff, ln_ff, prec_fg, ln_fg, 0, spec.kind, 1.0, 0.5, 0.1, True, grad,
            np.empty(4), np.empty(4), work[0], work[1], work[2], np.empty(3), np.empty(3),
            np.empty(2),
        )  # fmt: skip
        out.append((cost, grad))
    assert out[0][0] == out[1][0]
    np.testing.assert_array_equal(out[0][1], out[1][1])


@pytest.mark.parametrize("name", sorted(REGISTRY))
@pytest.mark.parametrize("mode", ["MODE_PRECISION", "MODE_GAUSS2"])
@pytest.mark.parametrize("want_grad", [True, False])
def test_the_build_without_reference_counting_is_the_same_kernel(name, mode, want_grad):
    rng = np.random.default_rng(11)
    f, g = _mixture(rng, 4, 2), _mixture(rng, 3, 2)
    kind, m = REGISTRY[name].kind, getattr(kd, mode)
    c0, g0 = _step(m, f, g, kind, 0.7, want_grad)
    c1, g1 = _step(m, f, g, kind, 0.7, want_grad, kernel=kd.terms_lean)
    assert np.isfinite(c0) and c1 == c0
    np.testing.assert_array_equal(g1, g0)
    assert kd.terms_lean is not kd.terms  # this numba has the option: a separate build
