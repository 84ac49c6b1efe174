"""Numba kernels: linear algebra, pair overlaps, the fused GM-PHD scan, divergence terms, MPC.

Importing the subpackage installs the kernel cache's locator (:mod:`.cache`) before any kernel
is compiled or loaded.
"""

from rfs_swarm_env._kernels import cache as _cache

_cache.install()
