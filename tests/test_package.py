"""The package's public surface: exported names, registration, lazy heavy imports."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym

import rfs_swarm_env


def test_public_names_resolve() -> None:
    """Every exported class and function is the package's own, re-exported from its module."""
    import importlib

    assert len(set(rfs_swarm_env.__all__)) == len(rfs_swarm_env.__all__)
    for name in rfs_swarm_env.__all__:
        obj = getattr(rfs_swarm_env, name)
        if callable(obj):
            module = importlib.import_module(obj.__module__)
            assert obj.__module__.startswith("rfs_swarm_env."), (name, obj.__module__)
            assert getattr(module, obj.__name__) is obj, name
    assert rfs_swarm_env.PHDFilter is importlib.import_module("rfs_swarm_env.gm.phd").PHDFilter
    assert set(rfs_swarm_env.DIVERGENCES) == {"l2", "cauchy_schwarz", "l2_quadratic", "l2_softmin"}


def test_import_registers_every_variant() -> None:
    ids = {k for k in gym.registry if k.startswith("RFSSwarm")}
    assert {"RFSSwarm-v0", "RFSSwarmGroundTruth-v0", "RFSSwarmPaperCase2-v0"} <= ids


def test_import_is_light() -> None:
    """Importing the package loads neither pygame, torch, stable-baselines3 nor moviepy."""
    code = (
        "import sys, rfs_swarm_env\n"
        "print(sorted(m for m in ('pygame', 'torch', 'stable_baselines3', 'moviepy') "
        "if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
