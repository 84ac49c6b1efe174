"""Observers of the swarm: what the commander and the agents estimate from their sensors.

An observer implements :class:`Observer` (``reset``, ``observe``, ``diagnostics``; an observer
that supplies the commander's group statistics also has ``commander_groups``). The simulator
runs, in order, every observer whose ``modes`` holds ``config.observer.mode``
(:func:`observers_for`); adding an observer is one subclass of :class:`Observer` with its
``name`` and ``modes``:

* :class:`GroundTruthObserver` (every mode): the commander sees the true groups (their cores
  under covariance steering) unless a central filter runs;
* :class:`CentralPHDObserver` (``"central"``, ``"both"``): one GM-PHD filter on the global
  sensor, started from the known initial swarm, with the true birth intensity and the known
  group command; the commander's groups are its intensity assigned and moment-matched;
* :class:`AgentPHDObservers` (``"per_agent"``, ``"both"``): one GM-PHD filter per alive agent
  on its own range-limited sensor, all in one batched scan, with measurement-driven birth.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from rfs_swarm_env._kernels.groups import core_membership
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd import PHDFilter, PHDModel
from rfs_swarm_env.gm.phd import scan as phd_scan
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.diagnostics import agent_ospa, central_ospa, disc_ospa
from rfs_swarm_env.swarm.footprint import expected_neighbours
from rfs_swarm_env.swarm.groups import assign_by_likelihood, moment_match, present
from rfs_swarm_env.swarm.population import birth_intensity
from rfs_swarm_env.swarm.sensing import agent_scan, global_scan
from rfs_swarm_env.swarm.steering import feedback_accelerations, join_radii
from rfs_swarm_env.utils.arrays import broadcast

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.simulator import SwarmSimulator

__all__ = [
    "AgentPHDObservers",
    "CentralPHDObserver",
    "GroundTruthObserver",
    "Observer",
    "agent_groups",
    "agent_ospa",
    "disc_ospa",
    "filter_groups",
    "intensity_groups",
    "known_input_means",
    "observers_for",
    "start_intensity",
]

_REGISTRY: list[type[Observer]] = []

SCAN_GATE = 50.0
"""Gate of the observers' GM-PHD scans: pairs whose squared Mahalanobis innovation exceeds it
(relative contribution ``< e^-25``) are skipped (:func:`rfs_swarm_env.gm.phd.scan`)."""


class Observer:
    """An observer of the swarm (subclasses register themselves).

    Class attributes
    ----------------
    name : str
        Key of the observer in :attr:`SwarmSimulator.observers`.
    modes : tuple of str
        The ``config.observer.mode`` values under which the observer runs.
    """

    name: ClassVar[str] = ""
    modes: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if cls.name:
            _REGISTRY.append(cls)

    def __init__(self, config: SwarmConfig) -> None:
        self.config = config

    def reset(self, sim: SwarmSimulator, prior: GaussianMixture, n0: int) -> None:
        """Start an episode: the swarm of ``n0`` agents was drawn from ``prior`` (K, 4)."""

    def observe(self, sim: SwarmSimulator) -> None:
        """Sense and update after the step's motion, deaths and births."""

    def diagnostics(self, sim: SwarmSimulator) -> dict[str, float]:
        """Diagnostic values for ``info`` (evaluated every ``observer.diagnostics_every``)."""
        return {}


def observers_for(config: SwarmConfig) -> list[Observer]:
    """The observers that run under ``config.observer.mode``, in registration order."""
    return [cls(config) for cls in _REGISTRY if config.observer.mode in cls.modes]


class GroundTruthObserver(Observer):
    """The commander's groups from the truth: all agents, or the cores when gating stragglers."""

    name = "truth"
    modes = ("none", "central", "per_agent", "both")

    def commander_groups(
        self, sim: SwarmSimulator, previous: GaussianMixture, *, predict: bool = True
    ) -> GaussianMixture:
        """:attr:`SwarmSimulator.group_truth`, or its core around the predicted means."""
        if not sim.gates_stragglers:
            return sim.group_truth
        centre = sim.predicted_groups(previous) if predict else (previous.means, previous.covs)
        sim.group_radii = sim.join_radii(sim.group_truth)
        return sim.truth_groups(centre, centres=centre[0], radii=sim.group_radii)


