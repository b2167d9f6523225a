"""The Lyapunov-like barrier functions of Section III, defined once in CasADi.

For robot i with goal x_id = x_h + d_i (6):

* connectivity (2)–(7): c_i0 = R − ‖x_i − x0‖, b_i0 = −ln c_i0, recentred
  r_i0 = b_i0(x_i) − b_i0(x_id) − ∇b_i0(x_id)ᵀ(x_i − x_id) with ∇b_i0 from (5),
  V_i0 = r_i0²;
* collision (8)–(12) with a robot or the human at y: c = ‖x_i − y‖² − d_s²,
  q = −ln c(x_i, y) + ln c(x_id, y), V = σ(‖x_i − y‖)·q²;
* the C¹ bump σ (between (11) and (12)): 1 for d ≤ R_z, the cubic
  A d³ + B d² + C d + D on (R_z, R_s), 0 for d ≥ R_s, with
  A = −2/(R_z−R_s)³, B = 3(R_z+R_s)/(R_z−R_s)³, C = −6R_zR_s/(R_z−R_s)³,
  D = R_s²(3R_z−R_s)/(R_z−R_s)³ (the seed prints B = 3(R_z+R_s)³, a typo: only the
  value above gives σ(R_z)=1, σ(R_s)=0 and zero slope at both ends);
* v_i = (V_i0^δ + V_ih^δ + Σ_j V_ij^δ)^{1/δ} (13) and V_i = v_i/(1 + v_i) (14).

∇_{x_i}V_i comes from CasADi's automatic differentiation of that one expression.
The δ-norm in (13) is evaluated as M·(Σ (V_k/M)^δ)^{1/δ} with M = max_k V_k, which is
the same number but keeps the derivative finite where every term vanishes (at the
goal), where the plain form differentiates 0^{1/δ−1}.

Evaluation.  `value_and_gradient` runs one compiled pass over the robots: each term and
its gradient (connectivity, the human, every neighbour strictly within R_s) comes from
code generated from `connectivity_term` and `collision_term` by `safety.codegen` (the
CasADi instructions written out for Numba, `safety/barrier_terms.py`), and the terms are
combined per robot by (13)–(14) and the chain rule (`_combine`).  No neighbour slots are
padded: small teams take all pairs, larger ones compressed neighbour lists reused between
calls within a skin distance (`safety.neighbours`).  Tests pin the result to the CasADi
Function of `symbolic_barrier` to 1e-12 relative.

Domain.  The barriers are defined only where every logarithm has a positive argument
for the terms that are active.  `value_and_gradient` checks this first, in NumPy, and
raises `BarrierDomainError` naming the robot and the constraint rather than returning
a NaN: a robot on or beyond the boundary ‖x_i − x0‖ ≥ R, a goal on or beyond it, a
robot or the human within R_s at distance ≤ d_s, or an active neighbour (or the
human) within d_s of robot i's goal (then ln c(x_id, y) in (10) is undefined).
A neighbour beyond R_s has σ = 0 and contributes exactly nothing; it is not evaluated.

The norm in (2) is evaluated as sqrt(‖v‖² + 10⁻²⁴) so that (5) stays finite when the
goal sits exactly at x0; the change is below double precision for any ‖v‖ ≥ 10⁻⁴ m.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import casadi as ca
import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from . import barrier_terms as _terms
from .neighbours import SMALL_TEAM, Neighbours, VerletLists, nearest_all_pairs, nearest_distances, neighbour_lists
from .params import BarrierParams

_NORM_EPS2 = 1e-24
PARAM_NAMES = ("R", "x0x", "x0y", "d_s", "d_s_h", "R_z", "R_s")


class BarrierDomainError(ValueError):
    """A configuration lies outside the barriers' domain.

    Attributes: robot (0-based index), constraint (short name with the equation
    number), value and limit (the two numbers compared), other (the other robot's
    index, "human", or None).
    """

    def __init__(self, robot: int, constraint: str, value: float, limit: float, other: object = None,
                 count: int = 1):
        self.robot = int(robot)
        self.constraint = constraint
        self.value = float(value)
        self.limit = float(limit)
        self.other = other
        self.count = count
        who = "" if other is None else f" and {'robot ' + str(other) if isinstance(other, (int, np.integer)) else other}"
        more = f" ({count - 1} more violation(s))" if count > 1 else ""
        super().__init__(f"robot {self.robot}{who}: {constraint}: {self.value:.6g} vs limit {self.limit:.6g}{more}")


def param_vector(p: BarrierParams) -> NDArray[np.float64]:
    """The numeric parameter vector in the order of `PARAM_NAMES`."""
    return np.array([p.R, p.x0[0], p.x0[1], p.d_s, p.d_s_h, p.R_z, p.R_s], dtype=float)


def _norm(v: ca.SX) -> ca.SX:
    return ca.sqrt(ca.dot(v, v) + _NORM_EPS2)


def bump_expr(d: ca.SX, R_z: ca.SX, R_s: ca.SX) -> ca.SX:
    """σ(d) of the bump between (11) and (12), as a CasADi expression."""
    den = (R_z - R_s) ** 3
    A = -2.0 / den
    B = 3.0 * (R_z + R_s) / den
    C = -6.0 * R_z * R_s / den
    D = R_s**2 * (3.0 * R_z - R_s) / den
    cubic = ((A * d + B) * d + C) * d + D
    return ca.if_else(d <= R_z, 1.0, ca.if_else(d >= R_s, 0.0, cubic))


def bump(d: ArrayLike, R_z: float, R_s: float) -> NDArray[np.float64]:
    """σ(d) evaluated on an array of distances (NumPy, same formula as `bump_expr`)."""
    if not R_z < R_s:
        raise ValueError(f"R_z = {R_z}, R_s = {R_s}: the bump needs R_z < R_s")
    d = np.asarray(d, dtype=float)
    den = (R_z - R_s) ** 3
    A, B = -2.0 / den, 3.0 * (R_z + R_s) / den
    C, D = -6.0 * R_z * R_s / den, R_s**2 * (3.0 * R_z - R_s) / den
    cubic = ((A * d + B) * d + C) * d + D
    return np.where(d <= R_z, 1.0, np.where(d >= R_s, 0.0, cubic))


def connectivity_term(x: ca.SX, xd: ca.SX, R: ca.SX, x0: ca.SX) -> ca.SX:
    """V_i0 = r_i0² of (2)–(7)."""
    rx, rd = _norm(x - x0), _norm(xd - x0)
    b_x = -ca.log(R - rx)  # (3)
    b_d = -ca.log(R - rd)
    grad_b_d = (xd - x0) / (rd * (R - rd))  # (5)
    r = b_x - b_d - ca.dot(grad_b_d, x - xd)  # (4)
    return r**2  # (7)


def collision_term(x: ca.SX, xd: ca.SX, y: ca.SX, d_s: ca.SX, R_z: ca.SX, R_s: ca.SX) -> ca.SX:
    """V_ij = σ_ij·q_ij² of (8)–(12) for a robot or the human at y; exactly 0 beyond R_s."""
    diff = x - y
    dist = ca.sqrt(ca.dot(diff, diff))
    c_x = ca.dot(diff, diff) - d_s**2  # (8)
    c_d = ca.dot(xd - y, xd - y) - d_s**2
    q = -ca.log(c_x) + ca.log(c_d)  # (9)–(10)
    return ca.if_else(dist < R_s, bump_expr(dist, R_z, R_s) * q**2, 0.0)  # (11)–(12)


def delta_norm(terms: list[ca.SX], delta: float) -> ca.SX:
    """(Σ_k t_k^δ)^{1/δ} (13), scaled by the largest term so its derivative stays finite at 0."""
    M = terms[0]
    for t in terms[1:]:
        M = ca.fmax(M, t)
    Ms = ca.fmax(M, 1e-300)
    s = 0
    for t in terms:
        s = s + (t / Ms) ** delta
    return ca.if_else(M > 0, Ms * s ** (1.0 / delta), 0.0)


class SymbolicBarrier(NamedTuple):
    """Symbols and expressions of V_i for one robot with K neighbour slots.

    x, human, offset: 2×1; neighbours: 2×K; mask: 1×K (1 = slot used);
    params: 7×1 in the order of `PARAM_NAMES`; V: V_i of (14); grad: ∇_{x_i}V_i.
    terms: [V_i0, V_ih, V_i1 … V_iK] before (13).
    """

    x: ca.SX
    human: ca.SX
    offset: ca.SX
    neighbours: ca.SX
    mask: ca.SX
    params: ca.SX
    terms: list
    v: ca.SX
    V: ca.SX
    grad: ca.SX


def symbolic_barrier(K: int, delta: float) -> SymbolicBarrier:
    """Build V_i (14) for one robot with K neighbour slots and exponent δ (a constant)."""
    x = ca.SX.sym("x", 2)
    xh = ca.SX.sym("x_h", 2)
    off = ca.SX.sym("d", 2)
    Y = ca.SX.sym("Y", 2, K)
    mask = ca.SX.sym("mask", 1, K)
    P = ca.SX.sym("P", len(PARAM_NAMES))
    R, x0, d_s, d_s_h, R_z, R_s = P[0], P[1:3], P[3], P[4], P[5], P[6]
    xd = xh + off  # (6)
    terms = [connectivity_term(x, xd, R, x0), collision_term(x, xd, xh, d_s_h, R_z, R_s)]
    for k in range(K):
        terms.append(ca.if_else(mask[k] > 0, collision_term(x, xd, Y[:, k], d_s, R_z, R_s), 0.0))
    v = delta_norm(terms, float(delta))
    V = v / (1.0 + v)  # (14)
    return SymbolicBarrier(x, xh, off, Y, mask, P, terms, v, V, ca.gradient(V, x))


@lru_cache(maxsize=64)
def barrier_function(K: int, delta: float) -> ca.Function:
    """CasADi Function (x, x_h, d, Y, mask, P) -> (V, grad) for one robot."""
    s = symbolic_barrier(K, delta)
    return ca.Function(
        f"V_K{K}", [s.x, s.human, s.offset, s.neighbours, s.mask, s.params], [s.V, s.grad],
        ["x", "x_h", "d", "Y", "mask", "P"], ["V", "grad"],
    )


@njit(cache=True)
def _all_finite(a):
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True)
def _robot_outside(i, x, xh, off, R, x0x, x0y, d_s_h, R_s):
    """Robot i's own domain conditions of `_violations` fail (boundary, goal, human)."""
    gx, gy = xh[i, 0] + off[i, 0], xh[i, 1] + off[i, 1]
    if (x[i, 0] - x0x) ** 2 + (x[i, 1] - x0y) ** 2 >= R * R or (gx - x0x) ** 2 + (gy - x0y) ** 2 >= R * R:
        return True
    dh = (x[i, 0] - xh[i, 0]) ** 2 + (x[i, 1] - xh[i, 1]) ** 2
    return dh < R_s * R_s and min(dh, off[i, 0] ** 2 + off[i, 1] ** 2) <= d_s_h * d_s_h


