"""Closed-loop simulation of N robots around a moving human.

Every dt the robots take the measurements of Assumption 1 (own position + N(0, Σ_ε);
human position and velocity + uniform ±Δ_p, ±Δ_v per coordinate and robot) and their
estimators update.  The robots move by the scenario's vehicle model
(`estimation.vehicle`, the ``[vehicle]`` table):

* the paper's single integrator (1) (the default): between samples the law is evaluated
  continuously, as in the paper's continuous-time analysis, on the estimates propagated
  with the command (x̂̇ = u, the prediction of (26)), and the true positions follow
  ẋ_i = u_i.  The interval is split into substeps so that no robot covers more than a
  fraction κ (`integration.kappa`) of its distance to the nearest barrier of the law in
  one substep: the step shrinks as a barrier nears, and a fixed step that jumps across
  a barrier cannot happen.  When that bound falls below `integration.min_substep` the
  run stops as stiff.  Substeps also end at the human path's corners, where v_h jumps,
  however close together they are (a recorded path's jittered rows): a substep shortened
  by a corner is the path's sampling, not stiffness.
* an identified lag: as in flight, the command is computed once per sample and held
  (a velocity setpoint every dt); the vehicles respond through their dead time and
  modes, with the wander moving them and the reported position's own error in what they
  measure (own measurement = reported position + N(0, Σ_ε)).  The interval is split into
  fixed substeps of at most `ZOH_SUBSTEP` for the true distances' minima.

A run whose estimates leave the barriers' domain stops with a report (time, robot,
constraint) and keeps everything logged up to then.  Deterministic for a given seed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray

from estimation import human_measurements, own_measurements
from estimation.measurements import noise_factor, row_norms
from estimation.vehicle import VehicleDynamics
from safety import BarrierDomainError, barrier_distances, constraint_value

from . import __version__, fastloop
from .fastloop import _substep_bound
from .log import LogWriter, MemoryLog, write_json_atomic
from .metrics import compute_metrics
from .monitor import RunWatch
from .progress import progress_bar
from .scenario import Scenario
from .signals import interruption_of, is_interruption
from .stack import ControlStack


@dataclass
class SimResult:
    """Outcome of one run: metrics (as in metrics.json), the arrays of the log, the outcome."""

    metrics: dict[str, Any]
    arrays: dict[str, NDArray]
    meta: dict[str, Any]
    outcome: dict[str, Any] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return bool(self.outcome.get("completed"))


class Sensors:
    """Measurements of Assumption 1 (estimation.measurements) for one run: own position +
    N(0, Σ_ε); the human's position and velocity + uniform ±Δ_p, ±Δ_v per coordinate for the
    robots within R_s of the human (NaN rows for the others: they are passive).  Each sample
    is dropped (NaN) with probability `noise.dropout`.  A 'truth' estimator gets exact,
    complete samples.  The scenario's numbers are read once per run."""

    def __init__(self, scenario: Scenario, noise_free: tuple[bool, bool]):
        self.own_free, self.human_free = noise_free
        self.sigma = scenario.sigma_eps
        self.factor = noise_factor(self.sigma) if self.sigma.any() else None
        self.delta_p, self.delta_v = scenario.get("noise.delta_p"), scenario.get("noise.delta_v")
        self.R_s, self.dropout = scenario.get("barrier.R_s"), scenario.get("noise.dropout")

    def __call__(self, rng: np.random.Generator, x: NDArray, xh: NDArray, vh: NDArray,
                 x_reported: Optional[NDArray] = None) -> tuple[NDArray, NDArray, NDArray]:
        """(z_own, z_hpos, z_hvel) at true positions x.  x_reported: what the vehicle's
        autopilot reports as its position (the true x plus its own error,
        `VehicleDynamics.reported_position`); the own measurement is that plus Σ_ε."""
        n = len(x)
        base = x if x_reported is None else x_reported
        if self.own_free:
            z_own = x.copy()
        else:
            z_own = base.copy() if self.factor is None else own_measurements(rng, base, self.sigma, self.factor)
        if self.human_free:
            z_hp, z_hv = np.empty((n, 2)), np.empty((n, 2))
            z_hp[:], z_hv[:] = xh, vh
        else:
            z_hp, z_hv = human_measurements(rng, xh, vh, x, self.delta_p, self.delta_v, self.R_s)
        if self.dropout > 0:
            lost = rng.random((3, n)) < self.dropout
            z_own[lost[0] & ~np.bool_(self.own_free)] = np.nan
            z_hp[lost[1] & ~np.bool_(self.human_free)] = np.nan
            z_hv[lost[2] & ~np.bool_(self.human_free)] = np.nan
        return z_own, z_hp, z_hv


