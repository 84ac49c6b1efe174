"""rfs_swarm_env: swarm density control via Random Finite Set theory.

Doerr & Linares, "Control of Large Swarms via Random Finite Set Theory", ACC 2018.

The package reads as the pipeline (``CONTRIBUTING.md`` has the layer diagram)::

    _kernels  ->  gm  ->  swarm  ->  render  ->  envs, control  ->  experiments, cli
                  (utils: memory limits, validation, optional extras; used by every layer)

No attribute of the package shadows one of its modules: ``rfs_swarm_env.divergence`` is the
function, and its module is :mod:`rfs_swarm_env.gm.divergence`; ``rfs_swarm_env.parallel_env``
is the PettingZoo factory, and the module is :mod:`rfs_swarm_env.envs.pettingzoo_env`.
"""

from rfs_swarm_env.control.decentralized import DecentralizedRFSMPCPolicy
from rfs_swarm_env.control.density_policy import DensityGradientPolicy
from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig
from rfs_swarm_env.control.policies import RFSMPCPolicy
from rfs_swarm_env.envs import rfs_swarm_v0  # PettingZoo module; registers with pettingzoo
from rfs_swarm_env.envs.agent_observation import AgentObservationLayout
from rfs_swarm_env.envs.gymnasium_env import RFSSwarmEnv
from rfs_swarm_env.envs.observation import ObservationLayout
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv
from rfs_swarm_env.envs.registration import register_envs
from rfs_swarm_env.envs.rfs_swarm_v0 import parallel_env
from rfs_swarm_env.envs.vector_env import RFSSwarmVectorEnv
from rfs_swarm_env.gm.divergence import (
    DIVERGENCES,
    Gradient,
    cauchy_schwarz,
    divergence,
    inner_product,
    l2,
    l2_quadratic,
    l2_softmin,
)
from rfs_swarm_env.gm.metrics import gospa, ospa
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.gm.phd import PHDFilter, PHDModel
from rfs_swarm_env.render.renderer import SwarmRenderer  # pygame: lazily
from rfs_swarm_env.render.scene import Scene
from rfs_swarm_env.render.video import VideoWriter
from rfs_swarm_env.swarm.batch import BatchSimulator
from rfs_swarm_env.swarm.config import PRESETS, SwarmConfig, make_config
from rfs_swarm_env.swarm.formation import Formation
from rfs_swarm_env.swarm.simulator import SwarmSimulator
from rfs_swarm_env.utils.memory import MemoryLimitError

register_envs()

__version__ = "0.1.0"


__all__ = [
    "DIVERGENCES",
    "PRESETS",
    "RFSMPC",
    "AgentObservationLayout",
    "BatchSimulator",
    "DecentralizedRFSMPCPolicy",
    "DensityGradientPolicy",
    "Formation",
    "GaussianMixture",
    "Gradient",
    "MPCConfig",
    "MemoryLimitError",
    "ObservationLayout",
    "PHDFilter",
    "PHDModel",
    "RFSMPCPolicy",
    "RFSSwarmEnv",
    "RFSSwarmParallelEnv",
    "RFSSwarmVectorEnv",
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
    "rfs_swarm_v0",
]
