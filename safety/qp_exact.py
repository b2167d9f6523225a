"""Exact solver of the decentralised safety QP over the rows of `safety.qp_rows` (backend "exact").

In the decentralised mode robot i's QP, min ‖u_i − u_ref,i‖² subject to its own rows
a_kᵀu_i ≥ b_k (barrier rows (2)/(8) with its half of each pair row, the speed octagon split
into half-planes), is the Euclidean projection of u_ref,i onto a convex polygon in R².  It
is solved exactly (up to rounding; no ADMM tolerance), for every robot at once in NumPy:

* Why enumeration is exact.  If u_ref,i is feasible it is the answer.  Else some row
  violated by u_ref,i is active at the optimum u* (if every active row held at u_ref,
  stationarity u* − u_ref = Σλ_k a_k, λ ≥ 0, would give ‖u* − u_ref‖² =
  Σλ_k(b_k − a_k·u_ref) ≤ 0), and by Carathéodory u* − u_ref is a non-negative combination
  of at most two active rows: u* is the projection onto one row's line or the vertex of two
  rows.  So among the candidates {u_ref, line projections, vertices} the closest one that
  meets every row is u* (`_small_qp`, for ≤ 3 rows).
* `planar_projection` runs a dual active-set loop over that enumeration (the idea of
  Goldfarb & Idnani, 1983): keep u the projection onto the ≤ 2 rows S defining it; while a
  row is violated, solve the QP of S and the most violated row exactly and keep the rows
  defining its answer.  ‖u − u_ref‖ grows strictly (u violated the new row, the minimiser
  is unique), so no S repeats and the loop ends; at the end u minimises over a superset of
  the polygon and lies in it, so it is the projection.  A few rounds of (N, M) array work,
  all robots at once; no feasible candidate for a robot: its polygon is empty (infeasible).

The slack QP of the fallback (`safety.qp_solvers`) is delegated to OSQP: it is the rare path.
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .qp_rows import Pattern, Rows
from .qp_solvers import OSQPBackend, SolveResult

TOL = 1e-10  # m/s: rows are unit-norm, so this is a velocity margin far below any solver's


# -- decentralised: exact 2-D projection onto a polygon, all robots at once -----------------

def _robot_rows(p: Pattern) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Indices of robot i's rows in the decentralised layout: barrier rows (N, 2 + K)
    (one-sided, a·u ≥ lower) and speed rows (N, 4) (two-sided)."""
    N, K, ar = p.N, p.K, np.arange(p.N)
    cbf = np.concatenate([ar[:, None], (N + ar)[:, None], 2 * N + ar[:, None] * K + np.arange(K)], axis=1)
    speed = p.n_cbf + 4 * ar[:, None] + np.arange(4) if p.m > p.n_cbf else np.zeros((N, 0), np.int64)
    return cbf, speed


