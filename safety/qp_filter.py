"""The robust QP safety filter around a formation law.

Each step, given the law's command u_law (the robust gradient law (27), or the plain
goal-tracking law `goal_tracking_law`), return

    u = argmin Σ_i ‖u_i − u_law,i‖²

subject to control-barrier conditions built from the barrier constraints (2) and (8) with
the robust margins R_robust and d_s_robust (Assumptions 3–4) carried by the `BarrierParams`
given, robust against the human's velocity ball ‖v_h − v̂_h‖ ≤ e_v, and an optional speed
limit.  The rows and their derivation are in `safety.qp_rows`; the two formulations
(OSQP fast path, cvxpy reference) in `safety.qp_solvers`.

    >>> f = QPFilter(params, mode="centralized", backend="osqp")
    >>> u, info = f.filter(positions, human, human_velocity, u_law)

Backends: "osqp" (the fast path for both modes), "exact" (decentralised only: each robot's
QP is a projection onto a polygon in the plane, solved exactly for all robots at once by
`safety.qp_exact`; the default for that mode), "cvxpy" (the readable DPP reference).

Discretisation.  The conditions are continuous-time.  With an Euler step dt ≤ 1/γ the pair
and human rows are also invariant in discrete time (their h is convex, so
h(x + dt·u) ≥ h + dt·ḣ ≥ (1 − γ·dt)·h); the boundary row's h is concave and can lose
O(dt²‖u‖²/R) per step.

Failure policy (never an exception that ends a run, never an unsafe command reported as fine):

* non-finite position, human position or human velocity: the solver is not called, every
  robot gets u = 0 (brake), status "bad_input";
* non-finite rows of u_law: those robots' nominal becomes 0 (the QP then returns the safe
  command closest to stopping), status "fallback_law", the robots are listed;
* QP infeasible, failed, or its answer violating a row by more than `feas_tol` m/s:
  fallback="slack" (default) solves the slack QP (minimal weighted violation, speed limits
  kept) and reports the rows it violates; fallback="brake" returns u = 0 and reports the rows
  u = 0 violates; if the slack QP also fails, or its answer breaks a speed row (extreme
  data), u = 0.  `info.fallback` is True in all of these; a run's metrics count them
  (`qp_fallback_steps`, `qp_fallback_by_status`).  No solver exception leaves the filter.

Sparsity and fixed patterns: see `safety.qp_rows` (Verlet list, relaxed rows).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .params import BarrierParams
from .qp_rows import (BOUNDARY, HUMAN, KIND_NAMES, ROBOT, SPEED, ClassK, Pattern, Rows, VerletPairs,
                      assemble, make_pattern, row_label)
from .qp_exact import ExactBackend
from .qp_solvers import CvxpyBackend, OSQPBackend, SolveResult

MODES = ("centralized", "decentralized")
BACKENDS = ("exact", "osqp", "cvxpy")
DEFAULT_BACKEND = {"centralized": "osqp", "decentralized": "exact"}
FALLBACKS = ("slack", "brake")
STATUS_CODES = {"optimal": 0, "fallback_law": 1, "fallback_slack": 2, "fallback_brake": 3, "bad_input": 4}
OPTION_KEYS = ("mode", "backend", "gamma", "gamma_boundary", "gamma_robot", "gamma_human", "class_k_power",
               "speed_limit", "e_v", "e_x", "fallback", "slack_weight", "skin", "feas_tol", "active_tol",
               "cvxpy_solver")


@dataclass
class QPInfo:
    """Per-step record of the filter.

    u_law: the command given (N, 2), as given; u_filtered: the command returned (N, 2);
    intervention: ‖u_filtered − u_law‖ over the team (non-finite law rows count as 0);
    intervention_per_robot (N,); rows: every row's numbers (`safety.qp_rows.Rows`, None for
    bad input); h: barrier value per row; residual_law: the CBF-condition margin of u_law
    per row in m/s (negative: the law alone would violate that row); residual: the same for
    u_filtered; active: indices of enforced rows with residual ≤ active_tol; violated:
    indices of rows u_filtered violates by more than feas_tol; status: "optimal",
    "fallback_slack", "fallback_brake", "fallback_law" or "bad_input"; solver_status: the
    solver's own word; iterations; solve_time (solver, s); step_time (whole call, s);
    fallback; fallback_reason; fallback_robots; rebuilt (a new row layout was set up).
    """

    u_law: NDArray[np.float64]
    u_filtered: NDArray[np.float64]
    intervention: float
    intervention_per_robot: NDArray[np.float64]
    rows: Optional[Rows]
    h: NDArray[np.float64]
    residual_law: NDArray[np.float64]
    residual: NDArray[np.float64]
    active: NDArray[np.int64]
    violated: NDArray[np.int64]
    status: str
    solver_status: str
    iterations: int
    solve_time: float
    step_time: float = 0.0
    fallback: bool = False
    fallback_reason: str = ""
    fallback_robots: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    rebuilt: bool = False

    @property
    def law_violations(self) -> NDArray[np.int64]:
        """Rows the law's command alone would have violated (residual_law < 0)."""
        return np.flatnonzero(self.residual_law < -1e-9)

    def describe(self, rows: ArrayLike) -> list[str]:
        """Labels of the given row indices (e.g. info.active)."""
        return [] if self.rows is None else [row_label(self.rows, int(k)) for k in np.atleast_1d(rows)]

    def min_barrier(self, kind: int) -> float:
        """Smallest barrier value of one family (BOUNDARY, HUMAN, ROBOT); NaN if none."""
        if self.rows is None:
            return float("nan")
        sel = (self.rows.pattern.kind == kind) & self.rows.enforced & np.isfinite(self.h)
        return float(np.min(self.h[sel])) if np.any(sel) else float("nan")

    def record(self) -> dict[str, NDArray]:
        """Fixed-shape log fields of this step (per robot (N,) or scalars), for the step log."""
        N = len(self.u_filtered)
        min_law = np.full(N, np.inf)
        n_active = np.zeros(N, np.int64)
        deficit = np.zeros(N)
        if self.rows is not None and len(self.residual_law):
            pat = self.rows.pattern
            _per_robot_record(pat.robot, pat.pair_col, pat.n_cbf, self.rows.enforced, self.residual_law,
                              self.active, min_law, n_active, deficit)
        fb = np.zeros(N, bool)
        if self.fallback:
            fb[self.fallback_robots] = True
        return {"qp_u_nominal": np.where(np.isfinite(self.u_law), self.u_law, np.nan),
                "qp_intervention": self.intervention_per_robot, "qp_min_residual_law": min_law,
                "qp_n_active": n_active, "qp_barrier_deficit": deficit, "qp_fallback": fb, "qp_status_code": np.int64(STATUS_CODES[self.status]),
                "qp_iterations": np.int64(self.iterations), "qp_solve_time": np.float64(self.solve_time),
                "qp_step_time": np.float64(self.step_time)}

    def summary(self) -> dict:
        """Scalars for a log record."""
        return {
            "qp_status": self.status, "qp_solver_status": self.solver_status,
            "qp_iterations": self.iterations, "qp_solve_time": self.solve_time, "qp_step_time": self.step_time,
            "qp_fallback": self.fallback, "qp_intervention": self.intervention,
            "qp_intervened": bool(self.intervention > 1e-6), "qp_active": int(len(self.active)),
            "qp_violated": int(len(self.violated)), "qp_law_violations": int(len(self.law_violations)),
            "qp_rebuilt": self.rebuilt,
            "qp_min_h_boundary": self.min_barrier(BOUNDARY), "qp_min_h_human": self.min_barrier(HUMAN),
            "qp_min_h_robot": self.min_barrier(ROBOT),
        }


