"""The two formulations of the safety QP over the rows of `safety.qp_rows`.

    minimise Σ_i ‖u_i − u_ref,i‖²   subject to  lower ≤ a·u ≤ upper           (hard QP)
    minimise Σ_i ‖u_i − u_ref,i‖² + w Σ_k s_k²  s.t. a_k·u + s_k ≥ lower_k, s ≥ 0  (slack QP)

(the slack only on barrier rows; speed rows stay hard, and u = 0 always satisfies them).

* `OSQPBackend`, the fast path: one `osqp.OSQP` object per row layout (`Pattern.version`),
  set up once, then each step `update(q=, l=, u=, Ax=)` on the fixed CSC pattern (zeros
  stored explicitly) and warm-started from the previous solution (OSQP's warm_starting).
* `CvxpyBackend`, the readable reference: one cvxpy Problem per layout written with
  Parameters only (DPP), so later steps only assign `.value`s and re-solve.

The decentralised layout is N decoupled per-robot QPs; both backends solve their stack as
one problem (no shared variable or row, so the solution is each robot's own QP solution).
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Optional

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .qp_rows import Pattern, Rows

_OK, _INACCURATE = "optimal", "optimal_inaccurate"


@dataclass
class SolveResult:
    """u (N, 2) or None when the solver failed; slack (n_cbf,) for the slack QP."""

    u: Optional[NDArray[np.float64]]
    status: str
    iterations: int
    seconds: float
    slack: Optional[NDArray[np.float64]] = None


class _CSCLayout:
    """A fixed CSC pattern from COO coordinates; `data(vals)` orders values for it."""

    def __init__(self, rows: NDArray[np.int64], cols: NDArray[np.int64], shape: tuple[int, int]):
        self.order = np.lexsort((rows, cols))
        self.indices = rows[self.order].astype(np.int64)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=shape[1]))]).astype(np.int64)
        self.shape = shape

    def data(self, vals: NDArray[np.float64]) -> NDArray[np.float64]:
        return vals[self.order]

    def matrix(self, vals: NDArray[np.float64]) -> sp.csc_matrix:
        return sp.csc_matrix((self.data(vals), self.indices, self.indptr), shape=self.shape)


def _coo(p: Pattern, slack: bool):
    """COO coordinates of A for layout p (columns: u_0x, u_0y, u_1x, …, then slacks)."""
    r = np.arange(p.m)
    hj = np.flatnonzero(p.pair_col >= 0)
    rows = [r, r, hj, hj]
    cols = [2 * p.robot, 2 * p.robot + 1, 2 * p.pair_col[hj], 2 * p.pair_col[hj] + 1]
    if slack:
        s = np.arange(p.n_cbf)
        rows += [s, p.m + s]
        cols += [2 * p.N + s, 2 * p.N + s]
    return np.concatenate(rows), np.concatenate(cols)


def _values(rows: Rows, slack: bool) -> NDArray[np.float64]:
    p = rows.pattern
    hj = np.flatnonzero(p.pair_col >= 0)
    vals = [rows.a_i[:, 0], rows.a_i[:, 1], rows.a_j[hj, 0], rows.a_j[hj, 1]]
    if slack:
        vals += [np.ones(p.n_cbf), np.ones(p.n_cbf)]
    return np.concatenate(vals)


def _bounds(rows: Rows, slack: bool) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if not slack:
        return rows.lower, rows.upper
    n = rows.pattern.n_cbf
    return (np.concatenate([rows.lower, np.zeros(n)]), np.concatenate([rows.upper, np.full(n, np.inf)]))


def _duals_consistent(y: NDArray[np.float64], lower: NDArray[np.float64], upper: NDArray[np.float64],
                      tol: float = 1e-7) -> bool:
    """OSQP's multipliers y (y < 0 where a lower bound is active, y > 0 an upper one) fit the
    bounds: no pull toward a bound that does not exist.  Polishing guesses the active set from
    ADMM's iterate; a wrong guess can still satisfy every row, and this sign test (the KKT
    conditions' dual feasibility, which OSQP's polish residuals do not check) rejects it."""
    scale = tol * max(1.0, float(np.max(np.abs(y), initial=0.0)))
    return not (np.any((y < -scale) & np.isneginf(lower)) or np.any((y > scale) & np.isposinf(upper)))


_DEVNULL: Optional[int] = None


@contextmanager
def _quiet_c_stdout():
    """OSQP 1.x's C library prints "Polishing not needed - no active set detected at optimal
    point" to the process's standard output (fd 1) even with verbose=False; a control loop
    must not write to a user's terminal every step, so fd 1 points to /dev/null during a solve."""
    global _DEVNULL
    if _DEVNULL is None:
        _DEVNULL = os.open(os.devnull, os.O_WRONLY)
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(_DEVNULL, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class OSQPBackend:
    """Fast path: OSQP set up once per layout, then updated and warm-started every step."""

    name = "osqp"
    TIGHT = 1e-8
    # ADMM only has to find the active set: polishing then solves the reduced KKT system
    # exactly (status_polish = 1).  The rows are already unit-norm and P = I, so Ruiz
    # scaling (scaling = 0) only costs time.  rho is fixed (adaptive_rho = False): OSQP's
    # adaptive rho refactors the KKT matrix whenever it changes rho, which cost more than the
    # iterations it saved (benchmarks/bench_qp.py trajectory, N = 256, interleaved best of 5:
    # rho = 3 adaptive 9.7 ms and 136 iterations per step, rho = 2 fixed 6.5 ms and 109; at
    # N = 64 1.61 -> 1.38 ms).  Every step polishes to the same solution (within 2e-8 of a
    # 1e-9-tolerance solve whatever the rho), so the presets' results do not move.  ADMM stops
    # at 1e-3: enough to name the active set that polishing solves exactly (the same answers to
    # the last bit as at 1e-4 on the benchmark's trajectories; interleaved best of 5, N = 256:
    # 9.9 -> 7.0 ms, N = 64: 1.93 -> 1.52 ms; at 3e-3 polishing picked other active sets, 5e-4
    # m/s off).  A polished
    # answer is kept only if it violates no row by more than FEAS and its multipliers have the
    # signs of its active bounds (`_duals_consistent`), else ADMM finishes at TIGHT.
    DEFAULTS = dict(verbose=False, eps_abs=1e-3, eps_rel=1e-3, polishing=True, polish_refine_iter=5,
                    warm_starting=True, rho=2.0, adaptive_rho=False, check_termination=10, scaling=0,
                    max_iter=10000, eps_prim_inf=1e-6)

    FEAS = 1e-6  # m/s: a polished answer violating a row by more than this is re-solved tightly

    # The slack QP mixes weights 1 and w on purpose: it needs OSQP's adaptive rho (with a fixed
    # rho it ran to max_iter at w = 1e4) and no Ruiz equilibration (which stalls it too), so
    # scaling stays 0 for it whatever is set.
    SLACK = dict(rho=3.0, adaptive_rho=True)

    def __init__(self, settings: Optional[dict] = None):
        self.settings = {**self.DEFAULTS, **(settings or {})}
        self.slack_settings = {**self.DEFAULTS, **self.SLACK, **(settings or {}), "scaling": 0}
        self._cache: dict[bool, tuple[int, object, _CSCLayout]] = {}
        self.setups = 0

    def _solver(self, rows: Rows, q: NDArray[np.float64], l: NDArray[np.float64], u: NDArray[np.float64],
                slack: bool, weight: float):
        import osqp

        p = rows.pattern
        vals = _values(rows, slack)
        cached = self._cache.get(slack)
        if cached is not None and cached[0] == p.version:
            _, solver, layout = cached
            solver.update(q=q, l=l, u=u, Ax=layout.data(vals))
            return solver
        n = 2 * p.N + (p.n_cbf if slack else 0)
        m = p.m + (p.n_cbf if slack else 0)
        layout = _CSCLayout(*_coo(p, slack), (m, n))
        diag = np.concatenate([np.ones(2 * p.N), np.full(n - 2 * p.N, weight)])
        solver = osqp.OSQP()
        settings = self.slack_settings if slack else self.settings
        solver.setup(sp.diags(diag, format="csc"), q, layout.matrix(vals), l, u, **settings)
        self._cache[slack] = (p.version, solver, layout)
        self.setups += 1
        return solver

    @staticmethod
    def _violation(rows: Rows, x: NDArray[np.float64], N: int) -> float:
        if not np.all(np.isfinite(x)):
            return np.inf
        return float(-np.min(rows.residual(np.asarray(x[: 2 * N]).reshape(N, 2)), initial=0.0))

    def solve(self, rows: Rows, u_ref: NDArray[np.float64], slack_weight: Optional[float] = None) -> SolveResult:
        """Hard QP (slack_weight None) or slack QP; never raises for a numerical failure."""
        from osqp import OSQPException

        t0 = time.perf_counter()
        slack = slack_weight is not None
        N = rows.pattern.N
        q = np.concatenate([-u_ref.ravel(), np.zeros(rows.pattern.n_cbf if slack else 0)])
        try:
            lower, upper = _bounds(rows, slack)
            solver = self._solver(rows, q, lower, upper, slack, slack_weight or 1.0)
            with _quiet_c_stdout():
                res = solver.solve(raise_error=False)
            iters = int(res.info.iter)
            if res.info.status_val == 1 and (res.info.status_polish != 1 or
                                             not _duals_consistent(res.y, lower, upper) or
                                             (not slack and self._violation(rows, res.x, N) > self.FEAS)):
                # Polishing failed, found no active set, guessed one whose multipliers have the
                # wrong sign (a feasible point that is not the optimum), or (hard QP) kept a row
                # violated by more than FEAS m/s: finish with ADMM at tight tolerances, warm-started.
                solver.update_settings(eps_abs=self.TIGHT, eps_rel=self.TIGHT)
                with _quiet_c_stdout():
                    res = solver.solve(raise_error=False)
                iters += int(res.info.iter)
                solver.update_settings(eps_abs=self.settings["eps_abs"], eps_rel=self.settings["eps_rel"])
        except (ValueError, RuntimeError, OSQPException) as exc:  # setup/update refusals (huge, non-finite data)
            return SolveResult(None, f"osqp error: {exc}", 0, time.perf_counter() - t0)
        status = res.info.status
        if res.info.status_val in (1, 2) and np.all(np.isfinite(res.x)):
            u = np.asarray(res.x[: 2 * N]).reshape(N, 2).copy()
            s = np.asarray(res.x[2 * N:]).copy() if slack else None
            return SolveResult(u, status, iters, time.perf_counter() - t0, s)
        return SolveResult(None, status, iters, time.perf_counter() - t0)


class CvxpyBackend:
    """Reference: a cvxpy Problem per layout, written with Parameters (DPP), re-solved each step."""

    name = "cvxpy"

    def __init__(self, solver: str = "CLARABEL", **solve_kwargs):
        self.solver = solver
        self.solve_kwargs = solve_kwargs
        self._cache: dict[bool, tuple[int, object, dict]] = {}
        self.setups = 0

    @staticmethod
    def _build(p: Pattern, slack: bool, weight: float):
        import cvxpy as cp

        N, n = p.N, p.n_cbf
        U = cp.Variable((N, 2), name="u")
        par = {"u_ref": cp.Parameter((N, 2), name="u_ref")}
        cost = cp.sum_squares(U - par["u_ref"])
        cons = []
        single = np.flatnonzero(p.pair_col[:n] < 0)
        pair = np.flatnonzero(p.pair_col[:n] >= 0)
        for name, idx in (("single", single), ("pair", pair)):
            if len(idx) == 0:
                continue
            par[name + "_ai"] = cp.Parameter((len(idx), 2), name=name + "_ai")
            par[name + "_lo"] = cp.Parameter(len(idx), name=name + "_lo")
            lhs = cp.sum(cp.multiply(par[name + "_ai"], U[p.robot[idx], :]), axis=1)
            if name == "pair":
                par["pair_aj"] = cp.Parameter((len(idx), 2), name="pair_aj")
                lhs = lhs + cp.sum(cp.multiply(par["pair_aj"], U[p.pair_col[idx], :]), axis=1)
            if slack:
                s = cp.Variable(len(idx), nonneg=True, name="s_" + name)
                par["s_" + name] = s
                lhs = lhs + s
                cost = cost + weight * cp.sum_squares(s)
            cons.append(lhs >= par[name + "_lo"])
        sp_idx = np.arange(n, p.m)
        if len(sp_idx):
            par["speed_ai"] = cp.Parameter((len(sp_idx), 2), name="speed_ai")
            par["speed_c"] = cp.Parameter(len(sp_idx), nonneg=True, name="speed_c")
            lhs = cp.sum(cp.multiply(par["speed_ai"], U[p.robot[sp_idx], :]), axis=1)
            cons += [lhs <= par["speed_c"], lhs >= -par["speed_c"]]
        prob = cp.Problem(cp.Minimize(cost), cons)
        assert prob.is_dcp(dpp=True)
        return prob, par, U, single, pair

    def solve(self, rows: Rows, u_ref: NDArray[np.float64], slack_weight: Optional[float] = None) -> SolveResult:
        import cvxpy as cp

        t0 = time.perf_counter()
        p = rows.pattern
        slack = slack_weight is not None
        cached = self._cache.get(slack)
        if cached is None or cached[0] != p.version:
            cached = (p.version, self._build(p, slack, slack_weight or 1.0))
            self._cache[slack] = cached
            self.setups += 1
        prob, par, U, single, pair = cached[1]
        # Relaxed rows have zero coefficients; a finite bound −1 keeps them strictly slack.
        lo = np.where(np.isfinite(rows.lower), rows.lower, -1.0)
        par["u_ref"].value = u_ref
        for name, idx in (("single", single), ("pair", pair)):
            if len(idx):
                par[name + "_ai"].value = rows.a_i[idx]
                par[name + "_lo"].value = lo[idx]
        if len(pair):
            par["pair_aj"].value = rows.a_j[pair]
        if "speed_ai" in par:
            par["speed_ai"].value = rows.a_i[p.n_cbf:]
            par["speed_c"].value = rows.upper[p.n_cbf:]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=self.solver, **self.solve_kwargs)
        except cp.error.SolverError as exc:
            return SolveResult(None, f"cvxpy solver error: {exc}", 0, time.perf_counter() - t0)
        stats = prob.solver_stats
        iters = int(stats.num_iters or 0) if stats is not None else 0
        if prob.status in (_OK, _INACCURATE) and U.value is not None and np.all(np.isfinite(U.value)):
            s = None
            if slack:
                s = np.zeros(p.n_cbf)
                for name, idx in (("single", single), ("pair", pair)):
                    if len(idx):
                        s[idx] = par["s_" + name].value
            return SolveResult(np.asarray(U.value, float).copy(), prob.status, iters, time.perf_counter() - t0, s)
        return SolveResult(None, str(prob.status), iters, time.perf_counter() - t0)
