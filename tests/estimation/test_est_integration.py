"""Time discretisation of the active–passive estimator (17)–(23): the exact zero-order-hold
flow, the Radau rational scheme and the Euler path against an independent fine-step
reference (scipy solve_ivp, DOP853 at rtol 1e-11) on a moving human; the closed-form Δ̂ of
(23) through the projection band; the integrator choice; the flow bound's soundness."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import estimation.active_passive as ap
from estimation import ActivePassiveConfig, ActivePassiveEstimator, ConfigError, human_measurements, worst_case_bound

D_SIM = np.array([[0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [3.0, 0.0]]) * 0.999
D_EXP = np.array([[0.0, 4.0], [0.0, -4.0], [4.0, 0.0], [-4.0, 0.0]])


# The reference's own pieces, typed from estimation.active_passive's docstring (the reading of
# (17)–(23) under test), not imported from it: the sensing graph, the activation k_ih and the
# smooth projection of (23).

def ref_graph(x, R_s):
    """a_ij = 1 iff ‖x_i − x_j‖ ≤ R_s, i ≠ j."""
    n = len(x)
    return np.array([[1.0 if i != j and math.dist(x[i], x[j]) <= R_s else 0.0 for j in range(n)]
                     for i in range(n)])


def ref_activation(d, R_s, R_k):
    """1 for d ≤ R_k, 1 − 3s² + 2s³ with s = (d − R_k)/(R_s − R_k), 0 for d ≥ R_s; no sample (NaN) → 0."""
    out = []
    for di in d:
        if not math.isfinite(di) or di >= R_s:
            out.append(0.0)
        elif di <= R_k:
            out.append(1.0)
        else:
            s = (di - R_k) / (R_s - R_k)
            out.append(1.0 - 3.0 * s * s + 2.0 * s ** 3)
    return np.array(out)


def ref_projection(theta, y, theta_max, eps=0.1):
    """Proj(θ, y) = y(1 − f(θ)) when f(θ) > 0 and θy > 0, else y; f = ((1+ε)θ² − θ_max²)/(ε θ_max²),
    the factor 1 − f floored at 0 (θ beyond θ_max: no outward motion at all)."""
    f = ((1.0 + eps) * theta ** 2 - theta_max ** 2) / (eps * theta_max ** 2)
    return np.where((f > 0) & (theta * y > 0), y * np.maximum(1.0 - f, 0.0), y)


def reference_step(cfg, xi, p, dh, pos, vel, robots, dt):
    """(17)–(23) as written in the module docstring, samples held over dt, by solve_ivp."""
    n = len(robots)
    A = ref_graph(robots, cfg.R_s)
    L = np.diag(A.sum(1)) - A
    kp = ref_activation(np.linalg.norm(pos - robots, axis=1), cfg.R_s, cfg.R_k)
    kv = np.where(np.all(np.isfinite(vel), axis=1), kp, 0.0)
    k = np.column_stack([kp, kp, kv, kv])
    cbar = np.nan_to_num(np.hstack([pos, vel]))
    w = A @ k
    xi_hat = np.divide(A @ (k * cbar), w, out=np.zeros_like(w), where=w > 0)
    informed = (k > 0) & (w > 0)
    al, ga, om, Ga, dm = (np.array([getattr(cfg, f + "_p")] * 2 + [getattr(cfg, f + "_v")] * 2)
                          for f in ("alpha", "gamma", "omega", "Gamma", "delta_hat_max"))

    def rhs(_t, y):
        x, q, d = y.reshape(3, n, 4)
        lx = L @ x
        x_dot = cfg.a * x - cfg.k0 * x - al * (lx + cfg.beta * x) + q - al * k * (x - cbar) - al * k * d
        q_dot = -ga * (lx + om * q)
        d_dot = Ga * ref_projection(d, np.where(informed, k * (cbar - xi_hat - d), -d), dm)
        return np.concatenate([x_dot.ravel(), q_dot.ravel(), d_dot.ravel()])

    sol = solve_ivp(rhs, (0.0, dt), np.concatenate([xi.ravel(), p.ravel(), dh.ravel()]),
                    method="DOP853", rtol=1e-11, atol=1e-12)
    assert sol.success
    return sol.y[:, -1].reshape(3, n, 4)


def circle(t):
    return (np.array([10 * math.cos(0.05 * t), 10 * math.sin(0.05 * t)]),
            np.array([-0.5 * math.sin(0.05 * t), 0.5 * math.cos(0.05 * t)]))


def max_deviation(cfg, offsets, dp, dv, T, seed, integrators, dt=0.05):
    """Max |ξ − ξ_ref| and |Δ̂ − Δ̂_ref| over a run, per integrator (same samples for all)."""
    rng = np.random.default_rng(seed)
    n = len(offsets)
    ests = {m: ActivePassiveEstimator(n, cfg, integrator=m) for m in integrators}
    xh, vh = circle(0.0)
    pos, vel = human_measurements(rng, xh, vh, xh + offsets, dp, dv, cfg.R_s)
    for e in ests.values():
        e.reset(pos, vel, xh + offsets)
    ref = (next(iter(ests.values())).xi.copy(), np.zeros((n, 4)), np.zeros((n, 4)))
    dev = {m: [0.0, 0.0] for m in integrators}
    touched = np.zeros(4)
    for step in range(round(T / dt)):
        xh, vh = circle(step * dt)
        robots = xh + offsets
        pos, vel = human_measurements(rng, xh, vh, robots, dp, dv, cfg.R_s)
        ref = reference_step(cfg, *ref, pos, vel, robots, dt)
        touched = np.maximum(touched, np.abs(ref[2]).max(axis=0))
        for m, e in ests.items():
            e.update(pos, vel, robots, dt)
            dev[m][0] = max(dev[m][0], float(np.abs(e.xi - ref[0]).max()))
            dev[m][1] = max(dev[m][1], float(np.abs(e.delta_hat - ref[2]).max()))
    return dev, touched


def test_exact_and_radau_match_fine_reference_on_moving_human_at_paper_parameters():
    """Section V's gains and offsets, Δ_p = 5 m, Δ_v = 1 m/s, 2 s of a walking human: the exact
    flow agrees with the reference to 1e-9 m, the Chebyshev flow to 1e-6 m, Radau to 2e-4 m;
    the Euler path is within its own discretisation error, 0.05 m."""
    dev, _ = max_deviation(ActivePassiveConfig(), D_SIM, 5.0, 1.0, 2.0, 5, ["exact", "chebyshev", "radau", "euler"])
    assert dev["exact"][0] < 1e-9 and dev["exact"][1] < 1e-9
    assert dev["chebyshev"][0] < 1e-6 and dev["chebyshev"][1] < 1e-9
    assert dev["radau"][0] < 2e-4 and dev["radau"][1] < 1e-9
    assert dev["euler"][0] < 0.05
    assert dev["exact"][0] < 1e-6 * dev["euler"][0]


def test_large_team_flows_match_fine_reference():
    """100 robots 3 m apart (up to 12 neighbours within R_s, pairs at exactly R_s), the human
    walking among them, 1 s: the compiled exact flow and the Chebyshev flow the large-team
    default uses (at the step sizes it takes: one dt) agree with solve_ivp to 1e-9 m and 1e-6 m,
    where Euler is off by 1e-4 m or more."""
    side = 10
    grid = np.array([(3.0 * (i % side) - 13.5, 3.0 * (i // side) - 13.5) for i in range(100)])
    dev, _ = max_deviation(ActivePassiveConfig(), grid, 5.0, 1.0, 1.0, 5, ["exact", "chebyshev", "euler"])
    assert dev["exact"][0] < 1e-9 and dev["chebyshev"][0] < 1e-6, dev
    assert dev["euler"][0] > 1e-4 and dev["chebyshev"][0] < 1e-2 * dev["euler"][0]


def test_projection_band_is_followed_within_stated_tolerance():
    """Δ̂_max far below the uncertainty keeps (23)'s projection active: the split steps keep
    ξ within 2e-3 m and Δ̂ within 1e-4 of the reference (vs 0.016 m for Euler)."""
    cfg = ActivePassiveConfig(delta_hat_max_p=0.5, delta_hat_max_v=0.1)
    dev, touched = max_deviation(cfg, D_SIM, 5.0, 1.0, 1.0, 7, ["exact", "chebyshev", "radau"])
    assert np.all(touched >= 0.99 * np.array([0.5, 0.5, 0.1, 0.1]))   # the band was reached
    for m in ("exact", "chebyshev", "radau"):
        assert dev[m][0] < 2e-3 and dev[m][1] < 1e-4, (m, dev[m])


@pytest.mark.parametrize("u0, bb, M", [(0.0, 3.0, 1.0), (0.9, 1.2, 1.0), (0.97, 0.99, 1.0), (0.99, 5.0, 1.0),
                                       (-0.5, 1.0, 1.0), (0.02, 2.0, 0.1), (1.0, 2.0, 1.0)])
def test_delta_hat_closed_form_through_band_matches_scalar_ode(u0, bb, M):
    """(23) for one element driven outward, k = 1, Γ = 8, over dt = 0.05 s."""
    Gamma, dt = 8.0, 0.05
    sol = solve_ivp(lambda _t, y: Gamma * ref_projection(y, bb - y, np.array(M)), (0, dt), [u0],
                    method="DOP853", rtol=1e-12, atol=1e-14)
    T, lam, dh1, band = ap._delta_hat_path(np.array([u0]), np.array([bb]), np.array([1.0]), np.array([True]),
                                           np.array([Gamma]), np.array([M]), dt)
    assert abs(dh1[0] - sol.y[0, -1]) < 1e-4 * M
    assert abs(dh1[0]) <= M
    # the path the linear flow sees stays between its end points (so |Δ̂(t)| ≤ Δ̂_max)
    t = np.linspace(0, dt, 101)
    path = T[0] + (u0 - T[0]) * np.exp(-lam[0] * t)
    assert np.all(np.abs(path) <= M + 1e-12)
    assert abs(path[-1] - dh1[0]) < 1e-12


def test_radau_agrees_with_exact_on_a_larger_team():
    """N = 12 robots on a grid around a moving human, both integrators on the same samples."""
    rng = np.random.default_rng(3)
    grid = np.array([(3.0 * (i % 4) - 4.5, 3.0 * (i // 4) - 3.0) for i in range(12)])
    cfg = ActivePassiveConfig()
    ex, ra = (ActivePassiveEstimator(12, cfg, integrator=m) for m in ("exact", "radau"))
    xh, vh = circle(0.0)
    for e in (ex, ra):
        e.reset(*human_measurements(rng, xh, vh, xh + grid, 5.0, 1.0, 6.0), xh + grid)
        e.xi = ex.xi.copy()
    worst = 0.0
    for step in range(20):
        xh, vh = circle(0.05 * step)
        pos, vel = human_measurements(rng, xh, vh, xh + grid, 5.0, 1.0, 6.0)
        for e in (ex, ra):
            e.update(pos, vel, xh + grid, 0.05)
        worst = max(worst, float(np.abs(ex.xi - ra.xi).max()))
    assert ex.k[:, 0].min() == 0.0 and ex.k[:, 0].max() > 0.0   # active and passive robots
    assert worst < 2e-4


def test_integrator_choice_and_bad_name():
    cfg = ActivePassiveConfig()
    assert ActivePassiveEstimator(4, cfg).method_for(4) == "exact"
    assert ActivePassiveEstimator(ap.N_EXACT_MAX + 1, cfg).method_for(ap.N_EXACT_MAX + 1) == "chebyshev"
    numpy = ActivePassiveEstimator(4, cfg, compiled=False)
    assert [numpy.method_for(n) for n in (4, ap.N_EXACT_MAX + 1, ap.N_RADAU_MAX + 1)] == ["exact", "radau", "euler"]
    assert ActivePassiveEstimator(4, cfg, integrator="euler").method_for(4) == "euler"
    with pytest.raises(ConfigError, match="integrator"):
        ActivePassiveEstimator(4, cfg, integrator="rk4")
    with pytest.raises(ConfigError, match="compiled"):
        ActivePassiveEstimator(4, cfg, integrator="chebyshev", compiled=False)
    e = ActivePassiveEstimator(3, cfg)
    robots = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    e.reset(np.zeros((3, 2)), np.zeros((3, 2)), robots)
    e.update(np.zeros((3, 2)), np.zeros((3, 2)), robots, 0.05)
    assert (e.method, e.substeps) == ("exact", 1)


def test_flow_bound_dominates_the_true_impulse_response_and_is_tight():
    """The exact-flow bound's ∫|e^{A_c r}| is above a fine quadrature of the true integral and
    within 5 % of it (Section V's position gains, the experiment's cycle graph).  The reference
    generator is the full (e, p) system of estimation.bounds' docstring, ė = −M e + p + u,
    ṗ = −γ(L e + ω p), M = (k0 − a)I + α(L + βI + K), built here (the code drops p's mean, which
    an impulse in e never excites since L is symmetric: the e-block is the same)."""
    cfg = ActivePassiveConfig()
    k = np.full(4, 0.7)
    b = worst_case_bound(cfg, D_EXP, k, "x", 0.05, 1.0, 0.0, 0.0, e0_max=0.0)
    assert b.integrator == "exact"
    A = ref_graph(D_EXP, cfg.R_s)   # the cycle 0–2–1–3–0: neighbours 5.66 m apart, opposite ones 8 m
    assert A.sum() == 8
    L, I = np.diag(A.sum(1)) - A, np.eye(4)
    M = (cfg.k0 - cfg.a) * I + cfg.alpha_p * (L + cfg.beta * I + np.diag(k))
    Ac = np.block([[-M, I], [-cfg.gamma_p * L, -cfg.gamma_p * cfg.omega_p * I]])
    h = 1e-3
    E, P = expm(Ac * h), np.eye(len(Ac))
    acc = np.zeros((4, 4))
    prev = np.abs(P[:4, :4])
    for _ in range(40000):   # 40 s, trapezoid rule on |e^{A_c r}|
        P = E @ P
        cur = np.abs(P[:4, :4])
        acc += 0.5 * h * (prev + cur)
        prev = cur
    # ū_j = α k_j (Δ̄ + Δ̂_max + ċ_max dt) + (k0 − a + αβ) c_max + ċ_max with Δ̄ = 1, c_max = ċ_max = 0
    ubar = cfg.alpha_p * k * (1.0 + cfg.delta_hat_max_p)
    true_steady = acc @ ubar
    assert np.all(b.steady >= true_steady)
    assert np.all(b.steady <= 1.05 * true_steady)
