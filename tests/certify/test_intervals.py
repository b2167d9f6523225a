"""Interval enclosures contain the plain CasADi values of every expression they bound."""

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.certify import intervals as I
from analysis.certify.closed_loop import closed_loop
from analysis.certify.intervals import IntervalFunction
from safety.barriers import param_vector
from safety.params import BarrierParams

x, y = ca.SX.sym("x"), ca.SX.sym("y")
EXPRS = {
    "add": x + y, "sub": x - y, "mul": x * y, "div": x / y, "neg": -x, "sq": x**2, "twice": 2 * x,
    "sqrt": ca.sqrt(x), "log": ca.log(x), "exp": ca.exp(x), "cube": x**3, "pow13": x ** (1 / 3),
    "powm23": x ** (-2 / 3), "pow_xy": x**y, "inv": 1 / x, "fmax": ca.fmax(x, y), "fmin": ca.fmin(x, y),
    "fabs": ca.fabs(x), "lt": x < y, "le": x <= y, "eq": x == y, "ne": x != y, "not": ca.logic_not(x < y),
    "and": ca.logic_and(x < 0, y > 0), "or": ca.logic_or(x < 0, y > 0),
    "if_else": ca.if_else(x < y, ca.log(ca.fabs(x) + 1), y**2),
    "fmax_grad": ca.gradient(ca.fmax(x * y, x), x), "sign": ca.sign(x),
    "nested": ca.sqrt(ca.fabs(x * y) + 1) / (1 + ca.exp(-x)) - ca.if_else(y <= 0, x, ca.log(y + 1e-3)),
}
F = {k: ca.Function(k, [x, y], [e]) for k, e in EXPRS.items()}
IF = {k: IntervalFunction(f) for k, f in F.items()}

bound = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(EXPRS)), bound, bound, bound, bound, st.floats(0, 1), st.floats(0, 1))
def test_operations_enclose_point_values(name, a, b, c, d, s, t):
    xlo, xhi = min(a, b), max(a, b)
    ylo, yhi = min(c, d), max(c, d)
    # lo + s·(hi − lo) can round out of the box (lo = −1, hi = −3e-43, s = 1 gives 0): clip it in
    px, py = np.clip(xlo + s * (xhi - xlo), xlo, xhi), np.clip(ylo + t * (yhi - ylo), ylo, yhi)
    with np.errstate(all="ignore"):
        val = float(F[name](px, py))
    out = IF[name]([(np.array([[xlo]]), np.array([[xhi]])), (np.array([[ylo]]), np.array([[yhi]]))])[0]
    if np.isfinite(val):
        assert out.lo[0, 0] <= val <= out.hi[0, 0], (name, xlo, xhi, ylo, yhi, px, py, val, out)
    elif np.isinf(val) and not out.bad[0, 0]:  # a real value beyond the float range: the end is infinite
        assert (out.hi[0, 0] == np.inf) if val > 0 else (out.lo[0, 0] == -np.inf), (name, px, py, val, out)
    else:  # an undefined value (NaN) must be flagged
        assert out.bad[0, 0], (name, px, py, val)


def test_comparisons_are_three_valued():
    f = IF["lt"]
    lo = np.array([[0.0, 0.0, 0.0]])
    hi = np.array([[1.0, 1.0, 1.0]])
    out = f([(lo, hi), (np.array([[2.0, -1.0, 0.5]]), np.array([[3.0, -0.5, 0.7]]))])[0]
    assert out.lo.tolist() == [[1.0, 0.0, 0.0]] and out.hi.tolist() == [[1.0, 0.0, 1.0]]


def test_outward_rounding_strictly_encloses_inexact_results():
    one, three = I.Interval.of([1.0]), I.Interval.of([3.0])
    q = I.div(one, three)
    assert q.lo[0] < 1 / 3 < q.hi[0]
    assert I.add(I.Interval.of([0.1]), I.Interval.of([0.2])).hi[0] > 0.1 + 0.2


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 1.0), st.sampled_from([0.0, 0.4, 1.3]))
def test_closed_loop_enclosures_contain_sampled_values(seed, half, err):
    """Every output of the closed-loop Function (g, ∂g, ĝ, ∂ĝ, s, ∂s) on random boxes."""
    rng = np.random.default_rng(seed)
    cl = closed_loop(3, 3.0)
    IFc = IntervalFunction(cl.F)
    p = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1)
    P = param_vector(p)
    PL = param_vector(p.with_(R=27.0, d_s=2.6, d_s_human=2.6))
    B = 24
    c = rng.uniform(-9, 9, (2, B))
    xh = np.zeros((2, 1))
    d = np.array([[0.0], [3.0]])
    Y = np.array([[-3.0], [0.0], [0.0], [-3.0], [3.0], [0.0]])
    lo_x, hi_x = c - half, c + half
    lo_e, hi_e = lo_x - err, hi_x + err
    ins = [(lo_x, hi_x), (xh, xh), (d, d), (Y, Y), (lo_e, hi_e), (xh - err, xh + err), (Y - err, Y + err),
           (P[:, None], P[:, None]), (PL[:, None], PL[:, None]), (np.ones((1, 1)), np.ones((1, 1)))]
    enc = IFc(ins)
    for _ in range(4):
        px = np.clip(lo_x + rng.random((2, B)) * (hi_x - lo_x), lo_x, hi_x)   # rounding kept in the box
        pe = np.clip(px + rng.uniform(-err, err, (2, B)), lo_e, hi_e)
        ph = rng.uniform(-err, err, (2, 1))
        pY = Y + rng.uniform(-err, err, Y.shape)
        for k in range(B):
            with np.errstate(all="ignore"):
                vals = cl.F(px[:, k], xh, d, Y, pe[:, k], xh + ph, pY, P, PL, 1.0)
            for e, v in zip(enc, vals):
                v = np.asarray(v).ravel(order="F")
                fin = np.isfinite(v)
                inside = (e.lo[:, k] <= v) & (v <= e.hi[:, k])
                assert np.all(inside | ~fin | e.bad[:, k]), (k, v, e.lo[:, k], e.hi[:, k])
                assert np.all(inside[fin]), (k, v, e.lo[:, k], e.hi[:, k])
