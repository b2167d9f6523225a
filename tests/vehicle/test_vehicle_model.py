"""The vehicle model (estimation.vehicle) against references written out here: the ODE
solved by scipy's solve_ivp, closed forms of the step response and of the OU process,
and sampling.  Bad [vehicle] tables are refused at load with key, value and rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from analysis.scenario import ScenarioError, load_scenario
from estimation.vehicle import VehicleDynamics, VehicleModel, tracking_margin

SIH = dict(model="lag", gain=0.98, delay=0.17, tau_fast=0.35, tau_slow=6.5, alpha=0.67)


def reference_response(t_cmd, u_cmd, K, th, tf, ts, al, t_end):
    """Velocity and position of one axis from the ODE itself (solve_ivp, tight tolerances),
    the delayed command looked up by its send times: v_f' = (αK u(t−θ) − v_f)/τ_f, ..."""
    def u_at(t):
        k = np.searchsorted(t_cmd, t - th, side="right") - 1
        return u_cmd[k] if k >= 0 else 0.0

    def rhs(t, y):
        u = u_at(t)
        return [(al * K * u - y[0]) / tf, ((1 - al) * K * u - y[1]) / ts, y[0] + y[1]]

    breaks = np.unique(np.concatenate([[0.0], t_cmd + th, [t_end]]))
    breaks = breaks[(breaks >= 0) & (breaks <= t_end)]
    y, out_t, out_y = np.zeros(3), [], []
    for a, b in zip(breaks[:-1], breaks[1:]):
        sol = solve_ivp(rhs, (a, b), y, rtol=1e-11, atol=1e-12, dense_output=True)
        y = sol.y[:, -1]
        out_t.append(sol)
    def at(t):
        for sol in out_t:
            if sol.t[0] <= t <= sol.t[-1]:
                return sol.sol(t)
        raise ValueError(t)
    return at


def test_lag_response_matches_the_ode_for_held_delayed_commands():
    rng = np.random.default_rng(3)
    t_cmd = np.arange(0.0, 12.0, 0.05)
    u = np.repeat(rng.uniform(-1.5, 1.5, len(t_cmd) // 10), 10)
    dyn = VehicleDynamics(VehicleModel(**SIH), np.zeros((1, 2)))
    ref = reference_response(t_cmd, u, 0.98, 0.17, 0.35, 6.5, 0.67, 12.0)
    worst = 0.0
    for k, tc in enumerate(t_cmd[:-1]):
        dyn.command([[u[k], 0.0]])
        for _ in range(5):
            dyn.advance(0.01)
            t = dyn.response.t
            y = ref(t)
            worst = max(worst, abs(dyn.reported_velocity[0, 0] - (y[0] + y[1])), abs(dyn.x[0, 0] - y[2]))
    assert worst < 1e-7


def test_step_response_written_out():
    """1 m/s from rest: v(t) = K[α(1 − e^{−(t−θ)/τ_f}) + (1 − α)(1 − e^{−(t−θ)/τ_s})] after θ, 0 before."""
    dyn = VehicleDynamics(VehicleModel(**SIH), np.zeros((1, 2)))
    dyn.command([[1.0, 0.0]])
    for k in range(1, 400):
        dyn.advance(0.025)
        t, s = 0.025 * k, 0.025 * k - 0.17
        want = 0.0 if s <= 0 else 0.98 * (0.67 * (1 - math.exp(-s / 0.35)) + 0.33 * (1 - math.exp(-s / 6.5)))
        assert dyn.reported_velocity[0, 0] == pytest.approx(want, abs=1e-12)


def test_integrator_is_exactly_x_plus_u_h():
    rng = np.random.default_rng(0)
    x = rng.uniform(-5, 5, (6, 2))
    dyn = VehicleDynamics(VehicleModel(), x)
    for _ in range(50):
        u, h = rng.normal(size=(6, 2)), float(rng.uniform(0.001, 0.05))
        dyn.command(u)
        x = x + u * h
        np.testing.assert_array_equal(dyn.advance(h), x)


def test_wander_and_its_integral_have_the_ou_statistics():
    """Stationary OU (σ, τ): Var w = σ², Var ∫₀ᵀ w = 2σ²τ(T − τ(1 − e^{−T/τ})) (derived from its
    covariance σ²e^{−|s|/τ}), and the vehicle reports none of it."""
    sigma, tau, T, n = 0.3, 2.0, 6.0, 20000
    dyn = VehicleDynamics(VehicleModel(wander_std=sigma, wander_tau=tau), np.zeros((n, 2)),
                          np.random.default_rng(11))
    for _ in range(60):
        dyn.advance(T / 60)
    drift = dyn.x.ravel()
    var_int = 2 * sigma ** 2 * tau * (T - tau * (1 - math.exp(-T / tau)))
    assert np.var(drift) == pytest.approx(var_int, rel=0.04)  # 40 000 samples: ±2.2 % (3σ of a variance)
    assert np.std(dyn.wander.value) == pytest.approx(sigma, rel=0.03)
    assert np.all(dyn.reported_velocity == 0.0)


def test_accel_limit_bounds_the_response_rate():
    m = VehicleModel(**SIH, accel_max=1.5)
    dyn = VehicleDynamics(m, np.zeros((1, 2)))
    dyn.command([[2.0, 2.0]])
    v_prev, steps = dyn.reported_velocity.copy(), 0
    for _ in range(300):
        dyn.advance(0.01)
        v = dyn.reported_velocity
        assert np.linalg.norm(v - v_prev) / 0.01 <= 1.5 * (1 + 1e-9)
        v_prev, steps = v.copy(), steps + 1
    free = VehicleDynamics(VehicleModel(**SIH), np.zeros((1, 2)))
    free.command([[2.0, 2.0]])
    free.advance(0.5)
    assert np.linalg.norm(free.reported_velocity) / 0.33 > 1.5  # without the bound it would be faster


def _overshoot(history_u, U, model_kw, dt=1e-3):
    """Distance travelled on along +x after the command turns to −U (reference: the ODE by
    explicit small steps of the exact first-order updates, written out here)."""
    K, th, tf, ts, al = (model_kw[k] for k in ("gain", "delay", "tau_fast", "tau_slow", "alpha"))
    vf = vs = 0.0
    pipe = list(history_u) + [-U] * int(5.0 / dt)
    lag = int(round(th / dt))
    x, moving_on, travelled = 0.0, True, 0.0
    for k, _ in enumerate(pipe):
        u_d = pipe[k - lag] if k >= lag else 0.0
        vf += (al * K * u_d - vf) * (1 - math.exp(-dt / tf))
        vs += ((1 - al) * K * u_d - vs) * (1 - math.exp(-dt / ts))
        if k >= len(history_u):
            v = vf + vs
            if v <= 0:
                break
            travelled += v * dt
    return travelled


def test_tracking_margin_holds_for_any_bounded_command_and_is_attained():
    """ρ_track (no wander, no sampling term) bounds the overshoot after a reversal for random
    command histories |u| ≤ U, and the worst case (u ≡ +U before) attains it."""
    U = 1.2
    m = tracking_margin(VehicleModel(**SIH), U, dt=0.0)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(40):
        hist = np.repeat(rng.uniform(-U, U, 80), 150)  # 12 s of random holds
        worst = max(worst, _overshoot(hist, U, SIH))
    steady = _overshoot(np.full(80000, U), U, SIH)  # 80 s of +U: the slow mode (6.5 s) at steady state
    assert worst <= m.rho + 1e-3
    assert steady == pytest.approx(m.rho, rel=2e-3)


def test_tracking_margin_terms():
    """ρ_track = (KU + w̄)dt + response + w̄·T_stop, w̄ = 3σ_w; the integrator has none; a lag
    model without a speed limit has no finite margin."""
    m0 = tracking_margin(VehicleModel(**SIH), 1.0, dt=0.0)
    m = tracking_margin(VehicleModel(**SIH, wander_std=0.1), 1.0, dt=0.05)
    assert m.w_bar == pytest.approx(0.3)
    assert m.rho == pytest.approx((0.98 + 0.3) * 0.05 + m0.rho + 0.3 * m0.t_stop, rel=1e-9)
    assert m.dominates and not tracking_margin(VehicleModel(**SIH, wander_std=0.4), 1.0, 0.05).dominates
    assert tracking_margin(VehicleModel(), 2.0, 0.05).rho == 0.0
    assert tracking_margin(VehicleModel(**SIH), None, 0.05).rho == math.inf


@pytest.mark.parametrize("key,value,rule", [
    ("vehicle.tau_fast", -1.0, "must be > 0"), ("vehicle.delay", -0.1, "must be ≥ 0"),
    ("vehicle.gain", 0.0, "must be > 0"), ("vehicle.bogus", 1, "unknown key"),
    ("vehicle.alpha", 1.5, "≤ 1"), ("vehicle.wander_std", -0.1, "≥ 0"), ("vehicle.gain", [1.0, 2.0, 3.0], "pair"),
])
def test_bad_vehicle_values_are_refused_at_load(key, value, rule):
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-sim-consistent", {"vehicle.model": "lag", "vehicle.gain": 1.0, "vehicle.delay": 0.1,
                                               "vehicle.tau_fast": 0.3, key: value})
    assert err.value.key == key and rule in err.value.rule and repr(value) in str(err.value)


