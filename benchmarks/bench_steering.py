"""Benchmark of RFS-MPC with covariance steering: time per control step.

Prints a Markdown table. The problem is the default ``RFSSwarm-v0``'s (K = 4 groups of 25
agents around ``(+-6, +-6)`` m with their position spread 1 m, 4 targets at ``(+-2, +-2)`` m,
the env's L2 + soft-min reward weights, ``dt = 0.1`` s), as ``RFSMPCPolicy`` sets it up from
the env. Rows:

* ``solve, cold``: one solve from the zero guess (median over ``--repeats``);
* ``receding horizon``: median time per step of a closed loop on the MPC's own model (each
  solve warm-started from the shifted previous one, the applied command propagated with
  :func:`rfs_swarm_env._kernels.mpc.steered_rollout`), over ``--steps`` steps;
* for comparison, the same with the mean-only command (accelerations only, the paper's
  controller) and with finite-difference gradients (what the paper's ``fminunc`` does), on the
  same compiled objective.

Usage: ``python benchmarks/bench_steering.py [--repeats 20] [--steps 60]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rfs_swarm_env._kernels import mpc as kern
from rfs_swarm_env.control.mpc import RFSMPC, MPCConfig
from rfs_swarm_env.control.policies import env_defaults
from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.swarm.config import SwarmConfig


def problem() -> tuple[GaussianMixture, GaussianMixture]:
    cfg = SwarmConfig()
    means = np.asarray(cfg.initial.means, dtype=np.float64)
    k = means.shape[0]
    covs = np.broadcast_to(np.diag([1.0, 1.0, 0.04, 0.04]), (k, 4, 4)).copy()
    f = GaussianMixture(np.full(k, 25.0), means, covs)
    t = np.array([[2.0, 2.0], [-2.0, 2.0], [-2.0, -2.0], [2.0, -2.0]])
    tm = np.column_stack([t, np.zeros((4, 2))])
    g = GaussianMixture(np.full(4, 25.0), tm, np.stack([np.diag([0.25, 0.25, 1.0, 1.0])] * 4))
    return f, g


def options(steer: bool, horizon: int, gradient: str = "analytic") -> MPCConfig:
    opts = env_defaults(SwarmConfig(), steering=steer)
    opts["horizon"] = horizon
    opts["gradient"] = gradient
    return MPCConfig(**opts)


def cold(cfg: MPCConfig, f: GaussianMixture, g: GaussianMixture, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        mpc = RFSMPC(cfg)
        t0 = time.perf_counter()
        mpc.solve(f, g)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def receding(cfg: MPCConfig, f: GaussianMixture, g: GaussianMixture, steps: int) -> float:
    mpc = RFSMPC(cfg)
    m, P = f.means.copy(), f.covs.copy()
    Qn = cfg.accel_noise_std**2 * (mpc.B @ mpc.B.T)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        res = mpc.solve(GaussianMixture(f.weights, m, P, validate=False), g)
        times.append(time.perf_counter() - t0)
        c = res.controls[:1]
        u = np.ascontiguousarray(c[..., :2])
        k = np.ascontiguousarray(c[..., 2:]) if c.shape[-1] == 4 else np.zeros_like(u)
        means, covs = kern.steered_rollout(u, k, m, P, mpc.A, mpc.B, Qn)
        m, P = means[1], covs[1]
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args()
    f, g = problem()
    for h in (1, 10):  # compile and warm up
        RFSMPC(options(True, h)).solve(f, g)
        RFSMPC(options(False, h)).solve(f, g)
    print("| command | H | gradient | solve, cold (ms) | receding horizon, per step (ms) |")
    print("| --- | ---: | --- | ---: | ---: |")
    for steer in (True, False):
        for h in (1, 10):
            for grad in ("analytic", "finite_difference"):
                cfg = options(steer, h, grad)
                reps = args.repeats if grad == "analytic" else max(3, args.repeats // 5)
                name = "mean + gains (steering)" if steer else "mean only"
                print(
                    f"| {name} | {h} | {grad} | {1e3 * cold(cfg, f, g, reps):.2f} | "
                    f"{1e3 * receding(cfg, f, g, args.steps):.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
