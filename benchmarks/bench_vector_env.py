"""Throughput of the native batched vector env against VMAS, SyncVectorEnv and one env (issue 12).

"Ours" is ``gym.make_vec(ID, num_envs=B, vectorization_mode="vector_entry_point")``, the
native ``RFSSwarmVectorEnv`` (one batch of ``B`` swarms of 100 agents, autoreset
``NEXT_STEP``), stepped with random actions from ``env.action_space.sample()`` (a few batches
drawn before the timed loop and cycled, so that sampling is not timed), after warm-up steps
that load the numba kernels. Every baseline is measured in the same run:

* VMAS ``dispersion`` with 100 agents (``benchmarks/vmas_anchor.py``; the ``bench`` extra),
* ``gym.make_vec(ID, num_envs=B, vectorization_mode="sync")``: a ``SyncVectorEnv`` over ``B``
  single ``RFSSwarmEnv`` (timed over a few steps: it is slow),
* one ``gym.make(ID)`` env;
* per-agent observers: the batched multi-agent env
  (``RFSSwarmMultiAgentVectorEnv(16)``, the PettingZoo task) against one PettingZoo
  ``rfs_swarm_env.parallel_env()``, in agent-steps/s.

Rates count sub-environment steps and alive agents:

    env-steps/s = B * (batched steps) / (wall seconds),
    agent-steps/s = env-steps/s * (mean of info["n_alive"] over the timed steps and envs)

(100 agents per env where ``info`` has no ``"n_alive"``; VMAS has no births or deaths). The
memory row runs in a fresh child process: the growth of its peak resident set size over
creating the env, ``reset`` and 50 steps, after a ``B = 1`` env has loaded the kernels (the peak
is reset through ``/proc/self/clear_refs`` on Linux and read as ``VmHWM``; elsewhere the growth
of ``resource.getrusage``'s maximum RSS, a lower bound). The scaling rows time ours without an
observer at several ``B`` (``--plot`` draws them, with the VMAS points, into
``docs/vector_env_scaling.png``).

One table is printed: setting, ours, baseline, ratio (ours / baseline), goal, met. A row is one
function decorated with ``@row(name)``; ``--rows`` picks rows by name. ``--no-native`` skips every
measurement of the native env (its cells say so) and still measures the baselines.

Usage: ``python benchmarks/bench_vector_env.py [--seconds 2] [--rows vmas sync central
per_agent memory scaling] [--scaling-sizes 1 16 256 1024 4096] [--vmas-sizes 1 1024]
[--torch-threads 2] [--no-native] [--plot [PATH]]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numba
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vmas_anchor
from step_timing import Timing

import rfs_swarm_env  # registers the ids; parallel_env
from rfs_swarm_env.utils.extras import require_extra

N_AGENTS = 100
"""Agents per env of the default configuration (the count used where ``info`` has none)."""
GROUND_TRUTH = "RFSSwarmGroundTruth-v0"
CENTRAL = "RFSSwarm-v0"
PLOT_PATH = Path(__file__).resolve().parents[1] / "docs" / "vector_env_scaling.png"
MEMORY_STEPS = 50


@dataclass(frozen=True)
class Row:
    """One line of the table (cells already formatted)."""

    setting: str
    ours: str
    baseline: str
    ratio: str = ""
    goal: str = ""
    met: str = ""

    def markdown(self) -> str:
        cells = (self.setting, self.ours, self.baseline, self.ratio, self.goal, self.met)
        return "| " + " | ".join(cells) + " |"


@dataclass
class Context:
    """The parsed arguments and the measurements shared by rows (each is taken once)."""

    args: argparse.Namespace
    native: bool
    cache: dict = field(default_factory=dict)

    def once(self, key: tuple, measure: Callable[[], object]) -> object:
        if key not in self.cache:
            self.cache[key] = measure()
        return self.cache[key]

    def ours(self, env_id: str, num_envs: int) -> Timing:
        return self.once(
            ("ours", env_id, num_envs),
            lambda: time_vector(make_native(env_id, num_envs), self.args.seconds),
        )

    def vmas(self, num_envs: int) -> vmas_anchor.VmasTiming | None:
        if not vmas_anchor.available():
            return None
        return self.once(
            ("vmas", num_envs),
            lambda: vmas_anchor.time_vmas(
                num_envs, N_AGENTS, self.args.seconds, threads=self.args.torch_threads
            ),
        )


ROWS: dict[str, Callable[[Context], list[Row]]] = {}
"""Row name -> the function measuring its rows, in table order."""


def row(name: str) -> Callable:
    """Register a row function under ``name`` (``--rows`` selects by it)."""

    def register(fn: Callable[[Context], list[Row]]) -> Callable[[Context], list[Row]]:
        ROWS[name] = fn
        return fn

    return register


# --- measurements ---------------------------------------------------------------------------


def native_available(env_id: str) -> bool:
    """Whether ``env_id`` has a native vector entry point (the ``RFSSwarmVectorEnv``)."""
    return getattr(gym.spec(env_id), "vector_entry_point", None) is not None


def make_native(env_id: str, num_envs: int) -> gym.vector.VectorEnv:
    """``gym.make_vec`` through the vector entry point; refuses a ``SyncVectorEnv`` fallback."""
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")
    if isinstance(env.unwrapped, gym.vector.SyncVectorEnv | gym.vector.AsyncVectorEnv):
        raise RuntimeError(f"{env_id}: make_vec built {type(env.unwrapped).__name__}")
    return env


def mean_alive(info: dict) -> float:
    """Mean of ``info["n_alive"]`` over the envs (``N_AGENTS`` without that key)."""
    n = info.get("n_alive")
    return float(np.mean(n)) if n is not None else float(N_AGENTS)


def time_vector(
    env: gym.vector.VectorEnv,
    seconds: float,
    *,
    warmup: int = 3,
    min_steps: int = 3,
    n_batches: int = 4,
    seed: int = 0,
) -> Timing:
    """Time ``env.step`` with pre-drawn random action batches; closes ``env``."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(n_batches)]
    for i in range(warmup):
        env.step(actions[i % n_batches])
    steps, alive, start = 0, 0.0, time.perf_counter()
    while steps < min_steps or time.perf_counter() - start < seconds:
        *_, info = env.step(actions[steps % n_batches])
        alive += mean_alive(info)
        steps += 1
    wall = time.perf_counter() - start
    env.close()
    return Timing(env.num_envs, steps, wall, alive / steps)


