"""One certification run of a Scenario: checks, bounds, decrease verification, verdict.

Placement: for robot i and each human position in the
list (default: the start and every task location), each other robot is anywhere within the
neighbour tube τ of its goal x_h + d_j (the scope says τ; at τ = 0 it sits at its goal) and moves
with the human (ẋ_j = v_h), and the human moves with any velocity of
norm ≤ v_max (the largest speed on the scenario's path).  Theorem 4 is verified for the
robust law (27) (V_i with the nominal R, d_s at the true state; the law's gradient with
R_robust, d_s_robust at the estimates; errors ρ₁, e_x, e_v), Theorem 1 for the nominal
law (15) with perfect knowledge.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Callable, Optional

import numpy as np

from ..progress import progress_bar
from ..signals import Terminated, exit_code_of, interruption_of, is_interruption, lost_interruption
from .advice import advice
from .bounds import identity_test, rho1_bound, sphere_bounds
from .checks import ROBUST_LAWS, Check, check_scenario, human_speed_max
from .vehicle_checks import vehicle_checks
from .critical import find_critical_points
from .verify import AUTO_RULE, STATUSES, Resolution, auto_resolution, Setting, dense_cross_check, verify_decrease
from .worst import worst_cases


def _pass_interruption(exc: BaseException) -> None:
    """A Ctrl-C (or the CLI's SIGTERM/SIGHUP) that compiled code handed back as a SystemError is
    not a failure of the step that caught it: raise it on, so the run ends as interrupted."""
    if is_interruption(exc):
        raise interruption_of(exc) from exc


# e_x, e_v and their source: one definition, in the margin budget (analysis.budget).
from analysis.budget import ErrorBounds, human_error_bounds  # noqa: E402


def default_human_positions(scenario) -> np.ndarray:
    """The human's start and task locations (duplicates removed)."""
    pts = np.vstack([scenario.human_path.points[:1], scenario.human_path.tasks.reshape(-1, 2)])
    _, idx = np.unique(pts.round(9), axis=0, return_index=True)
    return pts[np.sort(idx)]


# Theorem 1 with the human standing still: the only case where (16)'s V̇ = −‖∇V_i‖² is exact,
# so the only one where the paper's argument can be checked as written.
THEOREM_1_AT_REST = "1 (human at rest)"


def _settings(scenario, law: str, i: int, xh: np.ndarray, eb: ErrorBounds, theorem,
              rho1: Optional[float] = None, tube: float = 0.0) -> Setting:
    """The verification problem of robot i, human at xh (rho1: the own-position error radius,
    default the scenario's ρ₁; the law's parameters stay the scenario's; tube: the radius around
    its goal within which each other robot may be)."""
    d = scenario.offsets
    nb = tuple(tuple(map(float, xh + d[j])) for j in range(len(d)) if j != i)
    nominal = scenario.nominal_params()
    common = dict(offset=tuple(map(float, d[i])), human=tuple(map(float, xh)), neighbours=nb,
                  v_max=human_speed_max(scenario), follow=True, gain=float(scenario.get("control.gain")),
                  neighbour_tube=float(tube) if len(d) > 1 else 0.0)
    if theorem == THEOREM_1_AT_REST:  # the case (16) covers exactly: v_h = 0, neighbours still
        return Setting(params_V=nominal, params_law=nominal, **{**common, "v_max": 0.0})
    if theorem == 1:
        return Setting(params_V=nominal, params_law=nominal, **common)
    return Setting(params_V=nominal, params_law=scenario.law_params(law),
                   rho1=scenario.rho1 if rho1 is None else float(rho1), e_x=eb.e_x, e_v=eb.e_v, **common)


def certify(scenario, law: Optional[str] = None, resolution: Optional[Resolution] = None,
            e_x: Optional[float] = None, e_v: Optional[float] = None,
            human_positions: Optional[np.ndarray] = None, seed: int = 0,
            progress: Optional[Callable[[str], None]] = None, bar: bool = True, measure: bool = True,
            human_source: Optional[str] = None, worst_budget: int = 1000,
            neighbour_tube: Optional[float] = None) -> dict:
    """The certificate as a JSON-ready dict (see `formsafe certify`); also keeps the
    DecreaseResults under the key "_results" for the report (not serialised).

    neighbour_tube: the radius τ around its goal within which every other robot may be (default: the
    mean goal error over the last 20 % of the scenario's own simulation when ``measure``, else 0).
    worst_budget: boxes of the worst-case search (all margins at once) (`worst`) of the regions of the theorem
    the verdict is about (4 for the robust laws, else 1).
    Ctrl-C, SIGTERM and SIGHUP (turned into KeyboardInterrupt by the CLI) end the run with what
    was finished: ``interrupted`` names the signal and its exit code, ``complete`` is false."""
    from analysis import __version__

    resolution = auto_resolution() if resolution is None else resolution  # formsafe certify's default
    law = law or scenario.get("law")
    rng = np.random.default_rng(seed)
    eb = _error_bounds(scenario, e_x, e_v)
    checks: list[Check] = check_scenario(scenario, law, e_x=eb.e_x) + vehicle_checks(scenario, law)
    r1 = rho1_bound(scenario.get("noise.sigma_x2"), scenario.get("noise.sigma_y2"))
    if human_positions is None:
        H, human_source = default_human_positions(scenario), "the start and every task location of the path"
    else:
        H = np.asarray(human_positions, float).reshape(-1, 2)
    cert: dict = {
        "formsafe_version": __version__, "scenario": scenario.name, "scenario_source": scenario.source,
        "scenario_sha256": scenario.digest(), "law": law, "seed": seed, "scope": None,  # what was verified, first
        "resolution": asdict(resolution),
        "placement": __doc__.split("Placement:")[1].split("\n\n")[0].strip(),
        "checks": [c.to_dict() for c in checks],
        "choices": parameter_choices(scenario, law),
        "bounds": {"rho1": asdict(r1), "e_x": eb.e_x, "e_v": eb.e_v, "error_source": eb.source,
                   "v_max": human_speed_max(scenario), "tracking": tracking_bounds(scenario)},
        "decrease": [], "sphere": [], "identity": None, "complete": False, "interrupted": None,
    }
    results: list = []
    finished = False
    tube, tube_source = (0.0, "none: exactly at its goal") if neighbour_tube is None else \
        (float(neighbour_tube), "given")
    cert["scope"] = scope(scenario, law, H, human_source or "given", eb, tube, tube_source)
    try:
        if measure:
            cert["measured"] = measured_in_simulation(scenario, law, eb.e_x, eb.e_v, r1.rho1)
            if neighbour_tube is None and scenario.n_robots > 1:
                tube = _measured_tube(cert["measured"])
                cert["scope"] = scope(scenario, law, H, human_source or "given", eb, tube,
                                      "the mean goal error over the last 20 % of the scenario's simulation"
                                      if tube else tube_source)
        if all(c.passed for c in checks if c.name in ("bump radii ordered",)):
            _identity_and_spheres(cert, scenario, H[0], eb, rng)
            _regions(cert, scenario, law, H, eb, resolution, rng, results, progress, bar, worst_budget, tube)
            _critical_points(cert, scenario, law, H, results, progress, critical_budget=resolution.max_boxes)
        finished = True
    except (KeyboardInterrupt, SystemError) as caught:
        if not is_interruption(caught):
            raise
        exc = interruption_of(caught)  # a Ctrl-C inside compiled code arrives wrapped in a SystemError
        cert["interrupted"] = {"signal": getattr(exc, "signal_name", "Ctrl-C"), "exit_code": exit_code_of(exc)}
    if cert["interrupted"] is None and (lost := lost_interruption()) is not None:
        # its KeyboardInterrupt was dropped (raised inside a finaliser): what ran after it is not
        # claimed either, the run ends as the signal asked
        finished = False
        cert["interrupted"] = {"signal": lost.signal_name, "exit_code": lost.exit_code}
    exhausted = [e for e in cert["decrease"] if e.get("budget_exhausted")]
    cert["complete"] = finished and not exhausted and len(cert["decrease"]) == _n_regions(law, scenario, H)
    cert["_checks"] = checks
    cert["advice"] = advice(cert, checks, scenario)
    cert["_results"] = results
    refresh_verdict(cert)
    return cert


def refresh_verdict(cert: dict) -> None:
    """The verdict (and what would pass) from the certificate as it stands (also after the caller
    changed it: a synthesis that a signal ended)."""
    cert["verdict"] = {**_verdict(cert, cert["_checks"], cert["law"]),
                       "advice": [a["text"] for a in cert.get("advice", [])]}


def _error_bounds(scenario, e_x: Optional[float], e_v: Optional[float]) -> ErrorBounds:
    """The estimator's e_x, e_v, each replaced by the command line's where given."""
    eb = human_error_bounds(scenario)
    if e_x is None and e_v is None:
        return eb
    return ErrorBounds(eb.e_x if e_x is None else float(e_x), eb.e_v if e_v is None else float(e_v),
                       "given on the command line" + ("" if e_x is not None and e_v is not None
                                                      else f" (the other from: {eb.source})"))


def _measured_tube(measured: dict) -> float:
    """The neighbour tube's default: the simulation's mean goal error over its last 20 % (0 if none)."""
    err = measured.get("mean_goal_error_last_20pct")
    return float(err) if err is not None and math.isfinite(err) else 0.0


def _theorems(law: str) -> tuple:
    return (4, 1, THEOREM_1_AT_REST) if law in ROBUST_LAWS else (1, THEOREM_1_AT_REST)


def _n_regions(law: str, scenario, H: np.ndarray) -> int:
    return len(_theorems(law)) * scenario.n_robots * len(H)


def scope(scenario, law: str, H: np.ndarray, source: str, eb: ErrorBounds, tube: float = 0.0,
          tube_source: str = "none: exactly at its goal") -> dict:
    """What the certificate verifies, before anything it proves: the theorems, the human positions
    (each one verified), the human's velocities, what the other robots are assumed to do, the
    errors, and what is not verified."""
    th = _theorems(law)
    v_max = human_speed_max(scenario)
    own = "exact" if law not in ROBUST_LAWS else f"‖x̂_i − x_i‖ ≤ ρ₁ = {scenario.rho1:.4g} m"
    return {
        "theorems": [f"Theorem {t}" for t in th],
        "law": law,
        "human_positions": H.tolist(),
        "human_positions_source": source,
        "human_velocity": f"any v_h with ‖v_h‖ ≤ v_max = {v_max:.4g} m/s (Theorem 1 at rest: v_h = 0)",
        "neighbours": ("none (one robot)" if scenario.n_robots == 1 else
                       f"each other robot j anywhere within τ = {tube:.4g} m of its goal x_h + d_j ({tube_source}), "
                       "moving with the human (ẋ_j = v_h); its shared estimate within ρ₁ of it"),
        "neighbour_tube": tube,
        "team": ("one robot: the region is the whole claim" if scenario.n_robots == 1 else
                 f"each robot's decrease is proved while every other robot is within τ = {tube:.4g} m of its goal; "
                 "so once all robots are within their tubes each V_i decreases where its region is proved, and a "
                 "robot outside its tube voids the others' guarantee (the transient of the whole team is not "
                 "verified)"),
        "errors": ((f"Theorem 4: own {own}, human ‖x̂_h − x_h‖ ≤ e_x = {eb.e_x:.4g} m, "
                    f"‖v̂_h − v_h‖ ≤ e_v = {eb.e_v:.4g} m/s; Theorem 1: none") if 4 in th else
                   "none: Theorem 1 takes every position and velocity as known exactly"),
        "not_verified": _not_verified(scenario, H),
    }


def _not_verified(scenario, H: np.ndarray) -> list[str]:
    """What the scope leaves out, as far as it applies: the path between the listed positions (a
    human who never leaves them has none), the interconnected system (one robot has none)."""
    out = []
    path = np.asarray(scenario.human_path.points, float).reshape(-1, 2)
    if any(np.min(np.linalg.norm(H - p, axis=1)) > 1e-9 for p in path) or (len(path) > 1 and human_speed_max(scenario) > 0):
        out.append("human positions other than those listed (the path between them)")
    if scenario.n_robots > 1:
        out.append("the interconnected system: each robot is verified with the others in their tubes (see team)")
    return out + ["cells meeting the edge of V_i's domain (status edge): counted as unproved"]


def scope_lines(sc: dict) -> list[str]:
    """The scope as printed lines (the CLI and the report print it before the verdict)."""
    pos = ", ".join(f"({x:.4g}, {y:.4g})" for x, y in sc["human_positions"])
    return [f"scope: {'; '.join(sc['theorems'])} for law {sc['law']!r}",
            f"  human at: {pos} — {sc['human_positions_source']}; {len(sc['human_positions'])} position(s) verified",
            f"  human velocity: {sc['human_velocity']}",
            f"  other robots: {sc['neighbours']}",
            f"  team: {sc['team']}",
            f"  errors: {sc['errors']}",
            "  not verified: " + "; ".join(sc["not_verified"])]


def _identity_and_spheres(cert: dict, scenario, xh0: np.ndarray, eb: ErrorBounds, rng) -> None:
    """The identity test of (16) and λ, ρ₂, ρ_max of (30)–(32) for each robot, human at xh0."""
    N, d = scenario.n_robots, scenario.offsets
    try:
        it = identity_test(scenario.nominal_params(), d[0], xh0, [xh0 + d[j] for j in range(1, N)], rng)
        cert["identity"] = asdict(it)
    except Exception as exc:  # noqa: BLE001 - a scenario the test cannot evaluate is reported
        _pass_interruption(exc)
        cert["identity"] = {"error": str(exc)}
    for i in range(N):
        try:
            # with u = v̂_h − k∇V_i, (28) carries k∇V_i·∇V_i|_X̂, so (30)–(31) compare e_v with k‖∇V_i‖: ρ₂ is
            # that of the paper's law for e_v/k
            # a lagging vehicle's tracking error v − u enters (28) beside v_h − v̂_h: e_v + e_track
            e_v = eb.e_v + cert["bounds"]["tracking"]["e_track"]
            sb = sphere_bounds(scenario.nominal_params(), d[i], xh0, [xh0 + d[j] for j in range(N) if j != i],
                               scenario.rho1, eb.e_x, e_v / float(scenario.get("control.gain")))
            cert["sphere"].append({"robot": i, "human": xh0.tolist(), **asdict(sb)})
        except Exception as exc:  # noqa: BLE001
            _pass_interruption(exc)
            cert["sphere"].append({"robot": i, "error": str(exc)})


def _regions(cert: dict, scenario, law: str, H: np.ndarray, eb: ErrorBounds, resolution: Resolution, rng,
             results: list, progress, bar: bool, worst_budget: int, tube: float) -> None:
    """The decrease regions of every theorem, robot and human position (appended as they finish)."""
    N = scenario.n_robots
    tasks = [(th, i, k) for th in _theorems(law) for i in range(N) for k in range(len(H))]
    pbar = _bar(len(tasks), bar)
    # a region already verified for an equal problem is that problem's answer: where the human never
    # moves (v_max = 0) Theorem 1's setting is Theorem 1-at-rest's, field for field (Setting's equality)
    solved: list = []  # (Setting, prune, DecreaseResult)
    try:
        for th, i, k in tasks:
            if progress:
                progress(f"Theorem {th}, robot {i}, human at {H[k].tolist()}")
            try:
                st = _settings(scenario, law, i, H[k], eb, th, tube=tube)
                # Theorem 1 with a moving human is refuted far from the goal (the identity of (16) fails):
                # beside Theorem 4 only its refutation matters, so cells inside its farthest counterexample
                # are not refined; where it is the verdict's theorem (the nominal law) its areas and
                # annuli are the result, so every cell is refined
                prune = th == 1 and _theorems(law)[0] != 1
                res = next((r for s_, p_, r in solved if p_ == prune and s_ == st), None)
                if res is None:
                    res = verify_decrease(st, resolution, rng, prune=prune)
                    solved.append((st, prune, res))
            except Exception as exc:  # noqa: BLE001 - e.g. a parameter the barrier refuses
                _pass_interruption(exc)
                cert["decrease"].append({"theorem": th, "robot": i, "human": H[k].tolist(), "error": str(exc)})
                continue
            finally:
                if pbar is not None:
                    pbar.update(1)
            results.append((th, i, k, res))
            sphere = next((s for s in cert["sphere"] if s.get("robot") == i), {})
            entry = _decrease_entry(th, i, H[k], res, sphere.get("rho_max"))
            entry["dense_check"] = dense_cross_check(res, rng=rng)
            if th == _theorems(law)[0]:  # the theorem the verdict is about: its worst case, bounded
                entry["worst"] = worst_cases(st, resolution, rng, budget=worst_budget)
            cert["decrease"].append(entry)
    finally:
        if pbar is not None:
            pbar.close()


def parameter_choices(scenario, law: str) -> list[str]:
    """The scenario's own choices that break one of the paper's assumptions, in words (the
    report leads with them: a reader must not mistake a chosen number for the paper's)."""
    out = []
    b = scenario.data["barrier"]
    need = b["d_s"] + 2 * scenario.rho1
    if law in ROBUST_LAWS and b.get("d_s_robust") is not None and b["d_s_robust"] < need - 1e-12:
        out.append(f"barrier.d_s_robust = {b['d_s_robust']:.4g} is this scenario's choice (the paper prints no "
                   f"d_s_robust); it violates Assumption 3, which asks for d_s_robust ≥ d_s + 2ρ₁ = {need:.4g}. "
                   f"The preset paper-sim-printed takes Assumption 3's value instead.")
    return out


def _critical_points(cert: dict, scenario, law: str, H: np.ndarray, results: list, progress=None,
                     critical_budget: int = 8000) -> None:
    """Certified critical points of V_i (field "V", nominal parameters) and equilibria of the law
    (field "law", the law's parameters, robust laws only), each robot and human position, the
    human at rest and the others at their goals (critical.py).  The search is exhaustive over the cells
    the matching decrease region left unproved (Theorem 1 at rest for "V", Theorem 4 for "law"); without
    that region, Newton from a grid (not exhaustive, said in its summary)."""
    cert["critical_points"], cert["critical_candidates"], cert["critical_search"] = [], [], []
    d = scenario.offsets
    fields = [("V", scenario.nominal_params(), THEOREM_1_AT_REST)]
    if law in ROBUST_LAWS:
        fields.append(("law", scenario.law_params(law), 4))
    regions = {(th, i, k): r for th, i, k, r in results}
    for i in range(len(d)):
        for k, xh in enumerate(H):
            nb = np.array([xh + d[j] for j in range(len(d)) if j != i]).reshape(-1, 2)
            for name, params, th in fields:
                if progress:
                    progress(f"critical points of robot {i}, field {name}, human at {xh.tolist()}")
                r = regions.get((th, i, k))
                # the region's proved cells hold no zero (V̇ < 0 there at v_h = 0 and zero error
                # implies ∇V ≠ 0): the exhaustive pass searches the others
                cells = None if r is None else r.boxes[r.status != 0]
                try:
                    cs = find_critical_points(params, i, d[i], xh, nb, field_name=name, cells=cells,
                                              budget=critical_budget)
                except Exception as exc:  # noqa: BLE001 - reported, the rest of the certificate stands
                    _pass_interruption(exc)
                    cert["critical_search"].append({"robot": i, "human": xh.tolist(), "field": name, "error": str(exc)})
                    continue
                cert["critical_points"] += [c.to_dict() for c in cs.points]
                cert["critical_candidates"] += cs.candidates
                cert["critical_search"].append({"robot": i, "human": xh.tolist(), "field": name, **cs.summary()})


def deadlocks(cert: dict, law: str) -> list[dict]:
    """Certified minima of the field that moves the robot ("law" for robust laws, else "V"): where
    a robot at rest stays at rest, other than its goal."""
    field = "law" if law in ROBUST_LAWS else "V"
    return [c for c in cert.get("critical_points", []) if c["field"] == field and c["type"] == "minimum"]


def measured_in_simulation(scenario, law: str, e_x: float, e_v: float, rho1: float) -> dict:
    """Claimed bounds beside what one closed-loop simulation of the scenario (its seed) measured."""
    from analysis.simulate import simulate

    try:
        run = simulate(scenario, law=law)
    except Exception as exc:  # noqa: BLE001 - a scenario the simulator refuses is reported, not fatal
        _pass_interruption(exc)
        return {"error": str(exc)}
    if run.outcome.get("stop_reason") == "interrupted":  # the simulator keeps a signal's run: not a measurement
        code = int(run.outcome.get("exit_code", 130))
        raise KeyboardInterrupt() if code == 130 else Terminated(code - 128)
    m = run.metrics
    d_s = scenario.nominal_params()
    rows = [
        ("‖x_i − x̂_i‖ (own estimate)", "≤ ρ₁", rho1, m.get("max_own_estimation_error"), "max"),
        ("‖x_h − x̂_h‖ (human position)", "≤ e_x", e_x, m.get("max_human_position_error"), "max"),
        ("‖v_h − v̂_h‖ (human velocity)", "≤ e_v", e_v, m.get("max_human_velocity_error"), "max"),
        ("robot–robot distance", "> d_s", d_s.d_s, m.get("min_interrobot_distance"), "min"),
        ("robot–human distance", "> d_s", d_s.d_s_h, m.get("min_human_distance"), "min"),
        ("‖x_i − x0‖", "< R0 − r_a", scenario.R, m.get("max_radius"), "max"),
        ("share of steps with ‖x_i − x̂_i‖ ≤ ρ₁", "≥ 0.9973", 0.9973, m.get("margin_held_fraction"), "fraction"),
    ]
    return {"law": law, "seed": m.get("seed"), "completed": m.get("completed"), "stop": m.get("stop_message"),
            "simulated_time_s": m.get("simulated_time_s"),
            "mean_goal_error_last_20pct": m.get("mean_goal_error_last_20pct"),
            "rows": [{"quantity": q, "claim": c, "bound": b, "measured": v, "kind": k} for q, c, b, v, k in rows]}


def _bar(n: int, enabled: bool):
    return progress_bar(enabled, n, "certify", "region")


def tracking_bounds(scenario) -> dict:
    """What a lagging vehicle ([vehicle], `estimation.vehicle`) adds to Theorem 4's bounds.

    rho_track: the overshoot after a reversal at the speed limit (Assumptions 3′–4′, see
    `estimation.vehicle.tracking_margin`); e_track = (1 + K)·U bounds the tracking error
    ‖v − u‖ of a vehicle commanded within U (a full reversal), which enters (28) as a velocity
    error beside e_v, so ρ₂ of (30)–(31) is computed for e_v + e_track; the true position's
    convergence ball is ρ_max + ρ_track.  Zero for the paper's integrator."""
    model, tm = scenario.vehicle, scenario.tracking_margin()
    U = scenario.speed_limit
    if model.is_integrator:
        return {"model": "integrator", "rho_track": 0.0, "e_track": 0.0, "note": "the paper's (1): v = u"}
    K = float(np.max(model.axes().K))
    e_track = (1.0 + K) * U if U is not None else float("inf")
    return {"model": model.model, "source": model.source, "speed_limit": U, "rho_track": tm.rho, "t_stop": tm.t_stop,
            "w_bar": tm.w_bar, "dominates": tm.dominates, "parts": tm.parts, "e_track": e_track,
            "note": "ρ_max of the true position = ρ_max (32) + ρ_track; ρ₂ computed with e_v + e_track"}


def merge_cells(boxes: np.ndarray, status: np.ndarray) -> np.ndarray:
    """The cells (rows x_lo, y_lo, x_hi, y_hi; one status each) as fewer rectangles of one status, losslessly:
    runs of cells of one status, the same y-range and touching x-ranges become one rectangle, then runs
    of those with the same x-range and touching y-ranges.  Every rectangle is a union of whole cells of
    its status, the rectangles are disjoint, and their union per status is exactly that of the cells
    (the coordinates are compared exactly).  Rows x_lo, y_lo, x_hi, y_hi, status."""
    c = np.column_stack([boxes, status]).astype(float)
    for a, b, o1, o2 in ((0, 2, 1, 3), (1, 3, 0, 2)):  # merge along x (a, b), then along y
        if not len(c):
            break
        order = np.lexsort((c[:, a], c[:, o2], c[:, o1], c[:, 4]))
        c = c[order]
        same = np.ones(len(c), bool)
        same[0] = False
        same[1:] = (c[1:, 4] == c[:-1, 4]) & (c[1:, o1] == c[:-1, o1]) & (c[1:, o2] == c[:-1, o2]) \
            & (c[1:, a] == c[:-1, b])
        start = np.flatnonzero(~same)
        end = np.append(start[1:], len(c)) - 1
        merged = c[start].copy()
        merged[:, b] = c[end, b]
        c = merged
    return c


def _decrease_entry(th: int, i: int, xh: np.ndarray, res, rho_max: Optional[float]) -> dict:
    s = res.summary()
    rects = merge_cells(res.boxes, res.status)
    e = {"theorem": th, "robot": i, "human": xh.tolist(), "goal": res.setting.goal.tolist(), **s,
         "rho_max_paper": rho_max,
         "workspace_reach": float(res.setting.params_V.R + np.linalg.norm(res.setting.goal
                                                                        - np.asarray(res.setting.params_V.x0))),
         "cells": rects.round(6).tolist(),
         "cell_columns": ["x_lo", "y_lo", "x_hi", "y_hi", "status (" + ", ".join(
             f"{k}={v}" for k, v in enumerate(STATUSES)) + ")"],
         "cells_merged": "the verifier's cells merged losslessly into rectangles of one status (runs along x, "
                         f"then along y): {len(res.boxes)} cells as {len(rects)} rectangles; counts and areas are of the cells",
         "counterexamples": [c.to_dict() for c in worst_first_spread(res.counterexamples, 50,
                                                                     2 * res.resolution.cell)]}
    if th == 4:
        e["agrees_with_rho_max"] = None if rho_max is None else bool(res.rho_certified <= rho_max)
    return e


def worst_first_spread(cex: list, n: int, spacing: float) -> list:
    """At most n counterexamples, worst (largest V̇) first, each at least ``spacing`` from those
    kept before it (then the rest, worst first, if fewer than n are that far apart): the list
    shows where the decrease fails, not the grid order in which it was found."""
    order = sorted(cex, key=lambda c: -c.Vdot_fd)
    kept, rest = [], []
    for c in order:
        if len(kept) >= n:
            break  # the answer is kept[:n]: what follows would only join rest
        far = all(math.dist(c.x, k.x) >= spacing for k in kept)
        (kept if far else rest).append(c)
    return (kept + rest)[:n]


def where_certified(e: dict) -> str:
    """Where V̇ < 0 is certified, in words: nowhere when the radius reaches the workspace's reach."""
    if e["rho_certified"] >= e["workspace_reach"]:
        off = e.get("rho_certified_off_edge")
        return "V̇ < 0 is certified nowhere in the workspace" + (
            f" (counterexample {e['rho_refuted']:.4g} m from the goal)" if e["counterexamples"] else "") + (
            f"; leaving out the {e['counts']['edge']} cells ({e['areas']['edge']:.3g} m²) that meet the edge of "
            f"V_i's domain, where no enclosure stays bounded, it would be certified outside ρ = {off:.4g} m"
            if off is not None and off < e["workspace_reach"] and e["counts"]["edge"] else "")
    return f"V̇ < 0 certified only outside ρ = {e['rho_certified']:.4g} m"


def _verdict(cert: dict, checks: list[Check], law: str) -> dict:
    """certified only when every check Theorem 4 relies on passes and every region of the scope is
    proved outside ρ_max (32), the run complete; each distinct reason once."""
    reasons = [c.line() for c in checks if c.theorem4 and not c.passed]
    if law not in ROBUST_LAWS:
        reasons.append(f"law {law!r} is not the robust law (27) that Theorem 4 is about")
    if cert.get("interrupted"):
        reasons.append(f"interrupted by {cert['interrupted']['signal']}: a partial certificate (only the regions "
                       "listed were verified)")
    reasons += _region_reasons([e for e in cert["decrease"] if e.get("theorem") == 4])
    reasons += _budget_reasons(cert)
    if not cert.get("interrupted") and not cert.get("complete", False) and law in ROBUST_LAWS \
            and not any(e.get("budget_exhausted") for e in cert["decrease"]):
        reasons.append("the decrease verification did not complete")
    meas = cert.get("measured") or {}
    if meas.get("completed") is False:  # the scenario's own run left the law's domain or stopped otherwise
        reasons.append(f"the scenario's own simulation stopped early: {meas.get('stop')}")
    reasons += _deadlock_reasons(deadlocks(cert, law))
    return {"certified": not reasons, "reasons": reasons, "box_budget": box_budget(cert)}


def box_budget(cert: dict) -> dict:
    """The box budget the regions used: the rule, the largest budget a region reached, how many were
    raised above the start and how many ran out (the verdict says it beside the reasons)."""
    r = cert["resolution"]
    auto = r.get("max_boxes_ceiling") is not None
    es = [e for e in cert["decrease"] if "box_budget" in e]
    used = [e["box_budget"]["used"] for e in es]
    raised = sum(u > r["max_boxes"] for u in used)
    out = sum(bool(e["budget_exhausted"]) for e in es)
    text = (f"auto: {r['max_boxes']} per region, doubled while the queued boxes fit, up to {r['max_boxes_ceiling']}"
            if auto else f"fixed: {r['max_boxes']} per region")
    evaluated = [e["boxes_evaluated"] for e in es if "boxes_evaluated" in e]
    text += (f"; the largest budget a region reached {max(used, default=r['max_boxes'])}"
             + (f" (the most boxes one evaluated: {max(evaluated)})" if evaluated else "")
             + f", {raised} of {len(es)} region(s) raised, {out} ran out" + (" (not complete)" if out else ""))
    return {"mode": "auto" if auto else "fixed", "start": r["max_boxes"], "ceiling": r.get("max_boxes_ceiling"),
            "largest_used": max(used, default=r["max_boxes"]), "regions_raised": int(raised),
            "regions_ran_out": int(out), "rule": AUTO_RULE if auto else "a fixed number of boxes per region",
            "text": text}


def _region_reasons(th4: list[dict]) -> list[str]:
    """One line per distinct reason, naming every robot and human position it holds for (a table of
    sixteen near-identical lines says less than one line that lists them)."""
    groups: dict[tuple, list[dict]] = {}
    for e in th4:
        if "error" in e:
            key = ("error", e["error"])
        elif e["rho_max_paper"] is None:
            key = ("no_rho2", e["rho_certified"] >= e["workspace_reach"])
        elif not e["agrees_with_rho_max"]:
            key = ("above", e["rho_certified"] >= e["workspace_reach"])
        else:
            continue
        groups.setdefault(key, []).append(e)
    return [_group_line(key, es) for key, es in groups.items()]


def _group_line(key: tuple, es: list[dict]) -> str:
    where = "; ".join(f"robot {e['robot']}, human at {e['human']}" for e in es) if len(es) < 3 else (
        f"{len(es)} regions (robots {', '.join(map(str, sorted({e['robot'] for e in es})))}, human at "
        f"{', '.join(map(str, _unique([e['human'] for e in es])))})")
    if key[0] == "error":
        return f"{where}: verification failed: {key[1]}"
    if len(es) == 1:
        e = es[0]
        if key[0] == "no_rho2":
            return f"{where}: ρ₂ of (30) does not exist, so ρ_max (32) is undefined; {where_certified(e)}"
        return (f"{where}: {where_certified(e)}" + (f"; Theorem 4 needs it outside ρ_max = {e['rho_max_paper']:.4g} m (32)"
                if key[1] else f" > ρ_max = {e['rho_max_paper']:.4g} m (32)"
                + (f"; counterexample at {e['rho_refuted']:.4g} m" if e["counterexamples"] else "")))
    cex = [e["rho_refuted"] for e in es if e["counterexamples"]]
    far = f" (counterexamples out to {min(cex):.4g}–{max(cex):.4g} m from the goal)" if cex else ""
    rho = [e["rho_certified"] for e in es]
    what = "V̇ < 0 is certified nowhere in the workspace" if key[1] else \
        f"V̇ < 0 certified only outside ρ = {min(rho):.4g}–{max(rho):.4g} m"
    if key[0] == "no_rho2":
        return f"{where}: ρ₂ of (30) does not exist, so ρ_max (32) is undefined; {what}{far}"
    rm = [e["rho_max_paper"] for e in es]
    return f"{where}: {what}{far}; Theorem 4 needs it outside ρ_max = {min(rm):.4g}–{max(rm):.4g} m (32)"


def _unique(xs: list) -> list:
    out = []
    for x in xs:
        if x not in out:
            out.append(x)
    return out


def _budget_reasons(cert: dict) -> list[str]:
    """A region whose box budget ran out is not a result: its open boxes stayed at their coarse size."""
    ex = [e for e in cert["decrease"] if e.get("budget_exhausted")]
    if not ex:
        return []
    r = cert["resolution"]
    n = (f"--max-boxes auto, {r['max_boxes']} up to {r['max_boxes_ceiling']}: the queued boxes did not fit in the "
         "doubled budget or the ceiling was reached" if r.get("max_boxes_ceiling") is not None
         else f"--max-boxes {r['max_boxes']}")
    area = sum(e["areas"]["undecided"] + e["areas"]["undefined"] for e in ex)
    which = "; ".join(f"Theorem {e['theorem']} robot {e['robot']} human at {e['human']}"
                      + (f" (budget {e['box_budget']['used']})" if "box_budget" in e else "") for e in ex)
    return [f"the box budget ran out ({n}) in {len(ex)} region(s) ({which}): "
            f"{area:.4g} m² left undecided or undefined at the size the budget reached; the certificate is not "
            f"complete: raise --max-boxes or coarsen --resolution"]


def _deadlock_reasons(mins: list[dict]) -> list[str]:
    """The certified spurious minima, one line for all of them (the table is critical_points)."""
    if not mins:
        return []
    if len(mins) == 1:
        c = mins[0]
        x, y = c["centre"]
        return [f"robot {c['robot']} can stop {c['distance_to_human']:.3g} m from the human, "
                f"{c['distance_to_goal']:.2g} m from its goal: a certified spurious minimum of V_i "
                f"({'the law' + chr(39) + 's parameters' if c['field'] == 'law' else 'nominal parameters'}) "
                f"at ({x:.3f}, {y:.3f}), human at rest at {c['human']}, the others at their goals"]
    robots = sorted({c["robot"] for c in mins})
    dg = [c["distance_to_goal"] for c in mins]
    dh = [c["distance_to_human"] for c in mins]
    field = "the law's parameters" if mins[0]["field"] == "law" else "nominal parameters"
    first = mins[0]
    return [f"{len(mins)} certified spurious minim{'um' if len(mins) == 1 else 'a'} of V_i ({field}; robot"
            f"{'s' if len(robots) > 1 else ''} {', '.join(map(str, robots))}): a robot can stop "
            f"{min(dg):.2g}–{max(dg):.2g} m from its goal, {min(dh):.3g}–{max(dh):.3g} m from the human "
            f"(human at rest, the others at their goals; e.g. robot {first['robot']} at "
            f"({first['centre'][0]:.3f}, {first['centre'][1]:.3f}), human at {first['human']}); "
            "see critical_points"]
