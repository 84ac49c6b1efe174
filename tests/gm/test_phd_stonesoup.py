"""Cross-check of the GM-PHD predict + update against Stone Soup, an independent implementation
(``tests/gm/stonesoup_reference.py``).

Stone Soup's :class:`~stonesoup.updater.pointprocess.PHDUpdater` applies the survival
probability inside the update (ours: in :func:`rfs_swarm_env.gm.phd.predict`) and handles births
tutorial-style (no missed-detection term for a birth component), so the comparison runs without
births, on surviving components only, as the issue asks: predict + update, no reduction. Stone
Soup's defaults differ from Vo & Ma's (continuous white-noise CV model): it is given our ``F``
and ``Q`` explicitly. Stone Soup is a test-only dependency (the ``test`` extra).
"""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture

pytest.importorskip("stonesoup")
from stonesoup_reference import stonesoup_scan


def canonical(w: np.ndarray, m: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, ...]:
    """Components in a canonical order (by mean: each (component, measurement) pair has its own)
    for a set comparison."""
    order = np.lexsort((np.round(m[:, 1], 6), np.round(m[:, 0], 6)))
    return w[order], m[order], P[order]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predict_update_matches_stonesoup(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = phd.PHDModel.constant_velocity(
        1.0, 2.0, 3.0, 0.97, 0.9, 3e-4, None, prune_threshold=0.0
    )
    J, M = 4, 5
    A = rng.normal(size=(J, 4, 4))
    prior = GaussianMixture(
        rng.uniform(0.3, 1.2, J),
        np.concatenate([rng.uniform(-30, 30, (J, 2)), rng.normal(0, 2, (J, 2))], axis=1),
        A @ A.swapaxes(-1, -2) + 4.0 * np.eye(4),
    )
    truth = (model.F @ prior.means.T).T[:, :2]
    Z = np.concatenate([truth[:3] + rng.normal(0, 3, (3, 2)), rng.uniform(-40, 40, (M - 3, 2))])
    ours = phd.update(model, phd.predict(model, prior), Z)
    w_ss, m_ss, P_ss = stonesoup_scan(model, prior, Z)()
    assert ours.n_components == w_ss.size == J * (M + 1)
    # (Stone Soup floors exact zero weights at machine epsilon; none occur here)
    assert ours.weights.min() > 0
    w_o, m_o, P_o = canonical(ours.weights, ours.means, ours.covs)
    w_s, m_s, P_s = canonical(w_ss, m_ss, P_ss)
    np.testing.assert_allclose(w_o, w_s, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(m_o, m_s, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P_o, P_s, rtol=1e-9, atol=1e-9)
    # the expected number of targets agrees too
    assert abs(ours.weights.sum() - w_ss.sum()) < 1e-9 * w_ss.sum()
