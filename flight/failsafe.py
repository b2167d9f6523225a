"""Failsafes and pre-flight checks of `formsafe fly` (what a pilot expects).

* `sanitize_command`: a command is never NaN or inf (a non-finite row becomes a brake,
  zero velocity, and is flagged) and is saturated to the flight's speed limit.
* `altitude_command`: the altitude hold loop on relative altitude; PX4's height estimate
  drifts and a zero down-velocity alone sinks, so the vertical command is a clipped
  proportional loop on z_h − altitude, never a constant zero.
* `preflight_checks`: before arming, the scenario's assumption checks for the law it
  will fly (Assumptions 2–4 on the measured start, the offsets and the leader path),
  each with its numbers; `fly` refuses a failing scenario unless ``--force``.
* `retreat_command`: during a failsafe, a robot whose measured distance to the human is
  inside the law's robust safety distance moves straight away from the human at the speed
  limit until it is outside, then holds (a braked robot would stay in a walking human's way).
* `Failsafe`: why a run ended early (link lost, stale telemetry, leaving W_c, the
  estimates leaving the barriers' domain), what the others do about it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from analysis.scenario import HumanPath, Scenario



@dataclass(frozen=True)
class Failsafe:
    """A failsafe that ended the run: reason, vehicle (index or None), time and message."""

    reason: str  # link_lost | telemetry_stale | left_workspace | barrier_domain | control_error | violation | assumption
    vehicle: Optional[int]
    t: float
    message: str

    def as_dict(self) -> dict:
        return {"reason": self.reason, "vehicle": self.vehicle, "t": self.t, "message": self.message}


def sanitize_command(u: NDArray, max_speed: float) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(u_safe, replaced): rows with a NaN/inf become 0 (brake), then every row is scaled
    down to ‖u_i‖ ≤ max_speed keeping its direction."""
    u = np.array(u, dtype=float, copy=True)
    bad = ~np.all(np.isfinite(u), axis=-1)
    u[bad] = 0.0
    # ‖u_i‖ as m·‖u_i/m‖ with m = max|u_ij|: no overflow for huge finite commands.
    m = np.max(np.abs(u), axis=-1)
    unit = u / np.where(m > 0, m, 1.0)[:, None]
    norm_unit = np.linalg.norm(unit, axis=-1)
    # m·‖unit‖ > max_speed without forming the product; ‖unit‖ ∈ [1, √2] except for a zero row
    over = (m > 0) & (m > max_speed / np.where(norm_unit > 0, norm_unit, 1.0))
    u[over] = unit[over] * (max_speed / norm_unit[over])[:, None]
    return u, bad


