"""Independent references of the GM-PHD tests: plain Python loops and explicit inverses
(``loop_update``, ``loop_reduce`` follow Vo & Ma 2006, Tables I and II, line by line) and scipy's
multivariate normal density, and the Vo & Ma (2006) Section VI scenario."""

from __future__ import annotations

import numpy as np
from scipy.stats import multivariate_normal

from rfs_swarm_env.gm import phd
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
def random_scan(rng, B, J, M):
    """A random predicted intensity (B, J), measurements (B, M, 2) with a mask, and p_D (B, J)."""
    pred = random_mixture(rng, B, J, spread=30.0, zero_frac=0.2)
    Z = rng.normal(0.0, 30.0, (B, M, 2))
    mask = rng.uniform(size=(B, M)) < 0.7
    return pred, Z, mask, rng.uniform(0.0, 1.0, (B, J))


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
