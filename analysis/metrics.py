"""Metrics of a run (metrics.json), computed from the per-step log arrays.

Distances are true distances (not estimates); the interval minima over each step's
substeps are used, so a violation between two samples is counted.
"""

from __future__ import annotations

import re
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray

from safety.qp_filter import STATUS_CODES

from . import __version__
from .scenario import Scenario


def critical_ratio(arrays: dict[str, NDArray], d_s_robust: float,
                   d_s_h_robust: Optional[float] = None) -> NDArray[np.float64]:
    """max_{j≠i} d_s,robust / d_ij per step and robot (Fig. 3), over robots and the human: each
    distance against its own robust distance (d_s,h,robust for the human, when it differs: with
    barrier.human_margin = "estimator"), so that 1 is contact with that disc for both kinds."""
    d_h = d_s_robust if d_s_h_robust is None else d_s_h_robust
    return np.maximum(d_s_robust / arrays["min_dist_robot"], d_h / arrays["min_dist_human"])


def goal_error(arrays: dict[str, NDArray]) -> NDArray[np.float64]:
    """‖x_i − x_id‖ per step and robot (Fig. 5d), at the true human position."""
    return np.linalg.norm(arrays["x_true"] - arrays["goal_true"], axis=-1)


def violation_steps(arrays: dict[str, NDArray], d_s: float, d_s_h: float, R: float) -> NDArray[np.bool_]:
    """Steps with a true distance < d_s (robot–robot, robot–human) or ‖x_i − x0‖ ≥ R0 − r_a."""
    bad = (arrays["min_dist_robot"] < d_s) | (arrays["min_dist_human"] < d_s_h) | (arrays["max_radius"] >= R)
    return bad.any(axis=1)


def _finite_or_none(v: float) -> Any:
    return float(v) if np.isfinite(v) else None


def compute_metrics(scenario: Scenario, law: str, seed: int, arrays: dict[str, NDArray],
                    outcome: dict[str, Any]) -> dict[str, Any]:
    """The metrics of a run (safety, distances, goal error), plus estimation errors when the log has them."""
    nominal = scenario.nominal_params()
    law_params = scenario.law_params(law)
    d_s_law = law_params.d_s
    m: dict[str, Any] = {"scenario": scenario.name, "scenario_sha256": scenario.digest(), "law": law, "seed": seed,
                         "formsafe_version": __version__, "steps": int(len(arrays.get("t", []))),
                         "wall_time_s": outcome.get("wall_time_s"), "completed": bool(outcome.get("completed")),
                         "stop_reason": outcome.get("stop_reason"), "stop_message": outcome.get("message"),
                         "d_s": nominal.d_s, "d_s_robust": d_s_law}
    m.update(safety_summary(outcome))
    if m["steps"] == 0:
        return m
    ge = goal_error(arrays)
    last = max(1, int(round(0.2 * len(ge))))
    m.update({
        "min_interrobot_distance": _finite_or_none(arrays["min_dist_robot"].min()),
        "min_human_distance": float(arrays["min_dist_human"].min()),
        "max_critical_ratio": float(critical_ratio(arrays, d_s_law, law_params.d_s_h).max()),
        "max_radius": float(arrays["max_radius"].max()),
        "final_goal_error": ge[-1].tolist(),
        "mean_goal_error_last_20pct": float(ge[-last:].mean()),
        "safety_violations": int(violation_steps(arrays, nominal.d_s, nominal.d_s_h, scenario.R).sum()),
        "simulated_time_s": float(arrays["t"][-1] + scenario.get("dt")),
    })
    if "safe" not in outcome:  # a log from before the runtime monitor: judge by its steps
        m["safe"] = m["safety_violations"] == 0
    if m["wall_time_s"]:
        m["real_time_factor"] = m["simulated_time_s"] / m["wall_time_s"]
    m.update(estimation_metrics(arrays))
    m.update(qp_metrics(arrays))
    m.update(qp_binding_metrics(arrays))
    return m


def qp_metrics(arrays: dict[str, NDArray]) -> dict[str, Any]:
    """How often the QP filter fell back (slack, brake, law replaced, bad input), by status: a
    solver failure is never silent, it is a counted fallback (safety.qp_filter's docstring)."""
    if "qp_fallback" not in arrays:
        return {}
    names = {code: name for name, code in STATUS_CODES.items()}
    codes = np.asarray(arrays.get("qp_status_code", np.zeros(len(arrays["qp_fallback"]), np.int64)), np.int64)
    by_status = {names.get(int(c), f"code {int(c)}"): int(n) for c, n in zip(*np.unique(codes, return_counts=True))
                 if names.get(int(c)) != "optimal"}
    return {"qp_fallback_steps": int(np.any(arrays["qp_fallback"], axis=1).sum()), "qp_fallback_by_status": by_status}


# --- issue 22: how often the QP's barrier rows, not its speed rows, change the command ---------
BINDING_TOL = 1e-6  # m/s: a barrier row the law breaks by more than this moves the command


def qp_binding(arrays: dict[str, NDArray]) -> NDArray[np.float64]:
    """Per step, the largest barrier deficit over the robots (m/s): by how much the law's
    command alone breaks a barrier row (2)/(8) of the QP (safety.qp_filter's record; the
    rows are normalised, so the filter changes the command by at least that much).  Speed
    rows are left out: clipping to the speed limit alone is not a barrier binding."""
    return np.nan_to_num(np.asarray(arrays["qp_barrier_deficit"], float), nan=0.0).max(axis=1)


