"""The interval evaluator of `intervals` compiled: one Numba kernel runs a CasADi SX
Function's instruction list over every box, with the same outward rounding inline.

`intervals.IntervalFunction` stays the reference: it walks the instruction list in
Python with one NumPy call per operation and box array, which is exact about what each
rule does but spends most of its time in the interpreter.  Here the instruction list is
translated once into an integer program (`_Program`) and a single compiled kernel
(`_run`) executes it, instruction by instruction, over chunks of boxes; each operation's
inner loop is the scalar form of the NumPy rule in `intervals` (same `nextafter` steps,
same exact-zero rules, same three-valued logic).  Compiled once per machine (Numba's
cache), it serves every Function.

The reference's two pattern rules work on Python object identity (an `if_else` written
by CasADi as if_else_zero(c, x) + if_else_zero(!c, y); and (a ≤ b) + (b ≤ a) ≥ 1 in
the derivative of fmax/fmin).  Here they are found statically: every instruction writes
its own slot (single assignment), so "the same object" is "the same instruction", and
the fused operation reads slots that are never overwritten.

libm (log, exp, pow) is widened by one ulp more than in the reference, so that a libm
that differs from NumPy's by an ulp still leaves the compiled enclosure containing the
reference's (a test checks that containment op by op and on the closed loop).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Sequence

import casadi as ca
import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from .intervals import _LIBM_ULPS, Interval, UnsupportedOperation

_ULPS = _LIBM_ULPS + 1
# boxes (points) per pass over the program: its work arrays are (instructions × _CHUNK) — lo, hi and the
# flag, 17 bytes an entry: 1385 × 128 × 17 ≈ 3 MB for V_i's (g, H) stays nearer the 2 MB L2 than 256's
# 6 MB (the interval kernel ~12 % faster on 4000 boxes, certify paper-sim ~3 %); results are per box,
# whatever the chunk
_CHUNK = 128
# the floating-point kernel's work array is a third of the interval one's (8 bytes an entry, no flag): 256 points
# per pass (1270 × 256 × 8 ≈ 2.6 MB for V_i's g, H) ran Newton's evaluations 8 % faster than 128
_FLOAT_CHUNK = 256

# op codes of the program (not CasADi's numbering)
(CONST, INPUT, OUTPUT, ASSIGN, NEG, SQ, TWICE, SQRT, LOG, EXP, FABS, INV, NOT, SIGN, ADD, SUB, MUL, DIV,
 POW, FMAX, FMIN, LT, LE, EQ, NE, AND, OR, IF_ELSE_ZERO, FUSED_IF_ELSE, LE_PAIR) = range(30)

_FROM_CASADI = {
    ca.OP_ASSIGN: ASSIGN, ca.OP_NEG: NEG, ca.OP_SQ: SQ, ca.OP_TWICE: TWICE, ca.OP_SQRT: SQRT, ca.OP_LOG: LOG,
    ca.OP_EXP: EXP, ca.OP_FABS: FABS, ca.OP_INV: INV, ca.OP_NOT: NOT, ca.OP_SIGN: SIGN, ca.OP_ADD: ADD,
    ca.OP_SUB: SUB, ca.OP_MUL: MUL, ca.OP_DIV: DIV, ca.OP_POW: POW, ca.OP_CONSTPOW: POW, ca.OP_FMAX: FMAX,
    ca.OP_FMIN: FMIN, ca.OP_LT: LT, ca.OP_LE: LE, ca.OP_EQ: EQ, ca.OP_NE: NE, ca.OP_AND: AND, ca.OP_OR: OR,
    ca.OP_IF_ELSE_ZERO: IF_ELSE_ZERO,
}
_UNARY_OPS = {ASSIGN, NEG, SQ, TWICE, SQRT, LOG, EXP, FABS, INV, NOT, SIGN}
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


class _Program:
    """A Function's instructions as rows (op, a, b, c, row) over single-assignment slots.

    Slot k holds the value of instruction k.  a, b, c are argument slots (the fused
    if_else uses all three: c ? x : y); for INPUT, row is the row of the stacked input
    matrix; for OUTPUT, row is the row of the stacked output matrix; ``const`` holds
    CONST values."""

    def __init__(self, f: ca.Function):
        n = f.n_instructions()
        self.code = np.zeros((n, 5), np.int64)
        self.const = np.zeros(n)
        in_off = np.concatenate([[0], np.cumsum([f.nnz_in(i) for i in range(f.n_in())])]).astype(int)
        out_off = np.concatenate([[0], np.cumsum([f.nnz_out(i) for i in range(f.n_out())])]).astype(int)
        self.n_in, self.n_out = int(in_off[-1]), int(out_off[-1])
        latest: dict[int, int] = {}  # CasADi work register -> slot of the value it holds now
        kind: dict[int, tuple] = {}  # slot -> (op, argument slots) for the pattern rules
        for k in range(n):
            op = f.instruction_id(k)
            ins, outs = list(f.instruction_input(k)), list(f.instruction_output(k))
            if op == ca.OP_CONST:
                self.code[k] = (CONST, 0, 0, 0, 0)
                self.const[k] = float(f.instruction_constant(k))
                latest[outs[0]] = k
            elif op == ca.OP_INPUT:
                self.code[k] = (INPUT, 0, 0, 0, in_off[ins[0]] + ins[1])
                latest[outs[0]] = k
            elif op == ca.OP_OUTPUT:
                self.code[k] = (OUTPUT, latest[ins[0]], 0, 0, out_off[outs[0]] + outs[1])
            elif op in _FROM_CASADI:
                code = _FROM_CASADI[op]
                args = [latest[r] for r in (ins[:1] if code in _UNARY_OPS else ins[:2])]
                self.code[k] = self._pattern(code, args, kind)
                kind[k] = (code, tuple(args))
                latest[outs[0]] = k
            else:
                raise UnsupportedOperation(f"CasADi operation {_OP_NAMES.get(op, op)} has no interval rule")

    @staticmethod
    def _pattern(code: int, args: list[int], kind: dict) -> tuple:
        """The row of one operation, with `intervals.add`'s two pattern rules resolved statically."""
        a = args[0]
        b = args[1] if len(args) > 1 else 0
        if code == ADD:
            ka, kb = kind.get(a, (None, ())), kind.get(b, (None, ()))
            if ka[0] == IF_ELSE_ZERO and kb[0] == IF_ELSE_ZERO:
                (ca_, xa), (cb, xb) = ka[1], kb[1]
                if kind.get(cb, (None, ()))[0] == NOT and kind[cb][1][0] == ca_:
                    return (FUSED_IF_ELSE, ca_, xa, xb, 0)
                if kind.get(ca_, (None, ()))[0] == NOT and kind[ca_][1][0] == cb:
                    return (FUSED_IF_ELSE, cb, xb, xa, 0)
            if ka[0] == LE and kb[0] == LE and ka[1] == kb[1][::-1]:
                return (LE_PAIR, a, b, 0, 0)
        return (code, a, b, 0, 0)


