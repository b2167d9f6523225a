"""Kalman filter (26) for each robot's own position, discretised exactly for the sample period.

Model (1), (25): ẋ_i = u_i, x̄_i = x_i + ε with ε ~ N(0, Σ_ε) per sample (Assumption 1).
The paper's filter (26) is the continuous-time Kalman–Bucy filter without process noise:

    x̂̇_i = u_i + K (x̂_i − x̄_i),   K = −Σ Σ_ε⁻¹,   Σ̇ = −Σ Σ_ε⁻¹ Σ,   Σ(0) = Σ_ε,  x̂_i(0) = x̄_i(0).

Its Riccati solution is Σ(t) = (Σ_ε⁻¹ + t Σ_ε⁻¹)⁻¹ = Σ_ε / (1 + t), which only makes sense if
Σ_ε in (26) is a noise *intensity* [m²·s].  Measurements arrive every dt seconds with a
per-sample covariance Σ_ε [m²], whose intensity is Σ_ε·dt.  With that reading the exact
discrete equivalent of (26) is the discrete Kalman filter with no process noise:

    predict over h:  x̂ ← x̂ + u h                       (exact: u is held over the step)
    update with z:   K = Σ (Σ + Σ_ε)⁻¹,  x̂ ← x̂ + K (z − x̂),  Σ ← (I − K) Σ (I − K)ᵀ + K Σ_ε Kᵀ

so that after k samples Σ_k = Σ_ε / (k + 1), i.e. Σ(t) = Σ_ε / (1 + t/dt): the continuous solution
of (26) at intensity Σ_ε·dt, sampled (`paper_covariance`).  Σ(t) → 0: the filter becomes
certain of its position, which is right only if the robot moves exactly by u.

Variant "process_noise": ẋ_i = u_i + w, w white with intensity Q [m²/s], so Q·h is added
over a step h.  Its gain is the constant steady-state gain of `control.dlqe` (A = C = G = I,
QN = Q·dt, RN = Σ_ε); Σ(t) is the exact covariance of that constant-gain filter, which
converges to dlqe's steady state (and, for small dt, to `control.lqe`'s continuous one).

A sample row with NaN/inf is a dropped sample: no update, Σ keeps growing by Q·h (the
margins of `estimation.margins` grow with it); it never reaches the estimate.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .config import ConfigError, KalmanConfig, check_positive
from .margins import rho1_filter, rho1_paper


def _rows_finite(z: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.isfinite(z).all(axis=1)


def _as_rows(name: str, value: ArrayLike, n: int) -> NDArray[np.float64]:
    a = np.asarray(value, dtype=float)
    if a.shape != (n, 2):
        raise ValueError(f"{name}: shape {a.shape}, expected ({n}, 2)")
    return a


def steady_state_gain(config: KalmanConfig, dt: float) -> tuple[NDArray, NDArray, NDArray]:
    """(K, P_prior, P_post) of the process-noise variant from ``control.dlqe``.

    Model x[k+1] = x[k] + u[k]·dt + w[k], Cov(w) = Q·dt; y[k] = x[k] + ε, Cov(ε) = Σ_ε.
    dlqe's P is the a-priori covariance; K = P (P + Σ_ε)⁻¹ and P_post = (I − K) P."""
    dt = check_positive("dt", dt)
    import control  # only here: importing python-control costs 0.7 s of every worker's start-up

    eye = np.eye(2)
    K, P, _ = control.dlqe(eye, eye, eye, config.Q * dt, config.sigma_eps)
    K, P = np.asarray(K, float), np.asarray(P, float)
    return K, P, (eye - K) @ P


def continuous_steady_state(config: KalmanConfig, dt: float) -> tuple[NDArray, NDArray]:
    """(L, P) of ``control.lqe`` for ẋ = u + w (intensity Q), y = x + v (intensity Σ_ε·dt):
    the continuous-time limit of the process-noise variant; P ≈ P_post of dlqe for small dt."""
    dt = check_positive("dt", dt)
    import control

    eye = np.eye(2)
    L, P, _ = control.lqe(np.zeros((2, 2)), eye, eye, config.Q, config.sigma_eps * dt)
    return np.asarray(L, float), np.asarray(P, float)


