"""Per-stream pseudorandom numbers for batched kernels (numba, cached on disk).

A batched simulator steps ``B`` independent swarms in one compiled pass. Each swarm draws from
its **own** stream, so that swarm ``b``'s trajectory depends on its own seed only: resetting or
reseeding swarm ``b`` never changes the numbers that the other swarms draw, and a swarm run
alone reproduces the same swarm run inside any batch. A :class:`numpy.random.Generator` cannot
be drawn from inside a compiled per-swarm loop, so the streams live here.

Streams
-------
A batch of streams is a C-contiguous ``np.ndarray`` of shape ``(B, 4)``, dtype ``uint64``: row
``b`` is the 256-bit state of stream ``b``. :func:`seed_streams` builds it from one seed per
row; :func:`seed_stream_row` (or ``streams[b] = seed_streams([seed])[0]``) reseeds one row.
Independent streams for a whole batch from one root seed:
``seed_streams(np.random.SeedSequence(root).spawn(B))``.

Draws
-----
- Scalar, ``@njit`` functions of ``(streams, b)`` that advance row ``b`` in place, for
  compiled callers: :func:`next_u64`, :func:`uniform`, :func:`uniform_open`,
  :func:`normal_pair`, :func:`normal`, :func:`poisson_one` (``(streams, b, lam)``).
- Fillers, Python functions over a compiled loop that is parallel over the streams:
  :func:`standard_normal`, :func:`random` (``(streams, out)``, ``out (B, ...) float64``) and
  :func:`poisson` (``(streams, lam, out)``, ``lam (B,) float64``, ``out (B,) int64``).
- Ragged draws, a count of records per stream: :mod:`rfs_swarm_env._kernels.random_ragged`.

Algorithms
----------
- **Generator**: xoshiro256** (Blackman & Vigna [1]_), period ``2**256 - 1``. With state
  ``s = (s0, s1, s2, s3)``, one step outputs ``rotl(5 s1, 7) * 9`` (arithmetic mod ``2**64``)
  and updates ``t = s1 << 17; s2 ^= s0; s3 ^= s1; s1 ^= s2; s0 ^= s3; s2 ^= t;
  s3 = rotl(s3, 45)``. The all-zero state is the one fixed point; seeding never yields it.
- **Seeding**: state = ``SeedSequence(seed).generate_state(4, np.uint64)``, numpy's hashing of
  the seed's entropy, so that nearby seeds give unrelated streams.
- **Uniform**: ``uniform = (x >> 11) * 2**-53`` in ``[0, 1)`` from the top 53 bits of one
  output ``x``; ``uniform_open = ((x >> 11) + 1) * 2**-53`` in ``(0, 1]`` (safe for logs).
- **Normal**: Marsaglia's polar method [3]_: ``v1 = 2 u1 - 1``, ``v2 = 2 u2 - 1`` from two
  :func:`uniform` outputs, redrawn until ``0 < s = v1^2 + v2^2 < 1``; then
  ``(v1, v2) sqrt(-2 log(s) / s)`` is a pair of independent standard normals (exact; on average
  ``4 / pi`` tries, 2.55 outputs per pair, and no trigonometric function). :func:`normal_pair`
  returns the pair; the fillers use both of its values, filling each record (or row) two
  entries at a time, the last entry of an odd-length record from the first value of a pair.
- **Poisson**: for ``lam < 10`` Knuth's multiplication method (the count of uniforms whose
  running product stays above ``exp(-lam)``); for ``lam >= 10`` Hörmann's transformed
  rejection with squeeze, PTRS [2]_ (constants as in the paper and in numpy's
  ``random_poisson_ptrs``). Both are exact; ``lam == 0`` returns 0 without drawing.

Reproducibility
---------------
Every function advances only the rows it is given, and a filler's row ``b`` depends only on
stream ``b``'s state, in C order of ``out[b]``: the fillers give identical results threaded or
serial (:mod:`rfs_swarm_env._kernels.threads`), for any batch composition, and equal to calling
the scalar functions row by row. The streams are not those of :mod:`numpy.random`.

References
----------
.. [1] D. Blackman and S. Vigna, "Scrambled linear pseudorandom number generators", ACM
   Transactions on Mathematical Software 47(4), 36:1--36:32, 2021.
.. [2] W. Hörmann, "The transformed rejection method for generating Poisson random
   variables", Insurance: Mathematics and Economics 12(1), 39--45, 1993.
.. [3] G. Marsaglia and T. A. Bray, "A convenient method for generating normal variables",
   SIAM Review 6(3), 260--264, 1964.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

import numpy as np
from numba import njit, prange

from rfs_swarm_env._kernels.checks import first_outside, first_zero_row
from rfs_swarm_env._kernels.threads import parallel_kernel

__all__ = [
    "POISSON_LAM_MAX",
    "next_u64",
    "normal",
    "normal_pair",
    "poisson",
    "poisson_one",
    "random",
    "seed_stream_row",
    "seed_streams",
    "standard_normal",
    "uniform",
    "uniform_open",
]

Seed = int | np.integer | np.random.SeedSequence | None

POISSON_LAM_MAX = float(np.iinfo(np.int64).max - np.sqrt(np.iinfo(np.int64).max) * 10)
"""Largest Poisson mean accepted (draws must fit in int64; numpy's bound)."""

# uint64 constants: mixing uint64 with int64 literals would promote to float64 in numba.
_U1 = np.uint64(1)
_U5 = np.uint64(5)
_U7 = np.uint64(7)
_U9 = np.uint64(9)
_U11 = np.uint64(11)
_U17 = np.uint64(17)
_U45 = np.uint64(45)
_U57 = np.uint64(64 - 7)
_U19 = np.uint64(64 - 45)
_TWO_M53 = 2.0**-53
_UINT64, _FLOAT64, _INT64 = np.dtype(np.uint64), np.dtype(np.float64), np.dtype(np.int64)
_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------- seeding
def _seed_state(index: int, seed: object) -> np.ndarray:
    """The ``(4,) uint64`` state of one stream from one seed (entry ``index`` of the list)."""
    if seed is None or isinstance(seed, np.random.SeedSequence):
        sequence = np.random.SeedSequence() if seed is None else seed
    elif isinstance(seed, bool | np.bool_) or not isinstance(seed, numbers.Integral):
        raise TypeError(
            f"seeds[{index}] must be an int >= 0, a numpy.random.SeedSequence or None, "
            f"got {seed!r} ({type(seed).__name__})"
        )
    elif seed < 0:
        raise ValueError(f"seeds[{index}] must be >= 0, got {seed!r}")
    else:
        sequence = np.random.SeedSequence(int(seed))
    state = np.asarray(sequence.generate_state(4, np.uint64), dtype=np.uint64)
    if not state.any():  # the generator's fixed point (probability 2**-256)
        state = np.asarray(sequence.generate_state(8, np.uint64)[4:], dtype=np.uint64)
        if not state.any():
            state = np.array([1, 0, 0, 0], dtype=np.uint64)
    return state


def seed_streams(seeds: Iterable[Seed]) -> np.ndarray:
    """The states of ``B`` streams, one per seed.

    Parameters
    ----------
    seeds : sequence of length B
        Each an int ``>= 0``, a :class:`numpy.random.SeedSequence` (e.g. from
        ``SeedSequence(root).spawn(B)``) or ``None`` (fresh OS entropy).

    Returns
    -------
    streams : (B, 4) uint64 ndarray, C-contiguous
        Row ``b`` = ``SeedSequence(seeds[b]).generate_state(4, np.uint64)`` (never all zero).

    Raises
    ------
    TypeError
        ``seeds`` is not a sequence, or an entry is a bool, a float or another type.
    ValueError
        An entry is a negative int.
    """
    if isinstance(seeds, str | bytes | numbers.Number | np.random.SeedSequence) or seeds is None:
        raise TypeError(f"seeds must be a sequence of seeds (one per stream), got {seeds!r}")
    entries = list(seeds)
    out = np.empty((len(entries), 4), dtype=np.uint64)
    for b, seed in enumerate(entries):
        out[b] = _seed_state(b, seed)
    return out


def seed_stream_row(streams: np.ndarray, b: int, seed: Seed) -> None:
    """Reseed row ``b`` of ``streams (B, 4) uint64`` in place; the other rows are untouched."""
    check_streams(streams)
    if isinstance(b, bool | np.bool_) or not isinstance(b, numbers.Integral):
        raise TypeError(f"b must be an int, got {b!r}")
    if not 0 <= b < streams.shape[0]:
        raise IndexError(f"b = {b} is out of range for {streams.shape[0]} streams")
    streams[b] = seed_streams([seed])[0]


def check_streams(streams: object) -> None:
    """Raise unless ``streams`` is a writeable C-contiguous (B, 4) uint64 array of seeded rows."""
    if not isinstance(streams, np.ndarray) or (
        streams.dtype is not _UINT64 and streams.dtype != _UINT64
    ):
        raise TypeError(
            f"streams must be a (B, 4) uint64 ndarray, got {type(streams).__name__}"
            + (f" of {streams.dtype}" if isinstance(streams, np.ndarray) else "")
        )
    if streams.ndim != 2 or streams.shape[1] != 4:
        raise ValueError(f"streams must have shape (B, 4), got {streams.shape}")
    flags = streams.flags
    if not (flags.c_contiguous and flags.writeable):
        raise ValueError("streams must be C-contiguous and writeable (the draws advance it)")
    if first_zero_row(streams) >= 0:
        zero = ~streams.any(axis=1)
        raise ValueError(
            f"stream rows {np.flatnonzero(zero).tolist()} are all zero (not seeded): "
            "use seed_streams"
        )


# --------------------------------------------------------------------------- scalar draws
@njit(cache=True, inline="always")
def _advance(state):
    """One xoshiro256** step of a state held in locals, ``state = (s0, s1, s2, s3)``
    (``uint64``): ``(output, new state)``. The one home of the generator's step:
    :func:`next_u64` loads a stream's row, steps it and stores it back; the uniform filler keeps
    a stream's state in locals over a whole row."""
    s0, s1, s2, s3 = state
    x = s1 * _U5
    result = ((x << _U7) | (x >> _U57)) * _U9
    t = s1 << _U17
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = (s3 << _U45) | (s3 >> _U19)
    return result, (s0, s1, s2, s3)


@njit(cache=True, inline="always")
def _load(streams, b):
    """Stream ``b``'s state as locals ``(s0, s1, s2, s3)``."""
    return streams[b, 0], streams[b, 1], streams[b, 2], streams[b, 3]


@njit(cache=True, inline="always")
def _store(streams, b, state):
    """Write the state ``(s0, s1, s2, s3)`` back to stream ``b``."""
    s0, s1, s2, s3 = state
    streams[b, 0] = s0
    streams[b, 1] = s1
    streams[b, 2] = s2
    streams[b, 3] = s3


@njit(cache=True, inline="always")
def _unit(x):
    """The uniform float64 in ``[0, 1)`` of one output ``x``: ``(x >> 11) 2**-53``."""
    return np.float64(x >> _U11) * _TWO_M53


@njit(cache=True)
def next_u64(streams, b):
    """The next raw 64-bit output of stream ``b`` (xoshiro256**); advances ``streams[b]``.

    ``streams`` is ``(B, 4) uint64``; returns a ``uint64``.
    """
    result, state = _advance(_load(streams, b))
    _store(streams, b, state)
    return result


@njit(cache=True)
def uniform(streams, b):
    """A uniform float64 in ``[0, 1)`` from stream ``b``: ``(x >> 11) 2**-53`` (one output)."""
    return _unit(next_u64(streams, b))


@njit(cache=True)
def uniform_open(streams, b):
    """A uniform float64 in ``(0, 1]`` from stream ``b``: ``((x >> 11) + 1) 2**-53``."""
    return np.float64((next_u64(streams, b) >> _U11) + _U1) * _TWO_M53


@njit(cache=True)
def normal_pair(streams, b):
    """Two independent standard normals from stream ``b`` (Marsaglia's polar method):
    ``(v1, v2) sqrt(-2 log(s) / s)`` for the first ``v = 2 u - 1`` pair of :func:`uniform`
    draws with ``0 < s = v1^2 + v2^2 < 1``."""
    while True:
        v1 = 2.0 * uniform(streams, b) - 1.0
        v2 = 2.0 * uniform(streams, b) - 1.0
        s = v1 * v1 + v2 * v2
        if 0.0 < s < 1.0:
            f = math.sqrt(-2.0 * math.log(s) / s)
            return v1 * f, v2 * f


@njit(cache=True)
def normal(streams, b):
    """A standard normal from stream ``b``: the first value of one :func:`normal_pair`."""
    return normal_pair(streams, b)[0]


@njit(cache=True, inline="always")
def fill_normals(streams, b, out, r):
    """Fill the record ``out[r, :]`` of a 2-D ``out`` with normals of stream ``b``, two entries
    per :func:`normal_pair` (the last entry of an odd-length record: the first value of a pair).
    Indexes ``out`` directly (no per-record view)."""
    n = out.shape[1]
    for j in range(0, n - 1, 2):
        z0, z1 = normal_pair(streams, b)
        out[r, j] = z0
        out[r, j + 1] = z1
    if n % 2 == 1:
        out[r, n - 1] = normal_pair(streams, b)[0]


@njit(cache=True)
def poisson_one(streams, b, lam):
    """A Poisson(``lam``) count (int64) from stream ``b``; ``lam`` finite in
    ``[0, POISSON_LAM_MAX]`` (else ValueError).

    ``lam == 0``: 0, no draw. ``lam < 10``: Knuth, ``min{k : u_1 ... u_{k+1} <= exp(-lam)}``.
    ``lam >= 10``: PTRS (Hörmann 1993), two uniforms per trial, acceptance about 0.9 or more.
    """
    if not (lam >= 0.0 and lam <= POISSON_LAM_MAX):
        raise ValueError("poisson: lam must be finite, >= 0 and <= POISSON_LAM_MAX")
    if lam == 0.0:
        return np.int64(0)
    if lam < 10.0:
        limit = math.exp(-lam)
        k = np.int64(0)
        p = uniform(streams, b)
        while p > limit:
            k += 1
            p *= uniform(streams, b)
        return k
    slam = math.sqrt(lam)
    loglam = math.log(lam)
    bb = 0.931 + 2.53 * slam
    a = -0.059 + 0.02483 * bb
    log_invalpha = math.log(1.1239 + 1.1328 / (bb - 3.4))
    vr = 0.9277 - 3.6224 / (bb - 2.0)
    while True:
        u = uniform(streams, b) - 0.5
        v = uniform(streams, b)
        us = 0.5 - abs(u)
        if us <= 0.0:  # u = -1/2 exactly (probability 2**-53): the hat is infinite there
            continue
        k = math.floor((2.0 * a / us + bb) * u + lam + 0.43)
        if us >= 0.07 and v <= vr:  # the squeeze: accepted without the pmf
            return np.int64(k)
        if k < 0.0 or (us < 0.013 and v > us):
            continue
        if math.log(v) + log_invalpha - math.log(a / (us * us) + bb) <= (
            -lam + k * loglam - math.lgamma(k + 1.0)
        ):
            return np.int64(k)


# ------------------------------------------------------------------------------ the fillers
@parallel_kernel(cache=True)
def _normal_rows(streams, out):
    """Row ``b`` of ``out (B, n)``: normals of stream ``b`` by :func:`fill_normals`."""
    for b in prange(out.shape[0]):
        fill_normals(streams, b, out, b)


@parallel_kernel(cache=True)
def _normal_records(streams, mask, out):
    """Records ``out[b n + i, :]`` (``out (B n, d)``, ``mask (B, n)``) with ``mask[b, i]``, in
    order: normals of stream ``b`` by :func:`fill_normals`, record by record; the other
    records are zero."""
    n = mask.shape[1]
    for b in prange(mask.shape[0]):
        for i in range(n):
            if mask[b, i]:
                fill_normals(streams, b, out, b * n + i)
            else:
                for j in range(out.shape[1]):
                    out[b * n + i, j] = 0.0


@njit(cache=True)
def _uniform_row(streams, b, out):
    """``out[b, :]`` = successive :func:`uniform` draws of stream ``b``, its state held in
    locals over the row (a call, not inlined: parfors would read the state tuple as a shape)."""
    state = _load(streams, b)
    for j in range(out.shape[1]):
        x, state = _advance(state)
        out[b, j] = _unit(x)
    _store(streams, b, state)


@parallel_kernel(cache=True)
def _uniform_rows(streams, out):
    """Row ``b`` of ``out (B, n)`` = ``n`` successive :func:`uniform` draws of stream ``b``."""
    for b in prange(out.shape[0]):
        _uniform_row(streams, b, out)


@parallel_kernel(cache=True)
def _poisson_rows(streams, lam, out):
    """``out[b]`` = one :func:`poisson_one` draw of stream ``b`` with mean ``lam[b]``."""
    for b in prange(out.shape[0]):
        out[b] = poisson_one(streams, b, lam[b])


def _rows(streams: np.ndarray, out: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Check ``streams`` and ``out (B, ...)``; ``out`` viewed as ``(B, n)``."""
    check_streams(streams)
    if not isinstance(out, np.ndarray) or (out.dtype is not dtype and out.dtype != dtype):
        raise TypeError(f"out must be a {np.dtype(dtype)} ndarray")
    shape = out.shape
    if not shape or shape[0] != streams.shape[0]:
        raise ValueError(
            f"out must have shape (B, ...) with B = {streams.shape[0]}, got {out.shape}"
        )
    flags = out.flags
    if not (flags.c_contiguous and flags.writeable):
        raise ValueError("out must be C-contiguous and writeable")
    return out.reshape(shape[0], math.prod(shape[1:]))


def standard_normal(
    streams: np.ndarray, out: np.ndarray, mask: np.ndarray | None = None
) -> np.ndarray:
    """Fill ``out (B, ...) float64`` with standard normals, row ``b`` from stream ``b`` (C order).

    Row ``b`` (``out[b]`` flattened in C order) is filled two entries per
    :func:`normal_pair` of stream ``b`` (an odd-length row's last entry: the first value of a
    pair), threaded or not; returns ``out``. With ``mask (B, n)`` (``out`` of shape
    ``(B, n, ...)``) only the records ``out[b, i]`` with ``mask[b, i]`` are drawn (the others
    are zero), each record filled in pairs the same way, in order: stream ``b`` advances by
    what its own records use (the alive agents' noise).
    """
    rows = _rows(streams, out, _FLOAT64)
    if mask is None:
        _normal_rows(streams, rows, work=rows.size, tasks=rows.shape[0])
        return out
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    if out.ndim < 2 or m.shape != out.shape[:2]:
        raise ValueError(f"mask must have shape {out.shape[:2]}, got {m.shape}")
    rec = out.reshape(out.shape[0] * out.shape[1], math.prod(out.shape[2:]))
    _normal_records(streams, m, rec, work=rows.size, tasks=rows.shape[0])
    return out


def random(streams: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Fill ``out (B, ...) float64`` with uniforms in ``[0, 1)``, row ``b`` from stream ``b``.

    Equal to :func:`uniform` applied row by row in C order; returns ``out``.
    """
    rows = _rows(streams, out, _FLOAT64)
    _uniform_rows(streams, rows, work=rows.size, tasks=rows.shape[0])
    return out


def check_means(lam: np.ndarray) -> None:
    """Raise unless every Poisson mean of ``lam (B,) float64`` is finite and in
    ``[0, POISSON_LAM_MAX]``."""
    i = first_outside(lam, 0.0, POISSON_LAM_MAX)
    if i >= 0:
        raise ValueError(
            f"lam must be finite, >= 0 and <= POISSON_LAM_MAX, got lam[{i}] = {float(lam[i])!r}"
        )


def poisson(streams: np.ndarray, lam: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Fill ``out (B,) int64`` with one Poisson(``lam[b]``) count per stream; returns ``out``.

    ``lam`` is ``(B,) float64``, finite, in ``[0, POISSON_LAM_MAX]``. Equal to
    ``out[b] = poisson_one(streams, b, lam[b])`` row by row.
    """
    _rows(streams, out, _INT64)
    lam = np.ascontiguousarray(lam, dtype=np.float64)
    if out.ndim != 1 or lam.shape != out.shape:
        raise ValueError(f"lam and out must both have shape (B,), got {lam.shape}, {out.shape}")
    check_means(lam)
    _poisson_rows(streams, lam, out, work=out.size, tasks=out.shape[0])
    return out