ZOH_SUBSTEP = 0.01  # [s] largest substep of a lag vehicle's interval (true-distance minima)


class _Interval:
    """Integrates one sampling interval [t, t + dt] in substeps (see the module docstring)."""

    def __init__(self, scenario: Scenario, stack: ControlStack, vehicles: VehicleDynamics, watch: RunWatch):
        self.s, self.stack, self.vehicles, self.watch = scenario, stack, vehicles, watch
        self.kappa = scenario.get("integration.kappa")
        self.h_min = scenario.get("integration.min_substep")
        self.x0 = np.asarray(scenario.get("workspace.x0"), float)
        self.held = not vehicles.model.is_integrator  # a lag vehicle gets one setpoint per sample
        self.now = 0.0

    def run(self, t: float, dt: float) -> tuple[NDArray, Any, dict]:
        """Move the robots over the interval; returns (positions, the step's first output, extras)."""
        path = self.s.human_path
        breaks = list(path.knot_times_after(t, t + dt)) + [t + dt]
        tau, first, n_sub = 0.0, None, 0
        x = self.vehicles.x
        mins = None
        while t + tau < t + dt - 1e-12:
            if first is None or not self.held:
                self.now = t + tau  # when a BarrierDomainError arises, this is its time
                out = self.stack.command()  # the stack's clock already stands at t + τ (advance below)
                first = first or out
                self.vehicles.command(out.u_cmd)
            h = self._substep(t, tau, dt, breaks, out)
            x = self.vehicles.advance(h)
            if not self.held:
                self.stack.advance(out.u_cmd, h)
            tau += h
            n_sub += 1
            xh, _ = path.state(t + tau)
            dr, dh, rad = barrier_distances(x, xh, self.x0)
            self.watch.substep(t + tau, x, xh, dr, dh, rad, lambda: self.stack.estimates()[:2])
            # the first substep's distances are the minima so far (min(∞, d) = d, max(0, r) = r ≥ 0)
            mins = [dr, dh, rad] if mins is None else [np.minimum(mins[0], dr), np.minimum(mins[1], dh),
                                                        np.maximum(mins[2], rad)]
        if self.held:  # one prediction over the sample: the filter's own steps are exact for a held setpoint
            self.stack.advance(first.u_cmd, dt)
        extras = {"min_dist_robot": mins[0], "min_dist_human": mins[1], "max_radius": mins[2], "substeps": n_sub}
        return x, first, extras

    def _substep(self, t: float, tau: float, dt: float, breaks: list[float], out: Any) -> float:
        left = t + dt - (t + tau)
        if self.held or not self.stack.started:  # holding before the first samples: nothing moves
            if not self.stack.started:
                return next(b for b in breaks if b > t + tau + 1e-12) - (t + tau)
            return min(left, dt / math.ceil(dt / ZOH_SUBSTEP - 1e-9))
        h_bar = _substep_bound(np.ascontiguousarray(out.u_cmd, dtype=float), self.stack.margins(), self.kappa)
        if h_bar < self.h_min:  # the barriers ask for a smaller step than allowed: stiff
            raise _Stiff(t + tau, h_bar, int(np.argmin(self.stack.margins())))
        # A knot of the human's path (a recorded path's next row, jittered) may end a substep
        # as early as it likes: that is the path's sampling, not stiffness.
        t_next = next(b for b in breaks if b > t + tau + 1e-12)
        return min(h_bar, t_next - (t + tau))


class _Stiff(Exception):
    def __init__(self, t: float, h: float, robot: int):
        super().__init__(f"t = {t:.4f} s: substep {h:.3g} s below integration.min_substep near robot {robot}")
        self.t, self.h, self.robot = t, h, robot


