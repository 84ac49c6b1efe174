"""Divergence value + gradient between two J-component mixtures (d = 4), printed as a table.

Usage: python benchmarks/bench_divergence.py [--repeats 7]
Goal (issue 2): value + gradient between two 1000-component mixtures in <= 50 ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rfs_swarm_env.gm.divergence import DIVERGENCES
from rfs_swarm_env.gm.mixture import GaussianMixture, log_overlap


def random_mixture(rng: np.random.Generator, J: int, d: int = 4) -> GaussianMixture:
    A = rng.normal(size=(J, d, d)) * 0.3
    return GaussianMixture(
        rng.uniform(0.5, 1.5, J), rng.normal(size=(J, d)), A @ A.swapaxes(-1, -2) + 0.2 * np.eye(d)
    )


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up (numba compile / cache load)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def numpy_reference_l2_grad(f: GaussianMixture, g: GaussianMixture) -> None:
    """The same computation with numpy's batched LAPACK (for the speed comparison only)."""
    for a, b in ((f, f), (f, g), (g, g)):
        C = a.covs[:, None] + b.covs[None, :]
        d = a.means[:, None] - b.means[None, :]
        L = np.linalg.cholesky(C)
        np.linalg.solve(C, d[..., None])
        del L


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print("| J | divergence | value (ms) | value + gradient (ms) |")
    print("|---:|---|---:|---:|")
    for J in (10, 100, 1000):
        f, g = random_mixture(rng, J), random_mixture(rng, J)
        for name, fn in DIVERGENCES.items():
            tv = median_time(lambda fn=fn, f=f, g=g: fn(f, g), args.repeats)
            tg = median_time(lambda fn=fn, f=f, g=g: fn(f, g, return_grad=True), args.repeats)
            print(f"| {J} | {name} | {tv * 1e3:.3f} | {tg * 1e3:.3f} |")
    f, g = random_mixture(rng, 1000), random_mixture(rng, 1000)
    t_pairs = median_time(lambda: log_overlap(f.means, f.covs, g.means, g.covs), args.repeats)
    t_np = median_time(lambda: numpy_reference_l2_grad(f, g), 1)
    print()
    print(f"1000 x 1000 pair log-overlap matrix (kernel): {t_pairs * 1e3:.1f} ms")
    print(f"numpy batched cholesky + solve for the same L2 pairs: {t_np * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