class CentralPHDObserver(Observer):
    """The commander's GM-PHD filter on the global sensor.

    Attributes
    ----------
    intensity : GaussianMixture
        Posterior (J, 4), ``J = observer.max_components`` slots.
    labels : int array, shape (J,) or None
        Group of each component in the last estimate (-1: zero weight).
    last_scan : Scan or None
    """

    name = "central"
    modes = ("central", "both")

    def __init__(self, config: SwarmConfig) -> None:
        super().__init__(config)
        self.model = central_model(config)
        self.intensity: GaussianMixture | None = None
        self.labels: np.ndarray | None = None
        self.last_scan = None

    def reset(self, sim: SwarmSimulator, prior: GaussianMixture, n0: int) -> None:
        self.intensity = start_intensity(prior, n0, self.config)
        self.labels = None
        self.last_scan = None

    def observe(self, sim: SwarmSimulator) -> None:
        cfg, sen = self.config, self.config.sensing
        scan = global_scan(
            sim.positions(),
            sim.rng,
            detection_prob=sen.global_detection_prob,
            noise_std=sen.global_noise_std,
            clutter_rate=sen.global_clutter_rate,
            bounds=cfg.dynamics.arena,
        )
        self.last_scan = scan
        prev = self.intensity
        means = self.known_input_means(sim, prev.means)
        batch = GaussianMixture(prev.weights[None], means[None], prev.covs[None], validate=False)
        post, _ = phd_scan(self.model, batch, scan.measurements, scan.mask, gate=SCAN_GATE)
        self.intensity = post[0]

    def known_input_means(self, sim: SwarmSimulator, means: np.ndarray) -> np.ndarray:
        """Component means ``(J, 4)`` shifted so that the filter's prediction ``F m`` becomes
        ``F m + B a_i``: the commander knows what it commanded.

        Each component carries the group label of the last estimate; its known acceleration
        ``a_i`` is the group command applied at the component's mean
        (:func:`rfs_swarm_env.swarm.steering.feedback_accelerations`, the agents' own law; for a
        mean-only command ``a_i = u_g``). ``F^{-1} B = [-dt^2/2 I; dt I]`` gives the shift.
        Without a group command (per-agent accelerations) the means are returned unchanged.
        """
        cmd, labels = sim.last_command, self.labels
        if cmd is None or labels is None or labels.shape[0] != means.shape[0]:
            return means
        return known_input_means(
            means, labels, sim.group_estimate.means, cmd, sim.group_radii, self.config
        )

    def commander_groups(
        self, sim: SwarmSimulator, previous: GaussianMixture, *, predict: bool = True
    ) -> GaussianMixture:
        """The commander's group statistics from the intensity.

        The previous estimate is first predicted through the known dynamics and the last group
        command (:meth:`SwarmSimulator.predicted_groups`); each PHD component ``i`` then joins
        the group of highest likelihood ``N(m_i; mu_k, Sigma_k + P_i)`` on position, and the
        groups are moment-matched. The likelihood carries the ``ln det`` term that a bare
        Mahalanobis distance lacks; without it a group whose covariance has grown wins every
        component and the estimate collapses into one group (an absorbing state). Under
        straggler gating the components beyond their group's join radius are left out.
        """
        groups, self.labels, radii = filter_groups(sim, self.intensity, previous, predict=predict)
        if radii is not None:
            sim.group_radii = radii
        return groups

    def diagnostics(self, sim: SwarmSimulator) -> dict[str, float]:
        """``{"ospa": ...}``: OSPA of the extracted estimate vs the true positions
        (:func:`.diagnostics.central_ospa`)."""
        step = np.array([sim.step_count])
        value = central_ospa(
            sim.states[None], sim.alive[None], self.intensity.as_batch(), step, self.config
        )
        return {"ospa": float(value[0])}