class CompiledIntervalFunction:
    """Same interface and rules as `intervals.IntervalFunction`, evaluated by one compiled kernel.

    ``f(inputs)`` takes one (lo, hi) pair per input, each shaped (n_elements, B) or
    broadcastable to it, and returns one `Interval` per output shaped (n_elements, B)."""

    def __init__(self, f: ca.Function):
        if not f.is_a("SXFunction"):
            raise TypeError(f"CompiledIntervalFunction needs an SX Function, got {f.class_name()}")
        for i in range(f.n_out()):
            if f.nnz_out(i) != f.numel_out(i):
                raise ValueError(f"output {f.name_out(i)} is sparse: densify it before interval evaluation")
        self.f = f
        self.program = _Program(f)
        self.out_sizes = [f.nnz_out(i) for i in range(f.n_out())]
        self.nnz_in = [f.nnz_in(i) for i in range(f.n_in())]  # read once: each call asked CasADi per input

    def __call__(self, inputs: Sequence[tuple[ArrayLike, ArrayLike]]) -> list[Interval]:
        f, nnz = self.f, self.nnz_in
        if len(inputs) != len(nnz):
            raise ValueError(f"expected {len(nnz)} inputs, got {len(inputs)}")
        arrays = []
        for i, (lo, hi) in enumerate(inputs):
            lo, hi = _rows(lo), _rows(hi)
            if lo.shape[0] not in (nnz[i], 1):
                raise ValueError(f"input {f.name_in(i)}: {lo.shape[0]} rows, expected {nnz[i]}")
            arrays.append((lo, hi))
        B = max([1] + [max(lo.shape[1], hi.shape[1]) for lo, hi in arrays])
        in_lo, in_hi = np.empty((self.program.n_in, B)), np.empty((self.program.n_in, B))
        r = 0
        for i, (lo, hi) in enumerate(arrays):
            n = nnz[i]
            # the assignment broadcasts rows (n or 1) and columns (B or 1) as np.broadcast_to did, without its views
            in_lo[r:r + n] = lo if lo.shape[0] == n else lo[:1]
            in_hi[r:r + n] = hi if hi.shape[0] == n else hi[:1]
            r += n
        out_lo, out_hi = np.empty((self.program.n_out, B)), np.empty((self.program.n_out, B))
        out_bad = np.zeros((self.program.n_out, B), np.bool_)
        _run(self.program.code, self.program.const, in_lo, in_hi, out_lo, out_hi, out_bad, _CHUNK, _ULPS)
        result, r = [], 0
        for n in self.out_sizes:
            result.append(Interval(out_lo[r:r + n], out_hi[r:r + n], out_bad[r:r + n]))
            r += n
        return result


