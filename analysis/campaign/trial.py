"""One trial: a simulation reduced to one flat row of the results store.

`run_trial` is a module-level function of plain data so that process pools (spawn) and
Dask workers can import and call it.  It never raises for a trial's own failure: any
exception (a law that is not available, a bug, a bad estimator option) becomes a row
with status "error", the error, its type and traceback, and the seed to reproduce it.

Safety of a trial (the statistic of Theorem 4): the run completed its whole duration
and no step had a true robot–robot or robot–human distance below d_s (d_s_human) or a
robot outside the connectivity region ‖x_i − x0‖ < R0 − r_a (metrics.safety_violations
== 0, which uses the minima over each step's substeps).  A run that stopped early
because its estimates left the barriers' domain (or became stiff) is NOT safe: the law
lost the invariance Theorem 4 promises, and the run cannot say what would have followed.
Its stop reason is stored so the summary can count these separately.

Assumptions: the number of runtime-assurance breaches (`analysis.monitor`: sensing, speed,
ρ₁, ρ_track, e_x, e_v, the filter's consistency) and the first in words.

Margin: "held at every step" means ‖x_i − x̂_i‖ ≤ ρ₁ for every robot at every logged
step (Lemma 3 / Assumption 3 applied along the whole run).
"""

from __future__ import annotations

import os
import socket
import threading
import time
import traceback
from typing import Any

import numpy as np

from ..signals import interruption_of, is_interruption
from .spec import TrialTask

# Threads of a Dask worker take turns here: the compiled kernels hold the GIL, so two
# simulations in one process gain nothing from running at once, and taking turns keeps the
# per-process caches (the law's reused neighbour lists, safety.barriers) uncontended.
_SIMULATE_LOCK = threading.Lock()

STATUS_OK, STATUS_ERROR, STATUS_INTERRUPTED = "ok", "error", "interrupted"


def run_trial(task: TrialTask) -> dict[str, Any]:
    """Run one trial and return its row (see `analysis.campaign.store.COLUMNS`)."""
    from ..simulate import simulate

    row: dict[str, Any] = {"trial_id": task.trial_id, "law": task.law, "point": task.point,
                           "point_key": task.point_key, "trial": task.index, "seed": task.seed,
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    t0, cpu0 = time.perf_counter(), time.process_time()
    try:
        with _SIMULATE_LOCK:
            result = simulate(task.scenario, law=task.law, seed=task.seed, own=task.own_estimator,
                              human=task.human_estimator)
        row.update(_reduce(task, result))
    except Exception as exc:  # recorded, the campaign goes on (a failed trial is a counted error)
        if is_interruption(exc):
            raise interruption_of(exc) from exc  # Ctrl-C, or the SIGTERM/SIGHUP the CLI turned into one
        row.update({"status": STATUS_ERROR, "error_type": type(exc).__name__, "error": str(exc),
                    "traceback": traceback.format_exc(limit=20)})
    row["wall_time_s"] = time.perf_counter() - t0
    row["cpu_time_s"] = time.process_time() - cpu0  # this process's CPU: what the trial cost its core
    return row


def _reduce(task: TrialTask, result: Any) -> dict[str, Any]:
    m, a, s = result.metrics, result.arrays, task.scenario
    if result.outcome.get("stop_reason") == "interrupted":
        # Ctrl-C (SIGTERM, SIGHUP) reached the simulation: not a result; the exit code says which
        return {"status": STATUS_INTERRUPTED, "exit_code": result.outcome.get("exit_code", 130)}
    out: dict[str, Any] = {"status": STATUS_OK, "completed": bool(m["completed"]),
                           "stop_reason": m.get("stop_reason"), "stop_message": m.get("stop_message"),
                           "steps": int(m["steps"]), "simulated_time_s": m.get("simulated_time_s"),
                           # the runtime assurance's verdict (analysis.monitor.AssumptionWatch): a safe
                           # trial whose guarantee's assumptions failed is safe by luck, not by Theorem 4
                           "assumption_breaches": int(result.outcome.get("assumption_breaches", 0)),
                           "first_assumption_breach": result.outcome.get("first_assumption_breach")}
    if m["steps"] == 0:
        out.update({"safe": False, "margin_held_all": False})
        return out
    p = s.nominal_params()
    out.update({
        "safety_violations": int(m["safety_violations"]),
        "violation_robot": bool(np.any(a["min_dist_robot"] < p.d_s)),
        "violation_human": bool(np.any(a["min_dist_human"] < p.d_s_h)),
        "violation_region": bool(np.any(a["max_radius"] >= s.R)),
        "min_interrobot_distance": m.get("min_interrobot_distance"),
        "min_human_distance": m["min_human_distance"],
        "min_distance": float(min(np.min(a["min_dist_robot"]), np.min(a["min_dist_human"]))),
        "max_critical_ratio": m["max_critical_ratio"],
        "max_radius": m["max_radius"],
        "goal_error": m["mean_goal_error_last_20pct"],
        "final_goal_error_max": float(np.max(m["final_goal_error"])),
        "max_own_estimation_error": m["max_own_estimation_error"],
        "max_human_position_error": m["max_human_position_error"],
        "margin_held_fraction": m["margin_held_fraction"],
        "margin_held_all": bool(np.all(np.linalg.norm(a["x_true"] - a["x_hat"], axis=-1) <= a["rho1"])),
    })
    out["safe"] = bool(out["completed"] and out["safety_violations"] == 0)
    return out