class AgentPHDObservers(Observer):
    """One GM-PHD filter per agent on its own sensor, all agents in one batched scan.

    A filter starts empty and takes every measurement of its first scan as a possible target;
    afterwards it births ``observer.adaptive_birth_rate`` new targets per scan from the
    measurements its intensity does not explain.

    Attributes
    ----------
    intensity : GaussianMixture, batch (capacity,)
        Indexed by agent id; rows of dead or unborn ids have zero weight.
    last_scan : Scan or None
        Rows follow :meth:`SwarmSimulator.alive_ids` of that step.
    """

    name = "per_agent"
    modes = ("per_agent", "both")

    def __init__(self, config: SwarmConfig) -> None:
        super().__init__(config)
        self.model = agent_model(config)
        self.filter = PHDFilter(
            self.model,
            config.max_agents,
            birth_threshold=config.observer.birth_threshold,
            seed_empty=True,
        )
        self.last_scan = None

    @property
    def intensity(self) -> GaussianMixture:
        """The posteriors of every agent id, batch (capacity,)."""
        return self.filter.intensity

    def reset(self, sim: SwarmSimulator, prior: GaussianMixture, n0: int) -> None:
        self.filter.reset()
        self.observe(sim)

    def observe(self, sim: SwarmSimulator) -> None:
        """Scan with every alive agent's sensor and step their filters (one batched scan)."""
        sen = self.config.sensing
        ids = sim.alive_ids()
        self.last_scan = None
        if ids.size == 0:
            self.filter.pending_birth = self.filter.pending_rows = None
            return
        sensors = sim.states[ids, :2]
        scan = agent_scan(
            sensors,
            sim.rng,
            detection_prob=sen.detection_prob,
            noise_std=sen.noise_std,
            sensing_range=sen.sensing_range,
            clutter_rate=sen.clutter_rate,
        )
        self.last_scan = scan
        self.filter.step(
            scan.measurements,
            scan.mask,
            rows=ids,
            sensors=sensors,
            sensing_range=sen.sensing_range,
            gate=SCAN_GATE,
        )
        self.filter.clear(np.flatnonzero(~sim.alive[: sim.n_ids]))

    def diagnostics(self, sim: SwarmSimulator) -> dict[str, float]:
        """``{"ospa_agents": ...}``: mean OSPA of the ``observer.ospa_observers`` lowest alive
        ids' estimates vs the other agents within sensing range
        (:func:`.diagnostics.agent_ospa`)."""
        value = agent_ospa(sim.states[None], sim.alive[None], self.intensity, self.config)
        return {"ospa_agents": float(value[0])}


# --------------------------------------------------------------------------- helpers
def start_intensity(prior: GaussianMixture, n0: int, config: SwarmConfig) -> GaussianMixture:
    """The central filter's first intensity: ``prior (K, 4)`` scaled to ``n0`` agents (as is
    when its mass is 0), padded to ``max(observer.max_components, 1)`` slots."""
    mass = float(prior.weights.sum())
    w = prior.weights * (n0 / mass) if mass > 0 else prior.weights
    start = GaussianMixture(w, prior.means, prior.covs, validate=False)
    return start.pad(max(config.observer.max_components, 1))


def agent_groups(
    states: np.ndarray,
    labels: np.ndarray,
    weights: np.ndarray | None,
    config: SwarmConfig,
    fallback_means: np.ndarray,
    fallback_covs: np.ndarray,
    centres: np.ndarray | None = None,
    radii: np.ndarray | None = None,
) -> GaussianMixture:
    """The true groups: the agents' moment-matched groups (:func:`.groups.moment_match`).

    Parameters
    ----------
    states : array, shape (..., n, 4)
    labels : int array, shape (..., n)
    weights : array, shape (..., n), or None (every agent counts 1)
    config : SwarmConfig
    fallback_means, fallback_covs : arrays, shapes (..., K, 4), (..., K, 4, 4)
        The statistics of a group without members.
    centres, radii : arrays, shapes (..., K, >= 2), (..., K), optional
        With both, only each group's core counts: the members within their group's radius of
        its centre (:func:`core_weights`).

    Returns
    -------
    GaussianMixture, batch (...), K components
    """
    if centres is not None:
        core = core_weights(states, labels, centres, radii)
        weights = core if weights is None else weights * core
    return moment_match(
        labels,
        states,
        config.n_groups,
        weights=weights,
        floor=config.groups.cov_floor,
        fallback_means=fallback_means,
        fallback_covs=fallback_covs,
    )