def paper_covariance(t: float | ArrayLike, sigma_eps: ArrayLike, dt: float) -> NDArray[np.float64]:
    """Σ(t) = Σ_ε / (1 + t/dt): the solution of (26)'s Riccati equation at intensity Σ_ε·dt,
    equal to the paper-variant filter's covariance after t/dt samples."""
    t = np.asarray(t, dtype=float)
    return np.asarray(sigma_eps, float) / (1.0 + t / dt)[..., None, None]


@njit(cache=True)
def _joseph_update(mean, cov, z, ok, R, K_fixed, fixed):
    """In place, for every row with ok: K = P(P + R)⁻¹ (or K_fixed), x̂ += K(z − x̂),
    P ← (I − K)P(I − K)ᵀ + K R Kᵀ, symmetrised."""
    for n in range(mean.shape[0]):
        if not ok[n]:
            continue
        P = cov[n]
        if fixed:
            K = K_fixed
        else:
            S = P + R
            det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
            K = np.empty((2, 2))
            K[0, 0] = (P[0, 0] * S[1, 1] - P[0, 1] * S[1, 0]) / det  # P S⁻¹, S⁻¹ = adj(S)/det
            K[0, 1] = (P[0, 1] * S[0, 0] - P[0, 0] * S[0, 1]) / det
            K[1, 0] = (P[1, 0] * S[1, 1] - P[1, 1] * S[1, 0]) / det
            K[1, 1] = (P[1, 1] * S[0, 0] - P[1, 0] * S[0, 1]) / det
        e0, e1 = z[n, 0] - mean[n, 0], z[n, 1] - mean[n, 1]
        mean[n, 0] += K[0, 0] * e0 + K[0, 1] * e1
        mean[n, 1] += K[1, 0] * e0 + K[1, 1] * e1
        IK = np.eye(2) - K
        Pn = np.zeros((2, 2))
        for a in range(2):  # (I − K) P (I − K)ᵀ + K R Kᵀ, written out for 2 × 2
            for b in range(2):
                acc = 0.0
                for c in range(2):
                    for d in range(2):
                        acc += IK[a, c] * P[c, d] * IK[b, d] + K[a, c] * R[c, d] * K[b, d]
                Pn[a, b] = acc
        cov[n] = 0.5 * (Pn + Pn.T)


