"""Control-barrier rows of the robust QP safety filter, built from the constraints (2) and (8).

Robots are single integrators ẋ_i = u_i (1).  The human is an uncontrolled agent whose
velocity is only known to lie in the ball ‖v_h − v̂_h‖ ≤ e_v (the velocity bound of
Theorem 2 used in the proof of Theorem 4); it is never a decision variable.

Barrier functions (positive inside the robust safe set; R = R_robust and d_s = d_s_robust
come from the `BarrierParams` given, Assumptions 3–4):

* boundary (2):   h_i0 = R − ‖x_i − x0‖,                ∇_{x_i} h_i0 = −n_i, n_i = (x_i − x0)/‖x_i − x0‖
* robot pair (8): h_ij = ‖x_i − x_j‖² − d_s²,           ∇_{x_i} h_ij = 2 p_ij = −∇_{x_j} h_ij
* human (8):      h_ih = ‖x_i − x̂_h‖² − (d_s_h + e_x)², ∇_{x_i} h_ih = 2 p_ih = −∇_{x_h} h_ih

and the control-barrier condition ḣ ≥ −α(h) with the extended class-K function
α(h) = γ·sign(h)·|h|^p (gain γ in 1/s for p = 1; one γ per family).  As rows a·u ≥ b:

* boundary:                    −n_iᵀ u_i ≥ −α₀(h_i0)
* pair, centralised:           2p_ijᵀ u_i − 2p_ijᵀ u_j ≥ −α(h_ij)
* pair, decentralised:         2p_ijᵀ u_i ≥ −α(h_ij)/2 in robot i's QP and the mirror row in
                               robot j's: the two halves add up to the centralised row
                               (the reciprocal split of Wang, Ames & Egerstedt, 2017)
* human, for every v_h in the ball:  2p_ihᵀ u_i ≥ −α_h(h_ih) + 2p_ihᵀ v̂_h + 2 e_v ‖p_ih‖
  (ḣ_ih = 2p_ihᵀ(u_i − v_h); the worst case of −2p_ihᵀ(v_h − v̂_h) over ‖v_h − v̂_h‖ ≤ e_v is
  −2e_v‖p_ih‖, the dual norm of the Euclidean norm is itself: a linear, SOCP-free tightening)
* speed limit ‖u_i‖ ≤ u_max: the inscribed regular octagon |c_kᵀ u_i| ≤ u_max cos(π/8),
  c_k = (cos kπ/4, sin kπ/4), k = 0..3, which implies the disc constraint.

Every barrier row is divided by the norm of its coefficients, so residuals a·u − b are in
m/s (a velocity margin).  Pair rows exist only for neighbours strictly within R_s (the
sensing radius of Section II, as in `safety.barriers.neighbour_lists`): no all-pairs rows.

Fixed sparsity (so that a solver can be set up once and only updated): candidate pairs are
kept in a Verlet list, every pair within R_s + skin when the list was built; while no
robot has moved more than skin/2 since then, no pair outside the list can have come within
R_s.  Listed pairs currently beyond R_s are relaxed (zero row, b = −∞).  The centralised
matrix pattern changes only when a rebuilt list holds a pair the current pattern lacks; the
decentralised rows of robot i only touch u_i, so its pattern (K slots per robot) changes
only when some robot gets more than K candidates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from numba import njit

from .neighbours import _max_displacement2, neighbour_lists
from .params import BarrierParams

BOUNDARY, HUMAN, ROBOT, SPEED = 0, 1, 2, 3
KIND_NAMES = ("boundary (2)", "human (8)", "robot (8)", "speed limit")
NONE, HUMAN_ID = -1, -2
_NORM_EPS2 = 1e-24  # same smoothing as safety.barriers: n_i = 0 exactly at x0
_OCTAGON = np.array([[np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)] for k in range(4)])


@dataclass(frozen=True)
class ClassK:
    """α(h) = gamma·sign(h)·|h|^power per family (boundary, robot pair, human), 1/s for power 1."""

    boundary: float = 1.0
    robot: float = 1.0
    human: float = 1.0
    power: float = 1.0

    def __post_init__(self) -> None:
        for name in ("boundary", "robot", "human", "power"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"class-K {name} = {v!r}: must be a positive finite number")
        if self.power < 1.0:
            raise ValueError(f"class-K power = {self.power}: must be ≥ 1 (α must be Lipschitz at 0)")

    def alpha(self, h: NDArray[np.float64], gain: float) -> NDArray[np.float64]:
        return gain * np.sign(h) * np.abs(h) ** self.power


class VerletPairs:
    """Candidate neighbour pairs within R_s + skin, rebuilt when a robot moved more than skin/2."""

    def __init__(self, R_s: float, skin: float):
        self.R_s, self.skin = float(R_s), float(skin)
        self.anchor: Optional[NDArray[np.float64]] = None
        self.slots: NDArray[np.int64] = np.zeros((0, 1), np.int64)  # (N, K) neighbour indices, −1 empty
        self.builds = 0

    def update(self, x: NDArray[np.float64]) -> bool:
        """Refresh the list for positions x; True when it was rebuilt."""
        if self.anchor is not None and len(self.anchor) == len(x):
            if _max_displacement2(np.ascontiguousarray(x, dtype=float), self.anchor) < (0.5 * self.skin) ** 2:
                return False
        self.slots = neighbour_lists(x, self.R_s + self.skin).index
        self.anchor = np.array(x, dtype=float)
        self.builds += 1
        return True

    def pairs(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Unordered candidate pairs (I, J) with I < J."""
        N, K = self.slots.shape
        I = np.repeat(np.arange(N), K)
        J = self.slots.ravel()
        keep = J > I
        return I[keep], J[keep]


