"""Assumption and consistency checks on a Scenario (fast: `formsafe fly` runs them too).

Each `Check` states a rule, the two numbers it compares, whether it holds, and the
theorem or equation that needs it.  A scenario the checks cannot even evaluate (a
barrier undefined at a goal, a disconnected graph) yields failed checks with their
reasons, never an exception.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Optional

import numpy as np

from safety.barriers import domain_violations
from safety.params import BarrierParams, ParameterError

ROBUST_LAWS = ("robust", "robust+qp")


@dataclass
class Check:
    """One rule: ``lhs relation rhs`` (numbers), passed, the reference that needs it, and
    ``theorem4``: whether Theorem 4 (robust law) relies on it (exit codes use that)."""

    name: str
    passed: bool
    lhs: float
    relation: str
    rhs: float
    reference: str
    detail: str = ""
    theorem4: bool = True
    applicable: bool = True

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("lhs", "rhs"):
            v = d[k]
            d[k] = None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v
        return d

    def line(self) -> str:
        if not self.applicable:
            return f"[N/A] {self.name} ({self.reference}){' — ' + self.detail if self.detail else ''}"
        mark = "PASS" if self.passed else "FAIL"
        return f"[{mark}] {self.name}: {self.lhs:.6g} {self.relation} {self.rhs:.6g} ({self.reference}){' — ' + self.detail if self.detail else ''}"


def _cmp(name: str, lhs: float, rel: str, rhs: float, ref: str, detail: str = "", theorem4: bool = True) -> Check:
    ok = {"<": lhs < rhs, "<=": lhs <= rhs + 1e-12, ">": lhs > rhs, ">=": lhs >= rhs - 1e-12,
          "==": math.isclose(lhs, rhs, rel_tol=1e-9, abs_tol=1e-12)}[rel]
    return Check(name, bool(ok), float(lhs), rel, float(rhs), ref, detail, theorem4)


def human_positions(scenario, every: float = 0.5) -> np.ndarray:
    """Human positions the scenario visits: every knot and points every ``every`` seconds."""
    path = scenario.human_path
    T = min(float(path.times[-1]), float(scenario.get("duration")))
    ts = np.union1d(np.arange(0.0, T + 1e-9, every), path.times[path.times <= T])
    return np.array([path.state(float(t))[0] for t in ts])


def human_speed_max(scenario) -> float:
    """max ‖v_h‖ over the path (piecewise constant between knots)."""
    path = scenario.human_path
    if len(path.times) < 2:
        return 0.0
    v = np.diff(path.points, axis=0) / np.diff(path.times)[:, None]
    return float(np.max(np.linalg.norm(v, axis=1)))


def _law_params(scenario, law: str) -> tuple[Optional[BarrierParams], Optional[str]]:
    try:
        return scenario.law_params(law), None
    except ParameterError as exc:
        return None, str(exc)


def check_scenario(scenario, law: Optional[str] = None, e_x: Optional[float] = None,
                   rho1: Optional[float] = None) -> list[Check]:
    """Assumptions 1–4 and the standing conditions of Problem 1 on the scenario's numbers.

    e_x (the human-estimate error bound, when known) adds the honest-domain checks: the
    law (27) defined at every goal for every admissible error.  rho1 replaces ρ₁ of the
    scenario's noise as the own-position error radius (a Kalman filter's ρ₁(t), `synthesis`);
    the law's parameters stay the scenario's."""
    law = law or scenario.get("law")
    robust = law in ROBUST_LAWS
    b = scenario.data["barrier"]
    r_a, R0 = scenario.get("workspace.r_a"), scenario.get("workspace.R0")
    x0 = np.asarray(scenario.get("workspace.x0"), float)
    d_s, R_z, R_s = b["d_s"], b["R_z"], b["R_s"]
    rho1 = scenario.rho1 if rho1 is None else float(rho1)
    out: list[Check] = [
        _cmp("safety distance exceeds two footprints", d_s, ">", 2 * r_a, "Problem 1: d_s > 2 r_a"),
        _cmp("bump radii ordered", R_z, "<", R_s, "bump between (11) and (12): R_z < R_s"),
    ]
    if robust:
        ds_rob = b.get("d_s_robust")
        ds_rob = d_s + 2 * scenario.rho1 if ds_rob is None else ds_rob
        out.append(_cmp("robust safety distance covers the own-position error", ds_rob, ">=", d_s + 2 * rho1,
                        "Assumption 3: d_s_robust ≥ d_s + 2ρ₁", f"ρ₁ = {rho1:.6g}"))
    params, err = _law_params(scenario, law)
    if params is None:
        out.append(Check("law parameters valid", False, float("nan"), "", float("nan"),
                         "Assumptions 3–4", err or ""))
        return out
    if robust:
        out.append(_cmp("robust connectivity radius covers the own-position error", params.R + rho1, "<=",
                        scenario.R, "Assumption 4: R_robust = R − ρ₁ (the proof of (ii) needs R_robust + ρ₁ ≤ R)",
                        f"R_robust = {params.R:.6g}, ρ₁ = {rho1:.6g}"))
    out.append(_cmp("full avoidance zone contains the safety distance", max(params.d_s, params.d_s_h), "<", R_z,
                    "(12): σ = 1 for d_s ≤ d ≤ R_z", "d_s used by the law vs R_z"))
    out += _initial_checks(scenario, params, x0, R0)
    out += _formation_checks(scenario, params, x0)
    if robust and e_x is not None:
        out += _honest_domain_checks(scenario, params, rho1, float(e_x), x0)
    return out


def _honest_domain_checks(scenario, params: BarrierParams, rho1: float, e_x: float, x0: np.ndarray) -> list[Check]:
    """The law (27) is defined at x_i = x_id for every admissible error: the estimates x̂_i, x̂_h,
    x̂_j can each be off by ρ₁, e_x, ρ₁, and (8)–(10) need every active distance above d_s_robust."""
    d = scenario.offsets
    dn = np.linalg.norm(d, axis=1)
    i = int(dn.argmin())
    out = [_cmp("goal clear of the human's robust zone for every admissible error", float(dn[i]), ">",
                params.d_s_h + rho1 + e_x, "(27) at x_i = x_id: ‖d_i‖ > d_s,robust + ρ₁ + e_x",
                f"robot {i}: d_s,robust = {params.d_s_h:.4g}, ρ₁ = {rho1:.4g}, e_x = {e_x:.4g}")]
    if len(d) > 1:
        G = np.linalg.norm(d[:, None] - d[None], axis=2)
        np.fill_diagonal(G, np.inf)
        i, j = np.unravel_index(int(G.argmin()), G.shape)
        out.append(_cmp("goals clear of each other's robust zone for every admissible error", float(G[i, j]), ">",
                        params.d_s + rho1 + max(rho1, e_x),
                        "(27) at x_i = x_id: ‖d_i − d_j‖ > d_s,robust + ρ₁ + max(ρ₁, e_x)",
                        f"robots {i}, {j}: x̂_i and x̂_j both off by ρ₁ = {rho1:.4g}, or x̂_id by e_x = {e_x:.4g}"))
    H = human_positions(scenario)
    rg = np.linalg.norm(H[:, None, :] + d[None] - x0, axis=2) + e_x
    out.append(_cmp("every goal estimate inside the law's connectivity disc", float(rg.max()), "<", params.R,
                    "(2), (6) with x̂_h: ‖x_id − x0‖ + e_x < R_robust", f"e_x = {e_x:.4g}"))
    return out


def _initial_checks(scenario, params: BarrierParams, x0: np.ndarray, R0: float) -> list[Check]:
    x = scenario.initial_positions
    xh0 = scenario.human_path.points[0]
    r = np.linalg.norm(x - x0, axis=1)
    out = [_cmp("robots start inside W_c", float(r.max()), "<", R0, "Assumption 2", f"robot {int(r.argmax())}"),
           _cmp("robots start inside the law's connectivity disc", float(r.max()), "<", params.R,
                "(2) with the law's R", f"robot {int(r.argmax())}"),
           _cmp("human starts inside W_c", float(np.linalg.norm(xh0 - x0)), "<", R0, "Assumption 2")]
    D = np.linalg.norm(x[:, None] - x[None], axis=2)
    np.fill_diagonal(D, np.inf)
    nearest = D.min(axis=1)
    if len(x) == 1:  # the single-robot analysis of the proofs: no graph to connect
        out.append(Check("every robot has another in its sensing zone", True, float("nan"), "<=", params.R_s,
                         "Assumption 2", "not applicable: one robot", applicable=False))
    else:
        out.append(_cmp("every robot has another in its sensing zone", float(nearest.max()), "<=", params.R_s,
                        "Assumption 2", f"robot {int(nearest.argmax())}"))
    comps = _components(D <= params.R_s)
    out.append(_cmp("sensing graph connected (number of components)", float(comps), "==", 1.0, "Assumption 2"))
    bad = domain_violations(x, xh0, scenario.offsets, params)
    out.append(Check("initial configuration inside the barriers' domain", not bad, float(len(bad)), "==", 0.0,
                     "(2)–(12)", "; ".join(str(e) for e in bad[:3])))
    return out


def _components(adj: np.ndarray) -> int:
    n = len(adj)
    seen = np.zeros(n, bool)
    count = 0
    for s in range(n):
        if seen[s]:
            continue
        count += 1
        stack = [s]
        seen[s] = True
        while stack:
            k = stack.pop()
            for j in np.flatnonzero(adj[k] & ~seen):
                seen[j] = True
                stack.append(j)
    return count


def _formation_checks(scenario, params: BarrierParams, x0: np.ndarray) -> list[Check]:
    d = scenario.offsets
    H = human_positions(scenario)
    goals = H[:, None, :] + d[None]  # (T, N, 2)
    rg = np.linalg.norm(goals - x0, axis=2)
    t, i = np.unravel_index(int(rg.argmax()), rg.shape)
    out = [_cmp("every goal inside the law's connectivity disc, all visited human positions", float(rg.max()), "<",
                params.R, "(2), (6): ‖x_h + d_i − x0‖ < R", f"robot {i} at human position {H[t].round(3).tolist()}")]
    dn = np.linalg.norm(d, axis=1)
    out.append(_cmp("every goal outside the human's safety disc", float(dn.min()), ">", params.d_s_h,
                    "(10): ‖x_id − x_h‖ = ‖d_i‖ > d_s (law)", f"robot {int(dn.argmin())}"))
    if len(d) > 1:
        G = np.linalg.norm(d[:, None] - d[None], axis=2)
        np.fill_diagonal(G, np.inf)
        out.append(_cmp("goals pairwise farther than the safety distance", float(G.min()), ">", params.d_s,
                        "(10): ‖x_id − x_jd‖ > d_s (law)"))
    worst = 0
    first = ""
    for k in range(0, len(H), max(1, len(H) // 50)):
        bad = domain_violations(H[k] + d, H[k], d, params)
        if bad and not first:
            first = f"at human position {H[k].round(3).tolist()}: {bad[0]}"
        worst = max(worst, len(bad))
    out.append(Check("barrier defined at the formation, every visited human position", worst == 0, float(worst),
                     "==", 0.0, "(2)–(12) at x_i = x_id", first))
    return out