def _rows(a) -> np.ndarray:
    """np.atleast_2d(np.asarray(a, float)) without its calls for what is already a 2-D float array."""
    if type(a) is np.ndarray and a.ndim == 2 and a.dtype == np.float64:
        return a
    return np.atleast_2d(np.asarray(a, float))


@lru_cache(maxsize=32)
def compiled(f: ca.Function) -> CompiledIntervalFunction:
    """One CompiledIntervalFunction per Function object (the closed loops are cached too)."""
    return CompiledIntervalFunction(f)


# --- the kernel: scalar forms of the rules in `intervals` ------------------------------------
_INF = math.inf
_EPS = 2.0**-52  # |x|·2⁻⁵² is at least one ulp of x: x ± it, rounded to nearest, is a step outward
_TINY = 5e-324
_BIG = 1.7976931348623157e308


@njit(cache=True, inline="always", error_model="numpy")
def _down(x):
    """A float ≤ nextafter(x, −∞) (one or two ulps below x): sound and without a libm call."""
    if x == _INF:
        return _BIG
    if x == -_INF:
        return x
    return x - max(abs(x) * _EPS, _TINY)


@njit(cache=True, inline="always", error_model="numpy")
def _up(x):
    if x == -_INF:
        return -_BIG
    if x == _INF:
        return x
    return x + max(abs(x) * _EPS, _TINY)


@njit(cache=True, inline="always", error_model="numpy")
def _down_sum(x):
    return x if x == 0.0 else _down(x)


@njit(cache=True, inline="always", error_model="numpy")
def _up_sum(x):
    return x if x == 0.0 else _up(x)


