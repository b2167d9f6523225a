"""estimation.identify on small synthetic recordings (a few seconds each, so that every test runs
in well under a second and `make mutation` can afford them): a two-mode lag plus dead time whose
response is computed here independently (a 1 ms exact-discretisation of each mode's ODE, not
`vehicle.axis_response`), with known white noise, known wander and a known position error.

Every expected value comes from the data's construction, never from the code under test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.identify import (AXES, CHI2_2_9973, IdentificationError, Recording, Segment, check_rms,
                                 filter_along, fit_axis, fit_position_error, fit_wander, identify, ou_structure,
                                 position_error_series, residuals, structure_function, truth_recording,
                                 velocity_noise)
from estimation.vehicle import VehicleModel

DT = 0.001  # [s] the reference's integration step: every switch time is a multiple of it


def lag_reference(t_cmd, u_cmd, K, theta, tau_f, tau_s, alpha, t_end, v0=0.0):
    """(t, v, x) on a 1 ms grid from 0 to t_end: two first-order modes (shares alpha and 1 − alpha
    of the gain K, time constants tau_f and tau_s) driven by the command held since its send time
    and delayed by theta; v0 split between the modes at their steady-state shares, the command
    before the first one held at v0 / K.  Exact for holds that start on the grid."""
    n = int(round(t_end / DT)) + 1
    t = np.arange(n) * DT
    # the (delayed) command in force on each grid interval [t_k, t_k+1)
    start = np.round((np.asarray(t_cmd) + theta) / DT).astype(int)
    u = np.full(n, v0 / K)
    for s, val in zip(start, u_cmd):
        u[s:] = val
    v, x = np.zeros(n), np.zeros(n)
    for share, tau in ((alpha, tau_f), (1.0 - alpha, tau_s)):
        if share == 0.0:
            continue
        vm, xm = share * v0, 0.0
        decay = math.exp(-DT / tau)
        v[0] += vm
        for k in range(n - 1):
            target = share * K * u[k]
            xm += target * DT + (vm - target) * tau * (1.0 - decay)
            vm = target + (vm - target) * decay
            v[k + 1] += vm
            x[k + 1] += xm
    return t, v, x


# a few seconds of holds on each axis (east, north), sent at 20 Hz
HOLDS = {0: [(0.0, 0.0), (0.5, 1.0), (2.0, -0.6), (3.2, 0.4), (4.4, 0.0)],
         1: [(0.0, 0.0), (0.3, -0.8), (1.6, 0.9), (3.6, 0.2), (4.8, -0.4)]}
STILL = {0: [(0.0, 0.0)], 1: [(0.0, 0.0)]}
SECONDS = 6.0
EAST = dict(K=0.9, theta=0.15, tau_f=0.3, tau_s=2.5, alpha=0.7)
NORTH = dict(K=1.1, theta=0.08, tau_f=0.45, tau_s=1.5, alpha=0.6)


def held(axis, t, holds=HOLDS):
    """The command of holds[axis] in force at times t."""
    starts = np.array([s for s, _ in holds[axis]])
    vals = np.array([v for _, v in holds[axis]])
    return vals[np.searchsorted(starts, t + 1e-9, side="right") - 1]


def make_recording(params=(EAST, NORTH), seconds=SECONDS, vel_noise=0.0, seed=0, with_velocity=True,
                   name="synthetic", segments=None, tel_rate=50.0, v0=(0.0, 0.0), holds=HOLDS):
    """Commands every 50 ms, telemetry at `tel_rate` Hz: the reference response (+ white
    velocity noise of std vel_noise; positions exact)."""
    rng = np.random.default_rng(seed)
    t_cmd = np.round(np.arange(0.0, seconds, 0.05), 3)
    u_cmd = np.stack([held(0, t_cmd, holds), held(1, t_cmd, holds)], axis=1)
    step = int(round(1.0 / tel_rate / DT))
    t_tel = None
    pos, vel = [], []
    for axis in range(2):
        t, v, x = lag_reference(t_cmd, u_cmd[:, axis], **params[axis], t_end=seconds, v0=v0[axis])
        t_tel = np.round(t[step::step], 9)
        pos.append(x[step::step])
        vel.append(v[step::step])
    pos, vel = np.stack(pos, axis=1), np.stack(vel, axis=1)
    noise = rng.normal(0.0, vel_noise, vel.shape) if vel_noise else np.zeros_like(vel)
    vel = vel + noise if with_velocity else np.full_like(vel, np.nan)
    rec = Recording(name, t_cmd, u_cmd, t_tel, pos, vel, segments or [])
    rec.noise = noise  # the velocity noise drawn (for the tests' expected values)
    return rec


@pytest.fixture(scope="module")
def clean():
    return make_recording()


def _params(p):
    return (p["K"], p["theta"], p["tau_f"], p["tau_s"], p["alpha"])


# --- the recording -------------------------------------------------------------------------------
def test_the_reference_is_the_model_the_residuals_use(clean):
    """The true parameters leave no residual on noise-free data (velocity and window velocity):
    the code's closed form and this file's ODE agree."""
    for axis, p in enumerate((EAST, NORTH)):
        t, m, y, target = residuals(clean, axis, _params(p))
        assert target == "velocity" and len(t) == len(clean.t_tel)
        assert np.max(np.abs(m - y)) < 1e-9
    blind = make_recording(with_velocity=False)
    for axis, p in enumerate((EAST, NORTH)):
        t, m, y, target = residuals(blind, axis, _params(p))
        assert target == "window velocity"
        assert np.max(np.abs(m - y)) < 1e-9


def test_window_velocity_is_the_mean_velocity_over_about_one_second():
    """Without telemetry velocity: one pair per sample that has a sample ≥ 1 s later (the first
    such), its midpoint time and its mean velocity (Δx / Δt), measured and modelled alike."""
    rec = make_recording(with_velocity=False, tel_rate=8.0)  # samples every 0.125 s: 0.125 … 6.0 (48)
    t, m, y, _ = residuals(rec, 0, _params(EAST))
    tt = rec.t_tel
    assert len(tt) == 48
    # a sample at t pairs with the first at ≥ t + 1 (8 samples later); the last 8 have none
    assert len(t) == len(tt) - 8
    np.testing.assert_allclose(t, 0.5 * (tt[:-8] + tt[8:]), atol=1e-12)
    np.testing.assert_allclose(y, (rec.pos[8:, 0] - rec.pos[:-8, 0]) / 1.0, atol=1e-12)
    # a wrong gain is seen in the modelled window velocity, not the measured one
    _, m2, y2, _ = residuals(rec, 0, (2 * EAST["K"], *_params(EAST)[1:]))
    np.testing.assert_array_equal(y2, y)
    np.testing.assert_allclose(m2, 2 * m, atol=1e-9)  # v0 = 0: the response is linear in K


def test_a_lost_position_sample_is_left_out_of_the_windows():
    rec = make_recording(with_velocity=False, tel_rate=8.0)  # samples every 0.125 s: 0.125 … 6.0 (48)
    pos = rec.pos.copy()
    pos[15] = np.nan  # t = 2.0 s
    holed = Recording("holed", rec.t_cmd, rec.u_cmd, rec.t_tel, pos, rec.vel)
    t, m, y, _ = residuals(holed, 0, _params(EAST))
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(m))
    assert len(t) == 48 - 8 - 1  # the last 8 and the lost sample have no pair
    # the sample 1 s before the lost one pairs with the next one after it (1.125 s later)
    assert 0.5 * (1.0 + 2.125) in t.tolist()
    k = t.tolist().index(0.5 * (1.0 + 2.125))
    assert y[k] == pytest.approx((rec.pos[16, 0] - rec.pos[7, 0]) / 1.125, rel=1e-12)


def test_velocity_telemetry_counts_when_more_than_nine_tenths_is_there():
    base = make_recording(seconds=2.0)  # 100 samples
    for lost, has in ((9, True), (10, False), (11, False)):
        vel = base.vel.copy()
        vel[:lost, 1] = np.nan  # a row with one NaN is not a velocity sample
        r = Recording("r", base.t_cmd, base.u_cmd, base.t_tel, base.pos, vel)
        assert r.has_velocity is has, lost
        if not has:
            np.testing.assert_array_equal(r.initial_velocity(), [0.0, 0.0])
    assert Recording("none", base.t_cmd, base.u_cmd, np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2))).has_velocity \
        is False


def test_initial_velocity_is_the_mean_over_the_first_fifth_of_a_second():
    t = np.arange(0.0, 2.0, 0.05)  # 0, 0.05, …: the first 0.2 s hold 5 samples (t ≤ 0.2, inclusive)
    vel = np.zeros((len(t), 2))
    vel[:5] = [[1.0, -2.0], [2.0, -2.0], [3.0, -2.0], [4.0, -2.0], [5.0, -2.0]]
    vel[5] = [100.0, 100.0]  # t = 0.25: outside
    vel[2, 1] = np.nan  # NaNs are skipped, not propagated (one in 40 keeps has_velocity)
    r = Recording("r", np.array([0.0, 1.0]), np.zeros((2, 2)), t + 3.0, np.zeros((len(t), 2)), vel)
    np.testing.assert_allclose(r.initial_velocity(), [3.0, -2.0])


def test_a_recording_started_in_motion_is_fitted_from_its_initial_velocity():
    """A vehicle already at v0 (its command held at v0 / K for the first second): the model
    starts from the telemetry's first 0.2 s, so the true parameters fit it exactly."""
    v0 = (0.5, -0.3)
    holds = {a: [(0.0, v0[a] / p["K"]), (1.0, 0.2), (3.0, -0.5)] for a, p in enumerate((EAST, NORTH))}
    rec = make_recording(v0=v0, holds=holds)
    for axis, p in enumerate((EAST, NORTH)):
        np.testing.assert_allclose(rec.vel[:12, axis], v0[axis], atol=1e-12)  # moving from the start
        _, m, y, _ = residuals(rec, axis, _params(p))
        assert np.max(np.abs(m - y)) < 1e-9
        # started from rest instead, the model misses the first seconds
        rest = Recording("r", rec.t_cmd, rec.u_cmd, rec.t_tel, rec.pos, rec.vel)
        rest._v0 = np.zeros(2)
        _, m0, _, _ = residuals(rest, axis, _params(p))
        assert np.max(np.abs(m0 - y)) > 0.2


