"""Batched Gaussian-mixture PHD filter (Vo & Ma, IEEE Trans. Signal Process. 54(11), 2006).

The filter propagates the intensity (PHD) ``v(x) = sum_j w_j N(x; m_j, P_j)`` of a random finite
set of targets for ``B`` independent observers at once: every mixture has shape ``(B, J)`` and
every observer has its own measurement set, passed as a padded array ``(B, M, m)`` with a
boolean mask ``(B, M)`` (ragged sets, no Python loop over observers, components or
measurements).

Recursion (linear Gaussian model ``F, Q, H, R``; survival ``p_S``; detection ``p_D``; Poisson
clutter with intensity ``kappa``; Gaussian-mixture birth ``gamma``; optional spawning):

- :func:`predict`:  ``w <- p_S w, m <- F m, P <- F P F^T + Q``; spawned components
  ``(w_j w_b, m_j + d_b, P_j + Q_b)`` (``F_b = I`` as in Vo & Ma's example, applied to the
  previous posterior component); birth components appended.
- :func:`update`: for predicted component ``j`` and measurement ``z``

  .. math::  q_j(z) = \\mathcal N(z; H m_j, S_j),\\quad S_j = H P_j H^T + R,\\qquad
             w_j(z) = \\frac{p_{D,j} w_j q_j(z)}{\\kappa(z) + \\sum_l p_{D,l} w_l q_l(z)}

  with Kalman mean ``m_j + K_j (z - H m_j)`` and covariance ``(I - K_j H) P_j``,
  ``K_j = P_j H^T S_j^{-1}``; plus the missed-detection terms ``((1 - p_{D,j}) w_j, m_j, P_j)``.
- :func:`reduce`: prune ``w <= T``, merge within squared Mahalanobis distance ``U`` of the
  heaviest remaining component (moment matching: total weight, weighted mean, weighted
  covariance plus the spread of the means; a merged weight may exceed 1), keep the ``J_max``
  heaviest (Vo & Ma, Table II).
- :func:`extract`: every component with ``w > 0.5`` is reported ``round(w)`` times.

**State-dependent detection.** A sensor with a limited range has ``p_D(x) = 0`` outside it. The
closed form above needs a constant ``p_D``; as is common, ``p_D`` is evaluated at each predicted
component mean, ``p_{D,j} = p_D(m_j)`` (pass ``detection_prob`` of shape ``(B, J)`` or a callable
of the means; see :func:`detection_prob_in_range`). A component outside the range then keeps its
full weight (its missed-detection term is ``1 * w_j``) instead of being wiped out. The
approximation is poor for components straddling the range boundary.

**Measurement-driven (adaptive) birth** (``PHDModel.adaptive_birth = True``), after Ristic, Clark,
Vo & Vo, "Adaptive target birth intensity for PHD and CPHD filters", IEEE Trans. AES 48(2),
2012. What is implemented, exactly:

1. The predicted intensity is split into persistent components and *newborn* components
   (``newborn`` mask in :func:`update`). Both enter the denominator
   ``L(z) = kappa(z) + sum_l p_{D,l} w_l q_l(z)``; newborn components get **no
   missed-detection term** (a newborn target exists only because it was detected).
2. After the update at scan ``k``, each measurement gets its probability of *not* being
   explained by the predicted targets, ``u(z) = 1 - sum_j w_j(z) = kappa(z) / L(z)``
   (:func:`update_and_reduce` returns it).
3. The birth intensity for scan ``k + 1`` (:func:`birth_from_measurements`) has one component
   per measurement of scan ``k``: weight ``u(z) * min(1, nu_b / sum_z' u(z'))``, mean
   ``H^+ z`` (position from ``z``, zero velocity), covariance ``H^+ R H^{+T} + sigma_u^2 N``
   where ``N = I - H^+ H`` projects on the unobserved subspace (velocity for the CV model) and
   ``sigma_u = adaptive_birth_velocity_std``. Ristic et al. share the expected birth mass
   ``nu_b`` among the measurements in proportion to their probability of not being associated
   with a persisting target, ``nu_b u(z) / sum u``; the ``min(1, .)`` cap (no measurement
   spawns more than its own unexplained probability) is our deviation, which keeps
   well-explained measurements from receiving all of ``nu_b`` when there is little clutter.
   Here ``u(z)`` counts newborn components as explaining ``z`` too (a target seen at the last
   scan is not born twice).
4. At scan ``k + 1`` these components are propagated by ``F, Q`` (no survival factor) and
   updated as newborn components (step 1). Using the births of scan ``k`` only at scan
   ``k + 1`` avoids using one measurement twice. A target thus appears in the posterior one
   scan after its first detection.

:class:`PHDFilter` (the one stateful filter) wires this up. The static ``model.birth``
mixture is used as well (as persistent-style birth with missed-detection term), so both
mechanisms can be combined.

Implementation: :func:`update` (:mod:`~rfs_swarm_env.gm.phd_reference`) is the readable numpy
reference and returns the full ``(B, J (M + 1))`` posterior. :func:`update_and_reduce` (a
predicted intensity) and :func:`scan` (a posterior: the prediction runs in the kernel, with
range-limited detection and gating, as in the simulator's observers) call the one compiled
GM-PHD scan (:mod:`rfs_swarm_env._kernels.phd`), parallel over filters, which never
materialises the posterior: the Kalman gain and posterior covariance depend only on ``j`` and
only the survivors of pruning get a mean (:mod:`~rfs_swarm_env.gm.phd_scan`). The model is
:mod:`~rfs_swarm_env.gm.phd_model`, the measurement-driven birth
:mod:`~rfs_swarm_env.gm.phd_birth`; their public names are re-exported here.
"""

