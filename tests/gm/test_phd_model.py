"""The GM-PHD model and the checks of filter inputs (rfs_swarm_env.gm.phd_model): every bad
field or argument is named."""

from __future__ import annotations

import numpy as np
import pytest
from phd_loops import (
    random_mixture,
    vo_ma_model,
)

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture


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