def simulate(scenario: Scenario, law: Optional[str] = None, seed: Optional[int] = None,
             out_dir: Optional[Path | str] = None, own: Optional[str] = None, human: Optional[str] = None,
             qp_filter: Any = None, progress: bool = False, compiled: bool = True) -> SimResult:
    """Run the closed loop; write the log, metrics.json (and nothing else) to out_dir if given.

    law: nominal | robust | robust+qp | qp (default: the scenario's); seed: overrides the
    scenario's; own/human: estimator names overriding the defaults (see analysis.stack);
    compiled: run the samples in compiled blocks where the set-up allows it (`analysis.fastloop`:
    the same numbers; False runs every sample through the general loop).
    """
    law = law or scenario.get("law")
    seed = scenario.get("seed") if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    stack = ControlStack(scenario, law, own, human, qp_filter=qp_filter)
    meta = {"scenario": scenario.name, "scenario_source": scenario.source, "scenario_sha256": scenario.digest(),
            "scenario_data": scenario.data, "law": law, "seed": seed, "formsafe_version": __version__,
            "n_robots": scenario.n_robots, "estimators": {"own": stack.own_kind, "human": stack.human_kind},
            "params": {"R": stack.params.R, "d_s": stack.params.d_s, "d_s_h": stack.params.d_s_h,
                       "R_z": stack.params.R_z, "R_s": stack.params.R_s, "delta": stack.params.delta,
                       "rho1": scenario.rho1}}
    log = LogWriter(Path(out_dir) / "log", meta) if out_dir is not None else MemoryLog(meta)
    t0 = time.perf_counter()
    watch = RunWatch(scenario, stack.params, log.event)
    watch.attach(scenario, stack)
    outcome = _loop(scenario, stack, rng, log, progress, seed, watch, compiled)
    outcome.update(watch.finish(float(outcome.get("t_end", 0.0))))
    outcome["wall_time_s"] = time.perf_counter() - t0
    log.close(outcome)
    if out_dir is not None:
        from .log import read_log

        _, arrays = read_log(Path(out_dir) / "log")
    else:
        arrays = log.arrays()
    metrics = compute_metrics(scenario, law, seed, arrays, outcome)
    if out_dir is not None:
        write_json_atomic(Path(out_dir) / "metrics.json", metrics)
    return SimResult(metrics=metrics, arrays=arrays, meta=log.meta, outcome=outcome)