@dataclass
class FeasibilityReport:
    """Whether the robust constraints can be met at a configuration, and which rows conflict."""

    feasible: bool
    outside: list[str]
    conflicts: list[str]

    def __str__(self) -> str:
        if self.feasible:
            return "robust QP constraints feasible"
        lines = ["robust QP constraints infeasible:"]
        lines += [f"  outside the robust set: {s}" for s in self.outside]
        lines += [f"  conflicting row: {s}" for s in self.conflicts]
        return "\n".join(lines)


@njit(cache=True)
def _per_robot_record(robot, pair_col, n_cbf, enforced, residual_law, active, min_law, n_active, deficit):
    """Per robot: the smallest law residual over its enforced rows, its active rows, and its
    barrier deficit: by how much (m/s) the law alone breaks its worst barrier row (2)/(8),
    speed rows left out.  Rows are normalised (safety.qp_rows), so the filter must move the
    command at least that far because of a barrier, whatever the speed limit does; a pair
    row of the centralised QP counts for both of its robots."""
    for k in range(len(robot)):
        if enforced[k]:
            min_law[robot[k]] = min(min_law[robot[k]], residual_law[k])
            if k < n_cbf and residual_law[k] < 0.0:
                deficit[robot[k]] = max(deficit[robot[k]], -residual_law[k])
                if pair_col[k] >= 0:
                    deficit[pair_col[k]] = max(deficit[pair_col[k]], -residual_law[k])
    for k in active:
        n_active[robot[k]] += 1


