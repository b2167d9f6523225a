"""The runtime safety monitor: what really happened, every step, in simulation and in flight.

The barrier laws keep the *estimates* apart; Problem 1 asks for the *true* positions.
`SafetyMonitor` compares, every step, the true (simulation) or measured (flight:
telemetry and the leader's position) distances with the safety distances of Problem 1:

* robot–robot ‖x_i − x_j‖ > d_s and robot–human ‖x_i − x_h‖ > d_s_h (iii),
* ‖x_i − x0‖ < R0 − r_a (ii).

A violation is an episode per pair (or robot): it opens when the distance first drops
below its limit (an event is written at once, so a run that dies afterwards keeps it)
and closes when the distance is back; the episode records its start and end, the worst
distance and when it happened, and what the estimates said then (the estimated distance
and the law's robust distance), because a true violation with estimates far apart is an
estimation failure, one with estimates at the robust distance a margin failure.

`StuckDetector` watches for formations that stop short (a spurious equilibrium of V_i,
a deadlock): a robot whose command relative to the human, ‖u_i − v̂_h‖, stays below
``stuck_speed`` for ``stuck_time`` seconds while it is farther than ``stuck_distance``
from its goal is an event ("robot 1 at rest 3.00 m from its goal since t = 41.2 s").

The simulator and the flight runtime both call one `SafetyMonitor`; events go to the
log (`analysis.log`, ``events.jsonl``), counts to the metrics.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Optional

import numpy as np
from numpy.typing import NDArray

from estimation.measurements import row_norms

EventSink = Callable[[dict], None]

MONITOR_DEFAULTS = {"stuck_speed": 0.02, "stuck_time": 5.0, "stuck_distance": 0.5}
MONITOR_RULES = {"stuck_speed": "m/s, > 0: a command slower than this relative to the human is 'at rest'",
                 "stuck_time": "s, > 0: at rest this long, far from the goal, is a deadlock event",
                 "stuck_distance": "m, > 0: farther than this from the goal counts as not arrived"}


class MonitorConfigError(ValueError):
    def __init__(self, key: str, value: Any, rule: str):
        self.key, self.value, self.rule = key, value, rule
        super().__init__(f"{key} = {value!r}: {rule}")


def monitor_options(table: Optional[dict]) -> dict:
    """The [monitor] table checked, with defaults (raises MonitorConfigError naming the key)."""
    table = dict(table or {})
    for key, value in table.items():
        if key not in MONITOR_DEFAULTS:
            raise MonitorConfigError(f"monitor.{key}", value, f"unknown key; allowed: {', '.join(MONITOR_DEFAULTS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
            raise MonitorConfigError(f"monitor.{key}", value, MONITOR_RULES[key])
    return {**MONITOR_DEFAULTS, **{k: float(v) for k, v in table.items()}}


@dataclass
class Violation:
    """One episode: kind "robot-robot" | "robot-human" | "workspace", the robots, times, the
    worst true distance (the largest radius for "workspace") and the estimates' view then."""

    kind: str
    robots: list
    limit: float
    t_start: float
    t_worst: float
    worst: float
    t_end: Optional[float] = None
    estimated: Optional[float] = None
    robust_limit: Optional[float] = None

    def describe(self) -> str:
        who = " and ".join(f"robot {i}" for i in self.robots) + (" and the human" if self.kind == "robot-human" else "")
        worst = "" if self.t_worst == self.t_start else f" (worst at t = {self.t_worst:.2f} s)"
        what = (f"‖x − x0‖ = {self.worst:.3f} m ≥ {self.limit:.3f} m (left W_c){worst}" if self.kind == "workspace"
                else f"distance {self.worst:.3f} m < d_s = {self.limit:.3f} m{worst}")
        est = "" if self.estimated is None else f"; the estimates said {self.estimated:.3f} m then"
        return f"t = {self.t_start:.2f} s: {who}: {what}{est}"