@njit(cache=True)
def _robot_terms(i, x, xh, off, start, cols, all_pairs, R, x0x, x0y, d_s, d_s_h, R_z, R_s, check, t, g):
    """The terms of (13) for robot i and their gradients in x_i, into t and g (rows):
    V_i0, V_ih, then V_ij for the neighbours strictly within R_s in ascending j (the
    order of symbolic_barrier's slots).  Returns the number of terms, or −1 when `check`
    finds robot i outside the domain (the conditions of `_violations`, squared distances)."""
    if check and _robot_outside(i, x, xh, off, R, x0x, x0y, d_s_h, R_s):
        return -1
    xi0, xi1 = x[i, 0], x[i, 1]
    xd0, xd1 = xh[i, 0] + off[i, 0], xh[i, 1] + off[i, 1]  # (6)
    t[0], g[0, 0], g[0, 1] = _terms.connectivity_term(xi0, xi1, xd0, xd1, R, x0x, x0y)
    # The human's term is exactly 0 beyond R_s (the model's own test decides near R_s).
    if (xi0 - xh[i, 0]) ** 2 + (xi1 - xh[i, 1]) ** 2 < 1.0001 * R_s * R_s:
        t[1], g[1, 0], g[1, 1] = _terms.collision_term(xi0, xi1, xd0, xd1, xh[i, 0], xh[i, 1], d_s_h, R_z, R_s)
    else:
        t[1], g[1, 0], g[1, 1] = 0.0, 0.0, 0.0
    m = 2
    n = x.shape[0] if all_pairs else start[i + 1] - start[i]
    for k in range(n):
        j = k if all_pairs else cols[start[i] + k]
        yj0, yj1 = x[j, 0], x[j, 1]
        d2 = (yj0 - xi0) ** 2 + (yj1 - xi1) ** 2
        if j == i or d2 >= R_s * R_s:
            continue
        if check and (d2 <= d_s * d_s or (yj0 - xd0) ** 2 + (yj1 - xd1) ** 2 <= d_s * d_s):
            return -1
        t[m], g[m, 0], g[m, 1] = _terms.collision_term(xi0, xi1, xd0, xd1, yj0, yj1, d_s, R_z, R_s)
        m += 1
    return m