def time_single(env: gym.Env, seconds: float, *, warmup: int = 3, min_steps: int = 3) -> Timing:
    """Time ``env.step`` of one env (reset at episode ends, inside the timed loop); closes it."""
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(4)]
    for i in range(warmup):
        env.step(actions[i % 4])
    steps, alive, start = 0, 0.0, time.perf_counter()
    while steps < min_steps or time.perf_counter() - start < seconds:
        _, _, term, trunc, info = env.step(actions[steps % 4])
        alive += mean_alive(info)
        steps += 1
        if term or trunc:
            env.reset()
    wall = time.perf_counter() - start
    env.close()
    return Timing(1, steps, wall, alive / steps)


def _status_mib(key: str) -> float | None:
    """``VmRSS`` / ``VmHWM`` (peak RSS) of this process in MiB from ``/proc`` (Linux), or None."""
    try:
        with open("/proc/self/status") as f:
            fields = dict(line.split(":", 1) for line in f)
        return float(fields[key].split()[0]) / 1024  # kB
    except (OSError, KeyError, ValueError):
        return None


def _reset_peak_rss() -> bool:
    """Reset this process' peak RSS (``VmHWM``; Linux >= 4.0), True on success."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _status_mib("VmHWM") is not None
    except OSError:
        return False


def memory_child(env_id: str, num_envs: int, steps: int) -> dict:
    """In this (fresh) process: peak-RSS growth (MiB) over make_vec + reset + ``steps`` steps.

    A ``B = 1`` env first loads the numba kernels (outside the growth). With ``/proc`` the peak
    is reset there and the growth is ``VmHWM`` at the end minus ``VmRSS`` then; otherwise it is
    the growth of ``getrusage``'s maximum RSS, which misses a peak below the earlier maximum.
    """
    warm = make_native(env_id, 1)
    time_vector(warm, 0.0, warmup=1, min_steps=1)
    del warm
    exact = _reset_peak_rss()
    if exact:
        before = _status_mib("VmRSS")
    else:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    env = make_native(env_id, num_envs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(4)]
    for i in range(steps):
        env.step(actions[i % 4])
    max_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    peak = _status_mib("VmHWM") if exact else max_rss
    return {"growth_mib": peak - before, "max_rss_mib": max_rss, "peak_reset": exact}


def memory(env_id: str, num_envs: int, steps: int) -> dict:
    """Run :func:`memory_child` in a child Python process and return its result."""
    out = subprocess.run(
        [sys.executable, __file__, "--memory-child", env_id, str(num_envs), str(steps)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


# --- formatting -----------------------------------------------------------------------------


def fmt_rate(x: float, unit: str) -> str:
    if x >= 1e6:
        return f"{x / 1e6:,.2f} M {unit}"
    if x >= 1e4:
        return f"{x / 1e3:,.1f} k {unit}"
    return f"{x:,.1f} {unit}"


def ratio(a: float | None, b: float | None) -> str:
    return f"{a / b:,.1f}x" if a is not None and b else ""


def met(*checks: bool | None) -> str:
    return "" if any(c is None for c in checks) else ("yes" if all(checks) else "no")


def vmas_cell(v: vmas_anchor.VmasTiming | None, *, with_ms: bool = True) -> str:
    """The baseline cell of a VMAS measurement (``None``: VMAS is not installed)."""
    if v is None:
        return vmas_anchor.MISSING
    if with_ms:
        return rate_ms(v)
    return fmt_rate(v.agent_steps_per_s, "agent-steps/s")


def rate_ms(t: Timing) -> str:
    """``agent-steps/s (ms/step)`` of a measurement."""
    return f"{fmt_rate(t.agent_steps_per_s, 'agent-steps/s')} ({t.ms_per_step:,.2f} ms/step)"


def versus(
    setting: str,
    ours: float | None,
    base: float | None,
    unit: str,
    goal: str,
    *,
    factor: float,
    floor: float | None = None,
    skip: str | None = None,
    base_cell: str | None = None,
) -> list[Row]:
    """The row of ours against a baseline rate (``None``: not measured), in ``unit``.

    Met when ours >= ``factor`` x the baseline (and >= ``floor`` where given); ``skip`` is the
    cell of ours when it was not measured, ``base_cell`` the baseline's (default: its rate).
    """
    checks = [None if ours is None or base is None else ours >= factor * base]
    if floor is not None:
        checks.insert(0, None if ours is None else ours >= floor)
    return [
        Row(
            setting,
            skip or fmt_rate(ours, unit),
            fmt_rate(base, unit) if base_cell is None else base_cell,
            ratio(ours, base),
            goal,
            met(*checks),
        )
    ]


SKIPPED = "skipped (--no-native)"


def not_native(ctx: Context, env_id: str) -> str | None:
    """The cell text of ours when the native env is skipped or missing, else ``None``."""
    if not ctx.native:
        return SKIPPED
    if not native_available(env_id):
        return f"no native vector env registered for {env_id}"
    return None


# --- rows -----------------------------------------------------------------------------------


@row("vmas")
def row_vmas(ctx: Context) -> list[Row]:
    """No observer, B = 1024: ours vs VMAS dispersion (agent-steps/s)."""
    b = 1024
    skip = not_native(ctx, GROUND_TRUTH)
    ours = None if skip else ctx.ours(GROUND_TRUTH, b).agent_steps_per_s
    v = ctx.vmas(b)
    return versus(
        f"no observer, B={b} x {N_AGENTS} (vs VMAS dispersion, {N_AGENTS} agents, {b} envs)",
        ours,
        None if v is None else v.agent_steps_per_s,
        "agent-steps/s",
        ">= 5 M agent-steps/s and >= 50x VMAS",
        factor=50,
        floor=5e6,
        skip=skip,
        base_cell=vmas_cell(v, with_ms=False),
    )


@row("sync")
def row_sync(ctx: Context) -> list[Row]:
    """No observer, B = 1024: ours vs SyncVectorEnv over 1024 single envs (agent-steps/s)."""
    b = 1024
    skip = not_native(ctx, GROUND_TRUTH)
    ours = None if skip else ctx.ours(GROUND_TRUTH, b).agent_steps_per_s
    sync = gym.make_vec(GROUND_TRUTH, num_envs=b, vectorization_mode="sync")
    base = time_vector(sync, ctx.args.seconds, warmup=1).agent_steps_per_s
    return versus(
        f"no observer, B={b} x {N_AGENTS} (vs SyncVectorEnv of {b} single envs)",
        ours,
        base,
        "agent-steps/s",
        ">= 20x",
        factor=20,
        skip=skip,
    )


@row("central")
def row_central(ctx: Context) -> list[Row]:
    """Central GM-PHD observer, B = 256: ours vs one ``gym.make`` env (env-steps/s)."""
    b = 256
    skip = not_native(ctx, CENTRAL)
    ours = None if skip else ctx.ours(CENTRAL, b).env_steps_per_s
    base = time_single(gym.make(CENTRAL), ctx.args.seconds).env_steps_per_s
    return versus(
        f"central observer, B={b} x {N_AGENTS} (vs one {CENTRAL} env)",
        ours,
        base,
        "env-steps/s",
        ">= 2,000 env-steps/s and >= 2x single",
        factor=2,
        floor=2000,
        skip=skip,
    )


PER_AGENT_STEPS = (3, 40)
"""The per-agent row times steps 3 .. 42 after a reset in both envs: a filter's cost follows its
number of components, which is largest in the first steps (every measurement of the first scan
seeds a component), so both envs are timed over the same window of the episode."""


def time_multiagent(num_envs: int) -> Timing:
    """Agent-steps of the batched multi-agent env (per-agent filters) under random actions."""
    from rfs_swarm_env.envs.multiagent_vector import RFSSwarmMultiAgentVectorEnv

    warmup, n = PER_AGENT_STEPS
    env = RFSSwarmMultiAgentVectorEnv(num_envs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, env.action_space.shape) for _ in range(4)]
    for i in range(warmup):
        env.step(actions[i % 4])
    alive, start = 0.0, time.perf_counter()
    for i in range(n):
        *_, info = env.step(actions[i % 4])
        alive += float(np.mean(info["n_alive"]))
    return Timing(num_envs, n, time.perf_counter() - start, alive / n)


def time_parallel() -> Timing:
    """Agent-steps of one PettingZoo parallel env (per-agent filters) under random actions."""
    warmup, n = PER_AGENT_STEPS
    env = rfs_swarm_env.parallel_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(warmup):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    alive, start = 0.0, time.perf_counter()
    for _ in range(n):
        alive += len(env.agents)
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    return Timing(1, n, time.perf_counter() - start, alive / n)


@row("per_agent")
def row_per_agent(ctx: Context) -> list[Row]:
    """Per-agent observers, B = 16: the batched multi-agent env vs one PettingZoo env."""
    b = 16
    ours = None if not ctx.native else time_multiagent(b).agent_steps_per_s
    return versus(
        f"per-agent observers, B={b} x {N_AGENTS}, steps {PER_AGENT_STEPS[0]}-"
        f"{sum(PER_AGENT_STEPS) - 1} (vs one PettingZoo parallel env)",
        ours,
        time_parallel().agent_steps_per_s,
        "agent-steps/s",
        ">= 1.5x its agent-steps/s",
        factor=1.5,
        skip=None if ctx.native else SKIPPED,
    )


@row("memory")
def row_memory(ctx: Context) -> list[Row]:
    """No observer, B = 1024: peak-RSS growth over creating + reset + 50 steps (child process)."""
    b = 1024
    skip = not_native(ctx, GROUND_TRUTH)
    m = None if skip else memory(GROUND_TRUTH, b, MEMORY_STEPS)
    ours = skip or (
        f"{m['growth_mib']:,.0f} MiB peak-RSS growth"
        f"{'' if m['peak_reset'] else ' (getrusage: a lower bound)'}"
        f" (process max RSS {m['max_rss_mib']:,.0f} MiB)"
    )
    return [
        Row(
            f"memory, B={b} x {N_AGENTS}, no observer (create + reset + {MEMORY_STEPS} steps)",
            ours,
            "",
            "",
            "<= 1 GiB RSS",
            met(None if m is None else m["growth_mib"] <= 1024),
        )
    ]


@row("scaling")
def row_scaling(ctx: Context) -> list[Row]:
    """No observer, ours at each ``--scaling-sizes`` B; VMAS at the B of ``--vmas-sizes``."""
    skip = not_native(ctx, GROUND_TRUTH)
    rows = []
    for b in ctx.args.scaling_sizes:
        t = None if skip else ctx.ours(GROUND_TRUTH, b)
        wanted = b in ctx.args.vmas_sizes
        v = ctx.vmas(b) if wanted else None
        base = None if v is None else v.agent_steps_per_s
        rows.append(
            Row(
                f"scaling, no observer, B={b} x {N_AGENTS}",
                skip or rate_ms(t),
                vmas_cell(v) if wanted else "",
                ratio(None if t is None else t.agent_steps_per_s, base),
            )
        )
    return rows


# --- output ---------------------------------------------------------------------------------


def plot(ctx: Context, path: Path) -> None:
    """Agent-steps/s and ms per step against B (ours, and VMAS where measured)."""
    require_extra("plot", "bench_vector_env.py --plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours = sorted((k[2], t) for k, t in ctx.cache.items() if k[:2] == ("ours", GROUND_TRUTH))
    vmas = sorted((k[1], t) for k, t in ctx.cache.items() if k[0] == "vmas")
    if not ours:
        print(f"\n--plot: no native scaling measurement, {path} not written")
        return
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, attr, label in (
        (ax1, "agent_steps_per_s", "agent-steps/s"),
        (ax2, "ms_per_step", "ms per batched step"),
    ):
        ax.loglog([b for b, _ in ours], [getattr(t, attr) for _, t in ours], "o-", label="ours")
        if vmas:
            ax.loglog(
                [b for b, _ in vmas], [getattr(t, attr) for _, t in vmas], "s--", label="VMAS"
            )
        ax.set_xlabel("B (envs of 100 agents)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(f"{GROUND_TRUTH} (no observer), random actions")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"\nplot written to {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timing per measurement (s)")
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    parser.add_argument("--scaling-sizes", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    parser.add_argument("--vmas-sizes", type=int, nargs="+", default=[1, 1024])
    parser.add_argument("--torch-threads", type=int, default=2, help="torch.set_num_threads")
    parser.add_argument("--no-native", action="store_true", help="skip the native vector env")
    parser.add_argument("--plot", nargs="?", const=PLOT_PATH, type=Path, default=None)
    parser.add_argument("--memory-child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        env_id, b, steps = args.memory_child
        print(json.dumps(memory_child(env_id, int(b), int(steps))))
        return

    ctx = Context(args, native=not args.no_native)
    print(
        f"load average before the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; "
        f"numba threads {numba.get_num_threads()}; torch threads for VMAS "
        f"{args.torch_threads} (torch.set_num_threads); {args.seconds:g} s per measurement"
    )
    rows = []
    for name in args.rows:
        for r in ROWS[name](ctx):
            rows.append(r)
            print(r.markdown(), flush=True)
    print()
    print("| setting | ours | baseline | ratio | goal | met |")
    print("| --- | ---: | ---: | ---: | --- | --- |")
    print("\n".join(r.markdown() for r in rows))
    if args.plot is not None:
        plot(ctx, args.plot)


if __name__ == "__main__":
    main()
