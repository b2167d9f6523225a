"""Active–passive estimator (17)–(23): activation, projection, tracking within the certified
bound on a moving human at Section V's parameters, comparison with the low-pass baseline,
passive robots, bad input."""

import math

import numpy as np
import pytest

from estimation import (ActivePassiveConfig, ActivePassiveEstimator, ConfigError, LowPassConfig, LowPassEstimator,
                        activation, human_error_bounds, human_measurements, projection, worst_case_bound)

D_SIM = np.array([[0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [3.0, 0.0]])   # Section V-A offsets
D_EXP = np.array([[0.0, 4.0], [0.0, -4.0], [4.0, 0.0], [-4.0, 0.0]])  # Section V-B offsets


def circle(t, r=10.0, w=0.05):
    """A human walking a circle at r·w = 0.5 m/s (acceleration r·w² = 0.025 m/s²)."""
    return (np.array([r * math.cos(w * t), r * math.sin(w * t)]),
            np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t)]))


def drive(estimators, offsets, dt, T, dp, dv, seed=0, hold=None, skip=0.0):
    """Robots rigidly in formation around the moving human; returns per-estimator arrays of
    |error| per step (steps, N, 4) after ``skip`` seconds.  ``hold`` replaces the draws."""
    rng = np.random.default_rng(seed)
    xh, vh = circle(0.0)
    pos, vel = human_measurements(rng, xh, vh, xh + offsets, dp, dv, 6.0) if hold is None else hold(xh, vh)
    for e in estimators:
        e.reset(pos, vel, xh + offsets)
    errs = [[] for _ in estimators]
    t = 0.0
    while t < T - 1e-9:
        xh, vh = circle(t)
        pos, vel = human_measurements(rng, xh, vh, xh + offsets, dp, dv, 6.0) if hold is None else hold(xh, vh)
        t += dt
        xn, vn = circle(t)
        for e, out in zip(estimators, errs):
            e.update(pos, vel, xh + offsets, dt)
            if t >= skip:
                out.append(np.abs(np.hstack([e.position - xn, e.velocity - vn])))
    return [np.array(o) for o in errs]


def test_activation_is_c1_bump_from_robot_to_sensing_radius():
    R_s = 6.0
    d = np.linspace(0, 7, 7001)
    k = activation(d, R_s)
    assert k[0] == 1.0 and activation(R_s, R_s) == 0.0 and np.all(k[d >= R_s] == 0.0)
    assert np.all(np.diff(k) <= 1e-15)
    h = 1e-6
    for x in (0.0 + h, R_s - h):   # zero slope at both ends
        assert abs((activation(x + h, R_s) - activation(x - h, R_s)) / (2 * h)) < 1e-4
    assert activation(np.nan, R_s) == 0.0
    assert activation(2.0, R_s, R_k=2.5) == 1.0 and 0 < activation(4.0, R_s, R_k=2.5) < 1


def test_projection_keeps_the_bound_and_is_identity_inside():
    th_max = np.array(2.0)
    assert projection(np.array(0.5), np.array(3.0), th_max) == 3.0
    th = np.array(0.0)
    for _ in range(20000):   # a constant push outward, integrated
        th = th + 1e-3 * projection(th, np.array(5.0), th_max)
    assert th <= th_max + 1e-9 and th > 0.9 * th_max
    assert projection(np.array(2.0), np.array(-1.0), th_max) == -1.0   # pulling back is free


def test_noise_free_static_human_all_robots_converge_passive_through_network():
    cfg = ActivePassiveConfig(beta=0.0)
    robots = np.array([[0.0, 2.0], [-2.0, 1.0], [0.0, -2.5], [0.0, 6.5]])   # robot 3: 6.5 m away
    xh, vh = np.array([0.0, 0.0]), np.array([0.2, -0.1])
    pos = np.tile(xh, (4, 1)) + 0.0
    vel = np.tile(vh, (4, 1)) + 0.0
    pos[3] = vel[3] = np.nan   # passive: outside R_s of the human, 4.5 m from robot 0
    est = ActivePassiveEstimator(4, cfg)
    est.reset(pos + [[0.5, 0.5]], vel, robots)   # a wrong start
    est.xi[3] = [3.0, -3.0, 1.0, 1.0]
    for _ in range(2000):
        est.update(pos, vel, robots, 0.05)
    assert est.k[3].max() == 0.0 and est.k[:3].min() > 0.0
    np.testing.assert_allclose(est.position, np.tile(xh, (4, 1)), atol=1e-4)
    np.testing.assert_allclose(est.velocity, np.tile(vh, (4, 1)), atol=1e-4)