def goal_tracking_law(positions: ArrayLike, human: ArrayLike, human_velocity: ArrayLike, offsets: ArrayLike,
                      gain: float = 1.0) -> NDArray[np.float64]:
    """Plain goal-tracking nominal u_i = v̂_h − k (x_i − x_id), x_id = x̂_h + d_i (6).

    The nominal of the 'qp' law: no barrier terms, safety comes from the QP alone.
    positions (N, 2); human, human_velocity (2,) or (N, 2); offsets (N, 2); gain k > 0 (1/s).
    """
    x = np.asarray(positions, float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"positions: expected shape (N, 2), got {x.shape}")
    if not (np.isfinite(gain) and gain > 0):
        raise ValueError(f"gain = {gain!r}: must be a positive finite number (1/s)")
    xh = np.broadcast_to(np.asarray(human, float), x.shape)
    vh = np.broadcast_to(np.asarray(human_velocity, float), x.shape)
    off = np.asarray(offsets, float)
    if off.shape != x.shape:
        raise ValueError(f"offsets: expected shape {x.shape}, got {off.shape}")
    return vh - gain * (x - (xh + off))


def _per_robot(a: ArrayLike, N: int, name: str) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=float)
    if arr.shape == (2,):
        return np.broadcast_to(arr, (N, 2))
    if arr.shape != (N, 2):
        raise ValueError(f"{name}: expected shape (2,) or ({N}, 2), got {arr.shape}")
    return arr


def _bad_rows(a: NDArray[np.float64]) -> NDArray[np.int64]:
    return np.flatnonzero(~np.all(np.isfinite(a), axis=1))


