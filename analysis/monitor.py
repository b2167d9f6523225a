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

    def step_block(self, ts: NDArray, relative_speed: NDArray, goal_distance: NDArray) -> None:
        """`step` for consecutive samples (ts (B,), the others (B, N)): the same stays and events."""
        at_rest = (np.asarray(relative_speed) < self.speed) & (np.asarray(goal_distance) > self.distance)
        if not at_rest.any():  # every robot moved or arrived at every sample: no stay goes on
            self.since.clear()
            self.reported.clear()
            return
        for i in range(len(ts)):
            self.step(float(ts[i]), relative_speed[i], goal_distance[i])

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

    def sample_block(self, t_end: NDArray, t: NDArray, u_cmd: NDArray, vh_hat: NDArray,
                     goal_distance: NDArray) -> None:
        """`sample` for consecutive samples (arrays stacked along time), in one pass."""
        if self.monitor.open:
            for i in range(len(t)):
                self.monitor.end_step(float(t_end[i]))
        else:  # nothing open: every end_step would close nothing
            self.monitor._seen = set()
        self.stuck.step_block(t, _norms(np.asarray(u_cmd) - np.asarray(vh_hat)), goal_distance)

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
# A simulation does not act on the watch: it judges its samples 64 at a time, in arrays (a tenth of
# the cost of judging each; events of a block reach the log together, each with its own time).
# A flight judges every sample at once: it reacts to a breach.
SIMULATION_BLOCK = 64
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
        return self.observe_block(np.array([float(t)]), values[None, :], bounds[None, :])[0]

    def observe_block(self, ts: NDArray, values: NDArray, bounds: NDArray) -> NDArray[np.bool_]:
        """Count T steps at once (values, bounds (T, m); NaN: not observed); returns (T, m), which
        exceed their bound.  The same counts and worst case as T calls of `observe` in order."""
        values, bounds = np.broadcast_arrays(values, bounds)
        ok = np.isfinite(values) & np.isfinite(bounds)
        over = ok & (values > bounds * (1.0 + BOUND_TOLERANCE) + 1e-12)
        if not ok.any():
            return over
        self.steps += int(ok.sum())
        self.held += int((ok & ~over).sum())
        ratio = np.where(ok, values / np.maximum(bounds, 1e-300), -np.inf)
        k = int(np.argmax(ratio))  # the first step (then robot) at the largest ratio, as step by step
        i, j = divmod(k, ratio.shape[1])
        if ratio[i, j] > self.worst_ratio or self.t_worst is None:
            self.worst_ratio, self.worst_value, self.worst_bound, self.t_worst = (float(ratio[i, j]), float(values[i, j]),
                                                                                 float(bounds[i, j]), float(ts[i]))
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
    reached = int(sensing_reached(np.asarray(x, float)[None], np.asarray(xh, float)[None], R_s)[0])
    return reached == len(x), reached


def _norms(a: NDArray) -> NDArray:
    """‖·‖ over the last axis (of 2), the numbers of `row_norms` for any leading shape."""
    return np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1])


def sensing_reached(x: NDArray, xh: NDArray, R_s: float) -> NDArray[np.int64]:
    """For T instants at once (x (T, N, 2), xh (T, 2)): how many robots the human's information
    reaches over the sensing graph (`sensing_connected`); a breadth-first search on all of them."""
    seen = _norms(x - xh[:, None, :]) < R_s
    diff = x[:, :, None, :] - x[:, None, :, :]
    adj = np.einsum("tijk,tijk->tij", diff, diff) <= R_s * R_s
    reached = seen.copy()
    frontier = seen.copy()
    while frontier.any():
        nxt = np.any(adj & frontier[:, :, None], axis=1) & ~reached
        reached |= nxt
        frontier = nxt
    return reached.sum(axis=1)


