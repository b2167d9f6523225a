"""One control step of a robot team: estimation → law → (optional QP filter) → command.

`ControlStack` is the object the simulator and the flight runtime share: they differ
only in where measurements come from and where commands go (DESIGN.md, "The data path
of one control step").  Estimators are chosen by name:

* own position: "kalman" (26), "kalman-q" (with process noise), "measurement"
  (raw measurement, propagated with u), "truth" (the simulator then feeds noise-free
  measurements);
* human: "active-passive" (17)–(23), "lowpass", "set-membership" (a certified set per
  sample, `estimation.set_membership`), "measurement", "truth".

With "set-membership" the robust law (27) and the QP filter use the set's per-step radii:
with ``barrier.human_margin = "estimator"`` the human's robust disc is d_s_h + ρ₁ + ρ_track +
e_x(t) (`_update_margin`: one robot's estimate error and overshoot, and the human's certified
e_x(t) over the hold, instead of a second robot's ρ₁ + ρ_track), and the QP's velocity ball
is e_v(t) (`_use_human_set`).

The nominal law (15) defaults to "truth" for both (Theorem 1 assumes perfect
knowledge); the robust laws use the scenario's `[estimation]` choice.  Explicit
arguments override both.

A vehicle that lags its command (a ``[vehicle]`` lag model) keeps moving toward a
barrier after the law has turned it round, by up to its tracking margin ρ_track
(`estimation.vehicle.tracking_margin`), and its estimate with it.  Inside a robust disc
the barrier (8)/(2) is undefined, so instead of stopping the run there the law is
evaluated with the disc radii relaxed to just inside the estimates (d_s′ = 0.999·the
smallest offending distance, R′ = 1.001·the largest offending radius): the offending
robots then sit at the relaxed barrier's edge, where ∇V_i is large and points out, and
the saturated command takes them out at the speed limit (logged as ``escape``).  The
band allowed is 2ρ_track for robot–robot and robot–human distances, ρ_track for the
disc; deeper, or for an integrator (ρ_track = 0), the estimates have left the domain and
`BarrierDomainError` is raised as before.  The guarantee that remains is Assumption 3′:
d_s_robust ≥ d_s + 2ρ₁ + 2ρ_track (`formsafe certify` and `fly`'s checks say whether it
holds; barrier.lag_margins makes it the default).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np
from numpy.typing import NDArray

from safety import BarrierDomainError, BarrierParams, QPFilter, barrier_margins, domain_violations, goal_tracking_law
from safety.barriers import compile_kernels as _compile_barrier_kernels
from safety.laws import FormationController, LawOutput, saturate
from safety.qp_exact import compile_kernels as _compile_qp_kernels

from estimation import ConfigError

from .options import StackConfigError  # noqa: F401 - raised here, defined where the CLI catches it
from .scenario import LAWS, Scenario

QPHook = Callable[[NDArray, NDArray, NDArray, NDArray], tuple[NDArray, Any]]
QP_LAWS = ("robust+qp", "qp")


def compile_kernels() -> None:
    """The compiled helpers of the control step, compiled (or loaded from cache) once per process."""
    _compile_barrier_kernels()
    _compile_qp_kernels()


def make_qp_filter(scenario: Scenario, law: str) -> Optional[QPFilter]:
    """The QP safety filter of the laws 'robust+qp' and 'qp' (None for the gradient laws).

    Options come from the scenario's [qp] table (keys of `QPFilter`; `nominal_gain` is the
    'qp' law's goal-tracking gain and is not a filter option).  Defaults: e_v = √2·Δ_v
    (the per-coordinate bound Δ_v of Assumption 1 as a Euclidean ball) and the speed limit
    robots.max_speed when set."""
    if law not in QP_LAWS:
        return None
    return qp_filter_from(scenario, scenario.law_params(law))


def qp_filter_from(scenario: Scenario, params: BarrierParams) -> QPFilter:
    """The filter of the scenario's [qp] table for the given barrier parameters."""
    options = dict(scenario.data.get("qp") or {})
    gain = options.pop("nominal_gain", 1.0)
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not (0 < gain <= 1e4):
        raise ValueError(f"qp.nominal_gain = {gain!r}: the 'qp' law's goal-tracking gain, 0 < k ≤ 1e4")
    defaults = {"e_v": float(np.sqrt(2.0) * scenario.get("noise.delta_v")), "speed_limit": scenario.speed_limit}
    return QPFilter.from_options(params, options, **defaults)