def vehicle_rng(seed: int) -> np.random.Generator:
    """The vehicles' own random stream (wander, reported-position error), apart from the
    measurements' so that the paper's integrator draws exactly what it always drew."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E41C1E]))


def _loop(scenario: Scenario, stack: ControlStack, rng: np.random.Generator, log: Any, progress: bool,
          seed: int, watch: RunWatch, compiled: bool = True) -> dict:
    dt, duration = scenario.get("dt"), scenario.get("duration")
    n_steps = int(round(duration / dt))
    vehicles = VehicleDynamics(scenario.vehicle, scenario.initial_positions, vehicle_rng(seed))
    interval = _Interval(scenario, stack, vehicles, watch)
    bar = _progress(n_steps, progress, scenario.name)
    sensors = Sensors(scenario, stack.noise_free)
    offsets = scenario.offsets
    blocks, tried = None, not compiled  # analysis.fastloop, once the stack has started
    k = 0
    try:
        while k < n_steps:
            measured = None
            if blocks is not None and not watch.monitor.open:
                k_next, status, fields, measured = blocks.run(k, min(n_steps, k + fastloop.BLOCK))
                _record_block(fields, k, dt, stack, offsets, log, watch, bar)
                k = k_next
                if status == fastloop.DONE:
                    continue  # else sample k is measured and its interval is the general loop's
            t = k * dt
            xh, vh = scenario.human_path.state(t)
            x = vehicles.x
            if measured is not None:
                z_own, z_hp, z_hv = measured
            else:
                z_own, z_hp, z_hv = sensors(rng, x, xh, vh, vehicles.reported_position)
                if k == 0:
                    stack.reset(z_own, z_hp, z_hv)
                    infeasible = _qp_infeasible_at_start(stack)
                    if infeasible is not None:
                        return infeasible
                else:
                    stack.measure(z_own, z_hp, z_hv, dt)
            if not tried and stack.started:
                blocks, tried = fastloop.start(scenario, stack, sensors, vehicles, rng, interval), True
            x_start, cov = x.copy(), stack.own.cov.copy()  # the covariance at t, before the prediction
            try:
                x, out, extras = interval.run(t, dt)
            except BarrierDomainError as exc:
                t = interval.now
                true, inside = constraint_value(exc, vehicles.x, scenario.human_path.state(t)[0], scenario.offsets,
                                                scenario.get("workspace.x0"))
                where = "inside it" if inside else "outside it too"
                return {"completed": False, "stop_reason": "barrier_domain", "t": t, "robot": exc.robot,
                        "constraint": exc.constraint, "other": exc.other, "value": exc.value, "limit": exc.limit,
                        "true_value": true, "true_inside": inside,
                        "message": f"t = {t:.3f} s: the estimates left the barriers' domain: {exc} (estimated); "
                                   f"the true positions give {true:.6g}, {where}", "steps": k, "t_end": t}
            except _Stiff as exc:
                return {"completed": False, "stop_reason": "stiff", "t": exc.t, "robot": exc.robot,
                        "message": str(exc), "steps": k, "t_end": t}
            goal = xh + offsets
            watch.sample(t + dt, t, out.u_cmd, out.human_vel_hat, row_norms(x_start - goal))
            if stack.started:
                _assure(watch, stack, t, x_start, xh, vh, out.u_cmd, out.x_hat, out.human_hat, out.human_vel_hat,
                        out.extras.get("x_pred", out.x_hat))
            log.append({"t": t, "x_true": x_start, "x_meas": z_own, "x_hat": out.x_hat, "x_cov": cov,
                        "rho1": np.full(len(x), stack.rho1), "e_x_bound": np.full(len(x), _num(stack.e_x)),
                        "e_v_bound": np.full(len(x), _num(stack.e_v)), "human_true": xh, "human_vel_true": vh,
                        "human_hat": out.human_hat, "human_vel_hat": out.human_vel_hat,
                        "goal_true": goal, **out.record(), **extras})
            if bar is not None:
                bar.update(1)
            k += 1
    except (KeyboardInterrupt, SystemError) as caught:
        if not is_interruption(caught):
            raise
        exc = interruption_of(caught)  # a Ctrl-C inside compiled code arrives wrapped in a SystemError
        return {"completed": False, "stop_reason": "interrupted", "message": f"interrupted ({_signal_name(exc)})",
                "steps": k, "t_end": k * dt, "exit_code": int(getattr(exc, "exit_code", 130))}
    finally:
        if bar is not None:
            bar.close()
    return {"completed": True, "stop_reason": None, "steps": n_steps, "t_end": n_steps * dt}


def _record_block(fields: dict[str, NDArray], k0: int, dt: float, stack: ControlStack, offsets: NDArray, log: Any,
                  watch: RunWatch, bar: Any) -> None:
    """Log, watch and assure the samples a compiled block ran, as the general loop does each."""
    rec = fastloop.block_records(fields, k0, dt, stack, offsets)
    count = len(rec["t"])
    if count == 0:
        return
    log.append_block(rec)
    d = rec["x_true"] - rec["goal_true"]
    goal_distance = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])  # row_norms of each sample
    watch.sample_block(rec["t"] + dt, rec["t"], rec["u_cmd"], rec["human_vel_hat"], goal_distance)
    for i in range(count):
        t = float(rec["t"][i])
        _assure(watch, stack, t, rec["x_true"][i], rec["human_true"][i], rec["human_vel_true"][i], rec["u_cmd"][i],
                rec["x_hat"][i], rec["human_hat"][i], rec["human_vel_hat"][i], rec["x_hat"][i])
    if bar is not None:
        bar.update(count)


def _num(v: Optional[float]) -> float:
    return math.nan if v is None else float(v)


def _assure(watch: RunWatch, stack: ControlStack, t: float, x: NDArray, xh: NDArray, vh: NDArray, u_cmd: NDArray,
            x_hat: NDArray, human_hat: NDArray, human_vel_hat: NDArray, x_law: NDArray) -> None:
    """The step's runtime-assurance check against the truth (`analysis.monitor.AssumptionWatch`);
    x_law: where the law kept the robots out of the robust discs (the estimates, or predicted)."""
    a = watch.assurance
    law_state = (x_law, human_hat, stack.params) if a.rho_track > 0 else None
    a.sample(t, x, xh, u_cmd, x_hat, stack.rho1, human_hat, human_vel_hat, vh, stack.e_x, stack.e_v,
             law_state=law_state)
    a.sample_nis(t, getattr(stack.own, "nis", None))
    a.sample_human_set(t, stack.human_set_bounds)


def _signal_name(exc: BaseException) -> str:
    """"Ctrl-C", or the signal's name when the CLI turned SIGTERM/SIGHUP into the same ending."""
    return getattr(exc, "signal_name", "Ctrl-C")


def _qp_infeasible_at_start(stack: ControlStack) -> Optional[dict]:
    """A QP law whose robust constraints cannot be met at t = 0 is reported before the run."""
    check = getattr(stack.qp_filter, "check_feasible", None)
    if check is None or not stack.started:
        return None
    x_hat, xh, vh = stack.estimates()
    report = check(x_hat, xh, vh)
    if report.feasible:
        return None
    return {"completed": False, "stop_reason": "qp_infeasible_at_start", "t": 0.0, "steps": 0,
            "outside": report.outside, "conflicts": report.conflicts, "message": str(report)}


def _progress(total: int, enabled: bool, name: str):
    return progress_bar(enabled, total, f"simulate {name}", "step")
