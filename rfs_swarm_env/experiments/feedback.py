"""A paper case closed loop on the library's simulator (ours): births, deaths, noisy marked
detections, actuation error, and GM-PHD feedback.

:func:`simulate_feedback` runs a :class:`~rfs_swarm_env.experiments.paper.PaperSetup` on the
library's simulator, a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` of one swarm (the
case's ``paper_case*`` preset with the disturbances of a :class:`FeedbackSetup`,
:func:`feedback_config`), read through its
:class:`~rfs_swarm_env.swarm.batch_view.SwarmView`; the commander either
estimates its ``K`` groups with a bank of marked GM-PHD filters (:mod:`rfs_swarm_env.gm.phd`)
or, like the paper, propagates its own model open loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfs_swarm_env.control.mpc import RFSMPC
from rfs_swarm_env.experiments.paper import (
    CASES,
    PaperResult,
    PaperSetup,
    case_targets,
    initial_components,
)
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.batch import BatchSimulator
from rfs_swarm_env.swarm.batch_view import SwarmView
from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.sensing import global_scan

__all__ = ["FeedbackResult", "FeedbackSetup", "feedback_config", "simulate_feedback"]


@dataclass(frozen=True)
class FeedbackSetup:
    """A swarm with births, deaths, noisy detection and imperfect actuation (ours).

    The commander either estimates its K groups from a GM-PHD filter over the detections
    (``feedback=True``) or, like the paper, propagates its own model open loop.

    Attributes
    ----------
    feedback : bool
        Groups from the GM-PHD estimate (else: the commander's open-loop model).
    survival_prob : float
        Per-step survival probability of every agent.
    birth_rate : float
        Expected newborn agents per step (the simulator's births), drawn around the targets
        (variance ``agent_var``) at rest; each joins the nearest group.
    detection_prob : float
        Probability that an alive agent is detected at a scan.
    meas_std : float
        Position measurement noise (m).
    clutter_rate : float
        Expected clutter returns per scan, uniform over ``[-region, region]^2``.
    region : float
        Half-width of the arena, the sensed square (m).
    actuation_gain : float
        Fraction of the commanded acceleration the agents realise.
    accel_noise_std : float
        Per-agent acceleration noise (m/s^2).
    max_components : int
        ``J_max`` of the PHD filter (must exceed the number of agents: one component each).
    """

    feedback: bool = True
    survival_prob: float = 0.995
    birth_rate: float = 2.0
    detection_prob: float = 0.95
    meas_std: float = 0.05  # m
    clutter_rate: float = 10.0
    region: float = 6.0  # m
    actuation_gain: float = 0.9
    accel_noise_std: float = 50.0  # m/s^2
    max_components: int = 700

    def __post_init__(self) -> None:
        for name in ("survival_prob", "detection_prob"):
            val = getattr(self, name)
            if not 0.0 <= val <= 1.0:
                raise ValueError(f"FeedbackSetup.{name} must lie in [0, 1], got {val!r}")
        for name in ("birth_rate", "clutter_rate", "accel_noise_std", "actuation_gain"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"FeedbackSetup.{name} must be finite and >= 0, got {val!r}")
        for name in ("meas_std", "region"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"FeedbackSetup.{name} must be finite and > 0, got {val!r}")
        if self.max_components < 1:
            raise ValueError("FeedbackSetup.max_components must be >= 1")


@dataclass(frozen=True)
class FeedbackResult(PaperResult):
    """:class:`PaperResult` of a closed-loop run.

    ``states`` are the **true** group means (mean state of the group's alive agents);
    ``agent_positions`` are NaN for agents not alive at that step. ``estimates`` holds what the
    commander used (``(T, K, 4)``), ``group_counts`` the alive agents per group ``(T + 1, K)``
    and ``estimated_counts`` the PHD's expected number per group ``(T, K)`` (open loop: NaN).
    """

    feedback_setup: FeedbackSetup = field(default_factory=FeedbackSetup)
    estimates: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 4)), repr=False)
    group_counts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    estimated_counts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)


def feedback_config(setup: PaperSetup, fb: FeedbackSetup) -> SwarmConfig:
    """The simulator's configuration (the truth) of a closed-loop run.

    The case's preset (:meth:`PaperSetup.swarm_config`) with ``fb``'s disturbances: deaths,
    births around the targets (where the groups are headed; a newborn joins the nearest group),
    actuation noise, and the global sensor's detection model over the arena
    ``[-region, region]^2``. The simulator runs no filter: the commander's is
    :func:`simulate_feedback`'s bank of marked per-group filters.
    """
    r = fb.region
    births = tuple((x, y, 0.0, 0.0) for x, y in CASES[setup.case])
    return setup.swarm_config(
        dynamics={"actuation_noise_std": fb.accel_noise_std, "arena": (-r, r, -r, r)},
        birth={"enabled": fb.birth_rate > 0, "rate": fb.birth_rate, "means": births,
               "position_std": float(np.sqrt(setup.agent_var)), "velocity_std": 1e-3},
        survival={"enabled": fb.survival_prob < 1.0, "survival_prob": fb.survival_prob},
        sensing={"global_detection_prob": fb.detection_prob, "global_noise_std": fb.meas_std,
                 "global_clutter_rate": fb.clutter_rate},
        observer={"mode": "none", "diagnostics_every": 0},
    )  # fmt: skip


def _filter_bank(setup: PaperSetup, fb: FeedbackSetup, sim: SwarmView) -> Any:
    """The commander's K marked GM-PHD filters: model and initial intensity (one component per
    agent of each group, padded to a common size)."""
    from rfs_swarm_env.gm import phd

    n_k = sim.n_groups
    model = phd.PHDModel.constant_velocity(
        setup.dt,
        sigma_accel=max(fb.accel_noise_std, 1.0) + (1 - fb.actuation_gain) * 1e4,
        sigma_meas=fb.meas_std,
        survival_prob=fb.survival_prob,
        detection_prob=fb.detection_prob,
        clutter_intensity=fb.clutter_rate / n_k / (2 * fb.region) ** 2,
        max_components=fb.max_components,
    )
    ids = sim.alive_ids()
    grp = sim.groups[ids]
    per = np.bincount(grp, minlength=n_k)
    order = np.argsort(grp, kind="stable")
    slot = np.arange(ids.size) - np.repeat(np.cumsum(per) - per, per)
    w0 = np.zeros((n_k, max(int(per.max(initial=0)), 1)))
    m0 = np.zeros(w0.shape + (4,))
    w0[grp[order], slot], m0[grp[order], slot] = 1.0, sim.states[ids[order]]
    cov = np.diag([fb.meas_std**2, fb.meas_std**2, 0.25, 0.25])
    covs = np.broadcast_to(cov, w0.shape + (4, 4)).copy()
    return model, GaussianMixture(w0, m0, covs, validate=False)


def _sensor_rng(seed: int) -> np.random.Generator:
    """The commander's sensor generator of a run seeded ``seed`` (marked scans, clutter marks):
    the first child of ``SeedSequence(seed)``, independent of the swarm's stream (seeded with
    ``seed`` itself; :func:`simulate_feedback`, *Seeding*)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed)).spawn(1)[0])