def test_problems_name_the_recording_and_the_missing_part():
    t = np.arange(12) * 0.1
    pos = np.zeros((12, 2))
    ok = Recording("ok", t[:2], np.zeros((2, 2)), t[:10], pos[:10], pos[:10])
    assert ok.problems() == []
    one_cmd = Recording("one", t[:1], np.zeros((1, 2)), t, pos, pos)
    assert one_cmd.problems() == ["one: no velocity commands"]
    nine = Recording("nine", t[:2], np.zeros((2, 2)), t[:9], pos[:9], pos[:9])
    assert nine.problems() == ["nine: no position telemetry"]
    lost = pos.copy()
    lost[:, 0] = np.nan
    blind = Recording("blind", t[:2], np.zeros((2, 2)), t, lost, pos)
    assert blind.problems() == ["blind: no position telemetry"]
    one_row = lost.copy()
    one_row[7] = [1.0, 2.0]  # one finite row is a position sample
    assert Recording("row", t[:2], np.zeros((2, 2)), t, one_row, pos).problems() == []
    both = Recording("both", t[:0], np.zeros((0, 2)), t[:3], pos[:3], pos[:3])
    assert both.problems() == ["both: no velocity commands", "both: no position telemetry"]


def test_excitation_is_judged_per_segment_on_the_commands_inside_it():
    t = np.arange(0.0, 4.0, 0.5)  # 0, 0.5, …, 3.5
    u = np.zeros((8, 2))
    u[:, 0] = [0.0, 0.1, 0.0, 0.0, 0.0, 0.0999, 0.5, 0.0]
    u[:, 1] = [0.3] * 8
    segs = [Segment("a", 0.0, 1.0), Segment("b", 1.0, 3.0), Segment("c", 3.0, 3.5)]
    r = Recording("r", t, u, t, np.zeros((8, 2)), np.zeros((8, 2)), segs)
    # a: 0, 0.1 → range 0.1 exactly: enough; b: 0 … 0.0999 (the 0.5 at t = 3.0 is c's): too flat;
    # c: [3.0, 3.5) holds only the 0.5: a range of 0
    notes = r.excitation(0)
    assert len(notes) == 2
    assert notes[0].startswith("r [b] axis e: too little excitation (command range 0.0999 m/s < 0.1 m/s)")
    assert notes[1].startswith("r [c] axis e: too little excitation (command range 0 m/s")
    assert len(r.excitation(1)) == 3 and "axis n" in r.excitation(1)[0]
    empty = Recording("r", t, u, t, np.zeros((8, 2)), np.zeros((8, 2)), [Segment("later", 9.0, 10.0)])
    assert len(empty.excitation(0)) == 1 and "command range 0 m/s" in empty.excitation(0)[0]
    whole = Recording("w", t, u, t, np.zeros((8, 2)), np.zeros((8, 2)))
    assert whole.excitation(0) == []  # the whole recording: 0 … 0.5
    assert whole.excitation(1)[0].startswith("w [w] axis n")


