"""Scenarios: TOML files validated on load, and the presets in ``scenarios/``.

A scenario fixes everything a run needs: the workspace W_c (R0, x0, r_a), the barrier
radii (d_s, R_z, R_s, δ and the robust d_s_robust of Assumption 3), the robots (initial
positions and formation offsets d_i), the human's path, the noise of Assumption 1, the
time step and duration, the law, the estimators and the seed.  `SCHEMA` below is the
documented schema (``formsafe scenarios --schema`` prints it).  Every value is checked
on load; a bad one raises `ScenarioError` naming the file, the key, the value and the
rule.  Nothing is corrected silently.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from estimation.config import ACCEL_LIMIT, DEFAULT_ACCEL_MAX
from safety import BarrierParams, rho1_from_sigma, robust_params

from .inputfile import CSV_BYTES, TOML_BYTES, UnreadableInput, csv_rows, decode_text, parse_toml, read_bytes

if TYPE_CHECKING:
    from estimation.vehicle import VehicleModel

PRESET_DIR = Path(__file__).resolve().parent.parent / "scenarios"
LAWS = ("nominal", "robust", "robust+qp", "qp")


def split_laws(values: Sequence[str]) -> list[str]:
    """The laws of a --laws option as given: separate words, commas, or both (``nominal robust``,
    ``nominal,robust``, ``"nominal, robust"``); `compare` and `campaign` read it the same way."""
    return [law for v in values for law in re.split(r"[,\s]+", v) if law]
OWN_ESTIMATORS = ("kalman", "kalman-q", "measurement", "truth")
HUMAN_ESTIMATORS = ("active-passive", "lowpass", "set-membership", "measurement", "truth")


class ScenarioError(ValueError):
    """A scenario value breaks a rule: names the file, the key, the value and the rule."""

    def __init__(self, source: str, key: str, value: Any, rule: str):
        if isinstance(value, (np.ndarray, np.generic)):  # shown as the number, not np.float64(3.0)
            value = value.tolist()
        self.source, self.key, self.value, self.rule = source, key, value, rule
        shown = repr(value)
        what = key if value is None else f"{key} = {_short(shown)}"
        super().__init__(f"{_short(source)}: {what}: {rule}")


def _short(text: str, limit: int = 120) -> str:
    """A 100 000-character value is named, not printed."""
    return text if len(text) <= limit else f"{text[:60]}… ({len(text)} characters)"


# --- schema -----------------------------------------------------------------
# Each entry: key -> (type, required, default, rule text, check or None).
Check = Optional[Callable[[Any], bool]]


def _in(lo: float, hi: float, open_lo: bool = False, open_hi: bool = False) -> Callable[[Any], bool]:
    """A check that a number lies in its documented range (refused outside it, never clipped)."""
    def ok(v: float) -> bool:
        return (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
    return ok


COORD = 1e7  # [m] |x|, |y| of any position: far beyond a field, still exact in doubles at mm
LENGTH = 1e5  # [m] radii and distances


def _point(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                         and math.isfinite(c) and abs(c) <= COORD for c in v)


def _points(v: Any) -> bool:
    return isinstance(v, list) and 1 <= len(v) <= 10_000 and all(_point(p) for p in v)


def _text(limit: int) -> Callable[[Any], bool]:
    return lambda v: len(v) <= limit


SCHEMA: dict[str, tuple[Any, bool, Any, str, Check]] = {
    "name": (str, True, None, "scenario name, at most 200 characters", _text(200)),
    "description": (str, False, "", "free text, at most 2000 characters", _text(2000)),
    "seed": (int, False, 0, "seed of the run's numpy Generator, 0 ≤ seed < 2⁶³", _in(0, 2**63, open_hi=True)),
    "dt": (float, True, None, "measurement and estimation period [s], 1e-4 ≤ dt ≤ 10", _in(1e-4, 10.0)),
    "duration": (float, True, None, "simulated time [s], 0 < duration ≤ 1e5 (and ≤ 1e7 steps of dt)",
                 _in(0.0, 1e5, open_lo=True)),
    "law": (str, False, "robust", f"one of {', '.join(LAWS)}", lambda v: v in LAWS),
    "workspace.R0": (float, True, None, "radius of W_c [m], 0 < R0 ≤ 1e5", _in(0.0, LENGTH, open_lo=True)),
    "workspace.x0": (list, True, None, f"centre of W_c [x, y] in metres, |x|, |y| ≤ {COORD:g}", _point),
    "workspace.r_a": (float, True, None, "robot footprint radius [m], 0 < r_a ≤ 1e3", _in(0.0, 1e3, open_lo=True)),
    "barrier.d_s": (float, True, None, "safety distance of Problem 1 [m], > 2 r_a, ≤ 1e4", _in(0.0, 1e4, open_lo=True)),
    "barrier.d_s_robust": (float, False, None, "robust safety distance of (27) [m], ≤ 1e4; default d_s + 2ρ₁ "
                           "(Assumption 3; + 2ρ_track with lag_margins)", _in(0.0, 1e4, open_lo=True)),
    "barrier.d_s_human": (float, False, None, "safety distance to the human [m], ≤ 1e4; default d_s",
                          _in(0.0, 1e4, open_lo=True)),
    "barrier.lag_margins": (bool, False, False, "true: the robust law's default d_s_robust and R_robust also cover the "
                            "vehicle's tracking margin ρ_track (Assumptions 3′–4′; [vehicle] model = \"lag\")", None),
    "barrier.human_margin": (str, False, "paper", "the robust law's robot–human distance: \"paper\" = d_s_h + "
                             "(d_s_robust − d_s) (Theorem 4 (iii)'s \"similar arguments\", sound only if e_x ≤ ρ₁), "
                             "\"estimator\" = d_s_h + ρ₁ + e_x + ρ_track with the human estimator's bound e_x "
                             "(per step for set-membership)", lambda v: v in ("paper", "estimator")),
    "barrier.R_z": (float, True, None, "radius of full collision avoidance [m], 0 < R_z < R_s",
                    _in(0.0, LENGTH, open_lo=True)),
    "barrier.R_s": (float, True, None, "sensing radius [m], R_z < R_s ≤ 1e5", _in(0.0, LENGTH, open_lo=True)),
    "barrier.delta": (float, True, None, "exponent δ of (13), 1 ≤ δ ≤ 1000", _in(1.0, 1000.0)),
    "robots.initial": (list, True, None, "initial positions [[x, y], ...] (1 to 10 000 robots)", _points),
    "robots.offsets": (list, True, None, "formation offsets d_i [[dx, dy], ...], one per robot", _points),
    "control.gain": (float, False, 1.0, "gain k on the gradient: u_i = v_h − k∇V_i; 1 is the paper's (15)/(27), "
                     "0 < k ≤ 1e4", _in(0.0, 1e4, open_lo=True)),
    "control.wander_compensation": (bool, False, False, "true: each command also carries the own-position filter's "
                                    "estimate ŵ of the vehicle's wander (sent u + ŵ, so the vehicle moves at ≈ u; "
                                    "the vehicle-model filter only)", None),
    "control.predict": (bool, False, False, "true: the law (27) and the QP filter act on the position the vehicle "
                        "filter predicts for when the command takes effect (t + θ, the model's dead time: a Smith "
                        "predictor), and ρ_track covers the modes' overshoot only (the vehicle-model filter only)",
                        None),
    "robots.max_speed": (float, False, None, "optional speed limit [m/s], 0 < v ≤ 1e3 (off by default, as in the "
                         "paper)", _in(0.0, 1e3, open_lo=True)),
    "human.start": (list, True, None, "the human's start [x, y]", _point),
    "human.waypoints": (list, False, None, "task locations: [{position=[x,y], speed=m/s, wait=s}, ...]", None),
    "human.trajectory": (str, False, None, "CSV file of t,x,y (relative to the scenario file)", None),
    "human.accel_max": (float, False, DEFAULT_ACCEL_MAX, "bound on the change of the human's velocity over one "
                        "sample, ‖v_h(t) − v_h(s)‖ ≤ accel_max·dt for |t − s| ≤ dt [m/s²], "
                        f"0 < a ≤ {ACCEL_LIMIT:g}; used by the set-membership estimator, whose run refuses a path "
                        "that needs more (a corner's jump/dt)", _in(0.0, ACCEL_LIMIT, open_lo=True)),
    "noise.sigma_x2": (float, True, None, "variance σ_x² of the own-position noise [m²], 0 ≤ σ² ≤ 1e4", _in(0.0, 1e4)),
    "noise.sigma_y2": (float, True, None, "variance σ_y² of the own-position noise [m²], 0 ≤ σ² ≤ 1e4", _in(0.0, 1e4)),
    "noise.delta_p": (float, False, 0.0, "half-width Δ_p of the uniform human-position uncertainty [m]: 0, or "
                      "1e-6 ≤ Δ_p ≤ 1e3", lambda v: v == 0 or 1e-6 <= v <= 1e3),
    "noise.delta_v": (float, False, 0.0, "half-width Δ_v of the uniform human-velocity uncertainty [m/s]: 0, or "
                      "1e-6 ≤ Δ_v ≤ 1e2", lambda v: v == 0 or 1e-6 <= v <= 1e2),
    "noise.dropout": (float, False, 0.0, "probability that a sample (own position, human position, human "
                      "velocity) is lost, in [0, 1)", _in(0.0, 1.0, open_hi=True)),
    "estimation.own": (str, False, "measurement", f"own-position estimator: one of {', '.join(OWN_ESTIMATORS)}",
                       lambda v: v in OWN_ESTIMATORS),
    "estimation.human": (str, False, "measurement", f"human estimator: one of {', '.join(HUMAN_ESTIMATORS)}",
                         lambda v: v in HUMAN_ESTIMATORS),
    "integration.kappa": (float, False, 0.25, "largest fraction of the distance to the nearest barrier a substep "
                          "may cover, in (0, 1)", _in(0.0, 1.0, open_lo=True, open_hi=True)),
    "integration.min_substep": (float, False, 1e-6, "smallest substep [s] before the run stops as stiff, "
                                "dt/1e7 ≤ h ≤ dt", _in(1e-12, 10.0)),
}
MAX_STEPS = 10_000_000
SUBSTEPS_PER_SAMPLE = 1e7  # integration.min_substep ≥ dt/1e7 (the default 1e-6 s holds for every dt ≤ 10 s)
# Tables whose contents other modules validate (estimator and QP options).
OPEN_TABLES = ("estimation.kalman", "estimation.active_passive", "estimation.lowpass", "qp", "flight", "vehicle",
               "monitor")
def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


HUMAN_SPEED = 100.0  # [m/s] fastest human (a waypoint's speed, a trajectory's rows): far beyond a runner

WAYPOINT_KEYS = {"position": _point, "speed": lambda v: _number(v) and 0 < v <= HUMAN_SPEED,
                 "wait": lambda v: _number(v) and 0 <= v <= 1e5}


def schema_text() -> str:
    """The schema as readable text (for ``formsafe scenarios --schema``)."""
    lines = ["key                         type   required  default    meaning"]
    for key, (typ, req, default, rule, _) in SCHEMA.items():
        lines.append(f"{key:<27} {typ.__name__:<6} {'yes' if req else 'no':<9} {str(default):<10} {rule}")
    lines.append("tables passed to their modules: " + ", ".join(f"[{t}]" for t in OPEN_TABLES))
    lines.append(vehicle_schema_text())
    from .flight_options import schema_lines

    lines += schema_lines() + TABLE_DOCS
    from .monitor import MONITOR_DEFAULTS, MONITOR_RULES

    lines.append("[monitor] (the runtime safety monitor's deadlock detection):")
    lines += [f"  {k:<20} default {v:<6g} {MONITOR_RULES[k]}" for k, v in MONITOR_DEFAULTS.items()]
    lines.append("human: give waypoints or trajectory (not both); waypoint keys: position (required), "
                 "speed (m/s, default 0.5), wait (s, default 0)")
    return "\n".join(lines)


# The tables other modules validate (at load): key, default, unit and rule, as the modules state them.
TABLE_DOCS = [
    "[qp] (safety.qp_filter.QPFilter; laws robust+qp and qp):",
    "  mode                 default centralized  centralized | decentralized",
    "  backend              default (mode's)     osqp | exact (decentralized only) | cvxpy",
    "  gamma                default 1.0          class-K gain [1/s], > 0; gamma_boundary, gamma_robot, gamma_human per family",
    "  class_k_power        default 1.0          p in α(h) = γ·sign(h)|h|^p, > 0",
    "  speed_limit          default robots.max_speed  u_max [m/s], > 0",
    "  e_v                  default √2·Δ_v       radius of the human-velocity ball [m/s], ≥ 0",
    "  e_x                  default 0            extra human-position uncertainty [m], ≥ 0",
    "  fallback             default slack        slack | brake; slack_weight default 1e4, > 0",
    "  skin, feas_tol, active_tol                Verlet skin [m] (R_s/4), accepted violation, activity margin [m/s]",
    "  cvxpy_solver         default CLARABEL     the reference backend's solver",
    "  nominal_gain         default 1.0          the qp law's goal-tracking gain k [1/s], 0 < k ≤ 1e4",
    "[estimation.kalman] (estimation.config.KalmanConfig; own = kalman | kalman-q):",
    "  Q                    default [0.01, 0.01] white process-noise intensity [m²/s] of kalman-q (2×2 or a pair), PSD",
    "  margin               default paper        paper (ρ₁ = 3·sqrt(σ_x² + σ_y²)) | filter (ρ₁(t) from Σ(t))",
    "  margin_probability   default 0.9973       probability of ρ₁(t), in (0, 1)",
    "  prediction           default vehicle      vehicle (the [vehicle] model's filter) | command ((26) as printed)",
    "[estimation.active_passive] (estimation.config.ActivePassiveConfig; human = active-passive), Section V's gains:",
    "  a = 1 (≠ 0), k0 = 1 (k0 ≥ a), alpha_p = 20, alpha_v = 30, gamma_p = 20, gamma_v = 30, omega_p = 0.0045,",
    "  omega_v = 0.0033, beta = 0.001 (≥ 0), mu = 1.5, Gamma_p = 5, Gamma_v = 8 (> 0); each within ±1e4; delta_hat_max_p [m],",
    "  delta_hat_max_v [m/s] (default Δ_p, Δ_v); R_s [m] (default barrier.R_s); R_k [m], 0 ≤ R_k < R_s",
    "[estimation.lowpass] (estimation.config.LowPassConfig; human = lowpass):",
    "  tau_p = 0.2, tau_v = 0.2 [s], > 0; predict_with_velocity = true",
]


def vehicle_schema_text() -> str:
    """The [vehicle] keys (estimation.vehicle.VehicleModel) with unit and valid range."""
    from estimation.vehicle import RANGES, UNITS

    lines = ['[vehicle] (default model = "integrator", the paper\'s (1)); model = "lag" needs gain, delay, tau_fast;',
             '  file = "x.toml" takes the [vehicle] table of that file (formsafe identify\'s vehicle.toml),',
             "  keys given beside it override it; each value a number or an [x, y] pair (east, north):"]
    for key, (lo, hi, closed) in RANGES.items():
        lines.append(f"  {key:<20} [{UNITS[key]}] {'≥' if closed else '>'} {lo:g}, ≤ {hi:g}")
    lines.append("  source               free text: where the numbers come from")
    return "\n".join(lines)


# --- human path ---------------------------------------------------------------
@dataclass(frozen=True)
class HumanPath:
    """Piecewise-linear path of the human: knots (t_k, p_k); velocity is constant between knots."""

    times: NDArray[np.float64]
    points: NDArray[np.float64]
    tasks: NDArray[np.float64]  # task locations (waypoints), for plots

    def state(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x_h(t), v_h(t)); before the first knot and after the last the human stands still."""
        ts, ps = self.times, self.points
        if t <= ts[0]:
            return ps[0].copy(), np.zeros(2)
        if t >= ts[-1]:
            return ps[-1].copy(), np.zeros(2)
        k = int(np.searchsorted(ts, t, side="right")) - 1
        span = ts[k + 1] - ts[k]
        v = (ps[k + 1] - ps[k]) / span
        return ps[k] + v * (t - ts[k]), v

    def knot_times_after(self, t0: float, t1: float) -> NDArray[np.float64]:
        """Knot times in (t0, t1): where v_h jumps."""
        return self.times[(self.times > t0) & (self.times < t1)]