@njit(cache=True, error_model="numpy")
def _pow_const(lo, hi, bad, c, ulps):
    """a**c for a point exponent c: the rules of intervals._pow_const on one box."""
    if c == 0.0:
        return 1.0, 1.0, bad
    if c == 1.0:
        return lo, hi, bad
    if c == math.floor(c) and c > 0:
        n = int(c)
        plo, phi = lo**n, hi**n
        if n % 2 == 1:
            L, H = plo, phi
        else:
            L = 0.0 if (lo < 0 and hi > 0) else min(plo, phi)
            H = max(plo, phi)
        for _ in range(ulps):
            L, H = _down(L), _up(H)
        # exact zeros stay exact: the end that is 0ⁿ (or the minimum 0 of an even power)
        if lo == 0.0 or (n % 2 == 0 and hi == 0.0):
            L = 0.0
        if hi == 0.0 and (n % 2 == 1 or lo == 0.0):
            H = 0.0
        if n % 2 == 0:
            L = max(L, 0.0)
        if math.isnan(L) or math.isnan(H):
            return -_INF, _INF, True
        return L, H, bad
    if c == math.floor(c) and c < 0:
        plo, phi, pbad = _pow_const(lo, hi, bad, -c, ulps)
        return _div(1.0, 1.0, False, plo, phi, pbad)
    b = bad or ((lo < 0) if c > 0 else (lo <= 0))
    xlo, xhi = max(lo, 0.0), max(hi, 0.0)
    plo, phi = xlo**c, xhi**c
    if c > 0:
        L, H = plo, phi
    else:
        L, H = phi, plo
    for _ in range(ulps):
        L, H = _down(L), _up(H)
    empty = (hi < 0) if c > 0 else (hi <= 0)
    if empty:
        L, H = -_INF, _INF
    else:
        L = max(L, 0.0)
    if math.isnan(L) or math.isnan(H):
        return -_INF, _INF, True
    return L, H, b


@njit(cache=True, inline="always", error_model="numpy")
def _div(alo, ahi, abad, blo, bhi, bbad):
    zero_in = blo <= 0.0 and bhi >= 0.0
    q1, q2, q3, q4 = alo / blo, alo / bhi, ahi / blo, ahi / bhi
    q1 = 0.0 if math.isnan(q1) else q1
    q2 = 0.0 if math.isnan(q2) else q2
    q3 = 0.0 if math.isnan(q3) else q3
    q4 = 0.0 if math.isnan(q4) else q4
    L, H = _down(min(q1, q2, q3, q4)), _up(max(q1, q2, q3, q4))
    if alo == 0.0 and ahi == 0.0:
        L, H = 0.0, 0.0
    if zero_in:
        L, H = -_INF, _INF
    b = abad or bbad or zero_in
    if math.isnan(L) or math.isnan(H):
        return -_INF, _INF, True
    return L, H, b


@njit(cache=True, inline="always", error_model="numpy")
def _mul(alo, ahi, abad, blo, bhi, bbad):
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    p1 = 0.0 if math.isnan(p1) else p1  # 0·∞ = 0: the infinite end is never attained
    p2 = 0.0 if math.isnan(p2) else p2
    p3 = 0.0 if math.isnan(p3) else p3
    p4 = 0.0 if math.isnan(p4) else p4
    if (alo == 0.0 and ahi == 0.0) or (blo == 0.0 and bhi == 0.0):
        return 0.0, 0.0, abad or bbad
    return _down(min(p1, p2, p3, p4)), _up(max(p1, p2, p3, p4)), abad or bbad


@njit(cache=True, inline="always", error_model="numpy")
def _log(lo, hi, bad, ulps):
    b = bad or lo <= 0.0
    if hi <= 0.0:
        return -_INF, _INF, b
    L = math.log(lo) if lo > 0.0 else -_INF
    H = math.log(hi)
    for _ in range(ulps):
        L, H = _down(L), _up(H)
    return L, H, b


@njit(cache=True, inline="always", error_model="numpy")
def _exp(lo, hi, bad, ulps):
    L, H = math.exp(lo), math.exp(hi)
    for _ in range(ulps):
        L, H = _down(L), _up(H)
    return max(L, 0.0), H, bad


@njit(cache=True, inline="always", error_model="numpy")
def _state(lo, hi):
    """(certainly nonzero, certainly zero) of a three-valued or numeric interval."""
    return (lo > 0.0) or (hi < 0.0), (lo == 0.0) and (hi == 0.0)


