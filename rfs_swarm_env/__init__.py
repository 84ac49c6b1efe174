"""rfs_swarm_env: swarm density control via Random Finite Set theory.

Doerr & Linares, "Control of Large Swarms via Random Finite Set Theory", ACC 2018.
"""

from rfs_swarm_env.config import PRESETS, SwarmConfig, make_config
from rfs_swarm_env.decentralized import DecentralizedRFSMPCPolicy
from rfs_swarm_env.density_policy import DensityGradientPolicy
from rfs_swarm_env.divergence import (
    DIVERGENCES,
    Gradient,
    cauchy_schwarz,
    divergence,
    inner_product,
    l2,
    l2_quadratic,
    l2_softmin,
)
from rfs_swarm_env.env import RFSSwarmEnv
from rfs_swarm_env.metrics import gospa, ospa
from rfs_swarm_env.mixture import GaussianMixture
from rfs_swarm_env.mpc import RFSMPC, MPCConfig, RFSMPCPolicy
from rfs_swarm_env.phd import PHDFilter, PHDModel
from rfs_swarm_env.registration import register_envs
from rfs_swarm_env.rendering import Scene, SwarmRenderer, VideoWriter  # pygame imported lazily

# PettingZoo env; also registers it with pettingzoo.register. Bound after the submodule
# rfs_swarm_env.parallel_env is imported, so the package attribute is the factory function
# (about 15 ms on top of the gymnasium imports above).
from rfs_swarm_env.rfs_swarm_v0 import parallel_env
from rfs_swarm_env.simulator import SwarmSimulator

register_envs()

__version__ = "0.1.0"


__all__ = [
    "DIVERGENCES",
    "PRESETS",
    "RFSMPC",
    "DecentralizedRFSMPCPolicy",
    "DensityGradientPolicy",
    "GaussianMixture",
    "Gradient",
    "MPCConfig",
    "PHDFilter",
    "PHDModel",
    "RFSMPCPolicy",
    "RFSSwarmEnv",
    "Scene",
    "SwarmConfig",
    "SwarmRenderer",
    "SwarmSimulator",
    "VideoWriter",
    "__version__",
    "cauchy_schwarz",
    "divergence",
    "gospa",
    "inner_product",
    "l2",
    "l2_quadratic",
    "l2_softmin",
    "make_config",
    "ospa",
    "parallel_env",
    "register_envs",
]
