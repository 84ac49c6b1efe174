"""Memory footprint of a configuration: the estimate checked when a config is built.

:func:`estimate_memory` adds up what one episode holds at most (agent arrays, the GM-PHD
intensities and their scratch copies, scans, pair tables) and :func:`check_memory` raises
:class:`rfs_swarm_env.utils.memory.MemoryLimitError` beyond ``memory_limit_gb``;
:func:`expected_neighbours` is the neighbour estimate shared with the per-agent warning.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from rfs_swarm_env.utils.memory import check_limit, format_bytes

if TYPE_CHECKING:
    from rfs_swarm_env.swarm.config import SwarmConfig

__all__ = ["check_memory", "estimate_memory", "expected_neighbours"]


_ID_BYTES = 256
"""Per agent id: the simulator's arrays (states 32 B, alive, group, birth and death steps 25 B)
and, in the PettingZoo env, the name pool and its index (about 200 B)."""
_COMPONENT_BYTES = 168
"""One 4-D Gaussian component: weight 8 B, mean 32 B, covariance 128 B."""
_MEASUREMENT_BYTES = 64
"""One measurement of a scan: value 16 B, mask, sensor and source ids, unexplained weight."""
_PAIR_BYTES = 224
"""One (component, measurement) pair in the fused GM-PHD scan's buffers: the emitted
component (weight, mean, covariance index: 48 B) and its merge slot (weight, mean, covariance,
member index: 176 B). The scan's table of gated pairs is not counted per pair: it holds one
run of measurements at a time, at most ``4 J + 4096`` pairs of 16 B
(:data:`rfs_swarm_env._kernels.phd.PAIR_TABLE`)."""
_CENTRAL_COPIES = 8
"""Copies of the central intensity alive at once (prior, posterior, the scan's input and
output, the commander's filtered view, rendering)."""
_AGENT_COPIES = 4
"""Copies of the per-agent intensities alive at once (the batch, the alive rows, the scan's
input and output)."""


def _poisson_bound(mean: float) -> float:
    """A count that a Poisson (or binomial) count of mean ``mean`` essentially never exceeds."""
    return mean + 6.0 * math.sqrt(mean) + 8.0 if mean > 0 else 0.0


def expected_neighbours(cfg: SwarmConfig, n: float | None = None) -> float:
    """Expected agents within the sensing range ``r`` of an agent of a swarm of ``n`` (default
    ``initial.n_agents``): the largest of an even spread over the arena (``n pi r^2 / area``),
    the initial blobs (``n / K`` agents each, position std ``s``) and the formation
    (``n w_max / sum w`` agents around a target of position variance ``v``); for a Gaussian blob
    of variance ``s^2`` the fraction of its agents within ``r`` of one of them is
    ``1 - exp(-r^2 / (4 s^2))``. Used by the memory estimate and the simulator's warning."""
    if n is None:
        n = cfg.n_agents
    r2 = cfg.sensing.sensing_range**2
    x0, x1, y0, y1 = cfg.dynamics.arena
    even = n * math.pi * r2 / ((x1 - x0) * (y1 - y0))

    def blob(count: float, var: float) -> float:
        return count * (-math.expm1(-r2 / (4.0 * var)) if var > 0 else 1.0)

    fo = cfg.formation
    weights = fo.weights or (1.0,) * fo.n_targets
    initial = blob(n / cfg.n_groups, cfg.initial.position_std**2)
    formation = blob(n * max(weights) / sum(weights), fo.position_var)
    return max(even, initial, formation)


def estimate_memory(cfg: SwarmConfig, *, capacity: int | None = None) -> dict[str, float]:
    """Estimated working set of a simulator (and its envs) for ``cfg``, in bytes, by part.

    With ``C = cfg.max_agents`` agent ids (the capacity), the parts are

    * ``"agents"``: ``256 C`` (the simulator's per-id arrays and the PettingZoo name pool);
    * ``"central_observer"`` (central filter on): ``J = observer.max_components`` plus the
      birth components, ``M = p_d,global C + global_clutter_rate`` measurements per scan
      (plus 6 standard deviations): ``8 * 168 J + 64 M + 224 J M`` (intensity copies, the
      scan, and the worst case of the fused scan's pair buffers, every component within the
      gate of every measurement);
    * ``"per_agent_observers"`` (per-agent filters on): ``J_a =
      observer.per_agent_max_components``, ``M_a = p_d n_r + clutter_rate`` measurements per
      agent scan (plus 6 standard deviations) with ``n_r`` the neighbours within the sensing
      range ``r`` (at most ``C - 1``): the largest of an even spread over the arena
      (``C pi r^2 / area``), the initial blobs and the formation, where the swarm crowds
      (``C / K`` agents of position std ``s`` around a blob give
      ``(C / K) (1 - exp(-r^2 / 4 s^2))``):
      ``C (4 * 168 J_a + M_a (64 + 3 * 168)) + 224 (J_a + M_a) M_a`` (intensity copies, the
      scans, the measurement-driven birth components, one observer's pair buffers);
    * ``"total"``: their sum.

    ``capacity`` replaces ``C`` (what-if estimates). Not counted: the Python interpreter and
    compiled kernels (about 200 MB, independent of the configuration), the OSPA diagnostics of
    ``info`` (bounded by ``observer.ospa_max_points``) and a policy's own memory. The
    estimate bounds the arrays the simulator allocates for these sizes, except where the swarm
    crowds denser than its initial blobs and its formation (per-agent scans then see more
    neighbours than ``n_r``).
    """
    cap = float(cfg.max_agents if capacity is None else capacity)
    parts: dict[str, float] = {"agents": _ID_BYTES * cap}
    obs, sen = cfg.observer, cfg.sensing
    if obs.central:
        j = float(obs.max_components + (len(cfg.birth.means) if cfg.birth.active_rate else 0))
        m = _poisson_bound(sen.global_detection_prob * cap + sen.global_clutter_rate)
        parts["central_observer"] = (
            _CENTRAL_COPIES * _COMPONENT_BYTES * j + _MEASUREMENT_BYTES * m + _PAIR_BYTES * j * m
        )
    if obs.per_agent:
        ja = float(obs.per_agent_max_components)
        neighbours = min(max(cap - 1.0, 0.0), expected_neighbours(cfg, cap))
        ma = _poisson_bound(sen.detection_prob * neighbours + sen.clutter_rate)
        per_id = _AGENT_COPIES * _COMPONENT_BYTES * ja + ma * (
            _MEASUREMENT_BYTES + 3 * _COMPONENT_BYTES
        )
        parts["per_agent_observers"] = cap * per_id + _PAIR_BYTES * (ja + ma) * ma
    parts["total"] = float(sum(parts.values()))
    return parts


def check_memory(cfg: SwarmConfig) -> None:
    """Raise :class:`~rfs_swarm_env.utils.memory.MemoryLimitError` naming the largest part."""
    parts = estimate_memory(cfg)
    total = parts["total"]
    if cfg.memory_limit_gb is None or total <= cfg.memory_limit_gb * 1e9:
        return
    limit = cfg.memory_limit_gb * 1e9
    cap = cfg.max_agents
    obs = cfg.observer
    biggest = max((k for k in parts if k != "total"), key=parts.__getitem__)
    share = f"{format_bytes(parts[biggest])} of it"
    initial = max(cfg.n_agents, 1)
    # the capacity drives it when the initial agents alone would fit
    if cap > initial and estimate_memory(cfg, capacity=initial)["total"] <= limit:
        biggest = "agents"
    if biggest == "agents":
        if cfg.capacity is None:
            what = (
                f"capacity {cap:,} agents (initial.n_agents + the births of max_steps = "
                f"{cfg.max_steps:,} steps x birth.rate = {cfg.birth.active_rate:g})"
            )
            fix = "lower max_steps or birth.rate, or set capacity"
        else:
            what = f"capacity {cap:,} agents"
            fix = "lower capacity"
    elif biggest == "central_observer":
        what = (
            f"the central GM-PHD observer (observer.max_components = {obs.max_components:,} "
            f"components against the global scans of up to {cap:,} agents and "
            f"sensing.global_clutter_rate = {cfg.sensing.global_clutter_rate:g}; {share})"
        )
        fix = "lower observer.max_components, initial.n_agents or the clutter rate"
    else:
        what = (
            f"the per-agent GM-PHD observers ({cap:,} observers x "
            f"observer.per_agent_max_components = {obs.per_agent_max_components:,} components, "
            f"sensing.sensing_range = {cfg.sensing.sensing_range:g} m; {share})"
        )
        fix = (
            "lower initial.n_agents, observer.per_agent_max_components, sensing.sensing_range "
            "or sensing.clutter_rate"
        )
    check_limit(
        total,
        cfg.memory_limit_gb,
        what,
        f"{fix}, or raise memory_limit_gb (None: no limit)",
    )