@njit(cache=True)
def _ipow(r, n):
    out = 1.0
    for _ in range(n):
        out *= r
    return out


@njit(cache=True)
def _combine(t, g, m, delta):
    """V_i (14) and ∇V_i from the terms of (13), in the scaled form of `delta_norm`:
    M = max_k t_k, s = Σ_k (t_k/M)^δ, v = M s^{1/δ}.  ∂v/∂t_k = (t_k/v)^{δ−1} =
    (t_k/M)^{δ−1} s^{1/δ−1} (the scale M cancels from v, so it has no derivative of its own),
    and ∇V = ∇v/(1 + v)².  v = 0 and ∇V = 0 where every term vanishes (at the goal)."""
    M = t[0]
    for k in range(1, m):
        M = max(M, t[k])
    if not M > 0.0:
        return 0.0, 0.0, 0.0
    Ms = max(M, 1e-300)
    n = int(delta)
    whole = n == delta and 1 <= n <= 8  # r^δ by multiplication: pow() dominated the pair cost
    s = 0.0
    for k in range(m):
        r = t[k] / Ms
        t[k] = r  # kept for the gradient
        s = s + (_ipow(r, n) if whole else r ** delta)
    v = Ms * s ** (1.0 / delta)
    gs = s ** (1.0 / delta - 1.0)
    g0 = g1 = 0.0
    for k in range(m):
        if t[k] > 0.0:
            a = (_ipow(t[k], n - 1) if whole else t[k] ** (delta - 1.0)) * gs
            g0 += a * g[k, 0]
            g1 += a * g[k, 1]
    w = 1.0 / ((1.0 + v) * (1.0 + v))
    return v / (1.0 + v), g0 * w, g1 * w


