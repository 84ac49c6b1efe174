"""Tests of rfs_swarm_env.experiments.feedback: a paper case closed loop on the simulator."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rfs_swarm_env.experiments.feedback import FeedbackSetup, feedback_config, simulate_feedback
from rfs_swarm_env.experiments.paper import PaperSetup


def test_phd_feedback_beats_open_loop_on_disturbed_swarm():
    setup = PaperSetup("case2", "l2_quadratic", n_agents=240, steps=50)
    kw = {"birth_rate": 0.5, "clutter_rate": 5.0}
    open_loop = simulate_feedback(setup, FeedbackSetup(feedback=False, **kw))
    closed = simulate_feedback(setup, FeedbackSetup(feedback=True, **kw))
    # same truth model: births and deaths happened, agents outside the swarm are NaN
    assert open_loop.agent_positions.shape[1] > 240
    assert np.isnan(closed.agent_positions[0, 240:]).all()
    # the PHD's expected count per group (before the last step) tracks the true count
    np.testing.assert_allclose(closed.estimated_counts[-1], closed.group_counts[-2], atol=4.0)
    assert np.isnan(open_loop.estimated_counts).all()
    # actuation error (90 %) is invisible open loop, corrected with feedback
    assert closed.worst_distance() < 0.15
    assert open_loop.worst_distance() > 2 * closed.worst_distance()
    assert np.all(np.isfinite(closed.controls))


def test_feedback_config_is_the_case_preset_with_the_disturbances():
    setup = PaperSetup("case3", "l2_quadratic", n_agents=60)
    fb = FeedbackSetup(survival_prob=0.99, birth_rate=0.5, accel_noise_std=3.0)
    cfg = feedback_config(setup, fb)
    base = setup.swarm_config()
    assert cfg.formation == base.formation and cfg.reward == base.reward
    assert cfg.n_agents == 60 and cfg.dt == setup.dt
    assert cfg.survival.active_prob == 0.99 and cfg.birth.active_rate == 0.5
    assert cfg.dynamics.actuation_noise_std == 3.0
    assert cfg.observer.mode == "none"


def test_feedback_runs_are_seeded_and_the_scans_have_their_own_generator():
    """Equal setups give bit-identical runs, another seed another run. The commander's scans
    draw from their own generator (not the swarm's stream): switching the feedback, and with it
    every scan, on changes the controls but not the swarm's draws (the initial agents, who
    dies and who is born when)."""
    kw = {"birth_rate": 1.0, "survival_prob": 0.98}
    setup = PaperSetup("case2", "l2_quadratic", n_agents=60, steps=20, seed=3)
    closed, again = (simulate_feedback(setup, FeedbackSetup(**kw)) for _ in range(2))
    for key in ("states", "controls", "agent_positions", "estimates", "estimated_counts"):
        np.testing.assert_array_equal(getattr(closed, key), getattr(again, key), err_msg=key)
    other = simulate_feedback(replace(setup, seed=4), FeedbackSetup(**kw))
    assert not np.array_equal(other.states, closed.states)
    open_loop = simulate_feedback(setup, FeedbackSetup(feedback=False, **kw))
    assert not np.allclose(open_loop.controls, closed.controls)
    alive = np.isfinite(closed.agent_positions[..., 0])
    assert alive.shape[1] > 60 and not alive[-1].all()  # births and deaths happened
    np.testing.assert_array_equal(np.isfinite(open_loop.agent_positions[..., 0]), alive)
    np.testing.assert_array_equal(open_loop.agent_positions[0], closed.agent_positions[0])