class KalmanFilter:
    """Filter (26) for N robots at once (rows independent): ``mean`` (N,2), ``cov`` (N,2,2).

    ``dt`` is the sample period (used for the steady-state gain of the process-noise
    variant); `predict` may be called several times between samples with any h ≥ 0."""

    def __init__(self, n_robots: int, config: KalmanConfig | None = None, dt: float = 0.01):
        if int(n_robots) < 1:
            raise ConfigError("n_robots", n_robots, "must be ≥ 1")
        self.n = int(n_robots)
        self.config = config or KalmanConfig()
        self.dt = check_positive("dt", dt)
        self.R = self.config.sigma_eps
        self.Q = self.config.Q if self.config.variant == "process_noise" else np.zeros((2, 2))
        self.K_ss = steady_state_gain(self.config, dt)[0] if self.config.variant == "process_noise" else None
        self.mean = np.full((self.n, 2), np.nan)
        self.cov = np.broadcast_to(self.R, (self.n, 2, 2)).copy()

    def reset(self, z0: ArrayLike) -> None:
        """x̂_i(0) = x̄_i(0), Σ(0) = Σ_ε (26).  Every row must be finite: there is no prior."""
        z0 = _as_rows("z0", z0, self.n)
        if not np.all(np.isfinite(z0)):
            bad = int(np.flatnonzero(~_rows_finite(z0))[0])
            raise ValueError(f"z0[{bad}] = {z0[bad].tolist()}: the first sample must be finite (x̂_i(0) = x̄_i(0))")
        self.mean = z0.copy()
        self.cov = np.broadcast_to(self.R, (self.n, 2, 2)).copy()

    def predict(self, u: ArrayLike, h: float) -> None:
        """Propagate over h seconds with the held velocity command u (N,2): x̂ += u h, Σ += Q h."""
        if not (h >= 0.0 and math.isfinite(h)):
            raise ValueError(f"h = {h!r}: must be a finite number ≥ 0")
        u = _as_rows("u", u, self.n)
        if not np.isfinite(u).all():
            raise ValueError("u: the velocity command must be finite (it is the robot's own command)")
        self.mean = self.mean + u * h
        if h > 0.0 and self.Q.any():
            self.cov = self.cov + self.Q * h

    def gain(self, rows: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Gain for the given rows: time-varying (paper) or dlqe's constant one (process noise)."""
        if self.K_ss is not None:
            return np.broadcast_to(self.K_ss, (int(rows.sum()), 2, 2))
        P = self.cov[rows]
        return P @ np.linalg.inv(P + self.R)

    def update(self, z: ArrayLike) -> None:
        """Correct with the samples z (N,2); rows with NaN/inf are skipped (dropped samples)."""
        z = _as_rows("z", z, self.n)
        ok = _rows_finite(z)
        if not ok.any():
            return
        fixed = self.K_ss is not None
        K = np.ascontiguousarray(self.K_ss) if fixed else np.zeros((2, 2))
        # Joseph form, the exact covariance for any gain (and it stays symmetric PSD), row by
        # row in compiled code: `gain` + `_joseph_reference` are the same in NumPy.
        _joseph_update(self.mean, self.cov, np.where(ok[:, None], z, 0.0), ok, self.R, K, fixed)

    def _joseph_reference(self, z: ArrayLike) -> None:
        """The NumPy form of `update` (kept as the readable reference; tests pin them together)."""
        z = _as_rows("z", z, self.n)
        ok = _rows_finite(z)
        if not ok.any():
            return
        K = self.gain(ok)
        innov = z[ok] - self.mean[ok]
        self.mean[ok] = self.mean[ok] + np.einsum("nij,nj->ni", K, innov)
        IK = np.eye(2) - K
        P = IK @ self.cov[ok] @ np.swapaxes(IK, 1, 2) + K @ self.R @ np.swapaxes(K, 1, 2)
        self.cov[ok] = 0.5 * (P + np.swapaxes(P, 1, 2))

    def rho1(self) -> float:
        """The margin ρ₁ the robust law should use now: constant from Σ_ε ("paper") or ρ₁(t)
        from Σ(t) at ``margin_probability`` ("filter"); feed it to Assumptions 3–4."""
        if self.config.margin == "paper":
            return rho1_paper(self.R)
        return rho1_filter(self.cov, self.config.margin_probability)

    def nees(self, truth: ArrayLike) -> NDArray[np.float64]:
        """Normalised estimation error squared (x − x̂)ᵀ Σ⁻¹ (x − x̂) per robot; χ²(2) if consistent."""
        e = _as_rows("truth", truth, self.n) - self.mean
        return np.einsum("ni,nij,nj->n", e, np.linalg.inv(self.cov), e)


class VehicleKalmanFilter:
    """Own-position filter for a robot that moves by a `VehicleModel`, not by its command.

    The paper's (26) predicts with x̂̇ = u, i.e. it assumes the robot executes its command
    exactly.  A lagging, wandering vehicle does not, and a filter without process noise
    then stops listening to its measurements and drifts.  This is the Kalman filter of the
    model itself (`estimation.vehicle`), per robot and axis, on the state s = [x, w, b]:

        ẋ = v_r(u) − w + η,   ẇ = −w/τ_w + sqrt(2σ_w²/τ_w) ξ_w,   ḃ = −b/τ_b + sqrt(2σ_b²/τ_b) ξ_b,
        z = x + b + ε,  ε ~ N(0, Σ_ε) (Assumption 1, Σ_ε diagonal),

    where v_r(u) is the model's deterministic response to the commands sent (dead time and
    both modes, `LagResponse`), w the wander (the autopilot's velocity-estimate error plus
    the model's error, as identified), b the reported position's own slowly varying error
    and η an optional white model error of intensity Q ([estimation.kalman] Q, variant
    "process_noise").  The prediction over h is exact (`vehicle.ou_step`):
    x̂ ← x̂ + ∫v_r − β ŵ, ŵ ← a ŵ, b̂ ← a_b b̂, P ← F P Fᵀ + Q_d; the update is the Joseph
    form with H = [1, 0, 1].  The wander keeps P away from 0, so the filter keeps
    listening; the position block of P is an honest Σ(t) for ρ₁(t) (`estimation.margins`),
    b included (a position error the filter cannot average away).  NaN rows are dropped
    samples, as in `KalmanFilter`.
    """

    H = np.array([1.0, 0.0, 1.0])

    def __init__(self, n_robots: int, config: KalmanConfig, model, dt: float = 0.05):
        from .vehicle import LagResponse

        if int(n_robots) < 1:
            raise ConfigError("n_robots", n_robots, "must be ≥ 1")
        self.n, self.config, self.model = int(n_robots), config, model
        self.dt = check_positive("dt", dt)
        R = np.asarray(config.sigma_eps, float)
        if abs(R[0, 1]) > 1e-12 * max(R[0, 0], R[1, 1]):
            raise ConfigError("sigma_eps", R.tolist(), "the vehicle-model filter needs a diagonal Σ_ε (per axis)")
        self.R = R
        self.r_axis = np.diag(R).copy()
        self.q_axis = np.diag(config.Q).copy() if config.variant == "process_noise" else np.zeros(2)
        self.params = model.axes()
        self._response_cls = LagResponse
        self.state = np.full((self.n, 2, 3), np.nan)  # robot, axis, [x, w, b]
        self.P = np.zeros((self.n, 2, 3, 3))
        self.response = LagResponse(self.params, self.n, 2)
        self.nis = np.full(self.n, np.nan)  # the last update's normalised innovation squared, χ²(2)

    @property
    def mean(self) -> NDArray[np.float64]:
        """x̂ (N, 2)."""
        return self.state[:, :, 0]

    @property
    def cov(self) -> NDArray[np.float64]:
        """Covariance (N, 2, 2) of the position estimate (the axes are independent)."""
        out = np.zeros((self.n, 2, 2))
        out[:, 0, 0], out[:, 1, 1] = self.P[:, 0, 0, 0], self.P[:, 1, 0, 0]
        return out

    @property
    def wander_estimate(self) -> NDArray[np.float64]:
        """ŵ (N, 2): the estimated velocity error the vehicle moves with (true ≈ v_r − ŵ)."""
        return self.state[:, :, 1].copy()

    def reset(self, z0: ArrayLike) -> None:
        """x̂(0) = z̄(0) with Σ_ε + σ_b², ŵ = b̂ = 0 with their stationary variances, at rest."""
        z0 = _as_rows("z0", z0, self.n)
        if not np.all(np.isfinite(z0)):
            bad = int(np.flatnonzero(~_rows_finite(z0))[0])
            raise ValueError(f"z0[{bad}] = {z0[bad].tolist()}: the first sample must be finite (x̂_i(0) = x̄_i(0))")
        p = self.params
        self.state = np.zeros((self.n, 2, 3))
        self.state[:, :, 0] = z0
        self.P[:] = 0.0
        self.P[:, :, 0, 0] = self.r_axis + p.sigma_b ** 2
        self.P[:, :, 1, 1] = p.sigma_w ** 2
        self.P[:, :, 2, 2] = p.sigma_b ** 2
        self.P[:, :, 0, 2] = self.P[:, :, 2, 0] = -p.sigma_b ** 2  # x = z − b − ε: x and b anticorrelated
        self.response = self._response_cls(self.params, self.n, 2)

    def _transition(self, h: float) -> tuple[NDArray, NDArray]:
        """(F, Q_d) per axis (2, 3, 3) for a step of h seconds."""
        from .vehicle import ou_step

        p = self.params
        a, beta, var_w, var_i, cov_wi = ou_step(np.maximum(p.sigma_w, 1e-300), p.tau_w, h)
        a_b = np.exp(-h / p.tau_b)
        F = np.zeros((2, 3, 3))
        F[:, 0, 0], F[:, 0, 1], F[:, 1, 1], F[:, 2, 2] = 1.0, -beta, a, a_b
        Q = np.zeros((2, 3, 3))
        Q[:, 0, 0] = var_i + self.q_axis * h
        Q[:, 0, 1] = Q[:, 1, 0] = -cov_wi  # x takes −∫w
        Q[:, 1, 1] = var_w
        Q[:, 2, 2] = p.sigma_b ** 2 * (1.0 - a_b ** 2)
        return F, Q

    def predict(self, u: ArrayLike, h: float) -> None:
        """Propagate over h seconds with the command u (N, 2) sent now and held."""
        if not (h >= 0.0 and math.isfinite(h)):
            raise ValueError(f"h = {h!r}: must be a finite number ≥ 0")
        u = _as_rows("u", u, self.n)
        if not np.isfinite(u).all():
            raise ValueError("u: the velocity command must be finite (it is the robot's own command)")
        self.response.command(u)
        disp = self.response.advance(h)
        if h == 0.0:
            return
        F, Q = self._transition(h)
        self.state = np.einsum("aij,raj->rai", F, self.state)
        self.state[:, :, 0] += disp
        self.P = np.einsum("aij,rajk,alk->rail", F, self.P, F) + Q

    def update(self, z: ArrayLike) -> None:
        """Correct with the samples z (N, 2); rows with NaN/inf are skipped (dropped samples)."""
        z = _as_rows("z", z, self.n)
        ok = _rows_finite(z)
        # NaN for every robot without a sample: a sample of an earlier update must not be counted
        # again by the consistency check (analysis.monitor.AssumptionWatch.sample_nis)
        self.nis = np.full(self.n, np.nan)
        if not ok.any():
            return
        P, s, H = self.P[ok], self.state[ok], self.H
        S = np.einsum("i,raij,j->ra", H, P, H) + self.r_axis
        K = np.einsum("raij,j->rai", P, H) / S[:, :, None]
        innov = z[ok] - np.einsum("i,rai->ra", H, s)
        # ν_aᵀ S_a⁻¹ ν_a summed over the two independent axes: χ²(2) when the model is right (the
        # flight's consistency check: no truth there, only the measurements' own surprise)
        self.nis[ok] = np.sum(innov * innov / S, axis=1)
        self.state[ok] = s + K * innov[:, :, None]
        IK = np.eye(3) - K[..., :, None] * H[None, None, None, :]
        KR = K[..., :, None] * K[..., None, :] * self.r_axis[None, :, None, None]
        Pn = np.einsum("raij,rajk,ralk->rail", IK, P, IK) + KR
        self.P[ok] = 0.5 * (Pn + np.swapaxes(Pn, -1, -2))

    def predicted_mean(self) -> NDArray[np.float64]:
        """x̂ at t + θ (per axis, θ the model's dead time) from the commands already sent, the
        last held: where the robot will be when a command sent now takes effect (a Smith
        predictor; `control.predict`).  The wander's expected part −∫ŵ over θ is included."""
        from .vehicle import ou_step

        theta = self.params.theta
        out = self.mean.copy()
        for a in range(2):
            if theta[a] <= 0.0:
                continue
            out[:, a] += self.response.preview(float(theta[a]))[:, a]
            beta = ou_step(np.maximum(self.params.sigma_w, 1e-300), self.params.tau_w, float(theta[a]))[1]
            out[:, a] -= beta[a] * self.state[:, a, 1]
        return out

    def steady_covariance(self, steps: int = 20000, tol: float = 1e-12) -> NDArray[np.float64]:
        """The position covariance (2, 2) after an update once P has converged (sampling every dt)."""
        F, Q = self._transition(self.dt)
        P = np.zeros((2, 3, 3))
        p = self.params
        P[:, 0, 0], P[:, 1, 1], P[:, 2, 2] = self.r_axis + p.sigma_b ** 2, p.sigma_w ** 2, p.sigma_b ** 2
        H = self.H
        for _ in range(steps):
            S = np.einsum("i,aij,j->a", H, P, H) + self.r_axis
            K = np.einsum("aij,j->ai", P, H) / S[:, None]
            IK = np.eye(3) - K[:, :, None] * H[None, None, :]
            post = np.einsum("aij,ajk,alk->ail", IK, P, IK) + K[:, :, None] * K[:, None, :] * self.r_axis[:, None, None]
            nxt = np.einsum("aij,ajk,alk->ail", F, post, F) + Q
            if np.max(np.abs(nxt - P)) < tol:
                P = nxt
                break
            P = nxt
        return np.diag(post[:, 0, 0])

    def rho1(self) -> float:
        """ρ₁ in use: constant from Σ_ε ("paper") or from the position block of P ("filter")."""
        if self.config.margin == "paper":
            return rho1_paper(self.R)
        return rho1_filter(self.cov, self.config.margin_probability)

    def nees(self, truth: ArrayLike) -> NDArray[np.float64]:
        """(x − x̂)ᵀ Σ⁻¹ (x − x̂) per robot with the position covariance; χ²(2) if consistent."""
        e = _as_rows("truth", truth, self.n) - self.mean
        c = self.cov
        return e[:, 0] ** 2 / c[:, 0, 0] + e[:, 1] ** 2 / c[:, 1, 1]