@dataclass
class Pattern:
    """The fixed row layout of one QP: per row its kind, robot and pair column (−1: none).

    Centralised: [boundary N | human N | pairs P | speed 4N]; decentralised:
    [boundary N | human N | slots N·K | speed 4N].  `version` changes whenever the layout does.
    """

    mode: str
    N: int
    kind: NDArray[np.int8]
    robot: NDArray[np.int64]
    pair_col: NDArray[np.int64]
    n_cbf: int
    K: int
    version: int

    @property
    def m(self) -> int:
        return len(self.kind)


def make_pattern(mode: str, N: int, pairs_or_K, speed: bool, version: int) -> Pattern:
    """Row layout for `mode` with the centralised pair list (I, J) or the decentralised slot count K."""
    ar = np.arange(N)
    if mode == "centralized":
        I, J = pairs_or_K
        mid_kind, mid_robot, mid_col, K = np.full(len(I), ROBOT), I, J, 0
    else:
        K = int(pairs_or_K)
        mid_kind, mid_robot, mid_col = np.full(N * K, ROBOT), np.repeat(ar, K), np.full(N * K, NONE)
    kind = [np.full(N, BOUNDARY), np.full(N, HUMAN), mid_kind]
    robot = [ar, ar, mid_robot]
    col = [np.full(N, NONE), np.full(N, NONE), mid_col]
    n_cbf = 2 * N + len(mid_kind)
    if speed:
        kind.append(np.full(4 * N, SPEED))
        robot.append(np.repeat(ar, 4))
        col.append(np.full(4 * N, NONE))
    return Pattern(mode, N, np.concatenate(kind).astype(np.int8), np.concatenate(robot).astype(np.int64),
                   np.concatenate(col).astype(np.int64), n_cbf, K, version)


