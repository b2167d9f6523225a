"""The vehicle model: how a robot's velocity follows its velocity command.

The paper's robots are single integrators (1): ẋ_i = u_i.  A PX4 multirotor under
offboard velocity control is not (../shared/px4-sih/): after a dead time its velocity
rises to about two thirds of the command within a few tenths of a second, then creeps
to the command over several seconds (PX4's velocity PI loop against drag), and what it
reports as its velocity is its own estimate, which wanders about the true velocity.
This module is the one place that model lives.  The simulator, the MAVLink test
vehicles (`flight.sim_vehicle`), the own-position Kalman filter (`estimation.kalman`)
and the certifier's margins all use it.

Model, per horizontal axis a (x east, y north), for a command u held between sends:

    u_d(t)  = u(t − θ)                                  dead time θ = ``delay``
    v̇_f     = (α K u_d − v_f) / τ_f                     fast mode (``tau_fast``)
    v̇_s     = ((1 − α) K u_d − v_s) / τ_s               slow mode (``tau_slow``)
    v_r     = v_f + v_s                                  the response = what PX4 reports
    ẇ       = −w / τ_w + sqrt(2σ_w²/τ_w) ξ               wander (Ornstein–Uhlenbeck)
    ẋ       = v_r − w                                    the true motion

i.e. v_r = K [α/(τ_f s + 1) + (1 − α)/(τ_s s + 1)] e^{−θs} u ("two-mode" in the data's
README; α = 1 is first order plus dead time).  PX4 regulates its *estimated* velocity,
so the true velocity is the response minus the estimator's error w: a vehicle under a
zero command really moves, and the position drifts from the integral of the reported
velocity, as the data shows (σ_w ≈ 0.15–0.32 m/s, τ_w ≈ 3–4 s).  An optional
``accel_max`` bounds ‖v̇_r‖ (the horizontal acceleration PX4 can produce, e.g.
g·tan(MPC_TILTMAX_AIR)).  ``model = "integrator"`` is the paper's (1): v_r = u exactly,
optionally with the wander as a disturbance.

Every linear piece is propagated exactly for a piecewise-constant delayed command
(closed-form first-order responses, the exact joint Gaussian step of the OU process and
its integral); with ``accel_max`` the response is integrated in small explicit steps.
Parameters are numbers or [x, y] pairs (east, north).
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass, fields
from typing import Any, Mapping, Optional

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .config import ConfigError, _number

MODELS = ("integrator", "lag")
LAG_KEYS = ("gain", "delay", "tau_fast", "tau_slow", "alpha", "accel_max")
ACCEL_STEP = 0.002  # [s] explicit step of the response when accel_max bounds it
WANDER_SIGMAS = 3.0  # the wander bound w̄ = 3σ_w of the tracking margin, as the paper's 3σ (Lemma 3)

# Valid ranges: (low, high, low inclusive); beyond them a value is refused, not clipped.
RANGES: dict[str, tuple[float, float, bool]] = {
    "gain": (0.0, 10.0, False), "delay": (0.0, 5.0, True), "tau_fast": (0.0, 100.0, False),
    "tau_slow": (0.0, 1000.0, False), "alpha": (0.0, 1.0, False), "accel_max": (0.0, 1000.0, False),
    "wander_std": (0.0, 10.0, True), "wander_tau": (0.0, 1000.0, False), "velocity_noise": (0.0, 10.0, True),
    "position_error_std": (0.0, 100.0, True), "position_error_tau": (0.0, 1000.0, False),
    "max_speed": (0.0, 100.0, False),
}
UNITS = {"gain": "1", "delay": "s", "tau_fast": "s", "tau_slow": "s", "alpha": "1", "accel_max": "m/s²",
         "wander_std": "m/s", "wander_tau": "s", "velocity_noise": "m/s", "position_error_std": "m",
         "position_error_tau": "s", "max_speed": "m/s"}


def axis_slice(v: ArrayLike, dim: int) -> NDArray[np.float64]:
    """Per-axis numbers (2,) for `dim` axes: both for 2, the x value for 1 (a vertical
    axis takes the table's first value), the first value repeated otherwise."""
    v = np.asarray(v, float)
    return v[:dim].copy() if dim <= 2 else np.full(dim, v[0])


def _axis_value(key: str, value: Any) -> NDArray[np.float64]:
    """A number or an [x, y] pair, each inside RANGES[key], as an array of 2."""
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != 2:
            raise ConfigError(key, value, "a number or an [x, y] pair (east, north)")
        out = np.array([_number(key, v) for v in value], float)
    else:
        out = np.full(2, _number(key, value))
    lo, hi, closed = RANGES[key]
    bad = (out < lo) if closed else (out <= lo)
    if np.any(bad) or np.any(out > hi):
        rule = f"{'≥' if closed else '>'} {lo:g} and ≤ {hi:g} {UNITS[key]}"
        raise ConfigError(key, value, f"must be {rule}")
    return out


@dataclass(frozen=True)
class VehicleModel:
    """A scenario's ``[vehicle]`` table (see the module docstring for the equations).

    model: "integrator" (the paper's (1)) or "lag" (the identified response).
    gain K, delay θ [s], tau_fast τ_f [s], tau_slow τ_s [s], alpha α: the response
        (model = "lag" only; gain, delay and tau_fast required, alpha defaults to 1 =
        first order, tau_slow is required when alpha < 1 and must be ≥ tau_fast).
    accel_max [m/s²]: optional bound on the response's acceleration (lag only).
    wander_std σ_w [m/s], wander_tau τ_w [s]: the estimator wander (0 = none).
    position_error_std σ_b [m], position_error_tau τ_b [s]: the reported position's own
        error b (PX4's estimate against the truth), a Gauss–Markov process: the
        telemetry is x + b (plus the scenario's white Σ_ε in simulation).
    velocity_noise [m/s]: white noise on the reported velocity (test vehicles).
    max_speed [m/s]: optional bound on the horizontal command this vehicle is sent (with
        robots.max_speed the smaller one holds); the tracking margin is computed at it.
    source: free text, where the numbers come from (e.g. formsafe identify's files).
    Each of gain … velocity_noise is a number or an [x, y] pair.
    """

    model: str = "integrator"
    gain: Any = 1.0
    delay: Any = 0.0
    tau_fast: Any = None
    tau_slow: Any = None
    alpha: Any = 1.0
    accel_max: Optional[float] = None
    wander_std: Any = 0.0
    wander_tau: Any = 3.5
    position_error_std: Any = 0.0
    position_error_tau: Any = 3.0
    velocity_noise: Any = 0.0
    max_speed: Optional[float] = None
    source: str = ""

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError("model", self.model, f"must be one of {', '.join(MODELS)}")
        if not isinstance(self.source, str):
            raise ConfigError("source", self.source, "must be a string")
        for key in ("gain", "delay", "alpha", "wander_std", "wander_tau", "velocity_noise", "position_error_std",
                    "position_error_tau"):
            _axis_value(key, getattr(self, key))
        if self.max_speed is not None:
            if isinstance(self.max_speed, (list, tuple)):
                raise ConfigError("max_speed", self.max_speed, "a number: it bounds the horizontal ‖u‖")
            _axis_value("max_speed", self.max_speed)
        if self.model == "lag":
            if self.tau_fast is None:
                raise ConfigError("tau_fast", None, 'missing: model = "lag" needs gain, delay and tau_fast')
            tf = _axis_value("tau_fast", self.tau_fast)
            alpha = _axis_value("alpha", self.alpha)
            if np.any(alpha < 1.0):
                if self.tau_slow is None:
                    raise ConfigError("tau_slow", None, "missing: alpha < 1 needs the slow mode's tau_slow")
                if np.any(_axis_value("tau_slow", self.tau_slow) < tf):
                    raise ConfigError("tau_slow", self.tau_slow, f"must be ≥ tau_fast = {self.tau_fast}")
            if self.accel_max is not None:
                _axis_value("accel_max", self.accel_max)
                if isinstance(self.accel_max, (list, tuple)):
                    raise ConfigError("accel_max", self.accel_max, "a number: it bounds the horizontal ‖v̇‖")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "vehicle.") -> "VehicleModel":
        """From a ``[vehicle]`` table; unknown keys and lag keys on an integrator are refused."""
        if not isinstance(d, Mapping):
            raise ConfigError(prefix.rstrip("."), d, "must be a table of keys")
        names = {f.name for f in fields(cls)}
        for key in d:
            if key not in names:
                raise ConfigError(prefix + key, d[key], f"unknown key; allowed: {', '.join(sorted(names))}")
        if d.get("model", "integrator") == "integrator":
            for key in LAG_KEYS:
                if key in d:
                    raise ConfigError(prefix + key, d[key], 'only for model = "lag" (an integrator has no lag)')
        elif "gain" not in d or "delay" not in d:
            missing = "gain" if "gain" not in d else "delay"
            raise ConfigError(prefix + missing, None, 'missing: model = "lag" needs gain, delay and tau_fast')
        try:
            return cls(**dict(d))
        except ConfigError as err:
            raise ConfigError(prefix + err.key, err.value, err.rule) from None

    @property
    def is_integrator(self) -> bool:
        return self.model == "integrator"

    def axes(self) -> "AxisParams":
        """The parameters as arrays of 2 (x east, y north)."""
        lag = not self.is_integrator
        alpha = _axis_value("alpha", self.alpha) if lag else np.ones(2)
        tf = _axis_value("tau_fast", self.tau_fast) if lag else np.zeros(2)
        ts = _axis_value("tau_slow", self.tau_slow) if lag and self.tau_slow is not None else tf.copy()
        return AxisParams(K=_axis_value("gain", self.gain) if lag else np.ones(2),
                          theta=_axis_value("delay", self.delay) if lag else np.zeros(2),
                          tau_f=tf, tau_s=ts, alpha=alpha,
                          accel_max=None if (not lag or self.accel_max is None) else float(self.accel_max),
                          sigma_w=_axis_value("wander_std", self.wander_std),
                          tau_w=_axis_value("wander_tau", self.wander_tau),
                          sigma_b=_axis_value("position_error_std", self.position_error_std),
                          tau_b=_axis_value("position_error_tau", self.position_error_tau),
                          sigma_v=_axis_value("velocity_noise", self.velocity_noise))

    def to_table(self) -> dict[str, Any]:
        """The ``[vehicle]`` table that gives this model back (only the keys that apply)."""
        def val(v: Any) -> Any:
            a = np.broadcast_to(np.asarray(v, float), (2,))
            return float(a[0]) if a[0] == a[1] else [float(a[0]), float(a[1])]

        out: dict[str, Any] = {"model": self.model}
        keys = ["gain", "delay", "tau_fast", "alpha"] if not self.is_integrator else []
        if not self.is_integrator and self.tau_slow is not None:
            keys.insert(3, "tau_slow")
        for key in keys + ["wander_std", "wander_tau", "position_error_std", "position_error_tau", "velocity_noise"]:
            out[key] = val(getattr(self, key))
        if self.accel_max is not None:
            out["accel_max"] = float(self.accel_max)
        if self.max_speed is not None:
            out["max_speed"] = float(self.max_speed)
        if self.source:
            out["source"] = self.source
        return out