@njit(cache=True, inline="always", error_model="numpy")
def _store(wl, wh, wb, k, j, L, H, bad):
    if math.isnan(L) or math.isnan(H):  # inf − inf and the like: the whole line, flagged
        L, H, bad = -_INF, _INF, True
    wl[k, j] = L
    wh[k, j] = H
    wb[k, j] = bad


@njit(cache=True, error_model="numpy")
def _unary(op, wl, wh, wb, k, a, m, ulps):
    """One unary instruction over the m boxes of the chunk (one loop per rule)."""
    if op == ASSIGN:
        for j in range(m):
            wl[k, j], wh[k, j], wb[k, j] = wl[a, j], wh[a, j], wb[a, j]
    elif op == NEG:
        for j in range(m):
            wl[k, j], wh[k, j], wb[k, j] = -wh[a, j], -wl[a, j], wb[a, j]
    elif op == TWICE:
        for j in range(m):
            wl[k, j], wh[k, j], wb[k, j] = 2.0 * wl[a, j], 2.0 * wh[a, j], wb[a, j]
    elif op == SQ:
        for j in range(m):
            lo, hi = wl[a, j], wh[a, j]
            l2, h2 = lo * lo, hi * hi
            L = 0.0 if (lo < 0.0 and hi > 0.0) else min(l2, h2)
            _store(wl, wh, wb, k, j, _down(L) if L > 0.0 else L, _up(max(l2, h2)), wb[a, j])
    elif op == SQRT:
        for j in range(m):
            lo, hi = wl[a, j], wh[a, j]
            bad = wb[a, j] or lo < 0.0
            if hi < 0.0:
                _store(wl, wh, wb, k, j, -_INF, _INF, bad)
            else:
                _store(wl, wh, wb, k, j, max(_down(math.sqrt(max(lo, 0.0))), 0.0), _up(math.sqrt(hi)), bad)
    elif op == LOG:
        for j in range(m):
            L, H, bad = _log(wl[a, j], wh[a, j], wb[a, j], ulps)
            _store(wl, wh, wb, k, j, L, H, bad)
    elif op == EXP:
        for j in range(m):
            L, H, bad = _exp(wl[a, j], wh[a, j], wb[a, j], ulps)
            _store(wl, wh, wb, k, j, L, H, bad)
    elif op == FABS:
        for j in range(m):
            lo, hi = wl[a, j], wh[a, j]
            L = 0.0 if (lo < 0.0 and hi > 0.0) else min(abs(lo), abs(hi))
            wl[k, j], wh[k, j], wb[k, j] = L, max(abs(lo), abs(hi)), wb[a, j]
    elif op == INV:
        for j in range(m):
            L, H, bad = _div(1.0, 1.0, False, wl[a, j], wh[a, j], wb[a, j])
            _store(wl, wh, wb, k, j, L, H, bad)
    elif op == SIGN:
        for j in range(m):
            wl[k, j], wh[k, j], wb[k, j] = np.sign(wl[a, j]), np.sign(wh[a, j]), wb[a, j]
    elif op == NOT:
        for j in range(m):
            nz, z = _state(wl[a, j], wh[a, j])
            wl[k, j], wh[k, j], wb[k, j] = (1.0 if z else 0.0), (0.0 if nz else 1.0), wb[a, j]


