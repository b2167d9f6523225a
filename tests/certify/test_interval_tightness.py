"""Interval enclosures are tight, not only sound (an evaluator returning [−∞, ∞] encloses everything).

Per operation: the exact range of mul, div, log, pow (constant exponents), sqrt, exp and sq over a
box, computed at 40 digits by mpmath from the box's corners or ends (each is monotone in each
argument there), is overestimated by at most the rounding the module documents: one outward
step after a correctly rounded result (≤ 1.5 ulp of the exact end) for mul, div, sqrt, sq, and
the libm error plus _LIBM_ULPS = 4 steps (≤ 6 ulp) for log, exp, pow.

Composite: V_i (14) on small boxes.  To first order the true range of V over the box
|x_k − c_k| ≤ r is 2r Σ_k |∂V/∂x_k(c)| (a linear function's range over a box), which is also the
width of the mean-value form V(c) + ∇V(X)·(X − c) as r → 0.  The natural extension is wider by
dependency; measured ≈ 15× on V_i (each term alone 3–25×, and the scaled δ-norm of (13),
M·(Σ(t/M)^δ)^{1/δ}, triples the plain form's 5×), 90–365× in the bump band.  The test pins
1 ≤ width/(2rΣ|∂V|) ≤ the stated factor and linear convergence (the ratio does not grow as r
shrinks: an additive looseness would)."""

from __future__ import annotations

import math

import casadi as ca
import mpmath as mp
import numpy as np
import pytest

from analysis.certify import intervals as I
from analysis.certify.intervals import IntervalFunction
from safety.barriers import barrier_function, param_vector
from safety.params import BarrierParams

mp.mp.dps = 40
RNG_N = 400


def _boxes(rng, lo, hi, n=RNG_N, scale=None):
    """n random boxes inside [lo, hi], widths from 1e-8 to the whole range (log-uniform)."""
    w = 10.0 ** rng.uniform(-8, 0, n) * (hi - lo if scale is None else scale)
    a = rng.uniform(lo, hi - w)
    return a, a + w


def _ulp_excess(enc_lo, enc_hi, true_lo, true_hi):
    """How far the enclosure's ends lie outside the exact range, in ulps of the exact ends."""
    tl = np.array([float(v) for v in true_lo])
    th = np.array([float(v) for v in true_hi])
    below = np.array([float((mp.mpf(t) - mp.mpf(e))) for t, e in zip(true_lo, enc_lo)]) / np.spacing(np.abs(tl))
    above = np.array([float((mp.mpf(e) - mp.mpf(t))) for t, e in zip(true_hi, enc_hi)]) / np.spacing(np.abs(th))
    return below, above


def _iv(lo, hi):
    return I.Interval.of(lo, hi)


def _corners(f, a_lo, a_hi, b_lo, b_hi):
    lo, hi = [], []
    for al, ah, bl, bh in zip(a_lo, a_hi, b_lo, b_hi):
        c = [f(mp.mpf(x), mp.mpf(y)) for x in (al, ah) for y in (bl, bh)]
        lo.append(min(c))
        hi.append(max(c))
    return lo, hi


def _ends(f, lo, hi):
    vals = [(f(mp.mpf(a)), f(mp.mpf(b))) for a, b in zip(lo, hi)]
    return [min(v) for v in vals], [max(v) for v in vals]


def _check(enc, true_lo, true_hi, ulps):
    below, above = _ulp_excess(enc.lo, enc.hi, true_lo, true_hi)
    assert np.all(below >= 0) and np.all(above >= 0)          # sound
    assert below.max() <= ulps and above.max() <= ulps, (below.max(), above.max())   # tight


@pytest.mark.parametrize("signs", [(1, 1), (-1, 1), (0, 0)])   # positive, mixed, straddling zero
def test_mul_is_the_corner_hull(signs):
    rng = np.random.default_rng(1)
    shift = {1: 0.0, -1: -100.0, 0: -50.0}
    a_lo, a_hi = _boxes(rng, 0.0, 100.0)
    b_lo, b_hi = _boxes(rng, 0.0, 100.0)
    a_lo, a_hi = a_lo + shift[signs[0]], a_hi + shift[signs[0]]
    b_lo, b_hi = b_lo + shift[signs[1]], b_hi + shift[signs[1]]
    enc = I.mul(_iv(a_lo, a_hi), _iv(b_lo, b_hi))
    _check(enc, *_corners(lambda x, y: x * y, a_lo, a_hi, b_lo, b_hi), 1.5)


def test_div_is_the_corner_hull_away_from_zero():
    rng = np.random.default_rng(2)
    a_lo, a_hi = _boxes(rng, -50.0, 50.0)
    b_lo, b_hi = _boxes(rng, 0.01, 50.0)
    flip = rng.random(RNG_N) < 0.5   # half the divisors negative
    b_lo, b_hi = np.where(flip, -b_hi, b_lo), np.where(flip, -b_lo, b_hi)
    enc = I.div(_iv(a_lo, a_hi), _iv(b_lo, b_hi))
    assert not enc.bad.any()
    _check(enc, *_corners(lambda x, y: x / y, a_lo, a_hi, b_lo, b_hi), 1.5)


def test_div_by_an_interval_holding_zero_is_the_whole_line_and_flagged():
    enc = I.div(_iv([1.0], [2.0]), _iv([-1.0], [1.0]))
    assert enc.bad[0] and enc.lo[0] == -np.inf and enc.hi[0] == np.inf