@dataclass(frozen=True)
class AxisParams:
    """The model's numbers per axis (arrays of 2, x east and y north)."""

    K: NDArray[np.float64]
    theta: NDArray[np.float64]
    tau_f: NDArray[np.float64]
    tau_s: NDArray[np.float64]
    alpha: NDArray[np.float64]
    accel_max: Optional[float]
    sigma_w: NDArray[np.float64]
    tau_w: NDArray[np.float64]
    sigma_b: NDArray[np.float64]
    tau_b: NDArray[np.float64]
    sigma_v: NDArray[np.float64]

    @property
    def instantaneous(self) -> bool:
        """True for the integrator: the response is the delayed command itself."""
        return bool(np.all(self.tau_f == 0.0))


# --- exact steps ----------------------------------------------------------------------
def step_coefficients(tau: NDArray, h: float) -> tuple[NDArray, NDArray]:
    """The step's two factors for v̇ = (target − v)/τ over h: e^{−h/τ} and τ(1 − e^{−h/τ})
    (0 and 0 where τ = 0: v = target at once)."""
    tau = np.asarray(tau, float)
    safe = np.where(tau > 0.0, tau, 1.0)
    decay = np.where(tau > 0.0, np.exp(-h / safe), 0.0)
    return decay, np.where(tau > 0.0, safe * (1.0 - decay), 0.0)


