"""The set-membership estimator of the human (estimation.set_membership).

The reference set is computed here from the model's statement alone, never from the
estimator's polygons: per coordinate, (x_k, v_k) is feasible iff some trajectory (x_j, v_j),
j ≤ k, meets every sample's strip |x_j − z| ≤ Δ_p, |v_j − w| ≤ Δ_v and, for each sample
period, |m − v_j|, |v_{j+1} − v_j|, |m − v_{j+1}| ≤ a·dt with m = (x_{j+1} − x_j)/dt (the
velocities of one window within a·dt of each other).  Its support function in a direction is
one linear programme over the whole trajectory (scipy's HiGHS).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from estimation import ConfigError, SetMembershipConfig, SetMembershipEstimator, a_priori_bounds, path_accel_needed

DT, A_MAX, DP, DV = 0.05, 2.0, 0.3, 0.1


def reference_support(samples: list[tuple[np.ndarray, np.ndarray]], direction, dt=DT, a=A_MAX, dp=DP, dv=DV):
    """max over feasible trajectories of direction·(x_K, v_K) for one coordinate, by LP.

    samples[j] = (position samples, velocity samples) at step j (possibly empty arrays)."""
    K = len(samples)
    n = 2 * K                                # variables x_0, v_0, x_1, v_1, …
    rows, rhs = [], []

    def le(coeffs: dict[int, float], bound: float) -> None:
        r = np.zeros(n)
        for i, c in coeffs.items():
            r[i] += c
        rows.append(r)
        rhs.append(bound)

    for j, (zs, ws) in enumerate(samples):
        for z in zs:
            le({2 * j: 1.0}, z + dp)
            le({2 * j: -1.0}, -(z - dp))
        for w in ws:
            le({2 * j + 1: 1.0}, w + dv)
            le({2 * j + 1: -1.0}, -(w - dv))
    w_step = a * dt
    for j in range(K - 1):
        x0, v0, x1, v1 = 2 * j, 2 * j + 1, 2 * j + 2, 2 * j + 3
        # m − v_j, v_{j+1} − v_j, m − v_{j+1}, each within ±a·dt, with m = (x1 − x0)/dt
        for pair in ({x1: 1 / dt, x0: -1 / dt, v0: -1.0}, {v1: 1.0, v0: -1.0}, {x1: 1 / dt, x0: -1 / dt, v1: -1.0}):
            le(pair, w_step)
            le({k: -c for k, c in pair.items()}, w_step)
    c = np.zeros(n)
    c[2 * K - 2], c[2 * K - 1] = -direction[0], -direction[1]
    res = linprog(c, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=[(None, None)] * n, method="highs")
    assert res.status == 0, res.message
    return -res.fun


def polygon_support(P: np.ndarray, direction) -> float:
    return float((P @ np.asarray(direction)).max())


DIRECTIONS = [(math.cos(t), math.sin(t)) for t in np.linspace(0.0, 2 * math.pi, 24, endpoint=False)]


def _run(truth_x, truth_v, sensing, rng, dp=DP, dv=DV, a=A_MAX, max_vertices=64):
    """Feed the estimator samples of a given truth; returns it and each coordinate's sample lists."""
    n = max(max(sensing), 1)
    est = SetMembershipEstimator(n, SetMembershipConfig(dp, dv, a, max_vertices))
    per_coord = [[], []]
    for k, (x, v, m) in enumerate(zip(truth_x, truth_v, sensing)):
        pos = np.full((n, 2), np.nan)
        vel = np.full((n, 2), np.nan)
        pos[:m] = x + rng.uniform(-dp, dp, (m, 2))
        vel[:m] = v + rng.uniform(-dv, dv, (m, 2))
        for c in range(2):
            per_coord[c].append((pos[:m, c], vel[:m, c]))
        if k == 0:
            est.reset(pos, vel, np.zeros((n, 2)))
        else:
            est.update(pos, vel, np.zeros((n, 2)), DT)
    return est, per_coord


def _truth(rng, steps, a=A_MAX):
    """A path whose velocity changes by at most a·dt per coordinate each step (random accelerations)."""
    x, v = [np.zeros(2)], [np.array([0.3, -0.2])]
    for _ in range(steps - 1):
        acc = rng.uniform(-a, a, 2) / math.sqrt(2)
        x.append(x[-1] + v[-1] * DT + 0.5 * acc * DT * DT)
        v.append(v[-1] + acc * DT)
    return x, v


