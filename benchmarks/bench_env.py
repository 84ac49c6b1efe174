"""Throughput of ``RFSSwarmEnv`` per observer mode and swarm size, printed as a Markdown table.

For each ``N`` in {10, 100, 1000} and observer in {none, central, per_agent} the default
configuration is scaled so that the swarm's density stays constant (arena side, initial spread
(3 m at N = 100, overlapping groups), formation size and birth rate scale with
``sqrt(N / 100)`` / ``N / 100``); the
per-agent sensing range is chosen so that an agent has about 30 neighbours on average (all
``N - 1`` others when ``N <= 31``). Each row times ``env.step`` with random actions (after a
warm-up that includes numba compilation) and reports env steps/s (wall clock, and per second
of process CPU time, which is what an idle core gives) and agent-steps/s (``steps/s * N``).
Peak memory at N = 1000: Python allocations traced by ``tracemalloc`` during
reset + 5 steps, and the process' maximum resident set size.

Usage: ``python benchmarks/bench_env.py [--seconds 2.0] [--sizes 10 100 1000]``
"""

from __future__ import annotations

import argparse
import math
import resource
import time
import tracemalloc

import numpy as np
from scipy.spatial import cKDTree

from rfs_swarm_env.envs.gymnasium_env import RFSSwarmEnv
from rfs_swarm_env.swarm.config import SwarmConfig

MODES = ("none", "central", "per_agent")


def scaled_config(n: int, mode: str, sensing_range: float | None = None) -> SwarmConfig:
    """The default configuration at ``n`` agents and the default density."""
    base = SwarmConfig()
    s = math.sqrt(n / 100.0)
    a = base.dynamics.arena
    return base.replace(
        n_agents=n,
        dynamics={"arena": tuple(v * s for v in a)},
        initial={
            "means": tuple((m[0] * s, m[1] * s, 0.0, 0.0) for m in base.initial.means),
            "position_std": 3.0 * s,  # overlapping groups: a well-mixed swarm
        },
        birth={
            "rate": base.birth.rate * n / 100.0,
            "means": tuple((m[0] * s, m[1] * s) for m in base.birth.means),
        },
        formation={"scale": base.formation.scale * s},
        sensing={"sensing_range": sensing_range or base.sensing.sensing_range},
        observer={"mode": mode, "max_components": max(base.observer.max_components, 2 * n)},
    )


def neighbour_range(n: int, target: float = 30.0) -> tuple[float, float]:
    """Sensing range giving ``target`` neighbours on average at reset; returns (range, mean)."""
    env = RFSSwarmEnv(scaled_config(n, "none"))
    env.reset(seed=0)
    p = env.simulator.positions()
    tree = cKDTree(p)
    goal = min(target, n - 1)

    def mean_neighbours(r: float) -> float:
        return float(np.mean([len(x) - 1 for x in tree.query_ball_point(p, r)]))

    lo, hi = 1e-3, 4.0 * max(np.ptp(p[:, 0]), np.ptp(p[:, 1]))
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if mean_neighbours(mid) < goal:
            lo = mid
        else:
            hi = mid
    return hi, mean_neighbours(hi)


def time_env(env: RFSSwarmEnv, seconds: float, min_steps: int = 5) -> tuple[float, float]:
    """Env steps per second over about ``seconds`` of stepping: (wall clock, process CPU time).

    The simulator is single-threaded, so steps per CPU second is what an otherwise idle core
    delivers; on a shared machine the wall-clock rate is lower.
    """
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(3):  # warm-up, compiles numba kernels on first use
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    steps, start, cpu = 0, time.perf_counter(), time.process_time()
    while steps < min_steps or time.perf_counter() - start < seconds:
        _, _, term, trunc, _ = env.step(
            rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        )
        steps += 1
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def peak_memory(cfg: SwarmConfig) -> float:
    """Peak traced Python allocations (MiB) over reset + 5 steps."""
    env = RFSSwarmEnv(cfg)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    tracemalloc.start()
    env.reset(seed=1)
    for _ in range(5):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timing per row (s)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    args = parser.parse_args()

    rows = []
    for n in args.sizes:
        r, nb = neighbour_range(n)
        for mode in args.modes:
            cfg = scaled_config(n, mode, r if mode == "per_agent" else None)
            sps, cps = time_env(RFSSwarmEnv(cfg), args.seconds)
            mem = f"{peak_memory(cfg):.1f}" if n == 1000 else ""
            nbs = f"{nb:.1f} (r = {r:.2f} m)" if mode == "per_agent" else ""
            rows.append(
                f"| {n} | {mode} | {sps:,.1f} | {cps:,.1f} | {sps * n:,.0f} | {nbs} | {mem} |"
            )
            print(rows[-1], flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print()
    print(
        "| N | observer | env steps/s (wall) | env steps/s (per CPU s) | agent-steps/s (wall) "
        "| neighbours | peak traced MiB |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))
    print(f"\nProcess max RSS: {rss:.0f} MiB (numpy, numba, gymnasium and all rows included).")


if __name__ == "__main__":
    main()
