"""Gymnasium registration of ``RFSSwarm-v0`` and its variants.

:func:`register_envs` is called by ``import rfs_swarm_env``, so ``gymnasium.make("RFSSwarm-v0")``
works after the import, and ``gymnasium.make("rfs_swarm_env:RFSSwarm-v0")`` works without it
(gymnasium imports the module named before the colon). It is idempotent. Gymnasium 1.x loads no
plugins, so a bare ``gymnasium.make("RFSSwarm-v0")`` without either fails.

``gymnasium.make_vec(env_id, num_envs=B)`` gives the native batched vector env
(:class:`~rfs_swarm_env.envs.vector_env.RFSSwarmVectorEnv`) for every id
(``vectorization_mode="sync"``: Gymnasium's ``SyncVectorEnv`` over single envs).

The "steps" column is each preset's ``max_steps``: the env truncates itself after
``config.max_steps`` steps (no ``TimeLimit`` is registered), so ``gymnasium.make("RFSSwarm-v0",
max_steps=50)`` runs 50-step episodes.

================================  ===================================================  =========
id                                configuration (kwargs of ``RFSSwarmEnv``)             steps
================================  ===================================================  =========
``RFSSwarm-v0``                   default: 100 agents, 4 groups, births 0.2/step,       200
                                  survival 0.998/step, global sensor p_d 0.95 (0.1 m,
                                  5 clutter/scan), central GM-PHD, 4 targets (+-2, +-2)
``RFSSwarmPerAgent-v0``           default with a GM-PHD filter per agent (range 2.5 m)  200
``RFSSwarmGroundTruth-v0``        default without observer (the commander sees truth)   200
``RFSSwarmMeanOnly-v0``           default with the paper's mean-only command (K, 2)     200
``RFSSwarmNoBirthDeath-v0``       default without births and deaths                     200
``RFSSwarmRing-v0``               six targets on a ring of radius 4 m                   200
``RFSSwarmRotating-v0``           square formation rotating at 0.2 rad/s                200
``RFSSwarmLarge-v0``              1000 agents, births 2/step, arena [-20, 20]^2 m       200
``RFSSwarmPaperCase1-v0``         paper Case 1: L2 only, start (+-3, +-3)               50
``RFSSwarmPaperCase1Close-v0``    paper Case 1: L2 only, start (+-1.5, +-1.5)           50
``RFSSwarmPaperCase2-v0``         paper Case 2: L2 + quadratic, 4 targets (+-1, +-1)    50
``RFSSwarmPaperCase3-v0``         paper Case 3: L2 + quadratic, 3 targets               50
``RFSSwarmPaperCase4-v0``         paper Case 4: L2 + quadratic, 4 corners + centre      50
================================  ===================================================  =========

The paper cases use the authors' parameters (``docs/MATH.md`` §7): dt = 0.008 s, 50 steps,
400 agents from ``N(m_k, 0.5 I)``, initial velocities ``(+-2, +-2)`` m/s away from the origin,
cost ``600 (<f,f> - 2<f,g>) (+ quadratic term) + 8e-7 |u|^2`` with unit weights and 0.25 I
position covariances, no births, deaths, or sensing noise (observer ``"none"``).
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

ENTRY_POINT = "rfs_swarm_env.envs.gymnasium_env:RFSSwarmEnv"
VECTOR_ENTRY_POINT = "rfs_swarm_env.envs.vector_env:RFSSwarmVectorEnv"

ENV_IDS: dict[str, str] = {
    "RFSSwarm-v0": "default",
    "RFSSwarmPerAgent-v0": "per_agent",
    "RFSSwarmGroundTruth-v0": "ground_truth",
    "RFSSwarmMeanOnly-v0": "mean_only",
    "RFSSwarmNoBirthDeath-v0": "no_birth_death",
    "RFSSwarmRing-v0": "ring",
    "RFSSwarmRotating-v0": "rotating",
    "RFSSwarmLarge-v0": "large_swarm",
    "RFSSwarmPaperCase1-v0": "paper_case1",
    "RFSSwarmPaperCase1Close-v0": "paper_case1_close",
    "RFSSwarmPaperCase2-v0": "paper_case2",
    "RFSSwarmPaperCase3-v0": "paper_case3",
    "RFSSwarmPaperCase4-v0": "paper_case4",
}
"""Registered environment ids and the preset (``rfs_swarm_env.swarm.config.PRESETS``) of each."""


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` with gymnasium (idempotent), each with the native
    vector env as ``vector_entry_point``: ``gymnasium.make_vec(env_id, num_envs=B)`` returns
    :class:`~rfs_swarm_env.envs.vector_env.RFSSwarmVectorEnv`."""
    for env_id, preset in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            # no TimeLimit: the env truncates itself after config.max_steps, so that a
            # ``max_steps`` override is the episode length (a registered limit would not follow)
            max_episode_steps=None,
            kwargs={"preset": preset},
        )