@pytest.mark.parametrize("name,lo,hi,f,ulps", [
    ("log", 1e-6, 1e3, mp.log, 6), ("exp", -30.0, 30.0, mp.exp, 6), ("sqrt", 0.0, 1e4, mp.sqrt, 1.5),
])
def test_monotone_functions_are_their_end_values(name, lo, hi, f, ulps):
    rng = np.random.default_rng(3)
    a_lo, a_hi = _boxes(rng, lo, hi)
    if name == "log":   # keep away from log(1) = 0, where an ulp of the exact end is denormal-small
        keep = (a_hi < 0.9) | (a_lo > 1.1)
        a_lo, a_hi = a_lo[keep], a_hi[keep]
    if name == "sqrt":
        a_lo = np.maximum(a_lo, 1e-300)
    enc = getattr(I, name)(_iv(a_lo, a_hi))
    _check(enc, *_ends(f, a_lo, a_hi), ulps)


@pytest.mark.parametrize("c", [2.0, 3.0, 1 / 3, -2 / 3, 0.5, 2.5])
def test_constant_powers_are_their_end_values(c):
    """x^c on boxes of positive x (monotone there), and for integer c also across 0 (x² has its
    minimum 0 inside; x³ is increasing)."""
    rng = np.random.default_rng(4)
    a_lo, a_hi = _boxes(rng, 0.01, 20.0)
    if float(c).is_integer():
        a_lo, a_hi = a_lo - 10.0, a_hi - 10.0
    keep = np.abs(a_lo) > 1e-3
    a_lo, a_hi = a_lo[keep], a_hi[keep]
    enc = I._pow_const(_iv(a_lo, a_hi), c)

    def exact_range(lo, hi):
        vals = [mp.mpf(lo) ** mp.mpf(c), mp.mpf(hi) ** mp.mpf(c)]
        if c == 2.0 and lo < 0 < hi:
            vals.append(mp.mpf(0))
        return min(vals), max(vals)

    rng_ = [exact_range(a, b) for a, b in zip(a_lo, a_hi)]
    lo_t, hi_t = [r[0] for r in rng_], [r[1] for r in rng_]
    straddle = (a_lo < 0) & (a_hi > 0) & (c == 2.0)
    assert np.all(enc.lo[straddle] == 0.0)   # the minimum of x² is exactly 0
    rest = ~straddle
    _check(I.Interval(enc.lo[rest], enc.hi[rest], enc.bad[rest]), [lo_t[k] for k in np.flatnonzero(rest)],
           [hi_t[k] for k in np.flatnonzero(rest)], 6)


def test_the_function_evaluator_is_as_tight_as_the_ops():
    """IntervalFunction over a CasADi expression without repeated variables is the exact range up
    to rounding (a single-use expression has no dependency): x·y/(1 + z²) + log(w)."""
    x, y, z, w = (ca.SX.sym(n) for n in "xyzw")
    F = IntervalFunction(ca.Function("f", [x, y, z, w], [x * y / (1 + z**2) + ca.log(w)]))
    box = [(1.0, 1.5), (2.0, 2.25), (0.5, 0.75), (3.0, 4.0)]
    out = F([(np.array([[lo]]), np.array([[hi]])) for lo, hi in box])[0]
    # increasing in x, y, w, decreasing in z (z > 0): the range is at opposite corners
    lo = mp.mpf(1) * 2 / (1 + mp.mpf(0.75) ** 2) + mp.log(3)
    hi = mp.mpf(1.5) * mp.mpf(2.25) / (1 + mp.mpf(0.5) ** 2) + mp.log(4)
    assert out.lo[0, 0] <= lo and out.hi[0, 0] >= hi
    assert float(lo - out.lo[0, 0]) <= 1e-14 and float(out.hi[0, 0] - hi) <= 1e-14


P = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1)


def _v_width_ratio(centres, r):
    """width of V's enclosure over |x − c| ≤ r divided by the first-order range 2rΣ|∂V/∂x_k(c)|."""
    Fb = barrier_function(1, 3.0)
    IFb = IntervalFunction(Fb)
    c = np.asarray(centres, float).T
    Y, xh, d, m = np.array([[-3.0], [0.0]]), np.zeros((2, 1)), np.array([[0.0], [3.0]]), np.ones((1, 1))
    Pv = param_vector(P)[:, None]
    enc = IFb([(c - r, c + r), (xh, xh), (d, d), (Y, Y), (m, m), (Pv, Pv)])[0]
    _, g = Fb(c, xh, d, Y, m, Pv)
    first_order = 2 * r * np.abs(np.asarray(g)).sum(axis=0)
    return (enc.hi - enc.lo)[0] / first_order


# robot 0 (goal (0, 3)) around a human at 0 and a neighbour at (−3, 0): near the goal, beyond R_s
# of both, and in the human's bump band R_z < ‖x − x_h‖ < R_s
PLAIN = [[0.5, 3.5], [2.0, 7.0], [3.0, 1.0], [-6.5, 1.0], [8.0, 9.0]]
BAND = [[1.0, 4.5], [-1.5, 3.8]]


def test_barrier_enclosure_is_within_a_stated_factor_of_the_true_range():
    """≤ 20× the first-order range outside the bump band (measured 4.6–15); ≤ 400× inside it
    (measured 90 and 365): the cubic σ = ((A d + B) d + C) d + D in Horner form loses the
    cancellation of its terms, |3Ad²| + |2Bd| + |C| ≈ 18 against |σ'(4.6)| ≈ 0.49 for (3, 6)."""
    for centres, factor in ((PLAIN, 20.0), (BAND, 400.0)):
        for r in (1e-5, 1e-6):
            ratio = _v_width_ratio(centres, r)
            assert np.all(ratio >= 1.0 - 1e-3), ratio      # it encloses the range
            assert np.all(ratio <= factor), ratio          # and is not looser than measured
        coarse, fine = _v_width_ratio(centres, 1e-5), _v_width_ratio(centres, 1e-6)
        assert np.all(fine <= 1.1 * coarse), (coarse, fine)   # linear convergence: width ∝ r
