"""Certification that guides a design: the gain k that certifies the robust law's decrease,
and the time after which a Kalman filter's shrinking covariance makes Assumptions 3–4 hold.

`synthesize_gain`: for k in a range, the scenario with ``control.gain = k`` is verified soundly
(Theorem 4, the robust law (27) u_i = v̂_h − k∇V_i, every robot and human position; each k a
full branch and bound of `verify`), and each run gives the certified annulus
a < ‖x_i − x_id‖ < b common to every robot (`verify.DecreaseResult.annuli`; b is where the
law may become undefined near the workspace edge, or the workspace's reach) or, where no
annulus is certified, the best counterexample.  A log-spaced grid over the range is refined
by bisection towards the smallest gain that reaches the smallest inner radius a.

`synthesize_warmup`: the paper's filter (26), Σ̇ = −Σ Σ_ε⁻¹ Σ, Σ(0) = Σ_ε, has two readings,
and both are computed and stated:
* intensity (used): Σ_ε in (26) is the per-sample covariance's intensity Σ_ε·dt, so
  Σ(t) = Σ_ε / (1 + t/dt) and ρ₁(t) = 3·sqrt(tr Σ(t)) = ρ₁(0)/sqrt(1 + t/dt).  Used because it is
  the filter the scenario runs: estimation/kalman.py's discrete filter without process noise has
  Σ_k = Σ_ε/(k + 1) after k samples, i.e. exactly this Σ(k·dt);
* literal: (26) as printed, Σ_ε a covariance [m²] and t in seconds (a unit time constant),
  Σ(t) = Σ_ε / (1 + t) and ρ₁(t) = ρ₁(0)/sqrt(1 + t): slower by the factor 1/dt.  With the law's
parameters fixed (R_robust, d_s_robust as designed for ρ₁(0)), the earliest t at which
Assumption 3 (d_s_robust ≥ d_s + 2ρ₁(t)) and Assumption 4's need (R_robust + ρ₁(t) ≤ R) hold
is solved in closed form, the earliest t at which every check Theorem 4 relies on holds by
bisection (the checks only get easier as ρ₁ shrinks), and the certificate at that time is
the decrease verification with error radius ρ₁(t).
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from .checks import check_scenario
from .verify import Resolution, verify_decrease


def _theorem4(scenario, law: str, H: np.ndarray, eb, resolution: Resolution, seed: int,
              rho1: Optional[float] = None, tube: float = 0.0) -> dict:
    """Theorem 4's decrease verification for every robot and human position; the common annulus,
    the whole-workspace certified ρ, the best counterexample, whether a box budget ran out, the ring
    where the law is defined for every error, and the gain-independent obstruction if one was found."""
    from .certify import _settings

    rng = np.random.default_rng(seed)
    rows, best, obstruction = [], None, None
    inner, outer, rho_all = 0.0, math.inf, 0.0
    areas: dict[str, float] = {}
    exhausted = False
    for i in range(scenario.n_robots):
        for xh in H:
            res = verify_decrease(_settings(scenario, law, i, xh, eb, 4, rho1=rho1, tube=tube), resolution, rng)
            ann = max(res.annuli(), key=lambda a: a[1] - a[0], default=None)
            rows.append({"robot": i, "human": xh.tolist(), "rho_certified": res.rho_certified,
                         "annulus": None if ann is None else list(ann), "counts": res.summary()["counts"],
                         "budget_exhausted": res.budget_exhausted, "defined_rings": defined_rings(res)})
            exhausted |= res.budget_exhausted
            for k, v in res.areas().items():
                areas[k] = areas.get(k, 0.0) + v
            rho_all = max(rho_all, res.rho_certified)
            if ann is None:
                inner, outer = math.inf, -math.inf
            else:
                inner, outer = max(inner, ann[0]), min(outer, ann[1])
            for c in res.counterexamples:
                if best is None or c.Vdot_fd > best["Vdot_fd"]:
                    best = {"robot": i, **c.to_dict()}
            ob = gain_free_obstruction(res)
            if ob is not None and (obstruction is None or ob["floor"] > obstruction["floor"]):
                obstruction = {"robot": i, "human": xh.tolist(), **ob}
    annulus = [inner, outer] if inner < outer else None
    total = sum(areas.values()) or 1.0
    share = {k: v / total for k, v in areas.items()}
    return {"annulus": annulus, "rho_certified": rho_all, "regions": rows, "best_counterexample": best,
            "area_share": share, "budget_exhausted": exhausted, "obstruction": obstruction}


def defined_rings(res) -> list[list[float]]:
    """Ranges a < ‖x_i − x_id‖ < b that meet no box where the law may be undefined (status undefined)."""
    from .verify import _far_dist, _near_dist

    und = res.status == 3
    g = res.setting.goal
    spans = sorted(zip(_near_dist(res.boxes[und, 0:2], res.boxes[und, 2:4], g), _far_dist(res.boxes[und], g)))
    out, start = [], res.resolution.inner
    for a, b in spans + [(res.reach, res.reach)]:
        if a > start:
            out.append([float(start), float(a)])
        start = max(start, b)
    return out


def gain_free_obstruction(res) -> Optional[dict]:
    """A confirmed counterexample at which g·ĝ ≤ 0: there V̇ = −k g·ĝ + v_h·s + ε_v·g ≥ v_max‖s‖ + e_v‖g‖
    for the worst v_h, ε_v, whatever the gain k > 0 (the floor, computed), so no gain certifies it."""
    from .refute import PointModel

    if not res.counterexamples:
        return None
    st = res.setting
    z = np.array([c.x + c.e_i + c.e_h + [v for p in c.e_Y for v in p] for c in res.counterexamples])
    g, gh, s = PointModel(st).values(z)
    dot = np.sum(g * gh, axis=1)
    floor = st.v_max * np.linalg.norm(s, axis=1) + st.e_v * np.linalg.norm(g, axis=1)
    ok = np.isfinite(dot) & (dot <= 0) & (floor > 0)
    if not ok.any():
        return None
    j = int(np.flatnonzero(ok)[np.argmax(floor[ok])])
    c = res.counterexamples[j]
    return {"x": c.x, "dist_to_goal": c.dist_to_goal, "e_i": c.e_i, "e_h": c.e_h, "g_dot_ghat": float(dot[j]),
            "floor": float(floor[j])}


def synthesize_gain(scenario, law: str, lo: float, hi: float, H: np.ndarray, eb, resolution: Resolution,
                    seed: int = 0, grid: int = 5, bisections: int = 3,
                    progress: Optional[Callable[[str], None]] = None, tube: float = 0.0) -> dict:
    """The table k → certified annulus (or refuted, with the best counterexample); see module doc."""
    runs: dict[float, dict] = {}

    def run(k: float) -> dict:
        k = float(f"{k:.4g}")
        if k not in runs:
            if progress:
                progress(f"gain k = {k:.4g}")
            runs[k] = _theorem4(scenario.with_overrides({"control.gain": k}), law, H, eb, resolution, seed, tube=tube)
        return runs[k]

    inner = lambda r: r["annulus"][0] if r["annulus"] else math.inf  # noqa: E731
    for k in np.geomspace(lo, hi, grid):
        run(k)
    ks = sorted(runs)
    best = min(inner(runs[k]) for k in ks)
    if math.isfinite(best):
        # the smallest gain reaching the best inner radius: bisect (log scale) below the first grid gain that does
        first = next(k for k in ks if inner(runs[k]) <= best + resolution.cell)
        below = [k for k in ks if k < first]
        a, b = (below[-1], first) if below else (None, first)
        for _ in range(bisections if a is not None else 0):
            m = math.sqrt(a * b)
            if inner(run(m)) <= best + resolution.cell:
                b = m
            else:
                a = m
        chosen = b
    else:
        chosen = None
    table = []
    for k in sorted(runs):
        r = runs[k]
        table.append({"gain": k, "annulus": r["annulus"], "rho_certified": r["rho_certified"],
                      "refuted": r["annulus"] is None, "best_counterexample": r["best_counterexample"],
                      "area_share": r["area_share"], "budget_exhausted": r["budget_exhausted"],
                      "obstruction": r["obstruction"], "regions": r["regions"]})
    return {"mode": "gain", "range": [lo, hi], "law": law, "table": table, "chosen_gain": chosen,
            "smallest_inner_radius": best if math.isfinite(best) else None,
            "statement": _gain_statement(chosen, best, runs)}


def _gain_statement(chosen: Optional[float], best: float, runs: dict) -> str:
    if chosen is None:
        return "no gain in the range certifies the robust law's decrease on any annulus around the goal: " + \
            "; ".join(_why_no_gain(runs))
    ann = runs[float(f"{chosen:.4g}")]["annulus"]
    return (f"k = {chosen:.4g} is the smallest gain found that certifies V̇_i < 0 for every robot on "
            f"{ann[0]:.3g} m < ‖x_i − x_id‖ < {ann[1]:.3g} m (the smallest inner radius over the range)")


def _why_no_gain(runs: dict) -> list[str]:
    """The reasons found, computed from the runs: budgets that ran out, the gain-independent
    obstruction, the rings where the law is defined, and why the undefined share moves with k."""
    ks = sorted(runs)
    out = []
    short = [k for k in ks if runs[k]["budget_exhausted"]]
    if short:
        out.append("the box budget ran out at k = " + ", ".join(f"{k:.4g}" for k in short) + " (undecided "
                   + ", ".join(f"{100 * runs[k]['area_share']['undecided']:.1f} %" for k in short)
                   + " of the area): those gains are not decided, raise --max-boxes")
    ob = next((runs[k]["obstruction"] for k in reversed(ks) if runs[k]["obstruction"]), None)
    if ob:
        out.append(f"robot {ob['robot']} at ({ob['x'][0]:.3f}, {ob['x'][1]:.3f}), {ob['dist_to_goal']:.3g} m from its "
                   f"goal, with admissible errors e_i = {np.round(ob['e_i'], 3).tolist()}, e_h = "
                   f"{np.round(ob['e_h'], 3).tolist()} makes g·ĝ = {ob['g_dot_ghat']:.3g} ≤ 0, so V̇ ≥ v_max‖s‖ + e_v‖g‖ "
                   f"= {ob['floor']:.3g} > 0 there whatever the gain")
    rings = [r["defined_rings"] for r in runs[ks[-1]]["regions"]]
    if rings:
        out.append("the law is defined for every admissible error only " + "; ".join(
            f"for robot {r['robot']}, human at {r['human']}, on " + (", ".join(f"{a:.3g}–{b:.3g} m" for a, b in rr)
                                                                   or "no ring") + " from the goal"
            for r, rr in zip(runs[ks[-1]]["regions"], rings)))
    und = [runs[k]["area_share"]["undefined"] for k in ks]
    if max(und) - min(und) > 1e-9:
        out.append("the undefined share (" + ", ".join(f"{100 * u:.1f} %" for u in und) + ") is geometric and moves "
                   "with k only where a budget ran out (boxes left undefined at the size reached)"
                   if short else "the undefined share moves with k (" + ", ".join(f"{100 * u:.1f} %" for u in und)
                   + ") though it is geometric: the refinement order differs")
    return out or ["every gain tried is refuted or left undecided"]


def rho1_at(scenario, t: float, reading: str = "intensity") -> float:
    """ρ₁(t) = 3·sqrt(tr Σ(t)) of the paper's Kalman filter (26): Σ(t) = Σ_ε / (1 + t/dt) read as an
    intensity (the filter the scenario runs), Σ_ε / (1 + t) read literally (module doc)."""
    tau = float(scenario.get("dt")) if reading == "intensity" else 1.0
    return scenario.rho1 / math.sqrt(1.0 + t / tau)


WARMUP_READINGS = {
    "intensity": ("Σ_ε in (26) as the intensity Σ_ε·dt of the per-sample covariance: "
                  "ρ₁(t) = ρ₁(0)/√(1 + t/dt); used: it is the discrete filter the scenario runs "
                  "(estimation/kalman.py: Σ_k = Σ_ε/(k + 1) after k samples)"),
    "literal": "(26) as printed, Σ_ε a covariance and t in seconds: ρ₁(t) = ρ₁(0)/√(1 + t); not used",
}


def _t_assumptions_3_4(r0: float, target: float, tau: float) -> float:
    """Earliest t with ρ₁(0)/√(1 + t/τ) ≤ target (ρ₁(0) ≤ target up to rounding: 0; no room: inf)."""
    if r0 <= target * (1 + 1e-12):
        return 0.0
    return math.inf if target <= 0 else tau * ((r0 / target) ** 2 - 1.0)


def synthesize_warmup(scenario, law: str, lo: float, hi: float, H: np.ndarray, eb, resolution: Resolution,
                      seed: int = 0, progress: Optional[Callable[[str], None]] = None, tube: float = 0.0) -> dict:
    """Earliest t (in [lo, hi]) at which Assumptions 3–4 hold with ρ₁(t), at which every check Theorem 4
    relies on holds, and the certificate at that time (module doc)."""
    own = scenario.get("estimation.own")
    out: dict = {"mode": "warmup", "range": [lo, hi], "law": law, "estimator": own}
    if own != "kalman":
        out["statement"] = (f"estimation.own = {own!r}: only the paper's Kalman filter (26) ('kalman') has a "
                            "covariance that shrinks by (26); nothing to warm up")
        return out
    b = scenario.data["barrier"]
    p = scenario.law_params(law)
    dt, r0 = float(scenario.get("dt")), scenario.rho1
    target = min((p.d_s - b["d_s"]) / 2.0, scenario.R - p.R)  # Assumption 3, Assumption 4's need
    # (ρ₁(0) ≤ target up to rounding: d_s_robust's default is d_s + 2ρ₁(0) itself)
    t34 = _t_assumptions_3_4(r0, target, dt)
    t_lit = _t_assumptions_3_4(r0, target, 1.0)
    out["readings"] = [{"reading": "intensity", "used": True, "statement": WARMUP_READINGS["intensity"],
                        "t_assumptions_3_4": t34 if math.isfinite(t34) else None},
                       {"reading": "literal", "used": False, "statement": WARMUP_READINGS["literal"],
                        "t_assumptions_3_4": t_lit if math.isfinite(t_lit) else None}]
    passes = lambda t: all(c.passed for c in check_scenario(scenario, law, e_x=eb.e_x, rho1=rho1_at(scenario, t))  # noqa: E731
                           if c.theorem4)
    t_all = None
    if passes(hi):
        a, bb = lo, hi
        if passes(lo):
            bb = lo
        else:
            for _ in range(40):
                m = 0.5 * (a + bb)
                a, bb = (a, m) if passes(m) else (m, bb)
        t_all = bb
    times = sorted({lo, hi, *(t for t in (t34, t_all) if t is not None and lo <= t <= hi)})
    out["table"] = [{"t": t, "rho1": rho1_at(scenario, t),
                     "assumptions_3_4": rho1_at(scenario, t) <= target + 1e-12,
                     "failing": [c.name for c in check_scenario(scenario, law, e_x=eb.e_x, rho1=rho1_at(scenario, t))
                                 if c.theorem4 and not c.passed]} for t in times]
    out["t_assumptions_3_4"] = t34 if math.isfinite(t34) else None
    out["t_all_checks"] = t_all
    t_cert = t_all if t_all is not None else (t34 if math.isfinite(t34) and lo <= t34 <= hi else None)
    if t_cert is not None:
        if progress:
            progress(f"certificate at t = {t_cert:.4g} s")
        out["certificate"] = {"t": t_cert, "rho1": rho1_at(scenario, t_cert),
                              **_theorem4(scenario, law, H, eb, resolution, seed, rho1=rho1_at(scenario, t_cert),
                                          tube=tube)}
    out["statement"] = _warmup_statement(out, target, r0)
    return out


def _warmup_statement(out: dict, target: float, r0: float) -> str:
    t34, ta = out["t_assumptions_3_4"], out["t_all_checks"]
    lit = out["readings"][1]["t_assumptions_3_4"]
    s = (f"Assumptions 3–4 need ρ₁(t) ≤ {target:.4g} m (ρ₁(0) = {r0:.4g} m): "
         + (f"from t = {t34:.4g} s" if t34 is not None else "never (the law's margins leave no room)")
         + " reading (26)'s Σ_ε as an intensity, ρ₁(t) = ρ₁(0)/√(1 + t/dt) (the filter the scenario runs)"
         + (f"; read literally, ρ₁(t) = ρ₁(0)/√(1 + t), from t = {lit:.4g} s" if lit is not None else ""))
    s += "; every check Theorem 4 relies on holds " + (f"from t = {ta:.4g} s" if ta is not None else
                                                      "at no time in the range")
    cert = out.get("certificate")
    if cert:
        ann = cert["annulus"]
        s += (f"; at t = {cert['t']:.4g} s V̇_i < 0 is certified for every robot on {ann[0]:.3g} m < ‖x_i − x_id‖ "
              f"< {ann[1]:.3g} m" if ann else f"; at t = {cert['t']:.4g} s no annulus is certified")
    return s