class SafetyMonitor:
    """Problem 1's distances every step (see the module docstring).

    d_s, d_s_h: the true safety distances; R: R0 − r_a; robust: the law's BarrierParams
    (for the robust distances in the events); sink(event dict): where events go."""

    def __init__(self, d_s: float, d_s_h: float, R: float, x0: NDArray, robust: Any = None,
                 sink: Optional[EventSink] = None):
        self.d_s, self.d_s_h, self.R = float(d_s), float(d_s_h), float(R)
        self.x0 = np.asarray(x0, float)
        self.robust = robust
        self.sink = sink or (lambda e: None)
        self.open: dict[tuple, Violation] = {}
        self.closed: list[Violation] = []
        self._seen: set[tuple] = set()

    @property
    def violations(self) -> list[Violation]:
        return self.closed + list(self.open.values())

    def any_below(self, nearest: NDArray, human: NDArray, radius: NDArray) -> bool:
        """The cheap per-substep test (per-robot minima as `barrier_distances` gives them)."""
        return bool((nearest < self.d_s).any() or (human < self.d_s_h).any() or (radius >= self.R).any())

    def observe(self, t: float, x: NDArray, xh: NDArray, x_hat: Optional[NDArray] = None,
                human_hat: Optional[NDArray] = None) -> list[Violation]:
        """Check one configuration (true or measured positions x (N, 2), the human xh (2,));
        returns the episodes that opened now."""
        new = []
        for key, dist, limit, est, rob in self._offences(x, np.asarray(xh, float), x_hat, human_hat):
            self._seen.add(key)
            v = self.open.get(key)
            if v is None:
                v = Violation(key[0], list(key[1:]), limit, t, t, dist, estimated=est, robust_limit=rob)
                self.open[key] = v
                new.append(v)
                self.sink({"event": "violation", "phase": "start", **asdict(v), "message": v.describe()})
            elif (dist > v.worst) if key[0] == "workspace" else (dist < v.worst):
                v.worst, v.t_worst, v.estimated, v.robust_limit = dist, t, est, rob
        return new

    def end_step(self, t: float) -> None:
        """Close every open episode that no `observe` since the last call saw violated."""
        for key in [k for k in self.open if k not in self._seen]:
            v = self.open.pop(key)
            v.t_end = t
            self.closed.append(v)
            self.sink({"event": "violation", "phase": "end", **asdict(v), "message": v.describe()})
        self._seen = set()

    def finish(self, t: float) -> None:
        """End of the run: every open episode ends now."""
        self._seen = set()
        self.end_step(t)

    def _offences(self, x, xh, x_hat, human_hat):
        diff = x[:, None, :] - x[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        rob = self.robust
        for i, j in zip(*np.nonzero(np.triu(dist < self.d_s, 1))):
            est = None if x_hat is None else float(np.linalg.norm(x_hat[i] - x_hat[j]))
            yield ("robot-robot", int(i), int(j)), float(dist[i, j]), self.d_s, est, None if rob is None else rob.d_s
        dh = np.linalg.norm(x - xh, axis=1)
        for i in np.flatnonzero(dh < self.d_s_h):
            est = None if x_hat is None or human_hat is None else float(np.linalg.norm(x_hat[i] - human_hat[i]))
            yield ("robot-human", int(i)), float(dh[i]), self.d_s_h, est, None if rob is None else rob.d_s_h
        r = np.linalg.norm(x - self.x0, axis=1)
        for i in np.flatnonzero(r >= self.R):
            est = None if x_hat is None else float(np.linalg.norm(x_hat[i] - self.x0))
            yield ("workspace", int(i)), float(r[i]), self.R, est, None if rob is None else rob.R


@dataclass
class StuckDetector:
    """Deadlocks (see the module docstring); `step` once per sample."""

    speed: float
    duration: float
    distance: float
    sink: EventSink = field(default=lambda e: None)
    since: dict = field(default_factory=dict)
    reported: dict = field(default_factory=dict)  # robot → time the current stay began (reported once)
    events: list = field(default_factory=list)

    def step(self, t: float, relative_speed: NDArray, goal_distance: NDArray) -> None:
        at_rest = (np.asarray(relative_speed) < self.speed) & (np.asarray(goal_distance) > self.distance)
        for i, rest in enumerate(at_rest):
            if not rest:
                self.since.pop(i, None)
                self.reported.pop(i, None)
                continue
            start = self.since.setdefault(i, t)
            if t - start >= self.duration and i not in self.reported:
                self.reported[i] = start
                ev = {"event": "stuck", "robot": i, "t_since": start, "t": t,
                      "goal_distance": float(goal_distance[i]),
                      "message": f"robot {i} at rest {float(goal_distance[i]):.2f} m from its goal since "
                                 f"t = {start:.1f} s"}
                self.events.append(ev)
                self.sink(ev)


class RunWatch:
    """The `SafetyMonitor` and `StuckDetector` of one run (simulation or flight), built
    from its scenario: Problem 1's true d_s, d_s_h and R0 − r_a, the law's robust
    parameters for the events, the [monitor] table for the deadlock tolerances."""

    def __init__(self, scenario: Any, law_params: Any, sink: EventSink):
        nominal = scenario.nominal_params()
        self.monitor = SafetyMonitor(nominal.d_s, nominal.d_s_h, scenario.R, scenario.get("workspace.x0"),
                                     law_params, sink)
        opts = monitor_options(scenario.data.get("monitor"))
        self.stuck = StuckDetector(opts["stuck_speed"], opts["stuck_time"], opts["stuck_distance"], sink)
        self.assurance: Optional[AssumptionWatch] = None
        self._sink = sink

    def attach(self, scenario: Any, stack: Any, flight: bool = False) -> "AssumptionWatch":
        """The runtime-assurance watch of this run's control stack (`AssumptionWatch`)."""
        self.assurance = assumption_watch(scenario, stack, self._sink, flight)
        return self.assurance

    def substep(self, t: float, x: NDArray, xh: NDArray, nearest: NDArray, human: NDArray, radius: NDArray,
                estimates: Callable[[], tuple[NDArray, NDArray]]) -> None:
        """After each integration substep: the full check only when a minimum is below its limit."""
        if self.monitor.any_below(nearest, human, radius):
            x_hat, human_hat = estimates()
            self.monitor.observe(t, x, xh, x_hat, human_hat)

    def sample(self, t_end: float, t: float, u_cmd: NDArray, vh_hat: NDArray, goal_distance: NDArray) -> None:
        """After each sample's interval: episodes not seen in it end; deadlocks are counted."""
        self.monitor.end_step(t_end)
        self.stuck.step(t, row_norms(np.asarray(u_cmd) - np.asarray(vh_hat)), goal_distance)

    def finish(self, t: float) -> dict:
        """The outcome's safety part: safe, violations (count, first time), deadlocks."""
        self.monitor.finish(t)
        v = sorted(self.monitor.violations, key=lambda e: e.t_start)
        out: dict[str, Any] = {"safe": not v, "violations": len(v)}
        if v:
            out["first_violation"] = v[0].describe()
            out["first_violation_t"] = v[0].t_start
        if self.stuck.events:
            out["stuck"] = [e["message"] for e in self.stuck.events]
        if self.assurance is not None:
            out.update(self.assurance.finish(t))
        return out


# --- runtime assurance: the assumptions a guarantee rests on, watched while it runs ---------------
# A bound of the margin budget (analysis.budget) is either deterministic — a worst case (Theorem 2's
# e_x, e_v of the active–passive estimator, a set-membership set, the tracking margin, the speed limit,
# sensing connectivity): one step beyond it is a breach — or probabilistic at a stated per-step
# probability p (ρ₁ at the filter's margin_probability): it may fail on a share 1 − p of the steps,
# and it is breached when its failures are too many for p to be true (a one-sided binomial test at
# BREACH_SIGNIFICANCE, on the number of independent stretches: the steps divided by the error's
# correlation length in steps, so a slowly varying error is not counted as thousands of trials).
BREACH_SIGNIFICANCE = 1e-3
BOUND_TOLERANCE = 1e-9  # relative: a value equal to its bound in floating point holds
# The own filter's consistency (no truth needed: flight): the sum of W normalised innovations
# squared of one robot is χ²(2W) when the filter's model is right; a sum beyond its 1 − NIS_FALSE_ALARM
# quantile says the filter is over-confident (its ρ₁(t) too small).  One-sided: a filter more
# cautious than the vehicle needs (PX4 SIH's reported position varies more slowly than its identified
# τ_b: NIS ≈ 0.1 on the ground-truth flights) is not a danger.  1e-6 per window and robot: about one
# false alarm in 2000 flights of 110 s with 4 robots.
NIS_WINDOW = 20
NIS_FALSE_ALARM = 1e-6


@dataclass
class BoundRecord:
    """One watched bound: how often it held, its largest measured value against its bound."""

    name: str
    what: str
    unit: str
    probability: Optional[float] = None   # None: deterministic
    correlation_steps: float = 1.0
    steps: int = 0
    held: int = 0
    worst_value: float = 0.0
    worst_bound: float = math.nan
    worst_ratio: float = 0.0
    t_worst: Optional[float] = None

    def observe(self, t: float, values: NDArray, bounds: NDArray) -> NDArray[np.bool_]:
        """Count one step (values, bounds per robot or pair); returns which exceed their bound."""
        values, bounds = np.atleast_1d(np.asarray(values, float)), np.atleast_1d(np.asarray(bounds, float))
        ok = np.isfinite(values) & np.isfinite(bounds)
        over = ok & (values > bounds * (1.0 + BOUND_TOLERANCE) + 1e-12)
        if not ok.any():
            return over
        self.steps += int(ok.sum())
        self.held += int((ok & ~over).sum())
        ratio = np.where(ok, values / np.maximum(bounds, 1e-300), -np.inf)
        k = int(np.argmax(ratio))
        if ratio[k] > self.worst_ratio or self.t_worst is None:
            self.worst_ratio, self.worst_value, self.worst_bound, self.t_worst = (float(ratio[k]), float(values[k]),
                                                                                 float(bounds[k]), float(t))
        return over

    @property
    def held_fraction(self) -> Optional[float]:
        return None if self.steps == 0 else self.held / self.steps

    def breached(self) -> bool:
        """Deterministic: any step beyond.  Probabilistic: too many steps beyond for p (see above)."""
        fails = self.steps - self.held
        if fails == 0:
            return False
        if self.probability is None:
            return True
        from scipy.stats import binom

        n_eff = max(1, int(self.steps / max(self.correlation_steps, 1.0)))
        k_eff = int(math.ceil(fails / max(self.correlation_steps, 1.0)))
        return bool(binom.sf(k_eff - 1, n_eff, 1.0 - self.probability) < BREACH_SIGNIFICANCE)

    def summary(self) -> dict[str, Any]:
        return {"what": self.what, "unit": self.unit, "probability": self.probability, "steps": self.steps,
                "held_fraction": self.held_fraction, "max_measured": self.worst_value if self.steps else None,
                "bound_at_max": self.worst_bound if self.steps else None,
                "max_ratio": self.worst_ratio if self.steps else None, "t_max": self.t_worst,
                "breached": self.breached()}


@dataclass
class AssumptionEpisode:
    """A stretch of steps in which a deterministic assumption failed (one event when it opens, one
    when it closes), or the verdict on a probabilistic bound at the end of the run."""

    name: str
    t_start: float
    worst: float
    bound: float
    t_end: Optional[float] = None
    detail: str = ""

    def describe(self) -> str:
        end = "" if self.t_end is None else f" until t = {self.t_end:.2f} s"
        what = BREACH_WORDS.get(self.name, "{name}: {worst:.4g} against {bound:.4g}").format(
            name=self.name, worst=self.worst, bound=self.bound)
        return f"t = {self.t_start:.2f} s{end}: {what}" + (f" ({self.detail})" if self.detail else "")


# What a breach of each bound means, in words (AssumptionEpisode.describe).
BREACH_WORDS = {
    "sensing": "Assumption 2 failed: {worst:.0f} robot(s) out of reach of the human's information",
    "speed": "a command of {worst:.4g} m/s above the speed limit {bound:.4g} m/s the margins assume",
    "rho_track": "a law's position {worst:.4g} m deep in a robust disc, beyond ρ_track = {bound:.4g} m",
    "e_x": "human-position error {worst:.4g} m beyond e_x = {bound:.4g} m",
    "e_v": "human-velocity error {worst:.4g} m/s beyond e_v = {bound:.4g} m/s",
    "consistency": "the own-position filter over-confident: {worst:.4g} against χ² quantile {bound:.4g}",
    "rho1": "own-position error {worst:.4g} m beyond ρ₁ = {bound:.4g} m",
    "rho1_rate": "own-position error beyond ρ₁ on a share {worst:.3%} of robot-steps, against 1 − P = {bound:.3%}",
    "human_set": "the human's set emptied: a sample contradicts it (Δ_p, Δ_v or human.accel_max does not hold)",
}


def sensing_connected(x: NDArray, xh: NDArray, R_s: float) -> tuple[bool, int]:
    """Assumption 2 at one instant, as the estimators need it: the human within R_s of some
    robot whose information reaches every robot over the sensing graph (‖x_i − x_j‖ ≤ R_s).
    Returns (holds, number of robots the human's information reaches)."""
    x = np.asarray(x, float)
    seen = row_norms(x - np.asarray(xh, float)) < R_s
    if not seen.any():
        return False, 0
    diff = x[:, None, :] - x[None, :, :]
    adj = np.einsum("ijk,ijk->ij", diff, diff) <= R_s * R_s
    reached = seen.copy()
    frontier = seen.copy()
    while frontier.any():
        nxt = adj[frontier].any(axis=0) & ~reached
        reached |= nxt
        frontier = nxt
    return bool(reached.all()), int(reached.sum())


class AssumptionWatch:
    """Runtime assurance beside the `SafetyMonitor`: every assumption the robust guarantee rests
    on, every sample, in simulation (against the truth) and in flight (against what can be known).

    Watched (each only where it applies): sensing connectivity (Assumption 2), the speed limit
    the margins assumed, ρ₁(t) against the true own-position error, ρ_track against how deep the
    estimates went into the robust discs (the overshoot it bounds: half the pair's depth for
    robot–robot), e_x(t), e_v(t) against the true human-estimate errors, and in flight the own
    filter's consistency (normalised innovations) and a non-empty human set.  A failed
    deterministic assumption is an episode (events "assumption", phase start/end); a
    probabilistic bound is judged at the end.  `finish` gives `assumption_breaches` and the
    per-bound table for the metrics."""

    def __init__(self, sink: EventSink, R_s: float, speed_limit: Optional[float], rho_track: float,
                 watch_own: bool, watch_human: bool, rho1_probability: Optional[float],
                 own_correlation_steps: float = 1.0, watch_sensing: bool = True):
        self.sink = sink
        self.R_s, self.U, self.rho_track = float(R_s), speed_limit, float(rho_track)
        self.watch_own, self.watch_human, self.watch_sensing = watch_own, watch_human, watch_sensing
        self.bounds: dict[str, BoundRecord] = {}
        self.open: dict[str, AssumptionEpisode] = {}
        self.episodes: list[AssumptionEpisode] = []
        if watch_sensing:
            self._bound("sensing", "robots the human's information reaches (Assumption 2: all)", "robots")
        if speed_limit is not None:
            self._bound("speed", "‖u_i‖ against the speed limit the margins assumed", "m/s")
        if watch_own:
            self._bound("rho1", "‖x_i − x̂_i‖ against ρ₁(t)", "m", rho1_probability, own_correlation_steps)
        if self.rho_track > 0:
            self._bound("rho_track", "depth of the estimates inside a robust disc against ρ_track", "m")
        if watch_human:
            self._bound("e_x", "‖x_h − x̂_h‖ against e_x(t)", "m")
            self._bound("e_v", "‖v_h − v̂_h‖ against e_v(t)", "m/s")
        self._nis: list[NDArray] = []
        self.fresh: list[AssumptionEpisode] = []  # opened since the caller last took them (flight reacts)

    def _bound(self, name: str, what: str, unit: str, p: Optional[float] = None, corr: float = 1.0) -> None:
        self.bounds[name] = BoundRecord(name, what, unit, p, corr)

    def _deterministic(self, t: float, name: str, over: NDArray, values: NDArray, bounds: NDArray,
                       detail: str = "") -> None:
        """Open an episode when a deterministic bound first fails, close it when it holds again."""
        values, bounds = np.atleast_1d(values), np.atleast_1d(bounds)
        if over.any():
            k = int(np.flatnonzero(over)[np.argmax((values / np.maximum(bounds, 1e-300))[over])])
            ep = self.open.get(name)
            if ep is None:
                ep = AssumptionEpisode(name, t, float(values[k]), float(bounds[k]), detail=detail)
                self.open[name] = ep
                self.fresh.append(ep)
                self.sink({"event": "assumption", "phase": "start", "bound": name, "t_start": t,
                           "value": ep.worst, "limit": ep.bound, "message": ep.describe()})
            elif values[k] / max(bounds[k], 1e-300) > ep.worst / max(ep.bound, 1e-300):
                ep.worst, ep.bound = float(values[k]), float(bounds[k])
        elif name in self.open:
            self._close(name, t)

    def _close(self, name: str, t: float) -> None:
        ep = self.open.pop(name)
        ep.t_end = t
        self.episodes.append(ep)
        self.sink({"event": "assumption", "phase": "end", "bound": name, "t_start": ep.t_start, "t_end": t,
                   "value": ep.worst, "limit": ep.bound, "message": ep.describe()})

    def sample(self, t: float, x: NDArray, xh: NDArray, u_cmd: Optional[NDArray] = None,
               x_hat: Optional[NDArray] = None, rho1: Optional[NDArray] = None,
               human_hat: Optional[NDArray] = None, human_vel_hat: Optional[NDArray] = None,
               vh: Optional[NDArray] = None, e_x: Optional[float] = None, e_v: Optional[float] = None,
               depth: Optional[tuple[NDArray, NDArray, NDArray]] = None) -> None:
        """One sample: x the true (simulation) or measured (flight) positions, xh, vh the human's
        true state where known; the estimates and the bounds in force at this step."""
        n = len(x)
        if self.watch_sensing:
            ok, reached = sensing_connected(x, xh, self.R_s)
            rec = self.bounds["sensing"]
            val, bnd = np.array([float(n - reached)]), np.array([0.0])
            over = rec.observe(t, val, bnd)
            self._deterministic(t, "sensing", over, np.array([float(n - reached)]), np.array([0.0]),
                                f"the human's information reaches {reached} of {n} robots (R_s = {self.R_s:g} m)")
        if self.U is not None and u_cmd is not None:
            speed = row_norms(np.asarray(u_cmd, float))
            over = self.bounds["speed"].observe(t, speed, np.full(n, self.U))
            self._deterministic(t, "speed", over, speed, np.full(n, self.U))
        if self.watch_own and x_hat is not None and rho1 is not None:
            err = row_norms(np.asarray(x, float) - np.asarray(x_hat, float))
            bound = np.broadcast_to(np.asarray(rho1, float), (n,))
            over = self.bounds["rho1"].observe(t, err, bound)
            if self.bounds["rho1"].probability is None:  # a worst case (the paper's (26) on an integrator)
                self._deterministic(t, "rho1", over, err, bound)
        if self.rho_track > 0 and depth is not None:
            pair, human, disc = depth
            vals = np.concatenate([np.atleast_1d(pair) / 2.0, np.atleast_1d(human), np.atleast_1d(disc)])
            bnds = np.full(len(vals), self.rho_track)
            over = self.bounds["rho_track"].observe(t, vals, bnds)
            self._deterministic(t, "rho_track", over, vals, bnds)
        if self.watch_human and human_hat is not None and e_x is not None:
            hh = np.asarray(human_hat, float)
            have = np.isfinite(hh).all(axis=1)
            err = row_norms(np.where(have[:, None], hh, 0.0) - np.asarray(xh, float))[have]
            over = self.bounds["e_x"].observe(t, err, np.full(len(err), e_x))
            self._deterministic(t, "e_x", over, err, np.full(len(err), e_x))
            if vh is not None and human_vel_hat is not None and e_v is not None:
                hv = np.asarray(human_vel_hat, float)
                have = np.isfinite(hv).all(axis=1)
                err = row_norms(np.where(have[:, None], hv, 0.0) - np.asarray(vh, float))[have]
                over = self.bounds["e_v"].observe(t, err, np.full(len(err), e_v))
                self._deterministic(t, "e_v", over, err, np.full(len(err), e_v))

    def sample_nis(self, t: float, nis: Optional[NDArray]) -> None:
        """The own filter's normalised innovations of this sample (NaN: no update); every
        NIS_WINDOW samples their per-robot sum is tested against χ²(2W) (see NIS_FALSE_ALARM)."""
        if nis is None:
            return
        self._nis.append(np.asarray(nis, float))
        if len(self._nis) < NIS_WINDOW:
            return
        from scipy.stats import chi2

        block = np.array(self._nis)
        self._nis = []
        counted = np.isfinite(block).sum(axis=0)
        total = np.nansum(block, axis=0)
        limit = chi2.ppf(1.0 - NIS_FALSE_ALARM, 2 * np.maximum(counted, 1))
        use = counted >= NIS_WINDOW // 2
        if "consistency" not in self.bounds:
            self._bound("consistency", f"sum of {NIS_WINDOW} normalised innovations against χ²(2W) at "
                        f"1 − {NIS_FALSE_ALARM:g} (the own filter over-confident)", "1")
        over = self.bounds["consistency"].observe(t, np.where(use, total, np.nan), np.where(use, limit, np.nan))
        self._deterministic(t, "consistency", over, np.where(use, total, 0.0), limit,
                            "the own-position filter's innovations are larger than its covariance allows")

    def sample_human_set(self, t: float, bounds: Optional[dict]) -> None:
        """A set-membership estimate whose samples contradicted it this step (its set would be
        empty: the estimator restarted from the samples) is a breach of its assumptions."""
        if bounds is not None and not bounds.get("consistent", True):
            self.event(t, "human_set", 1.0, 0.0, "the estimator restarted from this step's samples")

    def event(self, t: float, name: str, value: float, bound: float, detail: str) -> None:
        """A breach the caller detected itself (an empty human set, an inconsistent filter)."""
        ep = AssumptionEpisode(name, t, float(value), float(bound), t, detail)
        self.episodes.append(ep)
        self.fresh.append(ep)
        self.sink({"event": "assumption", "phase": "point", "bound": name, "t_start": t, "t_end": t,
                   "value": ep.worst, "limit": ep.bound, "message": ep.describe()})

    def take_fresh(self) -> list[AssumptionEpisode]:
        """The episodes opened since the last call (a flight reacts to each as on_violation says)."""
        out, self.fresh = self.fresh, []
        return out

    def finish(self, t: float) -> dict[str, Any]:
        """Close what is open, judge the probabilistic bounds; the outcome's assurance part."""
        for name in list(self.open):
            self._close(name, t)
        for rec in self.bounds.values():
            if rec.probability is not None and rec.breached():
                ep = AssumptionEpisode(rec.name + "_rate", 0.0, 1.0 - (rec.held_fraction or 0.0), 1.0 - rec.probability, t,
                                       f"{rec.steps - rec.held} of {rec.steps} robot-steps beyond the bound: too many "
                                       f"for P = {rec.probability:g} (binomial test at {BREACH_SIGNIFICANCE:g})")
                self.episodes.append(ep)
                self.sink({"event": "assumption", "phase": "verdict", "bound": rec.name, "t_start": 0.0, "t_end": t,
                           "value": ep.worst, "limit": ep.bound, "message": ep.describe()})
        eps = sorted(self.episodes, key=lambda e: e.t_start)
        out: dict[str, Any] = {"assumption_breaches": len(eps),
                               "bounds": {k: r.summary() for k, r in self.bounds.items()}}
        if eps:
            out["first_assumption_breach"] = eps[0].describe()
        return out


def estimate_depths(x_hat: NDArray, human_hat: NDArray, params: Any) -> tuple[NDArray, NDArray, NDArray]:
    """How deep the estimates are inside the law's robust discs (0 when outside): per pair
    d_s,robust − ‖x̂_i − x̂_j‖ (pairs within R_s), per robot d_s,h,robust − ‖x̂_i − x̂_h‖ and
    ‖x̂_i − x0‖ − R_robust.  What ρ_track bounds (the overshoot after the law turns a robot)."""
    x_hat = np.asarray(x_hat, float)
    diff = x_hat[:, None, :] - x_hat[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    iu = np.triu_indices(len(x_hat), 1)
    pair = np.maximum(params.d_s - dist[iu], 0.0)
    hh = np.asarray(human_hat, float)
    dh = row_norms(np.where(np.isfinite(hh), hh, np.inf) - x_hat)
    human = np.maximum(params.d_s_h - dh, 0.0)
    human = np.where(np.isfinite(human), human, 0.0)
    disc = np.maximum(row_norms(x_hat - np.asarray(params.x0, float)) - params.R, 0.0)
    return pair, human, disc


def assumption_watch(scenario: Any, stack: Any, sink: EventSink, flight: bool = False) -> AssumptionWatch:
    """The watch for a run of `stack` on `scenario`: what the law it runs relies on.

    The own-position bound ρ₁ is watched when an estimator stands between the measurement and
    the law (not 'truth'); its correlation length is the slowest time constant of the vehicle's
    error model (the reported position's error and the wander), one step for white noise.  The
    human bounds are watched for the estimators that certify one (not the low-pass filter, not
    'truth').  Sensing connectivity matters to every estimator that relies on the network.
    ρ_track is watched when the law's margins include it (barrier.lag_margins).  In flight
    (``flight``) nothing knows the vehicles' true positions: ρ₁ is left to the filter's consistency
    (`AssumptionWatch.sample_nis`), the positions are the telemetry, the human's truth is the
    leader's (its path, or its own telemetry)."""
    robust = stack.law != "nominal"
    p_own = getattr(getattr(stack.own, "config", None), "margin_probability", None)
    if getattr(getattr(stack.own, "config", None), "margin", "paper") == "paper":
        p_own = None if stack.own_kind in ("kalman", "kalman-q") and scenario.vehicle.is_integrator else p_own
    ax = scenario.vehicle.axes()
    tau = max(float(np.max(ax.tau_b)) if np.any(ax.sigma_b > 0) else 0.0,
              float(np.max(ax.tau_w)) if np.any(ax.sigma_w > 0) else 0.0)
    corr = max(1.0, 2.0 * tau / float(scenario.get("dt")))
    lag = bool(scenario.get("barrier.lag_margins")) and robust
    rho_track = scenario.tracking_margin().rho if lag else 0.0
    return AssumptionWatch(sink, scenario.get("barrier.R_s"), scenario.speed_limit,
                           rho_track if math.isfinite(rho_track) else 0.0,
                           watch_own=stack.own_kind != "truth" and robust and not flight,
                           watch_human=stack.human_kind not in ("truth", "lowpass") and stack.e_x is not None,
                           rho1_probability=p_own, own_correlation_steps=corr,
                           watch_sensing=stack.human_kind != "truth")