def first_order_step(v: NDArray, target: NDArray, tau: NDArray, h: float) -> tuple[NDArray, NDArray]:
    """(v(h), ∫₀ʰ v) for v̇ = (target − v)/τ, target constant; τ = 0 means v = target at once."""
    return factored_step(v, target, step_coefficients(tau, h), h)


def factored_step(v: NDArray, target: NDArray, factors: tuple[NDArray, NDArray], h: float) -> tuple[NDArray, NDArray]:
    """`first_order_step` with its `step_coefficients` (τ's, for this h) given."""
    decay, factor = factors
    gap = v - target
    return target + gap * decay, target * h + gap * factor


def ou_step(sigma: NDArray, tau: NDArray, h: float) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Exact step over h of an OU process w (stationary std σ, correlation time τ) and of
    I = ∫₀ʰ w: w(h) = a w(0) + ε_w, I = b w(0) + ε_I with a = e^{−h/τ}, b = τ(1 − a) and
    (Var ε_w, Var ε_I, Cov) = σ²(1 − a²), σ²τ²(2h/τ − 3 + 4a − a²), σ²τ(1 − a)².
    Returns (a, b, var_w, var_I, cov_wI)."""
    a = np.exp(-h / tau)
    b = tau * (1.0 - a)
    s2 = sigma * sigma
    var_w = s2 * (1.0 - a * a)
    var_i = s2 * tau * tau * np.maximum(2.0 * h / tau - 3.0 + 4.0 * a - a * a, 0.0)
    cov = s2 * tau * (1.0 - a) ** 2
    return a, b, var_w, var_i, cov


class LagResponse:
    """The deterministic part: v_r of N vehicles (shape (N, D), D axes) driven by commands
    through the dead time and the two modes.  `command(u)` issues u at the current time
    (held until the next); `advance(h)` moves time on and returns each vehicle's
    displacement ∫ v_r over the step (exact without accel_max)."""

    def __init__(self, params: AxisParams, n: int, dim: int = 2, velocity: Optional[ArrayLike] = None):
        self.p, self.n, self.dim = params, int(n), int(dim)
        shape = (self.n, self.dim)
        self.K, self.theta = axis_slice(params.K, dim), axis_slice(params.theta, dim)
        self.tau_f, self.tau_s, self.alpha = (axis_slice(v, dim) for v in (params.tau_f, params.tau_s, params.alpha))
        v0 = np.zeros(shape) if velocity is None else np.broadcast_to(np.asarray(velocity, float), shape).copy()
        self.v_f, self.v_s = self.alpha * v0, (1.0 - self.alpha) * v0  # at steady state for the held v0
        held = v0 / self.K
        self.t = 0.0
        self._pipe: list[tuple[float, NDArray]] = [(-math.inf, held)]  # (time issued, command)
        # each mode's gain (the products of its target α·K·u, (1 − α)·K·u, in the same order) and its
        # step's factors per step length: a run steps by a few lengths (dt and the dead time's
        # fractions of it) tens of thousands of times
        self._gain_f, self._gain_s = self.alpha * self.K, (1.0 - self.alpha) * self.K
        self._factors: dict[float, tuple[tuple[NDArray, NDArray], tuple[NDArray, NDArray]]] = {}

    @property
    def velocity(self) -> NDArray[np.float64]:
        return self.v_f + self.v_s

    def command(self, u: ArrayLike) -> None:
        u = np.broadcast_to(np.asarray(u, float), (self.n, self.dim)).copy()
        if np.array_equal(u, self._pipe[-1][1]):
            return  # the command in force already: a new entry would only split later steps
        if self._pipe[-1][0] == self.t:
            self._pipe[-1] = (self.t, u)
        else:
            self._pipe.append((self.t, u))

    def _delayed(self, s: float) -> NDArray[np.float64]:
        """u(s − θ) per axis (N, D)."""
        out = np.empty((self.n, self.dim))
        for a in range(self.dim):
            when = s - self.theta[a]
            k = len(self._pipe) - 1
            while k > 0 and self._pipe[k][0] > when + 1e-12:
                k -= 1
            out[:, a] = self._pipe[k][1][:, a]
        return out

    def _breaks(self, t0: float, t1: float) -> list[float]:
        """Times in (t0, t1) where a delayed command changes, sorted, with t1 last."""
        pts = {t1}
        for issued, _ in self._pipe[1:]:
            for th in self.theta:
                s = issued + th
                if t0 + 1e-12 < s < t1 - 1e-12:
                    pts.add(s)
        return sorted(pts)

    def advance(self, h: float) -> NDArray[np.float64]:
        """Move on by h seconds; returns ∫ v_r over the step (N, D)."""
        if not (h >= 0.0 and math.isfinite(h)):
            raise ValueError(f"h = {h!r}: must be a finite number ≥ 0")
        disp = np.zeros((self.n, self.dim))
        t = self.t
        for t_next in self._breaks(self.t, self.t + h):
            seg = t_next - t
            if seg > 0.0:
                u_d = self._delayed(t + 0.5 * seg)
                disp += self._segment(u_d, seg)
            t = t_next
        self.t += h
        self._prune()
        return disp

    def _step_factors(self, h: float) -> tuple[tuple[NDArray, NDArray], tuple[NDArray, NDArray]]:
        """`step_coefficients` of the fast and the slow mode for a step of h, computed once per h."""
        found = self._factors.get(h)
        if found is None:
            if len(self._factors) >= 256:
                self._factors.clear()
            found = self._factors[h] = (step_coefficients(self.tau_f, h), step_coefficients(self.tau_s, h))
        return found

    def _segment(self, u_d: NDArray, h: float) -> NDArray[np.float64]:
        if self.p.accel_max is None:
            fast, slow = self._step_factors(h)
            self.v_f, i_f = factored_step(self.v_f, self._gain_f * u_d, fast, h)
            self.v_s, i_s = factored_step(self.v_s, self._gain_s * u_d, slow, h)
            return i_f + i_s
        return self._limited_segment(u_d, h)

    def _limited_segment(self, u_d: NDArray, h: float) -> NDArray[np.float64]:
        """Small steps with ‖v̇_r‖ ≤ accel_max: each mode takes its exact first-order step,
        and both steps are scaled by one factor where their sum would exceed the bound."""
        steps = max(1, int(math.ceil(h / ACCEL_STEP)))
        dh = h / steps
        disp = np.zeros_like(u_d)
        fast, slow = self._step_factors(dh)
        for _ in range(steps):
            d_f = factored_step(self.v_f, self._gain_f * u_d, fast, dh)[0] - self.v_f
            d_s = factored_step(self.v_s, self._gain_s * u_d, slow, dh)[0] - self.v_s
            acc = np.linalg.norm(d_f + d_s, axis=1) / dh
            scale = np.where(acc > self.p.accel_max, self.p.accel_max / np.maximum(acc, 1e-300), 1.0)[:, None]
            v_before = self.velocity
            self.v_f, self.v_s = self.v_f + scale * d_f, self.v_s + scale * d_s
            disp += 0.5 * (v_before + self.velocity) * dh
        return disp

    def preview(self, h: float) -> NDArray[np.float64]:
        """∫ v_r over the next h seconds if no new command is issued (the commands already sent,
        the last one held), without moving on: the displacement a dead-time predictor adds."""
        saved = (self.v_f, self.v_s, self.t, list(self._pipe))
        try:
            return self.advance(h)
        finally:
            self.v_f, self.v_s, self.t, self._pipe = saved

    def _prune(self) -> None:
        """Drop commands no delayed input can reach any more (the newest older one stays)."""
        oldest = self.t - float(np.max(self.theta)) - 1e-9
        k = 0
        while k + 1 < len(self._pipe) and self._pipe[k + 1][0] <= oldest:
            k += 1
        if k:
            del self._pipe[:k]

class OUProcess:
    """A stationary Ornstein–Uhlenbeck process per vehicle and axis (N, D): the wander w
    (σ_w, τ_w) or the reported position's error b (σ_b, τ_b).  Exact steps with a
    Generator (started from the stationary law), its conditional mean without one."""

    def __init__(self, sigma: ArrayLike, tau: ArrayLike, n: int, dim: int = 2,
                 rng: Optional[np.random.Generator] = None):
        self.sigma, self.tau = axis_slice(sigma, dim), axis_slice(tau, dim)
        self.rng = rng
        self.value = np.zeros((n, dim))
        self._active = bool(np.any(self.sigma > 0))  # σ is fixed: asked every substep
        self._still = np.zeros((n, dim))              # an inactive process's integral, every step
        self._still.flags.writeable = False
        if rng is not None and self.active:
            self.value = rng.standard_normal((n, dim)) * self.sigma

    @property
    def active(self) -> bool:
        return self._active

    def advance(self, h: float) -> NDArray[np.float64]:
        """Move on by h; returns the process's integral over the step (N, D), a shared read-only
        zero array when the process does not move (σ = 0 or h ≤ 0: no allocation per substep)."""
        if not self.active or h <= 0.0:
            return self._still
        a, b, var_w, var_i, cov = ou_step(self.sigma, self.tau, h)
        mean_w, mean_i = a * self.value, b * self.value
        if self.rng is None:
            self.value = mean_w
            return mean_i
        z1, z2 = self.rng.standard_normal(self.value.shape), self.rng.standard_normal(self.value.shape)
        sw = np.sqrt(var_w)
        along = np.where(sw > 0, cov / np.where(sw > 0, sw, 1.0), 0.0)
        rest = np.sqrt(np.maximum(var_i - along ** 2, 0.0))
        self.value = mean_w + sw * z1
        return mean_i + along * z1 + rest * z2


class VehicleDynamics:
    """True motion of N vehicles under the model: positions x (N, D), what the autopilot
    reports (position x + b, velocity v_r; `sample_telemetry` adds velocity_noise) and the
    true velocity v_r − w.

    `command(u)` then `advance(h)` as often as wanted: commands are held between calls.
    With the integrator and no wander, advance(h) is exactly x ← x + u h."""

    def __init__(self, model: VehicleModel, positions: ArrayLike, rng: Optional[np.random.Generator] = None,
                 velocity: Optional[ArrayLike] = None):
        self.model = model
        self.params = model.axes()
        self.x = np.array(positions, dtype=float, copy=True)
        if self.x.ndim != 2:
            raise ValueError(f"positions: shape {self.x.shape}, expected (N, D)")
        n, dim = self.x.shape
        self.rng = rng
        self.response = LagResponse(self.params, n, dim, velocity)
        self.wander = OUProcess(self.params.sigma_w, self.params.tau_w, n, dim, rng)
        self.position_error = OUProcess(self.params.sigma_b, self.params.tau_b, n, dim, rng)
        self._u = np.zeros((n, dim)) if velocity is None else np.broadcast_to(np.asarray(velocity, float),
                                                                              (n, dim)).copy()
        self._direct = self.params.instantaneous and not np.any(self.params.theta > 0)  # x ← x + u h

    def command(self, u: ArrayLike) -> None:
        u = np.asarray(u, float)
        if not np.isfinite(u).all():
            raise ValueError("a velocity command must be finite")
        self._u = u.copy() if u.shape == self.x.shape else np.broadcast_to(u, self.x.shape).copy()
        if not self._direct:
            self.response.command(self._u)

    def advance(self, h: float) -> NDArray[np.float64]:
        """Move the vehicles on by h seconds; returns the new positions."""
        self.position_error.advance(h)
        if self._direct:
            self.x = self.x + self._u * h - self.wander.advance(h)
            return self.x
        self.x = self.x + self.response.advance(h) - self.wander.advance(h)
        return self.x

    @property
    def reported_position(self) -> NDArray[np.float64]:
        """x + b: the autopilot's position estimate."""
        return self.x + self.position_error.value

    def sample_telemetry(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(position, velocity) as the autopilot reports them now (velocity with its white noise)."""
        v = self.reported_velocity
        if self.rng is not None and np.any(self.params.sigma_v > 0):
            v = v + self.rng.standard_normal(v.shape) * axis_slice(self.params.sigma_v, v.shape[1])
        return self.reported_position, v

    @property
    def reported_velocity(self) -> NDArray[np.float64]:
        """v_r: what PX4 reports (its estimate), without the white velocity noise."""
        if self._direct:
            return self._u.copy()
        return self.response.velocity

    @property
    def true_velocity(self) -> NDArray[np.float64]:
        return self.reported_velocity - self.wander.value


# --- the tracking margin --------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingMargin:
    """How far a lagging vehicle can go on toward a barrier after the law turns it round.

    rho: the margin [m] (the worse axis), t_stop: the response's time from the reversal
    until its velocity toward the barrier ends [s], speed: the command bound U it was
    computed for, w_bar: the wander bound 3σ_w of that axis, dominates: whether the
    reversed command outruns that wander (K·U > w̄), parts: the three contributions."""

    rho: float
    t_stop: float
    speed: float
    w_bar: float
    dominates: bool
    parts: dict


def tracking_margin(model: VehicleModel, speed: Optional[float], dt: float, step: float = 1e-3,
                    predicted: bool = False) -> TrackingMargin:
    """ρ_track of the lag-aware Assumptions 3′–4′ (see `safety.params.robust_params`).

    The robust law (27) turns a robot round at the edge of a robust disc: there ∇V_i → ∞,
    so the saturated command is the speed limit U pointing away.  A vehicle that has been
    commanded +U toward the barrier (steady state v_r = KU) goes on for the dead time and
    until its modes reverse the response; the law sees the barrier up to one sample late,
    and the wander may push toward the barrier by up to w̄ = 3σ_w (the paper's 3σ,
    Lemma 3) all the while:

        ρ_track = (KU + w̄)·dt + ∫₀^{T_stop} v_r(s) ds + w̄·T_stop,
        v_r(s) = the model's response to u = −U from that steady state,
        T_stop = its first zero.

    Among commands bounded by U this is the worst case: the step response is monotone, so
    no command history puts v_r above KU or turns it round later.  It is only meaningful
    when K·U > w̄ (`dominates`): otherwise the reversed command cannot outrun a 3σ wander
    at all.  The integrator has ρ_track = 0 (the paper's case: the law acts continuously
    and v = u at once); a lag model with no speed limit has none (ρ = inf).

    ``predicted``: the law is evaluated at the position the vehicle filter predicts for when
    the command takes effect, t + θ (``control.predict``, a Smith predictor over the dead
    time: the commands in the pipe are known).  What the predicted position then does after
    the law turns it round is the response without its dead time, ∫₀^{T_m} v_r(s) ds with T_m
    the modes' reversal time; the wander is not known ahead, so it acts over θ + T_m as before:

        ρ_track = (KU + w̄)·dt + ∫₀^{T_m} v_r,θ=0(s) ds + w̄·(θ + T_m)."""
    # a pure function of its arguments, asked for by every scenario build, pre-flight check and
    # certification: each computation steps the response in `step`s (about 0.1 s of CPU per axis)
    key = (repr(model), speed, float(dt), float(step), bool(predicted))
    if key not in _TRACKING_MARGINS:
        if len(_TRACKING_MARGINS) >= 256:
            _TRACKING_MARGINS.clear()
        _TRACKING_MARGINS[key] = _tracking_margin(model, speed, dt, step, bool(predicted))
    found = _TRACKING_MARGINS[key]
    return dataclasses.replace(found, parts=dict(found.parts))


_TRACKING_MARGINS: dict[tuple, TrackingMargin] = {}


def _tracking_margin(model: VehicleModel, speed: Optional[float], dt: float, step: float,
                     predicted: bool = False) -> TrackingMargin:
    if model.is_integrator:
        return TrackingMargin(0.0, 0.0, float(speed or 0.0), 0.0, True,
                              {"sampling": 0.0, "response": 0.0, "wander": 0.0})
    if speed is None or not math.isfinite(speed):
        return TrackingMargin(math.inf, math.inf, math.inf, math.nan, False,
                              {"reason": "no speed limit (robots.max_speed or vehicle.max_speed)"})
    p = model.axes()
    return max((_axis_stop(p, a, float(speed), float(dt), step, predicted) for a in range(2)), key=lambda m: m.rho)


REVERSAL_HORIZON = 120.0  # [s] longest turn-round a tracking margin is computed for (else ρ_track = inf)
REVERSAL_STEPS = 20_000  # the reversal is stepped in at most about this many steps


def _reversal_time(single: AxisParams, K: float, U: float) -> float:
    """An upper estimate of the time the response takes from K·U to 0 after a reversed
    command: the dead time, five of the slower mode's time constants, and K·U → −K·U at
    accel_max (the slowest possible turn)."""
    tau = max(float(single.tau_f[0]), float(single.tau_s[0]))
    a = single.accel_max
    return float(single.theta[0]) + 5.0 * tau + (2.0 * K * U / a if a else 0.0)


def _axis_stop(p: AxisParams, a: int, U: float, dt: float, step: float, predicted: bool = False) -> TrackingMargin:
    single = AxisParams(*(np.array([getattr(p, f.name)[a]]) if isinstance(getattr(p, f.name), np.ndarray)
                          else getattr(p, f.name) for f in fields(AxisParams)))
    theta = float(single.theta[0])
    if predicted:  # the dead time is known ahead: only the modes' overshoot is left to the margin
        single = dataclasses.replace(single, theta=np.zeros(1))
    K = float(single.K[0])
    w_bar = WANDER_SIGMAS * float(single.sigma_w[0])
    t_est = _reversal_time(single, K, U)
    if t_est > REVERSAL_HORIZON:  # accel_max = 1e-300, tau_slow = 1000 s: no margin, said at once
        return TrackingMargin(math.inf, math.inf, U, w_bar, False, {
            "axis": "xy"[a], "reason": f"the response turns round in about {t_est:.3g} s, beyond "
                                       f"{REVERSAL_HORIZON:g} s (delay, tau_fast, tau_slow, accel_max, speed)"})
    step = max(step, t_est / REVERSAL_STEPS)  # the same 1e-3 s for every PX4-like vehicle
    resp = LagResponse(single, 1, 1, velocity=np.array([[K * U]]))
    resp.command(np.array([[-U]]))
    travelled, t = 0.0, 0.0
    while True:  # the response reverses within θ + a few τ (+ 2KU/accel_max): K·U → −K·U
        v0 = float(resp.velocity[0, 0])
        disp = float(resp.advance(step)[0, 0])
        v1 = float(resp.velocity[0, 0])
        if v1 <= 0.0:
            frac = v0 / (v0 - v1) if v0 > v1 else 0.0  # the part of the step before the reversal
            travelled += max(disp, 0.0) * frac
            t += step * frac
            break
        travelled += disp
        t += step
        if t > 2.0 * t_est + 1.0:  # never, by _reversal_time; a bound on the loop all the same
            return TrackingMargin(math.inf, math.inf, U, w_bar, False, {"axis": "xy"[a], "reason": "no reversal"})
    sampling = (K * U + w_bar) * dt
    if predicted:
        t += theta  # the wander acts over the dead time too: it is not predicted
    parts = {"axis": "xy"[a], "sampling": sampling, "response": travelled, "wander": w_bar * t,
             "predicted": predicted}
    return TrackingMargin(sampling + travelled + w_bar * t, t, U, w_bar, K * U > w_bar, parts)


# --- the response at arbitrary times (identification) -------------------------------------------
@njit(cache=True)
def _mode_at_switches(s, u, gain, tau, v0):
    """Values of one first-order mode v̇ = (gain·u_k − v)/τ at the switch times s_k of a
    held input u_k (on [s_k, s_{k+1})), and its integral from s_0 to each s_k."""
    n = s.shape[0]
    v = np.empty(n)
    integ = np.empty(n)
    v[0], integ[0] = v0, 0.0
    for k in range(n - 1):
        h = s[k + 1] - s[k]
        target = gain * u[k]
        if tau > 0.0:
            decay = np.exp(-h / tau)
            v[k + 1] = target + (v[k] - target) * decay
            integ[k + 1] = integ[k] + target * h + (v[k] - target) * tau * (1.0 - decay)
        else:
            v[k + 1] = target
            integ[k + 1] = integ[k] + target * h
    return v, integ


def axis_response(t_cmd: ArrayLike, u_cmd: ArrayLike, K: float, theta: float, tau_f: float, tau_s: float,
                  alpha: float, t_query: ArrayLike, v0: float = 0.0) -> tuple[NDArray, NDArray]:
    """(v_r, X) of one axis at the times t_query: the model's response (no wander, no
    accel_max) to the commands u_cmd sent at t_cmd and held, with v_r = v0 split between
    the modes at their steady-state shares before the first command; X is ∫ v_r from
    t_query[0].  Exact (closed form between the delayed switch times), so it is smooth in
    every parameter, θ included; `LagResponse` steps the same equations."""
    t_cmd, u_cmd, tq = (np.asarray(a, float) for a in (t_cmd, u_cmd, t_query))
    held = v0 / K
    s = np.concatenate([[min(tq[0], t_cmd[0] + theta) - 1.0], t_cmd + theta])
    u = np.concatenate([[held], u_cmd])
    out_v = np.zeros(len(tq))
    out_x = np.zeros(len(tq))
    k = np.clip(np.searchsorted(s, tq, side="right") - 1, 0, len(s) - 1)
    for share, tau in ((alpha, tau_f), (1.0 - alpha, tau_s)):
        if share == 0.0:
            continue
        vs, xs = _mode_at_switches(s, u, share * K, tau, share * v0)
        h = tq - s[k]
        target = share * K * u[k]
        if tau > 0.0:
            decay = np.exp(-h / tau)
            out_v += target + (vs[k] - target) * decay
            out_x += xs[k] + target * h + (vs[k] - target) * tau * (1.0 - decay)
        else:
            out_v += target
            out_x += xs[k] + target * h
    return out_v, out_x - out_x[0]