def qp_binding_metrics(arrays: dict[str, NDArray]) -> dict[str, Any]:
    """qp_active_fraction: share of steps where a barrier row binds and moves the command by
    more than BINDING_TOL; qp_max_correction [m/s]: the largest such barrier-forced change.
    Both None for a run without a QP filter (or a log from before the field existed)."""
    if "qp_barrier_deficit" not in arrays or len(arrays["qp_barrier_deficit"]) == 0:
        return {"qp_active_fraction": None, "qp_max_correction": None}
    deficit = qp_binding(arrays)
    return {"qp_active_fraction": float((deficit > BINDING_TOL).mean()), "qp_max_correction": float(deficit.max())}
# --- end issue 22 -----------------------------------------------------------------------------


def safety_summary(outcome: dict[str, Any]) -> dict[str, Any]:
    """The runtime monitor's verdict (analysis.monitor) as it is in the run's outcome;
    `stuck_robots` counts robots (one robot stuck twice is one), `stuck` lists the episodes."""
    stuck = outcome.get("stuck") or []
    robots = {int(m.group(1)) for m in (re.match(r"robot (\d+) ", str(e)) for e in stuck) if m}
    return {"safe": bool(outcome.get("safe", True)), "violation_events": int(outcome.get("violations", 0)),
            "assumption_breaches": int(outcome.get("assumption_breaches", 0)),
            "first_assumption_breach": outcome.get("first_assumption_breach"),
            "bounds": outcome.get("bounds") or {},
            "first_violation_t": outcome.get("first_violation_t"), "first_violation": outcome.get("first_violation"),
            "stuck_robots": len(robots), "stuck": stuck}


def _max_finite(v: NDArray) -> Any:
    """The largest finite value (a step without an estimate, e.g. a failsafe's, is NaN), or None."""
    f = np.asarray(v, float)[np.isfinite(v)]
    return float(f.max()) if f.size else None


def estimation_metrics(arrays: dict[str, NDArray]) -> dict[str, Any]:
    """Errors of the estimates against the truth (simulation) and how often ‖x_i − x̂_i‖ ≤ ρ₁,
    over the steps that had an estimate (a step whose control failed has none: its NaN
    would hide the error of every step before it)."""
    own = np.linalg.norm(arrays["x_true"] - arrays["x_hat"], axis=-1)
    hp = np.linalg.norm(arrays["human_hat"] - arrays["human_true"][:, None, :], axis=-1)
    hv = np.linalg.norm(arrays["human_vel_hat"] - arrays["human_vel_true"][:, None, :], axis=-1)
    seen = np.isfinite(own)
    return {"max_own_estimation_error": _max_finite(own),
            "max_human_position_error": _max_finite(hp),
            "max_human_velocity_error": _max_finite(hv),
            "margin_held_fraction": float((own[seen] <= np.broadcast_to(arrays["rho1"], own.shape)[seen]).mean())
            if seen.any() else None}


# quantities of every step of a flight, the failsafe phase included (a hold is a phase of the flight)
SAFETY_KEYS = ("min_interrobot_distance", "min_human_distance", "max_critical_ratio", "max_radius",
               "safety_violations")
NO_TRUTH = ("a flight has no true position: its x_true is the vehicle's reported (telemetry) position, so an "
            "error against the truth cannot be measured")


def flight_metrics(scenario: Scenario, law: str, seed: int, arrays: dict[str, NDArray],
                   outcome: dict[str, Any]) -> dict[str, Any]:
    """The metrics of a flight log: the goal and estimation numbers on the formation phase
    (phase 0), the distances and `safety_violations` on every step (the failsafe's too),
    and, since telemetry is not the truth, the own-position error against the truth left
    out (None, with the reason in `null_reasons`), its difference from telemetry given
    instead."""
    phase = np.asarray(arrays.get("phase", np.zeros(len(arrays.get("t", [])))))
    formation = {k: v[phase == 0] for k, v in arrays.items()}
    m = compute_metrics(scenario, law, seed, formation, outcome)
    reasons: dict[str, str] = dict(m.get("null_reasons", {}))
    if len(arrays.get("t", [])):
        every = compute_metrics(scenario, law, seed, arrays, outcome)
        m.update({k: every.get(k) for k in SAFETY_KEYS})
        m["failsafe_steps"] = int((phase != 0).sum())
    return without_truth(m, reasons)


def without_truth(m: dict[str, Any], reasons: Optional[dict[str, str]] = None) -> dict[str, Any]:
    """Flight metrics `m` with the errors against the truth (which a flight cannot measure) set
    to None, the reason in ``null_reasons``, and their difference from telemetry kept."""
    reasons = dict(m.get("null_reasons", {})) if reasons is None else reasons
    if "max_own_estimation_error" in m:
        m["max_own_estimate_telemetry_difference"] = m["max_own_estimation_error"]
        m["max_own_estimation_error"] = m["margin_held_fraction"] = None
        reasons["max_own_estimation_error"] = reasons["margin_held_fraction"] = NO_TRUTH
    if reasons:
        m["null_reasons"] = reasons
    return m