from __future__ import annotations

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd_birth import birth_from_measurements, births_for_rows, compact_births
from rfs_swarm_env.gm.phd_model import (
    DetectionProb,
    PHDModel,
    detection_prob_in_range,
    flat_batch,
    nonneg,
)
from rfs_swarm_env.gm.phd_reference import predict, predict_newborn, unexplained_prob, update
from rfs_swarm_env.gm.phd_scan import reduce, scan, update_and_reduce
from rfs_swarm_env.utils.memory import DEFAULT_LIMIT_GB, check_limit

__all__ = [
    "PHDFilter",
    "PHDModel",
    "birth_from_measurements",
    "births_for_rows",
    "compact_births",
    "detection_prob_in_range",
    "extract",
    "predict",
    "predict_newborn",
    "reduce",
    "scan",
    "unexplained_prob",
    "update",
    "update_and_reduce",
]


# ---------------------------------------------------------------------------- extract
def extract(
    intensity: GaussianMixture,
    threshold: float = 0.5,
    *,
    memory_limit_gb: float | None = DEFAULT_LIMIT_GB,
) -> tuple[np.ndarray, np.ndarray]:
    """Multi-target state estimate: each component with ``w > threshold`` repeated
    ``max(1, round(w))`` times (Vo & Ma 2006, Table III).

    The number of estimates is known from the weights before anything is allocated: the
    result takes ``B K (8 d + 1)`` bytes plus ``24`` per estimate for the indices, and when
    that exceeds ``memory_limit_gb`` (GB = 10^9 bytes; default 8, ``None``: no limit) a
    :class:`~rfs_swarm_env.utils.memory.MemoryLimitError` (``ValueError``) names the heaviest
    weight and the estimate (a component of weight ``1e12`` asks for 10^12 states).

    Parameters
    ----------
    intensity : GaussianMixture, batch shape (B,) (or unbatched), J components
    threshold : float
    memory_limit_gb : float or None

    Returns
    -------
    states : array, shape (B, K, d)
        Padded estimates (zeros where ``mask`` is False), ordered as the components;
        ``K`` is the largest count over observers. Unbatched input gives ``(K, d)``.
    mask : bool array, shape (B, K)
    """
    w, mu, _, squeeze = flat_batch(intensity)
    thr = nonneg("threshold", threshold)
    d = intensity.dim
    if not np.all(np.isfinite(w)):
        raise ValueError("intensity weights must be finite")
    B, J = w.shape
    rounded = np.where(w > thr, np.maximum(1.0, np.rint(w)), 0.0)  # (B, J), float: no overflow
    per_obs_f = rounded.sum(axis=1)
    k_f = float(per_obs_f.max(initial=0.0))
    nbytes = B * k_f * (8.0 * d + 1.0) + 24.0 * float(per_obs_f.sum())
    check_limit(
        nbytes,
        memory_limit_gb,
        f"phd.extract of {k_f:.4g} states per observer (round(w) per component, heaviest "
        f"weight {float(w.max(initial=0.0)):.4g})",
        "check the intensity weights (they are expected numbers of targets), or raise "
        "memory_limit_gb (None: no limit)",
    )
    counts = rounded.astype(np.int64)
    per_obs = counts.sum(axis=1)
    K = int(per_obs.max(initial=0))
    states = np.zeros((B, K, d))
    mask = np.zeros((B, K), dtype=bool)
    if K > 0:
        flat = counts.ravel()
        src = np.repeat(np.arange(B * J), flat)  # flat component index of every estimate
        obs = src // J
        start = np.concatenate([[0], np.cumsum(per_obs)[:-1]])
        slot = np.arange(src.size) - start[obs]
        states[obs, slot] = mu.reshape(B * J, d)[src]
        mask[obs, slot] = True
    if squeeze:
        return states[0], mask[0]
    return states, mask


