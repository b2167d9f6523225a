"""The margin budget of a scenario: every term the robust law's guarantee adds up, its source and value.

Theorem 4's safety argument is a sum of margins.  The robust distances of (27) are

    d_s,robust      = d_s + 2ρ₁ + 2ρ_track                    (Assumption 3, 3′: both robots of a pair)
    d_s,h,robust    = d_s_h + ρ₁ + e_x + ρ_track              (robot–human, human_margin = "estimator")
                    = d_s_h + (d_s,robust − d_s)              (human_margin = "paper": the paper's
                                                               "similar arguments", sound only if e_x ≤ ρ₁)
    R_robust        = R − ρ₁ − ρ_track                        (Assumption 4, 4′)

and the law is defined at every goal for every admissible error only if the goals clear those
discs by the estimation errors (`analysis.certify.checks`):

    ‖d_i‖ > d_s,h,robust + ρ₁ + e_x,      ‖d_i − d_j‖ > d_s,robust + ρ₁ + max(ρ₁, e_x).

Each term comes from one place:

* ρ₁ — own position.  The paper's constant 3·sqrt(σ_x² + σ_y²) from Σ_ε (Lemma 3), or, with
  ``[estimation.kalman] margin = "filter"`` and a vehicle model, the radius at the filter's
  ``margin_probability`` of the vehicle filter's steady-state position covariance (the
  autopilot's reported-position error b is a state of that filter: `estimation.kalman`).  At
  run time the law uses ρ₁(t) from the filter's covariance; certify and fly use the steady state.
* ρ_track — the vehicle's overshoot after the law turns it round (`estimation.vehicle.tracking_margin`),
  0 for the paper's integrator or without ``barrier.lag_margins``.
* e_x, e_v — the human estimator's certified error (`human_error_bounds`): Theorem 2's worst case
  for active–passive, √2·Δ_p and √2·Δ_v for raw measurements; for the set-membership estimator
  the a-priori radii of its set over one held step (it lies in the latest measurement box while
  some robot senses the human), and at run time the set's own radii e_x(t), e_v(t).

`margin_budget` builds the table; `formsafe margins` and `fly --dry-run` print it, and the
simulator puts the largest measured value beside each term (`analysis.monitor.AssumptionWatch`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Optional

import numpy as np


@dataclass
class ErrorBounds:
    """e_x [m], e_v [m/s] of Theorem 4 and where they come from."""

    e_x: float
    e_v: float
    source: str


def human_error_bounds(scenario, kind: Optional[str] = None) -> ErrorBounds:
    """e_x, e_v for the human estimator `kind` (default: the scenario's).

    measurement: uniform measurement errors of half-width Δ_p, Δ_v per coordinate (Assumption 1),
    so ‖x_h − x̂_h‖ ≤ √2 Δ_p and ‖v_h − v̂_h‖ ≤ √2 Δ_v; set-membership: its set lies in the latest
    box of every robot that senses the human, and the law holds its estimate over one dt
    (`estimation.set_membership.a_priori_bounds`); truth: 0; active-passive:
    estimation.bounds.human_error_bounds (certified worst case of the discrete estimator around
    the initial formation)."""
    kind = kind or scenario.get("estimation.human")
    dp, dv = float(scenario.get("noise.delta_p")), float(scenario.get("noise.delta_v"))
    if kind == "truth":
        return ErrorBounds(0.0, 0.0, "human estimator 'truth': no error")
    if kind == "measurement":
        return ErrorBounds(math.sqrt(2) * dp, math.sqrt(2) * dv,
                           "human estimator 'measurement': √2·Δ_p, √2·Δ_v at the sample (uniform per coordinate; "
                           "not the path's corners before the next sample)")
    if kind == "set-membership":
        from estimation.set_membership import a_priori_bounds

        dt, a = float(scenario.get("dt")), float(scenario.get("human.accel_max"))
        e_x, e_v = a_priori_bounds(dp, dv, a, dt)
        return ErrorBounds(e_x, e_v, "set-membership: √2·(Δ_p + Δ_v·dt + a_max·dt²) and √2·(Δ_v + a_max·dt) over "
                           "the hold, while some robot senses the human (per step at run time: the set's radii)")
    return _estimator_bounds(scenario, kind, dp, dv)  # computed once per process (`analysis.estimators.human_bounds`)


def _estimator_bounds(scenario, kind: str, dp: float, dv: float) -> ErrorBounds:
    try:
        from analysis.estimators import human_bounds

        b = human_bounds(scenario.data, scenario.human_path, scenario.offsets, float(scenario.get("dt")))
        if b is None:
            raise ValueError("the human path has a single point")
        return ErrorBounds(float(b.e_x), float(b.e_v), "the active–passive estimator's certified worst-case error ("
                           "robots at the formation, the path's corners as velocity jumps)")
    except Exception as exc:  # noqa: BLE001 - reported, with the measurement bound used instead
        from analysis.signals import interruption_of, is_interruption

        if is_interruption(exc):  # a Ctrl-C that compiled code handed back as a SystemError
            raise interruption_of(exc) from exc
        return ErrorBounds(math.sqrt(2) * dp, math.sqrt(2) * dv,
                           f"estimator {kind!r}: its bound could not be computed ({exc}); measurement bound used")


@dataclass
class Term:
    """One term of the budget: its value (the bound used), unit, source, and whether the law
    uses a time-varying value at run time (then ``value`` is the one certify and fly check)."""

    name: str
    symbol: str
    value: float
    unit: str
    source: str
    time_varying: bool = False
    measured: Optional[float] = None
    measured_where: str = ""
    measured_px4: Optional[float] = None
    px4_where: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("value", "measured", "measured_px4"):
            if isinstance(d[k], float) and not math.isfinite(d[k]):
                d[k] = None
        return d


@dataclass
class MarginBudget:
    """The terms of one scenario and law, in the order they add up (see the module docstring)."""

    scenario: str
    law: str
    terms: list[Term] = field(default_factory=list)

    def __getitem__(self, name: str) -> Term:
        for t in self.terms:
            if t.name == name:
                return t
        raise KeyError(name)

    def value(self, name: str) -> float:
        return self[name].value

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "law": self.law, "terms": [t.to_dict() for t in self.terms]}

    def table(self) -> str:
        """The plain-text table `formsafe margins` and `fly --dry-run` print: each bound, the
        largest value measured for what it bounds (in simulation, on PX4 data) when measured."""
        cols = [("measured", "sim"), ("measured_px4", "PX4")]
        cols = [(attr, label) for attr, label in cols if any(getattr(t, attr) is not None for t in self.terms)]
        head = f"{'term':<22} {'bound':>8}  {'unit':<4}" + "".join(f" {label:>8}" for _, label in cols) + "  source"
        lines = [f"margin budget of {self.scenario} ({self.law} law)", head]
        for t in self.terms:
            vals = "".join(f" {getattr(t, a):8.3f}" if getattr(t, a) is not None else f" {'—':>8}" for a, _ in cols)
            tv = " (time-varying at run time; this is the value certify and fly check)" if t.time_varying else ""
            lines.append(f"{t.symbol:<22} {t.value:8.3f}  {t.unit:<4}{vals}  {t.source}{tv}")
        for label, attr in (("sim", "measured_where"), ("PX4", "px4_where")):
            where = sorted({getattr(t, attr) for t in self.terms if getattr(t, attr)})
            if where:
                lines.append(f"{label}: " + "; ".join(where))
        return "\n".join(lines)


def rho1_term(scenario) -> Term:
    """ρ₁ as the scenario's own-position estimator gives it (see the module docstring)."""
    src, tv = scenario.rho1_source()
    return Term("rho1", "ρ₁ own position", scenario.rho1, "m", src, tv)


def margin_budget(scenario, law: Optional[str] = None) -> MarginBudget:
    """Every term of the robust law's margins for `scenario` and `law` (default the scenario's)."""
    law = law or scenario.get("law")
    b = scenario.data["barrier"]
    rho1 = rho1_term(scenario)
    tm = scenario.tracking_margin()
    lag = bool(b.get("lag_margins"))
    rho_track = tm.rho if lag else 0.0
    if scenario.vehicle.is_integrator:
        track_src = "the paper's single integrator (1): no lag"
    elif not lag:
        track_src = f"not in the margins (barrier.lag_margins = false); the vehicle's would be {tm.rho:.3f} m"
    else:
        p = tm.parts  # a finite margin's three parts: the scenario refuses lag_margins with an infinite ρ_track
        track_src = (f"tracking_margin at U = {tm.speed:g} m/s: sampling {p['sampling']:.3f} + response "
                     f"{p['response']:.3f} + wander {p['wander']:.3f} (axis {p['axis']})")
    eb = scenario.human_error()
    terms = [rho1, Term("rho_track", "ρ_track tracking", rho_track, "m", track_src),
             Term("e_x", "e_x human position", eb.e_x, "m", eb.source,
                  scenario.get("estimation.human") == "set-membership"),
             Term("e_v", "e_v human velocity", eb.e_v, "m/s", eb.source,
                  scenario.get("estimation.human") == "set-membership")]
    if law == "nominal":
        p = scenario.nominal_params()
        terms += [Term("d_s_robust", "d_s (law)", p.d_s, "m", "the nominal law (15) uses d_s"),
                  Term("d_s_h_robust", "d_s,h (law)", p.d_s_h, "m", "the nominal law (15) uses d_s_h"),
                  Term("R_robust", "R (law)", p.R, "m", "R = R0 − r_a")]
        return MarginBudget(scenario.name, law, terms)
    p = scenario.robust_params()
    given = b.get("d_s_robust")
    terms.append(Term("d_s_robust", "d_s,robust", p.d_s, "m",
                      "given in the scenario" if given is not None else
                      "d_s + 2ρ₁ + 2ρ_track (Assumptions 3, 3′)"))
    human_src = ("d_s_h + ρ₁ + e_x + ρ_track (barrier.human_margin = \"estimator\")"
                 if scenario.get("barrier.human_margin") == "estimator" else
                 "d_s_h + (d_s,robust − d_s) (barrier.human_margin = \"paper\": sound only when e_x ≤ ρ₁)")
    terms.append(Term("d_s_h_robust", "d_s,h,robust", p.d_s_h, "m", human_src, rho1.time_varying))
    terms.append(Term("R_robust", "R_robust", p.R, "m", "R − ρ₁ − ρ_track (Assumptions 4, 4′)"))
    e_x = eb.e_x
    terms.append(Term("offset_min", "smallest ‖d_i‖", p.d_s_h + rho1.value + e_x, "m",
                      "‖d_i‖ > d_s,h,robust + ρ₁ + e_x: the law defined at the goal for every admissible error"))
    terms.append(Term("spacing_min", "smallest ‖d_i − d_j‖", p.d_s + rho1.value + max(rho1.value, e_x), "m",
                      "‖d_i − d_j‖ > d_s,robust + ρ₁ + max(ρ₁, e_x)"))
    return MarginBudget(scenario.name, law, terms)


def smallest_offsets(scenario, law: Optional[str] = None) -> float:
    """The smallest ‖d_i‖ the checks allow for a formation of the scenario's shape (both the
    human and the pairwise condition, scaling the offsets): what `formsafe margins` reports."""
    bud = margin_budget(scenario, law)
    d = scenario.offsets
    dn = np.linalg.norm(d, axis=1)
    need = bud.value("offset_min") / dn.min() if "offset_min" in [t.name for t in bud.terms] else 0.0
    if len(d) > 1 and "spacing_min" in [t.name for t in bud.terms]:
        G = np.linalg.norm(d[:, None] - d[None], axis=2)
        np.fill_diagonal(G, np.inf)
        need = max(need, bud.value("spacing_min") / G.min())
    return float(need * dn.min())


MARGIN_TERMS = ("rho1", "rho_track", "e_x", "e_v", "d_s_robust", "d_s_h_robust")


def weakened_terms(base, overrides: dict[str, Any], law: Optional[str] = None) -> list[str]:
    """What each ``--set`` of a vehicle or noise key does to the margins: for every such override,
    the budget of `base` with that override alone against `base`'s own; one line per override
    that makes a margin term smaller (the guarantee then rests on the user's number, not on what
    was identified).  Allowed — the user may know better — but `fly --dry-run` names each."""
    ref = margin_budget(base, law)
    out = []
    for key, value in overrides.items():
        if not key.startswith(("vehicle.", "noise.")):
            continue
        try:
            old = base.get(key)
        except KeyError:
            old = None
        changed = margin_budget(base.with_overrides({key: value}), law)
        smaller = [f"{ref[t].symbol.split()[0]} {ref.value(t):.3g} → {changed.value(t):.3g}"
                   for t in MARGIN_TERMS if changed.value(t) < ref.value(t) - 1e-12]
        if smaller:
            out.append(f"--set {key}={value!r} (was {old!r}) weakens the margins: " + ", ".join(smaller))
    return out


def preflight_budget_text(scenario, law: Optional[str] = None, overrides: Optional[dict[str, Any]] = None,
                          base=None) -> str:
    """What `fly --dry-run` prints of the margins: the budget's table, then one line per ``--set``
    that weakens a term against the scenario as given (`weakened_terms`; base: the scenario
    before the overrides)."""
    lines = [margin_budget(scenario, law).table()]
    if overrides and base is not None:
        weak = weakened_terms(base, overrides, law)
        lines += [f"warning: {w}" for w in weak] or ["no --set weakens a margin term"]
    return "\n".join(lines)
