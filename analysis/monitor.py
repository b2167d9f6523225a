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
        return out
