"""One agent's observation in the PettingZoo env: a flat float32 vector with finite bounds.

With ``K`` groups, ``J`` observed PHD components and ``T`` target slots,
:class:`AgentObservationLayout` packs, for agent ``a`` with state ``x_a = [p, v]`` (SI units):

=============================  =====  ========================================================
slice                          size   content
=============================  =====  ========================================================
``[0, 4)``                     4      own state ``[p_x, p_y, v_x, v_y]`` (m, m/s), absolute
``[4, 4+K)``                   K      own group, one-hot
``[4+K, 4+K+J)``               J      weights of the ``J`` observed components of the agent's
                                      own GM-PHD intensity (expected number of agents)
next ``4J``                    4J     their means relative to the agent, ``m_j - x_a``
next ``10J``                   10J    their covariance Cholesky factors ``L`` (``P = L L^T``),
                                      lower triangle row by row (``L00, L10, L11, L20, ...``)
next ``T``                     T      target weights (the formation's own weights)
next ``4T``                    4T     target means relative to the agent, ``n_j - x_a``
next ``10T``                   10T    target covariance Cholesky factors
last                           1      time since reset, s
=============================  =====  ========================================================

**Which components, in which order**: the ``J`` components of largest weight, sorted by
decreasing weight, ties broken by increasing distance of the mean's position to the agent;
slots beyond the filter's live components are zero-weight padding with all other entries 0.
(The filter itself excludes the agent: a sensor does not detect its own carrier.)

Bounds: own position in the arena, velocities in ``[-v_max, v_max]``; weights in
``[0, max_weight]``; relative positions in ``[-s_p, s_p]`` with ``s_p`` the larger arena side and
relative velocities in ``[-2 v_max, 2 v_max]``; a Cholesky entry of a position row in
``[-s_p, s_p]`` (diagonal ``[0, s_p]``), of a velocity row in ``[-s_v, s_v]`` with
``s_v = 2 v_max``; time in ``[0, t_max]``. Values outside are clipped on encoding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rfs_swarm_env._kernels.linalg import cholesky
from rfs_swarm_env.envs.observation import (
    BoundedLayout,
    chol_rows,
    component_bounds,
    covs_from_chol,
    state_bounds,
)
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.utils.arrays import broadcast

__all__ = ["AgentObservationLayout", "DecodedAgentObservation"]

_BLOCK = 15  # weight + 4 mean + 10 Cholesky entries per component


@dataclass(frozen=True)
class DecodedAgentObservation:
    """One agent's observation split into its parts (absolute coordinates).

    Attributes
    ----------
    state : array, shape (4,)
        Own state, m and m/s.
    group : int
        Own group index (argmax of the one-hot block).
    estimate : GaussianMixture
        ``J`` components, ``d = 4``: the observed part of the agent's own PHD intensity, means
        in absolute coordinates; padding slots have weight 0 and identity covariance.
    targets : GaussianMixture
        ``T`` components, ``d = 4``: the formation (absolute means).
    time : float
        s.
    """

    state: np.ndarray
    group: int
    estimate: GaussianMixture
    targets: GaussianMixture
    time: float


@dataclass(frozen=True)
class AgentObservationLayout(BoundedLayout):
    """Sizes and bounds of one agent's flat observation (see the module table and
    :class:`~rfs_swarm_env.envs.observation.BoundedLayout` for the bound fields).

    Attributes
    ----------
    n_groups : int
        K.
    n_components : int
        J, observed PHD components.
    n_targets : int
        T, target slots.
    """

    n_groups: int
    n_components: int
    n_targets: int

    def __post_init__(self) -> None:
        for name in ("n_groups", "n_components", "n_targets"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        super().__post_init__()

    def _bounds(self, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s_lo, s_hi = state_bounds(self.arena, self.max_speed)  # own state
        # relative means: |m_j - x| <= (s_p, s_p, s_v, s_v), the same scales as the factors
        c_lo, c_hi = component_bounds(self.n_components, -scale, scale, scale, self.max_weight)
        t_lo, t_hi = component_bounds(self.n_targets, -scale, scale, scale, self.max_weight)
        return (
            np.concatenate([s_lo, np.zeros(self.n_groups), c_lo, t_lo, [0.0]]),
            np.concatenate([s_hi, np.ones(self.n_groups), c_hi, t_hi, [self.t_max]]),
        )

    @property
    def size(self) -> int:
        """Length of the vector, ``5 + K + 15 J + 15 T``."""
        return 5 + self.n_groups + _BLOCK * (self.n_components + self.n_targets)

    def slices(self) -> dict[str, slice]:
        """Named slices of the vector (see the module table)."""
        k, j, t = self.n_groups, self.n_components, self.n_targets
        o = 4 + k
        c = o + _BLOCK * j
        return {
            "state": slice(0, 4),
            "group": slice(4, o),
            "component_weights": slice(o, o + j),
            "component_means": slice(o + j, o + 5 * j),
            "component_chol": slice(o + 5 * j, c),
            "target_weights": slice(c, c + t),
            "target_means": slice(c + t, c + 5 * t),
            "target_chol": slice(c + 5 * t, c + _BLOCK * t),
            "time": slice(c + _BLOCK * t, c + _BLOCK * t + 1),
        }

    # ------------------------------------------------------------------ encoding
    def select_components(self, intensity: GaussianMixture, positions: np.ndarray) -> np.ndarray:
        """Indices ``(n, J)`` of the observed components of each agent's intensity.

        The ``J`` heaviest, by decreasing weight, ties by increasing distance to the agent
        (``positions (n, 2)``); with fewer than ``J`` components the rest is padding (index of a
        zero-weight slot or ``-1`` when the intensity has fewer than ``J`` slots).
        """
        w = intensity.weights
        n, jm = w.shape
        d2 = np.sum((intensity.means[..., :2] - positions[:, None, :]) ** 2, axis=-1)
        order = np.lexsort((d2, -w), axis=-1)[:, : self.n_components]
        if jm < self.n_components:
            order = np.concatenate([order, np.full((n, self.n_components - jm), -1)], axis=1)
        return order

    def encode_batch(
        self,
        states: np.ndarray,
        groups: np.ndarray,
        intensity: GaussianMixture,
        targets: GaussianMixture,
        time: float | np.ndarray,
        *,
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Observations of ``n`` agents at once.

        Parameters
        ----------
        states : array, shape (n, 4)
            The agents' own states.
        groups : int array, shape (n,)
            Their groups (``-1``: none, an all-zero one-hot block).
        intensity : GaussianMixture, batch (n,) (or (B,) with ``rows``), J' components, d = 4
            Each agent's own PHD intensity.
        targets : GaussianMixture, unbatched, <= T components, d = 4
            Or a batch ``(n,)``: one formation per agent (agents of several swarms).
        time : float, or array of shape (n,)
            s.
        rows : int array, shape (n,), optional
            Agent ``i`` uses ``intensity[rows[i]]`` (avoids gathering a large batch).

        Returns
        -------
        array, shape (n, size), float32, inside ``[low, high]``.
        """
        x = np.asarray(states, dtype=np.float64)
        n = x.shape[0]
        j, t = self.n_components, self.n_targets
        if targets.n_components > t:
            raise ValueError(f"targets has {targets.n_components} components, the layout {t}")
        out = np.zeros((n, self.size))
        sl = self.slices()
        out[:, sl["state"]] = x
        g = np.asarray(groups, dtype=np.int64)
        has = np.flatnonzero(g >= 0)
        out[has, 4 + g[has]] = 1.0
        if rows is None:
            rows = np.arange(n)
        rows = np.asarray(rows, dtype=np.int64)
        if rows.shape != (n,) or (
            n and (rows.min() < 0 or rows.max() >= intensity.weights.shape[0])
        ):
            raise ValueError("rows must be n valid indices into the intensity batch")
        if n and intensity.n_components:
            o = 4 + self.n_groups
            _encode_components(
                x,
                rows,
                np.ascontiguousarray(intensity.weights, dtype=np.float64),
                np.ascontiguousarray(intensity.means, dtype=np.float64),
                np.ascontiguousarray(intensity.covs, dtype=np.float64),
                j,
                out[:, o : o + _BLOCK * j],
            )
        tg = targets.pad(t)
        out[:, sl["target_weights"]] = tg.weights
        rel = (tg.means if tg.batch_shape else tg.means[None]) - x[:, None, :]
        out[:, sl["target_means"]] = rel.reshape(n, 4 * t)
        chol = chol_rows(tg.covs, "target")
        out[:, sl["target_chol"]] = chol.reshape(n, -1) if tg.batch_shape else chol.reshape(-1)
        out[:, sl["time"]] = broadcast(np.asarray(time, dtype=np.float64), (n,))[:, None]
        if not np.all(np.isfinite(out)):
            raise ValueError("agent observation contains NaN or inf")
        np.clip(out, self.low.astype(np.float64), self.high.astype(np.float64), out=out)
        return out.astype(np.float32)

    # ------------------------------------------------------------------ decoding
    def decode(self, obs: np.ndarray) -> DecodedAgentObservation:
        """Inverse of :meth:`encode_batch` for one observation (absolute coordinates)."""
        v = np.asarray(obs, dtype=np.float64)
        if v.shape != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {v.shape}")
        return self.decode_batch(v[None])[0]

    def decode_batch(self, obs: np.ndarray) -> list[DecodedAgentObservation]:
        """Decode observations ``(n, size)``; see :meth:`decode`."""
        est, tgt, x, g, t = self.unpack(obs)
        return [
            DecodedAgentObservation(x[i], int(g[i]), est[i], tgt[i], float(t[i]))
            for i in range(x.shape[0])
        ]

    def unpack(
        self, obs: np.ndarray
    ) -> tuple[GaussianMixture, GaussianMixture, np.ndarray, np.ndarray, np.ndarray]:
        """Batched decoding of ``obs (n, size)``.

        Returns
        -------
        estimate : GaussianMixture, batch (n,), J components (absolute means; padding has
            weight 0 and identity covariance)
        targets : GaussianMixture, batch (n,), T components (absolute means)
        states : array, shape (n, 4)
        groups : int array, shape (n,) (-1 when the one-hot block is empty)
        times : array, shape (n,)
        """
        v = np.asarray(obs, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != self.size:
            raise ValueError(f"observations must have shape (n, {self.size}), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("observations contain NaN or inf")
        n = v.shape[0]
        sl = self.slices()
        x = v[:, sl["state"]]
        onehot = v[:, sl["group"]]
        g = np.where(onehot.max(axis=1) > 0.5, onehot.argmax(axis=1), -1)

        def mix(ws: slice, ms: slice, cs: slice, count: int) -> GaussianMixture:
            w = v[:, ws]
            m = v[:, ms].reshape(n, count, 4) + x[:, None, :]
            P = covs_from_chol(v[:, cs].reshape(n, count, 10))
            pad = w <= 0
            P = np.where(pad[..., None, None], np.eye(4), P)
            m = np.where(pad[..., None], x[:, None, :], m)
            return GaussianMixture(w, m, P, validate=False)

        est = mix(
            sl["component_weights"], sl["component_means"], sl["component_chol"], self.n_components
        )
        tgt = mix(sl["target_weights"], sl["target_means"], sl["target_chol"], self.n_targets)
        return est, tgt, x, g.astype(np.int64), v[:, sl["time"]][:, 0]


@njit(cache=True)
def _encode_components(x, rows, w, m, P, n_sel, out):  # fmt: skip
    """Fill ``out (n, 15 J)`` with each agent's top-``J`` components (one compiled pass).

    Per agent: partial selection sort of the ``J`` best slots by (weight decreasing, squared
    distance of the mean's position increasing, slot index increasing), the rule of
    :meth:`AgentObservationLayout.select_components` (``np.lexsort`` is stable); then weights,
    means relative to ``x`` and the lower Cholesky factor of each (symmetrised) covariance
    (:func:`rfs_swarm_env._kernels.linalg.cholesky`; all zero for a matrix that is not positive
    definite). Zero-weight and missing slots stay 0. ``out`` must be zero on entry.
    """
    n = x.shape[0]
    jm = w.shape[1]
    j = min(n_sel, jm)
    used = np.zeros(jm, dtype=np.bool_)
    d2 = np.empty(jm)
    L = np.zeros((4, 4))
    S = np.zeros((4, 4))
    inv = np.empty(4)
    for a in range(n):
        b = rows[a]
        for c in range(jm):
            used[c] = False
            dx = m[b, c, 0] - x[a, 0]
            dy = m[b, c, 1] - x[a, 1]
            d2[c] = dx * dx + dy * dy
        for s in range(j):
            best = -1
            for c in range(jm):
                if used[c]:
                    continue
                if best < 0:
                    best = c
                elif w[b, c] > w[b, best] or (w[b, c] == w[b, best] and d2[c] < d2[best]):
                    best = c
            used[best] = True
            wb = w[b, best]
            if not wb > 0.0:
                break  # the rest are zero-weight slots: padding
            out[a, s] = wb
            for r in range(4):
                out[a, n_sel + 4 * s + r] = m[b, best, r] - x[a, r]
            for r in range(4):
                for c in range(r + 1):
                    S[r, c] = 0.5 * (P[b, best, r, c] + P[b, best, c, r])
            if not cholesky(S, L, inv, False):
                L[:] = 0.0  # not positive definite (no filter produces one): a zero factor
            base = 5 * n_sel + 10 * s
            q = 0
            for r in range(4):
                for c in range(r + 1):
                    out[a, base + q] = L[r, c]
                    q += 1