@njit(cache=True, error_model="numpy")
def _binary(op, wl, wh, wb, k, a, b, c, m, ulps):
    """One binary (or fused three-slot) instruction over the m boxes of the chunk."""
    if op == ADD:
        for j in range(m):
            _store(wl, wh, wb, k, j, _down_sum(wl[a, j] + wl[b, j]), _up_sum(wh[a, j] + wh[b, j]),
                   wb[a, j] or wb[b, j])
    elif op == SUB:
        for j in range(m):
            _store(wl, wh, wb, k, j, _down_sum(wl[a, j] - wh[b, j]), _up_sum(wh[a, j] - wl[b, j]),
                   wb[a, j] or wb[b, j])
    elif op == MUL:
        for j in range(m):
            L, H, bad = _mul(wl[a, j], wh[a, j], wb[a, j], wl[b, j], wh[b, j], wb[b, j])
            _store(wl, wh, wb, k, j, L, H, bad)
    elif op == DIV:
        for j in range(m):
            L, H, bad = _div(wl[a, j], wh[a, j], wb[a, j], wl[b, j], wh[b, j], wb[b, j])
            _store(wl, wh, wb, k, j, L, H, bad)
    elif op == POW:
        for j in range(m):
            blo, bhi, bbad = wl[b, j], wh[b, j], wb[b, j]
            if blo == bhi and not bbad:
                L, H, bad = _pow_const(wl[a, j], wh[a, j], wb[a, j], blo, ulps)
            else:  # exp(b·log a)
                gl, gh, gb = _log(wl[a, j], wh[a, j], wb[a, j], ulps)
                ml, mh, mb = _mul(blo, bhi, bbad, gl, gh, gb)
                L, H, bad = _exp(ml, mh, mb, ulps)
                bad = bad or bbad
                if wl[a, j] < 0.0:  # a real power of a negative base: either sign (see intervals.power)
                    L, H, bad = -_INF, _INF, True
            _store(wl, wh, wb, k, j, L, H, bad)
    elif op == FMAX:
        for j in range(m):
            wl[k, j], wh[k, j], wb[k, j] = max(wl[a, j], wl[b, j]), max(wh[a, j], wh[b, j]), wb[a, j] or wb[b, j]
    elif op == FMIN:
        for j in range(m):
            wl[k, j], wh[k, j], wb[k, j] = min(wl[a, j], wl[b, j]), min(wh[a, j], wh[b, j]), wb[a, j] or wb[b, j]
    elif op == LT:
        for j in range(m):
            wl[k, j] = 1.0 if wh[a, j] < wl[b, j] else 0.0
            wh[k, j] = 0.0 if wl[a, j] >= wh[b, j] else 1.0
            wb[k, j] = wb[a, j] or wb[b, j]
    elif op == LE:
        for j in range(m):
            wl[k, j] = 1.0 if wh[a, j] <= wl[b, j] else 0.0
            wh[k, j] = 0.0 if wl[a, j] > wh[b, j] else 1.0
            wb[k, j] = wb[a, j] or wb[b, j]
    elif op == EQ or op == NE:
        for j in range(m):
            alo, ahi, blo, bhi = wl[a, j], wh[a, j], wl[b, j], wh[b, j]
            L = 1.0 if (alo == ahi and blo == bhi and alo == blo) else 0.0
            H = 0.0 if (ahi < blo or bhi < alo) else 1.0
            if op == NE:
                L, H = 1.0 - H, 1.0 - L
            wl[k, j], wh[k, j], wb[k, j] = L, H, wb[a, j] or wb[b, j]
    elif op == AND or op == OR:
        for j in range(m):
            anz, az = _state(wl[a, j], wh[a, j])
            bnz, bz = _state(wl[b, j], wh[b, j])
            if op == AND:
                t, f = anz and bnz, az or bz
            else:
                t, f = anz or bnz, az and bz
            wl[k, j], wh[k, j], wb[k, j] = (1.0 if t else 0.0), (0.0 if f else 1.0), wb[a, j] or wb[b, j]
    elif op == IF_ELSE_ZERO:
        for j in range(m):
            nz, z = _state(wl[a, j], wh[a, j])
            if z:
                L, H = 0.0, 0.0
            elif nz:
                L, H = wl[b, j], wh[b, j]
            else:
                L, H = min(wl[b, j], 0.0), max(wh[b, j], 0.0)
            wl[k, j], wh[k, j], wb[k, j] = L, H, wb[a, j] or ((not z) and wb[b, j])
    elif op == FUSED_IF_ELSE:  # a ? b : c
        for j in range(m):
            nz, z = _state(wl[a, j], wh[a, j])
            if nz:
                L, H = wl[b, j], wh[b, j]
            elif z:
                L, H = wl[c, j], wh[c, j]
            else:
                L, H = min(wl[b, j], wl[c, j]), max(wh[b, j], wh[c, j])
            wl[k, j], wh[k, j] = L, H
            wb[k, j] = wb[a, j] or ((not z) and wb[b, j]) or ((not nz) and wb[c, j])
    elif op == LE_PAIR:  # (x ≤ y) + (y ≤ x): one of the two holds
        for j in range(m):
            wl[k, j], wh[k, j] = max(wl[a, j] + wl[b, j], 1.0), wh[a, j] + wh[b, j]
            wb[k, j] = wb[a, j] or wb[b, j]