def test_model_rules_on_the_table():
    with pytest.raises(ScenarioError, match="only for model"):
        load_scenario("paper-sim-consistent", {"vehicle.tau_fast": 0.3})
    with pytest.raises(ScenarioError, match="needs the slow mode"):
        load_scenario("paper-sim-consistent", {"vehicle.model": "lag", "vehicle.gain": 1.0, "vehicle.delay": 0.1,
                                               "vehicle.tau_fast": 0.3, "vehicle.alpha": 0.6})
    with pytest.raises(ScenarioError, match="file not found"):
        load_scenario("paper-sim-consistent", {"vehicle.file": "nowhere.toml"})
    s = load_scenario("paper-sim-consistent", {"vehicle.file": "vehicles/px4-sih.toml", "vehicle.max_speed": 1.0})
    assert s.vehicle.model == "lag" and s.speed_limit == 1.0 and "file" not in s.data["vehicle"]


def test_predicted_tracking_margin_is_the_overshoot_once_the_command_takes_effect():
    """With the law acting on the position predicted for t + θ (control.predict), what that
    position does after the reversal is the response without its dead time: attained by the
    steady +U history, bounded for random ones, and smaller by about K·U·θ than without."""
    U = 1.2
    m = tracking_margin(VehicleModel(**SIH), U, dt=0.0, predicted=True)
    no_dead_time = {**SIH, "delay": 0.0}
    rng = np.random.default_rng(11)
    worst = max(_overshoot(np.repeat(rng.uniform(-U, U, 80), 150), U, no_dead_time) for _ in range(20))
    assert worst <= m.rho + 1e-3
    # 0.1 ms reference steps: the explicit reference undercounts by ~K·U·dt/2, which at 1 ms is 3e-3
    # of this shorter overshoot; 60 s of +U put the slow mode (6.5 s) within 1e-4 of its steady state
    assert _overshoot(np.full(600000, U), U, no_dead_time, dt=1e-4) == pytest.approx(m.rho, rel=5e-4)
    plain = tracking_margin(VehicleModel(**SIH), U, dt=0.0)
    assert plain.rho - m.rho == pytest.approx(0.98 * U * 0.17, rel=0.05)


def test_predicted_tracking_margin_keeps_the_wander_over_the_dead_time():
    """ρ_track = (KU + w̄)dt + response(θ = 0) + w̄·(θ + T_m): the wander is not predicted."""
    bare = tracking_margin(VehicleModel(**{**SIH, "delay": 0.0}), 1.0, dt=0.0)
    m = tracking_margin(VehicleModel(**SIH, wander_std=0.1), 1.0, dt=0.05, predicted=True)
    assert m.rho == pytest.approx((0.98 + 0.3) * 0.05 + bare.rho + 0.3 * (0.17 + bare.t_stop), rel=1e-6)


