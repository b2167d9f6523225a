"""Statistics of a campaign: per law and sweep point.

* Probability of safety (Theorem 4 (ii)–(iii)): k safe runs out of n trials, where a run
  that stopped early counts as not safe (see `analysis.campaign.trial`).  A trial that
  raised an error (e errors) has no outcome, and leaving it out would claim P(safe) over a
  biased sample (a crash may well go with the hard cases).  So n counts it, the point
  estimate k/n is given only when e = 0, and the interval covers every way the errors
  could have gone: its lower end is Clopper–Pearson's with every error unsafe (k of n),
  its upper end with every error safe (k + e of n); with e = 0 it is the plain interval.
  The interval is Clopper–Pearson ("exact"): with k successes out of n,
  lower = Beta⁻¹(α/2; k, n−k+1) and upper = Beta⁻¹(1−α/2; k+1, n−k), taking 0 and 1 at
  k = 0 and k = n.  It is set beside the paper's 99.73 % (Theorem 4 for the robust law):
  "below" when the whole interval lies under 0.9973 (the claim fails at the 95 % level
  for these parameters), "above" when it lies over, "consistent" otherwise.
* Probability that the margin held at every step (Lemma 3 along a whole run), with
  Clopper–Pearson intervals, and the mean per-step fraction beside the per-sample
  probability that a raw measurement error ε ~ N(0, Σ_ε) lies within ρ₁ (2-D, exact).
  Lemma 3's 3σ is per coordinate (99.73 % each); ‖ε‖ ≤ ρ₁ = 3·sqrt(σ_x² + σ_y²) in 2-D
  carries more (1 − e^{−9} ≈ 0.99988 for σ_x = σ_y), but over thousands of samples per run
  "every step" is much less likely than one sample.
* Distributions (quantiles) of min distance, max critical ratio and goal error.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np
from scipy import integrate, stats

from ..stack import estimator_kinds
from .spec import VEHICLE_NOISE, CampaignSpec, deterministic  # noqa: F401 - deterministic: its old home
from .trial import STATUS_ERROR, STATUS_OK

PAPER_PROBABILITY = 0.9973
QUANTILES = (0.0, 0.01, 0.05, 0.5, 0.95, 0.99, 1.0)
DISTRIBUTIONS = ("min_distance", "max_critical_ratio", "goal_error", "max_own_estimation_error")


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper–Pearson) two-sided interval for a binomial proportion k/n."""
    if not (isinstance(n, (int, np.integer)) and isinstance(k, (int, np.integer)) and 0 <= k <= n and n >= 1):
        raise ValueError(f"clopper_pearson: need integers 0 ≤ k ≤ n, n ≥ 1 (got k = {k!r}, n = {n!r})")
    if not 0 < level < 1:
        raise ValueError(f"clopper_pearson: level = {level!r} must be in (0, 1)")
    alpha = 1.0 - level
    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def margin_probability(sigma_x2: float, sigma_y2: float, rho1: float) -> float:
    """P(‖ε‖ ≤ ρ₁) for ε ~ N(0, diag(σ_x², σ_y²)): one raw measurement within the margin."""
    sx, sy = math.sqrt(sigma_x2), math.sqrt(sigma_y2)
    if sx == 0 or sy == 0:
        s = max(sx, sy)
        return 1.0 if s == 0 else float(2 * stats.norm.cdf(rho1 / s) - 1)
    if math.isclose(sx, sy):
        return float(-math.expm1(-rho1**2 / (2 * sx**2)))  # chi-square with 2 degrees of freedom
    inner = lambda x: stats.norm.pdf(x, scale=sx) * (2 * stats.norm.cdf(math.sqrt(rho1**2 - x**2) / sy) - 1)
    return float(integrate.quad(inner, -rho1, rho1, epsabs=1e-12, epsrel=1e-10)[0])


def verdict(lo: float, hi: float, claim: float = PAPER_PROBABILITY) -> str:
    return "below" if hi < claim else "above" if lo > claim else "consistent"


def _proportion(k: int, runs: int, errors: int = 0) -> dict[str, Any]:
    """k of `runs` completed trials, plus `errors` trials without an outcome (see the module
    docstring: the interval spans every outcome of the errors, no point estimate then)."""
    n = runs + errors
    if n == 0:
        return {"k": 0, "n": 0, "errors": 0, "p": None, "ci95": [None, None]}
    lo, hi = clopper_pearson(k, n)[0], clopper_pearson(k + errors, n)[1]
    return {"k": k, "n": n, "errors": errors, "p": k / n if errors == 0 else None, "ci95": [lo, hi]}


def _once(p: dict[str, Any], fixed: bool) -> dict[str, Any]:
    """A deterministic group's proportion: what its one run did, not a probability (no
    interval, hence no verdict against the paper's 99.73 %)."""
    return {**p, "ci95": None} if fixed else p


def _quantiles(values: list[float]) -> dict[str, Any]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "mean": float(v.mean()),
            **{f"q{int(round(q * 100)):02d}": float(np.quantile(v, q)) for q in QUANTILES}}


def group_statistics(spec: CampaignSpec, rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (law, sweep point), in the spec's order."""
    rows = list(rows)
    out = []
    for law in spec.laws:
        for point in spec.points:
            g = [r for r in rows if r["law"] == law and r["point_key"] == point.key]
            out.append(_group(spec, law, point, g))
    return out


def _group(spec: CampaignSpec, law: str, point: Any, g: list[dict[str, Any]]) -> dict[str, Any]:
    runs = [r for r in g if r["status"] == STATUS_OK]
    errors = sum(r["status"] == STATUS_ERROR for r in g)
    s = point.scenario
    own, human = estimator_kinds(s, law, spec.own_estimator, spec.human_estimator)
    fixed = deterministic(s, own, human)
    safe = _proportion(sum(bool(r["safe"]) for r in runs), len(runs), errors)
    safe = _once(safe, fixed)
    stops: dict[str, int] = {}
    for r in runs:
        if not r["completed"]:
            stops[r["stop_reason"] or "unknown"] = stops.get(r["stop_reason"] or "unknown", 0) + 1
    fractions = [r["margin_held_fraction"] for r in runs if r.get("margin_held_fraction") is not None]
    return {
        "law": law, "point": point.index, "overrides": point.overrides, "label": point.label,
        "estimators": {"own": own, "human": human},
        "deterministic": fixed,
        "planned": spec.group_trials(law, point), "recorded": len(g), "runs": len(runs), "errors": errors,
        "stopped_early": stops,
        "violations": {k: sum(bool(r.get(f"violation_{k}")) for r in runs) for k in ("robot", "human", "region")},
        "safety": {**safe, "paper": PAPER_PROBABILITY,
                   "verdict": verdict(*safe["ci95"]) if safe["n"] and safe["ci95"] else None},
        "margin_every_step": _once(_proportion(sum(bool(r["margin_held_all"]) for r in runs), len(runs), errors),
                                   fixed),
        "margin_per_step_mean": float(np.mean(fractions)) if fractions else None,
        # rows stored before the column existed hold None: not counted either way
        "assumptions_held": _once(_proportion(sum(r.get("assumption_breaches") == 0 for r in runs),
                                              sum(r.get("assumption_breaches") is not None for r in runs), errors),
                                  fixed),
        "margin_per_sample_measurement": margin_probability(s.get("noise.sigma_x2"), s.get("noise.sigma_y2"),
                                                            s.rho1),
        "distributions": {name: _quantiles([r.get(name) for r in runs]) for name in DISTRIBUTIONS},
        "d_s": s.get("barrier.d_s"), "rho1": s.rho1,
    }