def _path_from_waypoints(start, waypoints, where: str) -> HumanPath:
    times, points, tasks = [0.0], [np.asarray(start, float)], []
    for k, wp in enumerate(waypoints):
        key = f"human.waypoints[{k}]"
        if not isinstance(wp, dict):
            raise ScenarioError(where, key, wp, "a waypoint is a table {position=[x,y], speed=..., wait=...}")
        for name in wp:
            if name not in WAYPOINT_KEYS:
                raise ScenarioError(where, f"{key}.{name}", wp[name], "unknown waypoint key (position, speed, wait)")
        if "position" not in wp:
            raise ScenarioError(where, f"{key}.position", None, "missing: every waypoint needs a position")
        for name, ok in WAYPOINT_KEYS.items():
            if name in wp and not ok(wp[name]):
                raise ScenarioError(where, f"{key}.{name}", wp[name], "position [x, y]; 0 < speed ≤ 100 m/s; "
                                                                      "0 ≤ wait ≤ 1e5 s")
        p = np.asarray(wp["position"], float)
        dist = float(np.linalg.norm(p - points[-1]))
        times.append(times[-1] + dist / float(wp.get("speed", 0.5)))
        points.append(p)
        tasks.append(p)
        if wp.get("wait", 0) > 0:
            times.append(times[-1] + float(wp["wait"]))
            points.append(p)
    t, pts = np.asarray(times), np.asarray(points)
    keep = np.concatenate([[True], np.diff(t) > 0])  # a zero-length leg adds no knot
    return HumanPath(t[keep], pts[keep], np.asarray(tasks).reshape(-1, 2))