def test_the_vehicle_filter_predicts_the_position_when_a_command_takes_effect():
    """predicted_mean() at t_k, before u_k is sent, is x(t_k + θ) of the ODE (solve_ivp) driven by
    the commands sent until then: a noise-free vehicle measured exactly."""
    from estimation.config import KalmanConfig
    from estimation.kalman import VehicleKalmanFilter

    rng = np.random.default_rng(4)
    dt, th = 0.05, 0.17
    t_cmd = np.arange(0.0, 10.0, dt)
    u = np.repeat(rng.uniform(-1.0, 1.0, len(t_cmd) // 8 + 1), 8)[:len(t_cmd)]
    ref = reference_response(t_cmd, u, 0.98, th, 0.35, 6.5, 0.67, 10.0 + th + 0.1)
    model = VehicleModel(**SIH, wander_std=1e-9, position_error_std=1e-9)
    kf = VehicleKalmanFilter(1, KalmanConfig(sigma_eps=np.eye(2) * 1e-10), model, dt=dt)
    kf.reset([[0.0, 0.0]])
    worst = 0.0
    for k, tc in enumerate(t_cmd[:-10]):
        if k > 0:
            kf.update([[ref(tc)[2], 0.0]])
        if k > 5:
            worst = max(worst, abs(kf.predicted_mean()[0, 0] - ref(tc + th)[2]))
        kf.predict([[u[k], 0.0]], dt)
    assert worst < 1e-4


# --- pinned by mutation testing (`make mutation`): each catches a class of real bug ------------------
from estimation.config import ConfigError  # noqa: E402
from estimation.vehicle import LagResponse, axis_slice, first_order_step  # noqa: E402


def _first_order_margin(K, th, tau, U, sigma_w, dt, predicted=False):
    """ρ_track of a first-order-plus-dead-time axis, in closed form: from v = KU the reversed
    command gives v(s) = KU(2e^{−s/τ} − 1) after θ, zero at τ ln 2, so the response travels
    KU(θ + τ(1 − ln 2)) (KUτ(1 − ln 2) predicted) and the wander w̄ = 3σ_w acts over θ + τ ln 2."""
    w = 3.0 * sigma_w
    response = K * U * ((0.0 if predicted else th) + tau * (1.0 - math.log(2.0)))
    return (K * U + w) * dt + response + w * (th + tau * math.log(2.0)), th + tau * math.log(2.0)


@pytest.mark.parametrize("predicted", [False, True])
def test_tracking_margin_of_first_order_axes_in_closed_form_and_the_worse_axis_counts(predicted):
    """Axes that differ (y slower and later, x with more wander): the margin is the worse axis's,
    each axis's own value within 1e-6 of its closed form (the 1 ms stepping is exact but for the
    crossing, interpolated linearly: ~1e-7)."""
    x = dict(K=0.9, th=0.1, tau=0.3, sigma_w=0.08)
    y = dict(K=0.95, th=0.25, tau=0.45, sigma_w=0.02)
    for first, second, worse in ((x, y, "y"), (y, x, "x")):
        model = VehicleModel(model="lag", gain=[first["K"], second["K"]], delay=[first["th"], second["th"]],
                             tau_fast=[first["tau"], second["tau"]], wander_std=[first["sigma_w"], second["sigma_w"]])
        m = tracking_margin(model, 1.5, 0.05, predicted=predicted)
        rho, t_stop = _first_order_margin(**(second if worse == "y" else first), U=1.5, dt=0.05,
                                          predicted=predicted)
        other, _ = _first_order_margin(**(first if worse == "y" else second), U=1.5, dt=0.05, predicted=predicted)
        assert m.parts["axis"] == worse and rho > other
        assert m.rho == pytest.approx(rho, rel=1e-6) and m.t_stop == pytest.approx(t_stop, rel=1e-6)
        assert m.parts["predicted"] is predicted and m.speed == 1.5
        assert m.parts["sampling"] + m.parts["response"] + m.parts["wander"] == pytest.approx(m.rho, rel=1e-12)


def test_the_reversed_command_must_outrun_the_wander_strictly():
    """dominates: K·U > w̄ = 3σ_w; equal is not enough (the reversal could not gain on the wander)."""
    model = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3, wander_std=0.25)
    assert not tracking_margin(model, 0.75, 0.05).dominates
    assert tracking_margin(model, 0.76, 0.05).dominates


def test_no_speed_limit_has_no_margin_and_the_integrator_none_needed():
    lag = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3)
    for speed in (None, math.inf):
        m = tracking_margin(lag, speed, 0.05)
        assert (m.rho, m.t_stop, m.speed, m.dominates) == (math.inf, math.inf, math.inf, False)
        assert math.isnan(m.w_bar) and m.parts == {"reason": "no speed limit (robots.max_speed or vehicle.max_speed)"}
    i = tracking_margin(VehicleModel(wander_std=0.2), None, 0.05)
    assert (i.rho, i.t_stop, i.speed, i.w_bar, i.dominates) == (0.0, 0.0, 0.0, 0.0, True)
    assert i.parts == {"sampling": 0.0, "response": 0.0, "wander": 0.0}
    assert tracking_margin(VehicleModel(), 2.5, 0.05).speed == 2.5


def test_a_cached_margin_cannot_be_changed_by_its_caller():
    lag = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3)
    tracking_margin(lag, 1.0, 0.05).parts["response"] = -1.0
    assert tracking_margin(lag, 1.0, 0.05).parts["response"] > 0


@pytest.mark.parametrize("key, low, closed", [("gain", 0.0, False), ("delay", 0.0, True), ("tau_fast", 0.0, False),
                                              ("alpha", 0.0, False), ("wander_std", 0.0, True),
                                              ("wander_tau", 0.0, False), ("velocity_noise", 0.0, True),
                                              ("position_error_std", 0.0, True), ("position_error_tau", 0.0, False)])
def test_each_range_refuses_or_keeps_its_lower_end_and_keeps_its_upper_end(key, low, closed):
    from estimation.vehicle import RANGES

    base = dict(model="lag", gain=1.0, delay=0.1, tau_fast=0.3, tau_slow=1000.0)  # tau_slow: for alpha < 1
    high = RANGES[key][1]
    assert VehicleModel(**{**base, key: [high, 0.5 * high]}).to_table()[key] == [high, 0.5 * high]
    with pytest.raises(ConfigError) as err:
        VehicleModel(**{**base, key: high * (1 + 1e-9)})
    assert err.value.key == key and f"≤ {high:g}" in err.value.rule
    if closed:
        assert VehicleModel(**{**base, key: low}).to_table()[key] == low
    else:
        with pytest.raises(ConfigError) as err:
            VehicleModel(**{**base, key: [1.0, low]})
        assert err.value.rule.startswith(f"must be > {low:g} and ≤ {high:g}")
    with pytest.raises(ConfigError, match="pair"):
        VehicleModel(**{**base, key: [1.0]})


def test_model_rules_name_the_key():
    lag = dict(model="lag", gain=1.0, delay=0.1, tau_fast=0.3)
    cases = [(dict(model="quad"), "model", "must be one of integrator, lag"),
             (dict(source=3), "source", "must be a string"),
             (dict(max_speed=[1.0, 1.0]), "max_speed", "a number: it bounds the horizontal ‖u‖"),
             (dict(max_speed=0.0), "max_speed", "must be > 0"),
             (dict(model="lag", gain=1.0, delay=0.1), "tau_fast", 'missing: model = "lag" needs'),
             ({**lag, "alpha": 0.5}, "tau_slow", "missing: alpha < 1 needs the slow mode's tau_slow"),
             ({**lag, "alpha": 0.5, "tau_slow": [0.3, 0.29]}, "tau_slow", "must be ≥ tau_fast = 0.3"),
             ({**lag, "accel_max": [5.0, 5.0]}, "accel_max", "a number: it bounds the horizontal ‖v̇‖"),
             ({**lag, "accel_max": 0.0}, "accel_max", "must be > 0")]
    for kw, key, rule in cases:
        with pytest.raises(ConfigError) as err:
            VehicleModel(**kw)
        assert err.value.key == key and rule in err.value.rule, (kw, err.value)
    assert VehicleModel(**lag, alpha=0.5, tau_slow=0.3).axes().tau_s.tolist() == [0.3, 0.3]  # equal: allowed
    assert VehicleModel(max_speed=1.5).max_speed == 1.5 and VehicleModel(**lag, accel_max=5.0).accel_max == 5.0


