"""Time per step of the density-gradient policy, beside the decentralized RFS-MPC, same run.

The default PettingZoo env (``rfs_swarm_env.parallel_env()``: 100 agents, births, deaths,
noisy detection, clutter, every agent with its own GM-PHD observer) is driven by
:class:`rfs_swarm_env.DensityGradientPolicy` for ``--warmup`` steps (so that the agents have
neighbours, some of them formed on the targets); then, on each of the next ``--steps`` steps,
both policies are timed on the **same** observations (the env is stepped with the density
policy's actions):

* ``DensityGradientPolicy.predict``: every agent's gradient in one batched evaluation;
* ``DecentralizedRFSMPCPolicy.predict``: every agent's MPC, one stacked L-BFGS-B call (its
  beliefs are updated every step, as in closed loop).

Reported: wall-clock ms per ``predict`` (median, p90) and CPU ms (``time.process_time``,
mean), with the number of agents. Goal (issue 10): <= 10 ms per step for 100 agents.

Usage: ``python benchmarks/bench_density_policy.py [--steps 100] [--warmup 40]
[--n-agents 100] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rfs_swarm_env import DecentralizedRFSMPCPolicy, DensityGradientPolicy, parallel_env


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--warmup", type=int, default=40)
    p.add_argument("--n-agents", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    env = parallel_env(n_agents=args.n_agents, max_cycles=args.warmup + args.steps + 1)
    density = DensityGradientPolicy(env)
    mpc = DecentralizedRFSMPCPolicy(env)
    obs, _ = env.reset(seed=args.seed)
    # compile / warm both (numba caches are on disk, the first call still loads them)
    density.predict(obs)
    mpc.predict(obs)
    for _ in range(args.warmup):
        act, _ = density.predict(obs)
        mpc.predict(obs)  # keep its beliefs current
        obs, *_ = env.step(act)
    rows: dict[str, list[tuple[float, float]]] = {"density": [], "mpc": []}
    alive = []
    for _ in range(args.steps):
        if not env.agents:
            break
        alive.append(len(env.agents))
        for name, pol in (("mpc", mpc), ("density", density)):
            c, t = time.process_time(), time.perf_counter()
            act, _ = pol.predict(obs)
            rows[name].append((time.perf_counter() - t, time.process_time() - c))
        obs, *_ = env.step(act)  # the density policy's actions
    n = float(np.mean(alive))
    lines = [
        f"default parallel_env, {args.n_agents} initial agents ({n:.0f} alive on average), "
        f"{len(alive)} timed steps after {args.warmup} warm-up steps, same observations",
        "",
        "| policy | ms / predict (median, p90) | CPU ms / predict (mean) | goal |",
        "| --- | --- | --- | --- |",
    ]
    for name, label, goal in (
        ("density", "DensityGradientPolicy (one batched gradient)", "<= 10 ms"),
        ("mpc", "DecentralizedRFSMPCPolicy (one stacked L-BFGS-B)", ""),
    ):
        wall = 1000 * np.array([r[0] for r in rows[name]])
        cpu = 1000 * np.array([r[1] for r in rows[name]])
        lines.append(
            f"| {label} | {np.median(wall):.2f}, {np.percentile(wall, 90):.2f} | "
            f"{cpu.mean():.2f} | {goal} |"
        )
    table = "\n".join(lines)
    print(table, flush=True)
    return table


if __name__ == "__main__":
    main()
