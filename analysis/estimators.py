"""Estimators of a scenario: its `[estimation]` tables turned into configured objects.

Used twice: by the scenario loader, which builds every configuration once so that a bad
estimator value is refused at load with the file, the key, the value and the rule; and by
`ControlStack`, which builds the estimators it runs.

* `[estimation.kalman]` → `estimation.KalmanConfig` (Q, margin, margin_probability).  Σ_ε
  comes from `[noise]` and the variant from `estimation.own` ("kalman" = the paper's (26),
  "kalman-q" = with process noise Q), so neither may be given in the table.
* `[estimation.active_passive]` → `estimation.ActivePassiveConfig` (Section V's gains by
  default).  R_s defaults to the scenario's sensing radius and the projection bounds
  Δ̂_max to the scenario's Δ_p, Δ_v (when they are > 0).
* `[estimation.lowpass]` → `estimation.LowPassConfig`.
* "set-membership" → `estimation.SetMembershipConfig` from `[noise]` (Δ_p, Δ_v) and
  `human.accel_max`; its path is checked against that bound (`check_set_membership`).
"""

from __future__ import annotations

import functools
from dataclasses import fields
from typing import Any, Mapping

import numpy as np

from estimation.config import ActivePassiveConfig, ConfigError, KalmanConfig, LowPassConfig, SetMembershipConfig
from estimation.passthrough import MeasurementHumanEstimator, MeasurementOwnEstimator
from estimation.set_membership import SetMembershipEstimator, path_accel_needed
from estimation.vehicle import VehicleModel

# The Kalman filters (and the margins' SciPy integrate/optimize) and the active–passive and low-pass
# estimators load in `own_estimator` and `human_estimator`, when one runs: certify reads only the configs.

DERIVED_KALMAN_KEYS = ("sigma_eps", "variant")


def _table(data: Mapping[str, Any], name: str) -> dict:
    return dict((data.get("estimation") or {}).get(name) or {})


def kalman_config(data: Mapping[str, Any], kind: str) -> KalmanConfig:
    """The filter configuration for own-estimator `kind` ("kalman" or "kalman-q")."""
    table = _table(data, "kalman")
    for key in DERIVED_KALMAN_KEYS:
        if key in table:
            raise ConfigError(f"estimation.kalman.{key}", table[key],
                              "set by the scenario (noise.sigma_x2/_y2, estimation.own), not in this table")
    allowed = sorted({f.name for f in fields(KalmanConfig)} - set(DERIVED_KALMAN_KEYS))
    for key in table:
        if key not in allowed:
            raise ConfigError(f"estimation.kalman.{key}", table[key], f"unknown key; allowed: {', '.join(allowed)}")
    noise = data["noise"]
    if not (noise["sigma_x2"] > 0 and noise["sigma_y2"] > 0):
        raise ConfigError("noise.sigma_x2, noise.sigma_y2", [noise["sigma_x2"], noise["sigma_y2"]],
                          f"the Kalman filter (estimation.own = {kind!r}) needs both variances > 0 (Σ_ε positive "
                          "definite); use estimation.own = \"measurement\" or \"truth\" without noise")
    sigma = np.diag([noise["sigma_x2"], noise["sigma_y2"]])
    table.update(sigma_eps=sigma, variant="paper" if kind == "kalman" else "process_noise")
    return KalmanConfig.from_dict(table, prefix="estimation.kalman.")


def active_passive_config(data: Mapping[str, Any]) -> ActivePassiveConfig:
    table = _table(data, "active_passive")
    defaults: dict[str, Any] = {"R_s": data["barrier"]["R_s"]}
    for key, noise_key in (("delta_hat_max_p", "delta_p"), ("delta_hat_max_v", "delta_v")):
        if data["noise"][noise_key] > 0:
            defaults[key] = data["noise"][noise_key]
    return ActivePassiveConfig.from_dict({**defaults, **table}, prefix="estimation.active_passive.")


def lowpass_config(data: Mapping[str, Any]) -> LowPassConfig:
    return LowPassConfig.from_dict(_table(data, "lowpass"), prefix="estimation.lowpass.")


def set_membership_config(data: Mapping[str, Any]) -> SetMembershipConfig:
    """The set-membership estimator's numbers: the scenario's Δ_p, Δ_v and human.accel_max."""
    try:
        return SetMembershipConfig(data["noise"]["delta_p"], data["noise"]["delta_v"], data["human"]["accel_max"],
                                   dt=data["dt"])
    except ConfigError as err:
        key = {"accel_max": "human.accel_max", "delta_p": "noise.delta_p", "delta_v": "noise.delta_v"}[err.key]
        raise ConfigError(key, err.value, err.rule) from None


def check_set_membership(data: Mapping[str, Any], human_path, dt: float) -> None:
    """What the set-membership estimator needs of a scenario: its motion bound holds on the
    scenario's own path (every velocity change inside a window of dt is ≤ accel_max·dt; the
    corners are velocity jumps), and no [qp] e_v, which the set's e_v(t) replaces every step.
    Raises ConfigError naming the key (human.accel_max with the corner and what it needs)."""
    a = set_membership_config(data).accel_max
    need, when = path_accel_needed(human_path.times, human_path.points, dt)
    if need > a * (1.0 + 1e-9):
        raise ConfigError("human.accel_max", a, f"the human's path changes velocity by {need * dt:.4g} m/s within "
                          f"one sample (dt = {dt:g} s) at t = {when:.4g} s, so it needs accel_max ≥ {need:.4g} m/s² "
                          "for the set-membership estimator's set to hold (raise it, or give the path gentler "
                          "corners: more waypoints, a trajectory CSV)")
    qp = data.get("qp") or {}
    if "e_v" in qp:
        raise ConfigError("qp.e_v", qp["e_v"], "not with the set-membership human estimator: the QP's velocity ball "
                          "is the set's certified e_v(t) at every step (remove the key)")