def test_the_table_is_checked_key_by_key_and_prefixed():
    with pytest.raises(ConfigError) as err:
        VehicleModel.from_dict([1, 2])
    assert (err.value.key, err.value.rule) == ("vehicle", "must be a table of keys")
    with pytest.raises(ConfigError) as err:
        VehicleModel.from_dict({"bogus": 1})
    assert err.value.key == "vehicle.bogus" and "allowed: accel_max, alpha, delay, gain" in err.value.rule
    for missing in ("gain", "delay"):
        table = {"model": "lag", "gain": 1.0, "delay": 0.1, "tau_fast": 0.3}
        del table[missing]
        with pytest.raises(ConfigError) as err:
            VehicleModel.from_dict(table, prefix="v.")
        assert err.value.key == f"v.{missing}" and err.value.value is None
    with pytest.raises(ConfigError) as err:
        VehicleModel.from_dict({"delay": 0.1})
    assert err.value.key == "vehicle.delay" and "an integrator has no lag" in err.value.rule
    with pytest.raises(ConfigError) as err:
        VehicleModel.from_dict({"model": "lag", "gain": 1.0, "delay": 0.1, "tau_fast": -1.0})
    assert err.value.key == "vehicle.tau_fast" and err.value.value == -1.0


def test_the_table_gives_the_model_back():
    full = VehicleModel(model="lag", gain=[0.9, 1.0], delay=0.2, tau_fast=[0.3, 0.35], tau_slow=5.0, alpha=0.6,
                        accel_max=4.0, wander_std=[0.2, 0.1], wander_tau=3.0, position_error_std=0.1,
                        position_error_tau=[2.0, 3.0], velocity_noise=0.05, max_speed=2.0, source="fit")
    table = full.to_table()
    assert VehicleModel.from_dict(table) == full
    assert list(table)[:6] == ["model", "gain", "delay", "tau_fast", "tau_slow", "alpha"]
    assert table["gain"] == [0.9, 1.0] and table["delay"] == 0.2 and table["source"] == "fit"
    assert (table["accel_max"], table["max_speed"]) == (4.0, 2.0)
    first = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3).to_table()
    assert "tau_slow" not in first and "accel_max" not in first and "max_speed" not in first and "source" not in first
    assert set(VehicleModel().to_table()) == {"model", "wander_std", "wander_tau", "position_error_std",
                                              "position_error_tau", "velocity_noise"}


def test_axes_of_the_integrator_and_of_a_lag():
    a = VehicleModel().axes()
    assert a.instantaneous and a.K.tolist() == [1.0, 1.0] and a.theta.tolist() == [0.0, 0.0] and a.accel_max is None
    assert a.alpha.tolist() == [1.0, 1.0]
    lag = VehicleModel(model="lag", gain=[0.9, 1.1], delay=[0.1, 0.2], tau_fast=0.3, accel_max=4).axes()
    assert not lag.instantaneous and lag.tau_s.tolist() == [0.3, 0.3] and lag.accel_max == 4.0
    assert axis_slice([1.0, 2.0], 1).tolist() == [1.0] and axis_slice([1.0, 2.0], 3).tolist() == [1.0, 1.0, 1.0]


def test_first_order_step_closed_form_and_the_instantaneous_mode():
    v, i = first_order_step(np.array([2.0, 2.0]), np.array([1.0, 1.0]), np.array([0.5, 0.0]), 0.25)
    assert v[0] == pytest.approx(1.0 + math.exp(-0.5), rel=1e-15) and v[1] == 1.0
    assert i[0] == pytest.approx(0.25 + 0.5 * (1 - math.exp(-0.5)), rel=1e-15) and i[1] == 0.25


def test_commands_are_held_deduplicated_and_advance_refuses_bad_steps():
    p = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3).axes()
    r = LagResponse(p, 1, 1)
    r.command([[1.0]])
    r.command([[1.0]])  # the same command: no new entry
    r.command([[2.0]])  # at the same time: replaces
    assert len(r._pipe) == 2 and r._pipe[-1] == (0.0, r._pipe[-1][1]) and r._pipe[-1][1][0, 0] == 2.0
    for h in (-1e-9, math.nan, math.inf):
        with pytest.raises(ValueError, match="must be a finite number ≥ 0"):
            r.advance(h)
    ahead = r.preview(1.0)
    assert r.t == 0.0 and r.advance(1.0) == pytest.approx(ahead, rel=1e-15)
    for k in range(50):  # a command per step: the pipe keeps only what the dead time can reach
        r.command([[float(k % 3)]])
        r.advance(0.05)
    assert len(r._pipe) <= 4