@njit(cache=True, error_model="numpy")
def _run(code, const, in_lo, in_hi, out_lo, out_hi, out_bad, chunk, ulps):
    n_ins = code.shape[0]
    B = in_lo.shape[1]
    wl = np.empty((n_ins, chunk))
    wh = np.empty((n_ins, chunk))
    wb = np.zeros((n_ins, chunk), np.bool_)
    for start in range(0, B, chunk):
        m = min(chunk, B - start)
        for k in range(n_ins):
            op, a, b, c, row = code[k, 0], code[k, 1], code[k, 2], code[k, 3], code[k, 4]
            if op == CONST:
                for j in range(m):
                    wl[k, j], wh[k, j], wb[k, j] = const[k], const[k], False
            elif op == INPUT:
                for j in range(m):
                    wl[k, j], wh[k, j], wb[k, j] = in_lo[row, start + j], in_hi[row, start + j], False
            elif op == OUTPUT:
                for j in range(m):
                    out_lo[row, start + j], out_hi[row, start + j] = wl[a, j], wh[a, j]
                    out_bad[row, start + j] = wb[a, j]
            elif op <= NOT or op == SIGN:
                _unary(op, wl, wh, wb, k, a, m, ulps)
            else:
                _binary(op, wl, wh, wb, k, a, b, c, m, ulps)
    return 0


# --- plain floating point: the same program, IEEE operations, CasADi's semantics -------------
class CompiledFloatFunction:
    """Plain (non-interval) evaluation of a dense-output SX Function at many points by one
    compiled kernel: the counterexample search's W and its gradient at thousands of points per
    call, ~10× faster than CasADi's virtual machine over a map.  Same numbers as CasADi's own
    evaluation (a test pins them), NaN where CasADi gives NaN.

    ``f(columns)`` takes one array per input shaped (n_elements, n) or (n_elements, 1)
    (broadcast), and returns one (n_elements, n) array per output."""

    def __init__(self, f: ca.Function):
        self.f = f
        self.program = _Program(f)
        self.out_sizes = [f.nnz_out(i) for i in range(f.n_out())]
        self.nnz_in = [f.nnz_in(i) for i in range(f.n_in())]

    def __call__(self, columns: Sequence[ArrayLike]) -> list[np.ndarray]:
        f = self.f
        cols = [_rows(c) for c in columns]
        n = max([1] + [c.shape[1] for c in cols])
        ins = np.empty((self.program.n_in, n))
        r = 0
        for i, c in enumerate(cols):
            m = self.nnz_in[i]
            if c.shape[0] != m:
                raise ValueError(f"input {f.name_in(i)}: {c.shape[0]} rows, expected {m}")
            ins[r:r + m] = c  # broadcast over the n points where c is one column
            r += m
        out = np.empty((self.program.n_out, n))
        _run_float(self.program.code, self.program.const, ins, out, _FLOAT_CHUNK)
        result, r = [], 0
        for m in self.out_sizes:
            result.append(out[r:r + m])
            r += m
        return result


@lru_cache(maxsize=32)
def compiled_float(f: ca.Function) -> CompiledFloatFunction:
    return CompiledFloatFunction(f)