# --- the fits ------------------------------------------------------------------------------------
def test_fit_recovers_a_two_mode_lag_from_noise_free_data(clean):
    """Noise-free data of the model: the least squares reach its parameters to the solver's
    precision (not to a few percent), on both axes, and say how they fitted."""
    for axis, p in enumerate((EAST, NORTH)):
        fit = fit_axis([clean], axis)
        np.testing.assert_allclose(fit.params(), _params(p), rtol=1e-4, atol=1e-5)
        assert fit.axis == AXES[axis] and fit.target == "velocity"
        assert fit.n_samples == len(clean.t_tel) and fit.rms < 1e-5 and fit.fit_pct > 99.99


def test_first_order_fit_holds_alpha_at_one_and_recovers_a_fopdt():
    fopdt = dict(K=1.2, theta=0.2, tau_f=0.5, tau_s=0.5, alpha=1.0)
    rec = make_recording(params=(fopdt, fopdt))
    fit = fit_axis([rec], 0, first_order=True)
    assert fit.alpha == 1.0
    np.testing.assert_allclose((fit.K, fit.theta, fit.tau_f), (1.2, 0.2, 0.5), rtol=1e-4)
    # on two-mode data the first-order fit is worse than the two-mode one
    clean = make_recording()
    assert fit_axis([clean], 1, first_order=True).rms > 100 * fit_axis([clean], 1).rms


def test_summary_of_a_fit_rms_fit_percent_and_per_segment_rms():
    """RMS, fit % = 100 (1 − ‖e‖ / ‖y − ȳ‖) and each segment's RMS, from residuals known here:
    a model with a gain 10 % off."""
    from estimation.identify import _summarise

    segs = [Segment("first", 0.0, 3.0), Segment("second", 3.0, 6.0), Segment("none", 50.0, 60.0)]
    rec = make_recording(segments=segs, name="rec")
    p = dict(EAST, K=EAST["K"] * 1.1)
    fit = _summarise([rec], 0, _params(p))
    y = rec.vel[:, 0]
    m = 1.1 * y  # v0 = 0: the response is linear in K
    e = m - y
    assert fit.rms == pytest.approx(math.sqrt(np.mean(e ** 2)), rel=1e-9)
    assert fit.fit_pct == pytest.approx(100 * (1 - np.linalg.norm(e) / np.linalg.norm(y - y.mean())), rel=1e-9)
    first = rec.t_tel < 3.0
    second = (rec.t_tel >= 3.0) & (rec.t_tel < 6.0)  # [t0, t1): the sample at 6.0 is in neither
    assert set(fit.segments) == {"rec:first", "rec:second"}
    assert fit.segments["rec:first"] == pytest.approx(math.sqrt(np.mean(e[first] ** 2)), rel=1e-9)
    assert fit.segments["rec:second"] == pytest.approx(math.sqrt(np.mean(e[second] ** 2)), rel=1e-9)
    assert fit.segments["rec:second"] != pytest.approx(math.sqrt(np.mean(e[~first] ** 2)), rel=1e-6)
    assert fit.K == pytest.approx(EAST["K"] * 1.1) and fit.tau_s == EAST["tau_s"] and fit.alpha == EAST["alpha"]
    # two recordings: pooled
    two = _summarise([rec, rec], 0, _params(p))
    assert two.n_samples == 2 * len(y) and two.rms == pytest.approx(fit.rms)


def test_the_fit_pools_recordings():
    """Two halves of a manoeuvre, each too short to tell the modes apart alone, pooled."""
    a = make_recording(name="a")
    b = make_recording(name="b", params=(EAST, EAST))
    fit = fit_axis([a, b], 0)
    np.testing.assert_allclose(fit.params(), _params(EAST), rtol=1e-4, atol=1e-5)
    assert fit.n_samples == len(a.t_tel) + len(b.t_tel)


def test_a_held_out_check_is_judged_on_the_held_out_recording():
    """check_rms on a recording the model was not fitted on: the RMS of that recording's
    residuals (a vehicle 20 % stronger: its velocity 1.2 × the model's), not the training
    data's (which the model fits exactly) — a check that re-used the training data would pass."""
    train = make_recording()
    model = VehicleModel(model="lag", gain=[EAST["K"], NORTH["K"]], delay=[EAST["theta"], NORTH["theta"]],
                         tau_fast=[EAST["tau_f"], NORTH["tau_f"]], tau_slow=[EAST["tau_s"], NORTH["tau_s"]],
                         alpha=[EAST["alpha"], NORTH["alpha"]])
    own = check_rms(model, train)
    assert set(own) == {"e", "n"} and max(own.values()) < 1e-9
    held_out = make_recording(params=(dict(EAST, K=1.2 * EAST["K"]), dict(NORTH, K=1.2 * NORTH["K"])))
    rms = check_rms(model, held_out)
    for axis, key in enumerate(("e", "n")):
        y = held_out.vel[:, axis]
        assert rms[key] == pytest.approx(math.sqrt(np.mean((y / 1.2 - y) ** 2)), rel=1e-6)
        assert rms[key] > 0.05
    assert rms["e"] != pytest.approx(rms["n"])  # each axis its own


# --- the noise and the wander ----------------------------------------------------------------------
def test_velocity_noise_is_the_white_part_of_the_residual():
    rec = make_recording(vel_noise=0.02, seed=3, seconds=4.0)
    for axis, p in enumerate((EAST, NORTH)):
        sigma = velocity_noise([rec], axis, _params(p))
        expected = float(np.std(np.diff(rec.noise[:, axis])) / math.sqrt(2.0))
        # (the model starts from the noisy first 0.2 s: a decaying error of a few mm/s, smooth)
        assert sigma == pytest.approx(expected, rel=1e-4)
    blind = make_recording(with_velocity=False)
    assert velocity_noise([blind], 0, _params(EAST)) == 0.0
    # pooled: the differences of both recordings, not of their concatenation's seam
    other = make_recording(vel_noise=0.05, seed=4, seconds=4.0)
    both = velocity_noise([rec, other, blind], 0, _params(EAST))
    d = np.concatenate([np.diff(rec.noise[:, 0]), np.diff(other.noise[:, 0])])
    assert both == pytest.approx(float(np.std(d) / math.sqrt(2.0)), rel=1e-4)