def test_many_step_lengths_follow_the_two_mode_step_response_with_a_bounded_cache():
    """A held command u from rest through two modes (no dead time), stepped by 600 different
    lengths: velocity and displacement are the closed-form step response at every step,
    v(t) = Ku(1 − αe^{−t/τ_f} − (1 − α)e^{−t/τ_s}) and its integral, x and y each with their own
    numbers; the response keeps the factors of at most 256 step lengths."""
    K, tau_f, tau_s, alpha, u = np.array([0.9, 1.1]), np.array([0.2, 0.35]), np.array([1.5, 2.5]), 0.6, 0.8
    p = VehicleModel(model="lag", gain=K.tolist(), delay=0.0, tau_fast=tau_f.tolist(), tau_slow=tau_s.tolist(),
                     alpha=alpha).axes()
    r = LagResponse(p, 1, 2)
    r.command([[u, u]])
    t, x = 0.0, np.zeros(2)
    for k in range(600):
        h = 0.002 + 1e-5 * ((7 * k) % 600)  # 600 distinct lengths, not in order
        x = x + r.advance(h)[0]
        t += h
        v = K * u * (1 - alpha * np.exp(-t / tau_f) - (1 - alpha) * np.exp(-t / tau_s))
        travelled = K * u * (t - alpha * tau_f * (1 - np.exp(-t / tau_f)) - (1 - alpha) * tau_s * (1 - np.exp(-t / tau_s)))
        np.testing.assert_allclose(r.velocity[0], v, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(x, travelled, rtol=1e-11, atol=1e-14)
        assert len(r._factors) <= 256


def test_axis_response_at_any_times_matches_the_ode():
    """axis_response (identification's closed form) against solve_ivp: velocity and the position
    from the first query time, at times between and across the delayed switches."""
    from estimation.vehicle import axis_response

    rng = np.random.default_rng(8)
    t_cmd = np.arange(0.0, 6.0, 0.1)
    u = np.repeat(rng.uniform(-1.0, 1.0, len(t_cmd) // 5), 5)
    ref = reference_response(t_cmd, u, 0.98, 0.17, 0.35, 6.5, 0.67, 6.5)
    tq = np.sort(rng.uniform(0.5, 6.3, 40))
    v, X = axis_response(t_cmd, u, 0.98, 0.17, 0.35, 6.5, 0.67, tq)
    want_v = np.array([ref(t)[0] + ref(t)[1] for t in tq])
    want_x = np.array([ref(t)[2] for t in tq]) - ref(tq[0])[2]
    np.testing.assert_allclose(v, want_v, atol=1e-9)
    np.testing.assert_allclose(X, want_x, atol=1e-9)
    # first order (α = 1: no slow mode) from a held v0, and an instantaneous mode (τ = 0)
    v1, X1 = axis_response([1.0], [0.5], 2.0, 0.25, 0.4, 0.4, 1.0, [0.0, 1.0, 1.25, 2.25], v0=0.6)
    s = 1.0  # after the command takes effect at 1.25 s
    assert v1[:3].tolist() == pytest.approx([0.6, 0.6, 0.6], abs=1e-15)
    assert v1[3] == pytest.approx(1.0 + (0.6 - 1.0) * math.exp(-s / 0.4), abs=1e-12)
    assert X1[2] == pytest.approx(0.6 * 1.25, abs=1e-12)
    assert X1[3] == pytest.approx(0.75 + 1.0 + (0.6 - 1.0) * 0.4 * (1 - math.exp(-s / 0.4)), abs=1e-12)
    v0, X0 = axis_response([0.0], [1.0], 1.5, 0.5, 0.0, 0.0, 1.0, [0.0, 0.25, 1.0])
    assert v0.tolist() == [0.0, 0.0, 1.5] and X0.tolist() == [0.0, 0.0, 0.75]


def test_axis_response_asked_only_after_the_commands_took_effect_and_at_one_time():
    """Query times that start after the first command took effect (t_cmd + θ < t_query[0]), and a
    single query time: the same values as the ODE's."""
    from estimation.vehicle import axis_response

    t_cmd, u = np.array([0.0, 0.4, 1.5]), np.array([1.0, -0.5, 0.8])
    ref = reference_response(t_cmd, u, 0.98, 0.17, 0.35, 6.5, 0.67, 4.0)
    tq = np.array([0.9, 1.3, 2.0, 3.5])
    v, X = axis_response(t_cmd, u, 0.98, 0.17, 0.35, 6.5, 0.67, tq)
    np.testing.assert_allclose(v, [ref(t)[0] + ref(t)[1] for t in tq], atol=1e-9)
    np.testing.assert_allclose(X, [ref(t)[2] - ref(tq[0])[2] for t in tq], atol=1e-9)
    v1, X1 = axis_response(t_cmd, u, 0.98, 0.17, 0.35, 6.5, 0.67, [2.0])
    assert v1[0] == pytest.approx(ref(2.0)[0] + ref(2.0)[1], abs=1e-9) and X1.tolist() == [0.0]


def test_the_accel_limit_is_reached_per_vehicle_and_not_exceeded():
    """Two vehicles: one commanded hard (its response rate sits at accel_max), one gently (never
    limited, it follows the unlimited response exactly)."""
    m = VehicleModel(**SIH, accel_max=1.5)
    dyn = VehicleDynamics(m, np.zeros((2, 2)))
    free = VehicleDynamics(VehicleModel(**SIH), np.zeros((2, 2)))
    u = np.array([[2.0, 2.0], [0.05, 0.0]])
    dyn.command(u)
    free.command(u)
    rates, x_prev, v_prev = [], dyn.x.copy(), dyn.reported_velocity.copy()
    for _ in range(40):
        x = dyn.advance(0.01).copy()
        free.advance(0.01)
        v = dyn.reported_velocity
        rates.append(np.linalg.norm(v[0] - v_prev[0]) / 0.01)
        np.testing.assert_allclose(x[0] - x_prev[0], 0.5 * (v[0] + v_prev[0]) * 0.01, rtol=1e-9)  # trapezoid
        x_prev, v_prev = x, v.copy()
    assert max(rates) <= 1.5 * (1 + 1e-9) and max(rates) == pytest.approx(1.5, rel=1e-9)
    np.testing.assert_allclose(dyn.reported_velocity[1], free.reported_velocity[1], rtol=1e-6)


def test_what_the_vehicle_reports_and_where_it_is():
    """x + b reported, v_r reported, v_r − w true; the white velocity noise only in telemetry."""
    m = VehicleModel(**SIH, wander_std=0.2, position_error_std=0.3, velocity_noise=0.05)
    dyn = VehicleDynamics(m, np.array([[1.0, 2.0], [3.0, 4.0]]), np.random.default_rng(2))
    dyn.command([0.5, -0.5])  # one command for every vehicle
    for _ in range(20):
        dyn.advance(0.05)
    np.testing.assert_array_equal(dyn.reported_position, dyn.x + dyn.position_error.value)
    np.testing.assert_array_equal(dyn.true_velocity, dyn.response.velocity - dyn.wander.value)
    assert np.all(dyn.position_error.value != 0.0) and np.all(dyn.wander.value != 0.0)
    p, v = dyn.sample_telemetry()
    noise = v - dyn.reported_velocity
    assert np.all(noise != 0.0) and np.all(np.abs(noise) < 6 * 0.05)
    np.testing.assert_array_equal(p, dyn.reported_position)
    quiet = VehicleDynamics(VehicleModel(**SIH, velocity_noise=0.05), np.zeros((1, 2)))  # no Generator: no noise
    quiet.command([[1.0, 0.0]])
    quiet.advance(0.5)
    np.testing.assert_array_equal(quiet.sample_telemetry()[1], quiet.reported_velocity)
    with pytest.raises(ValueError, match="finite"):
        dyn.command([[math.nan, 0.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match=r"expected \(N, D\)"):
        VehicleDynamics(m, np.zeros(2))
    held = VehicleDynamics(VehicleModel(), np.zeros((2, 2)), velocity=[0.5, 0.25])  # the integrator holds v0
    assert held.advance(2.0).tolist() == [[1.0, 0.5], [1.0, 0.5]]
    out = held.reported_velocity
    out[0, 0] = 9.0
    assert held.reported_velocity[0, 0] == 0.5  # a copy, not the state


def test_refusals_carry_the_value_and_the_whole_rule():
    lag = dict(model="lag", gain=1.0, delay=0.1, tau_fast=0.3)
    cases = [(dict(model="quad"), "model", "quad", "must be one of integrator, lag"),
             (dict(source=3), "source", 3, "must be a string"),
             (dict(max_speed=[1.0, 1.0]), "max_speed", [1.0, 1.0], "a number: it bounds the horizontal ‖u‖"),
             (dict(max_speed=0.0), "max_speed", 0.0, "must be > 0 and ≤ 100 m/s"),
             (dict(model="lag", gain=1.0, delay=0.1), "tau_fast", None,
              'missing: model = "lag" needs gain, delay and tau_fast'),
             ({**lag, "alpha": 0.5}, "tau_slow", None, "missing: alpha < 1 needs the slow mode's tau_slow"),
             ({**lag, "alpha": 0.5, "tau_slow": [0.3, 0.29]}, "tau_slow", [0.3, 0.29], "must be ≥ tau_fast = 0.3"),
             ({**lag, "accel_max": [5.0, 5.0]}, "accel_max", [5.0, 5.0], "a number: it bounds the horizontal ‖v̇‖"),
             ({**lag, "gain": [1.0, 2.0, 3.0]}, "gain", [1.0, 2.0, 3.0], "a number or an [x, y] pair (east, north)")]
    for kw, key, value, rule in cases:
        with pytest.raises(ConfigError) as err:
            VehicleModel(**kw)
        assert (err.value.key, err.value.value, err.value.rule) == (key, value, rule), kw
    for bad in ("fast", [1.0, "fast"]):  # not a number: named by its key
        with pytest.raises(ConfigError) as err:
            VehicleModel(**{**lag, "gain": bad})
        assert err.value.key == "gain"
    table_cases = [([1, 2], "vehicle", [1, 2], "must be a table of keys"),
                   ({"delay": 0.1}, "vehicle.delay", 0.1, 'only for model = "lag" (an integrator has no lag)'),
                   ({"model": "lag", "delay": 0.1, "tau_fast": 0.3}, "vehicle.gain", None,
                    'missing: model = "lag" needs gain, delay and tau_fast'),
                   ({"bogus": 7}, "vehicle.bogus", 7, None)]
    for table, key, value, rule in table_cases:
        with pytest.raises(ConfigError) as err:
            VehicleModel.from_dict(table)
        assert (err.value.key, err.value.value) == (key, value) and (rule is None or err.value.rule == rule)


def test_the_integrator_ignores_lag_numbers_given_to_it_directly():
    a = VehicleModel(gain=0.5, delay=0.2, alpha=0.5).axes()  # only from_dict refuses them; the model has no lag
    assert a.K.tolist() == [1.0, 1.0] and a.theta.tolist() == [0.0, 0.0] and a.alpha.tolist() == [1.0, 1.0]
    assert a.tau_f.tolist() == [0.0, 0.0] and a.tau_s.tolist() == [0.0, 0.0]
    assert axis_slice([1.0, 2.0], 2).tolist() == [1.0, 2.0]


def _ou_reference(sigma, tau, h):
    """(Var ε_w, Var ε_I, Cov) of the OU step from its noise integrals, by quadrature: with
    dW scaled by sqrt(2σ²/τ), ε_w = ∫ e^{−u/τ} dW and ε_I = ∫ τ(1 − e^{−u/τ}) dW over u in [0, h]."""
    from scipy.integrate import quad

    q = 2 * sigma ** 2 / tau
    vw = q * quad(lambda u: math.exp(-2 * u / tau), 0, h, epsabs=1e-15)[0]
    vi = q * quad(lambda u: (tau * (1 - math.exp(-u / tau))) ** 2, 0, h, epsabs=1e-15)[0]
    c = q * quad(lambda u: tau * (1 - math.exp(-u / tau)) * math.exp(-u / tau), 0, h, epsabs=1e-15)[0]
    return vw, vi, c


@pytest.mark.parametrize("sigma, tau, h", [(0.3, 2.0, 0.05), (0.15, 3.5, 1.0), (1.0, 0.5, 2.0)])
def test_ou_step_against_its_noise_integrals(sigma, tau, h):
    from estimation.vehicle import ou_step

    a, b, var_w, var_i, cov = ou_step(np.array([sigma]), np.array([tau]), h)
    vw, vi, c = _ou_reference(sigma, tau, h)
    assert a[0] == pytest.approx(math.exp(-h / tau), rel=1e-14) and b[0] == pytest.approx(tau * (1 - a[0]), rel=1e-14)
    assert var_w[0] == pytest.approx(vw, rel=1e-9) and var_i[0] == pytest.approx(vi, rel=1e-7)
    assert cov[0] == pytest.approx(c, rel=1e-9)


def test_a_vehicle_started_at_a_velocity_holds_it_and_true_motion_subtracts_the_wander():
    """A lag vehicle started at v0 (both modes at their steady shares, the held command v0/K)
    keeps v0; the true motion is the response minus the wander (here its conditional mean)."""
    model = VehicleModel(model="lag", gain=0.8, delay=0.1, tau_fast=0.3, tau_slow=4.0, alpha=0.6, wander_std=0.2,
                         wander_tau=2.0)
    dyn = VehicleDynamics(model, np.zeros((1, 2)), velocity=[0.4, -0.2])
    assert dyn.model is model
    np.testing.assert_allclose(dyn.reported_velocity, [[0.4, -0.2]], rtol=1e-15)
    np.testing.assert_allclose(dyn.response.v_s, [[0.16, -0.08]], rtol=1e-12)  # (1 − α)·v0
    dyn.wander.value = np.array([[0.3, 0.0]])
    x = dyn.advance(1.0).copy()
    drift = 2.0 * (1 - math.exp(-0.5)) * 0.3  # ∫ of the mean wander 0.3·e^{−t/τ} over 1 s
    np.testing.assert_allclose(x, [[0.4 - drift, -0.2]], rtol=1e-9)
    np.testing.assert_allclose(dyn.reported_velocity, [[0.4, -0.2]], rtol=1e-12)
    dyn.advance(0.5)  # without a Generator the wander decays as its mean, step after step
    assert dyn.wander.value[0, 0] == pytest.approx(0.3 * math.exp(-0.75), rel=1e-12)
    direct = VehicleDynamics(VehicleModel(wander_std=0.2, wander_tau=2.0), np.zeros((1, 2)))
    direct.wander.value = np.array([[0.3, 0.0]])
    np.testing.assert_allclose(direct.advance(1.0), [[-drift, 0.0]], rtol=1e-9)


def test_a_lag_without_dead_time_still_lags_and_commands_keep_each_vehicles_shape():
    dyn = VehicleDynamics(VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.5), np.zeros((2, 2)))
    dyn.command([1.0, 0.0])  # one command for both vehicles
    dyn.advance(0.5)
    assert dyn.reported_velocity.shape == (2, 2)
    np.testing.assert_allclose(dyn.reported_velocity[:, 0], 1 - math.exp(-1.0), rtol=1e-12)
    i = VehicleDynamics(VehicleModel(), np.zeros((2, 2)))
    i.command([0.5, -0.5])
    assert i.reported_velocity.shape == (2, 2)
    with pytest.raises(ValueError, match="^a velocity command must be finite$"):
        i.command([math.inf, 0.0])


def test_the_pipe_drops_a_repeated_command_and_replaces_only_the_newest():
    r = LagResponse(VehicleModel(model="lag", gain=1.0, delay=0.5, tau_fast=0.3).axes(), 1, 1)
    r.command([[1.0]])
    r.advance(0.1)
    r.command([[1.0]])  # the same command later: nothing new
    assert len(r._pipe) == 2
    r.command([[2.0]])
    r.command([[3.0]])  # at the same time: replaces the newest, keeps the older
    assert [float(u[0, 0]) for _, u in r._pipe] == [0.0, 1.0, 3.0]


def test_a_process_that_does_not_move_returns_a_read_only_zero_and_a_quiet_one_its_mean():
    from estimation.vehicle import OUProcess

    still = OUProcess([0.0, 0.0], [3.0, 3.0], 2)
    z = still.advance(0.1)
    assert not z.flags.writeable and not z.any()
    quiet = OUProcess([0.2, 0.2], [2.0, 2.0], 1)  # active, no Generator: starts at 0 and stays at its mean
    assert quiet.active and quiet.advance(0.1).tolist() == [[0.0, 0.0]] and quiet.advance(0.1).tolist() == [[0.0, 0.0]]


def test_an_axis_without_wander_does_not_move_while_the_other_wanders():
    from estimation.vehicle import OUProcess

    p = OUProcess([0.2, 0.0], [2.0, 2.0], 50, rng=np.random.default_rng(3))
    drift = sum(p.advance(0.05) for _ in range(20))
    assert np.all(drift[:, 1] == 0.0) and np.all(p.value[:, 1] == 0.0) and np.all(drift[:, 0] != 0.0)


def test_one_exact_step_has_the_joint_law_of_the_ou_process():
    """From the stationary law, one step of h: Var I = b²σ² + Var ε_I and Cov(w(h), I) = a·b·σ² + Cov,
    with the noise terms from their integrals (quadrature); 200 000 samples put each within ±2 %."""
    from estimation.vehicle import OUProcess

    sigma, tau, h, n = 1.0, 0.5, 1.0, 100_000
    p = OUProcess([sigma, sigma], [tau, tau], n, rng=np.random.default_rng(21))
    I = p.advance(h).ravel()
    w = p.value.ravel()
    a, b = math.exp(-h / tau), tau * (1 - math.exp(-h / tau))
    _, vi, c = _ou_reference(sigma, tau, h)
    assert np.var(I) == pytest.approx(b * b * sigma ** 2 + vi, rel=0.02)
    assert np.cov(w, I)[0, 1] == pytest.approx(a * b * sigma ** 2 + c, rel=0.03)
    assert np.var(w) == pytest.approx(sigma ** 2, rel=0.02)
    assert abs(np.corrcoef(I[0::2], I[1::2])[0, 1]) < 0.02  # the axes (and the vehicles) draw their own noise


def test_default_shapes_are_planar():
    from estimation.vehicle import OUProcess

    p = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3).axes()
    assert LagResponse(p, 3).velocity.shape == (3, 2)
    assert OUProcess([0.1, 0.2], [1.0, 1.0], 3).value.shape == (3, 2)


def test_a_gentle_accel_limit_below_one_is_reached():
    dyn = VehicleDynamics(VehicleModel(**SIH, accel_max=0.5), np.zeros((1, 2)))
    dyn.command([[1.0, 0.0]])
    v_prev, rates = dyn.reported_velocity.copy(), []
    for _ in range(30):
        dyn.advance(0.01)
        rates.append(np.linalg.norm(dyn.reported_velocity - v_prev) / 0.01)
        v_prev = dyn.reported_velocity.copy()
    assert max(rates) == pytest.approx(0.5, rel=1e-9)


# --- the tracking margin's turn-round time: a rate-limited response, the horizon, a fast vehicle -----------------
@pytest.mark.parametrize("K, U", [(2.0, 0.5), (0.5, 2.0)])
def test_a_rate_limited_turn_round_just_inside_the_horizon_in_closed_form(K, U):
    """With accel_max a and a response far faster than it (τ = 10 ms), the reversal is the rate
    limit's straight line: v = KU − a·s after θ, zero at KU/a, so the response travels
    KU·θ + (KU)²/(2a) and T_stop = θ + KU/a.  a is set so that the turn-round estimate
    θ + 5τ + 2KU/a is 118.15 s, just inside the 120 s horizon: the margin is finite, and
    exact (the straight line is integrated without error, its zero interpolated)."""
    theta, tau, dt = 0.1, 0.01, 0.05
    a = 2.0 / 118.0  # 2KU/a = 118 s (KU = 1)
    model = VehicleModel(model="lag", gain=K, delay=theta, tau_fast=tau, accel_max=a)
    m = tracking_margin(model, U, dt)
    KU = K * U
    assert m.t_stop == pytest.approx(theta + KU / a, rel=1e-6)
    assert m.parts["response"] == pytest.approx(KU * theta + KU ** 2 / (2 * a), rel=1e-6)
    assert m.rho == pytest.approx(KU * dt + KU * theta + KU ** 2 / (2 * a), rel=1e-6)


def test_a_turn_round_beyond_the_horizon_has_no_margin_and_says_why():
    """A rate limit whose turn-round alone takes 2KU/a = 125 s (> 120 s): no finite margin,
    said with the estimate, the axis it is about and what makes it long."""
    model = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.01, accel_max=2.0 / 125.0,
                         wander_std=[0.01, 0.02])
    m = tracking_margin(model, 1.0, 0.05)
    assert (m.rho, m.t_stop, m.speed, m.dominates) == (math.inf, math.inf, 1.0, False)
    assert m.w_bar == pytest.approx(0.03)
    assert m.parts == {"axis": "x", "reason": "the response turns round in about 125 s, beyond 120 s "
                                              "(delay, tau_fast, tau_slow, accel_max, speed)"}


def test_the_horizon_itself_is_inside_it_and_a_slow_axis_beyond_it_is_the_margins():
    """The turn-round estimate θ + 5·max(τ_f, τ_s) exactly 120 s (θ = 0, τ_s = 24 s) still has a
    margin; τ_s = 25 s on the y axis (125 s) has none, and that axis is the margin's."""
    edge = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.3, tau_slow=24.0, alpha=0.2)
    m = tracking_margin(edge, 1.0, 0.05)
    # α = 0.2: 0.2e^{−t/0.3} + 0.8e^{−t/24} = 1/2 at t = 24 ln 1.6 = 11.28 s (the fast mode long gone)
    assert math.isfinite(m.rho) and m.t_stop == pytest.approx(24.0 * math.log(1.6), rel=1e-5)
    slow_y = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.3, tau_slow=[1.0, 25.0], alpha=0.2,
                          wander_std=[0.0, 0.05])
    s = tracking_margin(slow_y, 1.0, 0.05)
    assert (s.rho, s.t_stop, s.dominates) == (math.inf, math.inf, False) and s.w_bar == pytest.approx(0.15)
    assert s.parts["axis"] == "y" and "turns round in about 125 s, beyond 120 s" in s.parts["reason"]