class AssumptionWatch:
    """Runtime assurance beside the `SafetyMonitor`: every assumption the robust guarantee rests
    on, every sample, in simulation (against the truth) and in flight (against what can be known).

    Watched (each only where it applies): sensing connectivity (Assumption 2), the speed limit
    the margins assumed, ρ₁(t) against the true own-position error, ρ_track against how deep the
    estimates went into the robust discs (the overshoot it bounds: half the pair's depth for
    robot–robot), e_x(t), e_v(t) against the true human-estimate errors (e_v, with ``corners``,
    also against the velocity after each corner of the human's path before the next sample,
    where the held estimate is furthest from it), and in flight the own
    filter's consistency (normalised innovations) and a non-empty human set.  A failed
    deterministic assumption is an episode (events "assumption", phase start/end); a
    probabilistic bound is judged at the end.  `finish` gives `assumption_breaches` and the
    per-bound table for the metrics."""

    def __init__(self, sink: EventSink, R_s: float, speed_limit: Optional[float], rho_track: float,
                 watch_own: bool, watch_human: bool, rho1_probability: Optional[float],
                 own_correlation_steps: float = 1.0, watch_sensing: bool = True, block: int = 1):
        self.sink = sink
        self.block = max(1, int(block))
        self._pending: list[tuple] = []
        self.R_s, self.U, self.rho_track = float(R_s), speed_limit, float(rho_track)
        self.watch_own, self.watch_human, self.watch_sensing = watch_own, watch_human, watch_sensing
        self.bounds: dict[str, BoundRecord] = {}
        self.open: dict[str, AssumptionEpisode] = {}
        self.episodes: list[AssumptionEpisode] = []
        if watch_sensing:
            self._bound("sensing", "robots out of reach of the human's information (Assumption 2: none)", "robots")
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
        # (path, dt): the human's known path, whose corners change v_h before the next sample
        self.corners: Optional[tuple[Any, float]] = None

    def _bound(self, name: str, what: str, unit: str, p: Optional[float] = None, corr: float = 1.0) -> None:
        self.bounds[name] = BoundRecord(name, what, unit, p, corr)

    def _deterministic(self, t: float, name: str, over: NDArray, values: NDArray, bounds: NDArray,
                       detail: str = "") -> None:
        """Open an episode when a deterministic bound first fails, close it when it holds again."""
        values, bounds = np.atleast_1d(values), np.atleast_1d(bounds)
        self._episodes(np.array([float(t)]), name, np.atleast_1d(over)[None, :], values[None, :], bounds[None, :],
                       lambda i: detail)

    def _episodes(self, ts: NDArray, name: str, over: NDArray, values: NDArray, bounds: NDArray,
                  detail: Callable[[int], str]) -> None:
        """`_deterministic` over T steps in order (over, values, bounds (T, m)); detail(step) the
        words for an episode that opens at that step."""
        failing = over.any(axis=1)
        if not failing.any() and name not in self.open:
            return
        values, bounds = np.broadcast_arrays(values, bounds)
        ratio = np.where(over, values / np.maximum(bounds, 1e-300), -np.inf)
        for i in range(len(ts)):
            if failing[i]:
                k = int(np.argmax(ratio[i]))  # the first of the worst offenders
                ep = self.open.get(name)
                if ep is None:
                    ep = AssumptionEpisode(name, float(ts[i]), float(values[i, k]), float(bounds[i, k]),
                                           detail=detail(i))
                    self.open[name] = ep
                    self.fresh.append(ep)
                    self.sink({"event": "assumption", "phase": "start", "bound": name, "t_start": ep.t_start,
                               "value": ep.worst, "limit": ep.bound, "message": ep.describe()})
                elif values[i, k] / max(bounds[i, k], 1e-300) > ep.worst / max(ep.bound, 1e-300):
                    ep.worst, ep.bound = float(values[i, k]), float(bounds[i, k])
            elif name in self.open:
                self._close(name, float(ts[i]))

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
               depth: Optional[tuple[NDArray, NDArray, NDArray]] = None,
               law_state: Optional[tuple[NDArray, NDArray, Any]] = None) -> None:
        """One sample: x the true (simulation) or measured (flight) positions, xh, vh the human's
        true state where known; the estimates and the bounds in force at this step.  depth: how
        deep the law's positions are in the robust discs (`estimate_depths`), or law_state =
        (the law's positions, the human estimates, the law's BarrierParams) to compute it from.

        Judged every `block` samples (one by default: at once, as a flight needs it to react;
        a simulation, which does not act on the watch, judges 64 at a time in arrays, and
        `flush`, `take_fresh` and `finish` judge what is pending first).  The arrays must not be
        changed by the caller afterwards."""
        if law_state is not None:
            law_x, law_h, p = law_state
            law_state = (law_x, law_h, (p.d_s, p.d_s_h, p.R, tuple(p.x0)))
        self._pending.append((t, x, xh, u_cmd, x_hat, rho1, human_hat, human_vel_hat, vh, e_x, e_v, depth, law_state))
        if len(self._pending) >= self.block:
            self.flush()

    def flush(self) -> None:
        """Judge the pending samples, in the order they came (see `sample`)."""
        rows, self._pending = self._pending, []
        if not rows:
            return
        ts = np.array([r[0] for r in rows], float)
        x = np.array([r[1] for r in rows], float)
        xh = np.array([r[2] for r in rows], float)
        T, n = x.shape[:2]
        nan = np.full((T, n), np.nan)
        if self.watch_sensing:
            reached = sensing_reached(x, xh, self.R_s)
            missing = (n - reached).astype(float)[:, None]
            self._judge(ts, "sensing", missing, np.zeros((T, 1)), np.ones(T, bool),
                        lambda i: f"the human's information reaches {reached[i]} of {n} robots (R_s = {self.R_s:g} m)")
        if self.U is not None:
            judged, u = self._given(rows, 3)
            speed = nan.copy()
            speed[judged] = _norms(u)
            self._judge(ts, "speed", speed, np.where(judged[:, None], self.U, np.nan), judged)
        if self.watch_own:
            judged, x_hat = self._given(rows, 4, also=5)
            err, rho1 = nan.copy(), nan.copy()
            err[judged] = _norms(x[judged] - x_hat)
            rho1[judged] = self._per_robot([rows[i][5] for i in np.flatnonzero(judged)], n)
            self._judge(ts, "rho1", err, rho1, judged, deterministic=self.bounds["rho1"].probability is None)
        if self.rho_track > 0:
            vals, judged = self._depth_rows(rows, n)
            if vals is not None:
                self._judge(ts, "rho_track", vals, np.where(judged[:, None], self.rho_track, np.nan), judged)
        if self.watch_human:
            self._judge_human(rows, ts, xh, n, nan)

    @staticmethod
    def _given(rows: list[tuple], col: int, also: Optional[int] = None) -> tuple[NDArray[np.bool_], NDArray]:
        """Which rows give column `col` (and column `also`): the steps at which a bound is judged;
        and those rows' values of `col` stacked (k, N, 2)."""
        judged = np.array([r[col] is not None and (also is None or r[also] is not None) for r in rows], bool)
        return judged, np.array([r[col] for r, j in zip(rows, judged) if j], float).reshape(-1, *np.shape(rows[0][1]))

    @staticmethod
    def _per_robot(values: list, n: int) -> NDArray:
        """(k, N): per-robot values, each given as one number for every robot or one per robot."""
        if all(np.ndim(v) == 0 for v in values):
            return np.broadcast_to(np.array(values, float)[:, None], (len(values), n))
        return np.array([np.broadcast_to(np.asarray(v, float), (n,)) for v in values], float).reshape(-1, n)

    def _depth_rows(self, rows: list[tuple], n: int) -> tuple[Optional[NDArray], NDArray[np.bool_]]:
        """What ρ_track bounds per step: half each pair's depth, each robot's human and disc depth."""
        got = [i for i, r in enumerate(rows) if r[11] is not None or r[12] is not None]
        judged = np.zeros(len(rows), bool)
        judged[got] = True
        if not got:
            return None, judged
        per_step: dict[int, NDArray] = {}
        computed = [i for i in got if rows[i][11] is None]
        if computed:
            lx = np.array([rows[i][12][0] for i in computed], float)
            lh = np.array([rows[i][12][1] for i in computed], float)
            d_s, d_h, R = (np.array([rows[i][12][2][j] for i in computed], float) for j in range(3))
            x0 = np.array([rows[i][12][2][3] for i in computed], float)
            pair, human, disc = depths_batch(lx, lh, d_s, d_h, R, x0)
            for j, i in enumerate(computed):
                per_step[i] = np.concatenate([pair[j] / 2.0, human[j], disc[j]])
        for i in got:
            if rows[i][11] is not None:
                pair, human, disc = rows[i][11]
                per_step[i] = np.concatenate([np.atleast_1d(pair) / 2.0, np.atleast_1d(human), np.atleast_1d(disc)])
        width = max(len(v) for v in per_step.values())
        out = np.full((len(rows), width), np.nan)
        for i, v in per_step.items():
            out[i, :len(v)] = v
        return out, judged

    def _judge_human(self, rows: list[tuple], ts: NDArray, xh: NDArray, n: int, nan: NDArray) -> None:
        """e_x(t), e_v(t) against the true human-estimate errors of the robots that have an estimate."""
        have_x = [i for i, r in enumerate(rows) if r[6] is not None and r[9] is not None]
        err_x, bnd_x = nan.copy(), nan.copy()
        if have_x:
            hh = np.array([rows[i][6] for i in have_x], float)
            err_x[have_x] = _norms(hh - xh[have_x][:, None, :])
            bnd_x[have_x] = np.array([rows[i][9] for i in have_x], float)[:, None]
        judged = np.zeros(len(rows), bool)
        judged[have_x] = True
        self._judge(ts, "e_x", err_x, np.where(np.isnan(err_x), np.nan, bnd_x), judged)
        have_v = [i for i in have_x if rows[i][8] is not None and rows[i][7] is not None and rows[i][10] is not None]
        err_v, bnd_v = nan.copy(), nan.copy()
        if have_v:
            hv = np.array([rows[i][7] for i in have_v], float)
            vh = np.array([rows[i][8] for i in have_v], float)
            err_v[have_v] = _norms(hv - vh[:, None, :])
            bnd_v[have_v] = np.array([rows[i][10] for i in have_v], float)[:, None]
            if self.corners is not None:
                err_v[have_v] = np.fmax(err_v[have_v], self._error_after_corners(ts[have_v], hv))
        judged = np.zeros(len(rows), bool)
        judged[have_v] = True
        self._judge(ts, "e_v", err_v, np.where(np.isnan(err_v), np.nan, bnd_v), judged)

    def _error_after_corners(self, ts: NDArray, hv: NDArray) -> NDArray:
        """Per sample and robot, the largest ‖v_h − v̂_h‖ just after a corner of the human's path
        before the next sample (v̂_h held over the step, as the law and the QP hold it); NaN
        where the step holds no corner."""
        path, dt = self.corners
        out = np.full(hv.shape[:2], np.nan)
        for c in path.times[(path.times >= ts.min()) & (path.times < ts.max() + dt)]:
            rows = (ts <= c) & (c < ts + dt)
            if rows.any():
                out[rows] = np.fmax(out[rows], _norms(hv[rows] - path.state(float(c) + 1e-9)[1]))
        return out

    def _judge(self, ts: NDArray, name: str, values: NDArray, bounds: NDArray, judged: NDArray[np.bool_],
               detail: Callable[[int], str] = lambda i: "", deterministic: bool = True) -> None:
        """Count the judged steps of one bound and, for a worst case, open and close its episodes."""
        if not judged.any():
            return
        over = self.bounds[name].observe_block(ts[judged], values[judged], bounds[judged])
        if deterministic:
            steps = np.flatnonzero(judged)
            self._episodes(ts[judged], name, over, np.where(np.isfinite(values[judged]), values[judged], 0.0),
                           bounds[judged], lambda i: detail(int(steps[i])))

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
        self.flush()
        ep = AssumptionEpisode(name, t, float(value), float(bound), t, detail)
        self.episodes.append(ep)
        self.fresh.append(ep)
        self.sink({"event": "assumption", "phase": "point", "bound": name, "t_start": t, "t_end": t,
                   "value": ep.worst, "limit": ep.bound, "message": ep.describe()})

    def take_fresh(self) -> list[AssumptionEpisode]:
        """The episodes opened since the last call (a flight reacts to each as on_violation says)."""
        self.flush()
        out, self.fresh = self.fresh, []
        return out

    def finish(self, t: float) -> dict[str, Any]:
        """Close what is open, judge the probabilistic bounds; the outcome's assurance part."""
        self.flush()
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
        # in time, and of two that began together the one that ended first (then by name): the
        # same order whether the samples were judged one by one or in blocks
        eps = sorted(self.episodes, key=lambda e: (e.t_start, math.inf if e.t_end is None else e.t_end, e.name))
        out: dict[str, Any] = {"assumption_breaches": len(eps),
                               "bounds": {k: r.summary() for k, r in self.bounds.items()}}
        if eps:
            out["first_assumption_breach"] = eps[0].describe()
        return out