def test_ou_structure_function_values():
    """D(L) = 2σ²τ²(L/τ − 1 + e^{−L/τ}) + 2σ_p², evaluated by hand at a few lags."""
    s, tau, sp = 0.3, 2.0, 0.05
    L = np.array([0.0, 1.0, 2.0, 40.0])
    expected = [2 * sp ** 2,
                2 * 0.09 * 4.0 * (0.5 - 1 + math.exp(-0.5)) + 2 * sp ** 2,
                2 * 0.09 * 4.0 * math.exp(-1.0) + 2 * sp ** 2,
                2 * 0.09 * 4.0 * (20.0 - 1 + math.exp(-20.0)) + 2 * sp ** 2]
    np.testing.assert_allclose(ou_structure(L, s, tau, sp), expected, rtol=1e-12)
    # small L: σ²L² (the velocity error is constant over short times); long L: 2σ²τL (a random walk)
    assert ou_structure(np.array([1e-3]), 1.0, 5.0, 0.0)[0] == pytest.approx(1e-6, rel=1e-3)


def _with_residual(r_e, r_n, t, base):
    """`base` with a known residual r added to its positions (sampled at its telemetry times t)."""
    pos = base.pos + np.stack([r_e, r_n], axis=1)
    return Recording(base.name, base.t_cmd, base.u_cmd, t, pos, base.vel)


def test_structure_function_of_a_known_residual():
    """A linear residual r = c·t has D(L) = c²L² exactly; a lost sample is interpolated over."""
    base = make_recording(seconds=4.0, holds=STILL)  # at rest: the model's motion is 0
    t = base.t_tel
    rec = _with_residual(0.3 * t, -0.1 * t, t, base)
    lags = np.array([0.05, 0.1, 0.5, 1.0, 100.0])
    D = structure_function([rec], 0, _params(EAST), lags)
    np.testing.assert_allclose(D[:4], 0.09 * lags[:4] ** 2, rtol=1e-9)
    assert np.isnan(D[4])  # longer than the recording
    Dn = structure_function([rec], 1, _params(NORTH), lags[:4])
    np.testing.assert_allclose(Dn, 0.01 * lags[:4] ** 2, rtol=1e-9)
    # pooled over two recordings: weighted by their number of pairs
    rec2 = _with_residual(0.6 * t[:100], 0 * t[:100], t[:100],
                          Recording("b", base.t_cmd, base.u_cmd, t[:100], base.pos[:100], base.vel[:100]))
    D2 = structure_function([rec, rec2], 0, _params(EAST), np.array([0.5]))
    n1, n2 = len(np.arange(t[0], t[-1], 0.05)) - 10, len(np.arange(t[0], t[99], 0.05)) - 10
    assert D2[0] == pytest.approx((n1 * 0.09 * 0.25 + n2 * 0.36 * 0.25) / (n1 + n2), rel=1e-9)
    # a recording shorter than 10 grid points adds nothing
    tiny = Recording("tiny", base.t_cmd, base.u_cmd, t[:20], base.pos[:20] + 5.0 * t[:20, None], base.vel[:20])
    np.testing.assert_allclose(structure_function([rec, tiny], 0, _params(EAST), lags[:4]), D[:4], rtol=1e-12)


def test_wander_fit_recovers_an_exact_structure_function():
    """A residual whose structure function is exactly ou_structure's (a deterministic path
    cannot be one; instead: fitted in log D, the fit is exact when D is exactly the model's).
    Here: an OU realisation long enough that the estimate lies within sampling error."""
    rng = np.random.default_rng(11)
    dt, seconds, sigma, tau = 0.02, 600.0, 0.2, 2.0
    n = int(seconds / dt)
    a = math.exp(-dt / tau)
    w = np.zeros(n)
    for k in range(1, n):
        w[k] = a * w[k - 1] + sigma * math.sqrt(1 - a * a) * rng.normal()
    r = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    t = np.arange(n) * dt
    rec = Recording("ou", np.array([0.0, 1.0]), np.zeros((2, 2)), t, np.stack([r, 0.5 * r], axis=1),
                    np.full((n, 2), np.nan))
    zero = (1.0, 0.0, 0.1, 0.1, 1.0)
    fit = fit_wander([rec], 0, zero)
    assert fit.axis == "e"
    assert fit.sigma_w == pytest.approx(sigma, rel=0.25) and fit.tau_w == pytest.approx(tau, rel=0.4)
    assert fit.sigma_p < 0.01
    assert max(fit.lags) == pytest.approx(20.0) and min(fit.lags) == pytest.approx(0.05)
    np.testing.assert_allclose(fit.D_model, ou_structure(np.array(fit.lags), fit.sigma_w, fit.tau_w, fit.sigma_p))
    north = fit_wander([rec], 1, zero)
    assert north.axis == "n" and north.sigma_w == pytest.approx(0.5 * fit.sigma_w, rel=1e-3)


def test_wander_lags_span_a_third_of_the_shortest_recording():
    base = make_recording(seconds=6.0)
    t = base.t_tel
    rec = _with_residual(0.05 * np.sin(t), 0.05 * np.cos(t), t, base)
    fit = fit_wander([rec], 0, _params(EAST))
    assert max(fit.lags) == pytest.approx(round((t[-1] - t[0]) / 3 / 0.05) * 0.05)
    assert min(fit.lags) == pytest.approx(0.05)
    assert all(round(L / 0.05) == pytest.approx(L / 0.05) for L in fit.lags)  # on the 0.05 s grid
    assert len(fit.lags) == len(set(fit.lags)) == len(fit.D)


def test_too_short_recordings_cannot_fit_the_wander():
    base = make_recording(seconds=0.5)
    with pytest.raises(IdentificationError, match="axis n: recordings too short to estimate the wander"):
        fit_wander([base], 1, _params(NORTH))


# --- the reported position's own error --------------------------------------------------------------
def _with_truth(rec, err_e, err_n, t_truth):
    """rec whose telemetry is the truth (rec.pos) plus a known error b, with the truth given."""
    truth = rec.pos.copy()
    pos = truth + np.stack([err_e, err_n], axis=1)
    return Recording(rec.name, rec.t_cmd, rec.u_cmd, rec.t_tel, pos, rec.vel, rec.segments, t_truth, truth)


def test_position_error_series_on_the_overlap():
    base = make_recording(seconds=4.0)
    t = base.t_tel
    rec = _with_truth(base, 0.1 + 0 * t, -0.2 + 0 * t, t)
    truth = rec.truth[30:150]
    r2 = Recording("r", rec.t_cmd, rec.u_cmd, rec.t_tel, rec.pos, rec.vel, [], t[30:150], truth)
    grid, e = position_error_series(r2, 0)
    assert grid[0] == pytest.approx(t[30]) and grid[-1] < t[149] and grid[-1] > t[149] - 0.05 - 1e-9
    np.testing.assert_allclose(np.diff(grid), 0.05, atol=1e-12)
    np.testing.assert_allclose(e, 0.1, atol=1e-9)
    np.testing.assert_allclose(position_error_series(r2, 1)[1], -0.2, atol=1e-9)


