"""Frame time of :class:`rfs_swarm_env.render.renderer.SwarmRenderer` (and mp4 encoding).

Scenes like the environment's: N agents in 4 groups (Gaussian clusters), 4 targets, the 4 group
ellipses and an observer estimate of J components, in a 20 m x 20 m arena at 640 x 640 px.
Prints a Markdown table of the median and 90th-percentile time per ``render()`` call
(``rgb_array``: rasterisation, legend text and the copy into the returned (H, W, 3) array).

    python benchmarks/bench_render.py [--frames 60] [--size 640]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.render.renderer import SwarmRenderer
from rfs_swarm_env.render.scene import Scene
from rfs_swarm_env.render.video import VideoWriter


def make_scene(n_agents: int, n_estimate: int, rng: np.random.Generator) -> Scene:
    """A synthetic swarm: 4 clusters, their group statistics, a J-component estimate."""
    k = 4
    centres = np.array([[6.0, 6.0], [-6.0, 6.0], [-6.0, -6.0], [6.0, -6.0]])
    groups = rng.integers(0, k, n_agents)
    pos = centres[groups] + rng.normal(0.0, 1.5, (n_agents, 2))
    counts = np.bincount(groups, minlength=k).astype(float)
    means = np.stack([pos[groups == g].mean(axis=0) for g in range(k)])
    covs = np.stack([np.cov(pos[groups == g].T) + 1e-3 * np.eye(2) for g in range(k)])
    group_mix = GaussianMixture(counts, means, covs)
    targets = GaussianMixture(np.full(4, n_agents / 4), centres / 3, np.tile(np.eye(2), (4, 1, 1)))
    a = rng.normal(0.0, 0.4, (n_estimate, 2, 2))
    est = GaussianMixture(
        rng.uniform(0.2, 3.0, n_estimate),
        pos[rng.choice(n_agents, n_estimate)],
        a @ a.transpose(0, 2, 1) + 0.05 * np.eye(2),
    )
    return Scene(
        (-10.0, 10.0, -10.0, 10.0),
        pos,
        groups,
        k,
        targets=targets,
        estimate=est,
        groups=group_mix,
        time=1.0,
        divergence=0.1,
        caption="benchmark",
    )


def time_frames(renderer: SwarmRenderer, scene: Scene, frames: int) -> np.ndarray:
    renderer.render(scene)  # warm-up (lazy pygame import, numba kernels)
    out = np.empty(frames)
    for i in range(frames):
        t0 = time.perf_counter()
        renderer.render(scene)
        out[i] = time.perf_counter() - t0
    return out * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", type=int, default=640)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for n_agents, n_est in ((100, 20), (100, 100), (1000, 100)):
        scene = make_scene(n_agents, n_est, rng)
        for heat in (False, True):
            r = SwarmRenderer("rgb_array", args.size, args.size, show_heatmap=heat)
            ms = time_frames(r, scene, args.frames)
            rows.append((n_agents, n_est + 8, "on" if heat else "off", ms))
    print(f"Frame time of SwarmRenderer.render at {args.size} x {args.size} px, rgb_array")
    print(f"({args.frames} frames each; ellipses = estimate components + 4 groups + 4 targets)\n")
    print("| agents | ellipses | heat map | median ms | p90 ms | frames/s |")
    print("| ---: | ---: | :---: | ---: | ---: | ---: |")
    for n_agents, n_ell, heat, ms in rows:
        med, p90 = np.median(ms), np.percentile(ms, 90)
        print(f"| {n_agents} | {n_ell} | {heat} | {med:.2f} | {p90:.2f} | {1e3 / med:.0f} |")

    scene = make_scene(1000, 100, rng)
    frame = SwarmRenderer("rgb_array", args.size, args.size).render(scene)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mp4"
        t0 = time.perf_counter()
        with VideoWriter(path, fps=30) as video:
            for _ in range(args.frames):
                video.append(frame)
        enc = (time.perf_counter() - t0) / args.frames * 1e3
        size = path.stat().st_size
    print(f"\nmp4 encoding (imageio-ffmpeg, libx264): {enc:.2f} ms per frame ({size} bytes total)")


if __name__ == "__main__":
    main()
