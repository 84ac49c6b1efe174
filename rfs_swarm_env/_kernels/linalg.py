"""The one set of small dense linear-algebra helpers of the compiled kernels (numba, cached).

Every kernel of this package that factorises, solves, inverts or accumulates a log-sum-exp
calls these (numba inlines them), so each formula has one home:

- :func:`cholesky`: lower factor ``A = L L^T`` of a symmetric positive-definite ``A (d, d)``,
  any ``d``, with the reciprocal pivots ``inv[r] = 1 / L[r, r]``;
- :func:`forward_solve`, :func:`back_solve`: ``y = L^{-1} b`` (returns ``|y|^2``, the
  Mahalanobis form ``b^T A^{-1} b``) and ``x = L^{-T} y``;
- :func:`half_logdet`: ``sum_r ln L[r, r] = ln det(A) / 2``;
- :func:`cholesky_inverse` / :func:`spd_inverse`: ``A^{-1} = L^{-T} L^{-1}`` (symmetric);
  :func:`spd_inverses4` is its batched ``4 x 4`` variant (the same operations written out,
  bit for bit the same inverses, tested), which the merge's many small inverses run faster;
- :func:`cholesky_batch`: the factors of a batch ``P (n, d, d)``;
- :func:`matmul`: the dense product ``out = A B`` (a plain triple loop, no BLAS call);
- :func:`sym_add_product`: ``out[o] = A + X Y`` known to be symmetric (``F P F^T + Q``,
  ``H P H^T + R``), the lower triangle computed and mirrored;
- :func:`inverse2`: the closed-form inverse of a 2 x 2 SPD matrix (the measurement and
  position-marginal case), with its determinant;
- :func:`lse_add`, :func:`log_sum_exp_sum`, :func:`lse_push`: log-sum-exp accumulation.

Two pivot forms exist in the kernels and are kept bit for bit by the flag ``recip``:
``recip=False`` divides by the pivot (``L[r, c] = s / L[c, c]``), ``recip=True`` multiplies by
its reciprocal (``L[r, c] = s * inv[c]``, one division per row instead of one per entry).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the compile options of every kernel module: cached on disk, numpy's error model (a division
# by zero gives inf or nan instead of raising)
_NJIT = {"cache": True, "error_model": "numpy"}
_LOG_2PI = math.log(2.0 * math.pi)  # of the Gaussian normalisers


@njit(inline="always", **_NJIT)
def cholesky(A, L, inv, recip):
    """Lower Cholesky factor of a symmetric positive-definite ``A (d, d)``.

    Writes the factor into the lower triangle of ``L (d, d)`` (strict upper triangle zeroed)
    and the reciprocal pivots ``1 / L[r, r]`` into ``inv (d,)``. Only the lower triangle of
    ``A`` is read. Returns ``False`` on a non-positive pivot (``A`` not positive definite; ``L``
    is then partly written).

    .. math::  L_{rr} = \\sqrt{A_{rr} - \\sum_{k<r} L_{rk}^2}, \\quad
               L_{rc} = (A_{rc} - \\sum_{k<c} L_{rk} L_{ck}) / L_{cc} \\; (r > c)
    """
    d = A.shape[0]
    for r in range(d):
        for c in range(r + 1):
            s = A[r, c]
            for k in range(c):
                s -= L[r, k] * L[c, k]
            if r == c:
                if not s > 0.0:
                    return False
                L[r, r] = math.sqrt(s)
                inv[r] = 1.0 / L[r, r]
            elif recip:
                L[r, c] = s * inv[c]
            else:
                L[r, c] = s / L[c, c]
        for c in range(r + 1, d):
            L[r, c] = 0.0
    return True


@njit(inline="always", **_NJIT)
def forward_solve(L, inv, b, y, recip):
    """``y = L^{-1} b`` by forward substitution; returns ``|y|^2 = b^T A^{-1} b``.

    ``L, inv`` from :func:`cholesky` (same ``recip``), ``b, y (d,)``.
    """
    d = b.shape[0]
    total = 0.0
    for r in range(d):
        s = b[r]
        for k in range(r):
            s -= L[r, k] * y[k]
        y[r] = s * inv[r] if recip else s / L[r, r]
        total += y[r] * y[r]
    return total


@njit(inline="always", **_NJIT)
def back_solve(L, inv, y, x, recip):
    """``x = L^{-T} y`` by back substitution (so ``x = A^{-1} b`` after :func:`forward_solve`)."""
    d = y.shape[0]
    for r in range(d - 1, -1, -1):
        s = y[r]
        for k in range(r + 1, d):
            s -= L[k, r] * x[k]
        x[r] = s * inv[r] if recip else s / L[r, r]


@njit(inline="always", **_NJIT)
def half_logdet(L):
    """``sum_r ln L[r, r] = ln det(A) / 2`` for the factor ``L`` of ``A``."""
    total = 0.0
    for r in range(L.shape[0]):
        total += math.log(L[r, r])
    return total


@njit(inline="always", **_NJIT)
def cholesky_inverse(L, Linv, out):
    """``out = A^{-1} = L^{-T} L^{-1}`` (exactly symmetric) from the factor ``L`` of ``A``.

    ``Linv (d, d)`` is scratch (receives ``L^{-1}`` in its lower triangle).
    """
    d = L.shape[0]
    for c in range(d):
        Linv[c, c] = 1.0 / L[c, c]
        for r in range(c + 1, d):
            s = 0.0
            for k in range(c, r):
                s -= L[r, k] * Linv[k, c]
            Linv[r, c] = s / L[r, r]
    for r in range(d):
        for c in range(r + 1):
            s = 0.0
            for k in range(r, d):
                s += Linv[k, r] * Linv[k, c]
            out[r, c] = s
            out[c, r] = s


@njit(inline="always", **_NJIT)
def spd_inverse(A, out, L, Linv):
    """``out = A^{-1}`` for a symmetric positive-definite ``A (d, d)``; returns ``False`` if
    ``A`` is not positive definite. ``L, Linv (d, d)`` are scratch (``L`` receives the factor)."""
    if not cholesky(A, L, Linv[0], False):  # Linv's first row: pivot scratch until inverted
        return False
    cholesky_inverse(L, Linv, out)
    return True


@njit(**_NJIT)
def cholesky_batch(P, out):
    """Lower Cholesky factors of ``P (n, d, d)`` into ``out (n, d, d)`` (upper triangles zero);
    returns ``False`` if some ``P[i]`` is not positive definite."""
    inv = np.empty(P.shape[1])
    for i in range(P.shape[0]):
        if not cholesky(P[i], out[i], inv, False):
            return False
    return True


@njit(**_NJIT)  # a call, not inlined: inlined in a loop, numba's reference counting of the
def matmul(A, B, out):  # three arrays costs more than the call
    """``out = A B`` for ``A (n, k)``, ``B (k, m)``, ``out (n, m)`` (not aliasing ``A`` or
    ``B``); each entry summed from 0 in the order of ``k``."""
    for a in range(A.shape[0]):
        for b in range(B.shape[1]):
            acc = 0.0
            for c in range(A.shape[1]):
                acc += A[a, c] * B[c, b]
            out[a, b] = acc


@njit(**_NJIT)
def spd_inverses4(ctab, idx, n, inv, bad):
    """``inv[c] = ctab[c]^{-1}`` and ``bad[c]`` (not positive definite; ``inv[c]`` is then not
    used) for the ``4 x 4`` covariances ``c = idx[:n]``: the operations of
    :func:`spd_inverse` (Cholesky with division by the pivots,
    then ``L^{-T} L^{-1}``) in the same order, written out for ``d = 4`` over the lower
    triangles side by side, so that independent covariances share the divider (bit for bit
    the same inverses, tested)."""
    A = np.empty((10, n))  # lower triangles, row-major: 00 10 11 20 21 22 30 31 32 33
    for i in range(n):
        k = 0
        for r in range(4):
            for q in range(r + 1):
                A[k, i] = ctab[idx[i], r, q]
                k += 1
    O = np.empty((10, n))
    ok = np.empty(n, dtype=np.bool_)
    for i in range(n):
        s = A[0, i]
        g = s > 0.0
        l00 = math.sqrt(s)
        l10 = A[1, i] / l00
        s = A[2, i]
        s -= l10 * l10
        g &= s > 0.0
        l11 = math.sqrt(s)
        l20 = A[3, i] / l00
        s = A[4, i]
        s -= l20 * l10
        l21 = s / l11
        s = A[5, i]
        s -= l20 * l20
        s -= l21 * l21
        g &= s > 0.0
        l22 = math.sqrt(s)
        l30 = A[6, i] / l00
        s = A[7, i]
        s -= l30 * l10
        l31 = s / l11
        s = A[8, i]
        s -= l30 * l20
        s -= l31 * l21
        l32 = s / l22
        s = A[9, i]
        s -= l30 * l30
        s -= l31 * l31
        s -= l32 * l32
        g &= s > 0.0
        l33 = math.sqrt(s)
        m00 = 1.0 / l00  # L^{-1}, column by column
        s = 0.0
        s -= l10 * m00
        m10 = s / l11
        s = 0.0
        s -= l20 * m00
        s -= l21 * m10
        m20 = s / l22
        s = 0.0
        s -= l30 * m00
        s -= l31 * m10
        s -= l32 * m20
        m30 = s / l33
        m11 = 1.0 / l11
        s = 0.0
        s -= l21 * m11
        m21 = s / l22
        s = 0.0
        s -= l31 * m11
        s -= l32 * m21
        m31 = s / l33
        m22 = 1.0 / l22
        s = 0.0
        s -= l32 * m22
        m32 = s / l33
        m33 = 1.0 / l33
        O[0, i] = 0.0 + m00 * m00 + m10 * m10 + m20 * m20 + m30 * m30  # (L^{-T} L^{-1})_00
        O[1, i] = 0.0 + m10 * m11 + m20 * m21 + m30 * m31
        O[2, i] = 0.0 + m11 * m11 + m21 * m21 + m31 * m31
        O[3, i] = 0.0 + m20 * m22 + m30 * m32
        O[4, i] = 0.0 + m21 * m22 + m31 * m32
        O[5, i] = 0.0 + m22 * m22 + m32 * m32
        O[6, i] = 0.0 + m30 * m33
        O[7, i] = 0.0 + m31 * m33
        O[8, i] = 0.0 + m32 * m33
        O[9, i] = 0.0 + m33 * m33
        ok[i] = g
    for i in range(n):
        c = idx[i]
        bad[c] = not ok[i]
        k = 0
        for r in range(4):
            for q in range(r + 1):
                inv[c, r, q] = O[k, i]
                inv[c, q, r] = O[k, i]
                k += 1


@njit(inline="always", **_NJIT)
def sym_add_product(A, X, Y, out, o, n, k):
    """``out[o] = A + X Y`` for a result known to be symmetric: ``A (n, n)``, ``X (n, k)``,
    ``Y (k, n)``, ``out (>= o + 1, n, n)`` (indexed, no view of the row); entry ``(r, c)``,
    ``c <= r``, is ``A[r, c]`` plus the products summed in the order of ``k``, copied to
    ``(c, r)``."""
    for r in range(n):
        for c in range(r + 1):
            s = A[r, c]
            for q in range(k):
                s += X[r, q] * Y[q, c]
            out[o, r, c] = s
            out[o, c, r] = s


@njit(inline="always", **_NJIT)
def inverse2(c00, c01, c11, recip):
    """Closed-form inverse of the 2 x 2 symmetric ``C = [[c00, c01], [c01, c11]]``.

    Returns ``(ok, det, i00, i01, i11)``: ``ok`` is ``c00 > 0 and det > 0`` (``C`` positive
    definite); the entries are those of ``C^{-1}`` (``recip``: multiplied by ``1 / det``, else
    divided by ``det``). The entries are computed whatever ``ok``.
    """
    det = c00 * c11 - c01 * c01
    ok = det > 0.0 and c00 > 0.0
    if recip:
        inv = 1.0 / det
        return ok, det, c11 * inv, -c01 * inv, c00 * inv
    return ok, det, c11 / det, -c01 / det, c00 / det


@njit(inline="always", **_NJIT)
def lse_add(acc, x):
    """``ln(exp(acc) + exp(x))``, stable; either may be ``-inf``."""
    if x == -np.inf:
        return acc
    if acc == -np.inf:
        return x
    if acc > x:
        return acc + math.log1p(math.exp(x - acc))
    return x + math.log1p(math.exp(acc - x))


@njit(inline="always", **_NJIT)
def log_sum_exp_sum(a, b):
    """``ln sum_i exp(a_i + b_i)`` for ``a, b (n,)``, stable (one max, one pass of ``exp``);
    ``-inf`` when every term is."""
    n = a.shape[0]
    mx = -np.inf
    for i in range(n):
        t = a[i] + b[i]
        if t > mx:
            mx = t
    acc = 0.0
    for i in range(n):
        t = a[i] + b[i]
        if t > -np.inf:
            acc += math.exp(t - mx)
    return mx + math.log(acc) if acc > 0.0 else -np.inf


@njit(inline="always", **_NJIT)
def lse_push(run_max, run_sum, e, negligible):
    """One step of an online log-sum-exp ``ln sum exp(e)`` kept as ``run_max + ln run_sum``.

    Returns ``(run_max, run_sum, scale, weight)``: every running sum ``S`` weighted by the
    same terms (``S = sum exp(e - run_max) x``) is updated as ``S = S * scale + weight * x``.
    A term below ``exp(negligible)`` of the running sum (``>= 1``) is dropped (``weight = 0``).
    """
    if e > run_max:
        sc = math.exp(run_max - e)
        return e, run_sum * sc + 1.0, sc, 1.0
    if e - run_max > negligible:
        wt = math.exp(e - run_max)
        return run_max, run_sum + wt, 1.0, wt
    return run_max, run_sum, 1.0, 0.0


@njit(inline="always", **_NJIT)
def carve(buf, off, n):
    """The next ``n`` entries of the scratch buffer ``buf`` from ``off``: ``(view, off + n)``."""
    return buf[off : off + n], off + n


@njit(inline="always", **_NJIT)
def carve_array(buf, off, shape):
    """:func:`carve` of ``prod(shape)`` entries as an array of ``shape`` (a tuple of ints)."""
    n = 1
    for s in shape:
        n *= s
    view, off = carve(buf, off, n)
    return view.reshape(shape), off
