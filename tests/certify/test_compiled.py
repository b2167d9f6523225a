"""The compiled interval kernel against the interpreted reference and against mpmath.

Each operation is checked on random boxes: the enclosure of both evaluators holds the
exact value (mpmath at 60 digits, at a float point of the box) wherever the value is
defined, flags the box where it may be undefined, and the compiled enclosure contains
the interpreted one.  The closed loop's outputs are compared the same way on random boxes.
"""

import casadi as ca
import mpmath as mp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.certify.closed_loop import closed_loop
from analysis.certify.compiled import CompiledIntervalFunction
from analysis.certify.intervals import IntervalFunction
from safety.barriers import param_vector
from safety.params import BarrierParams

mp.mp.dps = 60
x, y = ca.SX.sym("x"), ca.SX.sym("y")


def _real(v):
    """An mpmath result as a real number, or None where the real function is undefined."""
    if isinstance(v, mp.mpc):
        return None if abs(v.imag) > 0 else v.real
    return v


def _mp_log(a):
    return None if a <= 0 else mp.log(a)


def _mp_pow(a, b):
    if a == 0 and b < 0:
        return None
    if a < 0 and b != int(b):
        return None
    return mp.power(a, b)


# (CasADi expression, exact reference in mpmath); None from the reference = undefined there
OPS = {
    "add": (x + y, lambda a, b: a + b), "sub": (x - y, lambda a, b: a - b), "mul": (x * y, lambda a, b: a * b),
    "div": (x / y, lambda a, b: None if b == 0 else a / b), "neg": (-x, lambda a, b: -a),
    "sq": (x**2, lambda a, b: a * a), "twice": (2 * x, lambda a, b: 2 * a),
    "sqrt": (ca.sqrt(x), lambda a, b: None if a < 0 else mp.sqrt(a)), "log": (ca.log(x), lambda a, b: _mp_log(a)),
    "exp": (ca.exp(x), lambda a, b: mp.exp(a)), "cube": (x**3, lambda a, b: a**3),
    "constpow2": (ca.constpow(x, 2.0), lambda a, b: a**2), "constpow4": (ca.constpow(x, 4.0), lambda a, b: a**4),
    "pow13": (x ** (1 / 3), lambda a, b: None if a < 0 else mp.power(a, mp.mpf(1 / 3))),
    "powm23": (x ** (-2 / 3), lambda a, b: None if a <= 0 else mp.power(a, mp.mpf(-2 / 3))),
    "pow_xy": (x**y, _mp_pow), "inv": (1 / x, lambda a, b: None if a == 0 else 1 / a),
    "fmax": (ca.fmax(x, y), lambda a, b: max(a, b)), "fmin": (ca.fmin(x, y), lambda a, b: min(a, b)),
    "fabs": (ca.fabs(x), lambda a, b: abs(a)), "sign": (ca.sign(x), lambda a, b: mp.sign(a)),
    "lt": (x < y, lambda a, b: int(a < b)), "le": (x <= y, lambda a, b: int(a <= b)),
    "eq": (x == y, lambda a, b: int(a == b)), "ne": (x != y, lambda a, b: int(a != b)),
    "not": (ca.logic_not(x < y), lambda a, b: int(not a < b)),
    "and": (ca.logic_and(x < 0, y > 0), lambda a, b: int(a < 0 and b > 0)),
    "or": (ca.logic_or(x < 0, y > 0), lambda a, b: int(a < 0 or b > 0)),
    "if_else": (ca.if_else(x < y, ca.log(ca.fabs(x) + 1), y**2), lambda a, b: mp.log(abs(a) + 1) if a < b else b * b),
    "fmax_grad": (ca.gradient(ca.fmax(x * y, x), x), None),  # derivative: checked against the reference only
    "nested": (ca.sqrt(ca.fabs(x * y) + 1) / (1 + ca.exp(-x)) - ca.if_else(y <= 0, x, ca.log(y + 1e-3)),
               lambda a, b: mp.sqrt(abs(a * b) + 1) / (1 + mp.exp(-a)) - (a if b <= 0 else mp.log(b + mp.mpf(1e-3)))),
}
FUN = {k: ca.Function(k, [x, y], [e]) for k, (e, _) in OPS.items()}
REF = {k: IntervalFunction(f) for k, f in FUN.items()}
CMP = {k: CompiledIntervalFunction(f) for k, f in FUN.items()}
bound = st.floats(-50, 50, allow_nan=False)