def filter_groups(
    sim: Any, intensity: GaussianMixture, previous: GaussianMixture, *, predict: bool
) -> tuple[GaussianMixture, np.ndarray, np.ndarray | None]:
    """:func:`intensity_groups` of a central filter's ``intensity`` around the commander's
    ``previous`` groups, predicted first (``predict``: ``sim.predicted_groups``); ``sim`` is a
    :class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator` (unbatched) or a
    :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` (a batch of swarms)."""
    pred_means, pred_covs = previous.means, previous.covs
    if predict:
        pred_means, pred_covs = sim.predicted_groups(previous)
    return intensity_groups(
        intensity,
        pred_means,
        pred_covs,
        present(previous.weights),
        sim.config,
        gates=sim.gates_stragglers,
    )


def core_weights(
    positions: np.ndarray, labels: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """1.0 for members within their group's radius ``radii (..., K)`` of ``centres (..., K,
    >= 2)``, else 0: shape (..., n) for ``positions (..., n, >= 2)`` (the first two entries;
    states may be passed) and ``labels (..., n)``."""
    p = np.asarray(positions, dtype=np.float64)
    batch, n = p.shape[:-2], p.shape[-2]
    k = centres.shape[-2]
    nb = math.prod(batch)
    out = core_membership(
        np.ascontiguousarray(p).reshape(nb, n, p.shape[-1]),
        np.ascontiguousarray(labels, dtype=np.int64).reshape(nb, n),
        np.ascontiguousarray(centres[..., :2], dtype=np.float64).reshape(nb, k, 2),
        np.ascontiguousarray(broadcast(np.asarray(radii, np.float64), batch + (k,))).reshape(nb, k),
    )
    return out.reshape(batch + (n,))


def known_input_means(
    means: np.ndarray,
    labels: np.ndarray,
    group_means: np.ndarray,
    commands: np.ndarray,
    radii: np.ndarray,
    config: SwarmConfig,
) -> np.ndarray:
    """Component means shifted by ``F^{-1} B a_i = [-dt^2/2 a_i; dt a_i]``, so that the
    filter's prediction ``F m`` becomes ``F m + B a_i`` (the commander knows its command).

    ``a_i`` is the group command applied at the component's mean by the agents' own law
    (:func:`rfs_swarm_env.swarm.steering.feedback_accelerations`); a component of label -1
    (zero weight, or no estimate yet) is not shifted.

    Parameters
    ----------
    means : array, shape (..., J, 4)
        Unbatched, or a batch of swarms (the batched central filters).
    labels : int array, shape (..., J)
    group_means : array, shape (..., K, 4)
    commands : array, shape (..., K, 4)
    radii : array, shape (..., K)
        The join radii of the steering law.
    config : SwarmConfig
    """
    live = labels >= 0
    if not np.any(live):
        return means
    a = feedback_accelerations(
        means,
        np.where(live, labels, 0),
        group_means,
        commands,
        join_radius=radii,
        max_accel=config.max_accel,
        mask=live,
    )
    dt = config.dt
    shifted = np.concatenate([means[..., :2] - 0.5 * dt * dt * a, means[..., 2:] + dt * a], -1)
    return np.where(live[..., None], shifted, means)


def intensity_groups(
    intensity: GaussianMixture,
    pred_means: np.ndarray,
    pred_covs: np.ndarray,
    eligible: np.ndarray,
    config: SwarmConfig,
    *,
    gates: bool,
) -> tuple[GaussianMixture, np.ndarray, np.ndarray | None]:
    """The commander's group statistics from a PHD intensity (the central filters').

    Each component ``i`` of positive weight joins the group of highest likelihood
    ``N(m_i; mu_k, Sigma_k + P_i)`` on position (:func:`.groups.assign_by_likelihood`, groups
    ``eligible``) around the predicted groups, and the groups are moment-matched with the
    components' covariances; with ``gates`` the components beyond their group's join radius
    (:func:`.steering.join_radii` of the whole groups) are left out.

    Parameters
    ----------
    intensity : GaussianMixture, unbatched (J,) or a batch (B, J) of swarms, 4-D
    pred_means, pred_covs : arrays, shapes (..., K, 4), (..., K, 4, 4)
        The predicted groups (the fallback of a group without components).
    eligible : bool array, shape (..., K)
    config : SwarmConfig
    gates : bool
        Straggler gating (covariance steering with a finite join radius).

    Returns
    -------
    groups : GaussianMixture, batch (...), K components
    labels : int array, shape (..., J)
        Each component's group, -1 for zero weight.
    radii : array, shape (..., K), or None without gating
    """
    w, m, P = intensity.weights, intensity.means, intensity.covs
    keep = w > 0
    w = np.where(keep, w, 0.0)  # zero-weight slots add nothing (their label is -1)
    labels = assign_by_likelihood(
        m[..., :2], P[..., :2, :2], pred_means[..., :2], pred_covs[..., :2, :2], eligible=eligible
    )
    k = pred_means.shape[-2]
    radii = None
    if gates:  # stragglers' components leave the core statistics
        full = moment_match(labels, m, k, weights=w, covs=P)
        st = config.steering
        radii = join_radii(full.covs, st.join_radius, st.join_sigmas)
        w = w * core_weights(m, labels, pred_means, radii)
    groups = moment_match(
        labels,
        m,
        k,
        weights=w,
        covs=P,
        floor=config.groups.cov_floor,
        fallback_means=pred_means,
        fallback_covs=pred_covs,
    )
    return groups, np.where(keep, labels, -1), radii


def observer_model(
    config: SwarmConfig,
    sensor: tuple[float, float, float],
    birth: GaussianMixture | None,
    max_components: int,
    **options: object,
) -> PHDModel:
    """A GM-PHD filter's :class:`~rfs_swarm_env.gm.phd.PHDModel` of ``config``: the world's
    time step and survival, the observer's process noise and thresholds, and a ``sensor``
    ``(noise_std (m), detection_prob, clutter density (1/m^2))``; ``options``: further
    :class:`~rfs_swarm_env.gm.phd.PHDModel` fields."""
    obs = config.observer
    noise_std, detection_prob, clutter_density = sensor
    return PHDModel.constant_velocity(
        config.dt,
        obs.sigma_accel,
        noise_std,
        config.survival.active_prob,
        detection_prob,
        clutter_density,
        birth,
        prune_threshold=obs.prune_threshold,
        merge_threshold=obs.merge_threshold,
        max_components=max_components,
        extract_threshold=obs.extract_threshold,
        **options,
    )


def central_model(config: SwarmConfig) -> PHDModel:
    """The central filter's :class:`~rfs_swarm_env.gm.phd.PHDModel` (global sensor, the true
    birth intensity)."""
    sen = config.sensing
    a = config.dynamics.arena
    area = (a[1] - a[0]) * (a[3] - a[2])
    sensor = (sen.global_noise_std, sen.global_detection_prob, sen.global_clutter_rate / area)
    birth = birth_intensity(config) if config.birth.active_rate > 0 else None
    return observer_model(config, sensor, birth, config.observer.max_components)


def agent_model(config: SwarmConfig) -> PHDModel:
    """A per-agent filter's :class:`~rfs_swarm_env.gm.phd.PHDModel` (own sensor, clutter
    density over the sensing disc, adaptive birth)."""
    obs, sen = config.observer, config.sensing
    sensor = (sen.noise_std, sen.detection_prob, sen.clutter_rate / (np.pi * sen.sensing_range**2))
    return observer_model(
        config,
        sensor,
        None,
        obs.per_agent_max_components,
        adaptive_birth=True,
        adaptive_birth_rate=obs.adaptive_birth_rate,
        adaptive_birth_velocity_std=obs.birth_velocity_std,
    )


def warn_neighbours(config: SwarmConfig) -> None:
    """``UserWarning`` when a per-agent filter cannot hold the agents it is expected to see."""
    cap = config.observer.per_agent_max_components
    seen = expected_neighbours(config) * config.sensing.detection_prob
    if seen > cap:
        warnings.warn(
            f"about {seen:.0f} neighbours per agent are expected within sensing.sensing_range = "
            f"{config.sensing.sensing_range:g} m (N = {config.n_agents}), more than the "
            f"{cap} components a per-agent filter holds (observer.per_agent_max_components): "
            "its intensity will miss most of them, and the per-agent step cost grows with "
            "the neighbours (README, Performance). Raise per_agent_max_components, lower the "
            "sensing range or enlarge the arena.",
            UserWarning,
            stacklevel=3,
        )