@pytest.mark.parametrize("sensing", [[3] * 8, [1, 0, 0, 2, 0, 4, 1, 1], [2, 0, 0, 0, 0, 0, 0, 0]])
def test_set_equals_the_brute_force_feasible_set(sensing):
    """The polygons are the exact feasible set: support functions equal the LP's in 24
    directions, with sensing, with gaps and with nobody sensing after the first sample."""
    rng = np.random.default_rng(len(sensing) + sum(sensing))
    x, v = _truth(rng, len(sensing))
    est, per_coord = _run(x, v, sensing, rng)
    for c in range(2):
        for d in DIRECTIONS:
            ref = reference_support(per_coord[c], d)
            assert polygon_support(est.polygons[c], d) == pytest.approx(ref, abs=1e-7), (c, d)


def test_e_x_is_the_reference_box_radius():
    """e_x, e_v: half the diagonal of the set's position (velocity) box, whose sides are the
    LP's extremes of x and y (v_x and v_y); the centre is the box's."""
    rng = np.random.default_rng(7)
    x, v = _truth(rng, 6)
    est, per_coord = _run(x, v, [2, 1, 0, 3, 1, 2], rng)
    half, mid = np.zeros((2, 2)), np.zeros((2, 2))
    for c in range(2):
        for k, d in enumerate(((1.0, 0.0), (0.0, 1.0))):
            hi, lo = reference_support(per_coord[c], d), -reference_support(per_coord[c], (-d[0], -d[1]))
            half[k, c], mid[k, c] = 0.5 * (hi - lo), 0.5 * (hi + lo)
    e_x, e_v = est.bounds()
    assert e_x == pytest.approx(math.hypot(*half[0]), abs=1e-7)
    assert e_v == pytest.approx(math.hypot(*half[1]), abs=1e-7)
    np.testing.assert_allclose(est.position[0], mid[0], atol=1e-7)
    np.testing.assert_allclose(est.velocity[0], mid[1], atol=1e-7)


def test_reduced_polygon_contains_the_set_and_stays_close():
    """A gap of 80 samples (4 s) without a sensing robot grows the polygon (about 2 vertices a
    step) past the default max_vertices: the reduced polygon still contains the exact set
    (never cuts it) and is within 3 % of it in every direction (2.1 % measured)."""
    rng = np.random.default_rng(3)
    sensing = [3] + [0] * 80
    x, v = _truth(rng, len(sensing))
    est, per_coord = _run(x, v, sensing, rng)
    assert all(len(P) <= est.config.max_vertices for P in est.polygons)
    grown = 0
    for c in range(2):
        for d in DIRECTIONS:
            ref = reference_support(per_coord[c], d)
            got = polygon_support(est.polygons[c], d)
            assert got >= ref - 1e-7
            assert got <= ref + 0.03 * (abs(ref) + 1e-3)
            grown += got > ref + 1e-9
    assert grown > 0  # the reduction did act (else this test checks nothing)


def test_worst_case_samples_attain_the_bound():
    """Every robot's samples at +Δ_p, +Δ_v of a standing human: the set is the box [x, x + 2Δ]
    whose far corner is the truth, so the error equals e_x (and e_v) exactly."""
    n, xh = 4, np.array([2.0, -1.0])
    est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX))
    pos, vel = np.tile(xh + DP, (n, 1)), np.full((n, 2), DV)
    est.reset(pos, vel, np.zeros((n, 2)))
    for _ in range(40):
        est.update(pos, vel, np.zeros((n, 2)), DT)
        e_x, e_v = est.bounds()
        assert np.linalg.norm(est.position[0] - xh) == pytest.approx(e_x, rel=1e-9)
        assert np.linalg.norm(est.velocity[0]) == pytest.approx(e_v, rel=1e-9)
    assert e_x == pytest.approx(math.sqrt(2) * DP, rel=1e-9)  # the box never shrinks: nothing better is known