def polygons(rows: Rows, index: tuple[NDArray[np.int64], NDArray[np.int64]]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-robot half-planes a·u ≥ b: A (N, M, 2), b (N, M); unused slots are 0·u ≥ −∞.

    Enforced barrier rows are packed to the left so that M is the largest count a robot has
    (relaxed neighbour slots, beyond R_s, are most of the Verlet list); then the speed rows,
    as a·u ≥ lower and −a·u ≥ −upper.  One compiled pass (`polygons_numpy` is the reference)."""
    cbf, speed = index
    Mc = _polygon_width(rows.lower, rows.enforced, cbf)
    A = np.zeros((len(cbf), Mc + 2 * speed.shape[1], 2))
    b = np.full((len(cbf), Mc + 2 * speed.shape[1]), -np.inf)
    _polygons_kernel(rows.a_i, rows.lower, rows.upper, rows.enforced, cbf, speed, Mc, A, b)
    return A, b


@njit(cache=True)
def _polygon_width(lower, enforced, cbf):
    """The largest number of enforced barrier rows a robot has."""
    Mc = 0
    for i in range(cbf.shape[0]):
        c = 0
        for t in range(cbf.shape[1]):
            k = cbf[i, t]
            c += enforced[k] and np.isfinite(lower[k])
        Mc = max(Mc, c)
    return Mc


@njit(cache=True)
def _polygons_kernel(a_i, lower, upper, enforced, cbf, speed, Mc, A, b):
    """Into A, b (filled here: see `safety.neighbours` on Ctrl-C and returned arrays)."""
    N, C = cbf.shape
    S = speed.shape[1]
    for i in range(N):
        m = 0
        for t in range(C):  # enforced rows first, in their order
            k = cbf[i, t]
            if enforced[k] and np.isfinite(lower[k]):
                A[i, m, 0], A[i, m, 1], b[i, m] = a_i[k, 0], a_i[k, 1], lower[k]
                m += 1
        for t in range(S):
            k = speed[i, t]
            A[i, Mc + t, 0], A[i, Mc + t, 1], b[i, Mc + t] = a_i[k, 0], a_i[k, 1], lower[k]
            A[i, Mc + S + t, 0], A[i, Mc + S + t, 1], b[i, Mc + S + t] = -a_i[k, 0], -a_i[k, 1], -upper[k]


def polygons_numpy(rows: Rows, index: tuple[NDArray[np.int64], NDArray[np.int64]]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`polygons` in NumPy (the reference of the compiled pass)."""
    cbf, speed = index
    on = rows.enforced[cbf] & np.isfinite(rows.lower[cbf])
    count = on.sum(axis=1)
    Mc = int(count.max(initial=0))
    order = np.argsort(~on, axis=1, kind="stable")[:, :Mc]
    sel = np.take_along_axis(cbf, order, axis=1)
    on = np.take_along_axis(on, order, axis=1)
    a = np.where(on[..., None], rows.a_i[sel], 0.0)
    lo = np.where(on, rows.lower[sel], -np.inf)
    if speed.shape[1]:
        sa, s_lo, s_hi = rows.a_i[speed], rows.lower[speed], rows.upper[speed]
        a = np.concatenate([a, sa, -sa], axis=1)
        lo = np.concatenate([lo, s_lo, -s_hi], axis=1)
    return a, lo


def _small_qp(aR: NDArray[np.float64], bR: NDArray[np.float64], u_ref: NDArray[np.float64], tol: float):
    """Exact projection of u_ref onto ≤ 3 half-planes per robot by enumeration.

    aR (n, 3, 2) unit normals (zero for an absent row), bR (n, 3) (−∞ for absent).  The
    candidates are u_ref, each line projection p_j and each vertex v_jk: the optimum is one
    of them (it is u_ref, or lies on an active line and is that line's projection or a
    vertex of two active lines), so the closest one meeting every row is the optimum.
    Returns u (n, 2), the defining rows (n, 2) as positions 0–2 in aR (−1: none) and a mask
    of robots with no feasible candidate (the half-planes do not intersect)."""
    n = len(u_ref)
    present = np.isfinite(bR)
    viol = np.where(present, bR - np.einsum("njk,nk->nj", aR, u_ref), 0.0)
    cands = [u_ref[:, None, :], u_ref[:, None, :] + viol[..., None] * aR]      # u_ref, p_0..p_2
    defs = [np.full((1, 2), -1), np.array([[0, -1], [1, -1], [2, -1]])]
    okc = [np.ones((n, 1), bool), present]
    for j, k in ((0, 1), (0, 2), (1, 2)):
        a1, a2, b1, b2 = aR[:, j], aR[:, k], bR[:, j], bR[:, k]
        det = a1[:, 0] * a2[:, 1] - a1[:, 1] * a2[:, 0]
        good = present[:, j] & present[:, k] & (np.abs(det) > 1e-12)
        det = np.where(good, det, 1.0)
        b1, b2 = np.where(good, b1, 0.0), np.where(good, b2, 0.0)
        v = np.stack([(b1 * a2[:, 1] - b2 * a1[:, 1]) / det, (a1[:, 0] * b2 - a2[:, 0] * b1) / det], axis=1)
        cands.append(v[:, None, :])
        defs.append(np.array([[j, k]]))
        okc.append(good[:, None])
    C = np.concatenate(cands, axis=1)                       # (n, 7, 2)
    D = np.concatenate(defs, axis=0)                        # (7, 2)
    ok = np.concatenate(okc, axis=1)
    slack = np.einsum("njk,nck->ncj", aR, C) - np.where(present, bR, -np.inf)[:, None, :]
    ok &= np.all(slack >= -tol, axis=2)
    dist = np.where(ok, np.einsum("nck,nck->nc", C - u_ref[:, None], C - u_ref[:, None]), np.inf)
    best = np.argmin(dist, axis=1)
    return C[np.arange(n), best], D[best], ~ok.any(axis=1)


def planar_projection_numpy(A: NDArray[np.float64], b: NDArray[np.float64], u_ref: NDArray[np.float64],
                            tol: float = TOL, max_iter: int = 64) -> tuple[NDArray[np.float64], NDArray[np.bool_],
                                                                               NDArray[np.bool_], int]:
    """Exact projection of u_ref[i] onto {u : A[i] u ≥ b[i]} for every robot i at once
    (the readable reference of the compiled `planar_projection`).

    A (N, M, 2) unit normals (zero rows unused), b (N, M) (−∞ unused), u_ref (N, 2).  A dual
    active-set method in the plane (the Goldfarb–Idnani idea): keep u the projection onto
    the ≤ 2 rows S active so far; while some row is violated by more than tol, solve the QP
    over S and the most violated row exactly (`_small_qp`) and keep its defining rows.  The
    distance to u_ref grows strictly, so no S repeats and it ends; when no row is violated
    u is the projection onto a superset of the polygon lying in it: the exact answer.
    Returns u (N, 2), a mask of robots whose polygon is empty, a mask of robots not
    settled in max_iter rounds, and the rounds used.
    """
    N, M = b.shape
    u = u_ref.copy()
    S = np.full((N, 2), -1)
    empty = np.zeros(N, bool)
    act = np.arange(N)
    it = 0
    while len(act) and it < max_iter:
        Aa, ba, ua = A[act], b[act], u[act]
        r = Aa[..., 0] * ua[:, None, 0] + Aa[..., 1] * ua[:, None, 1] - ba
        worst = np.argmin(r, axis=1)
        going = r[np.arange(len(act)), worst] < -tol
        act, Aa, ba, worst = act[going], Aa[going], ba[going], worst[going]
        if not len(act):
            break
        it += 1
        if it == 1:  # S is empty: the QP of one violated row is the projection onto its line
            rr = np.arange(len(act))
            ak = Aa[rr, worst]
            u[act] = ua[going] + (ba[rr, worst] - np.einsum("nk,nk->n", ak, ua[going]))[:, None] * ak
            S[act, 0] = worst
            continue
        R = np.concatenate([S[act], worst[:, None]], axis=1)  # (n, 3) row indices, −1 absent
        has = R >= 0
        Rc = np.where(has, R, 0)
        rr = np.arange(len(act))[:, None]
        aR = np.where(has[..., None], Aa[rr, Rc], 0.0)
        bR = np.where(has, ba[rr, Rc], -np.inf)
        v, d, none = _small_qp(aR, bR, u_ref[act], tol)
        empty[act[none]] = True
        keep = ~none
        S[act[keep]] = np.where(d[keep] >= 0, np.take_along_axis(R[keep], np.maximum(d[keep], 0), axis=1), -1)
        u[act[keep]] = v[keep]
        act = act[keep]
    unsettled = np.zeros(N, bool)
    unsettled[act] = len(act) > 0 and it >= max_iter
    return u, empty, unsettled, it


@njit(cache=True)
def _small_qp_one(aR, bR, nR, u0, u1, tol):
    """`_small_qp` for one robot: rows aR[:nR], bR[:nR]; returns (u0, u1, def0, def1, feasible)."""
    best, bu0, bu1, d0, d1 = np.inf, 0.0, 0.0, -1, -1
    for c in range(1 + nR + 3):
        if c == 0:
            v0, v1, e0, e1 = u0, u1, -1, -1
        elif c <= nR:
            j = c - 1
            t = bR[j] - (aR[j, 0] * u0 + aR[j, 1] * u1)
            v0, v1, e0, e1 = u0 + t * aR[j, 0], u1 + t * aR[j, 1], j, -1
        else:
            j, k = ((0, 1), (0, 2), (1, 2))[c - 1 - nR]
            if k >= nR:
                continue
            det = aR[j, 0] * aR[k, 1] - aR[j, 1] * aR[k, 0]
            if abs(det) <= 1e-12:
                continue
            v0 = (bR[j] * aR[k, 1] - bR[k] * aR[j, 1]) / det
            v1 = (aR[j, 0] * bR[k] - aR[k, 0] * bR[j]) / det
            e0, e1 = j, k
        ok = True
        for m in range(nR):
            if aR[m, 0] * v0 + aR[m, 1] * v1 - bR[m] < -tol:
                ok = False
                break
        if ok:
            dist = (v0 - u0) ** 2 + (v1 - u1) ** 2
            if dist < best:
                best, bu0, bu1, d0, d1 = dist, v0, v1, e0, e1
    return bu0, bu1, d0, d1, best < np.inf


@njit(cache=True)
def _planar_kernel(A, b, u_ref, tol, max_iter, u, empty, unsettled):
    """`planar_projection_numpy`, robot by robot in compiled loops (same rounds, same answers),
    into u, empty, unsettled (zero-initialised by the caller); returns the rounds."""
    N, M = b.shape
    rounds = 0
    aR = np.zeros((3, 2))
    bR = np.zeros(3)
    for i in range(N):
        s0, s1, it = -1, -1, 0
        x0, x1 = u_ref[i, 0], u_ref[i, 1]
        while True:
            worst, rmin = -1, np.inf
            for m in range(M):
                if np.isfinite(b[i, m]):
                    r = A[i, m, 0] * x0 + A[i, m, 1] * x1 - b[i, m]
                    if r < rmin:
                        worst, rmin = m, r
            if worst < 0 or rmin >= -tol:
                break
            if it >= max_iter:
                unsettled[i] = True
                break
            it += 1
            if it == 1:  # S is empty: the projection onto the violated row's line
                t = b[i, worst] - (A[i, worst, 0] * x0 + A[i, worst, 1] * x1)
                x0, x1, s0 = x0 + t * A[i, worst, 0], x1 + t * A[i, worst, 1], worst
                continue
            rows = (s0, s1, worst)
            nR = 0
            idx = np.full(3, -1)
            for r_ in rows:
                if r_ >= 0:
                    aR[nR, 0], aR[nR, 1], bR[nR] = A[i, r_, 0], A[i, r_, 1], b[i, r_]
                    idx[nR] = r_
                    nR += 1
            v0, v1, d0, d1, ok = _small_qp_one(aR, bR, nR, u_ref[i, 0], u_ref[i, 1], tol)
            if not ok:
                empty[i] = True
                break
            s0 = idx[d0] if d0 >= 0 else -1
            s1 = idx[d1] if d1 >= 0 else -1
            x0, x1 = v0, v1
        u[i, 0], u[i, 1] = x0, x1
        rounds = max(rounds, it)
    return rounds


def planar_projection(A: NDArray[np.float64], b: NDArray[np.float64], u_ref: NDArray[np.float64],
                      tol: float = TOL, max_iter: int = 64) -> tuple[NDArray[np.float64], NDArray[np.bool_],
                                                                         NDArray[np.bool_], int]:
    """Exact projection of u_ref[i] onto {u : A[i] u ≥ b[i]} for every robot (see
    `planar_projection_numpy` for the method); compiled with Numba, because the per-robot
    rounds are a few scalar operations that NumPy's per-call overhead would dominate."""
    A = np.ascontiguousarray(A, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    N = len(b)
    u, empty, unsettled = np.empty((N, 2)), np.zeros(N, bool), np.zeros(N, bool)
    rounds = _planar_kernel(A, b, np.ascontiguousarray(u_ref, dtype=float), float(tol), int(max_iter), u, empty,
                            unsettled)
    return u, empty, unsettled, int(rounds)


def compile_kernels() -> None:
    """Compile (or load from Numba's cache) the decentralised filter's kernels now (the rows,
    residuals, polygons, the planar projection and the record; see barriers.compile_kernels)."""
    from .params import BarrierParams
    from .qp_filter import QPFilter  # here, not at the top: qp_filter imports this module

    f = QPFilter(BarrierParams(R=10.0, d_s=1.0, R_z=2.0, R_s=6.0), mode="decentralized", speed_limit=1.0)
    x = np.array([[0.0, 0.0], [1.5, 0.0]])
    _, info = f.filter(x, [0.0, 4.0], [0.0, 0.0], np.array([[1.0, 0.0], [-1.0, 0.0]]))  # the pair row binds
    info.record()


class ExactBackend:
    """Backend "exact" (decentralised layouts only): the planar active-set method for the
    hard QP, OSQP for the slack QP of the fallback and for robots not settled in max_iter
    rounds (not met in practice: each round adds a row and the distance grows strictly)."""

    name = "exact"

    def __init__(self, osqp_settings: Optional[dict] = None, max_iter: int = 64):
        self.osqp = OSQPBackend(osqp_settings)
        self.max_iter = max_iter
        self._index: Optional[tuple[int, tuple[NDArray[np.int64], NDArray[np.int64]]]] = None
        self.setups = 0
        self.osqp_steps = 0  # steps handed to OSQP because some robot did not settle

    def solve(self, rows: Rows, u_ref: NDArray[np.float64], slack_weight: Optional[float] = None) -> SolveResult:
        """Hard QP (slack_weight None) exactly, or the slack QP through OSQP; never raises
        for a numerical failure.  iterations: the active-set rounds."""
        if slack_weight is not None:
            return self.osqp.solve(rows, u_ref, slack_weight)
        p = rows.pattern
        if p.mode != "decentralized":
            raise ValueError(f"backend 'exact' solves the decentralized mode only, not {p.mode!r}")
        t0 = time.perf_counter()
        if self._index is None or self._index[0] != p.version:
            self._index = (p.version, _robot_rows(p))
            self.setups += 1
        u, empty, unsettled, rounds = planar_projection(*polygons(rows, self._index[1]), u_ref,
                                                        max_iter=self.max_iter)
        if np.any(empty):
            return SolveResult(None, f"infeasible: empty polygon for robot(s) {np.flatnonzero(empty).tolist()}",
                               rounds, time.perf_counter() - t0)
        if not np.any(unsettled):
            return SolveResult(u, "optimal (planar active set)", rounds, time.perf_counter() - t0)
        self.osqp_steps += 1
        res = self.osqp.solve(rows, u_ref)
        res.status = f"{res.status} (osqp: planar active set unsettled for robot(s) {np.flatnonzero(unsettled).tolist()})"
        res.iterations += rounds
        res.seconds = time.perf_counter() - t0
        return res
