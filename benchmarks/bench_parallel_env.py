"""Throughput of the PettingZoo ``parallel_env`` and of the decentralized RFS-MPC policy.

Rows:

* ``parallel_env`` at N = 10, 100, 1000 agents, every agent running its own GM-PHD filter
  (observer ``"per_agent"``), random actions. The configuration is the default one scaled to
  keep the density of ``RFSSwarm-v0`` and a sensing range giving about 30 neighbours per agent
  (all ``N - 1`` when ``N <= 31``): the same configurations as ``benchmarks/bench_env.py``
  (imported from it). Reported: env steps/s, agent-steps/s, and the share of the step spent in
  the simulator (``BatchSimulator.step`` of the env's batch of one, ``env.core.sim``: motion,
  births/deaths, sensing and the batched per-agent filters) versus the adapter (action checks,
  rewards, observation encoding, dicts). Also
  steps per CPU-second of this process (``time.process_time``; the kernels run serially by
  default, so on a shared machine this is what the code costs, independent of the other load).
* ``decentralized MPC`` at N = 100 (and optionally more): milliseconds per
  ``DecentralizedRFSMPCPolicy.predict`` (N MPC problems, one stacked L-BFGS-B call) and the
  steps/s of the closed loop (``predict`` + ``env.step``).

Usage: ``python benchmarks/bench_parallel_env.py [--seconds 3] [--sizes 10 100 1000]
[--mpc-sizes 100]``. Goals (issue 5): >= 100 steps/s at N = 100, >= 10 steps/s at N = 1000,
decentralized MPC for 100 agents <= 100 ms per step.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_env import neighbour_range, scaled_config

from rfs_swarm_env.control.decentralized import DecentralizedRFSMPCPolicy
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv


class _Timed:
    """Wraps the simulator's ``step`` to accumulate its wall-clock time."""

    def __init__(self, sim) -> None:
        self.sim, self.inner, self.total = sim, sim.step, 0.0
        sim.step = self

    def __call__(self, *a, **kw):
        t = time.perf_counter()
        try:
            return self.inner(*a, **kw)
        finally:
            self.total += time.perf_counter() - t


def make_env(n: int) -> tuple[RFSSwarmParallelEnv, float]:
    r, mean = neighbour_range(n)
    cfg = scaled_config(n, "per_agent", sensing_range=r)
    # episodes longer than any timed run; at N = 1000 a shorter one keeps the id pool (births
    # of the whole episode) within the default memory limit
    return RFSSwarmParallelEnv(cfg, max_cycles=10_000 if n <= 100 else 1_000), mean


def random_actions(env: RFSSwarmParallelEnv, rng: np.random.Generator) -> dict:
    u = rng.uniform(-1, 1, (len(env.agents), 2)).astype(np.float32)
    return dict(zip(env.agents, u, strict=True))


def bench_env(n: int, seconds: float) -> dict:
    env, neighbours = make_env(n)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(3):  # warm-up (numba compilation on first use)
        env.step(random_actions(env, rng))
    timer = _Timed(env.core.sim)  # the BatchSimulator that env.step drives
    steps, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds or steps < 5:
        env.step(random_actions(env, rng))
        steps += 1
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "n": n,
        "neighbours": neighbours,
        "alive": env.simulator.n_alive,
        "steps_per_s": steps / wall,
        "steps_per_cpu_s": steps / cpu,
        "sim_share": timer.total / wall,
    }


def bench_mpc(n: int, seconds: float) -> dict:
    env, neighbours = make_env(n)
    pol = DecentralizedRFSMPCPolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(3):  # warm-up
        act, _ = pol.predict({a: obs[a] for a in env.agents})
        obs, *_ = env.step(act)
    t_pred, c_pred, steps, iters, t0 = [], [], 0, [], time.perf_counter()
    while time.perf_counter() - t0 < seconds or steps < 5:
        t, c = time.perf_counter(), time.process_time()
        act, _ = pol.predict({a: obs[a] for a in env.agents})
        t_pred.append(time.perf_counter() - t)
        c_pred.append(time.process_time() - c)
        iters.append(pol.last_stats["iterations"])
        obs, *_ = env.step(act)
        steps += 1
    wall = time.perf_counter() - t0
    return {
        "n": n,
        "neighbours": neighbours,
        "alive": env.simulator.n_alive,
        "ms_predict": 1000 * float(np.median(t_pred)),
        "ms_predict_p90": 1000 * float(np.quantile(t_pred, 0.9)),
        "cpu_ms_predict": 1000 * float(np.mean(c_pred)),
        "iterations": float(np.median(iters)),
        "loop_steps_per_s": steps / wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--mpc-sizes", type=int, nargs="+", default=[100])
    args = parser.parse_args()
    goals = {100: ">= 100", 1000: ">= 10"}
    print(f"load average before the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print("| parallel_env, observer per_agent | neighbours | alive | steps/s | steps per CPU-s "
          "| agent-steps/s | in simulator | goal |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in args.sizes:
        r = bench_env(n, args.seconds)
        print(
            f"| N = {n} | {r['neighbours']:.1f} | {r['alive']} | {r['steps_per_s']:.1f} | "
            f"{r['steps_per_cpu_s']:.1f} | {r['steps_per_s'] * r['alive']:.0f} | "
            f"{100 * r['sim_share']:.0f} % | "
            f"{goals.get(n, '')} |",
            flush=True,
        )
    print()
    print("| decentralized RFS-MPC | neighbours | alive | ms / predict (median, p90) "
          "| CPU ms / predict (mean) | L-BFGS-B iterations | closed-loop steps/s "
          "| goal |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in args.mpc_sizes:
        r = bench_mpc(n, args.seconds)
        goal = "<= 100 ms" if n == 100 else ""
        print(
            f"| N = {n} ({r['alive']} problems, 1 optimiser call) | {r['neighbours']:.1f} | "
            f"{r['alive']} | {r['ms_predict']:.1f}, {r['ms_predict_p90']:.1f} | "
            f"{r['cpu_ms_predict']:.1f} | "
            f"{r['iterations']:.0f} | {r['loop_steps_per_s']:.1f} | {goal} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
