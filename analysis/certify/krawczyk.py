"""Krawczyk's operator on many 2-D boxes in one compiled loop (the critical-point search's inner test).

    K(X) = c − Y g(c) + (I − Y H(X))(X − c),  Y ≈ mid(H(X))⁻¹   (`critical` module doc)

with exactly the interval arithmetic of `intervals` (add, sub, mul, `Interval.of` points, `_clean`):
every +, −, × rounded one ulp outward with `nextafter`, a sum that comes out exactly 0 kept exact, a
product with an exactly-zero factor exactly 0, 0·∞ = 0, and a NaN bound made the whole line.  The
same operations in the same order per box, so the bounds are bit for bit those of the NumPy
evaluation it replaces (`critical._krawczyk_operator_numpy`, kept as the reference a test compares
it with); what moved is the per-operation NumPy overhead (some 40 array operations per box row of
the exhaustive pass, 0.1 s per 10⁵ boxes).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True, inline="always")
def _dn(x):
    return np.nextafter(x, -np.inf)


@njit(cache=True, inline="always")
def _up(x):
    return np.nextafter(x, np.inf)


@njit(cache=True, inline="always")
def _clean(lo, hi):
    # intervals._clean: a NaN bound (∞ − ∞) makes the whole line
    if math.isnan(lo) or math.isnan(hi):
        return -np.inf, np.inf
    return lo, hi


@njit(cache=True, inline="always")
def _add(alo, ahi, blo, bhi):
    lo, hi = alo + blo, ahi + bhi
    lo = lo if lo == 0.0 else _dn(lo)  # an exact 0 sum is exact (intervals._down_sum)
    hi = hi if hi == 0.0 else _up(hi)
    return _clean(lo, hi)


@njit(cache=True, inline="always")
def _sub(alo, ahi, blo, bhi):
    lo, hi = alo - bhi, ahi - blo
    lo = lo if lo == 0.0 else _dn(lo)
    hi = hi if hi == 0.0 else _up(hi)
    return _clean(lo, hi)


@njit(cache=True, inline="always")
def _nz(p):
    return 0.0 if math.isnan(p) else p  # 0·∞ = 0: the infinite end is never attained


@njit(cache=True, inline="always")
def _mul(alo, ahi, blo, bhi):
    p1, p2, p3, p4 = _nz(alo * blo), _nz(alo * bhi), _nz(ahi * blo), _nz(ahi * bhi)
    lo, hi = min(min(p1, p2), min(p3, p4)), max(max(p1, p2), max(p3, p4))
    if (alo == 0.0 and ahi == 0.0) or (blo == 0.0 and bhi == 0.0):
        return 0.0, 0.0  # an exactly-zero factor: exactly 0
    return _clean(_dn(lo), _up(hi))


@njit(cache=True)
def _operator(lo, hi, c, gc_lo, gc_hi, H_lo, H_hi, P, Klo, Khi):
    """Per box k: K(X) (Klo, Khi rows) from X (lo, hi), its centre c, g(c) enclosed (gc, rows 0, 1),
    H over X (rows 0..3 column-major: H_rq in row r + 2q) and the point matrix Y (P rows 0..3, Y_rs
    in row r + 2s, already finite)."""
    n = lo.shape[0]
    for k in range(n):
        for r in range(2):
            # Y g(c) = Y_r0 g0 + Y_r1 g1
            a_lo, a_hi = _mul(P[r, k], P[r, k], gc_lo[0, k], gc_hi[0, k])
            b_lo, b_hi = _mul(P[r + 2, k], P[r + 2, k], gc_lo[1, k], gc_hi[1, k])
            yg_lo, yg_hi = _add(a_lo, a_hi, b_lo, b_hi)
            acc_lo, acc_hi = _sub(c[k, r], c[k, r], yg_lo, yg_hi)
            for q in range(2):
                # (I − Y H)_rq = δ_rq − (Y_r0 H_0q + Y_r1 H_1q)
                a_lo, a_hi = _mul(P[r, k], P[r, k], H_lo[2 * q, k], H_hi[2 * q, k])
                b_lo, b_hi = _mul(P[r + 2, k], P[r + 2, k], H_lo[1 + 2 * q, k], H_hi[1 + 2 * q, k])
                yh_lo, yh_hi = _add(a_lo, a_hi, b_lo, b_hi)
                d = 1.0 if r == q else 0.0
                m_lo, m_hi = _sub(d, d, yh_lo, yh_hi)
                dv_lo, dv_hi = _sub(lo[k, q], hi[k, q], c[k, q], c[k, q])  # X_q − c_q
                t_lo, t_hi = _mul(m_lo, m_hi, dv_lo, dv_hi)
                acc_lo, acc_hi = _add(acc_lo, acc_hi, t_lo, t_hi)
            Klo[k, r], Khi[k, r] = acc_lo, acc_hi
    return 0


def krawczyk_bounds(lo: NDArray, hi: NDArray, c: NDArray, gc_lo: NDArray, gc_hi: NDArray,
                    H_lo: NDArray, H_hi: NDArray, Y: NDArray) -> tuple[NDArray, NDArray]:
    """K(X)'s bounds (n, 2) for the boxes (rows of lo, hi; c their centres): gc (2, n) the enclosure of
    g(c), H (4, n, column-major) the enclosure of H over X, Y (4, n, column-major) the point inverse
    (entries not finite are taken as 0, as `critical`'s P() does: any Y is sound)."""
    P = np.ascontiguousarray(np.where(np.isfinite(Y), Y, 0.0), float)
    f = lambda a: np.ascontiguousarray(a, float)  # noqa: E731 - one layout: one compiled signature
    n = len(lo)
    Klo, Khi = np.empty((n, 2)), np.empty((n, 2))
    _operator(f(lo), f(hi), f(c), f(gc_lo), f(gc_hi), f(H_lo), f(H_hi), P, Klo, Khi)
    return Klo, Khi
