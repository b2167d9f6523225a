"""The closed loop of `analysis.simulate` in one compiled call per block of samples, for the
paper's own set-up: what a Monte Carlo campaign runs thousands of times.

Each sample of the general loop is a few dozen small NumPy and Numba calls between Python
objects (sensors, the Kalman filter (26), the active–passive estimator (17)–(23), the law
(15)/(27), the substeps, the safety monitor); their Python glue, not their arithmetic, is most of
a sample's cost.  Here one Numba function runs up to BLOCK samples in a row on the very arrays
those objects hold (the filter's mean and covariance, the estimator's state, the vehicles'
positions) and calls the same compiled kernels (`estimation.kalman._joseph_update`,
`estimation.active_passive_flow.update`, `safety.barriers._law_kernel`, `_margins`,
`_distances`, `_substep_bound`).  The random draws come from the run's own
`numpy.random.Generator` inside the compiled code (Numba draws NumPy's streams), in the general
loop's order, so a run gives the same numbers either way (tests/core/test_fastloop.py pins
every logged array bit for bit).

It applies only where every part of a sample is one of those (`eligible`): the integrator
vehicle without wander or reported-position error, a Σ_ε with independent axes, the paper's
Kalman filter (either variant) with a constant margin, the compiled active–passive estimator, the
gradient laws without a QP filter, prediction or wander compensation, a team of at most 64.
Anything that needs the general loop's judgement — the estimates leaving the barriers' domain, a
stiff substep, a true distance below its limit (the safety monitor's episode), a non-finite
value — stops the block at that sample with its measurement already taken and the interval not
yet run; the general loop runs that interval (and raises, relaxes or records as it always does),
and the block loop takes over again once no violation episode is open.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np
from numba import njit
from numpy.typing import NDArray

from estimation import active_passive_flow as _flow
from estimation.active_passive import BAND_SPLIT, COMPILED
from estimation.kalman import KalmanFilter, _joseph_update
from safety.barriers import _distances, _law_kernel, _margins
from safety.neighbours import SMALL_TEAM

BLOCK = 64  # samples per compiled call: Ctrl-C is seen between calls (a few milliseconds)
DONE, MEASURED = 0, 1  # the block ran to its end | it stopped at a sample whose interval is left to Python


def eligible(scenario: Any, stack: Any, sensors: Any, vehicles: Any) -> bool:
    """Whether every part of a sample of this run is one the compiled block reproduces exactly."""
    p = vehicles.params
    own, human = stack.own, stack.human
    factor = sensors.factor
    return bool(
        vehicles._direct and not np.any(p.sigma_w > 0) and not np.any(p.sigma_b > 0)
        and stack.law in ("robust", "nominal") and stack.qp_filter is None
        and not stack.predict and not stack.compensate_wander
        and type(own) is KalmanFilter and getattr(own.config, "margin", "paper") != "filter"
        and stack.own_kind in ("kalman", "kalman-q") and stack.human_kind == "active-passive"
        and getattr(human, "compiled", False) and human.method_for(human.n) in COMPILED
        and not callable(getattr(human, "error_bounds", None))  # e_x, e_v constant: the design values
        and not sensors.own_free and not sensors.human_free
        and (factor is None or (factor[0, 1] == 0.0 and factor[1, 0] == 0.0))
        and 0 < len(vehicles.x) <= min(SMALL_TEAM, _flow.SMALL_TEAM) and vehicles.x.shape[1] == 2)


class CompiledBlocks:
    """The compiled blocks of one run (see the module docstring): `run(k0, k1)` advances the
    stack, the vehicles and the run's Generator through samples k0 … and returns the samples'
    log fields, how far it got and whether the last one still needs its interval."""

    def __init__(self, scenario: Any, stack: Any, sensors: Any, vehicles: Any, rng: np.random.Generator,
                 interval: Any):
        self.s, self.stack, self.vehicles, self.rng = scenario, stack, vehicles, rng
        self.dt = float(scenario.get("dt"))
        path = scenario.human_path
        self.path_t, self.path_p = np.ascontiguousarray(path.times, float), np.ascontiguousarray(path.points, float)
        f = sensors.factor
        self.noise = np.array([0.0, 0.0] if f is None else [f[0, 0], f[1, 1]])
        self.has_noise = f is not None
        self.sense = np.array([sensors.delta_p, sensors.delta_v, sensors.R_s, sensors.dropout], float)
        own = stack.own
        self.Q, self.q_any = np.ascontiguousarray(own.Q, float), bool(own.Q.any())
        self.K = np.ascontiguousarray(own.K_ss, float) if own.K_ss is not None else np.zeros((2, 2))
        self.offsets = np.ascontiguousarray(scenario.offsets, float)
        p = stack.params
        self.law = np.array([p.R, p.x0[0], p.x0[1], p.d_s, p.d_s_h, p.R_z, p.R_s, float(p.delta)], float)
        self.gain = float(stack.controller.gain)
        self.max_speed = math.inf if stack.max_speed is None else float(stack.max_speed)
        nominal = scenario.nominal_params()
        self.monitor = np.array([nominal.d_s, nominal.d_s_h, scenario.R], float)
        self.ws_x0 = np.ascontiguousarray(interval.x0, float)
        self.step = np.array([interval.kappa, interval.h_min], float)
        human = stack.human
        self.method = _flow.EXACT if human.method_for(human.n) == "exact" else _flow.CHEBYSHEV

    def run(self, k0: int, k1: int) -> tuple[int, int, dict[str, NDArray], tuple[NDArray, NDArray, NDArray]]:
        """Samples k0 … k1 − 1; returns (k, status, fields of samples k0 … k − 1, the measurement of
        sample k when status is MEASURED).  The stack's and the vehicles' state move with it."""
        st, own, human, veh = self.stack, self.stack.own, self.stack.human, self.vehicles
        n, B = len(veh.x), k1 - k0
        own.mean, own.cov = np.ascontiguousarray(own.mean, float).copy(), np.ascontiguousarray(own.cov, float).copy()
        veh.x = np.ascontiguousarray(veh.x, float).copy()
        if human._checked_state is None or any(a is not b for a, b in zip(
                (human.xi, human.p, human.delta_hat, human.k), human._checked_state)):
            human._own_state()
        if human._work is None:
            human._work = np.empty((5, n if self.method == _flow.CHEBYSHEV else 1, 16))
        human._par[0] = self.dt
        out = {name: np.empty((B,) + shape, dtype) for name, shape, dtype in _fields(n)}
        z = np.empty((3, n, 2))
        since = np.array([st._since_update])
        k, status = _blocks(k0, k1, self.dt, self.rng, self.path_t, self.path_p, self.noise, self.has_noise,
                            self.sense, own.mean, own.cov, own.R, self.K, own.K_ss is not None, self.Q, self.q_any,
                            human.xi, human.p, human.delta_hat, human.k, human._par, human._gains, self.method,
                            BAND_SPLIT, human._work, _flow.SMALL_TEAM, self.offsets, self.law, self.gain,
                            self.max_speed, self.step, veh.x, self.ws_x0, self.monitor, since,
                            out["x_true"], out["x_meas"], out["x_hat"], out["x_cov"], out["human_true"],
                            out["human_vel_true"], out["human_hat"], out["human_vel_hat"], out["u_law"],
                            out["u_cmd"], out["V"], out["saturated"], out["min_dist_robot"],
                            out["min_dist_human"], out["max_radius"], out["substeps"], z)
        st._since_update = float(since[0])
        human.method = "exact" if self.method == _flow.EXACT else "chebyshev"
        done = k - k0
        fields = {name: a[:done] for name, a in out.items()}
        if done:
            veh._u = fields["u_cmd"][-1].copy()  # the command the vehicles hold, as after `command`
        return k, status, fields, (z[0].copy(), z[1].copy(), z[2].copy())


def _fields(n: int) -> list[tuple[str, tuple, Any]]:
    vec, per, mat = (n, 2), (n,), (n, 2, 2)
    return [("x_true", vec, float), ("x_meas", vec, float), ("x_hat", vec, float), ("x_cov", mat, float),
            ("human_true", (2,), float), ("human_vel_true", (2,), float), ("human_hat", vec, float),
            ("human_vel_hat", vec, float), ("u_law", vec, float), ("u_cmd", vec, float), ("V", per, float),
            ("saturated", per, np.bool_), ("min_dist_robot", per, float), ("min_dist_human", per, float),
            ("max_radius", per, float), ("substeps", (), np.int64)]


@njit(cache=True)
def _path_state(ts, ps, t, out_p, out_v):
    """`HumanPath.state` into out_p, out_v (the same arithmetic)."""
    m = ts.shape[0]
    if t <= ts[0]:
        out_p[0], out_p[1], out_v[0], out_v[1] = ps[0, 0], ps[0, 1], 0.0, 0.0
        return
    if t >= ts[m - 1]:
        out_p[0], out_p[1], out_v[0], out_v[1] = ps[m - 1, 0], ps[m - 1, 1], 0.0, 0.0
        return
    k = np.searchsorted(ts, t, side="right") - 1
    span = ts[k + 1] - ts[k]
    for c in range(2):
        v = (ps[k + 1, c] - ps[k, c]) / span
        out_v[c] = v
        out_p[c] = ps[k, c] + v * (t - ts[k])


@njit(cache=True)
def _measure(rng, x, xh, vh, noise, has_noise, sense, z_own, z_hp, z_hv):
    """`analysis.simulate.Sensors` for this set-up, drawing in its order."""
    n = x.shape[0]
    if has_noise:
        e = rng.standard_normal((n, 2))
        for i in range(n):
            z_own[i, 0] = x[i, 0] + e[i, 0] * noise[0]
            z_own[i, 1] = x[i, 1] + e[i, 1] * noise[1]
    else:
        z_own[:] = x
    dp, dv, R_s, dropout = sense[0], sense[1], sense[2], sense[3]
    up = rng.uniform(-dp, dp, (n, 2))
    uv = rng.uniform(-dv, dv, (n, 2))
    for i in range(n):
        far = np.sqrt((x[i, 0] - xh[0]) * (x[i, 0] - xh[0]) + (x[i, 1] - xh[1]) * (x[i, 1] - xh[1])) > R_s
        for c in range(2):
            z_hp[i, c] = np.nan if far else xh[c] + up[i, c]
            z_hv[i, c] = np.nan if far else vh[c] + uv[i, c]
    if dropout > 0:
        lost = rng.random((3, n))
        for i in range(n):
            if lost[0, i] < dropout:
                z_own[i, :] = np.nan
            if lost[1, i] < dropout:
                z_hp[i, :] = np.nan
            if lost[2, i] < dropout:
                z_hv[i, :] = np.nan


@njit(cache=True)
def _estimates(xi, par, since, x_h, v_h):
    """`ControlStack.estimates`: x̂_h = ξ position + origin, extrapolated over `since`; v̂_h."""
    for i in range(xi.shape[0]):
        for c in range(2):
            v_h[i, c] = xi[i, 2 + c]
            x_h[i, c] = (xi[i, c] + par[8 + c]) + xi[i, 2 + c] * since


@njit(cache=True)
def _law(mean, x_h, v_h, off, law, gain, max_speed, no_list, V, grad, u_law, u, sat):
    """(15)/(27) and the stack's saturation; False where the general loop must judge (the domain,
    non-finite input)."""
    status = _law_kernel(mean, x_h, off, no_list, no_list, True, law[0], law[1], law[2], law[3], law[4], law[5],
                         law[6], law[7], True, V, grad)
    if status != 0:
        return False
    for i in range(mean.shape[0]):
        if not (np.isfinite(v_h[i, 0]) and np.isfinite(v_h[i, 1])):
            return False
        u_law[i, 0] = v_h[i, 0] - gain * grad[i, 0]
        u_law[i, 1] = v_h[i, 1] - gain * grad[i, 1]
        speed = np.sqrt(u_law[i, 0] * u_law[i, 0] + u_law[i, 1] * u_law[i, 1])
        sat[i] = speed > max_speed
        scale = max_speed / max(speed, 1e-300) if sat[i] else 1.0
        u[i, 0], u[i, 1] = u_law[i, 0] * scale, u_law[i, 1] * scale
        if not (np.isfinite(u[i, 0]) and np.isfinite(u[i, 1])):
            return False
    return True


@njit(cache=True)
def _substep_bound(u, margins, kappa):
    """min_i κ·max(margin_i, 0)/(‖u_i‖ + 1e-12): the longest substep in which no robot covers more
    than κ of its distance to the nearest barrier (NaN when a margin is NaN, as in NumPy); the
    general loop's (`analysis.simulate._Interval`) and the blocks'."""
    best = np.inf
    for i in range(u.shape[0]):
        m = margins[i]
        step = kappa * (m if (m > 0.0 or m != m) else 0.0) / (np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1]) + 1e-12)
        if step < best or step != step:
            best = step
            if step != step:
                break
    return best


@njit(cache=True)
def _substep_length(u, margins, kappa, h_min, ts, t, tau, dt):
    """`_Interval._substep` for a sampled integrator; NaN where the general loop must judge."""
    best = _substep_bound(u, margins, kappa)
    if not (best >= h_min):  # stiff, or NaN
        return np.nan
    t_next = t + dt
    for b in ts:
        if b > t and b < t + dt and b > t + tau + 1e-12:
            t_next = b
            break
    left = t_next - (t + tau)
    return left if left < best else best


@njit(cache=True)
def _blocks(k0, k1, dt, rng, path_t, path_p, noise, has_noise, sense, mean, cov, R_eps, K, fixed, Q, q_any,
            xi, p, dh, kap, par, gains, method, band_split, work, small_team, off, law, gain, max_speed, step, x,
            ws_x0, monitor, since, o_x, o_z, o_xhat, o_cov, o_h, o_hv, o_hh, o_hvh, o_ulaw, o_u, o_V, o_sat,
            o_minr, o_minh, o_maxr, o_sub, z):
    """Samples k0 … k1 − 1 of `analysis.simulate._loop` (see the module docstring); returns
    (k, DONE) or (k, MEASURED) with sample k measured (its samples in z) and not yet integrated."""
    n = x.shape[0]
    no_list = np.zeros(1, np.int64)
    xh, vh, xh_sub, vh_sub = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    xh_row = np.empty((1, 2))
    x_h, v_h = np.empty((n, 2)), np.empty((n, 2))
    V, grad, u_law, u, sat = np.empty(n), np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2)), np.empty(n, np.bool_)
    margins, near, hum, rad = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    ok = np.empty(n, np.bool_)
    zw = np.empty((n, 2))
    for k in range(k0, k1):
        j = k - k0
        t = k * dt
        _path_state(path_t, path_p, t, xh, vh)
        _measure(rng, x, xh, vh, noise, has_noise, sense, z[0], z[1], z[2])
        any_ok = False
        for i in range(n):
            ok[i] = np.isfinite(z[0, i, 0]) and np.isfinite(z[0, i, 1])
            any_ok = any_ok or ok[i]
            zw[i, 0] = z[0, i, 0] if ok[i] else 0.0
            zw[i, 1] = z[0, i, 1] if ok[i] else 0.0
        if any_ok:
            _joseph_update(mean, cov, zw, ok, R_eps, K, fixed)
        _flow.update(xi, p, dh, z[1], z[2], mean, no_list[:0], no_list[:0], par, gains, method, band_split,
                     xi, p, dh, kap, work)
        since[0] = 0.0
        x_start, mean_start, cov_start = x.copy(), mean.copy(), cov.copy()
        tau, n_sub, fine = 0.0, 0, True
        while t + tau < t + dt - 1e-12:
            _estimates(xi, par, since[0], x_h, v_h)
            if not _law(mean, x_h, v_h, off, law, gain, max_speed, no_list, V, grad, u_law, u, sat):
                fine = False
                break
            if n_sub == 0:
                o_xhat[j], o_hh[j], o_hvh[j] = mean, x_h, v_h
                o_ulaw[j], o_u[j], o_V[j], o_sat[j] = u_law, u, V, sat
            _margins(mean, x_h, law[1:3].copy(), law[0], law[3], law[4], margins)
            h = _substep_length(u, margins, step[0], step[1], path_t, t, tau, dt)
            if h != h:
                fine = False
                break
            for i in range(n):
                for c in range(2):
                    x[i, c] = (x[i, c] + u[i, c] * h) - 0.0  # the vehicles' x + u h − ∫w (no wander)
                    mean[i, c] = mean[i, c] + u[i, c] * h
            if q_any and h > 0.0:
                for i in range(n):
                    for a in range(2):
                        for b in range(2):
                            cov[i, a, b] = cov[i, a, b] + Q[a, b] * h
            since[0] += h
            tau += h
            n_sub += 1
            _path_state(path_t, path_p, t + tau, xh_sub, vh_sub)
            xh_row[0] = xh_sub
            _distances(x, xh_row, ws_x0, near, hum, rad)
            below = False
            for i in range(n):
                below = below or near[i] < monitor[0] or hum[i] < monitor[1] or rad[i] >= monitor[2]
            if below:  # a true distance below its limit: the safety monitor's episode, in Python
                fine = False
                break
            for i in range(n):
                if n_sub == 1:
                    o_minr[j, i], o_minh[j, i], o_maxr[j, i] = near[i], hum[i], rad[i]
                else:  # np.minimum / np.maximum: NaN when either is NaN
                    a = o_minr[j, i]
                    o_minr[j, i] = a if (a < near[i] or a != a) else near[i]
                    a = o_minh[j, i]
                    o_minh[j, i] = a if (a < hum[i] or a != a) else hum[i]
                    a = o_maxr[j, i]
                    o_maxr[j, i] = a if (a > rad[i] or a != a) else rad[i]
        if not fine:  # back to the measured sample: the general loop integrates it
            x[:], mean[:], cov[:] = x_start, mean_start, cov_start
            since[0] = 0.0
            return k, 1
        o_x[j], o_z[j], o_cov[j], o_h[j], o_hv[j], o_sub[j] = x_start, z[0], cov_start, xh, vh, n_sub
    return k1, 0


def block_records(fields: dict[str, NDArray], k0: int, dt: float, stack: Any, offsets: NDArray
                  ) -> dict[str, NDArray]:
    """The log's fields of a block (`analysis.simulate._loop`'s record, stacked over samples)."""
    B, n = fields["x_true"].shape[:2]
    e_x, e_v = (math.nan if v is None else float(v) for v in (stack.e_x, stack.e_v))
    t = np.arange(k0, k0 + B) * dt
    return {"t": t, "x_true": fields["x_true"], "x_meas": fields["x_meas"], "x_hat": fields["x_hat"],
            "x_cov": fields["x_cov"], "rho1": np.full((B, n), stack.rho1), "e_x_bound": np.full((B, n), e_x),
            "e_v_bound": np.full((B, n), e_v), "human_true": fields["human_true"],
            "human_vel_true": fields["human_vel_true"], "human_hat": fields["human_hat"],
            "human_vel_hat": fields["human_vel_hat"], "goal_true": fields["human_true"][:, None, :] + offsets,
            "u_law": fields["u_law"], "u_cmd": fields["u_cmd"], "V": fields["V"], "saturated": fields["saturated"],
            "escape": np.zeros((B, n), bool), "holding": np.zeros((B, n), bool),
            "min_dist_robot": fields["min_dist_robot"], "min_dist_human": fields["min_dist_human"],
            "max_radius": fields["max_radius"], "substeps": fields["substeps"]}


def start(scenario: Any, stack: Any, sensors: Any, vehicles: Any, rng: np.random.Generator,
          interval: Any) -> Optional[CompiledBlocks]:
    """The compiled blocks of this run, or None where the general loop must run every sample."""
    if not eligible(scenario, stack, sensors, vehicles):
        return None
    return CompiledBlocks(scenario, stack, sensors, vehicles, rng, interval)
