"""Per-stream random numbers (rfs_swarm_env._kernels.random).

The raw generator is checked against a pure-Python xoshiro256** (Python ints masked to 64 bits)
and the authors' published vector; the distributions by Kolmogorov--Smirnov and chi-square
tests against scipy; the stream layout by reseeding and threaded-versus-serial runs.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from scipy import stats

from rfs_swarm_env._kernels import random as rnd
from rfs_swarm_env._kernels import threads

MASK = (1 << 64) - 1

# xoshiro256** from the state (1, 2, 3, 4): the first ten outputs of the authors' reference C
# code, as published in the tests of the rand_xoshiro crate.
PUBLISHED = [
    11520,
    0,
    1509978240,
    1215971899390074240,
    1216172134540287360,
    607988272756665600,
    16172922978634559625,
    8476171486693032832,
    10595114339597558777,
    2904607092377533576,
]


def _rotl(x: int, k: int) -> int:
    return ((x << k) | (x >> (64 - k))) & MASK


def reference_u64(state: np.ndarray, n: int) -> tuple[list[int], list[int]]:
    """``n`` xoshiro256** outputs from ``state (4,)`` in Python ints, and the final state."""
    s0, s1, s2, s3 = (int(v) for v in state)
    out = []
    for _ in range(n):
        out.append(_rotl((s1 * 5) & MASK, 7) * 9 & MASK)
        t = (s1 << 17) & MASK
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = _rotl(s3, 45)
    return out, [s0, s1, s2, s3]


def _draws(fn, streams: np.ndarray, b: int, n: int, *args) -> np.ndarray:
    """``n`` successive scalar draws ``fn(streams, b, *args)`` (advances ``streams``)."""
    return np.array([fn(streams, b, *args) for _ in range(n)])


# ---------------------------------------------------------------------------- the generator
def test_published_vector() -> None:
    streams = np.array([[1, 2, 3, 4]], dtype=np.uint64)
    assert [int(rnd.next_u64(streams, 0)) for _ in range(10)] == PUBLISHED
    assert reference_u64(np.array([1, 2, 3, 4]), 10)[0] == PUBLISHED


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**63 + 5, 2**100])
def test_raw_outputs_match_the_python_reference(seed: int) -> None:
    streams = rnd.seed_streams([seed])
    np.testing.assert_array_equal(
        streams[0], np.random.SeedSequence(seed).generate_state(4, np.uint64)
    )
    want, final = reference_u64(streams[0], 1500)
    got = [int(rnd.next_u64(streams, 0)) for _ in range(1500)]
    assert got == want
    assert [int(v) for v in streams[0]] == final
    assert streams.dtype == np.uint64  # the state stayed uint64 (no float64 promotion)


def test_uniforms_are_the_top_53_bits() -> None:
    streams = rnd.seed_streams([3, 4])
    raw, _ = reference_u64(streams[1], 2000)
    u = _draws(rnd.uniform, streams, 1, 1000)
    v = _draws(rnd.uniform_open, streams, 1, 1000)
    np.testing.assert_array_equal(u, [(x >> 11) / 2.0**53 for x in raw[:1000]])
    np.testing.assert_array_equal(v, [((x >> 11) + 1) / 2.0**53 for x in raw[1000:]])
    assert streams[0].tolist() == rnd.seed_streams([3])[0].tolist()  # row 0 untouched


def reference_polar(uniforms) -> tuple[float, float]:
    """One pair of normals from an iterator of ``[0, 1)`` uniforms, transcribed from Marsaglia
    and Bray (1964), the polar method."""
    while True:
        v1, v2 = 2.0 * next(uniforms) - 1.0, 2.0 * next(uniforms) - 1.0
        s = v1 * v1 + v2 * v2
        if 0.0 < s < 1.0:
            f = math.sqrt(-2.0 * math.log(s) / s)
            return v1 * f, v2 * f


def _normals(streams: np.ndarray, b: int, n: int) -> np.ndarray:
    """The fillers' ``n`` normals of stream ``b``: ``n // 2`` pairs, then the first value of
    one more pair if ``n`` is odd (advances ``streams``)."""
    out = [v for _ in range(n // 2) for v in rnd.normal_pair(streams, b)]
    if n % 2:
        out.append(rnd.normal_pair(streams, b)[0])
    return np.array(out)


def test_normal_pair_is_the_polar_method_on_the_reference_stream() -> None:
    streams = rnd.seed_streams([11])
    raw, _ = reference_u64(streams[0], 4000)
    uniforms = iter([(x >> 11) / 2.0**53 for x in raw])
    want = [reference_polar(uniforms) for _ in range(300)]
    got = [rnd.normal_pair(streams, 0) for _ in range(300)]
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0.0)
    used = 4000 - len(list(uniforms))  # every rejected try consumed its two uniforms too
    assert streams[0].tolist() == reference_u64(rnd.seed_streams([11])[0], used)[1]
    s1, s2 = streams.copy(), streams.copy()
    assert rnd.normal(s1, 0) == rnd.normal_pair(s2, 0)[0]
    np.testing.assert_array_equal(s1, s2)


def reference_poisson(uniforms, lam: float) -> int:
    """One Poisson(``lam``) count from an iterator of ``[0, 1)`` uniforms, transcribed from
    Knuth (``lam < 10``) and from Hörmann (1993), algorithm PTRS (``lam >= 10``)."""
    if lam == 0.0:
        return 0
    if lam < 10.0:
        k, p = 0, next(uniforms)
        while p > math.exp(-lam):
            k, p = k + 1, p * next(uniforms)
        return k
    b = 0.931 + 2.53 * math.sqrt(lam)
    a = -0.059 + 0.02483 * b
    inv_alpha = 1.1239 + 1.1328 / (b - 3.4)
    v_r = 0.9277 - 3.6224 / (b - 2.0)
    while True:
        u = next(uniforms) - 0.5
        v = next(uniforms)
        us = 0.5 - abs(u)
        k = math.floor((2.0 * a / us + b) * u + lam + 0.43)
        if us >= 0.07 and v <= v_r:
            return k
        if k < 0 or (us < 0.013 and v > us):
            continue
        lhs = math.log(v * inv_alpha / (a / (us * us) + b))
        if lhs <= -lam + k * math.log(lam) - math.lgamma(k + 1):
            return k


@pytest.mark.parametrize("lam", [0.0, 0.2, 3.0, 9.9, 10.0, 37.5, 500.0])
def test_poisson_is_knuth_or_ptrs_on_the_reference_stream(lam: float) -> None:
    streams = rnd.seed_streams([31])
    raw, _ = reference_u64(streams[0], 20_000)
    uniforms = iter([(x >> 11) / 2.0**53 for x in raw])
    want = [reference_poisson(uniforms, lam) for _ in range(500)]
    assert _draws(rnd.poisson_one, streams, 0, 500, lam).tolist() == want
    used = 20_000 - len(list(uniforms))  # outputs the reference consumed
    assert [int(v) for v in streams[0]] == reference_u64(rnd.seed_streams([31])[0], used)[1]


# ------------------------------------------------------------------------- the distributions
def test_uniform_distribution_and_range() -> None:
    streams = rnd.seed_streams([20240501 + b for b in range(4)])
    u = rnd.random(streams, np.empty((4, 50_000))).ravel()
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    v = _draws(rnd.uniform_open, streams, 2, 20_000)
    assert v.min() > 0.0 and v.max() <= 1.0
    assert stats.kstest(v, "uniform").pvalue > 1e-3


def test_normal_distribution() -> None:
    n = 200_000
    z = rnd.standard_normal(rnd.seed_streams([77, 78]), np.empty((2, n // 2))).ravel()
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(z.mean()) < 5.0 / math.sqrt(n)
    assert abs(z.var() - 1.0) < 5.0 * math.sqrt(2.0 / n)
    assert np.all(np.isfinite(z))


@pytest.mark.parametrize("lam", [0.0, 0.2, 3.0, 9.9, 10.0, 37.5, 500.0])
def test_poisson_mean_and_variance(lam: float) -> None:
    n = 20_000
    streams = rnd.seed_streams([int(lam * 10) + 5])
    k = _draws(rnd.poisson_one, streams, 0, n, lam)
    assert k.dtype == np.int64 and k.min() >= 0
    if lam == 0.0:
        assert not k.any()
        return
    assert abs(k.mean() - lam) < 5.0 * math.sqrt(lam / n)
    # var of the sample variance of a Poisson: (mu4 - sigma^4) / n = (lam + 2 lam^2) / n
    assert abs(k.var(ddof=1) - lam) < 5.0 * math.sqrt((lam + 2.0 * lam * lam) / n)


@pytest.mark.parametrize("lam", [3.0, 10.0, 37.5])
def test_poisson_chi_square_against_the_pmf(lam: float) -> None:
    n = 50_000
    streams = rnd.seed_streams([np.random.SeedSequence(99, spawn_key=(int(lam * 2),))])
    k = _draws(rnd.poisson_one, streams, 0, n, lam)
    # bins [0, lo), lo, ..., hi, (hi, inf) with lo, hi where the expected counts stay >= 20
    lo = int(stats.poisson.ppf(1e-3, lam))
    hi = int(stats.poisson.isf(1e-3, lam))
    edges = np.arange(lo, hi + 1)
    observed = np.concatenate([[np.sum(k < lo)], [np.sum(k == j) for j in edges], [np.sum(k > hi)]])
    p = np.concatenate(
        [
            [stats.poisson.cdf(lo - 1, lam)],
            stats.poisson.pmf(edges, lam),
            [stats.poisson.sf(hi, lam)],
        ]
    )
    expected = n * p / p.sum()
    keep = expected >= 5.0
    observed = np.append(observed[keep], observed[~keep].sum())
    expected = np.append(expected[keep], expected[~keep].sum())
    if expected[-1] == 0.0:
        observed, expected = observed[:-1], expected[:-1]
    assert stats.chisquare(observed, expected).pvalue > 1e-3


def test_poisson_rejects_a_bad_mean() -> None:
    streams = rnd.seed_streams([1, 2])
    for lam in (-1.0, math.nan, math.inf, 2.0 * rnd.POISSON_LAM_MAX):
        with pytest.raises(ValueError, match="lam"):
            rnd.poisson_one(streams, 0, lam)
    with pytest.raises(ValueError, match=r"lam\[1\] = nan"):
        rnd.poisson(streams, np.array([1.0, math.nan]), np.empty(2, dtype=np.int64))
    with pytest.raises(ValueError, match="shape"):
        rnd.poisson(streams, np.ones(3), np.empty(2, dtype=np.int64))


# ------------------------------------------------------------------------------ the streams
def test_rows_are_uncorrelated() -> None:
    n = 20_000
    z = rnd.standard_normal(rnd.seed_streams(range(8)), np.empty((8, n)))
    r = np.corrcoef(z)
    off = r[~np.eye(8, dtype=bool)]
    assert np.max(np.abs(off)) < 5.0 / math.sqrt(n)


def test_reseeding_one_row_leaves_the_others_unchanged() -> None:
    seeds = [10, 11, 12, 13, 14]
    a = rnd.seed_streams(seeds)
    b = a.copy()
    first_a = rnd.standard_normal(a, np.empty((5, 7)))
    first_b = rnd.standard_normal(b, np.empty((5, 7)))
    np.testing.assert_array_equal(first_a, first_b)
    c = a.copy()
    rnd.seed_stream_row(b, 3, 99)
    second_a = rnd.random(a, np.empty((5, 6)))
    second_b = rnd.random(b, np.empty((5, 6)))
    others = [0, 1, 2, 4]
    np.testing.assert_array_equal(second_a[others], second_b[others])
    np.testing.assert_array_equal(
        second_b[3], rnd.random(rnd.seed_streams([99]), np.empty((1, 6)))[0]
    )
    assert not np.array_equal(second_a[3], second_b[3])
    # the same reseed by assignment, and a row's draws do not depend on the batch around it
    c[3] = rnd.seed_streams([99])[0]
    np.testing.assert_array_equal(rnd.random(c, np.empty((5, 6))), second_b)
    alone = rnd.seed_streams([12])
    np.testing.assert_array_equal(rnd.standard_normal(alone, np.empty((1, 7)))[0], first_a[2])


def test_seed_stream_row_checks_its_arguments() -> None:
    streams = rnd.seed_streams([1, 2])
    with pytest.raises(IndexError):
        rnd.seed_stream_row(streams, 2, 5)
    with pytest.raises(TypeError):
        rnd.seed_stream_row(streams, 1.0, 5)
    with pytest.raises(ValueError, match=r"seeds\[0\]"):
        rnd.seed_stream_row(streams, 0, -5)


@pytest.mark.parametrize("filler", ["standard_normal", "random", "poisson"])
def test_fillers_threaded_equal_serial_equal_scalar(filler: str) -> None:
    B = 16
    streams = rnd.seed_streams(np.random.SeedSequence(2024).spawn(B))
    lam = np.linspace(0.0, 60.0, B)
    if filler == "poisson":
        run = lambda s: rnd.poisson(s, lam, np.empty(B, dtype=np.int64))  # noqa: E731
        scalar = lambda s, b: rnd.poisson_one(s, b, lam[b])  # noqa: E731
        shape: tuple[int, ...] = (B,)
    else:
        run = lambda s: getattr(rnd, filler)(s, np.empty((B, 3, 5)))  # noqa: E731
        shape = (B, 3, 5)
    previous = threads.set_policy(0)
    try:
        assert threads.use_threads(B, B) == (numba.get_num_threads() > 1)
        threaded_streams = streams.copy()
        threaded = run(threaded_streams)
    finally:
        threads.set_policy(previous)
    previous = threads.set_policy(None)
    try:
        serial_streams = streams.copy()
        serial = run(serial_streams)
    finally:
        threads.set_policy(previous)
    assert threaded.shape == shape
    np.testing.assert_array_equal(threaded, serial)
    np.testing.assert_array_equal(threaded_streams, serial_streams)
    by_row = streams.copy()
    n = math.prod(shape[1:])
    if filler == "standard_normal":  # a row of 15 entries: 7 pairs and the first of an 8th
        want = np.array([_normals(by_row, b, n) for b in range(B)]).reshape(shape)
    else:
        if filler == "random":
            scalar = rnd.uniform
        want = np.array([[scalar(by_row, b) for _ in range(n)] for b in range(B)]).reshape(shape)
    np.testing.assert_array_equal(threaded, want)
    np.testing.assert_array_equal(threaded_streams, by_row)


def test_fillers_check_their_arrays() -> None:
    streams = rnd.seed_streams([1, 2])
    with pytest.raises(ValueError, match="shape"):
        rnd.standard_normal(streams, np.empty((3, 2)))
    with pytest.raises(TypeError):
        rnd.random(streams, np.empty((2, 2), dtype=np.float32))
    with pytest.raises(ValueError, match="C-contiguous"):
        rnd.random(streams, np.empty((2, 4))[:, ::2])
    with pytest.raises(TypeError):
        rnd.random(streams.astype(np.int64), np.empty((2, 2)))
    with pytest.raises(ValueError, match=r"rows \[1\] are all zero"):
        rnd.random(np.array([[1, 0, 0, 0], [0, 0, 0, 0]], dtype=np.uint64), np.empty((2, 2)))
    empty = rnd.seed_streams([])
    assert empty.shape == (0, 4) and empty.dtype == np.uint64
    assert rnd.standard_normal(empty, np.empty((0, 3))).shape == (0, 3)
    one = rnd.seed_streams([5])
    np.testing.assert_array_equal(
        rnd.random(one.copy(), np.empty(1)), rnd.random(one.copy(), np.empty((1, 1)))[:, 0]
    )


# ---------------------------------------------------------------------------------- seeding
def test_seeds_of_every_accepted_kind() -> None:
    sequence = np.random.SeedSequence(123)
    streams = rnd.seed_streams([np.int64(7), 7, sequence, None, None])
    assert streams.shape == (5, 4) and streams.flags.c_contiguous
    np.testing.assert_array_equal(streams[0], streams[1])
    np.testing.assert_array_equal(
        streams[2], np.random.SeedSequence(123).generate_state(4, np.uint64)
    )
    assert not np.array_equal(streams[3], streams[4])  # fresh entropy each
    assert not np.array_equal(rnd.seed_streams([0])[0], rnd.seed_streams([1])[0])


@pytest.mark.parametrize(
    ("bad", "error"),
    [
        (True, TypeError),
        (np.bool_(False), TypeError),
        (1.0, TypeError),
        (np.float64(2.0), TypeError),
        ("3", TypeError),
        (-1, ValueError),
        (np.int64(-4), ValueError),
    ],
)
def test_bad_seeds_are_named(bad: object, error: type) -> None:
    with pytest.raises(error, match=r"seeds\[1\]"):
        rnd.seed_streams([0, bad, 2])


def test_seeds_must_be_a_sequence() -> None:
    for seeds in (5, None, "12", np.random.SeedSequence(1)):
        with pytest.raises(TypeError, match="sequence"):
            rnd.seed_streams(seeds)


def test_an_all_zero_state_is_never_returned() -> None:
    class Zero(np.random.SeedSequence):
        def generate_state(self, n_words, dtype=np.uint32):
            return np.zeros(n_words, dtype=dtype)

    state = rnd.seed_streams([Zero(0)])
    assert state.any()
    assert _draws(rnd.next_u64, state, 0, 8).any()  # the zero state would output zeros forever


def test_masked_normals_draw_only_the_masked_records_in_order() -> None:
    streams = rnd.seed_streams([3, 4])
    mask = np.array([[True, False, True], [False, False, True]])
    out = rnd.standard_normal(streams.copy(), np.full((2, 3, 2), 7.0), mask=mask)
    ref = streams.copy()
    for b in range(2):
        drawn = _normals(ref, b, 2 * int(mask[b].sum())).reshape(-1, 2)  # a pair per record
        np.testing.assert_array_equal(out[b][mask[b]], drawn)
        assert np.all(out[b][~mask[b]] == 0.0)
    with pytest.raises(ValueError, match="mask"):
        rnd.standard_normal(streams, np.zeros((2, 3, 2)), mask=np.ones((2, 2), bool))
