"""One swarm of a :class:`~rfs_swarm_env.swarm.batch.BatchSimulator` seen as a single simulator.

:class:`SwarmView` exposes swarm ``b`` of a batch (the Gymnasium and PettingZoo envs' batch of
one: ``env.simulator``) with the attributes and queries of
:class:`~rfs_swarm_env.swarm.simulator.SwarmSimulator` that controllers, baselines, benchmarks
and the renderer read, with the same shapes and meaning: ``states (C, 4)``, ``alive (C,)``,
``groups (C,)``, ``alive_ids()``, ``n_alive``, ``time``, the unbatched mixtures
``targets``, ``group_truth``, ``group_estimate``, ``central_intensity``, the per-agent
posteriors ``agent_intensity`` (batch ``(C,)`` by id), ... Arrays are numpy views of row ``b``
of the batch's arrays (read them, do not write them: the batch owns its state), and every
query calls the batch's own method; the view holds no state and no rule of its own. Stepping
and resetting go through the env (or :attr:`SwarmView.batch`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.batch import BatchSimulator
from rfs_swarm_env.swarm.population import AliveQueries
from rfs_swarm_env.utils.attributes import ReadOnly

__all__ = ["SwarmView"]

_T = TypeVar("_T")


class _Row(ReadOnly[_T]):
    """Read-only attribute of a :class:`SwarmView`: row ``b`` of the batch's attribute of the
    same name (``view.batch.<name>[view.b]``: a view of an array's row, a mixture's element),
    converted by ``cast`` (``int``, ``float``, ``bool``) when given."""

    def __init__(self, doc: str, cast: Callable[[Any], _T] | None = None) -> None:
        super().__init__(doc)
        self.cast = cast

    def read(self, view: SwarmView) -> _T:
        row = getattr(view.batch, self.name)[view.b]
        return row if self.cast is None else self.cast(row)


class SwarmView(AliveQueries):
    """Swarm ``b`` of ``batch`` with the read-only interface of a ``SwarmSimulator``.

    Parameters
    ----------
    batch : BatchSimulator
    b : int
        The swarm (``0 <= b < batch.n_swarms``; default 0, the swarm of a batch of one).

    Attributes
    ----------
    batch : BatchSimulator
    b : int
    config : SwarmConfig
    capacity : int
        ``C = config.max_agents`` agent ids per episode.
    n_groups : int
        ``K``.
    """

    def __init__(self, batch: BatchSimulator, b: int = 0) -> None:
        if not isinstance(batch, BatchSimulator):
            raise TypeError(f"batch must be a BatchSimulator, got {type(batch).__name__}")
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)):
            raise TypeError(f"b must be an int, got {b!r}")
        if not 0 <= b < batch.n_swarms:
            raise ValueError(f"b = {b} is not a swarm of a batch of {batch.n_swarms}")
        self.batch = batch
        self.b = int(b)
        self.config = batch.config
        self.capacity = batch.capacity
        self.n_groups = batch.n_groups

    # ------------------------------------------------------------------ state (views of row b)
    states = _Row[np.ndarray](
        "``[p_x, p_y, v_x, v_y]`` per agent id, shape (C, 4) (m, m/s); dead / unborn rows are "
        "stale."
    )
    alive = _Row[np.ndarray]("Alive mask by id, bool (C,).")
    groups = _Row[np.ndarray]("Group of each id, int (C,) (-1: never born).")
    born_step = _Row[np.ndarray](
        "Step of birth per id, int (C,) (0: initial agents, -1: never born)."
    )
    death_step = _Row[np.ndarray]("Step of death per id, int (C,) (-1: not dead).")
    n_ids = _Row("Ids used so far (the next newborn gets ``n_ids``).", int)
    step_count = _Row("Steps since the reset.", int)
    time = _Row("Time since the reset, s.", float)
    births_dropped_total = _Row("Births dropped at the capacity since the reset.", int)
    targets = _Row[GaussianMixture](
        "The formation at the current time (T, 4), formation weights (unscaled)."
    )
    group_truth = _Row[GaussianMixture]("The true group mixture (K, 4) (weights = agent counts).")
    group_estimate = _Row[GaussianMixture](
        "The commander's group statistics (K, 4) (the central filter's, or the truth)."
    )
    group_radii = _Row[np.ndarray]("The steering law's join radii, shape (K,).")

    @property
    def gates_stragglers(self) -> bool:
        """As :attr:`SwarmSimulator.gates_stragglers`."""
        return self.batch.gates_stragglers

    @property
    def central_intensity(self) -> GaussianMixture | None:
        """The central filter's posterior (J, 4), or None without it."""
        central = self.batch.central
        return None if central is None else central.intensity[self.b]

    @property
    def agent_intensity(self) -> GaussianMixture | None:
        """The per-agent posteriors, batch (C,) by agent id (rows of dead or unborn ids have
        zero weight), or None without them."""
        agents = self.batch.agents
        if agents is None:
            return None
        lo = self.b * self.capacity
        return agents.intensity[lo : lo + self.capacity]

    # ------------------------------------------------------------------ queries
    is_reset = _Row("Whether the swarm has been reset (it exists).", bool)

    def require_reset(self, what: str) -> None:
        """``RuntimeError("call reset() before {what}")`` before the swarm's first reset."""
        if not self.is_reset:
            raise RuntimeError(f"call reset() before {what}")

    def agent_estimate(self, agent_id: int) -> GaussianMixture:
        """Agent ``agent_id``'s own GM-PHD intensity (unbatched, 4-D; zero-weight padded).

        Raises ``RuntimeError`` before the reset or without per-agent observers, ``KeyError``
        for an unknown id.
        """
        self.require_reset("agent_estimate()")
        intensity = self.agent_intensity
        if intensity is None:
            raise RuntimeError("per-agent observers are off (observer.mode)")
        if not 0 <= int(agent_id) < self.n_ids:
            raise KeyError(f"unknown agent id {agent_id}")
        return intensity[int(agent_id)]

    def reward_targets(self) -> GaussianMixture:
        """The formation at the current time with the weights the reward uses (T, 4)."""
        self.require_reset("reward_targets()")
        return self.batch.reward_targets()[self.b]

    def target_mass(self) -> Any:
        """The formation's total weight in ``"counts"`` mode (:func:`.reward.target_mass`)."""
        return self.batch.target_mass()[self.b]

    def commander_view(self) -> tuple[GaussianMixture, GaussianMixture, float]:
        """What the commander observes: (group statistics, reward-weighted targets, time s)."""
        self.require_reset("commander_view()")
        return self.group_estimate, self.reward_targets(), self.time
