"""Random MPC problems and the paper's mixtures, shared by the tests of rfs_swarm_env.control."""

from __future__ import annotations

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture


def random_problems(
    rng: np.random.Generator,
    n: int,
    k: int,
    t: int,
    *,
    max_weight: float = 30.0,
    spread: float = 3.0,
    empty: bool = True,
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """``n`` problems: components ``(w (n, K), m (n, K, 4), P (n, K, 4, 4))`` and targets
    ``(v (n, T), n (n, T, 4), S (n, T, 4, 4))``; ``empty``: problem 0's last group is empty."""
    w = rng.uniform(0.5, max_weight, (n, k))
    if empty:
        w[0, -1] = 0.0
    m = rng.normal(0.0, spread, (n, k, 4))
    L = rng.normal(0.0, 0.3, (n, k, 4, 4))
    P = L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(4)
    v = rng.uniform(0.5, 2.0, (n, t))
    tm = rng.normal(0.0, 2.0, (n, t, 4))
    S = np.broadcast_to(0.25 * np.eye(4), (n, t, 4, 4)).copy()
    return (w, m, P), (v, tm, S)


def paper_mixtures() -> tuple[GaussianMixture, GaussianMixture]:
    """The paper's four components at ``(+-3, +-3)`` moving outward and the Case 2 targets."""
    q = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    comps = GaussianMixture(
        np.ones(4), np.hstack([3 * q, 2 * q]), np.broadcast_to(0.25 * np.eye(4), (4, 4, 4))
    )
    targets = GaussianMixture(
        np.ones(4), np.hstack([q, 0 * q]), np.broadcast_to(0.25 * np.eye(4), (4, 4, 4))
    )
    return comps, targets
