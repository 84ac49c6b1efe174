"""Tests of rfs_swarm_env.envs.observation: layout, bounds, encode/decode."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.envs.observation import ObservationLayout
from rfs_swarm_env.gm.mixture import GaussianMixture


def _layout() -> ObservationLayout:
    return ObservationLayout(
        n_groups=3, n_targets=2, arena=(-5, 5, -4, 4), max_speed=2.0, max_weight=50.0, t_max=10.0
    )


def _mix(rng: np.random.Generator, n: int) -> GaussianMixture:
    A = rng.normal(size=(n, 4, 4)) * 0.3
    return GaussianMixture(
        rng.uniform(0, 20, n),
        rng.uniform(-1, 1, (n, 4)),
        A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(4),
    )


def test_size_slices_and_bounds() -> None:
    lay = _layout()
    assert lay.size == 15 * 5 + 1 == lay.low.shape[0] == lay.high.shape[0]
    sl = lay.slices()
    assert sl["time"] == slice(75, 76) and sl["group_chol"] == slice(15, 45)
    assert np.all(np.isfinite(lay.low)) and np.all(lay.low < lay.high)
    assert lay.low.dtype == np.float32
    np.testing.assert_array_equal(lay.high[sl["group_weights"]], 50.0)
    np.testing.assert_array_equal(lay.low[sl["group_means"]][:4], [-5, -4, -2, -2])
    assert "| [0, 3) | group_weights |" in lay.table()


def test_roundtrip_and_cholesky_convention() -> None:
    rng = np.random.default_rng(0)
    lay = _layout()
    g, t = _mix(rng, 3), _mix(rng, 2)
    obs = lay.encode(g, t, 3.5)
    assert obs.dtype == np.float32 and obs.shape == (lay.size,)
    assert np.all(obs >= lay.low) and np.all(obs <= lay.high)
    dec = lay.decode(obs)
    np.testing.assert_allclose(dec.groups.weights, g.weights, rtol=1e-6)
    np.testing.assert_allclose(dec.groups.means, g.means, atol=1e-6)
    np.testing.assert_allclose(dec.groups.covs, g.covs, atol=1e-5)
    np.testing.assert_allclose(dec.targets.covs, t.covs, atol=1e-5)
    assert dec.time == pytest.approx(3.5)
    # entries 5K.. are the lower-triangular Cholesky factor, row by row
    L = np.linalg.cholesky(g.covs[0])
    np.testing.assert_allclose(obs[15:25], L[np.tril_indices(4)], rtol=1e-5)


def test_padding_clipping_and_errors() -> None:
    rng = np.random.default_rng(1)
    lay = _layout()
    g = _mix(rng, 3)
    far = GaussianMixture(np.ones(1), np.array([[100.0, -100.0, 9.0, 0.0]]), np.eye(4)[None])
    obs = lay.encode(g, far, 99.0)
    dec = lay.decode(obs)
    np.testing.assert_allclose(dec.targets.means[0], [5, -4, 2, 0])  # clipped into bounds
    assert dec.targets.weights[1] == 0.0  # padded slot
    assert dec.time == 10.0
    with pytest.raises(ValueError, match="components"):
        lay.encode(_mix(rng, 2), far, 0.0)
    with pytest.raises(ValueError, match="components"):
        lay.encode(g, _mix(rng, 3), 0.0)
    with pytest.raises(ValueError, match="shape"):
        lay.decode(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        lay.encode(g, far, float("nan"))


def test_both_layouts_share_the_keyword_only_bound_fields() -> None:
    from rfs_swarm_env.envs.agent_observation import AgentObservationLayout
    from rfs_swarm_env.envs.observation import BoundedLayout

    lay = _layout()
    bounds = {"arena": (-5, 5, -4, 4), "max_speed": 2.0, "max_weight": 50.0, "t_max": 10.0}
    agent = AgentObservationLayout(3, 4, 2, **bounds)  # sizes positional, bounds by keyword
    assert isinstance(lay, BoundedLayout) and isinstance(agent, BoundedLayout)
    assert ObservationLayout(3, 2, **bounds) == lay
    with pytest.raises(TypeError):
        ObservationLayout(3, 2, (-5, 5, -4, 4), 2.0, 50.0, 10.0)  # type: ignore[misc]
    with pytest.raises(ValueError, match="must be > 0"):
        ObservationLayout(3, 2, **{**bounds, "max_speed": 0.0})
    # the time entry is the last of both vectors and bounded by t_max in both
    for layout in (lay, agent):
        assert layout.low[-1] == 0.0 and layout.high[-1] == 10.0
        assert not layout.low.flags.writeable and layout.low.dtype == np.float32
        assert layout.table().count("\n") == len(layout.slices()) + 1
    with pytest.raises(NotImplementedError):
        BoundedLayout(**bounds)
