"""The anchor of ``bench_vector_env.py``: VMAS ``dispersion`` stepped with random actions.

VMAS (the Vectorized Multi-Agent Simulator, ``pip install vmas``, in the ``bench`` extra) steps
``num_envs`` copies of a scenario as one batch of torch tensors. ``dispersion`` with ``n_agents``
agents (and as many food landmarks) is the closest VMAS scenario to a swarm without an observer:
point agents with double-integrator dynamics, no collisions, one 2-d force each. An agent's
observation holds every food's relative position, so one batched step costs ``O(n_agents^2)``
tensor operations, each over the ``num_envs`` copies.

Random actions are uniform in each agent's action box (``Environment.get_random_actions``, a list
of ``n_agents`` tensors of shape ``(num_envs, 2)``); a few batches are drawn before the timed
loop and cycled, so that drawing them is not timed. The environments are never reset (infinite
horizon, ``max_steps=None``; an episode ends only once every food is eaten, which random actions
do not reach in a timed run). Rates count sub-environment steps:

    env-steps/s = num_envs * (batched steps) / (wall seconds),
    agent-steps/s = n_agents * env-steps/s.

torch runs on the CPU with ``torch.set_num_threads(threads)`` set explicitly (2 by default, the
cores of the benchmark machine).

Usage: ``python benchmarks/vmas_anchor.py [--sizes 1 1024] [--agents 100] [--seconds 3]
[--threads 2]`` prints the anchor alone as a Markdown table.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from dataclasses import dataclass

from step_timing import Timing

MISSING = "VMAS not installed (pip install rfs-swarm-env[bench])"
"""The cell text of a VMAS measurement when ``vmas`` (or ``torch``) cannot be imported."""

SCENARIO = "dispersion"


@dataclass(frozen=True)
class VmasTiming(Timing):
    """One VMAS measurement (rates over the timed loop, warm-up excluded); ``alive`` is the
    scenario's ``n_agents`` (VMAS has no births or deaths)."""

    threads: int  # torch intra-op threads

    @property
    def n_agents(self) -> int:
        """Agents per env."""
        return int(self.alive)


def available() -> bool:
    """Whether ``vmas`` and ``torch`` can be imported (without importing them)."""
    try:
        return all(importlib.util.find_spec(m) is not None for m in ("vmas", "torch"))
    except ValueError:  # a module set to None in sys.modules (import blocked)
        return False


def time_vmas(
    num_envs: int,
    n_agents: int = 100,
    seconds: float = 3.0,
    *,
    threads: int = 2,
    warmup: int = 2,
    min_steps: int = 3,
    n_batches: int = 4,
    seed: int = 0,
) -> VmasTiming:
    """Time ``env.step`` of VMAS ``dispersion`` with ``num_envs`` copies of ``n_agents`` agents.

    Steps ``warmup`` times untimed, then at least ``min_steps`` times and for at least
    ``seconds`` wall seconds, cycling ``n_batches`` pre-drawn random action batches.
    Raises ``ImportError`` if VMAS is not installed (check :func:`available` first).
    """
    import torch
    import vmas

    torch.set_num_threads(threads)
    env = vmas.make_env(
        SCENARIO,
        num_envs=num_envs,
        device="cpu",
        continuous_actions=True,
        max_steps=None,
        seed=seed,
        n_agents=n_agents,
    )
    env.reset()
    actions = [env.get_random_actions() for _ in range(n_batches)]
    for i in range(warmup):
        env.step(actions[i % n_batches])
    steps, start = 0, time.perf_counter()
    while steps < min_steps or time.perf_counter() - start < seconds:
        env.step(actions[steps % n_batches])
        steps += 1
    wall = time.perf_counter() - start
    return VmasTiming(num_envs, steps, wall, float(n_agents), threads=torch.get_num_threads())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 1024], help="num_envs")
    parser.add_argument("--agents", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=3.0, help="timing per size (s)")
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    args = parser.parse_args()
    if not available():
        print(MISSING)
        return
    print(f"VMAS {SCENARIO}, {args.agents} agents, CPU, torch threads = {args.threads}")
    print("| num_envs | batched steps timed | ms / batched step | env-steps/s | agent-steps/s |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for b in args.sizes:
        t = time_vmas(b, args.agents, args.seconds, threads=args.threads)
        print(
            f"| {b} | {t.steps} | {t.ms_per_step:,.1f} | {t.env_steps_per_s:,.1f} "
            f"| {t.agent_steps_per_s:,.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