def estimate_depths(x_hat: NDArray, human_hat: NDArray, params: Any) -> tuple[NDArray, NDArray, NDArray]:
    """How deep the estimates are inside the law's robust discs (0 when outside): per pair
    d_s,robust − ‖x̂_i − x̂_j‖ (pairs within R_s), per robot d_s,h,robust − ‖x̂_i − x̂_h‖ and
    ‖x̂_i − x0‖ − R_robust.  What ρ_track bounds (the overshoot after the law turns a robot)."""
    one = np.ones(1)
    pair, human, disc = depths_batch(np.asarray(x_hat, float)[None], np.asarray(human_hat, float)[None],
                                     params.d_s * one, params.d_s_h * one, params.R * one,
                                     np.asarray(params.x0, float)[None])
    return pair[0], human[0], disc[0]


def depths_batch(x_hat: NDArray, human_hat: NDArray, d_s: NDArray, d_s_h: NDArray, R: NDArray,
                 x0: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """`estimate_depths` for T steps at once: x_hat, human_hat (T, N, 2), the law's d_s, d_s_h, R
    (T,) and x0 (T, 2) of each step; returns pair (T, N(N−1)/2), human (T, N), disc (T, N)."""
    diff = x_hat[:, :, None, :] - x_hat[:, None, :, :]
    dist = np.sqrt(np.einsum("tijk,tijk->tij", diff, diff))
    iu = np.triu_indices(x_hat.shape[1], 1)
    pair = np.maximum(d_s[:, None] - dist[:, iu[0], iu[1]], 0.0)
    dh = _norms(np.where(np.isfinite(human_hat), human_hat, np.inf) - x_hat)
    human = np.maximum(d_s_h[:, None] - dh, 0.0)
    human = np.where(np.isfinite(human), human, 0.0)
    disc = np.maximum(_norms(x_hat - x0[:, None, :]) - R[:, None], 0.0)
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
    watch = AssumptionWatch(sink, scenario.get("barrier.R_s"), scenario.speed_limit,
                            rho_track if math.isfinite(rho_track) else 0.0,
                            watch_own=stack.own_kind != "truth" and robust and not flight,
                            watch_human=stack.human_kind not in ("truth", "lowpass") and stack.e_x is not None,
                            rho1_probability=p_own, own_correlation_steps=corr,
                            watch_sensing=stack.human_kind != "truth", block=1 if flight else SIMULATION_BLOCK)
    # A simulated human walks the scenario's path: e_v is watched up to the next sample where the
    # estimator's bound claims it (the active–passive worst case takes the corners as jumps, the
    # set's radius is grown over the hold); raw measurements bound the error at the sample only.
    if not flight and stack.human_kind in ("active-passive", "set-membership"):
        watch.corners = (scenario.human_path, float(scenario.get("dt")))
    return watch