@njit(cache=True, error_model="numpy")
def _float_op(op, w, k, a, b, c, m):
    """One instruction over the m points of the chunk, in IEEE double (CasADi's operations)."""
    if op == ASSIGN:
        for j in range(m):
            w[k, j] = w[a, j]
    elif op == NEG:
        for j in range(m):
            w[k, j] = -w[a, j]
    elif op == SQ:
        for j in range(m):
            w[k, j] = w[a, j] * w[a, j]
    elif op == TWICE:
        for j in range(m):
            w[k, j] = 2.0 * w[a, j]
    elif op == SQRT:
        for j in range(m):
            w[k, j] = math.sqrt(w[a, j]) if w[a, j] >= 0.0 else math.nan
    elif op == LOG:
        for j in range(m):
            v = w[a, j]
            w[k, j] = math.log(v) if v > 0.0 else (-math.inf if v == 0.0 else math.nan)
    elif op == EXP:
        for j in range(m):
            w[k, j] = math.exp(w[a, j])
    elif op == FABS:
        for j in range(m):
            w[k, j] = abs(w[a, j])
    elif op == INV:
        for j in range(m):
            w[k, j] = 1.0 / w[a, j]
    elif op == SIGN:
        for j in range(m):
            w[k, j] = np.sign(w[a, j])
    elif op == NOT:
        for j in range(m):
            w[k, j] = 1.0 if w[a, j] == 0.0 else 0.0
    elif op == ADD or op == LE_PAIR:
        for j in range(m):
            w[k, j] = w[a, j] + w[b, j]
    elif op == SUB:
        for j in range(m):
            w[k, j] = w[a, j] - w[b, j]
    elif op == MUL:
        for j in range(m):
            w[k, j] = w[a, j] * w[b, j]
    elif op == DIV:
        for j in range(m):
            w[k, j] = w[a, j] / w[b, j]
    elif op == POW:
        for j in range(m):
            w[k, j] = np.power(w[a, j], w[b, j])
    elif op == FMAX:
        for j in range(m):
            w[k, j] = np.fmax(w[a, j], w[b, j])
    elif op == FMIN:
        for j in range(m):
            w[k, j] = np.fmin(w[a, j], w[b, j])
    elif op == LT:
        for j in range(m):
            w[k, j] = 1.0 if w[a, j] < w[b, j] else 0.0
    elif op == LE:
        for j in range(m):
            w[k, j] = 1.0 if w[a, j] <= w[b, j] else 0.0
    elif op == EQ:
        for j in range(m):
            w[k, j] = 1.0 if w[a, j] == w[b, j] else 0.0
    elif op == NE:
        for j in range(m):
            w[k, j] = 1.0 if w[a, j] != w[b, j] else 0.0
    elif op == AND:
        for j in range(m):
            w[k, j] = 1.0 if (w[a, j] != 0.0 and w[b, j] != 0.0) else 0.0
    elif op == OR:
        for j in range(m):
            w[k, j] = 1.0 if (w[a, j] != 0.0 or w[b, j] != 0.0) else 0.0
    elif op == IF_ELSE_ZERO:
        for j in range(m):
            w[k, j] = w[b, j] if w[a, j] != 0.0 else 0.0
    elif op == FUSED_IF_ELSE:  # CasADi's if_else_zero(c, x) + if_else_zero(!c, y)
        for j in range(m):
            cnd = w[a, j]
            x = w[b, j] if cnd != 0.0 else 0.0
            y = w[c, j] if cnd == 0.0 else 0.0
            w[k, j] = x + y


@njit(cache=True, error_model="numpy")
def _run_float(code, const, ins, out, chunk):
    n_ins = code.shape[0]
    n = ins.shape[1]
    w = np.empty((n_ins, chunk))
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        for k in range(n_ins):
            op, a, b, c, row = code[k, 0], code[k, 1], code[k, 2], code[k, 3], code[k, 4]
            if op == CONST:
                for j in range(m):
                    w[k, j] = const[k]
            elif op == INPUT:
                for j in range(m):
                    w[k, j] = ins[row, start + j]
            elif op == OUTPUT:
                for j in range(m):
                    out[row, start + j] = w[a, j]
            else:
                _float_op(op, w, k, a, b, c, m)
    return 0
