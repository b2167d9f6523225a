"""Configuration of the estimators, validated on construction.

Each dataclass mirrors one scenario table (``[estimation.kalman]``,
``[estimation.active_passive]``, ``[estimation.lowpass]``) and has ``from_dict(d)``.
A bad value raises `ConfigError` naming the key, the value and the rule; nothing is
corrected silently and unknown keys are refused (a typo must not fall back to a default).
Defaults are the paper's (Section V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray


class ConfigError(ValueError):
    """A configuration value breaks a rule; the message names the key, the value and the rule."""

    def __init__(self, key: str, value: Any, rule: str):
        self.key, self.value, self.rule = key, value, rule
        super().__init__(f"{key} = {value!r}: {rule}")


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(key, value, "must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(key, value, "must be finite")
    return value


# Largest gain or rate of the active–passive estimator (17)–(23): above it its update is too stiff.
GAIN_LIMIT = 1e4


def check_positive(key: str, value: Any) -> float:
    v = _number(key, value)
    if v <= 0.0:
        raise ConfigError(key, value, "must be > 0")
    return v


def check_nonnegative(key: str, value: Any) -> float:
    v = _number(key, value)
    if v < 0.0:
        raise ConfigError(key, value, "must be ≥ 0")
    return v


def check_covariance(key: str, value: ArrayLike, allow_zero: bool = False) -> NDArray[np.float64]:
    """A symmetric 2×2 matrix, positive definite (or semi-definite with ``allow_zero``).
    A list of two numbers is read as the diagonal."""
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(key, value, "must be a 2×2 matrix or a pair of variances") from None
    if m.shape == (2,):
        m = np.diag(m)
    if m.shape != (2, 2) or not np.all(np.isfinite(m)):
        raise ConfigError(key, value, "must be a finite 2×2 matrix or a pair of variances")
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(m).max())):
        raise ConfigError(key, value, "must be symmetric")
    eig = np.linalg.eigvalsh(m)
    if allow_zero and eig.min() < -1e-15:
        raise ConfigError(key, value, f"must be positive semi-definite (eigenvalues {eig.tolist()})")
    if not allow_zero and eig.min() <= 0.0:
        raise ConfigError(key, value, f"must be positive definite (eigenvalues {eig.tolist()})")
    return 0.5 * (m + m.T)


def _from_mapping(cls, d: Mapping[str, Any], prefix: str):
    if not isinstance(d, Mapping):
        raise ConfigError(prefix or cls.__name__, d, "must be a table of keys")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}", d[unknown[0]], f"unknown key; allowed: {', '.join(sorted(names))}")
    try:
        return cls(**dict(d))
    except ConfigError as err:
        if prefix and not err.key.startswith(prefix):
            raise ConfigError(prefix + err.key, err.value, err.rule) from None
        raise


OWN_VARIANTS = ("paper", "process_noise")
MARGINS = ("paper", "filter")
PREDICTIONS = ("vehicle", "command")


@dataclass(frozen=True)
class KalmanConfig:
    """Own-position filter (26).

    sigma_eps: covariance Σ_ε of one position sample [m²] (Assumption 1), 2×2 PD.
    variant: "paper" — (26) as printed, no process noise, Σ(t) → 0; "process_noise" —
        process noise Q on the velocity command, constant gain from ``control.dlqe``.
    Q: process-noise intensity on the velocity command [m²/s], 2×2 PSD (PD for
        "process_noise"); the covariance added over a step h is Q·h.
    margin: "paper" — constant ρ₁ = 3·sqrt(σ_x² + σ_y²) (Assumption 3); "filter" — ρ₁(t) from
        the filter's Σ(t) at probability ``margin_probability`` (see `estimation.margins`).
    margin_probability: probability p in (0, 1) at which ρ₁(t) is taken from Σ(t).
    prediction: "vehicle" — predict with the scenario's vehicle model ([vehicle];
        `VehicleKalmanFilter` for a lag model); "command" — with x̂̇ = u, i.e. (26) as
        printed, which assumes the robot executes its command exactly (the same filter
        for the paper's integrator; `formsafe fly` refuses it for a lag vehicle).
    """

    sigma_eps: Any = ((0.1, 0.0), (0.0, 0.1))
    variant: str = "paper"
    Q: Any = ((0.01, 0.0), (0.0, 0.01))
    margin: str = "paper"
    margin_probability: float = 0.9973
    prediction: str = "vehicle"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_eps", check_covariance("sigma_eps", self.sigma_eps))
        if self.variant not in OWN_VARIANTS:
            raise ConfigError("variant", self.variant, f"must be one of {', '.join(OWN_VARIANTS)}")
        q = check_covariance("Q", self.Q, allow_zero=self.variant == "paper")
        object.__setattr__(self, "Q", q)
        if self.margin not in MARGINS:
            raise ConfigError("margin", self.margin, f"must be one of {', '.join(MARGINS)}")
        p = _number("margin_probability", self.margin_probability)
        if not 0.0 < p < 1.0:
            raise ConfigError("margin_probability", self.margin_probability, "must be in (0, 1)")
        object.__setattr__(self, "margin_probability", p)
        if self.prediction not in PREDICTIONS:
            raise ConfigError("prediction", self.prediction, f"must be one of {', '.join(PREDICTIONS)}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "") -> "KalmanConfig":
        return _from_mapping(cls, d, prefix)


@dataclass(frozen=True)
class ComponentGains:
    """Gains of (19)–(23) for one component (position x/y, or velocity)."""

    alpha: float
    gamma: float
    omega: float
    Gamma: float
    delta_hat_max: float

    def check(self, suffix: str) -> None:
        for name in ("alpha", "gamma", "omega", "Gamma", "delta_hat_max"):
            v = check_positive(f"{name}_{suffix}", getattr(self, name))
            if v > GAIN_LIMIT:  # beyond it the update's stiffness overflows its substeps (no design needs it)
                raise ConfigError(f"{name}_{suffix}", getattr(self, name), f"must be ≤ {GAIN_LIMIT:g}")


@dataclass(frozen=True)
class ActivePassiveConfig:
    """Adaptive active–passive estimator (17)–(23), Section V parameters by default.

    a ≠ 0: sensor-state drift of (17); k0 ≥ a: leakage of (19) (k0 − a ≥ 0 keeps a
    robot's sensor state from diverging when nobody senses the human; the paper has
    a = k0 = 1, which also makes the drift exactly cancel); alpha_* > 0: coupling of (19);
    gamma_* > 0, omega_* > 0: integral action (20); beta ≥ 0: leak of (19) (H(G) = L + B + K
    positive definite needs one β_i > 0 when no robot senses the human); mu > 0: the
    shift of Theorem 2's λ_min(H(G) + μI); Gamma_* > 0: adaptation rate of (23);
    delta_hat_max_p, delta_hat_max_v > 0: projection bounds Δ̂_max [m], [m/s];
    R_s > 0: sensing radius [m] where the activation k_ih reaches 0.
    Suffix _p is used for x_h and y_h, _v for v_xh and v_yh (the paper's _x = _y and _v;
    its "γ_z = 30" is read as γ_v).
    """

    a: float = 1.0
    k0: float = 1.0
    alpha_p: float = 20.0
    alpha_v: float = 30.0
    gamma_p: float = 20.0
    gamma_v: float = 30.0
    omega_p: float = 0.0045
    omega_v: float = 0.0033
    beta: float = 0.001
    mu: float = 1.5
    Gamma_p: float = 5.0
    Gamma_v: float = 8.0
    delta_hat_max_p: float = 5.0
    delta_hat_max_v: float = 1.0
    R_s: float = 6.0
    R_k: float = 0.0

    def __post_init__(self) -> None:
        a = _number("a", self.a)
        if a == 0.0:
            raise ConfigError("a", self.a, "must be ≠ 0 (17)")
        k0 = _number("k0", self.k0)
        if k0 < a:
            raise ConfigError("k0", self.k0, f"must be ≥ a = {a} (else the sensor state diverges when passive)")
        check_nonnegative("beta", self.beta)
        check_positive("mu", self.mu)
        for name in ("a", "k0", "beta", "mu"):  # the same stiffness limit as the gains (ComponentGains.check)
            if abs(getattr(self, name)) > GAIN_LIMIT:
                raise ConfigError(name, getattr(self, name), f"must be within ±{GAIN_LIMIT:g}")
        R_s = check_positive("R_s", self.R_s)
        if not 0.0 <= check_nonnegative("R_k", self.R_k) < R_s:
            raise ConfigError("R_k", self.R_k, f"must be < R_s = {R_s}")
        self.position_gains().check("p")
        self.velocity_gains().check("v")

    def position_gains(self) -> ComponentGains:
        return ComponentGains(self.alpha_p, self.gamma_p, self.omega_p, self.Gamma_p, self.delta_hat_max_p)

    def velocity_gains(self) -> ComponentGains:
        return ComponentGains(self.alpha_v, self.gamma_v, self.omega_v, self.Gamma_v, self.delta_hat_max_v)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "") -> "ActivePassiveConfig":
        return _from_mapping(cls, d, prefix)


@dataclass(frozen=True)
class LowPassConfig:
    """Baseline: each robot low-passes its own measurement, x̂ ← x̂ + (1 − e^{−dt/τ})(z − x̂).

    tau_p, tau_v > 0: time constants [s] for position and velocity; the position estimate is
    also moved by the velocity estimate between samples when ``predict_with_velocity``.
    """

    tau_p: float = 0.2
    tau_v: float = 0.2
    predict_with_velocity: bool = True

    def __post_init__(self) -> None:
        check_positive("tau_p", self.tau_p)
        check_positive("tau_v", self.tau_v)
        if not isinstance(self.predict_with_velocity, bool):
            raise ConfigError("predict_with_velocity", self.predict_with_velocity, "must be true or false")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "") -> "LowPassConfig":
        return _from_mapping(cls, d, prefix)


# Largest bound on the human's velocity change per second (≈ 10 g): above it no person moves so.
ACCEL_LIMIT = 100.0
# The default: the smallest bound the presets' waypoint corners admit (a start or stop at
# 0.5 m/s within dt = 0.05 s), well above what a walking person does (a few m/s²).
DEFAULT_ACCEL_MAX = 10.0


@dataclass(frozen=True)
class SetMembershipConfig:
    """Set-membership estimator of the human (`estimation.set_membership`).

    delta_p [m], delta_v [m/s] ≥ 0: half-widths of the uniform per-coordinate uncertainty of
    Assumption 1 (the scenario's noise.delta_p, noise.delta_v).  accel_max [m/s²], 0 < a ≤
    ACCEL_LIMIT: ‖v_h(t) − v_h(s)‖ ≤ a·dt whenever |t − s| ≤ dt (the scenario's
    human.accel_max).  max_vertices ≥ 8: the largest polygon kept per coordinate before it is
    enlarged to fewer vertices (an outer approximation).  dt ≥ 0 [s]: the sampling period whose
    hold `error_bounds` covers (the time to the next sample; 0: the last update's interval).
    """

    delta_p: float = 0.0
    delta_v: float = 0.0
    accel_max: float = DEFAULT_ACCEL_MAX
    max_vertices: int = 64
    dt: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "delta_p", check_nonnegative("delta_p", self.delta_p))
        object.__setattr__(self, "delta_v", check_nonnegative("delta_v", self.delta_v))
        a = check_positive("accel_max", self.accel_max)
        if a > ACCEL_LIMIT:
            raise ConfigError("accel_max", self.accel_max, f"must be ≤ {ACCEL_LIMIT:g} m/s² (no person accelerates "
                              "faster; a path that needs more has corners too sharp for its sampling period)")
        object.__setattr__(self, "accel_max", a)
        if isinstance(self.max_vertices, bool) or not isinstance(self.max_vertices, (int, np.integer)) \
                or not 8 <= self.max_vertices <= 4096:
            raise ConfigError("max_vertices", self.max_vertices, "must be an integer, 8 ≤ max_vertices ≤ 4096")
        object.__setattr__(self, "dt", check_nonnegative("dt", self.dt))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "") -> "SetMembershipConfig":
        return _from_mapping(cls, d, prefix)
