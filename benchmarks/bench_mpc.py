"""Benchmark of RFS-MPC: solve time per step, analytic adjoint gradient vs finite differences.

Prints a Markdown table. For each number of components K and horizon H, the same problem
(the paper's weights: L2 + quadratic, cost scale 600, R = 8e-7 I, positions only, covariance
0.25 I) is solved from a zero initial guess by

* L-BFGS-B with the exact whole-horizon gradient (one adjoint pass): the default;
* BFGS with the exact gradient (the same algorithm as the next one);
* BFGS with forward-difference gradients (what the paper's fminunc does), on the *same*
  compiled objective, so ``FD / BFGS-analytic`` measures the gradient method only.

A non-convex objective (L2 repulsion hills): solvers may stop in different local minima, so
the objective each reached is printed. The warm-started column is the receding-horizon use:
median time per step over a short closed loop, each solve started from the shifted previous
solution; the capped variant stops each solve after ``--cap`` iterations (real-time
iteration: the warm start carries the unfinished work to the next step), and its realised
closed-loop cost ``sum_k r|u_k|^2 + D(f_{k+1}, g)`` is compared with the converged loop's.

Finite differences cost ``2 K H + 1`` objective evaluations per gradient; they are run only
where ``2 K H <= --fd-max-vars`` (default 320) and are otherwise reported as skipped.

Geometry: K components on a square grid (spacing 2 m) moving outward at 2 m/s, K targets on a
grid with spacing 1.3 m (same density of targets as in the paper's Case 2 at K = 4).

How the cost grows: one objective + gradient evaluation is ``O(H K (K + J))`` pair terms
(about 10-15 ns each on one core); for H = 1 the iteration count stays at ~7-10 from K = 4 to
256, so a solve grows like K^2; for H = 10 the iterations grow with K (non-convex repulsion
between many components), so cold solves at K >= 64 hit the iteration cap and only the
warm-started (or iteration-capped) receding-horizon use stays practical.

Usage: ``python benchmarks/bench_mpc.py [--repeats 5] [--fd-max-vars 320]``
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from rfs_swarm_env.control.mpc import RFSMPC
from rfs_swarm_env.gm.divergence import l2_quadratic
from rfs_swarm_env.gm.mixture import GaussianMixture


def grid(k: int, spacing: float) -> np.ndarray:
    side = math.ceil(math.sqrt(k))
    ax = (np.arange(side) - (side - 1) / 2) * spacing
    xx, yy = np.meshgrid(ax, ax)
    return np.column_stack([xx.ravel(), yy.ravel()])[:k]


def problem(k: int) -> tuple[GaussianMixture, GaussianMixture]:
    rng = np.random.default_rng(k)
    pos = grid(k, 2.0) + rng.normal(scale=0.1, size=(k, 2))
    norm = np.linalg.norm(pos, axis=1, keepdims=True)
    vel = 2.0 * pos / np.where(norm > 0, norm, 1.0)
    covs = np.broadcast_to(0.25 * np.eye(4), (k, 4, 4))
    comps = GaussianMixture(np.ones(k), np.hstack([pos, vel]), covs)
    tpos = grid(k, 1.3)
    targets = GaussianMixture(np.ones(k), np.hstack([tpos, np.zeros_like(tpos)]), covs)
    return comps, targets


def timed_solve(mpc: RFSMPC, comps: GaussianMixture, targets: GaussianMixture, repeats: int):
    """Median wall time of a cold solve (zero initial guess) and the last result."""
    times, res = [], None
    for _ in range(repeats):
        mpc.reset()
        t0 = time.perf_counter()
        res = mpc.solve(comps, targets)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), res


def closed_loop(
    mpc: RFSMPC, comps: GaussianMixture, targets: GaussianMixture, steps: int
) -> tuple[float, float]:
    """Warm-started receding-horizon run: median solve time per step (first step excluded)
    and the realised closed-loop cost ``sum_k r |u_k|^2 + D(f_{k+1}, g)``."""
    mpc.reset()
    cfg = mpc.config
    x = comps.means.copy()
    times, cost = [], 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        res = mpc.solve(GaussianMixture(comps.weights, x, comps.covs, validate=False), targets)
        times.append(time.perf_counter() - t0)
        x = x @ mpc.A.T + res.action @ mpc.B.T
        f = GaussianMixture(comps.weights, x, comps.covs, validate=False)
        d = l2_quadratic(
            f, targets, dims=cfg.dims, quadratic_weight=cfg.attraction_weight / cfg.cost_scale
        )
        cost += cfg.control_weight * float(np.sum(res.action**2)) + cfg.cost_scale * float(d)
    return (float(np.median(times[1:])) if len(times) > 1 else times[0]), cost


def eval_time(mpc: RFSMPC, comps: GaussianMixture, targets: GaussianMixture) -> float:
    """Best-of-n time of one objective + adjoint-gradient evaluation."""
    prob = mpc.prepare(comps, targets)  # a batch of one problem
    u = np.random.default_rng(0).normal(scale=300.0, size=prob.shape)
    n = max(3, int(2e4 / max(1, comps.n_components * targets.n_components * prob.shape[1])))
    best = math.inf
    for _ in range(n):
        t0 = time.perf_counter()
        prob.evaluate(u, True)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--fd-max-vars", type=int, default=320)
    parser.add_argument("--loop-steps", type=int, default=10)
    parser.add_argument("--cap", type=int, default=20, help="iteration cap of the capped loop")
    parser.add_argument("--ks", type=int, nargs="*", default=[4, 16, 64, 256])
    parser.add_argument("--hs", type=int, nargs="*", default=[1, 10])
    args = parser.parse_args()
    warm_c, warm_t = problem(4)
    for h in args.hs:  # compile / load the kernels outside the timings
        for kw in ({}, {"solver": "BFGS"}, {"solver": "BFGS", "gradient": "finite_difference"}):
            RFSMPC(horizon=h, **kw).solve(warm_c, warm_t)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"CPU: {os.cpu_count()} cores, load average {load:.2f} at start; times are medians.")
    print()
    print(
        "| K | H | vars | L-BFGS-B analytic: ms | iters | objective "
        "| BFGS analytic: ms | objective | BFGS finite-diff.: ms | evals | objective "
        "| FD / BFGS-analytic | FD / L-BFGS-B | warm loop: ms/step "
        f"| warm loop, <= {args.cap} iters: ms/step | capped loop cost vs converged "
        "| obj+grad eval: ms |"
    )
    print("|" + "---|" * 17)
    for k in args.ks:
        comps, targets = problem(k)
        for h in args.hs:
            reps = args.repeats if k * k * h <= 64 * 64 * 10 else max(1, args.repeats // 3)
            lb = RFSMPC(horizon=h, warm_start=False)
            t_lb, r_lb = timed_solve(lb, comps, targets, reps)
            t_loop, c_loop = closed_loop(RFSMPC(horizon=h), comps, targets, args.loop_steps)
            t_cap, c_cap = closed_loop(
                RFSMPC(horizon=h, max_iterations=args.cap), comps, targets, args.loop_steps
            )
            t_eval = eval_time(lb, comps, targets)
            n_vars = 2 * k * h
            row = [
                str(k), str(h), str(n_vars), f"{1e3 * t_lb:.2f}", str(r_lb.iterations),
                f"{r_lb.objective:.4f}",
            ]  # fmt: skip
            if n_vars <= args.fd_max_vars:
                bf = RFSMPC(horizon=h, warm_start=False, solver="BFGS")
                t_bf, r_bf = timed_solve(bf, comps, targets, reps)
                fd = RFSMPC(
                    horizon=h, warm_start=False, gradient="finite_difference", solver="BFGS"
                )
                t_fd, r_fd = timed_solve(fd, comps, targets, max(1, reps // 2))
                row += [
                    f"{1e3 * t_bf:.2f}", f"{r_bf.objective:.4f}", f"{1e3 * t_fd:.1f}",
                    str(r_fd.evaluations), f"{r_fd.objective:.4f}", f"{t_fd / t_bf:.0f}x",
                    f"{t_fd / t_lb:.0f}x",
                ]  # fmt: skip
            else:
                row += ["skipped", "", "skipped (too slow)", "", "", "", ""]
            row += [
                f"{1e3 * t_loop:.2f}", f"{1e3 * t_cap:.2f}", f"{100 * (c_cap / c_loop - 1):+.3f} %",
                f"{1e3 * t_eval:.3f}",
            ]  # fmt: skip
            print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