def test_moving_human_errors_within_certified_bound_at_paper_parameters():
    """Section V's gains, the experiment's offsets (a cycle graph) and Δ_p = 1 m, Δ_v = 0.2 m/s
    (inside the paper's ranges); R_k = 5.5 keeps every activation at 1 so the bound's frozen-
    activation premise holds exactly."""
    dt, dp, dv = 0.05, 1.0, 0.2
    cfg = ActivePassiveConfig(delta_hat_max_p=dp, delta_hat_max_v=dv, R_k=5.5)
    est = ActivePassiveEstimator(4, cfg)
    b = human_error_bounds(cfg, D_EXP, [0.0, 0.0], dt, dp, dv, [0.1, 0.1], 30.0, speed_max=0.5, accel_max=0.025)
    (err,) = drive([est], D_EXP, dt, 60.0, dp, dv)
    assert np.all(est.k == 1.0)
    worst = err.max(axis=(0, 1))
    for i, name in enumerate(("x", "y", "vx", "vy")):
        assert worst[i] <= b.components[name].bound, (name, worst[i], b.components[name].bound)
    ex = np.hypot(err[..., 0], err[..., 1]).max()
    ev = np.hypot(err[..., 2], err[..., 3]).max()
    assert ex <= b.e_x and ev <= b.e_v
    # And against a sustained worst-case uncertainty (every sample biased by +Δ̄).
    est2 = ActivePassiveEstimator(4, cfg)
    (err2,) = drive([est2], D_EXP, dt, 60.0, dp, dv, hold=lambda xh, vh: (np.tile(xh + dp, (4, 1)),
                                                                            np.tile(vh + dv, (4, 1))))
    worst2 = err2.max(axis=(0, 1))
    assert worst2[0] >= 0.9 * dp   # a common bias is not removable: the bound cannot be tiny
    for i, name in enumerate(("x", "y", "vx", "vy")):
        assert worst2[i] <= b.components[name].bound
    # Not vacuous: a bang-bang adversary on the x samples (each robot's Δ_j = ±Δ̄ with the sign
    # of the impulse response from robot j's sample to robot 0's error, played backwards) gets
    # within a factor 4 of the bound (measured 1.08 m against 3.86 m; the common bias gives
    # 1.04 m and 0.20 m/s against 0.77 m/s).  The factor is what the bound adds on purpose:
    # Δ̂ anywhere in ±Δ̂_max (= Δ̄ here, twice κ₂), the leak at c_max = 30.1 m, ċ_max·dt.
    err3 = _bang_bang_x_error(cfg, dt, dp, dv)
    assert err3 <= b.components["x"].bound
    assert b.components["x"].bound <= 4.0 * max(err3, worst2[0]), (b.components["x"].bound, err3)
    assert b.components["vx"].bound <= 4.0 * worst2[2], (b.components["vx"].bound, worst2[2])


def _bang_bang_x_error(cfg, dt, dp, dv, T=20.0):
    """Robot 0's largest x error under Δ_j(t) = Δ̄·sign(h_0j(T − t)), h the impulse response of
    the error system of estimation.bounds' docstring (ė = −M e + p + αKΔ, ṗ = −γ(L e + ω p),
    M = (k0 − a)I + α(L + βI + K)), built here from the experiment's cycle graph, k = 1."""
    from scipy.linalg import expm

    n = round(T / dt)
    A = np.array([[1.0 if i != j and np.linalg.norm(D_EXP[i] - D_EXP[j]) <= cfg.R_s else 0.0 for j in range(4)]
                  for i in range(4)])
    L, I4 = np.diag(A.sum(1)) - A, np.eye(4)
    M = (cfg.k0 - cfg.a) * I4 + cfg.alpha_p * (L + cfg.beta * I4 + I4)
    E = expm(np.block([[-M, I4], [-cfg.gamma_p * L, -cfg.gamma_p * cfg.omega_p * I4]]) * dt)
    h, P = [], np.eye(8)
    for _ in range(n):
        h.append(P[0, :4].copy())
        P = E @ P
    signs = np.sign(np.array(h)[::-1])
    step = [0]

    def hold(xh, vh):
        s = signs[min(step[0], n - 1)]
        step[0] += 1
        return np.column_stack([xh[0] + s * dp, np.full(4, xh[1])]), np.tile(vh, (4, 1))

    (err,) = drive([ActivePassiveEstimator(4, cfg)], D_EXP, dt, T + 1.0, dp, dv, hold=hold)
    return float(err[..., 0].max())


def test_beats_lowpass_of_equal_bandwidth_on_paper_scenario():
    """Δ_p = 5 m, Δ_v = 1 m/s (the top of Section V's ranges), Section V gains, its offsets.
    The pinning bandwidth α·k_ih ≈ 10 rad/s matches a low-pass with τ = 0.1 s."""
    dt = 0.05
    ap = ActivePassiveEstimator(4, ActivePassiveConfig())
    lp = LowPassEstimator(4, LowPassConfig(tau_p=0.1, tau_v=0.1))
    e_ap, e_lp = drive([ap, lp], D_SIM * 0.999, dt, 60.0, 5.0, 1.0, seed=5, skip=5.0)
    rms = lambda e, cols: math.sqrt((e[..., cols] ** 2).sum(axis=-1).mean())
    assert rms(e_ap, [0, 1]) < 0.6 * rms(e_lp, [0, 1])
    assert rms(e_ap, [2, 3]) < 0.8 * rms(e_lp, [2, 3])