def retreat_command(x: NDArray, z_h: NDArray, d_s_h: float, speed: float,
                    fallback: NDArray) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(u, retreating) of the failsafe phase: robot i with a finite measured distance
    ‖x_i − z_h,i‖ < d_s_h (the law's robust robot–human distance, the d_s,robust of (10))
    gets u_i = speed · (x_i − z_h,i)/‖x_i − z_h,i‖, straight away from the human as it
    measures it; every other robot 0 (brake and hold).  A robot exactly on the human's
    measurement leaves along `fallback` (N, 2), e.g. its formation offset."""
    x, z_h = np.asarray(x, float), np.asarray(z_h, float)
    away = x - z_h
    dist = np.linalg.norm(away, axis=1)
    retreating = np.isfinite(dist) & (dist < d_s_h)
    fb = np.asarray(fallback, float)
    fb_norm = np.linalg.norm(fb, axis=1)
    direction = np.where((dist > 0)[:, None], away / np.where(dist > 0, dist, 1.0)[:, None],
                         np.where((fb_norm > 0)[:, None], fb / np.where(fb_norm > 0, fb_norm, 1.0)[:, None],
                                  [1.0, 0.0]))
    u = np.where(retreating[:, None], speed * direction, 0.0)
    return u, retreating


def altitude_command(z_h: float, altitude: NDArray, gain: float, vz_max: float) -> NDArray[np.float64]:
    """Down velocity (m/s, NED) holding each vehicle at z_h metres above home: −k(z_h − h),
    clipped to ±vz_max; a non-finite altitude gives 0 (no vertical command from bad data)."""
    h = np.asarray(altitude, float)
    vz = np.clip(-gain * (z_h - h), -vz_max, vz_max)
    # judged on the altitude, not on vz: the clip makes an infinite altitude's command finite (±vz_max)
    return np.where(np.isfinite(h) & np.isfinite(vz), vz, 0.0)


@dataclass
class Check:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"  [{'ok' if self.ok else 'FAIL'}] {self.name}: {self.detail}"


@dataclass
class PreflightReport:
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def text(self) -> str:
        return "\n".join(c.line() for c in self.checks)

    def failures(self) -> list[str]:
        return [c.name for c in self.checks if not c.ok]


def _pairwise(x: NDArray) -> NDArray:
    diff = x[:, None, :] - x[None, :, :]
    d = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    np.fill_diagonal(d, np.inf)
    return d


def _connected(x: NDArray, R_s: float) -> bool:
    from scipy.sparse.csgraph import connected_components

    return connected_components(_pairwise(x) <= R_s, directed=False)[0] == 1


def leader_speed_check(leader: HumanPath, speed_limit: Optional[float]) -> Check:
    """The leader path's fastest segment against the flight's speed limit: followers limited
    to u_max cannot keep a formation around a leader moving faster (the goals x_h + d_i of
    (6) move at the leader's speed), and a jump of metres in one sample is a broken file,
    not a walk.  No limit: the check reports the speed and passes."""
    t, p = np.asarray(leader.times, float), np.asarray(leader.points, float)
    if len(t) < 2:
        return Check("leader path no faster than the speed limit", True, "a single point: the leader stands")
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    speed = step / np.diff(t)
    k = int(np.argmax(speed))
    limit = math.inf if speed_limit is None else float(speed_limit)
    detail = (f"fastest segment {step[k]:.3g} m in {t[k + 1] - t[k]:.3g} s from t = {t[k]:.3g} s "
              f"({speed[k]:.3g} m/s), speed limit u_max = {limit:g} m/s")
    return Check("leader path no faster than the speed limit (followers keep up, (6))", bool(speed[k] <= limit),
                 detail)


def preflight_checks(scenario: Scenario, law: str, x_start: NDArray, leader: Optional[HumanPath],
                     qp_filter: Optional[object] = None) -> PreflightReport:
    """Before arming: the certification's assumption and consistency checks on the
    scenario's numbers for `law` (`analysis.certify.checks.check_scenario`: Assumptions
    1–4, Problem 1's conditions, goals and barriers along the path), the vehicle's
    (`analysis.certify.vehicle_checks`: the scenario models a PX4 vehicle, the own filter
    predicts with that model, the lag-aware Assumptions 3′–4′), then the same
    questions on what was measured: the vehicles' world start positions x_start (N, 2),
    the leader path flown (None: a vehicle leader, watched in flight), and, for a QP law,
    whether the robust QP is feasible at the start."""
    from analysis.certify.checks import check_scenario
    from analysis.certify.vehicle_checks import vehicle_checks

    rep = PreflightReport()
    # with the human estimator's e_x the law's own domain at every goal is checked too
    e_x = scenario.human_error().e_x if law in ("robust", "robust+qp") else None
    for c in check_scenario(scenario, law, e_x=e_x) + vehicle_checks(scenario, law, flight=True):
        rep.checks.append(Check(f"scenario: {c.name} ({c.reference})", c.passed,
                                f"{c.lhs:.6g} {c.relation} {c.rhs:.6g}" + (f" — {c.detail}" if c.detail else "")))
    x0 = np.asarray(scenario.get("workspace.x0"), float)
    R0 = scenario.get("workspace.R0")
    p = scenario.law_params(law)
    r = np.linalg.norm(x_start - x0, axis=1)
    rep.checks.append(Check("measured: vehicles start inside the law's disc (Assumption 2, (2))",
                            bool(np.all(r < p.R)), f"max ‖x_i − x0‖ = {r.max():.3f} m (vehicle {int(r.argmax())}), "
                            f"R used by the law = {p.R:.3f} m"))
    dmin = float(_pairwise(x_start).min()) if len(x_start) > 1 else float("inf")
    rep.checks.append(Check("measured: start separation > d_s of the law (domain of (8))", dmin > p.d_s,
                            f"min ‖x_i − x_j‖ = {dmin:.3f} m, d_s used = {p.d_s:.3f} m"))
    rep.checks.append(Check("measured: sensing graph connected (Assumption 2)", _connected(x_start, p.R_s),
                            f"edges ‖x_i − x_j‖ ≤ R_s = {p.R_s} m"))
    if leader is not None:
        off = scenario.offsets
        goals = leader.points[:, None, :] + off[None, :, :]
        rg = float(np.linalg.norm(goals - x0, axis=-1).max())
        rh = float(np.linalg.norm(leader.points - x0, axis=1).max())
        rep.checks.append(Check("leader path inside W_c (Assumption 2)", rh < R0,
                                f"max ‖x_h − x0‖ = {rh:.3f} m, R0 = {R0} m"))
        rep.checks.append(Check("goals x_h + d_i along the leader path inside the law's disc ((2), (6))", rg < p.R,
                                f"max ‖x_h + d_i − x0‖ = {rg:.3f} m, R used = {p.R:.3f} m"))
        rep.checks.append(leader_speed_check(leader, scenario.speed_limit))
        dstart = float(np.linalg.norm(x_start - leader.points[0], axis=1).min())
        rep.checks.append(Check("measured: vehicles start clear of the leader (domain of (10))", dstart > p.d_s_h,
                                f"min ‖x_i − x_h(0)‖ = {dstart:.3f} m, d_s_h used = {p.d_s_h:.3f} m"))
        check = getattr(qp_filter, "check_feasible", None)
        if check is not None:
            n = len(x_start)
            xh = np.broadcast_to(leader.points[0], (n, 2))
            fr = check(x_start, xh, np.zeros((n, 2)))
            rep.checks.append(Check("robust QP feasible at the measured start", bool(fr.feasible), str(fr)))
    return rep