@njit(cache=True)
def _law_kernel(x, xh, off, start, cols, all_pairs, R, x0x, x0y, d_s, d_s_h, R_z, R_s, delta, check, V, grad):
    """V_i (14) and ∇_{x_i}V_i for every robot (one pass: domain test if `check`, terms,
    (13)–(14)).  Returns 0, 1 when some robot is outside the domain, 2 for non-finite input."""
    if not (_all_finite(x) and _all_finite(xh) and _all_finite(off)):
        return 2
    N = x.shape[0]
    most = N if all_pairs else 0
    if not all_pairs:
        for i in range(N):
            most = max(most, start[i + 1] - start[i])
    t = np.empty(most + 2)
    g = np.empty((most + 2, 2))
    for i in range(N):
        m = _robot_terms(i, x, xh, off, start, cols, all_pairs, R, x0x, x0y, d_s, d_s_h, R_z, R_s, check, t, g)
        if m < 0:
            return 1
        V[i], grad[i, 0], grad[i, 1] = _combine(t, g, m, delta)
    return 0


def barrier_distances(positions: ArrayLike, human: ArrayLike, x0: ArrayLike
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per robot: distance to the nearest other robot (inf for a lone robot), to the human
    ((2,) shared or (N, 2) per robot) and to the disc centre x0.  Called twice every
    integration substep, so one compiled call, linear in N at constant density
    (`neighbours.nearest_distances`: a cell grid, the same numbers as all pairs)."""
    x = np.ascontiguousarray(positions, dtype=float)
    xh = np.ascontiguousarray(human, dtype=float).reshape(-1, 2)
    if len(xh) not in (1, len(x)):
        raise ValueError(f"human: expected shape (2,) or ({len(x)}, 2), got {np.shape(human)}")
    out = np.empty(len(x)), np.empty(len(x)), np.empty(len(x))
    _distances(x, xh, np.ascontiguousarray(x0, dtype=float), *out)
    return out


@njit(cache=True)
def _distances(x, xh, x0, nearest, human, radius):
    """Into nearest, human, radius (filled here: see `safety.neighbours` on returned arrays)."""
    N = x.shape[0]
    finite = True
    for i in range(N):
        finite = finite and np.isfinite(x[i, 0]) and np.isfinite(x[i, 1])
    nearest[:] = nearest_distances(x) if finite else nearest_all_pairs(x)  # the grid needs finite rows
    for i in range(N):
        h = xh[i if xh.shape[0] > 1 else 0]
        human[i] = np.sqrt((x[i, 0] - h[0]) ** 2 + (x[i, 1] - h[1]) ** 2)
        radius[i] = np.sqrt((x[i, 0] - x0[0]) ** 2 + (x[i, 1] - x0[1]) ** 2)


def barrier_margins(positions: NDArray, human: NDArray, x0: ArrayLike, R: float, d_s: float, d_s_h: float
                    ) -> NDArray[np.float64]:
    """Per robot, its distance to the nearest barrier: min(R − ‖x_i − x0‖, ‖x_i − x_h‖ − d_s_h,
    (‖x_i − x_j‖ − d_s)/2 for its nearest neighbour j: both move); from `barrier_distances`'
    numbers in one compiled call (NaN where a distance is NaN, as NumPy's minimum)."""
    x = np.ascontiguousarray(positions, dtype=float)
    xh = np.ascontiguousarray(human, dtype=float).reshape(-1, 2)
    if len(xh) not in (1, len(x)):
        raise ValueError(f"human: expected shape (2,) or ({len(x)}, 2), got {np.shape(human)}")
    out = np.empty(len(x))
    _margins(x, xh, np.ascontiguousarray(x0, dtype=float), float(R), float(d_s), float(d_s_h), out)
    return out


@njit(cache=True, inline="always")
def _nan_min(a, b):
    """np.minimum for two floats: NaN when either is NaN."""
    return a if (a < b or a != a) else b


@njit(cache=True)
def _margins(x, xh, x0, R, d_s, d_s_h, out):
    n = x.shape[0]
    nearest, human, radius = np.empty(n), np.empty(n), np.empty(n)
    _distances(x, xh, x0, nearest, human, radius)
    for i in range(n):
        out[i] = _nan_min(_nan_min(R - radius[i], human[i] - d_s_h), 0.5 * (nearest[i] - d_s))


def compile_kernels() -> None:
    """Compile (or load from Numba's cache) the compiled helpers now, so that a real-time loop
    (flight) does not pay the first call's compilation inside a control period."""
    p = BarrierParams(R=1e3, d_s=1.0, R_z=2.0, R_s=6.0)
    for n in (2, SMALL_TEAM + 1):  # the all-pairs and the neighbour-list paths
        x = np.column_stack([np.zeros(n), 4.0 * np.arange(n)])  # a line of robots 4 m apart, at their goals
        value_and_gradient(x, [3.0, 0.0], x - [3.0, 0.0], p)
        barrier_distances(x, [3.0, 0.0], np.zeros(2))
        barrier_margins(x, np.array([3.0, 0.0]), np.zeros(2), p.R, p.d_s, p.d_s_h)


def _as_per_robot(a: ArrayLike, N: int, name: str) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=float)
    if arr.shape == (2,):
        arr = np.broadcast_to(arr, (N, 2))
    if arr.shape != (N, 2):
        raise ValueError(f"{name}: expected shape (2,) or ({N}, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise ValueError(f"{name}: row {bad} is not finite ({arr[bad]})")
    return arr


def constraint_value(err: BarrierDomainError, positions: ArrayLike, human: ArrayLike, offsets: ArrayLike,
                     x0: ArrayLike) -> tuple[float, bool]:
    """The quantity ``err`` compared, evaluated at other positions (the true or the measured
    ones, where ``err`` came from the estimates), and whether it is inside the domain there."""
    x, xh = np.asarray(positions, float), np.asarray(human, float)
    i, c = err.robot, err.constraint
    goal = xh + np.asarray(offsets, float)[i]
    other = x[err.other] if isinstance(err.other, (int, np.integer)) else xh
    point = goal if "goal" in c.split(":")[0] else x[i]
    centre = np.asarray(x0, float) if c.startswith("connectivity") else other
    value = float(np.linalg.norm(point - centre))
    return value, (value < err.limit) if c.startswith("connectivity") else (value > err.limit)


def domain_violations(positions, human, offsets, p: BarrierParams, nb: Neighbours | None = None):
    """Every violated domain condition, as a list of `BarrierDomainError` (empty when inside)."""
    x = np.asarray(positions, dtype=float)
    N = len(x)
    return _violations(x, _as_per_robot(human, N, "human"), _as_per_robot(offsets, N, "offsets"), p,
                       nb or neighbour_lists(x, p.R_s))


def _inside(x, xh, off, p: BarrierParams, nb: Neighbours) -> bool:
    """The compiled domain test of `value_and_gradient` (squared distances): True when every
    condition of `_violations` holds."""
    N = len(x)
    V, grad = np.empty(N), np.empty((N, 2))
    return _law_kernel(*_kernel_args(x, xh, off, nb.start, nb.cols, False, p), True, V, grad) == 0


def _violations(x, xh, off, p: BarrierParams, nb: Neighbours) -> list[BarrierDomainError]:
    xd = xh + off
    x0 = np.asarray(p.x0)
    r = np.sqrt(np.einsum("ij,ij->i", x - x0, x - x0))
    rd = np.sqrt(np.einsum("ij,ij->i", xd - x0, xd - x0))
    dh = np.sqrt(np.einsum("ij,ij->i", x - xh, x - xh))
    dgh = np.sqrt(np.einsum("ij,ij->i", off, off))
    index = nb.index
    used = index >= 0
    Y = x[np.maximum(index, 0)]
    dij = np.where(used, np.sqrt(np.einsum("ikj,ikj->ik", Y - x[:, None, :], Y - x[:, None, :])), np.inf)
    dgj = np.where(used, np.sqrt(np.einsum("ikj,ikj->ik", Y - xd[:, None, :], Y - xd[:, None, :])), np.inf)
    near_h = dh < p.R_s
    checks = [
        (r >= p.R, "connectivity (2): ‖x_i − x0‖ < R", r, p.R, None),
        (rd >= p.R, "connectivity (2) at the goal: ‖x_id − x0‖ < R", rd, p.R, None),
        (near_h & (dh <= p.d_s_h), "human collision (8): ‖x_i − x_h‖ > d_s", dh, p.d_s_h, "human"),
        (near_h & (dgh <= p.d_s_h), "goal inside the human's safety disc (10): ‖x_id − x_h‖ > d_s", dgh, p.d_s_h,
         "human"),
    ]
    pair_checks = [(dij <= p.d_s, dij, "robot collision (8): ‖x_i − x_j‖ > d_s"),
                   (dgj <= p.d_s, dgj, "goal inside a neighbour's safety disc (10): ‖x_id − x_j‖ > d_s")]
    if not (any(c[0].any() for c in checks) or any(c[0].any() for c in pair_checks)):
        return []
    out: list[BarrierDomainError] = []
    for bad, name, value, limit, other in checks:
        out.extend(BarrierDomainError(i, name, value[i], limit, other) for i in np.flatnonzero(bad))
    for bad, dist, name in pair_checks:
        for i, k in zip(*np.nonzero(bad)):
            out.append(BarrierDomainError(i, name, dist[i, k], p.d_s, int(index[i, k])))
    return out


# Large teams reuse candidate lists between calls (substeps move robots little): lists within
# R_s + skin while no robot moved more than skin/2, filtered by the current distance in the
# kernel, give exactly the fresh lists (`neighbours.VerletLists`).  Keyed by (N, R_s); a list
# handed to another team of the same size is still valid for it by the same test.
_VERLET: dict[tuple[int, float], VerletLists] = {}
_NO_LIST = np.zeros(1, np.int64)


def _candidate_lists(x: NDArray[np.float64], R_s: float) -> Neighbours:
    key = (len(x), R_s)
    lists = _VERLET.get(key)
    if lists is None:
        if len(_VERLET) > 16:
            _VERLET.clear()
        lists = _VERLET[key] = VerletLists(R_s, 0.25 * R_s)
    return lists.lists(x)


def value_and_gradient(
    positions: ArrayLike, human: ArrayLike, offsets: ArrayLike, p: BarrierParams
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """V_i (14) and ∇_{x_i}V_i for every robot, other robots and the human held fixed.

    positions: (N, 2); human: (2,) or (N, 2) (each robot's own estimate of x_h);
    offsets: (N, 2) formation offsets d_i.  Returns V (N,) and grad (N, 2).
    Raises `BarrierDomainError` outside the domain (see the module docstring) and
    ValueError for wrong shapes or non-finite input.

    Compiled: per-pair terms generated from the CasADi model (`safety.barrier_terms`), over
    the neighbours strictly within R_s (all pairs for N ≤ SMALL_TEAM, Verlet-reused lists
    above), combined per robot by (13)–(14) in `_combine`.
    """
    x = np.ascontiguousarray(positions, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"positions: expected shape (N, 2), got {x.shape}")
    N = len(x)
    xh = _per_robot_c(human, N, "human")
    off = _per_robot_c(offsets, N, "offsets")
    small = N <= SMALL_TEAM
    if small or not np.isfinite(x).all():
        start = cols = _NO_LIST
    else:
        nb = _candidate_lists(x, p.R_s)
        start, cols = nb.start, nb.cols
    V, grad = np.empty(N), np.empty((N, 2))
    args = _kernel_args(x, xh, off, start, cols, small, p)
    status = _law_kernel(*args, True, V, grad)
    if status == 2:
        for a, name in ((x, "positions"), (xh, "human"), (off, "offsets")):
            _as_per_robot(a, N, name)
    if status == 1:
        bad = _violations(x, xh, off, p, neighbour_lists(x, p.R_s))
        if bad:
            first = bad[0]
            raise BarrierDomainError(first.robot, first.constraint, first.value, first.limit, first.other, len(bad))
        _law_kernel(*args, False, V, grad)  # squared and plain distances disagreed in the last bit
    return V, grad


def _kernel_args(x, xh, off, start, cols, all_pairs: bool, p: BarrierParams) -> tuple:
    return (np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(xh, dtype=float),
            np.ascontiguousarray(off, dtype=float), start, cols, all_pairs, p.R, p.x0[0], p.x0[1], p.d_s, p.d_s_h,
            p.R_z, p.R_s, float(p.delta))


def _per_robot_c(a: ArrayLike, N: int, name: str) -> NDArray[np.float64]:
    """(N, 2) C-contiguous writable float array from (2,) or (N, 2) (one compiled signature)."""
    arr = np.asarray(a, dtype=float)
    if arr.shape == (2,):
        out = np.empty((N, 2))
        out[:] = arr
        return out
    if arr.shape != (N, 2):
        raise ValueError(f"{name}: expected shape (2,) or ({N}, 2), got {arr.shape}")
    return np.ascontiguousarray(arr)
