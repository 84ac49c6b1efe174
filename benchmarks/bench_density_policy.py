"""Time per step of the density-gradient policy, beside the decentralized RFS-MPC, same run.

The default PettingZoo env (``rfs_swarm_env.parallel_env()``: 100 agents, births, deaths,
noisy detection, clutter, every agent with its own GM-PHD observer), same seed, each policy
in its **own closed loop** (the decentralized MPC dead-reckons its beliefs under its own
controls, so timing it on another policy's trajectory would time a different, harder
problem): after ``--warmup`` untimed steps, the next ``--steps`` calls are timed.

* ``DensityGradientPolicy.predict``: every agent's gradient in one batched evaluation;
* ``DecentralizedRFSMPCPolicy.predict``: every agent's MPC, one stacked L-BFGS-B call.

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
    for name, default in {"--steps": 100, "--warmup": 40, "--n-agents": 100, "--seed": 0}.items():
        p.add_argument(name, type=int, default=default)
    args = p.parse_args(argv)
    rows: dict[str, list[tuple[float, float]]] = {}
    alive: dict[str, float] = {}
    for name, make in (("density", DensityGradientPolicy), ("mpc", DecentralizedRFSMPCPolicy)):
        env = parallel_env(n_agents=args.n_agents, max_cycles=args.warmup + args.steps + 1)
        pol = make(env)
        obs, _ = env.reset(seed=args.seed)
        pol.predict(obs)  # loads the compiled kernels (cached on disk)
        pol.reset()
        obs, _ = env.reset(seed=args.seed)
        for _ in range(args.warmup):
            obs, *_ = env.step(pol.predict(obs)[0])
        rows[name], n_alive = [], []
        for _ in range(args.steps):
            if not env.agents:
                break
            n_alive.append(len(env.agents))
            c, t = time.process_time(), time.perf_counter()
            act, _ = pol.predict(obs)
            rows[name].append((time.perf_counter() - t, time.process_time() - c))
            obs, *_ = env.step(act)
        alive[name] = float(np.mean(n_alive))
    table = report(rows, alive, args)
    print(table, flush=True)
    return table


def report(
    rows: dict[str, list[tuple[float, float]]], alive: dict[str, float], args: argparse.Namespace
) -> str:
    """The Markdown table of the timed ``(wall s, CPU s)`` per ``predict`` of each policy."""
    lines = [
        f"default parallel_env, {args.n_agents} initial agents, seed {args.seed}, each policy in "
        f"its own closed loop: {args.steps} timed steps after {args.warmup} warm-up steps",
        "",
        "| policy | agents alive (mean) | ms / predict (median, p90) | CPU ms / predict (mean) "
        "| goal |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, label, goal in (
        ("density", "DensityGradientPolicy (one batched gradient)", "<= 10 ms"),
        ("mpc", "DecentralizedRFSMPCPolicy (one stacked L-BFGS-B)", ""),
    ):
        wall = 1000 * np.array([r[0] for r in rows[name]])
        cpu = 1000 * np.array([r[1] for r in rows[name]])
        lines.append(
            f"| {label} | {alive[name]:.0f} | {np.median(wall):.2f}, "
            f"{np.percentile(wall, 90):.2f} | {cpu.mean():.2f} | {goal} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
