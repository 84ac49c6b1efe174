"""Step time of ``RFSSwarmEnv`` against N in the *default arena*, printed as a Markdown table.

Unlike ``bench_env.py`` (density held constant), the arena, the initial blobs and the sensing
range keep their default sizes while ``N`` grows, so the density and the neighbours per agent
grow with ``N`` (about 94 / 187 / 374 at N = 500 / 1000 / 2000). For each observer mode
(``central``, ``per_agent``) and each N the script times the first ``env.step`` after
``reset`` and the mean of the following ``--steps`` steps (steady state), with random
actions, in wall time and in process CPU time (``time.process_time``: all threads, less
sensitive to other jobs on a shared machine), and reports the time the ``info`` diagnostics
took (``info["ospa"]`` and ``info["ospa_agents"]``) as a share of the steady step and the
1-minute load average after the row. Numba kernels are loaded and compiled
by a small warm-up env before any timed row. A mode stops at the first N whose steady step
exceeds ``--max-step`` seconds (the larger N are reported as skipped).

Usage: ``python benchmarks/bench_scaling.py [--sizes 1000 2000 4000 8000 10000]
[--modes central per_agent] [--steps 3] [--max-step 30]``
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np

from rfs_swarm_env.envs.gymnasium_env import RFSSwarmEnv
from rfs_swarm_env.swarm.config import SwarmConfig


def config(n: int, mode: str) -> SwarmConfig:
    """The default configuration with ``n`` agents and observer ``mode`` (default arena)."""
    return SwarmConfig().replace(n_agents=n, observer={"mode": mode})


def make_env(n: int, mode: str) -> RFSSwarmEnv:
    with warnings.catch_warnings():  # the neighbours-per-agent warning is expected here
        warnings.simplefilter("ignore", UserWarning)
        return RFSSwarmEnv(config(n, mode))


def time_row(n: int, mode: str, steps: int) -> tuple[float, float, float, float, float]:
    """(first step s, mean steady step s, diagnostics share of the steady step, first step
    CPU s, mean steady step CPU s)."""
    env = make_env(n, mode)
    sim = env.core  # the env's batch of one: its _diagnostics computes both OSPA values
    spent = [0.0]
    inner = sim._diagnostics

    def timed(*a, **k):
        t = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            spent[0] += time.perf_counter() - t

    sim._diagnostics = timed
    rng = np.random.default_rng(0)
    env.reset(seed=0)

    def act() -> np.ndarray:
        return rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)

    t0, c0 = time.perf_counter(), time.process_time()
    env.step(act())
    first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
    spent[0] = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step(act())
    steady = (time.perf_counter() - t0) / steps
    steady_cpu = (time.process_time() - c0) / steps
    return first, steady, spent[0] / steps / steady, first_cpu, steady_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 2000, 4000, 8000, 10000])
    parser.add_argument("--modes", nargs="+", default=["central", "per_agent"])
    parser.add_argument("--steps", type=int, default=3, help="timed steady-state steps per row")
    parser.add_argument("--max-step", type=float, default=30.0, help="stop a mode above this (s)")
    args = parser.parse_args()

    for mode in args.modes:  # warm-up: load / compile the numba kernels
        env = make_env(100, mode)
        env.reset(seed=0)
        for _ in range(2):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))

    rows = []
    for mode in args.modes:
        stop = False
        for n in args.sizes:
            if stop:
                rows.append(f"| {n} | {mode} | skipped | skipped | | | | | |")
                print(rows[-1], flush=True)
                continue
            first, steady, share, first_cpu, steady_cpu = time_row(n, mode, args.steps)
            rows.append(
                f"| {n} | {mode} | {first:.3f} | {steady:.3f} | {first / steady:.1f} "
                f"| {first_cpu:.3f} | {steady_cpu:.3f} | {100 * share:.1f} % "
                f"| {os.getloadavg()[0]:.1f} |"
            )
            print(rows[-1], flush=True)
            stop = steady > args.max_step
    print()
    print(
        "| N | observer | first step (s) | steady step (s) | first / steady | first step CPU (s) "
        "| steady step CPU (s) | diagnostics | load |"
    )
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