def test_a_fast_vehicle_turns_round_well_within_a_second_in_closed_form():
    """θ = 0, τ = 50 ms: T_stop = τ ln 2 ≈ 35 ms, ρ_track = (KU + w̄)dt + KUτ(1 − ln 2) + w̄τ ln 2.
    The zero is interpolated linearly within a 1 ms step (off by up to step²/(8τ) = 2.5 µs), and
    the crossing step's distance taken pro rata (off by up to |v̇|·step²/2 = KU/τ·step²/2 = 10 µm)."""
    model = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.05, wander_std=0.02)
    m = tracking_margin(model, 1.0, 0.05)
    w, tau = 0.06, 0.05
    assert m.t_stop == pytest.approx(tau * math.log(2.0), abs=2.5e-6)
    assert m.rho == pytest.approx((1.0 + w) * 0.05 + tau * (1 - math.log(2.0)) + w * tau * math.log(2.0), abs=1e-5)


def test_a_rate_limit_below_one_m_s2_holds_the_response_to_its_slope():
    """accel_max = 0.5 m/s² against a first-order response whose own initial rate is 1/1.5 =
    0.67 m/s² (between the limit and 1): v = 0.5·t until (1 − v)/τ falls to 0.5 at v = 0.25."""
    from estimation.vehicle import LagResponse

    model = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=1.5, accel_max=0.5)
    r = LagResponse(model.axes(), 1, 1)
    r.command(np.array([[1.0]]))
    x = r.advance(0.4)
    assert r.velocity[0, 0] == pytest.approx(0.2, abs=1e-12) and x[0, 0] == pytest.approx(0.04, abs=1e-12)


