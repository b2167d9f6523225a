"""What would pass: for every failed check and every region whose (30) has no solution, the value
of one quantity that would make it pass with everything else as given (`certificate.json` →
``advice``, printed under the verdict).

Each item comes from the check's own inequality solved for one quantity:

* goal clear of the human's robust zone, ‖d_i‖ > d_s,robust + ρ₁ + e_x: the smallest ‖d_i‖, the
  largest e_x;
* goals clear of each other's robust zone, ‖d_i − d_j‖ > d_s,robust + ρ₁ + max(ρ₁, e_x): the smallest
  spacing, the largest e_x;
* every goal estimate inside the law's disc, max ‖x_id − x0‖ + e_x < R_robust: the largest e_x;
* Assumption 3, d_s_robust ≥ d_s + 2ρ₁: the smallest d_s_robust, the largest ρ₁ and the warm-up of
  the paper's Kalman filter (26) that reaches it (synthesis.rho1_at, the intensity reading);
* Assumption 4's need, R_robust + ρ₁ ≤ R: the largest R_robust, the largest ρ₁ and its warm-up;
* (30) without a solution, e_v/(kλ) > min V_i on the largest sphere examined: the smallest gain k
  and the largest e_v (m/s) that give (30) a solution — a necessary condition of Theorem 4, not the
  certificate, which `--synthesize gain` searches;
* any other check: the value its left-hand side must reach.
A strict inequality has no least passing value: "would pass" then names the bound to beat.
"""

from __future__ import annotations

import math
from typing import Optional


def _item(about: str, quantity: str, now: Optional[float], rel: str, bound: float, unit: str,
          note: str = "") -> dict:
    """One piece of advice: ``quantity rel bound`` would pass (now: its present value)."""
    # the quantities are non-negative: an upper bound at or below 0 (strict) or below 0 leaves nothing
    ok = math.isfinite(bound) and (rel in (">", ">=") or bound > 0 or (rel == "<=" and bound == 0))
    text = (f"{quantity} {rel} {bound:.6g}{unit}" if ok else f"no {quantity} ≥ 0 passes (the bound is "
                                                            f"{bound:.6g}{unit})")
    return {"about": about, "quantity": quantity, "now": now, "relation": rel, "would_pass": bound,
            "possible": bool(ok), "text": f"{about}: {text}" + (f" ({note})" if note else "")}


def _warmup(scenario, rho1_target: float) -> str:
    """The warm-up of the paper's filter (26) after which ρ₁(t) ≤ rho1_target (intensity reading)."""
    r0, dt = scenario.rho1, float(scenario.get("dt"))
    if scenario.get("estimation.own") != "kalman" or rho1_target <= 0 or r0 <= rho1_target:
        return ""
    return f"the Kalman filter (26) reaches it after t = {dt * ((r0 / rho1_target) ** 2 - 1.0):.4g} s"


def check_advice(check, scenario, e_x: float) -> list[dict]:
    """What would make one failed check pass (module doc)."""
    name, lhs, rhs, rel = check.name, check.lhs, check.rhs, check.relation
    b = scenario.data["barrier"]
    rho1 = scenario.rho1
    if name.startswith("goal clear of the human's robust zone"):
        return [_item(name, "‖d_i‖ [smallest offset]", lhs, ">", rhs, " m"),
                _item(name, "e_x", e_x, "<", lhs - (rhs - e_x), " m")]
    if name.startswith("goals clear of each other's robust zone"):
        out = [_item(name, "‖d_i − d_j‖ [smallest spacing]", lhs, ">", rhs, " m")]
        if e_x > rho1:
            out.append(_item(name, "e_x", e_x, "<", lhs - (rhs - e_x), " m", "while e_x > ρ₁"))
        return out
    if name.startswith("every goal estimate inside the law's connectivity disc"):
        return [_item(name, "e_x", e_x, "<", rhs - (lhs - e_x), " m")]
    if name.startswith("robust safety distance covers the own-position error"):
        r_max = (lhs - b["d_s"]) / 2.0
        return [_item(name, "barrier.d_s_robust", lhs, ">=", rhs, " m"),
                _item(name, "ρ₁", rho1, "<=", r_max, " m", _warmup(scenario, r_max))]
    if name.startswith("robust connectivity radius covers the own-position error"):
        R_rob = lhs - rho1
        r_max = rhs - R_rob
        return [_item(name, "R_robust", R_rob, "<=", rhs - rho1, " m"),
                _item(name, "ρ₁", rho1, "<=", r_max, " m", _warmup(scenario, r_max))]
    if lhs is None or not math.isfinite(lhs) or rhs is None or not math.isfinite(rhs):
        return [{"about": name, "quantity": "", "now": None, "relation": "", "would_pass": None, "possible": False,
                 "text": f"{name}: {check.detail or 'not evaluable'}"}]
    return [_item(name, "the checked value", lhs, rel, rhs, "", check.reference)]


def rho2_advice(sphere: dict, e_v: float, e_track: float, gain: float) -> list[dict]:
    """The smallest gain and the largest e_v that give (30) a solution: (e_v + e_track)/(kλ) ≤ min V_i
    on the largest sphere examined (bounds.sphere_bounds)."""
    lam, mv = sphere.get("lam"), sphere.get("min_V") or []
    if not mv or lam is None or not lam > 0:
        return []
    top = float(mv[-1])
    about = f"robot {sphere['robot']}: ρ₂ of (30)"
    return [_item(about, "gain k", gain, ">=", (e_v + e_track) / (lam * top), "",
                  "a solution of (30) only; --synthesize gain searches the certificate"),
            _item(about, "e_v", e_v, "<=", gain * lam * top - e_track, " m/s", "with k‖∇V_i‖ in m/s")]


def advice(cert: dict, checks: list, scenario) -> list[dict]:
    """Every failed check Theorem 4 relies on, and every region whose ρ₂ does not exist."""
    e_x = cert["bounds"]["e_x"]
    out = []
    for c in checks:
        if c.theorem4 and not c.passed and c.applicable:
            out += check_advice(c, scenario, e_x)
    e_track = cert["bounds"]["tracking"]["e_track"]
    seen = set()
    for e in cert["decrease"]:
        if e.get("theorem") == 4 and e.get("rho_max_paper", 0) is None and e["robot"] not in seen:
            seen.add(e["robot"])
            s = next((s for s in cert["sphere"] if s.get("robot") == e["robot"]), None)
            if s and "error" not in s:
                out += rho2_advice(s, cert["bounds"]["e_v"], e_track, float(scenario.get("control.gain")))
    return out

