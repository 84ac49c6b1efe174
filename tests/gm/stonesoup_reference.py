"""Stone Soup's GM-PHD scan on our model: the independent reference of ``test_phd_stonesoup.py``
and of the Stone Soup row of ``benchmarks/bench_phd.py`` (not a test module itself).

Stone Soup's :class:`~stonesoup.updater.pointprocess.PHDUpdater` applies the survival
probability inside the update (ours: in :func:`rfs_swarm_env.gm.phd.predict`) and handles births
tutorial-style (no missed-detection term for a birth component), so the reference runs without
births, on surviving components only. Stone Soup's defaults differ from Vo & Ma's (continuous
white-noise CV model): it is given our ``F`` and ``Q`` explicitly.
"""

from __future__ import annotations

import datetime
from collections.abc import Callable

import numpy as np

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture


def stonesoup_scan(
    model: phd.PHDModel, prior: GaussianMixture, Z: np.ndarray, *, reduce: bool = False
) -> Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A closure running Stone Soup's predict + update (+ reduce) of ``prior`` (J, 4) with the
    measurements ``Z`` (M, 2); it returns the posterior ``weights (n,)``, ``means (n, 4)``,
    ``covs (n, 4, 4)``. Built once, so that timing the closure times the scan only. ``reduce``:
    Stone Soup's pruning, merging and cap with the model's thresholds. Raises ImportError
    without Stone Soup.
    """
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.hypothesiser.gaussianmixture import GaussianMixtureHypothesiser
    from stonesoup.measures import Mahalanobis
    from stonesoup.mixturereducer.gaussianmixture import GaussianMixtureReducer
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import LinearGaussianTimeInvariantTransitionModel
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.types.detection import Detection
    from stonesoup.types.state import TaggedWeightedGaussianState
    from stonesoup.updater.kalman import KalmanUpdater
    from stonesoup.updater.pointprocess import PHDUpdater

    t0 = datetime.datetime(2026, 1, 1)
    t1 = t0 + datetime.timedelta(seconds=1)
    transition = LinearGaussianTimeInvariantTransitionModel(
        transition_matrix=model.F, covariance_matrix=model.Q
    )
    meas = LinearGaussian(ndim_state=4, mapping=(0, 1), noise_covar=model.R)
    kalman = KalmanUpdater(meas)
    hypothesiser = GaussianMixtureHypothesiser(
        DistanceHypothesiser(
            KalmanPredictor(transition), kalman, Mahalanobis(), missed_distance=np.inf
        ),
        order_by_detection=True,
    )
    updater = PHDUpdater(
        kalman,
        clutter_spatial_density=model.clutter_intensity,
        prob_detection=model.detection_prob,
        prob_survival=model.survival_prob,
    )
    reducer = GaussianMixtureReducer(
        prune_threshold=model.prune_threshold,
        merge_threshold=model.merge_threshold,
        max_number_components=model.max_components,
    )
    components = [
        TaggedWeightedGaussianState(
            state_vector=prior.means[j][:, None],
            covar=prior.covs[j],
            weight=prior.weights[j],
            tag=f"c{j}",
            timestamp=t0,
        )
        for j in range(prior.n_components)
    ]
    detections = {Detection(z[:, None], timestamp=t1, measurement_model=meas) for z in Z}

    def scan() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        hypotheses = hypothesiser.hypothesise(components, detections, t1, order_by_detection=True)
        post = list(updater.update(hypotheses))
        if reduce:
            post = list(reducer.reduce(post))
        w = np.array([float(c.weight) for c in post])
        m = np.array([np.asarray(c.state_vector, dtype=float).ravel() for c in post])
        P = np.array([np.asarray(c.covar, dtype=float) for c in post])
        return w, m, P

    return scan