class QPFilter:
    """Robust CBF-QP safety filter (see the module docstring).

    params: BarrierParams with the robust R and d_s (e.g. `robust_params(...)`); mode:
    "centralized" (one QP over all robots) or "decentralized" (robot i's own QP over u_i,
    pair rows split half and half); backend: "osqp" (fast path, OSQP updated and
    warm-started), "exact" (decentralized only: every robot's 2-D QP solved exactly at once,
    `safety.qp_exact`) or "cvxpy" (reference); None picks `DEFAULT_BACKEND[mode]` (osqp for
    centralized, exact for decentralized).
    gamma: class-K gain (1/s for power 1) of every family, overridden per family by
    gamma_boundary, gamma_robot, gamma_human; class_k_power: p in α(h) = γ·sign(h)|h|^p;
    speed_limit: u_max (m/s) per robot, scalar or (N,) sequence, None for none; e_v: radius
    of the human-velocity ball (m/s); e_x: extra human-position uncertainty added to the
    human's safety distance (m); fallback: "slack" or "brake"; slack_weight: w of the slack
    QP; skin: Verlet-list skin (m, default R_s/4); feas_tol: accepted row violation (m/s);
    active_tol: margin under which a row counts as active (m/s); osqp_settings: overrides
    of OSQP's settings; cvxpy_solver: solver name for the reference.
    """

    def __init__(self, params: BarrierParams, mode: str = "centralized", backend: Optional[str] = None, *,
                 gamma: float = 1.0, gamma_boundary: Optional[float] = None, gamma_robot: Optional[float] = None,
                 gamma_human: Optional[float] = None, class_k_power: float = 1.0,
                 speed_limit: Optional[float | ArrayLike] = None, e_v: float = 0.0, e_x: float = 0.0,
                 fallback: str = "slack", slack_weight: float = 1e4, skin: Optional[float] = None,
                 feas_tol: float = 1e-5, active_tol: float = 1e-6, osqp_settings: Optional[dict] = None,
                 cvxpy_solver: str = "CLARABEL"):
        if not isinstance(params, BarrierParams):
            raise TypeError(f"params: expected BarrierParams, got {type(params).__name__}")
        if not isinstance(mode, str) or mode not in MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {', '.join(MODES)}")
        if backend is None:
            backend = DEFAULT_BACKEND.get(mode, "osqp")
        for name, value, allowed in (("backend", backend, BACKENDS), ("fallback", fallback, FALLBACKS)):
            if not isinstance(value, str) or value not in allowed:
                raise ValueError(f"{name} = {value!r}: must be one of {', '.join(allowed)}")
        if backend == "exact" and mode != "decentralized":
            raise ValueError(f"backend = 'exact' with mode = {mode!r}: the exact planar solver needs "
                             "mode = 'decentralized' (each robot's QP in the plane); use 'osqp' or 'cvxpy'")
        self.params, self.mode, self.backend_name, self.fallback = params, mode, backend, fallback
        self.class_k = ClassK(boundary=gamma if gamma_boundary is None else gamma_boundary,
                              robot=gamma if gamma_robot is None else gamma_robot,
                              human=gamma if gamma_human is None else gamma_human, power=class_k_power)
        for name, value in (("e_v", e_v), ("e_x", e_x)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} = {value!r}: must be a finite number ≥ 0")
        for name, value in (("slack_weight", slack_weight), ("feas_tol", feas_tol), ("active_tol", active_tol)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: must be a positive finite number")
        self.e_v, self.e_x = float(e_v), float(e_x)
        self.slack_weight, self.feas_tol, self.active_tol = float(slack_weight), float(feas_tol), float(active_tol)
        self.speed_limit = None if speed_limit is None else np.atleast_1d(np.asarray(speed_limit, float))
        if self.speed_limit is not None and not np.all(np.isfinite(self.speed_limit) & (self.speed_limit > 0)):
            raise ValueError(f"speed_limit = {speed_limit!r}: must be positive finite speed(s) (m/s) or None")
        skin = params.R_s / 4.0 if skin is None else float(skin)
        if not (np.isfinite(skin) and skin > 0):
            raise ValueError(f"skin = {skin!r}: must be a positive finite distance (m)")
        self.verlet = VerletPairs(params.R_s, skin)
        self.solver = {"exact": lambda: ExactBackend(osqp_settings), "osqp": lambda: OSQPBackend(osqp_settings),
                       "cvxpy": lambda: CvxpyBackend(cvxpy_solver)}[backend]()
        self._pattern: Optional[Pattern] = None
        self._version = 0

    @classmethod
    def from_options(cls, params: BarrierParams, options: Optional[dict] = None, **defaults) -> "QPFilter":
        """A filter from a table of options (e.g. a scenario's [qp] table); keys are the
        keyword arguments of `QPFilter` (`OPTION_KEYS`).  `defaults` fill keys the table lacks;
        an unknown key is refused by name."""
        options = dict(options or {})
        unknown = sorted(set(options) - set(OPTION_KEYS))
        if unknown:
            raise ValueError(f"qp option(s) {', '.join(unknown)}: unknown; allowed: {', '.join(OPTION_KEYS)}")
        return cls(params, **{**defaults, **options})

    def __call__(self, positions, human, human_velocity, u_law):
        """Same as `filter` (so a QPFilter is the simulator's qp_filter hook)."""
        return self.filter(positions, human, human_velocity, u_law)

    # -- layout ---------------------------------------------------------------------------
    def _u_max(self, N: int) -> Optional[NDArray[np.float64]]:
        if self.speed_limit is None:
            return None
        if self.speed_limit.size not in (1, N):
            raise ValueError(f"speed_limit: {self.speed_limit.size} values for {N} robots")
        return np.broadcast_to(self.speed_limit, (N,)).astype(float)

    def _layout(self, x: NDArray[np.float64]) -> bool:
        """Refresh the Verlet list and the row layout; True when the layout changed."""
        N = len(x)
        rebuilt_list = self.verlet.update(x)
        p = self._pattern
        if p is not None and p.N == N and not rebuilt_list:
            return False
        speed = self.speed_limit is not None
        if self.mode == "centralized":
            I, J = self.verlet.pairs()
            if p is not None and p.N == N:
                have = p.robot[2 * N:p.n_cbf] * N + p.pair_col[2 * N:p.n_cbf]
                if np.all(np.isin(I * N + J, have)):
                    return False  # the current layout already holds every candidate pair
            self._version += 1
            self._pattern = make_pattern("centralized", N, (I, J), speed, self._version)
        else:
            K = self.verlet.slots.shape[1]
            if p is not None and p.N == N and p.K >= K:
                return False
            self._version += 1
            self._pattern = make_pattern("decentralized", N, K, speed, self._version)
        return True

    def rows(self, positions: ArrayLike, human: ArrayLike, human_velocity: ArrayLike) -> Rows:
        """The constraint rows at one configuration (finite inputs only)."""
        x = np.asarray(positions, float)
        N = len(x)
        self._layout(x)
        return assemble(self._pattern, self.verlet.slots, x, _per_robot(human, N, "human"),
                        _per_robot(human_velocity, N, "human_velocity"), self.params, self.class_k,
                        self.e_v, self.e_x, self._u_max(N))

    # -- one step -----------------------------------------------------------------------
    def filter(self, positions: ArrayLike, human: ArrayLike, human_velocity: ArrayLike,
               u_law: ArrayLike) -> tuple[NDArray[np.float64], QPInfo]:
        """Filtered command (N, 2) and the step's `QPInfo`.

        positions (N, 2): (estimated) robot positions; human, human_velocity: (2,) or (N, 2)
        (one estimate per robot); u_law (N, 2).  Wrong shapes raise ValueError; non-finite
        values get the documented safe reaction (module docstring), never the solver.
        """
        t0 = time.perf_counter()
        x = np.asarray(positions, dtype=float)
        if x.ndim != 2 or x.shape[1] != 2 or len(x) == 0:
            raise ValueError(f"positions: expected shape (N, 2) with N ≥ 1, got {x.shape}")
        N = len(x)
        xh, vh = _per_robot(human, N, "human"), _per_robot(human_velocity, N, "human_velocity")
        law = np.asarray(u_law, dtype=float)
        if law.shape != (N, 2):
            raise ValueError(f"u_law: expected shape ({N}, 2), got {law.shape}")
        self._u_max(N)
        bad = [f"{name} row(s) {list(_bad_rows(a))}" for name, a in (("positions", x), ("human", xh),
                                                                    ("human_velocity", vh)) if len(_bad_rows(a))]
        if bad:
            return self._brake_only(law, "non-finite input: " + "; ".join(bad), t0)
        bad_law = _bad_rows(law)
        u_ref = np.where(np.isfinite(law).all(axis=1, keepdims=True), law, 0.0)
        rebuilt = self._layout(x)
        rows = assemble(self._pattern, self.verlet.slots, x, xh, vh, self.params, self.class_k,
                        self.e_v, self.e_x, self._u_max(N))
        r_law = rows.residual(u_ref)  # computed once: the record's residual_law
        if np.min(r_law, initial=np.inf) >= 0.0:
            # The nominal already meets every row: it is the QP's unique minimiser, exactly.
            res = SolveResult(u_ref, "nominal feasible (not solved)", 0, 0.0)
        else:
            res = self.solver.solve(rows, u_ref)
        info = self._accept_or_fallback(rows, law, u_ref, res, r_law)
        if len(bad_law) and not info.fallback:
            info.status, info.fallback = "fallback_law", True
            info.fallback_reason = f"non-finite u_law row(s) {list(bad_law)}: nominal replaced by 0"
            info.fallback_robots = bad_law
        info.rebuilt, info.step_time = rebuilt, time.perf_counter() - t0
        return info.u_filtered, info

    def _accept_or_fallback(self, rows: Rows, law, u_ref, res: SolveResult, r_law) -> QPInfo:
        """Accept the hard QP's answer if it holds every row within feas_tol, else fall back."""
        r = None if res.u is None else (r_law if res.u is u_ref else rows.residual(res.u))
        if r is not None and np.min(r, initial=np.inf) >= -self.feas_tol:
            return self._info(rows, law, u_ref, res.u, res, "optimal", r_law, r)
        reason = f"QP {res.status}" if res.u is None else f"QP {res.status} answer violates rows by > {self.feas_tol}"
        if self.fallback == "slack":
            slack = self.solver.solve(rows, u_ref, self.slack_weight)
            if slack.u is not None and not self._breaks_hard_rows(rows, slack.u):
                info = self._info(rows, law, u_ref, slack.u, slack, "fallback_slack", r_law)
                info.iterations += res.iterations
                info.solve_time += res.seconds
                return self._mark(info, rows, reason + "; slack QP solution returned")
            reason += f"; slack QP {slack.status}" if slack.u is None else "; slack QP answer exceeds the speed limit"
        u0 = np.zeros_like(u_ref)
        info = self._info(rows, law, u_ref, u0, res, "fallback_brake", r_law)
        return self._mark(info, rows, reason + "; braking to u = 0")

    def _breaks_hard_rows(self, rows: Rows, u: NDArray[np.float64]) -> bool:
        """The slack QP relaxes only the barrier rows; at extreme data (h ~ 1e50) its solver can
        stop with the speed rows broken too, an answer that must not reach a vehicle."""
        hard = rows.residual(u)[rows.pattern.n_cbf:]
        return bool(np.min(hard, initial=np.inf) < -self.feas_tol)

    def _mark(self, info: QPInfo, rows: Rows, reason: str) -> QPInfo:
        info.fallback, info.fallback_reason = True, reason
        info.fallback_robots = np.unique(rows.pattern.robot[info.violated]) if len(info.violated) else \
            np.arange(rows.pattern.N)
        return info

    def _info(self, rows: Rows, law, u_ref, u, res: SolveResult, status: str, r_law, r=None) -> QPInfo:
        r = rows.residual(u) if r is None else r
        d = u - u_ref
        per = np.sqrt(np.einsum("ij,ij->i", d, d))
        active = np.flatnonzero(rows.enforced & (r <= self.active_tol))
        return QPInfo(u_law=law.copy(), u_filtered=u, intervention=float(np.sqrt(np.sum(per**2))),
                      intervention_per_robot=per, rows=rows, h=rows.h, residual_law=r_law, residual=r,
                      active=active, violated=np.flatnonzero(r < -self.feas_tol), status=status,
                      solver_status=res.status, iterations=res.iterations, solve_time=res.seconds)

    def _brake_only(self, law, reason: str, t0: float) -> tuple[NDArray[np.float64], QPInfo]:
        N = len(law)
        u = np.zeros((N, 2))
        empty = np.zeros(0)
        info = QPInfo(u_law=law.copy(), u_filtered=u, intervention=float("nan"),
                      intervention_per_robot=np.full(N, np.nan), rows=None, h=empty, residual_law=empty,
                      residual=empty, active=np.zeros(0, np.int64), violated=np.zeros(0, np.int64),
                      status="bad_input", solver_status="not called", iterations=0, solve_time=0.0,
                      step_time=time.perf_counter() - t0, fallback=True, fallback_reason=reason + "; braking to u = 0",
                      fallback_robots=np.arange(N))
        return u, info

    # -- before a run ---------------------------------------------------------------------
    def check_feasible(self, positions: ArrayLike, human: ArrayLike, human_velocity: ArrayLike,
                       u_law: Optional[ArrayLike] = None) -> FeasibilityReport:
        """Are the robust rows satisfiable at this configuration (e.g. t = 0)?  Lists the
        barrier rows already negative (outside the robust set) and the rows the
        least-violation (slack) QP must violate."""
        x = np.asarray(positions, float)
        for name, a in (("positions", x), ("human", human), ("human_velocity", human_velocity)):
            if not np.all(np.isfinite(np.asarray(a, float))):
                raise ValueError(f"{name}: not finite, cannot check feasibility")
        rows = self.rows(x, human, human_velocity)
        outside = [row_label(rows, k) for k in np.flatnonzero(rows.enforced & (rows.h < 0))]
        u_ref = np.zeros_like(x) if u_law is None else np.asarray(u_law, float)
        res = self.solver.solve(rows, u_ref)
        if res.u is not None and np.min(rows.residual(res.u), initial=np.inf) >= -self.feas_tol:
            return FeasibilityReport(not outside, outside, [])
        slack = self.solver.solve(rows, u_ref, self.slack_weight)
        if slack.u is None:
            return FeasibilityReport(False, outside, [f"slack QP failed: {slack.status}"])
        bad = np.flatnonzero(rows.residual(slack.u) < -self.feas_tol)
        return FeasibilityReport(False, outside, [row_label(rows, k) for k in bad])


__all__ = ["QPFilter", "QPInfo", "FeasibilityReport", "goal_tracking_law", "MODES", "BACKENDS", "DEFAULT_BACKEND",
           "OPTION_KEYS",
           "BOUNDARY", "HUMAN", "ROBOT", "SPEED", "KIND_NAMES"]