@dataclass
class Rows:
    """Numbers of every row of one step: a_i·u_i + a_j·u_j ∈ [lower, upper].

    other: the other robot's index, HUMAN_ID (−2) or NONE (−1); h: barrier value (NaN for
    speed rows); enforced: False for relaxed rows (listed pair beyond R_s, empty slot).
    """

    pattern: Pattern
    other: NDArray[np.int64]
    h: NDArray[np.float64]
    a_i: NDArray[np.float64]
    a_j: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    enforced: NDArray[np.bool_]

    def lhs(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Row values a·u for a team command u (N, 2)."""
        p = self.pattern
        val = np.einsum("ij,ij->i", self.a_i, u[p.robot])
        has_j = p.pair_col >= 0
        val[has_j] += np.einsum("ij,ij->i", self.a_j[has_j], u[p.pair_col[has_j]])
        return val

    def residual(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed margin in m/s: ≥ 0 when the row holds (min of the two sides; +∞ when relaxed),
        in one compiled pass (`residual_numpy` is the reference)."""
        r = np.empty(len(self.lower))
        _residual_kernel(self.a_i, self.a_j, self.lower, self.upper, self.enforced, self.pattern.robot,
                         self.pattern.pair_col, np.ascontiguousarray(u, dtype=float), r)
        return r

    def residual_numpy(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """`residual` in NumPy for every layout (the reference of the compiled pass)."""
        v = self.lhs(u)
        with np.errstate(invalid="ignore"):
            r = np.minimum(v - self.lower, self.upper - v)
        return np.where(self.enforced, r, np.inf)


@njit(cache=True)
def _residual_kernel(a_i, a_j, lower, upper, enforced, robot, pair_col, u, r):
    """Into r (arrays are filled, not returned: see `safety.neighbours` on Ctrl-C)."""
    for k in range(len(lower)):
        if not enforced[k]:
            r[k] = np.inf
            continue
        v = a_i[k, 0] * u[robot[k], 0] + a_i[k, 1] * u[robot[k], 1]
        j = pair_col[k]
        if j >= 0:
            v += a_j[k, 0] * u[j, 0] + a_j[k, 1] * u[j, 1]
        r[k] = min(v - lower[k], upper[k] - v)


def _normalise(a_i, a_j, b):
    """Divide rows by their coefficient norm (rows with a zero gradient are left as they are)."""
    n = np.sqrt(np.einsum("ij,ij->i", a_i, a_i) + np.einsum("ij,ij->i", a_j, a_j))
    s = np.where(n > 1e-12, 1.0 / np.maximum(n, 1e-300), 1.0)
    return a_i * s[:, None], a_j * s[:, None], b * s


def assemble(pattern: Pattern, slots: NDArray[np.int64], x: NDArray[np.float64], xh: NDArray[np.float64],
             vh: NDArray[np.float64], params: BarrierParams, k: ClassK, e_v: float, e_x: float,
             u_max: Optional[NDArray[np.float64]]) -> Rows:
    """All rows for positions x (N, 2) and per-robot human estimates xh, vh (N, 2), in one
    compiled pass (`_rows_kernel`; `assemble_numpy` is the reference)."""
    f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731  one compiled signature
    umax = np.zeros(0) if u_max is None else f(u_max)
    m = pattern.m
    rows = Rows(pattern, np.empty(m, np.int64), np.empty(m), np.empty((m, 2)), np.zeros((m, 2)), np.empty(m),
                np.empty(m), np.empty(m, np.bool_))
    _rows_kernel(pattern.mode == "centralized", pattern.robot, pattern.pair_col, pattern.n_cbf, f(x), f(xh), f(vh),
                 np.ascontiguousarray(slots, dtype=np.int64), pattern.K, float(params.x0[0]), float(params.x0[1]),
                 params.R, params.d_s, params.d_s_h + e_x, params.R_s, k.boundary, k.human, k.robot, float(k.power),
                 float(e_v), umax, rows.other, rows.h, rows.a_i, rows.a_j, rows.lower, rows.upper, rows.enforced)
    return rows


@njit(cache=True)
def _alpha(h, gain, power):
    """The extended class-K function of `ClassK.alpha` for one value."""
    s = 1.0 if h > 0.0 else (-1.0 if h < 0.0 else 0.0)
    return gain * s * (abs(h) if power == 1.0 else abs(h) ** power)  # pow(x, 1) = x exactly; pow() is slow


@njit(cache=True)
def _unit(a0, a1, b, c0=0.0, c1=0.0):
    """`_normalise` for one row: a_i = (a0, a1), a_j = (c0, c1), bound b."""
    n = np.sqrt(a0 * a0 + a1 * a1 + (c0 * c0 + c1 * c1))
    s = 1.0 / max(n, 1e-300) if n > 1e-12 else 1.0
    return a0 * s, a1 * s, b * s, c0 * s, c1 * s


@njit(cache=True)
def _rows_kernel(central, robot, pair_col, n_cbf, x, xh, vh, slots, K, x0x, x0y, R, d_s, d_h, R_s, g_b, g_h, g_r,
                 power, e_v, u_max, other, h, a_i, a_j, lower, upper, enforced):
    """The rows of `assemble_numpy`, the same formulas row by row, into other, h, a_i, a_j (zero
    on entry), lower, upper, enforced: [boundary N | human N | pairs | speed 4N], the pairs
    being the centralised pattern's (robot, pair_col) rows or the decentralised N·K slots."""
    N = x.shape[0]
    speed = len(u_max) > 0
    other[:], a_i[:], upper[:], enforced[:] = NONE, 0.0, np.inf, True
    for i in range(N):
        d0, d1 = x[i, 0] - x0x, x[i, 1] - x0y                        # boundary (2)
        r0 = np.sqrt(d0 * d0 + d1 * d1 + _NORM_EPS2)
        h[i] = R - r0
        a_i[i, 0], a_i[i, 1], lower[i], _, _ = _unit(-d0 / r0, -d1 / r0, -_alpha(R - r0, g_b, power))
        p0, p1 = x[i, 0] - xh[i, 0], x[i, 1] - xh[i, 1]               # human (8), robust over e_v, e_x
        dh = np.sqrt(p0 * p0 + p1 * p1)
        hh = dh ** 2 - d_h ** 2
        k = N + i
        other[k], h[k] = HUMAN_ID, hh
        a_i[k, 0], a_i[k, 1], lower[k], _, _ = _unit(2.0 * p0, 2.0 * p1, -_alpha(hh, g_h, power) +
                                                     2.0 * (p0 * vh[i, 0] + p1 * vh[i, 1]) + 2.0 * e_v * dh)
        if central:
            continue
        for s in range(K):                                            # robot pairs (8), robot i's half
            k = 2 * N + i * K + s
            j = slots[i, s] if s < slots.shape[1] else NONE
            other[k] = j
            if j < 0:
                h[k], lower[k], enforced[k] = np.nan, -np.inf, False
                continue
            q0, q1 = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
            d2 = q0 * q0 + q1 * q1
            h[k] = d2 - d_s ** 2
            if d2 < R_s ** 2:
                a_i[k, 0], a_i[k, 1], lower[k], _, _ = _unit(2.0 * q0, 2.0 * q1,
                                                             -0.5 * _alpha(d2 - d_s ** 2, g_r, power))
            else:                                                     # listed, beyond R_s: relaxed
                lower[k], enforced[k] = -np.inf, False
    if central:                                                       # the whole pair rows (8)
        for k in range(2 * N, n_cbf):
            i, j = robot[k], pair_col[k]
            other[k] = j
            q0, q1 = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
            d2 = q0 * q0 + q1 * q1
            h[k] = d2 - d_s ** 2
            if d2 < R_s ** 2:
                a_i[k, 0], a_i[k, 1], lower[k], a_j[k, 0], a_j[k, 1] = _unit(
                    2.0 * q0, 2.0 * q1, -_alpha(d2 - d_s ** 2, g_r, power), -(2.0 * q0), -(2.0 * q1))
            else:                                                     # listed, beyond R_s: relaxed
                lower[k], enforced[k] = -np.inf, False
    if speed:                                                         # the inscribed octagon
        base = n_cbf
        for i in range(N):
            c = u_max[i] * np.cos(np.pi / 8)
            for o in range(4):
                k = base + 4 * i + o
                a_i[k, 0], a_i[k, 1] = _OCTAGON[o, 0], _OCTAGON[o, 1]
                h[k], lower[k], upper[k] = np.nan, -c, c


def assemble_numpy(pattern: Pattern, slots: NDArray[np.int64], x: NDArray[np.float64], xh: NDArray[np.float64],
                   vh: NDArray[np.float64], params: BarrierParams, k: ClassK, e_v: float, e_x: float,
                   u_max: Optional[NDArray[np.float64]]) -> Rows:
    """`assemble` in NumPy for every layout (the reference of the compiled pass)."""
    N = pattern.N
    # Boundary (2): one row per robot.
    d0 = x - np.asarray(params.x0)
    r0 = np.sqrt(np.einsum("ij,ij->i", d0, d0) + _NORM_EPS2)
    h0 = params.R - r0
    a0 = -d0 / r0[:, None]
    b0 = -k.alpha(h0, k.boundary)
    # Human (8), robust over the velocity ball (dual norm) and the position ball (radius e_x).
    ph = x - xh
    dh = np.sqrt(np.einsum("ij,ij->i", ph, ph))
    hh = dh**2 - (params.d_s_h + e_x) ** 2
    ah = 2.0 * ph
    bh = -k.alpha(hh, k.human) + 2.0 * np.einsum("ij,ij->i", ph, vh) + 2.0 * e_v * dh
    # Robot pairs (8).
    if pattern.mode == "centralized":
        I, J = pattern.robot[2 * N:pattern.n_cbf], pattern.pair_col[2 * N:pattern.n_cbf]
        other = J.copy()
        valid = np.ones(len(I), bool)
        share = 1.0
    else:
        I = np.repeat(np.arange(N), pattern.K)
        padded = np.full((N, pattern.K), NONE, np.int64)
        padded[:, : slots.shape[1]] = slots
        J = padded.ravel()
        other = J.copy()
        valid = J >= 0
        share = 0.5
    Jc = np.where(valid, J, I)
    p = x[I] - x[Jc]
    d2 = np.einsum("ij,ij->i", p, p)
    hp = d2 - params.d_s**2
    enforced_p = valid & (d2 < params.R_s**2)
    ap_i = np.where(enforced_p[:, None], 2.0 * p, 0.0)
    ap_j = -ap_i if pattern.mode == "centralized" else np.zeros_like(ap_i)
    bp = np.where(enforced_p, -share * k.alpha(hp, k.robot), -np.inf)
    hp = np.where(valid, hp, np.nan)

    zeros_N = np.zeros((N, 2))
    a_i = np.concatenate([a0, ah, ap_i])
    a_j = np.concatenate([zeros_N, zeros_N, ap_j])
    a_i, a_j, lower = _normalise(a_i, a_j, np.concatenate([b0, bh, bp]))
    h = np.concatenate([h0, hh, hp])
    other = np.concatenate([np.full(N, NONE), np.full(N, HUMAN_ID), other])
    enforced = np.concatenate([np.ones(2 * N, bool), enforced_p])
    upper = np.full(len(lower), np.inf)
    if u_max is not None:
        c = np.repeat(u_max * np.cos(np.pi / 8), 4)
        a_i = np.concatenate([a_i, np.tile(_OCTAGON, (N, 1))])
        a_j = np.concatenate([a_j, np.zeros((4 * N, 2))])
        lower, upper = np.concatenate([lower, -c]), np.concatenate([upper, c])
        h = np.concatenate([h, np.full(4 * N, np.nan)])
        other = np.concatenate([other, np.full(4 * N, NONE)])
        enforced = np.concatenate([enforced, np.ones(4 * N, bool)])
    return Rows(pattern, other, h, a_i, a_j, lower, upper, enforced)


def row_label(rows: Rows, k: int) -> str:
    """Human-readable name of row k, e.g. 'robot (8): robot 1 – robot 4 (h = 0.31)'."""
    p = rows.pattern
    kind, i, j = int(p.kind[k]), int(p.robot[k]), int(rows.other[k])
    if kind == BOUNDARY:
        who = f"robot {i} – boundary ‖x − x0‖ < R_robust"
    elif kind == HUMAN:
        who = f"robot {i} – human"
    elif kind == ROBOT:
        who = f"robot {i} – robot {j}" + (" (robot %d's half)" % i if p.mode == "decentralized" else "")
    else:
        return f"speed limit: robot {i}, direction {45 * ((k - p.n_cbf) % 4)}°"
    return f"{KIND_NAMES[kind]}: {who} (h = {rows.h[k]:.4g})"
