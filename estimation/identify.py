"""System identification of the vehicle model (`estimation.vehicle`) from recordings.

A `Recording` is what an offboard controller sees of one vehicle: the velocity commands
it sent (times and values, held between sends) and the telemetry it got back (times,
positions, and velocities when the log has them), in the world frame (x east, y north).

The fit is output error, per horizontal axis: the model is simulated from the recorded
commands alone (`vehicle.axis_response`, exact for held commands) and compared with every
telemetry sample,

    minimise Σ (v_model(t_k) − v_tel(t_k))²  over K, θ, τ_f, τ_s, α

by `scipy.optimize.least_squares` (trust region, bounds, several starts; θ is a
continuous parameter because the response is exact between the delayed switch times).
A log without telemetry velocity (formsafe's own flight logs before they logged it) is
fitted on the mean velocity over 1 s windows of telemetry position instead.

The wander σ_w, τ_w is what the position does that the fitted response does not:
r(t) = p_tel(t) − p_tel(t₀) − ∫ v_model.  For an OU velocity error w (σ, τ) plus white
position noise (σ_p) its structure function is

    D(L) = E[(r(t + L) − r(t))²] = 2σ²τ²(L/τ − 1 + e^{−L/τ}) + 2σ_p²,

fitted to the empirical D over lags 0.05 s … 20 s.  What it covers is exactly what the
own-position filter must absorb: PX4's velocity-estimate error and the model's error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from .vehicle import VehicleModel, axis_response

AXES = ("e", "n")  # world x = east, y = north (the data's and PX4's naming)
WINDOW = 1.0  # [s] window of the position-increment fit
MIN_COMMAND_RANGE = 0.1  # [m/s] below this an axis's command carries no information


class IdentificationError(ValueError):
    """The recordings cannot identify the model (the message says which file/segment and why)."""


@dataclass
class Segment:
    """A labelled stretch of a recording [t0, t1) (e.g. one schedule segment of px4-sih)."""

    name: str
    t0: float
    t1: float


@dataclass
class Recording:
    """Commands and telemetry of one vehicle, world frame (x east, y north), seconds.

    vel may hold NaN rows (not logged); truth (optional) is the true position at t_truth."""

    name: str
    t_cmd: NDArray[np.float64]
    u_cmd: NDArray[np.float64]
    t_tel: NDArray[np.float64]
    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    segments: list[Segment] = field(default_factory=list)
    t_truth: Optional[NDArray[np.float64]] = None
    truth: Optional[NDArray[np.float64]] = None

    def __post_init__(self) -> None:
        # both are asked for at every residual evaluation of the fit: computed once
        self._has_velocity = bool(np.isfinite(self.vel).all(axis=1).mean() > 0.9) if len(self.vel) else False
        first = self.t_tel <= (self.t_tel[0] + 0.2 if len(self.t_tel) else 0.0)
        self._v0 = np.nanmean(self.vel[first], axis=0) if self._has_velocity else np.zeros(2)

    @property
    def has_velocity(self) -> bool:
        return self._has_velocity

    def initial_velocity(self) -> NDArray[np.float64]:
        """Telemetry velocity over the first 0.2 s (0 without velocity telemetry)."""
        return self._v0

    def problems(self) -> list[str]:
        """Why this recording cannot be used, per segment (empty: usable)."""
        out = []
        if len(self.t_cmd) < 2:
            out.append(f"{self.name}: no velocity commands")
        if len(self.t_tel) < 10 or not np.isfinite(self.pos).all(axis=1).any():
            out.append(f"{self.name}: no position telemetry")
        return out

    def excitation(self, axis: int) -> list[str]:
        """Segments (or the whole recording) whose command on `axis` is too flat to fit."""
        notes = []
        for seg in self.segments or [Segment(self.name, -math.inf, math.inf)]:
            sel = (self.t_cmd >= seg.t0) & (self.t_cmd < seg.t1)
            u = self.u_cmd[sel, axis]
            span = float(np.ptp(u)) if len(u) else 0.0
            if span < MIN_COMMAND_RANGE:
                notes.append(f"{self.name} [{seg.name}] axis {AXES[axis]}: too little excitation "
                             f"(command range {span:.3g} m/s < {MIN_COMMAND_RANGE} m/s)")
        return notes


@dataclass
class AxisFit:
    """The fitted response of one axis and how well it fits."""

    axis: str
    K: float
    theta: float
    tau_f: float
    tau_s: float
    alpha: float
    rms: float
    fit_pct: float
    n_samples: int
    target: str  # "velocity" or "window velocity" (position increments)
    fopdt: dict = field(default_factory=dict)
    segments: dict = field(default_factory=dict)  # segment name → RMS [m/s]

    def params(self) -> tuple[float, float, float, float, float]:
        return self.K, self.theta, self.tau_f, self.tau_s, self.alpha


@dataclass
class WanderFit:
    axis: str
    sigma_w: float
    tau_w: float
    sigma_p: float
    lags: list
    D: list
    D_model: list


# --- residuals ---------------------------------------------------------------------------
def _model_at(rec: Recording, axis: int, params: Sequence[float], t: NDArray) -> tuple[NDArray, NDArray]:
    K, theta, tau_f, tau_s, alpha = params
    v0 = float(rec.initial_velocity()[axis])
    tq = np.concatenate([[rec.t_tel[0]], t])
    v, x = axis_response(rec.t_cmd, rec.u_cmd[:, axis], K, theta, tau_f, tau_s, alpha, tq, v0)
    return v[1:], x[1:]


def _window_pairs(rec: Recording) -> tuple[NDArray, NDArray]:
    """Index pairs (k, k') of telemetry samples about WINDOW seconds apart (every sample once)."""
    ok = np.isfinite(rec.pos).all(axis=1)
    idx = np.flatnonzero(ok)
    t = rec.t_tel[idx]
    later = np.searchsorted(t, t + WINDOW)
    keep = later < len(idx)
    return idx[keep], idx[later[keep]]


def residuals(rec: Recording, axis: int, params: Sequence[float]) -> tuple[NDArray, NDArray, NDArray, str]:
    """(times, model, measured, target) for one recording: velocities at the telemetry
    times, or mean velocities over WINDOW-second windows of position."""
    if rec.has_velocity:
        ok = np.isfinite(rec.vel[:, axis])
        t = rec.t_tel[ok]
        return t, _model_at(rec, axis, params, t)[0], rec.vel[ok, axis], "velocity"
    a, b = _window_pairs(rec)
    ta, tb = rec.t_tel[a], rec.t_tel[b]
    _, xa = _model_at(rec, axis, params, ta)
    _, xb = _model_at(rec, axis, params, tb)
    span = tb - ta
    return 0.5 * (ta + tb), (xb - xa) / span, (rec.pos[b, axis] - rec.pos[a, axis]) / span, "window velocity"


def _stack_residuals(recs: Sequence[Recording], axis: int, params: Sequence[float]) -> NDArray:
    return np.concatenate([m - y for _, m, y, _ in (residuals(r, axis, params) for r in recs)])


# --- the fit -------------------------------------------------------------------------------
COARSE = 5  # telemetry thinning of the multi-start search
_LOWER = np.array([0.2, 0.0, 0.01, 0.0, 0.05])  # K, θ, τ_f, (τ_s − τ_f), α
_UPPER = np.array([3.0, 1.0, 5.0, 100.0, 1.0])


def _unpack(z: NDArray) -> tuple[float, float, float, float, float]:
    K, theta, tau_f, extra, alpha = (float(v) for v in z)
    return K, theta, tau_f, tau_f + extra, alpha


def fit_axis(recs: Sequence[Recording], axis: int, first_order: bool = False) -> AxisFit:
    """Output-error least squares of K, θ, τ_f, τ_s, α on one axis over all recordings
    (α = 1, i.e. FOPDT, with ``first_order``)."""
    def resid(z: NDArray) -> NDArray:
        p = _unpack(np.append(z, 1.0) if first_order else z)
        return _stack_residuals(recs, axis, p)

    def coarse_resid(z: NDArray) -> NDArray:
        p = _unpack(np.append(z, 1.0) if first_order else z)
        return _stack_residuals(coarse, axis, p)

    lo, hi = (_LOWER[:4], _UPPER[:4]) if first_order else (_LOWER, _UPPER)
    # The starts search on every COARSE-th telemetry sample (the commands are all kept: the
    # basin of the optimum is the same), the best is then polished on every sample.
    coarse = [replace(r, t_tel=r.t_tel[::COARSE], pos=r.pos[::COARSE], vel=r.vel[::COARSE]) for r in recs]
    # a few starts: PX4's dead time is 0.1–0.3 s; a one-mode (α ≈ 1) and a two-mode (α ≈ 2/3) vehicle
    starts = [[1.0, 0.18, 0.4, 5.0, 0.65], [1.0, 0.05, 0.4, 5.0, 0.95], [1.0, 0.3, 0.3, 5.0, 0.65]]
    best = None
    for s in starts:
        z0 = np.clip(np.array(s[:4] if first_order else s), lo + 1e-6, hi - 1e-6)
        sol = optimize.least_squares(coarse_resid, z0, bounds=(lo, hi), x_scale="jac", max_nfev=400)
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    best = optimize.least_squares(resid, np.clip(best.x, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), x_scale="jac",
                                  max_nfev=400)
    params = _unpack(np.append(best.x, 1.0) if first_order else best.x)
    return _summarise(recs, axis, params)


def _summarise(recs: Sequence[Recording], axis: int, params: Sequence[float]) -> AxisFit:
    parts = [residuals(r, axis, params) for r in recs]
    err = np.concatenate([m - y for _, m, y, _ in parts])
    meas = np.concatenate([y for _, _, y, _ in parts])
    rms = float(np.sqrt(np.mean(err ** 2)))
    fit = 100.0 * (1.0 - np.linalg.norm(err) / max(np.linalg.norm(meas - meas.mean()), 1e-300))
    seg_rms: dict[str, float] = {}
    for rec, (t, m, y, _) in zip(recs, parts):
        for seg in rec.segments:
            sel = (t >= seg.t0) & (t < seg.t1)
            if sel.any():
                seg_rms[f"{rec.name}:{seg.name}"] = float(np.sqrt(np.mean((m[sel] - y[sel]) ** 2)))
    K, theta, tau_f, tau_s, alpha = params
    return AxisFit(AXES[axis], K, theta, tau_f, tau_s, alpha, rms, float(fit), int(len(err)), parts[0][3],
                   segments=seg_rms)


def check_rms(model: VehicleModel, rec: Recording) -> dict[str, float]:
    """RMS [m/s] of the model's prediction on one recording, per axis ("e", "n")."""
    p = model.axes()
    out = {}
    for axis in range(2):
        params = (p.K[axis], p.theta[axis], p.tau_f[axis], p.tau_s[axis], p.alpha[axis])
        _, m, y, _ = residuals(rec, axis, params)
        out[AXES[axis]] = float(np.sqrt(np.mean((m - y) ** 2)))
    return out


# --- the wander ----------------------------------------------------------------------------------
def velocity_noise(recs: Sequence[Recording], axis: int, params: Sequence[float]) -> float:
    """The white part of the reported velocity: std of successive differences of its residual
    against the model, over √2 (the slow wander hardly changes between samples 20 ms apart)."""
    diffs = []
    for rec in recs:
        if rec.has_velocity:
            _, m, y, _ = residuals(rec, axis, params)
            diffs.append(np.diff(y - m))
    return float(np.std(np.concatenate(diffs)) / math.sqrt(2.0)) if diffs else 0.0


def structure_function(recs: Sequence[Recording], axis: int, params: Sequence[float],
                       lags: NDArray) -> NDArray:
    """Empirical D(L) of r = p_tel − p_tel(t₀) − ∫ v_model, pooled over recordings (0.05 s grid)."""
    sums, counts = np.zeros(len(lags)), np.zeros(len(lags))
    for rec in recs:
        ok = np.isfinite(rec.pos[:, axis])
        t = rec.t_tel[ok]
        grid = np.arange(t[0], t[-1], 0.05)
        if len(grid) < 10:
            continue
        _, x_model = _model_at(rec, axis, params, grid)
        r = np.interp(grid, t, rec.pos[ok, axis]) - x_model
        for k, L in enumerate(lags):
            step = int(round(L / 0.05))
            if 0 < step < len(r):
                d = r[step:] - r[:-step]
                sums[k] += float(np.sum(d * d))
                counts[k] += len(d)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def ou_structure(L: NDArray, sigma: float, tau: float, sigma_p: float) -> NDArray:
    """D(L) of the integral of an OU process (σ, τ) plus white noise σ_p (module docstring)."""
    return 2.0 * sigma ** 2 * tau ** 2 * (L / tau - 1.0 + np.exp(-L / tau)) + 2.0 * sigma_p ** 2


def fit_wander(recs: Sequence[Recording], axis: int, params: Sequence[float]) -> WanderFit:
    """σ_w, τ_w (and the white position noise σ_p) from the structure function, fitted in log D."""
    longest = min(float(r.t_tel[-1] - r.t_tel[0]) for r in recs)
    lags = np.unique(np.round(np.geomspace(0.05, max(0.1, min(20.0, longest / 3.0)), 28) / 0.05) * 0.05)
    D = structure_function(recs, axis, params, lags)
    ok = np.isfinite(D) & (D > 0)
    if ok.sum() < 5:
        raise IdentificationError(f"axis {AXES[axis]}: recordings too short to estimate the wander")
    L, Dk = lags[ok], D[ok]

    def resid(z: NDArray) -> NDArray:
        s, tau, sp = np.exp(z)
        return np.log(ou_structure(L, s, tau, sp)) - np.log(Dk)

    sol = optimize.least_squares(resid, np.log([0.2, 3.0, 0.05]), bounds=(np.log([1e-4, 0.05, 1e-5]),
                                                                          np.log([5.0, 200.0, 5.0])))
    s, tau, sp = (float(v) for v in np.exp(sol.x))
    return WanderFit(AXES[axis], s, tau, sp, L.tolist(), Dk.tolist(), ou_structure(L, s, tau, sp).tolist())


@dataclass
class PositionErrorFit:
    """The reported position's own error b = p_tel − p_true (recordings with a true position)."""

    axis: str
    sigma_b: float
    tau_b: float
    mean: float
    n_samples: int


def position_error_series(rec: Recording, axis: int) -> tuple[NDArray, NDArray]:
    """(grid, p_tel − p_true) on a 0.05 s grid over the overlap of telemetry and truth."""
    assert rec.t_truth is not None and rec.truth is not None
    lo, hi = max(rec.t_tel[0], rec.t_truth[0]), min(rec.t_tel[-1], rec.t_truth[-1])
    grid = np.arange(lo, hi, 0.05)
    ok = np.isfinite(rec.pos[:, axis])
    e = np.interp(grid, rec.t_tel[ok], rec.pos[ok, axis]) - np.interp(grid, rec.t_truth, rec.truth[:, axis])
    return grid, e


def fit_position_error(recs: Sequence[Recording], axis: int) -> Optional[PositionErrorFit]:
    """σ_b = RMS of b (its mean kept in: an offset is an error too) and τ_b = the integral
    time scale of b's autocorrelation up to its first zero (the correlation time a
    Gauss–Markov process with the same variance and the same integrated correlation has)."""
    series = [position_error_series(r, axis)[1] for r in recs if r.truth is not None]
    series = [e for e in series if len(e) > 40]
    if not series:
        return None
    allv = np.concatenate(series)
    sigma = float(np.sqrt(np.mean(allv ** 2)))
    lags = np.arange(0, min(2000, min(len(e) for e in series) // 2))
    acf = np.zeros(len(lags))
    for e in series:
        c = e - e.mean()
        var = float(np.mean(c * c))
        acf += np.array([np.mean(c[k:] * c[: len(c) - k]) / var for k in lags]) * len(e)
    acf /= sum(len(e) for e in series)
    first_zero = int(np.argmax(acf <= 0.0)) if np.any(acf <= 0.0) else len(acf)
    tau = float(0.05 * (np.sum(acf[:first_zero]) - 0.5))
    return PositionErrorFit(AXES[axis], sigma, max(tau, 0.05), float(allv.mean()), int(len(allv)))


def truth_recording(rec: Recording) -> Recording:
    """The same commands with the true position as the only telemetry (for the wander fit)."""
    assert rec.t_truth is not None and rec.truth is not None
    return Recording(rec.name + " (truth)", rec.t_cmd, rec.u_cmd, rec.t_truth, rec.truth,
                     np.full_like(rec.truth, np.nan), rec.segments)


# --- everything ----------------------------------------------------------------------------------
@dataclass
class Identification:
    """The identified model and the fits behind it."""

    model: VehicleModel
    axes: list[AxisFit]
    first_order: list[AxisFit]
    wander: list[WanderFit]
    position_error: list[Optional[PositionErrorFit]]
    notes: list[str]


def identify(recs: Sequence[Recording], source: str = "") -> Identification:
    """Fit the lag model on every axis, the FOPDT alternative for comparison, and the wander.

    Raises `IdentificationError` naming each recording/segment that cannot be used, when
    nothing usable is left."""
    notes: list[str] = []
    usable = []
    for rec in recs:
        why = rec.problems()
        notes += why
        if not why:
            usable.append(rec)
    if not usable:
        raise IdentificationError("nothing to fit: " + "; ".join(notes))
    fits, fo, wander, pos_err = [], [], [], []
    with_truth = [truth_recording(r) for r in usable if r.truth is not None]
    if not with_truth:
        notes.append("no true position in the recordings: the reported position's own error (position_error_std) "
                     "cannot be identified and is left out of the model's table; the wander is fitted on the reported position")
    for axis in range(2):
        flat = [n for r in usable for n in r.excitation(axis)]
        notes += flat
        excited = [r for r in usable if not r.excitation(axis) or len(r.excitation(axis)) < max(1, len(r.segments))]
        if not excited:
            raise IdentificationError(f"axis {AXES[axis]}: too little excitation in every recording: "
                                      + "; ".join(flat))
        fits.append(fit_axis(excited, axis))
        fo.append(fit_axis(excited, axis, first_order=True))
        # The true position, where known, separates the wander from the telemetry's own error.
        wander.append(fit_wander(with_truth or usable, axis, fits[-1].params()))
        pos_err.append(fit_position_error(usable, axis))
    sigma_v = [velocity_noise(usable, axis, fits[axis].params()) for axis in range(2)]
    sigma_b = [pe.sigma_b if pe else 0.0 for pe in pos_err]
    tau_b = [pe.tau_b if pe else 3.0 for pe in pos_err]
    model = VehicleModel(model="lag", gain=[f.K for f in fits], delay=[f.theta for f in fits],
                         tau_fast=[f.tau_f for f in fits], tau_slow=[max(f.tau_s, f.tau_f) for f in fits],
                         alpha=[f.alpha for f in fits], wander_std=[w.sigma_w for w in wander],
                         wander_tau=[w.tau_w for w in wander], position_error_std=sigma_b,
                         position_error_tau=tau_b, velocity_noise=sigma_v, source=source)
    return Identification(_rounded(model), fits, fo, wander, pos_err, notes)


def _rounded(m: VehicleModel) -> VehicleModel:
    """Four significant figures: the fit does not know the numbers better (and the table reads)."""
    def r(v):
        a = np.asarray(v, float)
        out = [float(f"{x:.4g}") for x in np.broadcast_to(a, (2,))]
        return out
    return VehicleModel(model=m.model, gain=r(m.gain), delay=r(m.delay), tau_fast=r(m.tau_fast),
                        tau_slow=r(m.tau_slow), alpha=r(m.alpha), wander_std=r(m.wander_std),
                        wander_tau=r(m.wander_tau), position_error_std=r(m.position_error_std),
                        position_error_tau=r(m.position_error_tau), velocity_noise=r(m.velocity_noise),
                        source=m.source)


# --- the own-position filter on a recording -----------------------------------------------------------------
CHI2_2_9973 = -2.0 * math.log(1.0 - 0.9973)  # χ²(2) quantile: P(NEES ≤ 11.83) = 0.9973 if consistent


@dataclass
class FilterCheck:
    """The vehicle-model Kalman filter run along a recording with a true position."""

    name: str
    nees_mean: float
    within_9973: float  # fraction of steps with NEES ≤ χ²₂(0.9973) (0.9973 if consistent)
    max_error: float
    rms_error: float
    rho1_final: float
    steps: int


def filter_along(rec: Recording, model: VehicleModel, sigma_eps: float = 1e-4,
                 margin_probability: float = 0.9973) -> Optional[FilterCheck]:
    """Feed the recording's commands and reported positions to `VehicleKalmanFilter` at the
    command times (the latest telemetry sample each time, as `formsafe fly` does) and
    compare its estimate with the true position.  None without a true position."""
    from .config import KalmanConfig
    from .kalman import VehicleKalmanFilter

    if rec.truth is None or rec.t_truth is None:
        return None
    kf = VehicleKalmanFilter(1, KalmanConfig(sigma_eps=[[sigma_eps, 0.0], [0.0, sigma_eps]], margin="filter",
                                             margin_probability=margin_probability), model, dt=0.05)
    nees, errs, started = [], [], False
    for k, tc in enumerate(rec.t_cmd):
        j = int(np.searchsorted(rec.t_tel, tc)) - 1
        if j < 0:
            continue
        z = rec.pos[j:j + 1]
        if not started:
            kf.reset(z)
            started = True
        else:
            kf.update(z)
        if rec.t_truth[0] <= tc <= rec.t_truth[-1]:
            true = np.array([[np.interp(tc, rec.t_truth, rec.truth[:, a]) for a in range(2)]])
            nees.append(float(kf.nees(true)[0]))
            errs.append(float(np.linalg.norm(true - kf.mean)))
        h = float(rec.t_cmd[k + 1] - tc) if k + 1 < len(rec.t_cmd) else 0.05
        kf.predict(rec.u_cmd[k:k + 1], h)
    n, e = np.asarray(nees), np.asarray(errs)
    return FilterCheck(rec.name, float(n.mean()), float((n <= CHI2_2_9973).mean()), float(e.max()),
                       float(np.sqrt(np.mean(e ** 2))), float(kf.rho1()), int(len(n)))
