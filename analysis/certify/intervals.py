"""Sound interval arithmetic over a CasADi SX Function, vectorised over many boxes.

An `Interval` holds arrays ``lo``, ``hi`` (one entry per box) and a flag ``bad``
that is True where the operation may be undefined somewhere in the box (a log of a
non-positive number, a division by an interval containing 0, a square root of a
negative number, ...).  The bounds always enclose every *defined* value: this is the
"natural domain" extension of IEEE 1788 with a single decoration bit.  A verifier
that proves hi < 0 therefore proves the inequality at every point of the box where
the expression is defined, and the flag says whether that is every point.

Rounding.  NumPy's +, −, ×, ÷ and sqrt are correctly rounded (IEEE 754 round to
nearest, error ≤ ½ ulp), so one `np.nextafter` step outward after each of them gives
an enclosure of the exact real result.  log, exp and pow come from the platform libm,
which is not correctly rounded but is accurate to well below one ulp on glibc; they
are widened by `_LIBM_ULPS` ulps each way, which covers glibc's documented maximum
errors for these functions (≤ 1 ulp on x86-64) with margin.

`IntervalFunction(f)` walks ``f``'s instruction list once (``f.instruction_id(k)``,
``instruction_input``, ``instruction_output``, ``instruction_constant``) and then
evaluates it on arrays of boxes.  Comparisons return three-valued results: [1, 1]
(true on the whole box), [0, 0] (false on the whole box) or [0, 1] (unknown), and
``if_else_zero`` uses that to drop branches that the box never takes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

_INF = np.inf
_LIBM_ULPS = 4

FArr = NDArray[np.float64]


def _down(x: FArr) -> FArr:
    return np.nextafter(x, -_INF)


def _up(x: FArr) -> FArr:
    return np.nextafter(x, _INF)


def _widen(lo: FArr, hi: FArr, ulps: int = _LIBM_ULPS) -> tuple[FArr, FArr]:
    for _ in range(ulps):
        lo, hi = _down(lo), _up(hi)
    return lo, hi


@dataclass
class Interval:
    """Boxes [lo, hi] (arrays of one shape) with the may-be-undefined flag ``bad``."""

    lo: FArr
    hi: FArr
    bad: NDArray[np.bool_]

    @classmethod
    def of(cls, lo: ArrayLike, hi: ArrayLike | None = None) -> "Interval":
        lo = np.asarray(lo, dtype=float)
        hi = lo if hi is None else np.asarray(hi, dtype=float)
        lo, hi = np.broadcast_arrays(lo, hi)
        if np.any(lo > hi):
            raise ValueError("Interval.of: some lo > hi")
        return cls(lo.astype(float, copy=True), hi.astype(float, copy=True), np.zeros(lo.shape, bool))

    def contains(self, x: ArrayLike) -> NDArray[np.bool_]:
        x = np.asarray(x, dtype=float)
        return (self.lo <= x) & (x <= self.hi)


def _clean(lo: FArr, hi: FArr, bad: NDArray[np.bool_]) -> Interval:
    """NaN bounds (from inf − inf and the like) become the whole line and set bad."""
    nan = np.isnan(lo) | np.isnan(hi)
    if nan.any():
        lo = np.where(nan, -_INF, lo)
        hi = np.where(nan, _INF, hi)
        bad = bad | nan
    return Interval(lo, hi, bad)


# --- arithmetic -------------------------------------------------------------------

def _down_sum(x: FArr) -> FArr:
    # a floating-point sum that comes out exactly 0 is exact (underflow in + and − is
    # exact), so exact zeros stay exact: exactly-inactive terms must stay exactly 0
    return np.where(x == 0, x, _down(x))


def _up_sum(x: FArr) -> FArr:
    return np.where(x == 0, x, _up(x))


def add(a: Interval, b: Interval) -> Interval:
    fused = _fused_if_else(a, b)
    if fused is not None:
        return fused
    ca_, cb = getattr(a, "compared", None), getattr(b, "compared", None)
    if ca_ is not None and cb is not None and ca_[0] is cb[1] and ca_[1] is cb[0]:
        # CasADi differentiates fmax/fmin as (b ≤ a)/((b ≤ a) + (a ≤ b)): one of the two holds
        return Interval(np.maximum(a.lo + b.lo, 1.0), a.hi + b.hi, a.bad | b.bad)
    return _clean(_down_sum(a.lo + b.lo), _up_sum(a.hi + b.hi), a.bad | b.bad)


def sub(a: Interval, b: Interval) -> Interval:
    return _clean(_down_sum(a.lo - b.hi), _up_sum(a.hi - b.lo), a.bad | b.bad)


def neg(a: Interval) -> Interval:
    return Interval(-a.hi, -a.lo, a.bad.copy())


def twice(a: Interval) -> Interval:
    return Interval(2.0 * a.lo, 2.0 * a.hi, a.bad.copy())  # exact in binary floating point


def _products(a: Interval, b: Interval) -> tuple[FArr, FArr]:
    with np.errstate(invalid="ignore", over="ignore"):  # an overflow to ±inf still encloses the product
        p = np.stack([a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi])
    p = np.where(np.isnan(p), 0.0, p)  # 0·∞ = 0: the infinite end is never attained
    return p.min(axis=0), p.max(axis=0)


def mul(a: Interval, b: Interval) -> Interval:
    lo, hi = _products(a, b)
    # a product with an exactly-zero factor is exactly 0; any other product is rounded outward
    zero = ((a.lo == 0) & (a.hi == 0)) | ((b.lo == 0) & (b.hi == 0))
    return _clean(np.where(zero, 0.0, _down(lo)), np.where(zero, 0.0, _up(hi)), a.bad | b.bad)


def sq(a: Interval) -> Interval:
    lo2, hi2 = a.lo * a.lo, a.hi * a.hi
    straddle = (a.lo < 0) & (a.hi > 0)
    lo = np.where(straddle, 0.0, np.minimum(lo2, hi2))
    hi = np.maximum(lo2, hi2)
    return _clean(np.where(lo > 0, _down(lo), lo), _up(hi), a.bad.copy())


def inv(a: Interval) -> Interval:
    return div(Interval(np.ones_like(a.lo), np.ones_like(a.hi), np.zeros(a.lo.shape, bool)), a)


def div(a: Interval, b: Interval) -> Interval:
    zero_in = (b.lo <= 0) & (b.hi >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.stack([a.lo / b.lo, a.lo / b.hi, a.hi / b.lo, a.hi / b.hi])
    q = np.where(np.isnan(q), 0.0, q)  # ∞/∞ only occurs with unbounded inputs; hull below covers it
    lo, hi = _down(q.min(axis=0)), _up(q.max(axis=0))
    zero_num = (a.lo == 0) & (a.hi == 0)  # 0/b = 0 exactly
    lo, hi = np.where(zero_num, 0.0, lo), np.where(zero_num, 0.0, hi)
    lo = np.where(zero_in, -_INF, lo)
    hi = np.where(zero_in, _INF, hi)
    return _clean(lo, hi, a.bad | b.bad | zero_in)


def sqrt(a: Interval) -> Interval:
    bad = a.bad | (a.lo < 0)
    lo = np.sqrt(np.maximum(a.lo, 0.0))
    hi = np.sqrt(np.maximum(a.hi, 0.0))
    empty = a.hi < 0
    return _clean(np.where(empty, -_INF, np.maximum(_down(lo), 0.0)), np.where(empty, _INF, _up(hi)), bad)


def log(a: Interval) -> Interval:
    bad = a.bad | (a.lo <= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.log(np.maximum(a.lo, 0.0))
        hi = np.log(np.maximum(a.hi, 0.0))
    lo, hi = _widen(lo, hi)
    empty = a.hi <= 0
    return _clean(np.where(empty, -_INF, lo), np.where(empty, _INF, hi), bad)


def exp(a: Interval) -> Interval:
    with np.errstate(over="ignore"):
        lo, hi = _widen(np.exp(a.lo), np.exp(a.hi))
    return _clean(np.maximum(lo, 0.0), hi, a.bad.copy())


def _pow_const(a: Interval, c: float) -> Interval:
    """a**c for a constant exponent c (CasADi's constpow, and pow with a point exponent)."""
    if c == 0.0:
        return Interval(np.ones_like(a.lo), np.ones_like(a.hi), a.bad.copy())
    if c == 1.0:
        return Interval(a.lo.copy(), a.hi.copy(), a.bad.copy())
    if float(c).is_integer() and c > 0:
        n = int(c)
        with np.errstate(over="ignore"):
            plo, phi = np.power(a.lo, n), np.power(a.hi, n)
        if n % 2 == 1:  # odd: increasing on the whole line
            lo, hi = plo, phi
        else:
            straddle = (a.lo < 0) & (a.hi > 0)
            lo = np.where(straddle, 0.0, np.minimum(plo, phi))
            hi = np.maximum(plo, phi)
        lo, hi = _widen(lo, hi)
        # 0ⁿ = 0 exactly: keep exact zeros exact (an exactly-zero term must stay exactly 0).
        # The lower end is exactly 0 where it is 0ⁿ or an even power's minimum over [lo, 0];
        # the upper end only where it is 0ⁿ itself: [−2, 0]² is [0, 4], not [0, 0]
        even = n % 2 == 0
        lo = np.where((a.lo == 0) | (even & (a.hi == 0)), 0.0, lo)
        hi = np.where((a.hi == 0) & (~even | (a.lo == 0)), 0.0, hi)
        if n % 2 == 0:
            lo = np.maximum(lo, 0.0)  # an even power is never negative
        return _clean(lo, hi, a.bad.copy())
    if float(c).is_integer() and c < 0:
        return inv(_pow_const(a, -c))
    # non-integer exponent: defined for x ≥ 0 (x > 0 when c < 0)
    bad = a.bad | ((a.lo < 0) if c > 0 else (a.lo <= 0))
    x_lo, x_hi = np.maximum(a.lo, 0.0), np.maximum(a.hi, 0.0)
    with np.errstate(divide="ignore", over="ignore"):
        plo, phi = np.power(x_lo, c), np.power(x_hi, c)
    lo, hi = (plo, phi) if c > 0 else (phi, plo)
    lo, hi = _widen(lo, hi)
    empty = (a.hi < 0) if c > 0 else (a.hi <= 0)
    return _clean(np.where(empty, -_INF, np.maximum(lo, 0.0)), np.where(empty, _INF, hi), bad)


def power(a: Interval, b: Interval) -> Interval:
    """a**b; a point exponent goes through `_pow_const`, otherwise exp(b·log a) (a > 0)."""
    if np.all(b.lo == b.hi) and np.all(b.lo == b.lo.flat[0]) and not b.bad.any():
        return _pow_const(a, float(b.lo.flat[0]))
    out = exp(mul(b, log(a)))
    # a < 0 with an integer b has a real power of either sign that exp(b·log a) misses:
    # such boxes get the whole line (flagged)
    neg_base = a.lo < 0
    return Interval(np.where(neg_base, -_INF, out.lo), np.where(neg_base, _INF, out.hi), out.bad | b.bad | neg_base)


def fmax(a: Interval, b: Interval) -> Interval:
    return Interval(np.maximum(a.lo, b.lo), np.maximum(a.hi, b.hi), a.bad | b.bad)


def fmin(a: Interval, b: Interval) -> Interval:
    return Interval(np.minimum(a.lo, b.lo), np.minimum(a.hi, b.hi), a.bad | b.bad)


def fabs(a: Interval) -> Interval:
    straddle = (a.lo < 0) & (a.hi > 0)
    lo = np.where(straddle, 0.0, np.minimum(np.abs(a.lo), np.abs(a.hi)))
    return Interval(lo, np.maximum(np.abs(a.lo), np.abs(a.hi)), a.bad.copy())


def sign(a: Interval) -> Interval:
    return Interval(np.sign(a.lo), np.sign(a.hi), a.bad.copy())


# --- three-valued logic ------------------------------------------------------------

def _truth(true: NDArray[np.bool_], false: NDArray[np.bool_], bad: NDArray[np.bool_]) -> Interval:
    lo = np.where(true, 1.0, 0.0)
    hi = np.where(false, 0.0, 1.0)
    return Interval(lo, hi, bad)


def lt(a: Interval, b: Interval) -> Interval:
    return _truth(a.hi < b.lo, a.lo >= b.hi, a.bad | b.bad)


def le(a: Interval, b: Interval) -> Interval:
    out = _truth(a.hi <= b.lo, a.lo > b.hi, a.bad | b.bad)
    out.compared = (a, b)  # lets `add` see (a ≤ b) + (b ≤ a), which is ≥ 1
    return out


def eq(a: Interval, b: Interval) -> Interval:
    point = (a.lo == a.hi) & (b.lo == b.hi) & (a.lo == b.lo)
    return _truth(point, (a.hi < b.lo) | (b.hi < a.lo), a.bad | b.bad)


def ne(a: Interval, b: Interval) -> Interval:
    e = eq(a, b)
    return Interval(1.0 - e.hi, 1.0 - e.lo, e.bad)


def _nonzero(a: Interval) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(certainly nonzero, certainly zero) on each box."""
    return (a.lo > 0) | (a.hi < 0), (a.lo == 0) & (a.hi == 0)


def not_(a: Interval) -> Interval:
    nz, z = _nonzero(a)
    out = _truth(z, nz, a.bad.copy())
    out.negation_of = a  # lets `add` recognise CasADi's if_else (see _fused_if_else)
    return out


def and_(a: Interval, b: Interval) -> Interval:
    (anz, az), (bnz, bz) = _nonzero(a), _nonzero(b)
    return _truth(anz & bnz, az | bz, a.bad | b.bad)


def or_(a: Interval, b: Interval) -> Interval:
    (anz, az), (bnz, bz) = _nonzero(a), _nonzero(b)
    return _truth(anz | bnz, az & bz, a.bad | b.bad)


def if_else_zero(c: Interval, x: Interval) -> Interval:
    """c ? x : 0, with the branch x dropped where c is certainly false on the box."""
    nz, z = _nonzero(c)
    lo = np.where(z, 0.0, np.where(nz, x.lo, np.minimum(x.lo, 0.0)))
    hi = np.where(z, 0.0, np.where(nz, x.hi, np.maximum(x.hi, 0.0)))
    out = Interval(lo, hi, c.bad | (~z & x.bad))
    out.branch = (c, x)
    return out


def _fused_if_else(a: Interval, b: Interval) -> Interval | None:
    """CasADi writes if_else(c, x, y) as if_else_zero(c, x) + if_else_zero(!c, y).  Where
    c is unknown on a box, the sum of the two hulls with 0 is needlessly wide; the
    value is x or y, so the hull of x and y encloses it."""
    ba, bb = getattr(a, "branch", None), getattr(b, "branch", None)
    if ba is None or bb is None:
        return None
    if getattr(bb[0], "negation_of", None) is ba[0]:
        c, x, y = ba[0], ba[1], bb[1]
    elif getattr(ba[0], "negation_of", None) is bb[0]:
        c, x, y = bb[0], bb[1], ba[1]
    else:
        return None
    nz, z = _nonzero(c)
    lo = np.where(nz, x.lo, np.where(z, y.lo, np.minimum(x.lo, y.lo)))
    hi = np.where(nz, x.hi, np.where(z, y.hi, np.maximum(x.hi, y.hi)))
    return Interval(lo, hi, c.bad | (~z & x.bad) | (~nz & y.bad))


_UNARY: dict[int, Callable[[Interval], Interval]] = {
    ca.OP_NEG: neg, ca.OP_SQ: sq, ca.OP_TWICE: twice, ca.OP_SQRT: sqrt, ca.OP_LOG: log,
    ca.OP_EXP: exp, ca.OP_FABS: fabs, ca.OP_INV: inv, ca.OP_NOT: not_, ca.OP_SIGN: sign,
    ca.OP_ASSIGN: lambda a: Interval(a.lo.copy(), a.hi.copy(), a.bad.copy()),
}
_BINARY: dict[int, Callable[[Interval, Interval], Interval]] = {
    ca.OP_ADD: add, ca.OP_SUB: sub, ca.OP_MUL: mul, ca.OP_DIV: div, ca.OP_POW: power,
    ca.OP_CONSTPOW: power, ca.OP_FMAX: fmax, ca.OP_FMIN: fmin, ca.OP_LT: lt, ca.OP_LE: le,
    ca.OP_EQ: eq, ca.OP_NE: ne, ca.OP_AND: and_, ca.OP_OR: or_, ca.OP_IF_ELSE_ZERO: if_else_zero,
}
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


class UnsupportedOperation(ValueError):
    """The Function uses a CasADi operation this interval evaluator has no rule for."""


class IntervalFunction:
    """Interval evaluation of a dense-output CasADi SX Function over B boxes at once.

    ``f(inputs)`` takes one (lo, hi) pair per Function input, each an array shaped
    (n_elements_of_that_input, B) or broadcastable to it (column-major element order,
    as CasADi numbers them), and returns one `Interval` per output with arrays shaped
    (n_elements_of_that_output, B).
    """

    def __init__(self, f: ca.Function):
        if not f.is_a("SXFunction"):
            raise TypeError(f"IntervalFunction needs an SX Function, got {f.class_name()}")
        self.f = f
        self.n_work = f.sz_w()
        self.program: list[tuple] = []
        for k in range(f.n_instructions()):
            op = f.instruction_id(k)
            ins, outs = list(f.instruction_input(k)), list(f.instruction_output(k))
            if op == ca.OP_CONST:
                self.program.append((op, outs[0], float(f.instruction_constant(k))))
            elif op == ca.OP_INPUT:
                self.program.append((op, outs[0], ins[0], ins[1]))
            elif op == ca.OP_OUTPUT:
                self.program.append((op, ins[0], outs[0], outs[1]))
            elif op in _UNARY:
                self.program.append((op, outs[0], ins[0]))
            elif op in _BINARY:
                self.program.append((op, outs[0], ins[0], ins[1]))
            else:
                raise UnsupportedOperation(f"CasADi operation {_OP_NAMES.get(op, op)} has no interval rule")
        self.out_sizes = [f.nnz_out(i) for i in range(f.n_out())]
        for i in range(f.n_out()):
            if f.nnz_out(i) != f.numel_out(i):
                raise ValueError(f"output {f.name_out(i)} is sparse: densify it before interval evaluation")

    def __call__(self, inputs: Sequence[tuple[ArrayLike, ArrayLike]]) -> list[Interval]:
        if len(inputs) != self.f.n_in():
            raise ValueError(f"expected {self.f.n_in()} inputs, got {len(inputs)}")
        ins, B = [], 1
        for i, (lo, hi) in enumerate(inputs):
            lo, hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
            if lo.shape[0] != self.f.nnz_in(i) and lo.shape[0] != 1:
                raise ValueError(f"input {self.f.name_in(i)}: {lo.shape[0]} rows, expected {self.f.nnz_in(i)}")
            ins.append((lo, hi))
            B = max(B, lo.shape[1], hi.shape[1])
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._run(ins, B)

    def _run(self, ins: list, B: int) -> list[Interval]:
        w: list = [None] * self.n_work
        outs = [[None] * n for n in self.out_sizes]
        for instr in self.program:
            op = instr[0]
            if op == ca.OP_CONST:
                w[instr[1]] = Interval(np.full(B, instr[2]), np.full(B, instr[2]), np.zeros(B, bool))
            elif op == ca.OP_INPUT:
                lo, hi = ins[instr[2]]
                r = min(instr[3], lo.shape[0] - 1)
                w[instr[1]] = Interval(np.broadcast_to(lo[r], (B,)).astype(float),
                                       np.broadcast_to(hi[min(instr[3], hi.shape[0] - 1)], (B,)).astype(float),
                                       np.zeros(B, bool))
            elif op == ca.OP_OUTPUT:
                outs[instr[2]][instr[3]] = w[instr[1]]
            elif op in _UNARY:
                w[instr[1]] = _UNARY[op](w[instr[2]])
            else:
                w[instr[1]] = _BINARY[op](w[instr[2]], w[instr[3]])
        result = []
        for o in outs:
            result.append(Interval(np.stack([v.lo for v in o]), np.stack([v.hi for v in o]),
                                   np.stack([v.bad for v in o])))
        return result