def _boxes(a, b, c, d):
    return [(np.array([[min(a, b)]]), np.array([[max(a, b)]])), (np.array([[min(c, d)]]), np.array([[max(c, d)]]))]


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(sorted(OPS)), bound, bound, bound, bound, st.floats(0, 1), st.floats(0, 1))
def test_both_evaluators_enclose_the_exact_value_and_compiled_contains_reference(name, a, b, c, d, s, t):
    box = _boxes(a, b, c, d)
    # a point of the box: lo + s·(hi − lo) rounds past hi when hi − lo rounds up (hi = −1e-19, lo = −1)
    px = float(np.clip(box[0][0][0, 0] + s * (box[0][1][0, 0] - box[0][0][0, 0]), box[0][0][0, 0], box[0][1][0, 0]))
    py = float(np.clip(box[1][0][0, 0] + t * (box[1][1][0, 0] - box[1][0][0, 0]), box[1][0][0, 0], box[1][1][0, 0]))
    ref, cmp_ = REF[name](box)[0], CMP[name](box)[0]
    # the compiled enclosure contains the reference's, and flags at least where it does
    assert cmp_.lo[0, 0] <= ref.lo[0, 0] and cmp_.hi[0, 0] >= ref.hi[0, 0], (name, box, ref, cmp_)
    assert cmp_.bad[0, 0] or not ref.bad[0, 0]
    exact = OPS[name][1]
    if exact is None:
        return
    v = _real(exact(mp.mpf(px), mp.mpf(py)))
    for out in (ref, cmp_):
        if v is None:  # undefined at a point of the box: the box must be flagged
            assert out.bad[0, 0], (name, px, py, out)
        else:
            assert mp.mpf(out.lo[0, 0]) <= v <= mp.mpf(out.hi[0, 0]), (name, px, py, v, out)


@pytest.mark.parametrize("evaluator", [IntervalFunction, CompiledIntervalFunction])
def test_even_power_of_an_interval_ending_at_zero(evaluator):
    """Regression: [−2, 0]² was [0, 0]; it is [0, 4] (and [−2, 0]⁴ = [0, 16], [−2, 0]³ = [−8, 0])."""
    for e, lo_true, hi_true in ((ca.constpow(x, 2.0), 0.0, 4.0), (ca.constpow(x, 4.0), 0.0, 16.0),
                                (ca.constpow(x, 3.0), -8.0, 0.0)):
        out = evaluator(ca.Function("p", [x], [e]))([(np.array([[-2.0]]), np.array([[0.0]]))])[0]
        assert out.lo[0, 0] <= lo_true and out.hi[0, 0] >= hi_true
        # tight: exact zeros stay exact, the other end within a few ulps
        assert out.lo[0, 0] == pytest.approx(lo_true, abs=1e-12) and out.hi[0, 0] == pytest.approx(hi_true, rel=1e-14)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 1.0), st.sampled_from([0.0, 0.4, 1.3]))
def test_closed_loop_compiled_contains_reference(seed, half, err):
    rng = np.random.default_rng(seed)
    cl = closed_loop(3, 3.0)
    p = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1)
    P, PL = param_vector(p), param_vector(p.with_(R=27.0, d_s=2.6, d_s_human=2.6))
    B = 300
    c = rng.uniform(-9, 9, (2, B))
    xh, d = np.zeros((2, 1)), np.array([[0.0], [3.0]])
    Y = np.array([[-3.0], [0.0], [0.0], [-3.0], [3.0], [0.0]])
    ins = [(c - half, c + half), (xh, xh), (d, d), (Y, Y), (c - half - err, c + half + err), (xh - err, xh + err),
           (Y - err, Y + err), (P[:, None], P[:, None]), (PL[:, None], PL[:, None]), (np.ones((1, 1)),) * 2]
    for r, k in zip(IntervalFunction(cl.F)(ins), CompiledIntervalFunction(cl.F)(ins)):
        assert np.all(k.lo <= r.lo) and np.all(k.hi >= r.hi)
        assert np.all(k.bad | ~r.bad)
        # and not needlessly wider: where the reference is finite, the two agree to 1e-6 relative
        fin = np.isfinite(r.lo) & np.isfinite(r.hi)
        scale = np.maximum(1.0, np.abs(r.hi[fin] - r.lo[fin]))
        assert np.all(np.abs(k.lo[fin] - r.lo[fin]) <= 1e-6 * scale)
        assert np.all(np.abs(k.hi[fin] - r.hi[fin]) <= 1e-6 * scale)