# ---------------------------------------------------------------------------- stateful filter
class PHDFilter:
    """The stateful GM-PHD filter: ``B`` filters (observers) of one model in one object.

    Each :meth:`step` runs one :func:`scan` for all filters or for the subset ``rows`` (e.g.
    the agents alive at this step; the others keep their state): predict the posterior and the
    pending measurement-driven births of the last scan (``model.adaptive_birth``), update,
    reduce, and keep the births of this scan (:func:`birth_from_measurements`, compacted as
    :func:`compact_births` compacts) for the next one. With ``detection_prob`` given the numpy
    :func:`predict` runs first and :func:`update_and_reduce` evaluates it at the predicted
    means.

    Parameters
    ----------
    model : PHDModel
    n_observers : int
        ``B >= 1``.
    initial : GaussianMixture or None
        Initial intensity, unbatched (shared by all observers) or batch shape (B,). None: empty.
    birth_threshold : float
        Births of weight ``<= birth_threshold`` are dropped (``>= 0``).
    seed_empty : bool
        A filter whose intensity is empty before a scan (first scan, a new observer) gives
        every measurement of it birth weight ``u(z)`` (``nu_b -> inf``, see
        :func:`birth_from_measurements`); when more than ``model.max_components`` of them
        are kept, they are reduced (:func:`reduce`) to that many, as the posterior is, so
        that the next scan costs what a regular one does and not one component per
        measurement.

    Attributes
    ----------
    intensity : GaussianMixture
        Current posterior, batch shape (B,), ``model.max_components`` slots (zero padded).
    pending_birth : GaussianMixture or None
        Measurement-driven births of the last scan, one row per filter of ``pending_rows``.
    pending_rows : int array or None
        The filters whose births are pending (None: all), increasing: those that ran at the
        last scan, and with ``step(..., keep_other_pending=True)`` also those that ran at an
        earlier scan and not since (less the ones cleared since).
    """

    def __init__(
        self,
        model: PHDModel,
        n_observers: int = 1,
        initial: GaussianMixture | None = None,
        *,
        birth_threshold: float = 0.0,
        seed_empty: bool = False,
    ) -> None:
        if not isinstance(model, PHDModel):
            raise TypeError(f"model must be a PHDModel, got {type(model).__name__}")
        if isinstance(n_observers, bool) or not isinstance(n_observers, (int, np.integer)):
            raise TypeError("n_observers must be an int")
        if n_observers < 1:
            raise ValueError(f"n_observers must be >= 1, got {n_observers}")
        self.model = model
        self.n_observers = int(n_observers)
        self.birth_threshold = nonneg("birth_threshold", birth_threshold)
        self.seed_empty = bool(seed_empty)
        self.reset(initial)

    def reset(self, initial: GaussianMixture | None = None) -> None:
        """Restart from ``initial`` (or an empty intensity); forget pending births."""
        B, d, jmax = self.n_observers, self.model.dim, self.model.max_components
        if initial is None:
            mix = GaussianMixture.empty(d, (B,))
        else:
            if not isinstance(initial, GaussianMixture):
                raise TypeError("initial must be a GaussianMixture")
            GaussianMixture(initial.weights, initial.means, initial.covs)  # validate
            if initial.dim != d:
                raise ValueError(f"initial has dimension {initial.dim}, the model {d}")
            if initial.batch_shape not in ((), (B,)):
                raise ValueError(
                    f"initial must be unbatched or have batch shape ({B},), "
                    f"got {initial.batch_shape}"
                )
            J = initial.n_components
            mix = GaussianMixture(
                np.broadcast_to(initial.weights, (B, J)),
                np.broadcast_to(initial.means, (B, J, d)),
                np.broadcast_to(initial.covs, (B, J, d, d)),
                validate=False,
            )
        if mix.n_components > jmax:
            m = self.model
            mix = reduce(
                mix,
                prune_threshold=m.prune_threshold,
                merge_threshold=m.merge_threshold,
                max_components=jmax,
            )
        mix = mix.pad(jmax)
        self.intensity: GaussianMixture = GaussianMixture(
            mix.weights.copy(), mix.means.copy(), mix.covs.copy(), validate=False
        )
        self.pending_birth: GaussianMixture | None = None
        self.pending_rows: np.ndarray | None = None

    def _rows(self, rows: np.ndarray | None) -> np.ndarray | None:
        if rows is None:
            return None
        r = np.asarray(rows)
        if r.ndim != 1 or r.dtype.kind not in "iu":
            raise ValueError(f"rows must be a 1-D int array, got shape {r.shape}, dtype {r.dtype}")
        if r.size and (r[0] < 0 or r[-1] >= self.n_observers or np.any(np.diff(r) <= 0)):
            raise ValueError(f"rows must be increasing ids in [0, {self.n_observers})")
        return r.astype(np.int64)

    def births(self, rows: np.ndarray | None = None) -> GaussianMixture | None:
        """The pending births of filters ``rows`` (default all), zero where none (or None)."""
        if not self.model.adaptive_birth or self.pending_birth is None:
            return None
        if rows is None and self.pending_rows is None:
            return self.pending_birth
        every = np.arange(self.n_observers)
        have = every if self.pending_rows is None else self.pending_rows
        return births_for_rows(self.pending_birth, have, every if rows is None else rows)

    def predicted(self) -> tuple[GaussianMixture, np.ndarray]:
        """The numpy-predicted intensity of all filters and its ``newborn`` mask (B, J)."""
        pred = predict(self.model, self.intensity)
        newborn = np.zeros(pred.weights.shape, dtype=bool)
        births = self.births()
        if births is not None and births.n_components:
            nb = predict_newborn(self.model, births)
            pred = GaussianMixture.concatenate([pred, nb])
            newborn = np.concatenate([newborn, np.ones(nb.weights.shape, dtype=bool)], axis=1)
        return pred, newborn

    def step(
        self,
        measurements: np.ndarray,
        mask: np.ndarray | None = None,
        *,
        rows: np.ndarray | None = None,
        sensors: np.ndarray | None = None,
        sensing_range: float = np.inf,
        detection_prob: DetectionProb = None,
        clutter_intensity: float | np.ndarray | None = None,
        gate: float = np.inf,
        keep_other_pending: bool = False,
    ) -> GaussianMixture:
        """One scan of the filters ``rows`` (increasing ids; default all) with
        ``measurements (R, M, m)`` / ``mask (R, M)``, one row per filter that runs.

        ``sensors (R, m)``, ``sensing_range`` and ``gate`` as in :func:`scan`;
        ``detection_prob`` (exclusive with ``sensors``) as in :func:`update_and_reduce`, a
        callable of the predicted means ``(R, J, d)`` (e.g. wrapping
        :func:`detection_prob_in_range`) or an array matching :meth:`predicted`. Returns the
        new posteriors of the rows (also stored in :attr:`intensity`).

        The births of this scan replace the pending births of every filter (a filter that did
        not run has none at the next scan), or with ``keep_other_pending`` only those of
        ``rows``: the filters that did not run keep theirs, so that stepping disjoint subsets
        one after the other (independent batches sharing the object, e.g. swarms reset while
        the others run) leaves the same pending births as one step of their union.
        """
        ids = self._rows(rows)
        prev = self.intensity if ids is None else self.intensity[ids]
        if prev.weights.shape[0] == 0:
            if not keep_other_pending:
                self.pending_birth = self.pending_rows = None
            return prev
        births = self.births(ids)
        if detection_prob is None:
            post, u = scan(
                self.model,
                prev,
                measurements,
                mask,
                births=births,
                sensors=sensors,
                sensing_range=sensing_range,
                clutter_intensity=clutter_intensity,
                gate=gate,
            )
        else:
            if sensors is not None:
                raise ValueError("give sensors or detection_prob, not both")
            pred, flags = predict(self.model, prev), None
            if births is not None and births.n_components:
                nb = predict_newborn(self.model, births)
                flags = np.arange(pred.n_components + nb.n_components) >= pred.n_components
                pred = GaussianMixture.concatenate([pred, nb])
            post, u = update_and_reduce(
                self.model,
                pred,
                measurements,
                mask,
                detection_prob=detection_prob,
                clutter_intensity=clutter_intensity,
                newborn=flags,
                return_unexplained=True,
            )
        self._store(ids, post)
        if self.model.adaptive_birth:
            empty = prev.weights.sum(axis=1) <= 0 if self.seed_empty else None
            new = birth_from_measurements(
                self.model, measurements, mask, u, empty=empty, threshold=self.birth_threshold
            )
            if empty is not None and np.any(empty):
                new = self._reduce_seeded(new, empty)
            if keep_other_pending and ids is not None:
                self._merge_pending(new, ids)
            else:
                self.pending_birth, self.pending_rows = new, ids
        return post

    def _reduce_seeded(self, births: GaussianMixture, empty: np.ndarray) -> GaussianMixture:
        """The births of the ``empty`` filters that have more than ``model.max_components``
        of them, reduced (:func:`reduce`: prune, merge, cap) to that many.

        An empty filter's births are its whole first intensity, one component per measurement
        (``nu_b -> inf``), so their number grows with the measurements (the neighbours within
        sensing range), while every other filter's births weigh ``nu_b`` in all and are at
        most ``nu_b / birth_threshold``. Reduced like an intensity, they keep the next scan's
        update as large as a filter's regular one: ``J_max + births`` predicted components
        instead of one per measurement.
        """
        m = self.model
        over = empty & ((births.weights > 0.0).sum(axis=1) > m.max_components)
        if not over.any():
            return births
        red = reduce(
            births[over],
            prune_threshold=m.prune_threshold,
            merge_threshold=m.merge_threshold,
            max_components=m.max_components,
        ).pad(births.n_components)
        w, mu, P = births.weights.copy(), births.means.copy(), births.covs.copy()
        w[over], mu[over], P[over] = red.weights, red.means, red.covs
        return compact_births(GaussianMixture(w, mu, P, validate=False), self.birth_threshold)

    def _store(self, ids: np.ndarray | None, post: GaussianMixture) -> None:
        """Write the posteriors of the filters ``ids`` (all when None) into :attr:`intensity`."""
        if ids is None:
            self.intensity = post
            return
        self.intensity.weights[ids] = post.weights
        self.intensity.means[ids] = post.means
        self.intensity.covs[ids] = post.covs

    def _pending_ids(self) -> np.ndarray:
        """The filters of :attr:`pending_birth`'s rows (int array, increasing)."""
        if self.pending_rows is None:
            return np.arange(self.n_observers)
        return self.pending_rows

    def _members(self, ids: np.ndarray) -> np.ndarray:
        """Bool mask ``(n_observers,)``: True at the filters ``ids`` (int array)."""
        out = np.zeros(self.n_observers, dtype=bool)
        out[ids] = True
        return out

    def _merge_pending(self, new: GaussianMixture, ids: np.ndarray) -> None:
        """Pending births = ``new`` for the filters ``ids`` (one row each) and the previous
        births of every other filter, padded to the wider of the two (zero-weight slots)."""
        old = self.pending_birth
        have = self._pending_ids() if old is not None else ids[:0]
        keep = ~self._members(ids)[have]
        if not keep.any():
            self.pending_birth, self.pending_rows = new, ids
            return
        width = max(old.n_components, new.n_components)
        kept, fresh = old[keep].pad(width), new.pad(width)
        rows = np.concatenate([have[keep], ids])
        order = np.argsort(rows, kind="stable")
        self.pending_rows = rows[order]
        self.pending_birth = GaussianMixture(
            np.concatenate([kept.weights, fresh.weights])[order],
            np.concatenate([kept.means, fresh.means])[order],
            np.concatenate([kept.covs, fresh.covs])[order],
            validate=False,
        )

    def clear(self, rows: np.ndarray) -> None:
        """Forget filters ``rows`` (int ids or a bool mask of shape (B,); e.g. observers that
        left, or restart): zero intensity weight and no pending births."""
        r = np.asarray(rows)
        self.intensity.weights[r] = 0.0
        if self.pending_birth is None or r.size == 0:
            return
        gone = np.flatnonzero(r) if r.dtype == np.bool_ else r.ravel()
        have = self._pending_ids()
        keep = ~self._members(gone)[have]
        if keep.all():
            return
        if not keep.any():
            self.pending_birth = self.pending_rows = None
            return
        self.pending_birth, self.pending_rows = self.pending_birth[keep], have[keep]

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`extract` of the current intensity with ``model.extract_threshold``."""
        return extract(self.intensity, self.model.extract_threshold)

    @property
    def expected_count(self) -> np.ndarray:
        """Expected number of targets per observer, shape (B,)."""
        return self.intensity.mass
