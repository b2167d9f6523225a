"""Worst-case counterexamples to V̇_i < 0: the closed loop's V̇_i maximised over the robot's
position in a cell *and* every admissible estimation error, then confirmed in plain floats.

W(z) = −k g·ĝ + v_max‖s‖ + e_v‖g‖ (closed_loop's doc) is the exact maximum of V̇_i over
the human's velocity and the velocity error for fixed positions and position errors
z = (x_i, e_i, e_h, e_Y).  The search maximises W over

    x_i in the cell,  ‖e_i‖ ≤ ρ₁,  ‖e_h‖ ≤ e_x,  ‖e_Y,j‖ ≤ ρ₁ (each neighbour's shared estimate)

by projected gradient ascent (CasADi's symbolic gradient of W, evaluated for all starts of
all cells at once by the compiled kernel of `compiled`), from several starts per cell.  A point with W ≥ 0 is a candidate;
`confirm` recomputes V̇_i without closed_loop: safety.barriers' own V_i and gradient
(the δ-norm form of (13)), the law (27) u_i = v̂_h − k∇V_i|_X̂ with v̂_h = v_h + ε_v, and
a central difference of V_i along the motion.  Only confirmed candidates are reported.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from safety.barriers import barrier_function, param_vector

from .closed_loop import closed_loop
from .compiled import compiled_float

if TYPE_CHECKING:
    from .verify import Setting


@dataclass
class Counterexample:
    """A state where V̇_i ≥ 0: x_i, the errors (own e_i, human e_h, neighbours' e_Y, one pair per
    neighbour), the worst v_h and ε_v, W (closed_loop's expression) and V̇ by central difference
    of safety.barriers' V_i (the independent confirmation)."""

    x: list[float]
    dist_to_goal: float
    e_i: list[float]
    e_h: list[float]
    v_h: list[float]
    eps_v: list[float]
    W: float
    Vdot_fd: float
    e_Y: list[list[float]]

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _padded(n: int) -> int:
    """Mapped Functions are built for a few sizes only (each map costs milliseconds)."""
    return max(64, 1 << int(np.ceil(np.log2(max(n, 1)))))


@lru_cache(maxsize=64)
def _map(f: ca.Function, n: int) -> ca.Function:
    return f.map(n, "serial")


def call_mapped(f: ca.Function, columns: list[NDArray], fixed: list) -> list[NDArray]:
    """f on n points: ``columns`` are (n, m_k) arrays (one row per point), ``fixed`` the inputs
    shared by every point; returns each output as an (n, rows) array.  Calls are padded to a
    power of two and split in pieces of at most 4096 points."""
    n = columns[0].shape[0]
    outs: list[list[NDArray]] = [[] for _ in range(f.n_out())]
    for s in range(0, n, 4096):
        part = [c[s:s + 4096] for c in columns]
        m = part[0].shape[0]
        size = _padded(m)
        cols = [np.vstack([p, np.repeat(p[:1], size - m, 0)]).T for p in part]
        res = _map(f, size)(*cols, *fixed)
        res = res if isinstance(res, (list, tuple)) else [res]
        for k, r in enumerate(res):
            outs[k].append(np.asarray(r).reshape(-1, size).T[:m] if np.asarray(r).size else np.zeros((m, 0)))
    return [np.vstack(o) for o in outs]


class PointModel:
    """Plain evaluation of the closed loop at points for one Setting: W, its gradient, and the
    worst human velocity and velocity error."""

    def __init__(self, st: "Setting"):
        self.st = st
        self.cl = closed_loop(st.K, st.params_V.delta)
        self.Yv = np.asarray(st.neighbours, float).reshape(-1)
        self.PV, self.PL = param_vector(st.params_V), param_vector(st.params_law)
        self.dim = 6 + 2 * st.K
        self.radii = np.array([st.rho1, st.e_x] + [st.ne] * st.K)
        # the search's many point evaluations run in the compiled kernel (plain floats, the
        # same numbers as CasADi's evaluation); `confirm` stays on CasADi and safety.barriers
        self.fW, self.fV = compiled_float(self.cl.W), compiled_float(self.cl.values)

    def W(self, z: NDArray) -> tuple[NDArray, NDArray]:
        """W and ∇_z W at the rows of z = (x_i, e_i, e_h, e_Y); NaN where the law is undefined."""
        st = self.st
        fixed = [st.human, st.offset, self.Yv, self.PV, self.PL, [float(st.follow)], [st.gain], [st.v_max], [st.e_v]]
        W, dW = self.fW([z.T] + [np.asarray(v, float).reshape(-1, 1) for v in fixed])
        return W[0], dW.T

    def values(self, z: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """g, ĝ, s at the rows of z (each (n, 2)); NaN where undefined."""
        st = self.st
        n = len(z)
        x = z[:, 0:2]
        xh = np.asarray(st.human, float)
        Yh = self.Yv + z[:, 6:] if st.K else np.zeros((n, 0))
        cols = [x, np.broadcast_to(xh, (n, 2)), np.broadcast_to(np.asarray(st.offset, float), (n, 2)),
                np.broadcast_to(self.Yv, (n, self.Yv.size)), x + z[:, 2:4], xh + z[:, 4:6], Yh]
        fixed = [self.PV, self.PL, [float(st.follow)]]
        g, gh, s = self.fV([c.T for c in cols] + [np.asarray(v, float).reshape(-1, 1) for v in fixed])
        return g.T, gh.T, s.T

    def worst_velocities(self, z: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """W and the v_h, ε_v that attain it (‖v_h‖ = v_max along s, ‖ε_v‖ = e_v along g)."""
        st = self.st
        g, gh, s = self.values(z)
        ns, ng = np.linalg.norm(s, axis=1), np.linalg.norm(g, axis=1)
        W = -st.gain * np.sum(g * gh, axis=1) + st.v_max * ns + st.e_v * ng
        vh = st.v_max * s / np.maximum(ns, 1e-300)[:, None]
        ev = st.e_v * g / np.maximum(ng, 1e-300)[:, None]
        return W, vh, ev

    def project(self, z: NDArray, lo: NDArray, hi: NDArray) -> NDArray:
        """x_i into its cell (lo, hi rows), every error into its disc."""
        z = z.copy()
        z[:, 0:2] = np.clip(z[:, 0:2], lo, hi)
        for b, r in enumerate(self.radii):
            e = z[:, 2 + 2 * b:4 + 2 * b]
            n = np.linalg.norm(e, axis=1)
            z[:, 2 + 2 * b:4 + 2 * b] = e * np.where(n > r, r / np.maximum(n, 1e-300), 1.0)[:, None]
        return z

    def random_errors(self, rng: np.random.Generator, n: int) -> NDArray:
        """n admissible error vectors (e_i, e_h, e_Y), uniform on their discs."""
        out = []
        for r in self.radii:
            rad, ang = r * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
            out.append(np.column_stack([rad * np.cos(ang), rad * np.sin(ang)]))
        return np.hstack(out)


def ascent_draws(pm: PointModel, m: int, rng: np.random.Generator, starts: int = 2) -> None:
    """Advance rng exactly as `ascend` over m cells would (its random starts), without the ascent: where
    the search can find nothing (`verify.verify_decrease` at rest without errors) the later regions and
    worst cases of a run still draw the numbers they drew before."""
    if m:
        rng.random((m * starts, 2))
        pm.random_errors(rng, m * starts)


def ascend(pm: PointModel, lo: NDArray, hi: NDArray, rng: np.random.Generator, starts: int = 2,
           iters: int = 5) -> tuple[NDArray, NDArray]:
    """Projected gradient ascent of W over each cell (rows of lo, hi: x-boxes) and all admissible
    errors, from ``starts`` points per cell (the centre with zero error, then random admissible
    points).  Each block (x_i, e_i, e_h, each e_Y,j) steps along its own normalised gradient by a
    fraction of its size; a step that does not raise W is undone and its fraction halved.
    Returns the best point per cell (m, dim) and its W (−inf where W was undefined everywhere)."""
    m = len(lo)
    if m == 0:
        return np.zeros((0, pm.dim)), np.zeros(0)
    lo_r, hi_r = np.repeat(lo, starts, 0), np.repeat(hi, starts, 0)
    z = np.zeros((m * starts, pm.dim))
    u = rng.random((m * starts, 2))
    z[:, 0:2] = lo_r + u * (hi_r - lo_r)
    z[::starts, 0:2] = 0.5 * (lo + hi)
    z[:, 2:] = pm.random_errors(rng, m * starts)
    z[::starts, 2:] = 0.0
    W, dW = pm.W(z)
    W = np.where(np.isfinite(W), W, -np.inf)
    scale = np.hstack([0.5 * (hi_r - lo_r), np.repeat(pm.radii, 2)[None].repeat(len(z), 0)])
    frac = np.full(len(z), 0.5)
    blocks = [(0, 2)] + [(2 + 2 * b, 4 + 2 * b) for b in range(len(pm.radii))]
    for _ in range(iters):
        step = np.zeros_like(z)
        for a, b in blocks:
            gb = np.nan_to_num(dW[:, a:b])
            nb = np.linalg.norm(gb, axis=1)
            step[:, a:b] = gb / np.maximum(nb, 1e-300)[:, None]
        zn = pm.project(z + frac[:, None] * scale * step, lo_r, hi_r)
        Wn, dWn = pm.W(zn)
        Wn = np.where(np.isfinite(Wn), Wn, -np.inf)
        up = Wn > W
        z[up], W[up], dW[up] = zn[up], Wn[up], dWn[up]
        frac = np.where(up, frac, 0.5 * frac)
    W = W.reshape(m, starts)
    best = np.argmax(W, axis=1)
    return z.reshape(m, starts, -1)[np.arange(m), best], W[np.arange(m), best]


def confirm(st: "Setting", z: NDArray, v_h: NDArray, eps_v: NDArray) -> NDArray:
    """V̇_i at each row by central difference of safety.barriers' V_i along the closed-loop motion.

    Independent of closed_loop: the law's gradient ∇V_i|_X̂ and V_i both come from
    `safety.barriers.barrier_function` (the δ-norm form of (13)); x̂_i = x_i + e_i, x̂_h = x_h + e_h,
    x̂_j = x_j + e_Y,j; u_i = v_h + ε_v − k∇V_i|_X̂ (27); the human moves with v_h, the neighbours
    with v_h if they follow it."""
    n = len(z)
    K = max(st.K, 1)
    Fb = barrier_function(K, st.params_V.delta)
    Y = np.asarray(st.neighbours, float).reshape(st.K, 2)
    Ym = np.full((n, 2 * K), 1e6) if st.K == 0 else np.broadcast_to(Y.reshape(-1), (n, 2 * K))
    Yhat = Ym if st.K == 0 else Ym + z[:, 6:]
    mask = np.zeros(K) if st.K == 0 else np.ones(K)
    xh, d = np.asarray(st.human, float), np.asarray(st.offset, float)
    x = z[:, 0:2]
    _, ghat = _fb(Fb, x + z[:, 2:4], xh + z[:, 4:6], d, Yhat, mask, param_vector(st.params_law))
    u = v_h + eps_v - st.gain * ghat
    vY = np.tile(v_h * float(st.follow), K) if st.K else np.zeros((n, 2 * K))
    speed = np.maximum(1.0, np.maximum(np.linalg.norm(u, axis=1), np.linalg.norm(v_h, axis=1)))
    h = (1e-6 / speed)[:, None]
    PV = param_vector(st.params_V)
    Vp, _ = _fb(Fb, x + h * u, xh + h * v_h, d, Ym + h * vY, mask, PV)
    Vm, _ = _fb(Fb, x - h * u, xh - h * v_h, d, Ym - h * vY, mask, PV)
    return (Vp[:, 0] - Vm[:, 0]) / (2 * h[:, 0])


def _fb(Fb: ca.Function, x, xh, d, Y, mask, P) -> tuple[NDArray, NDArray]:
    """safety.barriers' (V, ∇V) at rows; Y rows are the column-major 2×K neighbour matrix."""
    n = len(x)
    cols = [np.asarray(x, float), np.broadcast_to(np.asarray(xh, float), (n, 2)), np.asarray(Y, float)]
    return tuple(call_mapped(_fb_reordered(Fb), cols, [np.asarray(d, float), np.asarray(mask, float)[None, :], P]))


@lru_cache(maxsize=16)
def _fb_reordered(Fb: ca.Function) -> ca.Function:
    """barrier_function with the per-point inputs (x, x_h, vec Y) first, for `call_mapped`."""
    x, xh, d = ca.SX.sym("x", 2), ca.SX.sym("x_h", 2), ca.SX.sym("d", 2)
    K = Fb.size2_in(3)
    Yv, mask, P = ca.SX.sym("Y", 2 * K), ca.SX.sym("mask", 1, K), ca.SX.sym("P", Fb.nnz_in(5))
    V, g = Fb(x, xh, d, ca.reshape(Yv, 2, K), mask, P)
    return ca.Function(f"{Fb.name()}_rows", [x, xh, Yv, d, mask, P], [V, g])
