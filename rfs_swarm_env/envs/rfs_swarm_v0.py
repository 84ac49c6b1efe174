"""PettingZoo module of the decentralized swarm env (the ``<name>_v<N>`` pattern).

* :func:`parallel_env`: the native :class:`~rfs_swarm_env.RFSSwarmParallelEnv`.
* :func:`raw_env`: its AEC form (``pettingzoo.utils.parallel_to_aec``, no further wrappers).
* :func:`env`: the AEC form with the usual wrappers for a continuous (``Box``) action space:
  ``ClipOutOfBoundsWrapper`` (clips with a warning) and ``OrderEnforcingWrapper``.

All three take ``max_cycles`` (episode length in steps; default ``config.max_steps``, 200 for the
default preset; ``max_steps=...`` is the same setting, and giving both with different values
raises),
``render_mode`` (``None``, ``"human"``, ``"rgb_array"``) and every keyword of
:class:`~rfs_swarm_env.RFSSwarmParallelEnv`.

PettingZoo 1.27 has a registry (``pettingzoo.register`` / ``pettingzoo.make``): importing this
module (``import rfs_swarm_env`` does) registers :data:`ENV_ID` in both the ``"parallel"`` and
the ``"aec"`` registries, after which ``pettingzoo.make("parallel",
"rfs_swarm_env/rfs_swarm-v0", n_agents=50)`` and ``pettingzoo.make("aec", ...)`` work.
PettingZoo has no import-free form: without the import the id is unknown.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv

__all__ = ["ENV_ID", "env", "parallel_env", "raw_env", "register"]

ENV_ID = "rfs_swarm_env/rfs_swarm-v0"
"""Id in PettingZoo's registries."""


def parallel_env(
    max_cycles: int | None = None, render_mode: str | None = None, **kwargs: Any
) -> RFSSwarmParallelEnv:
    """The native ``ParallelEnv`` (see :class:`RFSSwarmParallelEnv` for the keywords)."""
    return RFSSwarmParallelEnv(max_cycles=max_cycles, render_mode=render_mode, **kwargs)


def raw_env(max_cycles: int | None = None, render_mode: str | None = None, **kwargs: Any) -> AECEnv:
    """The AEC form of :func:`parallel_env` (``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(max_cycles=max_cycles, render_mode=render_mode, **kwargs))


def env(max_cycles: int | None = None, render_mode: str | None = None, **kwargs: Any) -> AECEnv:
    """The AEC form with ``ClipOutOfBoundsWrapper`` and ``OrderEnforcingWrapper``."""
    aec = raw_env(max_cycles=max_cycles, render_mode=render_mode, **kwargs)
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)


def register() -> None:
    """Register :data:`ENV_ID` with ``pettingzoo.register`` (``"parallel"`` and ``"aec"``).

    Idempotent.
    """
    import pettingzoo

    if ENV_ID not in pettingzoo.parallel_registry:
        # no registered max_cycles: it would override a preset's or a ``max_steps`` episode length
        pettingzoo.register("parallel", ENV_ID, f"{__name__}:parallel_env")
    if ENV_ID not in pettingzoo.aec_registry:
        pettingzoo.register("aec", ENV_ID, f"{__name__}:env")


register()