def test_more_sensing_robots_shrink_the_set():
    """Robots 0..m−1 of the same draws: the set with more robots is inside the one with fewer
    at every step (e_x never larger), and the mean e_x falls strictly with m."""
    rng = np.random.default_rng(11)
    steps, n = 200, 8
    x, v = _truth(rng, steps)
    pos = np.array(x)[:, None, :] + rng.uniform(-DP, DP, (steps, n, 2))
    vel = np.array(v)[:, None, :] + rng.uniform(-DV, DV, (steps, n, 2))
    e = {}
    for m in (1, 2, 4, 8):
        est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX))
        p, w = pos.copy(), vel.copy()
        p[:, m:], w[:, m:] = np.nan, np.nan
        out = []
        for k in range(steps):
            (est.reset if k == 0 else lambda a, b, c: est.update(a, b, c, DT))(p[k], w[k], np.zeros((n, 2)))
            out.append(est.bounds()[0])
        e[m] = np.array(out)
    for fewer, more in ((1, 2), (2, 4), (4, 8)):
        assert np.all(e[more] <= e[fewer] + 1e-12)
        assert e[more].mean() < 0.9 * e[fewer].mean()


def test_without_samples_the_set_grows_by_the_motion_bound():
    """After a sampled standing human, k steps with nobody sensing: each coordinate's velocity
    range widens by exactly 2·a·dt per step (the hexagon's |Δv| ≤ a·dt), and e_x grows."""
    n = 2
    est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX))
    z = np.zeros((n, 2))
    est.reset(z, z, z)
    nan = np.full((n, 2), np.nan)
    e_prev = est.bounds()[0]
    for k in range(1, 6):
        est.update(nan, nan, z, DT)
        e_x, e_v = est.bounds()
        assert e_v == pytest.approx(math.sqrt(2) * (DV + k * A_MAX * DT), rel=1e-10)  # strips widened by 1e-12
        assert e_x > e_prev
        e_prev = e_x


def test_hold_bound_covers_the_extrapolated_estimate():
    """hold_bounds(dt): the truth at t_k + s stays within it of x̂ + v̂ s for every s of the step,
    on paths with a velocity jump of a·dt anywhere in the step; the bound is approached."""
    rng = np.random.default_rng(5)
    worst = 0.0
    for trial in range(200):
        x, v = _truth(rng, 10)
        est, _ = _run(x, v, [2] * 10, rng)
        e_hold, _ = est.hold_bounds(DT)
        jump_at = rng.uniform(0, DT)
        dv = rng.choice([-1, 1], 2) * A_MAX * DT
        for s in np.linspace(0.0, DT, 11):
            xs = x[-1] + v[-1] * s + dv * max(s - jump_at, 0.0)
            err = np.linalg.norm(xs - (est.position[0] + est.velocity[0] * s))
            assert err <= e_hold + 1e-12
            worst = max(worst, err / e_hold)
    assert worst > 0.5


def test_contradicting_samples_restart_the_set():
    """A sample outside every admissible position (a broken assumption): the set restarts
    from that step's samples, `consistent` is False for the step and the count says so."""
    n = 3
    est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX))
    z = np.zeros((n, 2))
    est.reset(z, z, z)
    far = np.full((n, 2), 5.0)
    est.update(far, z, z, DT)
    assert not est.consistent and est.inconsistencies == 1
    np.testing.assert_allclose(est.position[0], [5.0, 5.0], atol=1e-9)
    est.update(far, z, z, DT)
    assert est.consistent and est.inconsistencies == 1


@pytest.mark.parametrize("key, value", [("accel_max", 0.0), ("accel_max", -1.0), ("accel_max", 101.0),
                                        ("accel_max", float("nan")), ("delta_p", -0.1), ("max_vertices", 4)])
def test_bad_configuration_is_refused_by_name(key, value):
    with pytest.raises(ConfigError) as err:
        SetMembershipConfig(**{key: value})
    assert err.value.key == key


