"""Memory estimates from sizes, and the limit every configuration is checked against.

Nothing in this package allocates an array whose size is not bounded by a number computed
before the allocation: a :class:`~rfs_swarm_env.SwarmConfig` computes its working set
from its sizes at construction (:meth:`SwarmConfig.memory_estimate`, see
:func:`rfs_swarm_env.swarm.config.estimate_memory` for the formula) and raises
:class:`MemoryLimitError` (a ``ValueError``) naming the parameter that drives it when the
estimate exceeds ``SwarmConfig.memory_limit_gb`` (default :data:`DEFAULT_LIMIT_GB`);
:func:`rfs_swarm_env.gm.phd.extract` does the same for the estimates it would return.

The limit is an explicit choice, not a measurement of the machine: set ``memory_limit_gb`` to a
larger number (or ``None``: no limit) to run a configuration that really needs more.

Units: bytes; messages print decimal units (1 GB = 10^9 bytes).
"""

from __future__ import annotations

import math

__all__ = ["DEFAULT_LIMIT_GB", "MemoryLimitError", "check_limit", "format_bytes"]

DEFAULT_LIMIT_GB = 8.0
"""Default ``memory_limit_gb``: estimates above 8 GB are rejected unless the limit is raised."""


class MemoryLimitError(ValueError):
    """A memory estimate exceeds its limit (raised before anything is allocated)."""


def format_bytes(n: float) -> str:
    """``n`` bytes in decimal units with three significant digits: ``"19.2 GB"``."""
    n = float(n)
    if not math.isfinite(n):
        return f"{n} B"
    for unit, scale in (("EB", 1e18), ("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n / 1e3:.3g} kB" if n >= 1e3 else f"{n:.0f} B"


def check_limit(nbytes: float, limit_gb: float | None, what: str, fix: str) -> None:
    """Raise :class:`MemoryLimitError` if ``nbytes`` exceeds ``limit_gb`` GB (``None``: never).

    The message reads ``"{what} would need ~{estimate} (limit ...); {fix}"``.
    """
    if limit_gb is None or nbytes <= limit_gb * 1e9:
        return
    raise MemoryLimitError(
        f"{what} would need ~{format_bytes(nbytes)} (limit {format_bytes(limit_gb * 1e9)}); {fix}"
    )
