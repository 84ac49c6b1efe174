"""Benchmark of the batched GM-PHD filter; prints a Markdown table.

Cases (issue 2 goals): one observer, predict + update + reduce with J = 10, 100, 1000 prior
components and 20 measurements (goal: J = 100 in <= 2 ms); B = 1000 observers with J = 30
predicted components and M = 30 measurements each, update + reduce (goal: <= 50 ms).
The fused compiled path (``update_and_reduce``) is timed against the numpy reference
(``reduce(update(...))``). The simulator's per-agent case: ``phd.scan`` of B = 100 and 1000
filters from their posteriors (prediction in the kernel, range-limited detection, gate 50), no
numpy reference. Median and minimum wall time of several repeats after a warm-up
call (numba compilation excluded); the header line gives the CPU count and load average,
since on a shared machine the median mostly measures the other processes.
Model: Vo & Ma (2006) Section VI. Measurements: 2/3 of them near components (target returns),
the rest uniform clutter over [-1000, 1000]^2 m.

Run: ``python benchmarks/bench_phd.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np

from rfs_swarm_env.gm import phd
from rfs_swarm_env.gm.mixture import GaussianMixture


def vo_ma_model() -> phd.PHDModel:
    P_b = np.diag([100.0, 100.0, 25.0, 25.0])
    birth = GaussianMixture(
        np.array([0.1, 0.1]),
        np.array([[250.0, 250.0, 0.0, 0.0], [-250.0, -250.0, 0.0, 0.0]]),
        np.stack([P_b, P_b]),
    )
    return phd.PHDModel.constant_velocity(1.0, 5.0, 10.0, 0.99, 0.98, 12.5e-6, birth)


def scene(rng: np.random.Generator, B: int, J: int, M: int):
    """Intensity ``(B, J)`` over the region and ``(B, M, 2)`` measurements."""
    w = rng.uniform(0.05, 1.0, (B, J))
    m = np.concatenate(
        [rng.uniform(-1000.0, 1000.0, (B, J, 2)), rng.normal(0.0, 10.0, (B, J, 2))], axis=-1
    )
    P = np.broadcast_to(np.diag([60.0, 60.0, 20.0, 20.0]), (B, J, 4, 4)).copy()
    n_target = min(J, (2 * M) // 3)
    idx = np.argsort(rng.uniform(size=(B, J)), axis=1)[:, :n_target]
    near = np.take_along_axis(m[..., :2], idx[..., None], axis=1)
    Z = np.concatenate(
        [
            near + rng.normal(0.0, 15.0, near.shape),
            rng.uniform(-1000.0, 1000.0, (B, M - n_target, 2)),
        ],
        axis=1,
    )
    return GaussianMixture(w, m, P), Z


def stonesoup_step(model: phd.PHDModel, prior: GaussianMixture, Z: np.ndarray):
    """Stone Soup's predict + update + reduce on the same scan (``tests/gm/stonesoup_reference``),
    or None without Stone Soup (the ``test`` extra installs it)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "gm"))
    try:
        from stonesoup_reference import stonesoup_scan

        return stonesoup_scan(model, prior, Z, reduce=True)
    except ImportError:
        return None


def timings_ms(fn, repeats: int) -> tuple[float, float]:
    """Median and minimum wall time (ms) of ``repeats`` calls after one warm-up call."""
    fn()  # warm-up (compilation, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), 1e3 * float(np.min(times))


def per_agent_rows(repeats: int) -> list[tuple]:
    """``phd.scan`` as the simulator's per-agent observers call it (B filters, 20 slots, 4
    pending births, 8 measurement slots, sensing range 2 m, gate 50)."""
    model = phd.PHDModel.constant_velocity(
        0.1, 1.0, 0.1, 0.97, 0.9, 0.05, None, max_components=20, adaptive_birth=True
    )
    rng = np.random.default_rng(1)
    rows = []
    for B in (100, 1000):
        A = rng.normal(size=(B, 20, 4, 4)) * 0.15
        covs = A @ np.swapaxes(A, -1, -2) + np.diag([0.02, 0.02, 0.2, 0.2])
        prior = GaussianMixture(
            rng.uniform(0.05, 1, (B, 20)), rng.uniform(-3, 3, (B, 20, 4)), covs, validate=False
        )
        births = GaussianMixture(
            rng.uniform(0, 0.1, (B, 4)),
            rng.uniform(-3, 3, (B, 4, 4)),
            np.broadcast_to(np.diag([0.01, 0.01, 1.0, 1.0]), (B, 4, 4, 4)).copy(),
            validate=False,
        )
        z = rng.uniform(-3, 3, (B, 8, 2))
        mask = rng.random((B, 8)) < 0.8
        sensors = rng.uniform(-3, 3, (B, 2))

        def run(prior=prior, births=births, z=z, mask=mask, sensors=sensors):
            return phd.scan(
                model, prior, z, mask, births=births, sensors=sensors, sensing_range=2.0,
                gate=50.0,
            )  # fmt: skip

        rows.append((f"B = {B}, J = 20 + 4, M = 8: scan (per-agent observers)",
                     *timings_ms(run, repeats), float("nan"), ""))  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    model = vo_ma_model()
    rows = []
    for J in (10, 100, 1000):
        prior, Z = scene(rng, 1, J, 20)

        def fused(prior=prior, Z=Z):
            return phd.update_and_reduce(model, phd.predict(model, prior), Z)

        def reference(prior=prior, Z=Z):
            return phd.reduce(phd.update(model, phd.predict(model, prior), Z))

        reps = args.repeats if J < 1000 else max(3, args.repeats // 3)
        rows.append(
            (
                f"1 observer, J = {J}, M = 20: predict + update + reduce",
                *timings_ms(fused, args.repeats),
                timings_ms(reference, reps)[0],
                "<= 2 ms" if J == 100 else "",
            )
        )
    prior, Z = scene(np.random.default_rng(1), 1, 100, 20)
    ss = stonesoup_step(model, prior[0], Z[0])
    if ss is not None:  # the test extra installs it
        rows.append(
            (
                "1 observer, J = 100, M = 20: Stone Soup 1.x (predict + update + reduce)",
                *timings_ms(ss, 3),
                float("nan"),
                "",
            )
        )
    pred, Z = scene(rng, 1000, 30, 30)
    rows.append(
        (
            "B = 1000, J = 30, M = 30: update + reduce",
            *timings_ms(lambda: phd.update_and_reduce(model, pred, Z), args.repeats),
            timings_ms(lambda: phd.reduce(phd.update(model, pred, Z)), max(3, args.repeats // 3))[
                0
            ],
            "<= 50 ms",
        )
    )
    rows.extend(per_agent_rows(args.repeats))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    rows.append(
        (
            "B = 1000, J = 30, M = 30: update + reduce, 1 numba thread",
            *timings_ms(lambda: phd.update_and_reduce(model, pred, Z), args.repeats),
            float("nan"),
            "",
        )
    )
    numba.set_num_threads(threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"{os.cpu_count()} CPUs, {numba.get_num_threads()} numba threads, "
        f"load average {load:.1f}; wall times, median and min of {args.repeats} repeats"
    )
    print()
    print("| case | fused median (ms) | fused min (ms) | numpy reference median (ms) | goal |")
    print("| --- | ---: | ---: | ---: | --- |")
    for name, med, best, ref, goal in rows:
        ref_text = "" if np.isnan(ref) else f"{ref:.2f}"
        print(f"| {name} | {med:.3f} | {best:.3f} | {ref_text} | {goal} |")


if __name__ == "__main__":
    main()