def test_path_accel_needed_against_dense_sampling():
    """The largest velocity change of a piecewise-linear path inside a window of dt, over dt,
    against the path's velocity sampled every 1 ms (windows slid over the samples)."""
    times = np.array([0.0, 4.0, 4.02, 9.0, 14.0])
    points = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 0.01], [-1.0, 4.0], [-1.0, 4.0]])
    dt = 0.05
    need, when = path_accel_needed(times, points, dt)
    t = np.arange(-0.2, 14.2, 1e-3)
    vel = np.zeros((len(t), 2))
    for k in range(len(times) - 1):
        inside = (t >= times[k]) & (t < times[k + 1])
        vel[inside] = (points[k + 1] - points[k]) / (times[k + 1] - times[k])
    width = int(round(dt / 1e-3))
    best = 0.0
    for lag in range(1, width + 1):
        best = max(best, float(np.linalg.norm(vel[lag:] - vel[:-lag], axis=1).max()))
    assert need * dt >= best - 1e-12
    assert need * dt == pytest.approx(best, rel=1e-9)
    assert 4.0 <= when <= 4.02 + dt  # the sharp corner after the first leg


def test_restart_keeps_the_predicted_range_of_a_channel_nobody_sampled():
    """Contradicting position samples while every velocity sample was lost: the position
    restarts from the samples, the velocity keeps the prediction's range (widened by a·dt)."""
    n = 2
    est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX))
    z = np.zeros((n, 2))
    est.reset(z, z, z)
    est.update(np.full((n, 2), 5.0), np.full((n, 2), np.nan), z, DT)
    assert not est.consistent
    np.testing.assert_allclose(est.position[0], [5.0, 5.0], atol=1e-9)
    assert est.bounds()[1] == pytest.approx(math.sqrt(2) * (DV + A_MAX * DT), rel=1e-9)


def test_error_bounds_cover_the_hold_from_the_first_sample():
    """error_bounds(): e_x and e_v over one period (the configured dt, the time to the next sample,
    also after an update that came late: the set grew over that gap in the update itself); with
    every sample at +Δ the a priori bound is reached, e_x up to the motion term a·dt² (the human
    stands still, so no drift is realised), e_v exactly: Δ_v and the a·dt a corner may add before
    the next sample, per coordinate."""
    n = 3
    est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX, dt=DT))
    pos, vel = np.full((n, 2), DP), np.full((n, 2), DV)
    est.reset(pos, vel, np.zeros((n, 2)))
    assert est.error_bounds() == est.hold_bounds(DT)
    e_x, e_v = a_priori_bounds(DP, DV, A_MAX, DT)
    assert est.error_bounds()[0] <= e_x + 1e-9  # the strips are widened by 1e-12 (floating point)
    assert est.error_bounds()[0] == pytest.approx(e_x, abs=math.sqrt(2) * A_MAX * DT**2)
    assert est.error_bounds()[1] == pytest.approx(e_v, rel=1e-9)
    assert e_v == pytest.approx(math.sqrt(2) * (DV + A_MAX * DT), rel=1e-12)
    est.update(pos, vel, np.zeros((n, 2)), 5 * DT)  # a flight that dropped four ticks
    assert est.error_bounds()[0] == est.hold_bounds(DT)[0]
    assert est.error_bounds()[0] <= e_x + 1e-9  # the boxes of this sample still bound the set


def test_hold_bound_is_attained_up_to_the_per_coordinate_drift():
    """A standing human sampled at +Δ by every robot sits at the set's far corner; if its
    velocity then jumps by a·dt (‖·‖, split equally between x and y) away from the centre, its
    distance to the extrapolated estimate at the end of the step is the hold bound less only
    the drift's 1 − 1/√2 (the set bounds each coordinate's change by a·dt, the truth splits it)."""
    n, xh = 3, np.array([1.0, 1.0])
    est = SetMembershipEstimator(n, SetMembershipConfig(DP, DV, A_MAX))
    pos, vel = np.tile(xh + DP, (n, 1)), np.full((n, 2), DV)
    est.reset(pos, vel, np.zeros((n, 2)))
    for _ in range(20):
        est.update(pos, vel, np.zeros((n, 2)), DT)
    e_hold = est.hold_bounds(DT)[0]
    jump = -A_MAX * DT / math.sqrt(2) * np.ones(2)
    x_end = xh + jump * DT                                    # the jump right after the sample
    err = np.linalg.norm(x_end - (est.position[0] + est.velocity[0] * DT))
    assert err <= e_hold
    slack = math.sqrt(2) * A_MAX * DT * DT * (1 - 1 / math.sqrt(2))
    assert err == pytest.approx(e_hold - slack, abs=1e-9)
