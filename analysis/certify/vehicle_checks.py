"""The checks a lagging vehicle adds (the ``[vehicle]`` table, `estimation.vehicle`).

Theorem 4 is proved for single integrators.  For a vehicle whose velocity lags its
command (dead time, two modes) and wanders, these conditions carry the argument over
(each a `checks.Check` with its two numbers and the equation it comes from):

* a speed limit U exists (robots.max_speed or vehicle.max_speed): the tracking margin
  ρ_track of `estimation.vehicle.tracking_margin` is computed at it;
* the reversed command outruns the wander, K·U > w̄ = 3σ_w: otherwise nothing the law
  commands can take a robot away from a barrier against a 3σ wander;
* Assumption 3′, d_s_robust ≥ d_s + 2ρ₁ + 2ρ_track, and Assumption 4′,
  R_robust ≤ R − ρ₁ − ρ_track: the robust distances cover the estimation error *and*
  the overshoot of both robots of a pair (one for the disc);
* the own-position filter predicts with the vehicle model: (26) as printed (x̂̇ = u)
  assumes the robot executes its command exactly, stops listening to its measurements
  and drifts by metres on such a vehicle;
* ρ₁ covers the filter's steady-state error: the radius that holds with the filter's
  margin_probability under its own steady-state covariance (the vehicle filter's, or
  Σ_ε plus the reported position's error for raw measurements) is ≤ the ρ₁ in use.

`flight=True` adds the one check a flight on PX4 needs even for an integrator scenario:
that the scenario models its vehicle at all (PX4 is not an integrator).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .checks import Check, _cmp

ROBUST_LAWS = ("robust", "robust+qp")


def vehicle_checks(scenario, law: Optional[str] = None, own: Optional[str] = None, flight: bool = False) -> list[Check]:
    """The checks above for `law` and the own-position estimator `own` (default: the scenario's)."""
    from analysis.stack import estimator_kinds

    law = law or scenario.get("law")
    own_kind = estimator_kinds(scenario, law, own, None)[0]
    model = scenario.vehicle
    out: list[Check] = []
    if flight:
        out.append(Check("vehicle modelled: PX4 under offboard velocity control is not a single integrator",
                         not model.is_integrator, float(not model.is_integrator), "==", 1.0,
                         "[vehicle] model (formsafe identify); Theorem 4 assumes (1)",
                         "the scenario's [vehicle] is the paper's integrator: append the table formsafe identify "
                         "writes (e.g. scenarios/vehicles/px4-sih.toml) or use --force" if model.is_integrator else
                         f"model {model.model}: {model.source or 'given in the scenario'}"))
    if model.is_integrator:
        return out
    out += _filter_checks(scenario, own_kind)
    if law not in ROBUST_LAWS:
        return out
    tm = scenario.tracking_margin()
    U = scenario.speed_limit
    out.append(Check("a speed limit bounds the tracking margin", U is not None, float(U or math.inf), "<", math.inf,
                     "ρ_track of the lag-aware Assumptions 3′–4′", "robots.max_speed or vehicle.max_speed"))
    if U is None:
        return out
    K = float(np.min(model.axes().K))
    out.append(_cmp("the reversed command outruns the wander", K * U, ">", tm.w_bar,
                    "K·U > w̄ = 3σ_w (a robot can leave a barrier against a 3σ wander)",
                    f"K = {K:.4g}, U = {U:g} m/s"))
    b = scenario.data["barrier"]
    rho1 = scenario.rho1
    d_s_rob = b.get("d_s_robust")
    params = scenario.robust_params()
    d_s_rob = params.d_s if d_s_rob is None else d_s_rob
    detail = (f"ρ₁ = {rho1:.4g}, ρ_track = {tm.rho:.4g} (sampling {tm.parts.get('sampling', 0):.3g}, response "
              f"{tm.parts.get('response', 0):.3g}, wander {tm.parts.get('wander', 0):.3g}) at U = {U:g} m/s")
    out.append(_cmp("robust safety distance covers the estimation error and the tracking lag", d_s_rob, ">=",
                    b["d_s"] + 2 * rho1 + 2 * tm.rho, "Assumption 3′: d_s_robust ≥ d_s + 2ρ₁ + 2ρ_track", detail))
    out.append(_cmp("robust connectivity radius covers the tracking lag", params.R, "<=", scenario.R - rho1 - tm.rho,
                    "Assumption 4′: R_robust ≤ R − ρ₁ − ρ_track", detail))
    return out


def _filter_checks(scenario, own_kind: str) -> list[Check]:
    from analysis.estimators import kalman_config, own_estimator, uses_vehicle_filter
    from estimation.kalman import VehicleKalmanFilter
    from estimation.margins import rho_for_probability

    model = scenario.vehicle
    if own_kind == "truth":
        return []
    if own_kind in ("kalman", "kalman-q"):
        cfg = kalman_config(scenario.data, own_kind)
        listens = cfg.prediction == "vehicle" and uses_vehicle_filter(model)
        out = [Check("own-position filter predicts with the vehicle model", listens, float(listens), "==", 1.0,
                     "(26) assumes ẋ_i = u_i; estimation.kalman.VehicleKalmanFilter",
                     'estimation.kalman.prediction = "command" is (26) as printed: it assumes exact execution, '
                     'stops listening to its measurements and drifts; use prediction = "vehicle"' if not listens
                     else "the model's response, wander and reported-position error")]
        if not listens:
            return out
        kf = own_estimator(own_kind, scenario.data, 1, float(scenario.get("dt")))
        assert isinstance(kf, VehicleKalmanFilter)
        cov, p = kf.steady_covariance(), cfg.margin_probability
        rho1 = scenario.rho1 if cfg.margin == "paper" else float(rho_for_probability(cov, p))
        need = float(rho_for_probability(cov, p))
        out.append(_cmp("ρ₁ covers the own-position filter's steady-state error", rho1, ">=", need,
                        f"Lemma 3 with the vehicle model: P(‖x − x̂‖ ≤ ρ) = {p} in steady state",
                        f"steady-state σ = {np.sqrt(np.diag(cov)).round(4).tolist()} m"))
        return out
    # raw measurements: the reported position's own error comes on top of Σ_ε
    sb = model.axes().sigma_b
    cov = scenario.sigma_eps + np.diag(sb ** 2)
    need = float(rho_for_probability(cov, 0.9973))
    return [_cmp("ρ₁ covers the measurement's error (Σ_ε and the reported position's own error)", scenario.rho1,
                 ">=", need, "Lemma 3 with the vehicle's position error σ_b", f"σ_b = {sb.round(4).tolist()} m")]