def load_trajectory_csv(path: Path, where: str) -> HumanPath:
    """A t,x,y CSV (header optional): times strictly increasing, every value finite, ≥ 2 rows,
    the human at most HUMAN_SPEED between two rows."""
    text = _read_text(path, where, "human.trajectory", CSV_BYTES)
    rows = []
    try:
        records = csv_rows(text, path)
    except UnreadableInput as exc:
        raise ScenarioError(str(path), "human.trajectory", None, exc.reason) from None
    for lineno, row in enumerate(records, start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            vals = [float(c) for c in row]
        except ValueError:
            if lineno == 1:
                continue  # header
            raise ScenarioError(str(path), f"line {lineno}", ",".join(row), "expected three numbers t,x,y")
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise ScenarioError(str(path), f"line {lineno}", ",".join(row), "expected three finite numbers t,x,y")
        if abs(vals[0]) > 1e6 or max(abs(vals[1]), abs(vals[2])) > COORD:
            raise ScenarioError(str(path), f"line {lineno}", ",".join(row),
                                f"|t| ≤ 1e6 s and |x|, |y| ≤ {COORD:g} m")
        rows.append(vals)
    arr = np.asarray(rows, float).reshape(-1, 3)
    if len(arr) < 2:
        raise ScenarioError(str(path), "rows", len(arr), "a trajectory needs at least two rows")
    if np.any(np.diff(arr[:, 0]) <= 0):
        k = int(np.flatnonzero(np.diff(arr[:, 0]) <= 0)[0])
        raise ScenarioError(str(path), f"row {k + 2}", arr[k + 1, 0], "times must increase strictly")
    with np.errstate(over="ignore"):  # rows 5e-324 s apart: an infinite speed, refused below
        speed = np.linalg.norm(np.diff(arr[:, 1:], axis=0), axis=1) / np.diff(arr[:, 0])
    if np.any(speed > HUMAN_SPEED):  # rows 1e-300 s apart: a jump, not a walk
        k = int(np.flatnonzero(speed > HUMAN_SPEED)[0])
        raise ScenarioError(str(path), f"rows {k + 1}–{k + 2}", arr[k:k + 2].tolist(),
                            f"the human would move at {speed[k]:.4g} m/s between them (at most {HUMAN_SPEED:g} m/s)")
    return HumanPath(arr[:, 0] - arr[0, 0], arr[:, 1:], arr[[0, -1], 1:])


# Values derived from a scenario's numbers (a Riccati iteration), by its digest.
_DERIVED: dict[tuple, Any] = {}


# --- the scenario ----------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """A validated scenario.  `data` is the full table (defaults filled in); `source` its file;
    `files` every file it was read from (itself, its trajectory, its vehicle file): a
    command's inputs, which its --overwrite never deletes."""

    data: dict
    source: str
    human_path: HumanPath
    files: tuple[str, ...] = ()

    def get(self, key: str) -> Any:
        node: Any = self.data
        for part in key.split("."):
            node = node[part]
        return node

    # convenient, named views
    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def n_robots(self) -> int:
        return len(self.data["robots"]["initial"])

    @property
    def initial_positions(self) -> NDArray[np.float64]:
        return np.asarray(self.data["robots"]["initial"], float)

    @property
    def offsets(self) -> NDArray[np.float64]:
        return np.asarray(self.data["robots"]["offsets"], float)

    @property
    def R(self) -> float:
        """R = R0 − r_a of (2)."""
        return self.get("workspace.R0") - self.get("workspace.r_a")

    @property
    def rho1(self) -> float:
        """ρ₁ of Assumptions 3–4: 3·sqrt(σ_x² + σ_y²) (Lemma 3), or — with the vehicle-model
        filter and ``[estimation.kalman] margin = "filter"`` — the radius at the filter's
        margin_probability of its steady-state position covariance (`rho1_source` says which)."""
        steady = self._vehicle_filter_rho1()
        if steady is not None:
            return steady[0]
        return rho1_from_sigma(self.get("noise.sigma_x2"), self.get("noise.sigma_y2"))

    def rho1_source(self) -> tuple[str, bool]:
        """(where ρ₁ comes from, whether the law uses a time-varying ρ₁(t) at run time)."""
        steady = self._vehicle_filter_rho1()
        if steady is not None:
            return steady[1], True
        kal = (self.data.get("estimation") or {}).get("kalman") or {}
        tv = self.get("estimation.own") in ("kalman", "kalman-q") and kal.get("margin") == "filter"
        return "3·sqrt(σ_x² + σ_y²) from Σ_ε (Assumption 3, Lemma 3)", tv

    def _vehicle_filter_rho1(self) -> Optional[tuple[float, str]]:
        """(ρ₁, source) from the vehicle filter's steady state, or None when that filter or the
        "filter" margin is not in use (computed once per scenario: a Riccati iteration)."""
        from .estimators import kalman_config, uses_vehicle_filter

        own = self.get("estimation.own")
        if own not in ("kalman", "kalman-q") or not uses_vehicle_filter(self.vehicle):
            return None
        cfg = kalman_config(self.data, own)
        if cfg.margin != "filter" or cfg.prediction != "vehicle":
            return None
        key = (self.digest(), "rho1")
        if key not in _DERIVED:
            from estimation.margins import rho_for_probability

            from .estimators import own_estimator

            cov = own_estimator(own, self.data, 1, float(self.get("dt"))).steady_covariance()
            rho = float(rho_for_probability(cov, cfg.margin_probability))
            sd = np.sqrt(np.diag(cov))
            _DERIVED[key] = (rho, f"vehicle filter's steady-state σ = [{sd[0]:.3f}, {sd[1]:.3f}] m (reported-position "
                                  f"error σ_b and Σ_ε) at P = {cfg.margin_probability:g} in 2-D")
        return _DERIVED[key]

    def human_error(self, kind: Optional[str] = None):
        """e_x, e_v of the human estimator (`analysis.budget.human_error_bounds`)."""
        from .budget import human_error_bounds

        return human_error_bounds(self, kind)

    def nominal_params(self) -> BarrierParams:
        """Parameters of the nominal law (15): R = R0 − r_a, d_s."""
        b = self.data["barrier"]
        return BarrierParams(R=self.R, x0=tuple(self.get("workspace.x0")), d_s=b["d_s"], R_z=b["R_z"],
                             R_s=b["R_s"], delta=b["delta"], d_s_human=b.get("d_s_human"))

    def robust_params(self, rho1: Optional[float] = None, e_x: Optional[float] = None) -> BarrierParams:
        """Parameters of the robust law (27): R_robust = R − ρ₁ (− ρ_track), d_s_robust
        (Assumptions 3–4; with barrier.lag_margins, 3′–4′ with the tracking margin), and with
        barrier.human_margin = "estimator" the robot–human d_s_h + ρ₁ + e_x + ρ_track.  rho1, e_x:
        run-time values (ρ₁(t), e_x(t)) instead of the scenario's design values."""
        b = self.data["barrier"]
        rho_track = self.tracking_margin().rho if b.get("lag_margins") else 0.0
        if e_x is None and b.get("human_margin") == "estimator":
            e_x = self.human_error().e_x
        return robust_params(self.nominal_params(), self.rho1 if rho1 is None else rho1, b["d_s"],
                             b.get("d_s_robust"), rho_track, e_x if b.get("human_margin") == "estimator" else None)

    @property
    def speed_limit(self) -> Optional[float]:
        """The horizontal command limit: the smaller of robots.max_speed and vehicle.max_speed."""
        limits = [v for v in (self.get("robots.max_speed"), self.vehicle.max_speed) if v is not None]
        return min(limits) if limits else None

    def tracking_margin(self):
        """ρ_track of the scenario's vehicle at its speed limit (`estimation.vehicle.tracking_margin`)."""
        from estimation.vehicle import tracking_margin

        return tracking_margin(self.vehicle, self.speed_limit, float(self.get("dt")),
                               predicted=bool(self.get("control.predict")) and not self.vehicle.is_integrator)

    def law_params(self, law: str) -> BarrierParams:
        return self.nominal_params() if law == "nominal" else self.robust_params()

    @functools.cached_property
    def vehicle(self) -> "VehicleModel":
        """The vehicle model of the [vehicle] table (the paper's integrator when absent).  Built
        once per scenario (a frozen VehicleModel of a validated table no one changes): the robust
        law's margins ask for it at every step, and building it costs ≈ 0.3 ms."""
        from estimation.vehicle import VehicleModel

        return VehicleModel.from_dict(self.data.get("vehicle") or {})

    @property
    def sigma_eps(self) -> NDArray[np.float64]:
        return np.diag([self.get("noise.sigma_x2"), self.get("noise.sigma_y2")])

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the scenario (recorded with every result)."""
        return hashlib.sha256(json.dumps(self.data, sort_keys=True, default=str).encode()).hexdigest()

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        """A new scenario with dotted keys replaced, validated again (unknown keys refused).
        An error in a replaced key names it as ``--set KEY=VALUE``, not the file."""
        data = copy.deepcopy(self.data)
        for key, value in overrides.items():
            _set_dotted(data, key, value, f"--set {key}={_toml_value(value)}")
        try:
            new = validate(data, self.source, self._base_dir())
            return dataclasses.replace(new, files=tuple(dict.fromkeys(self.files + new.files)))
        except ScenarioError as err:
            keys = err.key.split(", ")
            hit = next((k for k in overrides if k in keys or any(e.startswith(k + ".") or k.startswith(e + ".")
                                                                 for e in keys)), None)
            if hit is None:
                raise
            raise ScenarioError(f"--set {hit}={_toml_value(overrides[hit])}", err.key, err.value, err.rule) from None

    def _base_dir(self) -> Path:
        p = Path(self.source)
        return p.parent if p.suffix == ".toml" else PRESET_DIR


def unknown_key_rule(key: str) -> str:
    """The rule an unknown key breaks, with the closest keys of the schema (issue 22)."""
    import difflib

    close = difflib.get_close_matches(key, list(SCHEMA), n=2, cutoff=0.6)
    hint = f"did you mean {' or '.join(close)}? " if close else ""
    return f"unknown key ({hint}see `formsafe scenarios --schema`)"


def _set_dotted(data: dict, key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    table = ".".join(parts[:-1])
    if key not in SCHEMA and not any(table == t or table.startswith(t + ".") for t in OPEN_TABLES):
        raise ScenarioError(source, key, value, unknown_key_rule(key))
    node = data
    for k, part in enumerate(parts[:-1]):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"--set {key}={_toml_value(value)}", key, value,
                                f"{'.'.join(parts[:k + 1])} is a value ({node!r}), not a table")
    node[parts[-1]] = value


def _toml_value(v: Any) -> str:
    return json.dumps(v, ensure_ascii=False) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def parse_set(items: list[str], source: str = "--set") -> dict[str, Any]:
    """Parse ``key=value`` pairs; the value is read as a TOML value (a bare word is a string)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(source, item, None, "expected key=value")
        key, raw = item.split("=", 1)
        try:
            out[key.strip()] = parse_toml(f"v = {raw}", f"{source} {item}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = raw
        except UnreadableInput as exc:
            raise ScenarioError(source, key.strip(), None, exc.reason) from None
    return out


# --- validation -------------------------------------------------------------------
def _flatten(data: dict, prefix: str = "") -> dict[str, Any]:
    flat = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and key not in OPEN_TABLES and not any(key.startswith(t + ".") for t in OPEN_TABLES):
            flat.update(_flatten(v, key + "."))
        else:
            flat[key] = v
    return flat


def _coerce(typ: type, value: Any, source: str, key: str, rule: str) -> Any:
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if typ is float and isinstance(value, float) and not math.isfinite(value):
        raise ScenarioError(source, key, value, "must be finite")
    if not isinstance(value, typ) or (typ in (int, float) and isinstance(value, bool)):
        raise ScenarioError(source, key, value, f"expected {typ.__name__}: {rule}")
    return value


def validate(raw: dict, source: str, base_dir: Path) -> Scenario:
    """Check every key of a scenario table; fill defaults; return a `Scenario`."""
    flat = _flatten(raw)
    for key in flat:
        if key not in SCHEMA and key not in OPEN_TABLES:
            raise ScenarioError(source, key, flat[key], unknown_key_rule(key))
    data: dict = {}
    for key, (typ, required, default, rule, check) in SCHEMA.items():
        if flat.get(key) is None:
            if required:
                raise ScenarioError(source, key, None, f"missing: {rule}")
            value = default
        else:
            value = _coerce(typ, flat[key], source, key, rule)
            if check is not None and not check(value):
                raise ScenarioError(source, key, value, rule)
        _put(data, key, value)
    for table in OPEN_TABLES:
        if table in flat:
            if not isinstance(flat[table], dict):
                raise ScenarioError(source, table, flat[table], "expected a table")
            _put(data, table, copy.deepcopy(flat[table]))
    files = _named_files(data, source, base_dir)
    path = _check_rules(data, source, base_dir)
    _include_vehicle_file(data, source, base_dir)
    _check_estimation(data, source)
    scenario = Scenario(data=data, source=source, human_path=path, files=files)
    if data["estimation"]["human"] == "set-membership":
        _check_set_membership(scenario)
    _check_options(scenario)
    _check_law_params(scenario)
    _check_own_error_model(scenario)
    return scenario


def _check_own_error_model(scenario: "Scenario") -> None:
    """ρ₁ from the vehicle filter (margin = "filter") is only as honest as that filter's model of
    the reported position: an identified (lag) vehicle must state its reported-position error
    (position_error_std > 0 on both axes, as formsafe identify fits it), or the filter's Σ(t)
    would claim a certainty about the autopilot's estimate that nothing measured."""
    own = scenario.get("estimation.own")
    kal = (scenario.data.get("estimation") or {}).get("kalman") or {}
    if own not in ("kalman", "kalman-q") or kal.get("margin") != "filter" or scenario.vehicle.is_integrator:
        return
    sb = scenario.vehicle.axes().sigma_b
    if not np.all(sb > 0):
        raise ScenarioError(scenario.source, "vehicle.position_error_std", scenario.vehicle.position_error_std,
                            "must be > 0 on both axes when ρ₁ comes from the vehicle filter (estimation.kalman.margin "
                            "= \"filter\"): the reported position's own error, as formsafe identify fits it")


def _named_files(data: dict, source: str, base_dir: Path) -> tuple[str, ...]:
    """The scenario file and the files it names (trajectory, vehicle file), as paths."""
    out = [source] if source.endswith(".toml") else []
    trajectory = data.get("human", {}).get("trajectory")
    ref = (data.get("vehicle") or {}).get("file") if isinstance(data.get("vehicle"), dict) else None
    out += [str((base_dir / r).resolve()) for r in (trajectory, ref) if isinstance(r, str)]
    return tuple(out)


def _include_vehicle_file(data: dict, source: str, base_dir: Path) -> None:
    """``[vehicle] file = "x.toml"``: the [vehicle] table of that file (e.g. what formsafe
    identify wrote), with the other keys given here on top.  The merged table replaces
    the reference, so the scenario (and every log of it) carries the numbers themselves."""
    table = data.get("vehicle")
    if not isinstance(table, dict) or "file" not in table:
        return
    ref = table["file"]
    if not isinstance(ref, str):
        raise ScenarioError(source, "vehicle.file", ref, "a path to a TOML file with a [vehicle] table")
    path = (base_dir / ref).resolve()
    included = _parse_toml(_read_text(path, source, "vehicle.file"), path)
    if not isinstance(included.get("vehicle"), dict) or "file" in included["vehicle"]:
        raise ScenarioError(source, "vehicle.file", ref, f"{path} has no [vehicle] table (or includes another file)")
    data["vehicle"] = {**included["vehicle"], **{k: v for k, v in table.items() if k != "file"}}


def _read_text(path: Path, source: str, key: str, limit: int = TOML_BYTES) -> str:
    """A file the scenario names, through the bounded reader (analysis.inputfile)."""
    try:
        data = read_bytes(path, limit)
    except UnreadableInput as exc:
        if exc.reason == "file not found":
            raise ScenarioError(source, key, str(path), "file not found") from None
        raise ScenarioError(str(path), key, None, exc.reason) from None
    try:
        return decode_text(data, path)
    except UnreadableInput as exc:
        raise ScenarioError(str(path), key, None, exc.reason) from None


def _parse_toml(text: str, path: str | Path) -> dict:
    try:
        return parse_toml(text, path)
    except UnreadableInput as exc:
        raise ScenarioError(str(path), "TOML", None, exc.reason) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "TOML", None, f"not valid TOML: {exc}") from None


def _check_estimation(data: dict, source: str) -> None:
    from estimation import ConfigError
    from estimation.vehicle import VehicleModel

    from .estimators import check_estimation

    from .flight_options import FlightOptionError, options_from_table
    from .monitor import MonitorConfigError, monitor_options

    try:
        VehicleModel.from_dict(data.get("vehicle") or {})
        check_estimation(data)
        monitor_options(data.get("monitor"))
        options_from_table(data.get("flight"))
    except (ConfigError, MonitorConfigError, FlightOptionError) as err:
        raise ScenarioError(source, err.key, err.value, err.rule) from None


def _check_set_membership(scenario: "Scenario") -> None:
    """What the set-membership estimator needs: human.accel_max holds on the path, no qp.e_v."""
    from estimation import ConfigError

    from .estimators import check_set_membership

    try:
        check_set_membership(scenario.data, scenario.human_path, float(scenario.get("dt")))
    except ConfigError as err:
        raise ScenarioError(scenario.source, err.key, err.value, err.rule) from None


def _check_options(scenario: "Scenario") -> None:
    """Options that need another: wander compensation needs the vehicle-model filter."""
    if not scenario.get("control.wander_compensation"):
        return
    from .estimators import kalman_config, uses_vehicle_filter

    own = scenario.get("estimation.own")
    if own not in ("kalman", "kalman-q") or kalman_config(scenario.data, own).prediction != "vehicle" \
            or not uses_vehicle_filter(scenario.vehicle):
        raise ScenarioError(scenario.source, "control.wander_compensation", True,
                            "needs the vehicle-model filter: estimation.own = \"kalman\" (prediction \"vehicle\") and "
                            "a [vehicle] lag model or wander, whose filter estimates the wander it sends")


def _check_law_params(scenario: "Scenario") -> None:
    """The robust law's parameters exist (R_robust > 0, a finite tracking margin where the
    defaults need one) and the [qp] table builds a filter: refused at load, whatever the law."""
    from safety import ParameterError

    try:
        params = scenario.robust_params()
    except ParameterError as err:
        key = "barrier.lag_margins" if "rho_track" in str(err) else "noise.sigma_x2, noise.sigma_y2"
        why = scenario.tracking_margin().parts.get("reason") if "rho_track" in str(err) else None
        rule = (f"{err}: a lag vehicle's tracking margin needs a speed limit (robots.max_speed or vehicle.max_speed)"
                f" and a response that turns round ({why})" if "rho_track" in str(err)
                else f"the robust law (27) has no parameters: {err}")
        raise ScenarioError(scenario.source, key, scenario.data["barrier"].get("lag_margins") if "rho_track" in
                            str(err) else [scenario.get("noise.sigma_x2"), scenario.get("noise.sigma_y2")],
                            rule) from None
    if scenario.data.get("qp") is not None:
        from .stack import qp_filter_from

        try:
            qp_filter_from(scenario, params)
        except (ValueError, TypeError) as err:
            raise ScenarioError(scenario.source, "qp", scenario.data["qp"], str(err)) from None


def _put(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def _check_rules(d: dict, source: str, base_dir: Path) -> HumanPath:
    ws, b, rb = d["workspace"], d["barrier"], d["robots"]
    if not b["d_s"] > 2 * ws["r_a"]:
        raise ScenarioError(source, "barrier.d_s", b["d_s"], f"Problem 1 needs d_s > 2 r_a = {2 * ws['r_a']}")
    if not b["R_z"] < b["R_s"]:
        raise ScenarioError(source, "barrier.R_z", b["R_z"], f"the bump needs R_z < R_s = {b['R_s']}")
    if not ws["r_a"] < ws["R0"]:
        raise ScenarioError(source, "workspace.r_a", ws["r_a"], f"must be < R0 = {ws['R0']}")
    if b["d_s_robust"] is not None and b["d_s_robust"] < b["d_s"]:
        raise ScenarioError(source, "barrier.d_s_robust", b["d_s_robust"], f"must be ≥ d_s = {b['d_s']}")
    x = np.asarray(rb["initial"], float)
    if len(rb["offsets"]) != len(x):
        raise ScenarioError(source, "robots.offsets", rb["offsets"],
                            f"one offset per robot: {len(x)} robots, {len(rb['offsets'])} offsets")
    x0, R = np.asarray(ws["x0"], float), ws["R0"] - ws["r_a"]
    r = np.linalg.norm(x - x0, axis=1)
    if np.any(r >= R):
        i = int(np.argmax(r >= R))
        raise ScenarioError(source, f"robots.initial[{i}]", rb["initial"][i],
                            f"Assumption 2: starts outside W_c (‖x − x0‖ = {r[i]:.4g} ≥ R0 − r_a = {R:.4g})")
    _check_pairs(x, b["d_s"], source)
    _check_connected(x, b["R_s"], source)
    path = _human_path(d, source, base_dir)
    far = np.linalg.norm(path.points - x0, axis=1)
    if np.any(far >= ws["R0"]):
        k = int(np.argmax(far >= ws["R0"]))
        raise ScenarioError(source, "human.start" if k == 0 else "human.waypoints", path.points[k].tolist(),
                            f"Assumption 2: the human must stay inside W_c (‖x_h − x0‖ = {far[k]:.4g} ≥ R0 = {ws['R0']})")
    dh = np.linalg.norm(x - path.points[0], axis=1)
    d_h = b["d_s_human"] if b["d_s_human"] is not None else b["d_s"]
    if np.any(dh <= d_h):
        i = int(np.argmax(dh <= d_h))
        raise ScenarioError(source, f"robots.initial[{i}]", rb["initial"][i],
                            f"closer than d_s = {d_h} to the human's start (distance {dh[i]:.4g})")
    if d["dt"] >= d["duration"]:
        raise ScenarioError(source, "dt", d["dt"], f"must be smaller than duration = {d['duration']}")
    if d["duration"] / d["dt"] > MAX_STEPS:
        raise ScenarioError(source, "duration", d["duration"], f"at most {MAX_STEPS:g} steps of dt = {d['dt']:g} s")
    h_min = d["integration"]["min_substep"]
    if not d["dt"] / SUBSTEPS_PER_SAMPLE <= h_min <= d["dt"]:  # a sample of at most 1e7 substeps
        raise ScenarioError(source, "integration.min_substep", h_min,
                            f"must be ≤ dt = {d['dt']:g} s and ≥ dt/{SUBSTEPS_PER_SAMPLE:g} (at most "
                            f"{SUBSTEPS_PER_SAMPLE:g} substeps a sample, so that a run finishes)")
    return path


def _check_pairs(x: NDArray, d_s: float, source: str) -> None:
    diff = x[:, None, :] - x[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    np.fill_diagonal(dist, np.inf)
    i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
    if dist[i, j] <= d_s:
        raise ScenarioError(source, f"robots.initial[{min(i, j)}], robots.initial[{max(i, j)}]",
                            [x[min(i, j)].tolist(), x[max(i, j)].tolist()],
                            f"two robots closer than d_s = {d_s} (distance {dist[i, j]:.4g})")


def _check_connected(x: NDArray, R_s: float, source: str) -> None:
    """Assumption 2: the sensing graph (edges ‖x_i − x_j‖ ≤ R_s) is connected."""
    from scipy.sparse.csgraph import connected_components

    diff = x[:, None, :] - x[None, :, :]
    adj = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)) <= R_s
    n, labels = connected_components(adj, directed=False)
    if n > 1:
        alone = [int(i) for i in np.flatnonzero(labels != labels[0])]
        raise ScenarioError(source, "robots.initial", x.tolist(),
                            f"Assumption 2: the sensing graph (R_s = {R_s}) is not connected; "
                            f"robots {alone} are cut off from robot 0")


def _human_path(d: dict, source: str, base_dir: Path) -> HumanPath:
    hm = d["human"]
    if hm["waypoints"] is not None and hm["trajectory"] is not None:
        raise ScenarioError(source, "human.trajectory", hm["trajectory"], "give waypoints or trajectory, not both")
    if hm["trajectory"] is not None:
        path = load_trajectory_csv((base_dir / hm["trajectory"]).resolve(), source)
        if np.linalg.norm(path.points[0] - np.asarray(hm["start"])) > 1e-9:
            raise ScenarioError(source, "human.start", hm["start"],
                                f"must equal the trajectory's first point {path.points[0].tolist()}")
        return path
    if hm["waypoints"] is None:
        return HumanPath(np.array([0.0]), np.asarray([hm["start"]], float), np.zeros((0, 2)))
    if not isinstance(hm["waypoints"], list):
        raise ScenarioError(source, "human.waypoints", hm["waypoints"], "expected a list of tables")
    return _path_from_waypoints(hm["start"], hm["waypoints"], source)


# --- loading ---------------------------------------------------------------------
def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def resolve(name_or_path: str | Path) -> Path:
    """A path to an existing file, or the preset of that name."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    preset = PRESET_DIR / f"{name_or_path}.toml"
    if preset.is_file():
        return preset
    raise ScenarioError(str(name_or_path), "scenario", str(name_or_path),
                        f"no such file and no such preset (presets: {', '.join(preset_names())})")


def load_scenario(name_or_path: str | Path, overrides: Optional[dict[str, Any]] = None) -> Scenario:
    """Load, validate and return a scenario (a file path or a preset name)."""
    path = resolve(name_or_path)
    raw = _parse_toml(_read_text(path, str(path), "scenario"), path)
    scenario = validate(raw, str(path), path.parent)
    return scenario.with_overrides(overrides) if overrides else scenario