def test_a_rate_limited_response_does_not_depend_on_the_step_lengths_it_is_advanced_in():
    """The rate-limited phase and its release (accel_max = 1.5 m/s², a 2 m/s step) advanced in
    six steps of 0.5 s and in 1500 of 2 ms: the same response to the explicit pieces' accuracy
    (both integrate in pieces of at most 2 ms, which the dead time's break cuts differently:
    1e-5 m/s apart; one piece per step would be 6e-3 m/s and 7 mm off)."""
    from estimation.vehicle import LagResponse

    model = VehicleModel(**SIH, accel_max=1.5)
    coarse, fine = LagResponse(model.axes(), 1, 1), LagResponse(model.axes(), 1, 1)
    coarse.command(np.array([[2.0]]))
    fine.command(np.array([[2.0]]))
    x_coarse = sum(coarse.advance(0.5)[0, 0] for _ in range(6))
    x_fine = sum(fine.advance(0.002)[0, 0] for _ in range(1500))
    assert coarse.velocity[0, 0] == pytest.approx(fine.velocity[0, 0], abs=1e-4)
    assert x_coarse == pytest.approx(x_fine, abs=1e-4)
    assert 1.5 < coarse.velocity[0, 0] < 1.96  # released from the limit, not yet at K·u


def test_advancing_by_zero_moves_nothing_and_is_allowed():
    from estimation.vehicle import LagResponse

    r = LagResponse(VehicleModel(**SIH).axes(), 2, 2)
    r.command(np.ones((2, 2)))
    r.advance(0.3)
    v = r.velocity.copy()
    assert np.array_equal(r.advance(0.0), np.zeros((2, 2))) and np.array_equal(r.velocity, v)


