"""Reproduction of the paper's cases in the authors' setup (MATH.md §7) and the metric helpers."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.experiments.paper import (
    PaperSetup,
    case_targets,
    initial_components,
    reproduce,
)


@pytest.fixture(scope="module")
def case2():
    return reproduce("case2", "l2_quadratic")


def test_case2_matches_authors_code(case2):
    # MATH.md §7: worst distance about 0.05 at t = 0.17 s and about 0.013 at the end; total
    # sum u^2 about 1.28e9, peak acceleration about 8.5e3.
    assert case2.worst_distance(0.17) == pytest.approx(0.05, abs=0.01)
    assert case2.worst_distance() == pytest.approx(0.013, abs=0.002)
    assert case2.control_effort == pytest.approx(1.28e9, rel=0.02)
    assert case2.peak_accel == pytest.approx(8.5e3, rel=0.02)
    # paper: "converge to the target destinations in approximately 0.17 seconds"
    assert 0.1 <= case2.time_to_within(0.05) <= 0.25
    assert set(case2.statuses) == {"converged"}


def test_case2_shapes_and_open_loop_agents(case2):
    assert case2.states.shape == (51, 4, 4)
    assert case2.controls.shape == (50, 4, 2)
    assert case2.times.shape == (51,) and case2.times[-1] == pytest.approx(0.4)
    assert case2.agent_positions.shape == (51, 400, 2)
    assert case2.solve_times.shape == (50,)
    # initial state: (+-3, +-3) moving outward
    np.testing.assert_allclose(case2.states[0, :, :2], 3 * np.sign(case2.states[0, :, 2:]))
    # the dynamics: x_{k+1} = A x_k + B u_k for the component means
    dt = 0.008
    p, v, u = case2.states[:-1, :, :2], case2.states[:-1, :, 2:], case2.controls
    np.testing.assert_allclose(case2.states[1:, :, :2], p + dt * v + 0.5 * dt * dt * u)
    np.testing.assert_allclose(case2.states[1:, :, 2:], v + dt * u)
    # every agent applies its component's control open loop: its offset from the component
    # mean is constant, and ~100 agents per component, all on the component's side
    offsets = case2.agent_positions - case2.states[:, case2.agent_groups, :2]
    np.testing.assert_allclose(offsets, np.broadcast_to(offsets[0], offsets.shape), atol=1e-9)
    counts = np.bincount(case2.agent_groups, minlength=4)
    assert counts.sum() == 400 and counts.min() > 70
    q = np.sign(case2.agent_positions[0]) == np.sign(case2.states[0, case2.agent_groups, :2])
    assert np.mean(q.all(axis=1)) > 0.95


def test_case1_l2_converges_only_from_close_start():
    far = reproduce("case2", "l2", start=3.0)
    close = reproduce("case2", "l2", start=1.5)
    # far: the gradient is ~e^-8, u stays ~0 and the components drift outward
    assert far.worst_distance() > far.worst_distance(0.0)
    assert far.peak_accel < 100.0
    assert far.time_to_within(0.05) is None
    assert close.worst_distance() < 0.01
    assert close.time_to_within(0.05) is not None


def test_cauchy_schwarz_over_full_state_does_not_converge():
    cs = reproduce("case2", "cauchy_schwarz")
    assert cs.setup.mpc_config().dims is None
    assert cs.setup.mpc_config().cost_scale == 1.0
    assert cs.worst_distance() > 1.0
    assert cs.time_to_within(0.05) is None


def test_case4_five_targets_residual():
    r = reproduce("case4", "l2_quadratic")
    assert r.worst_distance(0.17) == pytest.approx(0.15, abs=0.03)
    assert r.worst_distance() == pytest.approx(0.25, abs=0.03)
    # symmetric problem: every component ends the same distance from its corner
    d = r.distances()[-1]
    assert np.ptp(d) < 1e-6


def test_case3_two_components_share_a_target():
    r = reproduce("case3", "l2_quadratic")
    d = r.distances()[-1]
    near = np.linalg.norm(r.states[-1, :, None, :2] - r.targets.means[None, :, :2], axis=-1).argmin(
        axis=1
    )
    # paper: densities 1 and 3 reach their targets, densities 2 and 4 share the third one,
    # kept apart by the swarm-swarm term (paper: ~0.30 error; the authors' setup gives ~0.5)
    assert len(set(near.tolist())) == 3
    assert near[1] == near[3]
    assert d[0] < 0.1 and d[2] < 0.1
    assert 0.2 < d[1] < 0.8 and 0.2 < d[3] < 0.8


def test_softmin_removes_case2_bias(case2):
    soft = reproduce("case2", "l2_softmin")
    assert soft.worst_distance() < 0.1 * case2.worst_distance()


def test_multistep_horizon_converges_faster(case2):
    h5 = reproduce("case2", "l2_quadratic", horizon=5, warm_start=True)
    assert h5.time_to_within(0.05) < case2.time_to_within(0.05)
    assert h5.worst_distance() < 0.02


def test_same_seed_same_agents_and_seed_changes_them():
    a = reproduce("case2", "l2", start=1.5, steps=3)
    b = reproduce("case2", "l2", start=1.5, steps=3)
    c = reproduce("case2", "l2", start=1.5, steps=3, seed=1)
    np.testing.assert_array_equal(a.agent_positions, b.agent_positions)
    assert not np.array_equal(a.agent_positions, c.agent_positions)
    np.testing.assert_array_equal(a.states, c.states)  # the components do not depend on agents


def test_metric_helpers_on_hand_made_result(case2):
    d = case2.distances()
    assert d.shape == (51, 4)
    k = case2.index_at(0.17)
    assert k == 21
    assert case2.worst_distance(0.17) == pytest.approx(d[21].max())
    assert case2.mean_distance() == pytest.approx(d[-1].mean())
    assert case2.control_effort == pytest.approx(float(np.sum(case2.controls**2)))
    t = case2.time_to_within(0.05)
    i = round(t / 0.008)
    assert np.all(d[i:].max(axis=1) <= 0.05) and d[i - 1].max() > 0.05
    with pytest.raises(ValueError, match="t must lie"):
        case2.index_at(1.0)
    s = case2.summary()
    assert s["worst_final"] == case2.worst_distance()


def test_setup_validation():
    with pytest.raises(ValueError, match="case"):
        reproduce("case9", "l2")
    with pytest.raises(ValueError, match="distance"):
        reproduce("case2", "kl")
    with pytest.raises(TypeError, match="horizonn"):
        reproduce("case2", "l2", horizonn=3)
    with pytest.raises(ValueError, match="horizon"):
        PaperSetup("case2", "l2", horizon=0)
    with pytest.raises(ValueError, match="agent_var"):
        PaperSetup("case2", "l2", agent_var=-1.0)
    g = case_targets("case4", total_weight=4.0)
    assert float(g.mass) == pytest.approx(4.0) and g.n_components == 5
    f = initial_components(3.0, 2.0, 0.25)
    assert np.all(f.means[:, :2] * f.means[:, 2:] > 0)  # velocities point outward