@dataclass
class StepOutput:
    """What one control evaluation produced; `record()` gives its log fields."""

    u_cmd: NDArray[np.float64]
    u_law: NDArray[np.float64]
    V: NDArray[np.float64]
    x_hat: NDArray[np.float64]
    human_hat: NDArray[np.float64]
    human_vel_hat: NDArray[np.float64]
    extras: dict = field(default_factory=dict)

    def record(self) -> dict[str, NDArray]:
        return {"u_law": self.u_law, "u_cmd": self.u_cmd, "V": self.V, **self.extras}


def estimator_kinds(scenario: Scenario, law: str, own: Optional[str], human: Optional[str]) -> tuple[str, str]:
    """Which estimators run (see the module docstring for the rule)."""
    if law == "nominal":
        return own or "truth", human or "truth"
    return own or scenario.get("estimation.own"), human or scenario.get("estimation.human")


def check_stack(scenario: Scenario, law: Optional[str] = None, own: Optional[str] = None,
                human: Optional[str] = None) -> tuple[str, str, str]:
    """(law, own, human estimator) of a stack, or `StackConfigError` for a choice the scenario's
    own validation cannot see (a law or an estimator given on the command line): simulate and
    campaign call it before any run, so that no trial runs into it."""
    from .estimators import runs_vehicle_filter  # here: `estimator_kinds` alone (certify) loads no estimator

    law = law or scenario.get("law")
    if law not in LAWS:
        raise StackConfigError(f"law {law!r}: must be one of {', '.join(LAWS)}")
    own_kind, human_kind = estimator_kinds(scenario, law, own, human)
    if scenario.get("control.wander_compensation") and not runs_vehicle_filter(own_kind, scenario.data):
        raise StackConfigError("control.wander_compensation needs the vehicle-model filter (estimation.own = "
                               "\"kalman\" with a [vehicle] lag model or wander): it sends the filter's wander "
                               f"estimate, and the own-position estimator here is {own_kind!r}"
                               + (" (the nominal law's default: give --own-estimator kalman)" if law == "nominal"
                                  and own is None else ""))
    if scenario.get("control.predict") and not runs_vehicle_filter(own_kind, scenario.data):
        raise StackConfigError("control.predict needs the vehicle-model filter (estimation.own = \"kalman\" with a "
                               "[vehicle] lag model): it predicts with the model's dead time; the own-position "
                               f"estimator here is {own_kind!r}" + (" (the nominal law's default: give "
                               "--own-estimator kalman)" if law == "nominal" and own is None else ""))
    return law, own_kind, human_kind