def test_the_reported_velocitys_white_noise_is_drawn_per_vehicle_and_axis():
    """velocity_noise σ_v: independent draws for every vehicle and axis, of standard deviation σ_v."""
    model = VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3, velocity_noise=[0.1, 0.2])
    dyn = VehicleDynamics(model, np.zeros((4000, 2)), np.random.default_rng(3))
    _, v = dyn.sample_telemetry()
    assert np.std(v, axis=0) == pytest.approx([0.1, 0.2], rel=0.05)
    assert abs(np.corrcoef(v[:, 0], v[:, 1])[0, 1]) < 0.05 and len(np.unique(v[:, 0])) == 4000


def test_a_zero_step_and_a_noise_free_velocity_draw_no_random_number():
    """What draws from the run's Generator is fixed (a run is reproduced from its seed, and the
    compiled loop replays NumPy's stream): a wander advanced by 0 s, or a reported velocity
    without white noise, leaves the Generator where it was."""
    from estimation.vehicle import OUProcess

    rng = np.random.default_rng(11)
    ou = OUProcess([0.2, 0.1], [3.0, 2.5], 3, rng=rng)
    before = rng.bit_generator.state
    assert np.array_equal(ou.advance(0.0), np.zeros((3, 2))) and rng.bit_generator.state == before
    quiet = VehicleDynamics(VehicleModel(model="lag", gain=1.0, delay=0.1, tau_fast=0.3), np.zeros((3, 2)),
                            np.random.default_rng(4))
    before = quiet.rng.bit_generator.state
    quiet.sample_telemetry()
    assert quiet.rng.bit_generator.state == before


def test_a_long_step_after_short_ones_retires_every_command_it_outlived():
    """Commands changed every 50 ms with a 0.2 s dead time keep four in the pipe; a 1 s step then
    outlives all of them at once: the same response as the same second in 50 ms steps."""
    from estimation.vehicle import LagResponse

    long, short = (LagResponse(VehicleModel(**SIH).axes(), 1, 2) for _ in range(2))
    for r in (long, short):
        for k in range(6):
            r.command(np.full((1, 2), 0.1 * k))
            r.advance(0.05)
    x_long = long.advance(1.0)
    x_short = sum(short.advance(0.05) for _ in range(20))
    np.testing.assert_allclose(x_long, x_short, rtol=1e-12)
    np.testing.assert_allclose(long.velocity, short.velocity, rtol=1e-12)
    assert len(long._pipe) == 1