def check_estimation(data: Mapping[str, Any]) -> None:
    """Build every configuration the scenario may run (raises ConfigError)."""
    own = data["estimation"]["own"]
    if own in ("kalman", "kalman-q") or _table(data, "kalman"):
        kalman_config(data, own if own in ("kalman", "kalman-q") else "kalman")
    active_passive_config(data)
    lowpass_config(data)
    set_membership_config(data)


def vehicle_model(data: Mapping[str, Any]) -> VehicleModel:
    """The scenario's [vehicle] model (the paper's integrator when the table is absent)."""
    return VehicleModel.from_dict(data.get("vehicle") or {})


def uses_vehicle_filter(model: VehicleModel) -> bool:
    """Whether "kalman"/"kalman-q" run the vehicle-model filter: for anything but the plain
    integrator (a lag, a wander or a reported-position error), which (26) does not describe."""
    p = model.axes()
    return not model.is_integrator or bool(np.any(p.sigma_w > 0) or np.any(p.sigma_b > 0))


def runs_vehicle_filter(kind: str, data: Mapping[str, Any]) -> bool:
    """Whether the own-position estimator `kind` is the vehicle-model filter (the one that
    estimates the wander ŵ: what control.wander_compensation sends)."""
    return (kind in ("kalman", "kalman-q") and kalman_config(data, kind).prediction == "vehicle"
            and uses_vehicle_filter(vehicle_model(data)))


def own_estimator(kind: str, data: Mapping[str, Any], n: int, dt: float):
    """The own-position estimator `kind` for n robots sampled every dt.

    "kalman" is the Kalman filter of the scenario's vehicle: (26) exactly for the paper's
    integrator, `VehicleKalmanFilter` (the model's response, wander and reported-position
    error) otherwise; "kalman-q" adds the white process noise Q to either."""
    noise = data["noise"]
    if kind in ("kalman", "kalman-q"):
        from estimation.kalman import KalmanFilter, VehicleKalmanFilter

        config = kalman_config(data, kind)
        if runs_vehicle_filter(kind, data):
            return VehicleKalmanFilter(n, config, vehicle_model(data), dt=dt)
        return KalmanFilter(n, config, dt=dt)
    if kind == "measurement":
        return MeasurementOwnEstimator(n, np.diag([noise["sigma_x2"], noise["sigma_y2"]]))
    if kind == "truth":
        return MeasurementOwnEstimator(n, np.zeros((2, 2)))
    raise ValueError(f"own-position estimator {kind!r}: must be kalman, kalman-q, measurement or truth")


def human_estimator(kind: str, data: Mapping[str, Any], n: int):
    """The human-state estimator `kind` for n robots."""
    from estimation.active_passive import ActivePassiveEstimator, LowPassEstimator

    if kind == "active-passive":
        # positions relative to the workspace centre, which every robot knows: the leaks of
        # (19) pull there, and the whole loop stays translation invariant
        return ActivePassiveEstimator(n, active_passive_config(data), origin=data["workspace"]["x0"])
    if kind == "lowpass":
        return LowPassEstimator(n, lowpass_config(data))
    if kind == "set-membership":
        return SetMembershipEstimator(n, set_membership_config(data))
    if kind in ("measurement", "truth"):
        return MeasurementHumanEstimator(n)
    raise ValueError(f"human estimator {kind!r}: must be active-passive, lowpass, set-membership, measurement or truth")


def human_bounds(data: Mapping[str, Any], human_path, offsets, dt: float):
    """Certified e_x, e_v of the active–passive estimator (estimation.bounds) for the robots in
    formation around the human's start.  The path's velocity is constant between its knots, and
    each knot (the start from rest and the stop at the end among them) is a velocity jump:
    jumps, not an acceleration (`estimation.bounds._JumpEnvelopes`), at least the shortest
    piece's duration apart.  None for a path with one point."""
    pts, ts = human_path.points, human_path.times
    if len(pts) < 2:
        return None
    v = np.diff(pts, axis=0) / np.diff(ts)[:, None]
    speed = float(np.linalg.norm(v, axis=1).max())
    jumps = np.diff(np.vstack([np.zeros(2), v, np.zeros(2)]), axis=0)
    noise, ws = data["noise"], data["workspace"]
    robots = pts[0] + np.asarray(offsets, float)
    return _human_error_bounds(active_passive_config(data), tuple(map(tuple, robots.tolist())),
                               tuple(pts[0].tolist()), float(dt), float(noise["delta_p"]), float(noise["delta_v"]),
                               tuple(map(float, ws["x0"])), float(ws["R0"]), max(speed, 1e-9),
                               tuple(map(tuple, jumps.tolist())), float(np.diff(ts).min()))


@functools.lru_cache(maxsize=16)
def _human_error_bounds(cfg: ActivePassiveConfig, robots: tuple, human: tuple, dt: float, delta_p: float,
                        delta_v: float, x0: tuple, R0: float, speed: float, jumps: tuple, spacing: float):
    """`estimation.human_error_bounds` once per process for equal numbers (≈ 0.3 s a call, a pure
    function of them, asked for by the stack, the margin budget and the report of one run); every
    caller gets the same result, which none changes."""
    from estimation import human_error_bounds

    return human_error_bounds(cfg, np.array(robots), np.array(human), dt, delta_p, delta_v, np.array(x0), R0,
                              speed, 0.0, estimator_origin=np.array(x0), velocity_jumps=np.array(jumps),
                              jump_spacing=spacing)