class ControlStack:
    """Estimators, the gradient law and an optional QP filter for N robots."""

    def __init__(self, scenario: Scenario, law: Optional[str] = None, own: Optional[str] = None,
                 human: Optional[str] = None, qp_filter: Optional[QPHook] = None):
        compile_kernels()  # before any real-time use: the first call would otherwise compile
        self.scenario = scenario
        self.law, self.own_kind, self.human_kind = check_stack(scenario, law, own, human)
        self.params: BarrierParams = scenario.law_params(self.law)
        self.max_speed = scenario.speed_limit
        tracking = scenario.tracking_margin()
        self.escape_band = tracking.rho if np.isfinite(tracking.rho) else 0.0
        self.controller = FormationController(self.params, scenario.offsets, max_speed=None,
                                             gain=scenario.get("control.gain"))
        from .estimators import human_estimator, own_estimator

        n, dt = scenario.n_robots, scenario.get("dt")
        self.own = own_estimator(self.own_kind, scenario.data, n, dt)
        self.human = human_estimator(self.human_kind, scenario.data, n)
        self._init_human_set(scenario, dt)
        self.rho1 = scenario.rho1
        self._design_e = self._design_human_bounds()  # a constant of the run: computed once, read every step
        self.e_x, self.e_v = self._design_e
        self.qp_filter = qp_filter if qp_filter is not None else make_qp_filter(scenario, self.law)
        self.nominal_gain = float((scenario.data.get("qp") or {}).get("nominal_gain", 1.0))
        self._since_update = 0.0
        self.started = False
        self._first = np.full((scenario.n_robots, 2), np.nan)
        self.predict = bool(scenario.get("control.predict"))
        if self.predict and not hasattr(self.own, "predicted_mean"):
            raise StackConfigError("control.predict needs the vehicle-model filter (estimation.own = \"kalman\" with a "
                                   f"[vehicle] lag model): it predicts with the model's dead time; the own-position "
                                   f"estimator here is {self.own_kind!r}")
        self.compensate_wander = bool(scenario.get("control.wander_compensation"))

    @property
    def noise_free(self) -> tuple[bool, bool]:
        """(own, human): whether each estimator expects perfect measurements (the 'truth' choice)."""
        return self.own_kind == "truth", self.human_kind == "truth"

    def reset(self, z_own: NDArray, z_hpos: NDArray, z_hvel: NDArray) -> None:
        """Start from the first samples: x̂_i(0) = x̄_i(0) (26).  A robot whose first own sample
        was dropped has no estimate to start from: the team holds (zero command, `started`
        false) and each robot takes its first finite sample as it comes (`measure`), until
        every robot has one and some robot has sampled the human."""
        self._first = np.full((len(z_own), 2), np.nan)
        self.started = False
        self._since_update = 0.0
        self._try_start(z_own, z_hpos, z_hvel)

    def _try_start(self, z_own: NDArray, z_hpos: NDArray, z_hvel: NDArray) -> None:
        z_own = np.asarray(z_own, float)
        ok = np.all(np.isfinite(z_own), axis=1)
        self._first[ok] = z_own[ok]
        hp, hv = np.asarray(z_hpos, float), np.asarray(z_hvel, float)
        seen = np.all(np.isfinite(hp), axis=1) & np.all(np.isfinite(hv), axis=1)
        if not (np.all(np.isfinite(self._first)) and seen.any()):
            return
        self.own.reset(self._first)
        self.human.reset(hp, hv, self.own.mean)
        self.started = True
        self._since_update = 0.0
        self._update_margin()  # the margins of the first sample, not the design values
        self._use_human_set()

    def measure(self, z_own: NDArray, z_hpos: NDArray, z_hvel: NDArray, dt: float) -> None:
        """Feed one sample of every measurement (NaN rows are dropped samples)."""
        if not self.started:
            self._try_start(z_own, z_hpos, z_hvel)
            return
        self.own.update(z_own)
        self.human.update(z_hpos, z_hvel, self.own.mean, dt)
        self._since_update = 0.0
        self._update_margin()
        self._use_human_set()

    def _design_human_bounds(self) -> tuple[Optional[float], Optional[float]]:
        """e_x, e_v of the human estimator in use (`analysis.budget`), None where it certifies none
        (perfect knowledge needs none; the low-pass filter has no certified bound)."""
        if self.human_kind == "truth":
            return 0.0, 0.0
        if self.human_kind == "lowpass":
            return None, None
        eb = self.scenario.human_error(self.human_kind)
        return eb.e_x, eb.e_v

    def _human_bounds_now(self) -> tuple[Optional[float], Optional[float]]:
        """The human estimator's per-step certified bounds when it has them (a set-membership
        set's radii), else the design values."""
        bound = getattr(self.human, "error_bounds", None)
        if callable(bound):
            got = bound()
            if got is not None:
                return float(got[0]), float(got[1])
        return self._design_e

    def _update_margin(self) -> None:
        """With a Kalman filter whose margin is "filter", ρ₁(t) follows Σ(t), and with a human
        estimator that certifies a per-step error e_x(t) (barrier.human_margin = "estimator"),
        the robot–human distance follows it: the robust law's R_robust, d_s_robust and d_s,h,robust
        are recomputed from them (Assumptions 3–4); a given d_s_robust stays fixed.  The QP filter
        keeps the constant margin it was built with (the larger one)."""
        self.e_x, self.e_v = self._human_bounds_now()
        if self.law == "nominal":
            return
        config = getattr(self.own, "config", None)
        per_step_human = (self.scenario.get("barrier.human_margin") == "estimator"
                          and callable(getattr(self.human, "error_bounds", None)))
        filter_margin = getattr(config, "margin", "paper") == "filter"
        if not (filter_margin or per_step_human):
            return
        if filter_margin:
            self.rho1 = float(self.own.rho1())
        self.params = self.scenario.robust_params(self.rho1, self.e_x if per_step_human else None)
        self.controller.params = self.params

    # --- the set-membership estimator's per-step radii (see the module docstring) ---------------
    def _init_human_set(self, scenario: Scenario, dt: float) -> None:
        """Check what the set-membership estimator needs of the scenario (also when it is chosen
        on the command line: `check_set_membership`) and keep what `_use_human_set` needs."""
        self._human_set = self.human_kind == "set-membership"
        self._human_e = (np.nan, np.nan, np.nan)
        if not self._human_set:
            return
        from .estimators import check_set_membership

        try:
            check_set_membership(scenario.data, scenario.human_path, float(dt))
        except ConfigError as err:
            raise StackConfigError(f"{scenario.source}: {err}") from None
        self._d_h_nominal = scenario.nominal_params().d_s_h

    def _use_human_set(self) -> None:
        """The QP's velocity ball e_v(t) over the hold of one dt and, with barrier.human_margin =
        "estimator", its human disc the law's (`_update_margin` set it from e_x(t) over the hold),
        from the set after this sample."""
        if not self._human_set:
            return
        e_x, e_v = self.human.bounds()
        e_x_hold, e_v_hold = self.human.error_bounds()
        self._human_e = (e_x, e_v, e_x_hold)
        if self.law == "nominal":  # (15) assumes perfect knowledge: the set is logged, not used
            return
        qp = self.qp_filter
        if isinstance(qp, QPFilter):
            qp.e_v = e_v_hold  # the ball holds v_h until the next sample, corners included
            if self.scenario.get("barrier.human_margin") == "estimator":
                qp.params = qp.params.with_(d_s_human=self.params.d_s_h)

    @property
    def human_set_bounds(self) -> Optional[dict[str, float]]:
        """The set-membership estimator's radii after the last sample: e_x, e_v (certified at
        the sample), e_x_hold (over the step, what the law and the QP use) and whether the
        samples agreed with the set; None for the other estimators or before the first sample."""
        if not self._human_set or not self.started:
            return None
        e_x, e_v, e_x_hold = self._human_e
        return {"e_x": e_x, "e_v": e_v, "e_x_hold": e_x_hold, "consistent": bool(self.human.consistent)}

    def _human_set_record(self) -> dict[str, Any]:
        """The log fields of the set's radii (none for the other estimators)."""
        b = self.human_set_bounds
        if b is None:
            return {}
        return {"human_e_x": b["e_x"], "human_e_v": b["e_v"], "human_e_x_hold": b["e_x_hold"],
                "human_set_consistent": b["consistent"], "d_s_h_law": self.params.d_s_h}

    def estimates(self, tau: float = 0.0) -> tuple[NDArray, NDArray, NDArray]:
        """(x̂, x̂_h, v̂_h) now, with the human estimate extrapolated over the time since the last
        sample (`advance` keeps that time) and τ seconds beyond it."""
        vh = self.human.velocity
        return self.own.mean, self.human.position + vh * (self._since_update + tau), vh

    def command(self, tau: float = 0.0) -> StepOutput:
        """The law (15)/(27) at the current estimates, then the QP filter, then saturation (a
        zero command, "holding", before every robot has its first sample: see `reset`).
        Raises `BarrierDomainError` when the estimates leave the barriers' domain."""
        if not self.started:
            n = len(self._first)
            nan = np.full((n, 2), np.nan)
            return StepOutput(np.zeros((n, 2)), np.zeros((n, 2)), np.full(n, np.nan), self._first.copy(), nan, nan,
                              {"holding": np.ones(n, bool), "saturated": np.zeros(n, bool)})
        x_hat, xh, vh = self.estimates(tau)
        x_law, xh_law = self.law_positions(x_hat, xh, vh)
        out = self._law(x_law, xh_law, vh)
        u, extras = out.u, {}
        if self.qp_filter is not None:
            u, info = self.qp_filter(x_law, xh_law, vh, out.u)
            extras = info if isinstance(info, dict) else getattr(info, "record", lambda: {})()
        if self.predict:
            extras["x_pred"] = x_law
        if self.compensate_wander:
            u = u + self.own.wander_estimate  # the law's u is the velocity wanted; PX4 adds −w to what it is sent
        u, sat = saturate(u, self.max_speed)
        extras["saturated"] = sat
        extras["escape"] = out.escape if len(out.escape) else np.zeros(len(u), bool)
        extras["holding"] = np.zeros(len(u), bool)
        extras.update(self._human_set_record())
        return StepOutput(u, out.u, out.V, x_hat.copy(), xh.copy(), vh.copy(), extras)

    def law_positions(self, x_hat: NDArray, xh: NDArray, vh: NDArray) -> tuple[NDArray, NDArray]:
        """Where the law and the QP act: the estimates, or with ``control.predict`` the robots'
        positions the vehicle filter predicts for t + θ and the human's extrapolated as far (the
        goals move with it), so that a command is judged where it will take effect."""
        if not self.predict:
            return x_hat, xh
        theta = float(np.max(self.own.params.theta))
        return self.own.predicted_mean(), xh + vh * theta

    def _law(self, x_hat: NDArray, xh: NDArray, vh: NDArray) -> LawOutput:
        """The gradient law (15)/(27), or for 'qp' the plain goal-tracking nominal the QP filters
        (u_i = v̂_h − k(x̂_i − x̂_id); V is then not evaluated and logged as NaN)."""
        if self.law != "qp":
            try:
                return self.controller.step(x_hat, xh, vh)
            except BarrierDomainError:
                if self.escape_band <= 0.0:
                    raise
                return self._escape(x_hat, xh, vh)
        u = goal_tracking_law(x_hat, xh, vh, self.scenario.offsets, self.nominal_gain)
        n = len(x_hat)
        return LawOutput(u=u, V=np.full(n, np.nan), grad=np.full((n, 2), np.nan), saturated=np.zeros(n, bool))

    def _escape(self, x_hat: NDArray, xh: NDArray, vh: NDArray) -> LawOutput:
        """The law with the robust radii relaxed to just inside the estimates that a lagging
        vehicle pushed into a robust disc (see the module docstring); raises the domain
        error when an estimate is deeper than the tracking band or a goal left the disc."""
        p, band = self.params, self.escape_band
        bad = domain_violations(x_hat, xh, self.scenario.offsets, p)
        d_s, d_h, R = p.d_s, p.d_s_h, p.R
        for e in bad:
            if "at the goal" in e.constraint:
                raise e  # the human led a goal out of the disc: not the vehicle's lag
            if e.constraint.startswith("connectivity"):
                too_deep, R = e.value - e.limit > band, max(R, 1.001 * e.value)
            elif e.other == "human":
                too_deep, d_h = e.limit - e.value > 2 * band, min(d_h, 0.999 * e.value)
            else:
                too_deep, d_s = e.limit - e.value > 2 * band, min(d_s, 0.999 * e.value)
            if too_deep:
                raise BarrierDomainError(e.robot, e.constraint + f" (deeper than the tracking band {band:.3g} m)",
                                         e.value, e.limit, e.other)
        relaxed = p.with_(R=R, d_s=d_s, d_s_human=d_h)
        out = FormationController(relaxed, self.scenario.offsets, gain=self.controller.gain).step(x_hat, xh, vh)
        out.escape = np.isin(np.arange(len(x_hat)), [e.robot for e in bad])
        return out

    def advance(self, u: NDArray, h: float) -> None:
        """Propagate the estimates over h seconds under the command u."""
        if not self.started:
            return
        self.own.predict(u, h)
        self._since_update += h

    def margins(self) -> NDArray[np.float64]:
        """Distance of each robot's estimate to the nearest barrier of the law it runs:
        R − ‖x̂_i − x0‖, half the gap ‖x̂_i − x̂_j‖ − d_s to a neighbour (both move), and
        ‖x̂_i − x̂_h‖ − d_s_h.  Used to size integration substeps."""
        p = self.params
        x, xh, _ = self.estimates()
        return barrier_margins(x, xh, p.x0, p.R, p.d_s, p.d_s_h)
