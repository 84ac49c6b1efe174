"""OSPA and GOSPA against brute-force enumeration of assignments on small sets."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rfs_swarm_env.gm.metrics import GOSPADecomposition, gospa, ospa


def brute_ospa(X, Y, c, p):
    """Definition of Schuhmacher et al. (2008): minimum over all injections of the smaller set."""
    n, m = len(X), len(Y)
    if n == 0 and m == 0:
        return 0.0
    if n > m:
        X, Y, n, m = Y, X, m, n
    if n == 0:
        return c
    best = min(
        sum(min(c, np.linalg.norm(X[i] - Y[perm[i]])) ** p for i in range(n))
        for perm in itertools.permutations(range(m), n)
    )
    return ((best + c**p * (m - n)) / m) ** (1.0 / p)


def brute_gospa_alpha2(X, Y, c, p):
    """Rahmani et al. (2017), alpha = 2, over all partial assignments with raw distances."""
    n, m = len(X), len(Y)
    best = np.inf
    for k in range(min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                loc = sum(np.linalg.norm(X[i] - Y[j]) ** p for i, j in zip(rows, cols, strict=True))
                best = min(best, loc + c**p / 2 * (n + m - 2 * k))
    return best ** (1.0 / p)


def brute_gospa(X, Y, c, p, alpha):
    """Rahmani et al. (2017), general alpha: cut distances over injections of the smaller set."""
    n, m = len(X), len(Y)
    if n > m:
        X, Y, n, m = Y, X, m, n
    best = min(
        (
            sum(min(c, np.linalg.norm(X[i] - Y[perm[i]])) ** p for i in range(n))
            for perm in itertools.permutations(range(m), n)
        ),
        default=0.0,
    )
    return (best + c**p / alpha * (m - n)) ** (1.0 / p)


@pytest.mark.parametrize("seed", range(12))
def test_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(0, 5, size=2)
    d = int(rng.integers(1, 4))
    X = rng.normal(0.0, 3.0, (n, d))
    Y = rng.normal(0.0, 3.0, (m, d))
    for c, p in [(1.0, 1.0), (2.5, 2.0), (10.0, 1.0), (4.0, 3.0)]:
        assert ospa(X, Y, c, p) == pytest.approx(brute_ospa(X, Y, c, p), rel=1e-12, abs=1e-12)
        assert gospa(X, Y, c, p) == pytest.approx(
            brute_gospa_alpha2(X, Y, c, p), rel=1e-12, abs=1e-12
        )
        for alpha in (0.5, 1.0):
            assert gospa(X, Y, c, p, alpha) == pytest.approx(
                brute_gospa(X, Y, c, p, alpha), rel=1e-12, abs=1e-12
            )
        assert ospa(X, Y, c, p) == pytest.approx(ospa(Y, X, c, p), rel=1e-12, abs=1e-12)
        assert 0.0 <= ospa(X, Y, c, p) <= c + 1e-12


@pytest.mark.parametrize("p", [1.0, 2.0])
def test_assignment_on_cut_distance_not_raw_distance(p):
    # Assigning on d pairs (0,2) and (3,100): cut cost 2^p + 5^p. The optimum on min(c, d)^p
    # pairs (0,100) and (3,2): 5^p + 1^p, which is smaller.
    X = np.array([[0.0], [3.0]])
    Y = np.array([[2.0], [100.0]])
    c = 5.0
    right = ((5.0**p + 1.0) / 2) ** (1 / p)
    wrong = ((2.0**p + 5.0**p) / 2) ** (1 / p)
    assert right != pytest.approx(wrong)
    assert ospa(X, Y, c, p) == pytest.approx(right, rel=1e-14)
    assert ospa(X, Y, c, p) == pytest.approx(brute_ospa(X, Y, c, p), rel=1e-14)
    # GOSPA (alpha = 2): (3, 2) assigned at distance 1; 0 and 100 are missed and false
    value, parts = gospa(X, Y, c, p, return_decomposition=True)
    assert value == pytest.approx((1.0 + 5.0**p) ** (1 / p), rel=1e-14)
    assert parts == GOSPADecomposition(value=value, localisation=1.0, missed=1, false=1)


def test_empty_sets():
    empty = np.zeros((0, 2))
    X = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert ospa(empty, empty, 7.0) == 0.0
    assert ospa(np.array([]), np.array([]), 7.0) == 0.0
    assert ospa(X, empty, 7.0, 2.0) == 7.0
    assert ospa(empty, X, 7.0) == 7.0
    assert gospa(empty, empty, 7.0) == 0.0
    value, parts = gospa(X, empty, 7.0, 2.0, return_decomposition=True)
    assert value == pytest.approx(np.sqrt(7.0**2 / 2 * 2))
    assert (parts.missed, parts.false, parts.localisation) == (2, 0, 0.0)
    _, parts = gospa(empty, X, 7.0, return_decomposition=True)
    assert (parts.missed, parts.false) == (0, 2)


def test_identical_sets_are_at_distance_zero():
    X = np.random.default_rng(0).normal(size=(6, 3))
    assert ospa(X, X[::-1], 1.0, 2.0) == pytest.approx(0.0, abs=1e-12)
    assert gospa(X, X[::-1], 1.0) == pytest.approx(0.0, abs=1e-12)


def test_decomposition_reassembles_value():
    rng = np.random.default_rng(3)
    X, Y = rng.normal(0, 4, (5, 2)), rng.normal(0, 4, (3, 2))
    c, p = 3.0, 2.0
    value, parts = gospa(X, Y, c, p, return_decomposition=True)
    assert value**p == pytest.approx(parts.localisation + c**p / 2 * (parts.missed + parts.false))
    assert parts.missed - parts.false == len(X) - len(Y)


def test_invalid_arguments():
    X = np.zeros((2, 2))
    with pytest.raises(ValueError, match="cut-off c"):
        ospa(X, X, 0.0)
    with pytest.raises(ValueError, match="order p"):
        ospa(X, X, 1.0, 0.5)
    with pytest.raises(ValueError, match="alpha"):
        gospa(X, X, 1.0, alpha=3.0)
    with pytest.raises(ValueError, match="alpha = 2"):
        gospa(X, X, 1.0, alpha=1.0, return_decomposition=True)
    with pytest.raises(ValueError, match="same dimension"):
        ospa(X, np.zeros((2, 3)), 1.0)
    with pytest.raises(ValueError, match="X must be finite"):
        ospa(np.full((1, 2), np.nan), X, 1.0)
    with pytest.raises(ValueError, match="Y must have shape"):
        ospa(X, np.zeros((2, 2, 2)), 1.0)
    with pytest.raises(TypeError, match="c must be a real"):
        ospa(X, X, "1")


def test_fraction_within_by_hand() -> None:
    from rfs_swarm_env.gm.metrics import fraction_within

    targets = np.array([[0.0, 0.0], [10.0, 0.0]])
    # distances to the nearest target: 0.5, 1.0 (on the radius: counts), 1.5, 0.0, 5.0
    agents = np.array([[0.5, 0.0], [0.0, 1.0], [8.5, 0.0], [10.0, 0.0], [5.0, 0.0]])
    assert fraction_within(agents, targets, 1.0) == 3 / 5
    assert fraction_within(agents, targets, 2.0) == 4 / 5
    states = np.concatenate([agents, np.full((5, 2), 7.0)], axis=1)  # velocities ignored
    assert fraction_within(states, np.concatenate([targets, np.ones((2, 2))], 1), 1.0) == 3 / 5
    assert fraction_within(np.zeros((0, 2)), targets) == 0.0
    with pytest.raises(ValueError, match="radius"):
        fraction_within(agents, targets, -1.0)


def test_group_spread_by_hand() -> None:
    from rfs_swarm_env.gm.metrics import group_spread
    from rfs_swarm_env.gm.mixture import GaussianMixture

    covs = np.zeros((3, 4, 4))
    covs[0, :2, :2] = np.diag([1.0, 3.0])  # sqrt(4) = 2
    covs[1, :2, :2] = np.diag([0.5, 0.5])  # sqrt(1) = 1
    covs[2, :2, :2] = np.diag([100.0, 100.0])  # empty group: left out
    covs[:, 2:, 2:] = 9.0 * np.eye(2)  # velocity block: ignored
    groups = GaussianMixture(np.array([10.0, 5.0, 0.0]), np.zeros((3, 4)), covs)
    assert group_spread(groups) == pytest.approx(1.5)
    empty = GaussianMixture(np.zeros(1), np.zeros((1, 4)), np.eye(4)[None])
    assert group_spread(empty) == 0.0