def _error_recording(t_truth, err, err_n=None):
    """A vehicle at rest at the origin whose telemetry (every 0.05 s on the truth's grid) reads err."""
    t = np.asarray(t_truth, float)
    pos = np.stack([err, err if err_n is None else err_n], axis=1)
    return Recording("b", np.array([0.0, 1.0]), np.zeros((2, 2)), t, pos, np.full_like(pos, np.nan), [], t,
                     np.zeros_like(pos))


def test_position_error_sigma_keeps_the_offset_and_tau_integrates_the_correlation():
    """b = offset + a square wave of period 2 s (20 periods on the 0.05 s grid): σ_b is its RMS
    (offset included), its mean the offset, and τ_b the integral of its autocorrelation to the
    first zero: a square wave's is the triangle 1 − 4L/T, zero at T/4, its integral T/8 = 0.25 s
    (the code's sum of 0.05 s rectangles minus half a step is the trapezoid rule: exact on a
    triangle)."""
    k = np.arange(800)
    wave = np.where((k // 20) % 2 == 0, 0.3, -0.3)
    rec = _error_recording(0.05 * k, 0.2 + wave, -0.1 + 0.5 * wave)
    fit = fit_position_error([rec], 0)
    assert fit.axis == "e" and fit.n_samples == 799  # the grid stops before the last truth time
    assert fit.sigma_b == pytest.approx(math.sqrt(0.2 ** 2 + 0.3 ** 2), rel=2e-3)
    assert fit.mean == pytest.approx(0.2, abs=2e-3)
    assert fit.tau_b == pytest.approx(0.25, abs=0.01)
    north = fit_position_error([rec], 1)
    assert north.axis == "n" and north.mean == pytest.approx(-0.1, abs=2e-3)
    assert north.sigma_b == pytest.approx(math.sqrt(0.1 ** 2 + 0.15 ** 2), rel=2e-3)
    # a faster wave (period 1 s): half the correlation time
    fast = _error_recording(0.05 * k, np.where((k // 10) % 2 == 0, 0.3, -0.3))
    assert fit_position_error([fast], 0).tau_b == pytest.approx(0.125, abs=0.01)
    # white noise has no correlation time: τ_b takes its floor of 0.05 s
    white = _error_recording(0.05 * k, np.random.default_rng(0).normal(0.0, 0.1, 800))
    assert fit_position_error([white], 0).tau_b == 0.05
    # pooled: both series' samples and their correlations weighted by length
    both = fit_position_error([rec, fast], 0)
    assert both.n_samples == 2 * 799
    assert 0.125 < both.tau_b < 0.25


def test_position_error_needs_a_truth_of_more_than_forty_grid_points():
    t = np.arange(0.0, 4.0, 0.05)
    assert fit_position_error([Recording("r", np.array([0.0, 1.0]), np.zeros((2, 2)), t, np.zeros((80, 2)),
                                         np.zeros((80, 2)))], 0) is None  # no truth
    err = np.random.default_rng(0).normal(0.0, 0.1, 80)
    for hi, n_grid, found in ((2.0, 40, False), (2.04, 41, True)):
        rec = _error_recording(t, err)
        r = Recording("r", rec.t_cmd, rec.u_cmd, t, rec.pos, rec.vel, [], np.array([0.0, hi]), np.zeros((2, 2)))
        grid, e = position_error_series(r, 0)
        assert len(e) == n_grid and grid[0] == 0.0
        np.testing.assert_allclose(e, np.interp(grid, t, err), atol=1e-15)
        assert (fit_position_error([r], 0) is not None) is found


def test_position_error_series_is_telemetry_minus_truth():
    t = np.arange(0.0, 4.0, 0.05)
    truth = np.stack([0.5 * t, -t], axis=1)
    pos = truth + [[0.1, -0.2]]
    pos[10] = np.nan  # a lost sample is interpolated over
    r = Recording("r", np.array([0.0, 1.0]), np.zeros((2, 2)), t, pos, np.full_like(pos, np.nan), [], t[5:60],
                  truth[5:60])
    grid, e = position_error_series(r, 0)
    assert grid[0] == pytest.approx(t[5])
    np.testing.assert_allclose(e, 0.1, atol=1e-12)
    np.testing.assert_allclose(position_error_series(r, 1)[1], -0.2, atol=1e-12)


def test_truth_recording_keeps_the_commands_and_replaces_the_telemetry():
    base = make_recording(seconds=2.0, segments=[Segment("s", 0.0, 2.0)])
    t = base.t_tel
    rec = _with_truth(base, 0.1 + 0 * t, 0 * t, t)
    tr = truth_recording(rec)
    assert tr.name == base.name + " (truth)"
    np.testing.assert_array_equal(tr.t_cmd, rec.t_cmd)
    np.testing.assert_array_equal(tr.u_cmd, rec.u_cmd)
    np.testing.assert_array_equal(tr.pos, rec.truth)
    np.testing.assert_array_equal(tr.t_tel, rec.t_truth)
    assert np.isnan(tr.vel).all() and tr.vel.shape == rec.truth.shape and not tr.has_velocity
    assert tr.segments == rec.segments and tr.truth is None


# --- everything ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def identified():
    rec = make_recording(seconds=6.0, vel_noise=0.01, seed=5, name="a")
    t = rec.t_tel
    wave = 0.05 * np.sin(2 * math.pi * t / 3.0)
    return identify([_with_truth(rec, wave, 0.5 * wave, t)], "unit test"), rec


def test_identify_puts_every_fit_into_the_model(identified):
    ident, rec = identified
    m = ident.model.axes()
    assert ident.model.model == "lag" and ident.model.source == "unit test"
    np.testing.assert_allclose(m.K, [EAST["K"], NORTH["K"]], rtol=1e-2)  # 6 s of 1 cm/s noise
    np.testing.assert_allclose(m.theta, [EAST["theta"], NORTH["theta"]], atol=5e-3)
    np.testing.assert_allclose(m.tau_f, [EAST["tau_f"], NORTH["tau_f"]], rtol=2e-2)
    np.testing.assert_allclose(m.alpha, [EAST["alpha"], NORTH["alpha"]], atol=2e-2)
    for axis in range(2):
        f = ident.axes[axis]
        assert ident.first_order[axis].alpha == 1.0
        # every model number is the fit's, rounded to four significant figures
        for got, raw in ((m.K[axis], f.K), (m.theta[axis], f.theta), (m.tau_f[axis], f.tau_f),
                         (m.tau_s[axis], max(f.tau_s, f.tau_f)), (m.alpha[axis], f.alpha),
                         (m.sigma_w[axis], ident.wander[axis].sigma_w), (m.tau_w[axis], ident.wander[axis].tau_w),
                         (m.sigma_b[axis], ident.position_error[axis].sigma_b),
                         (m.tau_b[axis], ident.position_error[axis].tau_b)):
            assert got == float(f"{raw:.4g}")
    np.testing.assert_allclose(m.sigma_v, [np.std(np.diff(rec.noise[:, a])) / math.sqrt(2) for a in range(2)],
                               rtol=0.05)
    # the error of the telemetry: the sine's RMS, east twice north
    np.testing.assert_allclose(m.sigma_b, [0.05 / math.sqrt(2), 0.025 / math.sqrt(2)], rtol=0.02)
    assert ident.notes == []
    # the wander is fitted on the true position: the telemetry's sine is its own error, not wander
    assert ident.wander[0].sigma_w < 0.01 and ident.wander[1].sigma_w < 0.01  # the fit's own error


def test_identify_without_truth_says_so_and_fits_the_wander_on_the_telemetry():
    rec = make_recording(seconds=6.0, name="a")
    t = rec.t_tel
    wavy = Recording("a", rec.t_cmd, rec.u_cmd, t, rec.pos + 0.05 * np.sin(2 * math.pi * t / 3.0)[:, None], rec.vel)
    ident = identify([wavy])
    assert ident.position_error == [None, None]
    m = ident.model.axes()
    np.testing.assert_array_equal(m.sigma_b, [0.0, 0.0])
    np.testing.assert_array_equal(m.tau_b, [3.0, 3.0])
    assert len(ident.notes) == 1 and ident.notes[0].startswith(
        "no true position in the recordings: the reported position's own error (position_error_std) "
        "cannot be identified")
    assert ident.wander[0].sigma_w > 0.05  # the sine, seen in the telemetry as wander


def test_identify_refuses_nothing_usable_naming_each_recording():
    t = np.arange(5) * 0.1
    a = Recording("a", t[:1], np.zeros((1, 2)), t, np.zeros((5, 2)), np.zeros((5, 2)))
    b = Recording("b", t, np.zeros((5, 2)), t[:3], np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(IdentificationError) as err:
        identify([a, b])
    assert str(err.value) == "nothing to fit: a: no velocity commands; a: no position telemetry; " \
                             "b: no position telemetry"


def test_identify_uses_the_usable_recordings_and_notes_the_others():
    rec = make_recording(seconds=6.0, name="good")
    t = np.arange(5) * 0.1
    bad = Recording("bad", t[:1], np.zeros((1, 2)), t, np.zeros((5, 2)), np.zeros((5, 2)))
    ident = identify([bad, rec])
    assert ident.notes[:2] == ["bad: no velocity commands", "bad: no position telemetry"]
    assert ident.axes[0].n_samples == len(rec.t_tel)


def test_identify_refuses_an_axis_flat_in_every_recording():
    rec = make_recording(seconds=6.0)
    flat = rec.u_cmd.copy()
    flat[:, 1] = 0.05
    r = Recording("flat", rec.t_cmd, flat, rec.t_tel, rec.pos, rec.vel)
    with pytest.raises(IdentificationError, match=r"^axis n: too little excitation in every recording: "
                                                  r"flat \[flat\] axis n: too little excitation"):
        identify([r])


def test_identify_fits_an_axis_on_the_recordings_that_excite_it():
    """Recording a excites both axes; b is flat on north in its only segment (left out of north's
    fit, noted) but excites east; c has two segments, one flat: kept."""
    a = make_recording(seconds=6.0, name="a")
    flat = a.u_cmd.copy()
    flat[:, 1] = 0.0
    b = Recording("b", a.t_cmd, flat, a.t_tel, a.pos, a.vel, [Segment("only", 0.0, 6.0)])
    half = a.u_cmd.copy()
    half[a.t_cmd >= 3.0, 1] = 0.0
    c = Recording("c", a.t_cmd, half, a.t_tel, a.pos, a.vel, [Segment("s1", 0.0, 3.0), Segment("s2", 3.0, 6.0)])
    ident = identify([a, b, c])
    n = len(a.t_tel)
    assert ident.axes[0].n_samples == 3 * n  # east: all three
    assert ident.axes[1].n_samples == 2 * n  # north: a and c
    flat_notes = [x for x in ident.notes if "too little excitation" in x]
    assert len(flat_notes) == 2 and "b [only] axis n" in flat_notes[0] and "c [s2] axis n" in flat_notes[1]


def test_a_slow_mode_faster_than_the_fast_one_is_reported_as_the_fast_one():
    """With α = 1 the slow mode is not seen and its τ_s may come out anywhere ≥ τ_f; the model
    never has τ_s < τ_f (the vehicle model refuses it)."""
    fopdt = dict(K=1.0, theta=0.1, tau_f=0.4, tau_s=0.4, alpha=1.0)
    ident = identify([make_recording(params=(fopdt, fopdt), seconds=6.0)])
    m = ident.model.axes()
    assert np.all(m.tau_s >= m.tau_f)


# --- the own-position filter ----------------------------------------------------------------------
def test_filter_along_needs_a_truth_and_counts_the_steps_inside_it():
    rec = make_recording(seconds=4.0)
    model = VehicleModel(model="lag", gain=[EAST["K"], NORTH["K"]], delay=[EAST["theta"], NORTH["theta"]],
                         tau_fast=[EAST["tau_f"], NORTH["tau_f"]], tau_slow=[EAST["tau_s"], NORTH["tau_s"]],
                         alpha=[EAST["alpha"], NORTH["alpha"]], position_error_std=0.05)
    assert filter_along(rec, model) is None
    t = rec.t_tel
    noisy = _with_truth(rec, np.random.default_rng(1).normal(0, 0.05, len(t)),
                        np.random.default_rng(2).normal(0, 0.05, len(t)), t)
    # the truth covers [1, 3] s: the commands at 1.00, 1.05, …, 3.00 (41) are compared
    inside = (t >= 1.0 - 1e-9) & (t <= 3.0 + 1e-9)
    part = Recording("p", noisy.t_cmd, noisy.u_cmd, t, noisy.pos, noisy.vel, [], t[inside], noisy.truth[inside])
    check = filter_along(part, model)
    assert check.name == "p" and check.steps == 41
    assert 0 < check.rms_error <= check.max_error < 0.2
    assert 0 <= check.within_9973 <= 1 and check.nees_mean > 0 and check.rho1_final > 0
    # the first command (t = 0) has no telemetry before it: it is skipped, not compared
    assert filter_along(Recording("q", noisy.t_cmd, noisy.u_cmd, t, noisy.pos, noisy.vel, [], t, noisy.truth),
                        model).steps == len(rec.t_cmd) - 1


def test_the_nees_bound_is_the_chi2_quantile_of_two_degrees():
    # P(χ²₂ ≤ q) = 1 − e^{−q/2} = 0.9973
    assert 1 - math.exp(-CHI2_2_9973 / 2) == pytest.approx(0.9973, rel=1e-12)
    assert CHI2_2_9973 == pytest.approx(11.829, abs=1e-3)


def _segment_csv(path, rec):
    """A recording as a px4-sih segment file (NED columns: n = world y, e = world x)."""
    lines = ["kind,t,vn_cmd,ve_cmd,vd_cmd,n,e,d,vn,ve,vd"]
    for t, (ue, un) in zip(rec.t_cmd.tolist(), rec.u_cmd.tolist()):
        lines.append(f"cmd,{t!r},{un!r},{ue!r},0,,,,,,")
    for t, (pe, pn), (ve, vn) in zip(rec.t_tel.tolist(), rec.pos.tolist(), rec.vel.tolist()):
        lines.append(f"tel,{t!r},,,,{pn!r},{pe!r},-2,{vn!r},{ve!r},0")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_formsafe_identify_checks_the_held_out_files_not_the_training_ones(tmp_path):
    """`--check` files are judged on their own data: fitted on one vehicle, checked on one 20 %
    stronger, the check's RMS is that of the stronger vehicle's residuals against the fitted
    model, far above the training fit's (a check on the training data would pass unnoticed)."""
    from analysis.identify import run

    train = _segment_csv(tmp_path / "train.csv", make_recording(seconds=6.0))
    strong = make_recording(seconds=6.0, params=(dict(EAST, K=1.2 * EAST["K"]), dict(NORTH, K=1.2 * NORTH["K"])))
    held = _segment_csv(tmp_path / "held.csv", strong)
    result = run([train], tmp_path / "out", check_paths=[held], echo=lambda s: None)
    checks = {c["axis"]: c for c in result["check"]}
    assert set(checks) == {"e", "n"} and all(c["file"] == str(held) for c in checks.values())
    for axis, key in enumerate(("e", "n")):
        y = strong.vel[:, axis]
        assert checks[key]["rms"] == pytest.approx(math.sqrt(np.mean((y / 1.2 - y) ** 2)), rel=2e-2)
        assert checks[key]["rms"] > 100 * result["fits"][axis]["rms"]


class RecordingFilter:
    """A stand-in for estimation.kalman.VehicleKalmanFilter that records what filter_along asks of it."""

    made = []

    def __init__(self, n, config, model, dt):
        self.n, self.config, self.model, self.dt = n, config, model, dt
        self.calls = []
        self.mean = np.zeros((1, 2))
        RecordingFilter.made.append(self)

    def reset(self, z):
        self.calls.append(("reset", z.copy()))
        self.mean = z.copy()

    def update(self, z):
        self.calls.append(("update", z.copy()))
        self.mean = z.copy()

    def predict(self, u, h):
        self.calls.append(("predict", u.copy(), h))

    def nees(self, true):
        self.calls.append(("nees", true.copy()))
        return np.array([float(np.sum((true - self.mean) ** 2)) * 1000.0])

    def rho1(self):
        return 0.125


def test_filter_along_feeds_the_latest_telemetry_before_each_command_and_judges_it_on_the_truth(monkeypatch):
    """Commands at 0, 0.1, 0.2, 0.3; telemetry at 0.05, 0.1, 0.15, …: at each command time the
    filter gets the latest sample strictly before it (none before the first: skipped), is reset on
    the first, predicted over the time to the next command (0.05 s after the last) with that
    command, and judged against the truth interpolated at the command time, inside the truth's span."""
    import estimation.kalman

    monkeypatch.setattr(estimation.kalman, "VehicleKalmanFilter", RecordingFilter)
    RecordingFilter.made.clear()
    t_cmd = np.array([0.0, 0.1, 0.2, 0.3])
    u = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    t_tel = np.round(np.arange(1, 8) * 0.05, 9)  # 0.05 … 0.35
    pos = np.stack([10.0 * t_tel, -t_tel], axis=1)
    t_truth = np.array([0.15, 0.35])
    truth = np.array([[0.0, 0.0], [2.0, 4.0]])
    model = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.2)
    rec = Recording("r", t_cmd, u, t_tel, pos, np.full_like(pos, np.nan), [], t_truth, truth)
    check = filter_along(rec, model, margin_probability=0.95)
    kf = RecordingFilter.made[-1]
    assert kf.n == 1 and kf.model is model and kf.dt == 0.05
    assert kf.config.margin == "filter" and kf.config.margin_probability == 0.95
    np.testing.assert_array_equal(kf.config.sigma_eps, [[1e-4, 0.0], [0.0, 1e-4]])
    kinds = [c[0] for c in kf.calls]
    # t = 0: no sample before it; 0.1: the sample at 0.05 (reset); 0.2: at 0.15; 0.3: at 0.25
    assert kinds == ["reset", "predict", "update", "nees", "predict", "update", "nees", "predict"]
    np.testing.assert_allclose(kf.calls[0][1], [[0.5, -0.05]])
    np.testing.assert_allclose(kf.calls[2][1], [[1.5, -0.15]])
    np.testing.assert_allclose(kf.calls[5][1], [[2.5, -0.25]])
    # predicted with the command in force over the time to the next command, 0.05 s after the last
    assert [(c[1].tolist(), round(c[2], 9)) for c in kf.calls if c[0] == "predict"] == [
        ([[2.0, 0.0]], 0.1), ([[3.0, 0.0]], 0.1), ([[4.0, 0.0]], 0.05)]
    # judged at 0.2 and 0.3 (inside [0.15, 0.35]); the truth there: (0.5, 1) and (1.5, 3)
    np.testing.assert_allclose(kf.calls[3][1], [[0.5, 1.0]])
    np.testing.assert_allclose(kf.calls[6][1], [[1.5, 3.0]])
    e1, e2 = math.hypot(1.5 - 0.5, -0.15 - 1.0), math.hypot(2.5 - 1.5, -0.25 - 3.0)
    assert check.steps == 2 and check.name == "r" and check.rho1_final == 0.125
    assert check.max_error == pytest.approx(max(e1, e2)) and check.rms_error == pytest.approx(math.sqrt((e1 ** 2 + e2 ** 2) / 2))
    assert check.nees_mean == pytest.approx(1000 * (e1 ** 2 + e2 ** 2) / 2)
    assert check.within_9973 == 0.0  # both NEES far above χ²₂(0.9973)
    # a truth without its times is no truth
    assert filter_along(Recording("r", t_cmd, u, t_tel, pos, pos, [], None, truth), model) is None
    assert filter_along(Recording("r", t_cmd, u, t_tel, pos, pos, [], t_truth, None), model) is None


def test_filter_along_counts_the_steps_within_the_nees_bound(monkeypatch):
    import estimation.kalman

    class Quiet(RecordingFilter):
        values = iter([0.5, CHI2_2_9973, CHI2_2_9973 * 1.0001, 20.0, 1.0])

        def nees(self, true):
            return np.array([next(Quiet.values)])

    monkeypatch.setattr(estimation.kalman, "VehicleKalmanFilter", Quiet)
    t = np.arange(6) * 0.1
    pos = np.zeros((6, 2))
    rec = Recording("r", t[1:], np.zeros((5, 2)), t, pos, pos, [], t, pos)
    check = filter_along(rec, VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.2))
    assert check.steps == 5 and check.within_9973 == 0.6  # 0.5, 1 and the bound itself: within


def test_fit_percent_does_not_depend_on_the_velocities_scale():
    """A model 10 % strong on a recording of small velocities (‖y − ȳ‖ < 1): the same fit % as on
    large ones (the denominator is only guarded against zero)."""
    from estimation.identify import _summarise

    small_holds = {a: [(s, 0.01 * v) for s, v in HOLDS[a]] for a in HOLDS}
    rec = make_recording(holds=small_holds)
    y = rec.vel[:, 0]
    assert np.linalg.norm(y - y.mean()) < 0.5
    fit = _summarise([rec], 0, _params(dict(EAST, K=EAST["K"] * 1.1)))
    assert fit.fit_pct == pytest.approx(100 * (1 - np.linalg.norm(0.1 * y) / np.linalg.norm(y - y.mean())), rel=1e-9)


def test_structure_function_edges():
    """A zero lag has no pairs; the longest lag of a recording has one pair; a recording of exactly
    10 grid points counts; a short recording before a long one does not stop the pooling."""
    base = make_recording(seconds=4.0, holds=STILL)
    t = base.t_tel
    rec = _with_residual(0.3 * t ** 2, 0 * t, t, base)
    grid = np.arange(t[0], t[-1], 0.05)
    n = len(grid)
    r = np.interp(grid, t, 0.3 * t ** 2)
    D = structure_function([rec], 0, _params(EAST), np.array([0.0, 0.05 * (n - 1), 0.05 * n]))
    assert np.isnan(D[0]) and np.isnan(D[2])
    assert D[1] == pytest.approx((r[-1] - r[0]) ** 2, rel=1e-12)  # the one pair: the grid's two ends
    # 10 grid points (0.02 … 0.47): counted
    short = Recording("s", base.t_cmd, base.u_cmd, t[:24], base.pos[:24] + 0.3 * t[:24, None], base.vel[:24])
    assert len(np.arange(t[0], t[23], 0.05)) == 10
    np.testing.assert_allclose(structure_function([short], 0, _params(EAST), np.array([0.05])), [0.09 * 0.05 ** 2],
                               rtol=1e-9)
    tiny = Recording("tiny", base.t_cmd, base.u_cmd, t[:20], base.pos[:20], base.vel[:20])
    linear = _with_residual(0.3 * t, 0 * t, t, base)
    np.testing.assert_allclose(structure_function([tiny, linear], 0, _params(EAST), np.array([0.5])), [0.09 * 0.25],
                               rtol=1e-9)


def test_wander_lags_end_at_a_third_of_the_recording_rounded_to_the_grid():
    """35 samples at 50 Hz starting at t = 3 s (0.68 s long): the longest lag is round(0.68 / 3 /
    0.05) · 0.05 = 0.25 s (0.2267 rounds up); the five lags 0.05 … 0.25 are just enough to fit."""
    t = 3.0 + 0.02 * np.arange(35)
    k = np.arange(35)
    r = 0.01 * np.sin(1.3 * k) + 0.002 * k  # any residual with D > 0 at every lag
    rec = Recording("w", np.array([0.0, 10.0]), np.zeros((2, 2)), t, np.stack([r, r], axis=1), np.full((35, 2), np.nan))
    fit = fit_wander([rec], 0, (1.0, 0.0, 0.1, 0.1, 1.0))
    np.testing.assert_allclose(fit.lags, [0.05, 0.1, 0.15, 0.2, 0.25])


def test_wander_fit_recovers_a_short_correlation_time():
    rng = np.random.default_rng(12)
    dt, n, sigma, tau = 0.02, 30000, 0.2, 0.5
    a = math.exp(-dt / tau)
    w = np.zeros(n)
    for k in range(1, n):
        w[k] = a * w[k - 1] + sigma * math.sqrt(1 - a * a) * rng.normal()
    r = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    t = np.arange(n) * dt
    rec = Recording("ou", np.array([0.0, 1.0]), np.zeros((2, 2)), t, np.stack([r, r], axis=1), np.full((n, 2), np.nan))
    fit = fit_wander([rec], 0, (1.0, 0.0, 0.1, 0.1, 1.0))
    assert fit.tau_w == pytest.approx(tau, rel=0.4) and fit.sigma_w == pytest.approx(sigma, rel=0.25)


def test_position_error_series_ends_with_the_telemetry_when_it_ends_first():
    t = np.arange(0.0, 4.0, 0.05)
    r = Recording("r", np.array([0.0, 1.0]), np.zeros((2, 2)), t[:40], np.zeros((40, 2)), np.zeros((40, 2)), [],
                  t, np.zeros((80, 2)))
    grid, _ = position_error_series(r, 0)
    assert grid[-1] == pytest.approx(t[38]) and len(grid) == 39  # [0, t[39]) on the 0.05 s grid


def test_identify_names_its_source_and_every_flat_recording():
    rec = make_recording(seconds=6.0)
    assert identify([rec]).model.source == ""
    flat = rec.u_cmd.copy()
    flat[:, 1] = 0.05
    a = Recording("a", rec.t_cmd, flat, rec.t_tel, rec.pos, rec.vel)
    b = Recording("b", rec.t_cmd, flat, rec.t_tel, rec.pos, rec.vel)
    with pytest.raises(IdentificationError) as err:
        identify([a, b])
    assert "a [a] axis n: too little excitation (command range 0 m/s < 0.1 m/s); b [b] axis n" in str(err.value)


def test_fit_without_velocity_telemetry_recovers_the_lag_from_positions():
    """Positions only (a flight log without v_meas): the fit on 1 s window velocities reaches the
    same parameters (its search runs on thinned positions too)."""
    rec = make_recording(with_velocity=False)
    fit = fit_axis([rec], 0)
    assert fit.target == "window velocity"
    np.testing.assert_allclose(fit.params(), _params(EAST), rtol=1e-3, atol=1e-4)