def test_passive_robot_is_informed_by_network_but_lowpass_is_not():
    """Robot 3 is 7 m from the human (never samples it) but within R_s of robot 0."""
    dt = 0.05
    offsets = np.array([[0.0, 3.0], [-3.0, 0.0], [3.0, 0.0], [0.0, 7.0]])
    ap = ActivePassiveEstimator(4, ActivePassiveConfig())
    lp = LowPassEstimator(4, LowPassConfig())
    e_ap, e_lp = drive([ap, lp], offsets, dt, 60.0, 0.5, 0.1, seed=2, skip=10.0)
    assert np.hypot(e_ap[:, 3, 0], e_ap[:, 3, 1]).max() < 1.0
    assert np.hypot(e_lp[:, 3, 0], e_lp[:, 3, 1]).max() > 3.0


def test_dropped_samples_never_reach_the_estimate():
    est = ActivePassiveEstimator(3, ActivePassiveConfig())
    robots = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    est.reset(np.zeros((3, 2)), np.zeros((3, 2)), robots)
    nan = np.full((3, 2), np.nan)
    for _ in range(10):
        est.update(nan, np.array([[np.inf, 0.0], [0.0, 0.0], [np.nan, 1.0]]), robots, 0.05)
    assert np.all(np.isfinite(est.position)) and np.all(np.isfinite(est.velocity))
    with pytest.raises(ValueError, match="no robot has a finite sample"):
        est.reset(nan, np.zeros((3, 2)), robots)
    with pytest.raises(ValueError, match="shape"):
        est.update(np.zeros((2, 2)), np.zeros((3, 2)), robots, 0.05)
    with pytest.raises(ValueError, match="dt"):
        est.update(np.zeros((3, 2)), np.zeros((3, 2)), robots, 0.0)


@pytest.mark.parametrize("d, key, rule", [
    ({"alpha_p": -1.0}, "alpha_p", "> 0"),
    ({"gamma_v": 0.0}, "gamma_v", "> 0"),
    ({"omega_p": -0.1}, "omega_p", "> 0"),
    ({"Gamma_v": float("inf")}, "Gamma_v", "finite"),
    ({"delta_hat_max_p": 0.0}, "delta_hat_max_p", "> 0"),
    ({"beta": -0.001}, "beta", "≥ 0"),
    ({"mu": 0.0}, "mu", "> 0"),
    ({"a": 0.0}, "a", "≠ 0"),
    ({"k0": 0.5}, "k0", "≥ a"),
    ({"R_s": -6.0}, "R_s", "> 0"),
    ({"R_k": 6.0}, "R_k", "< R_s"),
    ({"R_k": -1.0}, "R_k", "≥ 0"),
    ({"beta": 1e308}, "beta", "within ±10000"),       # passed once, then made the estimate NaN
    ({"mu": 1e5}, "mu", "within ±10000"),
    ({"k0": 2e4}, "k0", "within ±10000"),
    ({"a": -2e4}, "a", "within ±10000"),
    ({"alpha_p": 2e4}, "alpha_p", "≤ 10000"),
    ({"alpha_x": 20.0}, "alpha_x", "unknown key"),
    ({"alpha_p": "20"}, "alpha_p", "number"),
])
def test_active_passive_config_refuses_bad_values(d, key, rule):
    with pytest.raises(ConfigError) as err:
        ActivePassiveConfig.from_dict(d, prefix="estimation.active_passive.")
    assert err.value.key == "estimation.active_passive." + key and rule in str(err.value)


@pytest.mark.parametrize("d, key", [({"tau_p": 0.0}, "tau_p"), ({"tau_v": -1.0}, "tau_v"),
                                    ({"predict_with_velocity": 1}, "predict_with_velocity")])
def test_lowpass_config_refuses_bad_values(d, key):
    with pytest.raises(ConfigError) as err:
        LowPassConfig.from_dict(d)
    assert err.value.key == key


def test_paper_defaults_are_section_v():
    c = ActivePassiveConfig.from_dict({})
    assert (c.a, c.k0, c.alpha_p, c.alpha_v, c.gamma_p, c.gamma_v) == (1, 1, 20, 30, 20, 30)
    assert (c.omega_p, c.omega_v, c.beta, c.mu, c.Gamma_p, c.Gamma_v, c.R_s) == (0.0045, 0.0033, 0.001, 1.5, 5, 8, 6)


def test_worst_case_bound_is_linear_in_the_uncertainty():
    cfg = ActivePassiveConfig()
    k = np.full(4, 0.5)
    b1 = worst_case_bound(cfg, D_EXP, k, "x", 0.05, 1.0, 0.0, 0.0, e0_max=0.0)
    b2 = worst_case_bound(cfg, D_EXP, k, "x", 0.05, 2.0, 0.0, 0.0, e0_max=0.0)
    # κ₂ = Δ̄ + Δ̂_max: doubling Δ̄ adds the Δ̄ part once more.
    b0 = worst_case_bound(cfg, D_EXP, k, "x", 0.05, 0.0, 0.0, 0.0, e0_max=0.0)
    assert b2.bound - b1.bound == pytest.approx(b1.bound - b0.bound, rel=1e-6)
    assert b1.bound > b0.bound > 0