def _marked_scan(
    sim: SwarmView, fb: FeedbackSetup, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One scan of the library's global sensor, each detection marked with its agent's group
    (the agent's beacon), clutter with random marks (all drawn from ``rng``); padded per
    group: ``(K, M, 2)``, mask."""
    sen, n_k, ids = sim.config.sensing, sim.n_groups, sim.alive_ids()
    scan = global_scan(
        sim.states[ids, :2], rng, detection_prob=sen.global_detection_prob,
        noise_std=sen.global_noise_std, clutter_rate=sen.global_clutter_rate,
        bounds=sim.config.dynamics.arena,
    )  # fmt: skip
    z, src = scan.measurements[0][scan.mask[0]], scan.source[0][scan.mask[0]]
    mark = np.where(src >= 0, sim.groups[ids[np.maximum(src, 0)]], -1)
    clutter = mark < 0
    mark[clutter] = rng.integers(0, n_k, size=int(clutter.sum()))
    order = np.argsort(mark, kind="stable")
    z, mark = z[order], mark[order]
    per = np.bincount(mark, minlength=n_k)
    slot = np.arange(mark.size) - np.repeat(np.cumsum(per) - per, per)
    Z = np.zeros((n_k, max(int(per.max(initial=0)), 1), 2))
    mask = np.zeros(Z.shape[:2], dtype=bool)
    Z[mark, slot], mask[mark, slot] = z, True
    return Z, mask


def _filter_step(model: Any, intensity: GaussianMixture, shift: np.ndarray, birth: GaussianMixture,
                 Z: np.ndarray, mask: np.ndarray) -> GaussianMixture:  # fmt: skip
    """Predict every group's filter with its commanded control (``shift = B u_g``), add the
    birth component, update and reduce (:func:`rfs_swarm_env.gm.phd.update_and_reduce`)."""
    from rfs_swarm_env.gm import phd

    pred = phd.predict(model, intensity)
    pred = GaussianMixture.concatenate(
        [GaussianMixture(pred.weights, pred.means + shift[:, None], pred.covs, validate=False),
         birth]
    )  # fmt: skip
    post = phd.update_and_reduce(model, pred, Z, mask)
    n_keep = max(int((post.weights > 0).sum(axis=1).max()), 1)
    return GaussianMixture(
        post.weights[:, :n_keep], post.means[:, :n_keep], post.covs[:, :n_keep], validate=False
    )


def simulate_feedback(setup: PaperSetup, fb: FeedbackSetup | None = None) -> FeedbackResult:
    """Run a case with births, deaths, noisy detection and actuation error (ours).

    The truth is the library's simulator on :func:`feedback_config`, a
    :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` of one swarm (read through its
    :class:`~rfs_swarm_env.swarm.batch_view.SwarmView`). The detections (the library's global
    sensor) are *marked* with the agent's group (each agent's beacon carries its group id), so
    the commander runs one GM-PHD filter per group -- a batch of ``K`` filters of
    :mod:`rfs_swarm_env.gm.phd`. Each step: (1) the commander's group estimate -- each filter's
    moment-matched posterior (expected count, mean; the MPC weight is the expected count over
    the nominal group size) -- or, open loop, its own model; (2) one RFS-MPC solve in the
    authors' cost; (3) the simulator's step with the realised accelerations
    ``actuation_gain * u`` (plus its actuation noise, deaths, births); (4) a marked scan; (5)
    every filter's prediction with the commanded control, a birth component at the group's
    predicted estimate, update and reduction.

    **Seeding.** ``setup.seed`` seeds the swarm's own stream (its initial agents, actuation
    noise, deaths and births: the batch's reset with ``seeds=[setup.seed]``, as the Gymnasium
    env's ``reset(seed=setup.seed)``); the scans and the clutter's marks draw from one
    separate ``numpy`` generator seeded with ``SeedSequence(setup.seed).spawn(1)[0]``
    (independent of the swarm's stream). Equal setups give bit-identical runs.
    """
    fb = FeedbackSetup() if fb is None else fb
    mpc = RFSMPC(setup.mpc_config())
    comps = initial_components(setup.start, setup.speed, setup.component_var)
    n_k, n_t = comps.n_components, setup.steps
    total = float(comps.mass) if setup.match_total_weight else None
    targets = case_targets(setup.case, setup.component_var, total)
    core = BatchSimulator(feedback_config(setup, fb), 1)
    core.reset([int(setup.seed)])
    sim, rng = SwarmView(core), _sensor_rng(setup.seed)
    model, intensity = _filter_bank(setup, fb, sim)
    birth_P = np.broadcast_to(np.diag([setup.agent_var] * 2 + [4.0] * 2), (n_k, 1, 4, 4))
    nominal = max(setup.n_agents / n_k, 1.0)
    out = {
        "states": np.empty((n_t + 1, n_k, 4)), "counts": np.empty((n_t + 1, n_k)),
        "est": np.empty((n_t, n_k, 4)), "est_counts": np.full((n_t, n_k), np.nan),
        "controls": np.empty((n_t, n_k, 2)), "times": np.empty(n_t), "obj": np.empty(n_t),
        "pos": np.full((n_t + 1, sim.capacity, 2), np.nan),
    }  # fmt: skip
    statuses: list[str] = []
    est, weights = comps.means.copy(), np.ones(n_k)
    for k in range(n_t + 1):
        ids = sim.alive_ids()
        out["states"][k], out["counts"][k] = sim.group_truth.means, sim.group_truth.weights
        out["pos"][k, ids] = sim.states[ids, :2]
        if k == n_t:
            break
        if fb.feedback:  # (1) each group filter's moment-matched posterior
            wsum = intensity.weights.sum(axis=1)
            mean = np.einsum("kj,kjd->kd", intensity.weights, intensity.means)
            est = np.where((wsum > 1e-9)[:, None], mean / np.maximum(wsum, 1e-300)[:, None], est)
            weights, out["est_counts"][k] = wsum / nominal, wsum
        out["est"][k] = est
        res = mpc.solve(GaussianMixture(weights, est, comps.covs, validate=False), targets)
        u = res.action
        out["controls"][k], out["times"][k], out["obj"][k] = u, res.solve_time, res.objective
        statuses.append(res.status)
        est_pred = est @ mpc.A.T + u @ mpc.B.T
        core.step(group_accel=(fb.actuation_gain * u)[None])  # (3) the truth
        if not fb.feedback:  # the commander's open-loop model
            est = est_pred
            continue
        birth = GaussianMixture(np.full((n_k, 1), fb.birth_rate / n_k), est_pred[:, None], birth_P,
                                validate=False)  # fmt: skip
        intensity = _filter_step(model, intensity, u @ mpc.B.T, birth, *_marked_scan(sim, fb, rng))
    n_used = sim.n_ids
    return FeedbackResult(
        setup=setup, times=setup.dt * np.arange(n_t + 1), states=out["states"],
        controls=out["controls"], targets=targets, agent_positions=out["pos"][:, :n_used],
        agent_groups=sim.groups[:n_used].copy(), solve_times=out["times"], objectives=out["obj"],
        statuses=tuple(statuses), feedback_setup=fb, estimates=out["est"],
        group_counts=out["counts"], estimated_counts=out["est_counts"],
    )  # fmt: skip
