"""The configured gain enters V̇; honest domains; the new checks; the presets as printed."""

import math

import numpy as np
import pytest

from analysis.certify.certify import certify
from analysis.certify.checks import check_scenario
from analysis.certify.verify import Resolution, Setting, law_undefined, verify_decrease
from analysis.scenario import load_scenario
from safety.barriers import barrier_function, domain_violations, param_vector
from safety.params import BarrierParams

P = BarrierParams(R=12.0, x0=(0.0, 0.0), d_s=2.1)
OFF = np.array([[0.0, 4.0]])


def _by_name(checks, fragment):
    return next(c for c in checks if fragment in c.name)


@pytest.fixture(scope="module")
def gains():
    """One robot, static human, exact estimates, e_v = 0.05: V̇ ≤ −k‖∇V‖² + e_v‖∇V‖ exactly."""
    out = {}
    for k in (1.0, 20.0):
        st = Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0), e_v=0.05, gain=k)
        out[k] = verify_decrease(st, Resolution(cell=0.25, initial=2.0, max_boxes=20_000))
    return out


def _grad_norm(x):
    """‖∇V_i‖ of safety.barriers at each row (one robot, no neighbour: the slot masked)."""
    _, g = barrier_function(1, 3.0)(x.T, [0.0, 0.0], OFF[0], np.full((2, 1), 1e6), np.zeros((1, 1)), param_vector(P))
    return np.linalg.norm(np.asarray(g), axis=0)


def test_gain_20_certifies_a_larger_region_than_gain_1(gains):
    a1, a20 = gains[1.0].areas()["proved"], gains[20.0].areas()["proved"]
    assert a20 > 1.5 * a1 > 0


@pytest.mark.parametrize("k", [1.0, 20.0])
def test_proved_region_is_sound_and_tight_against_the_exact_condition(gains, k):
    """The exact decrease region is {‖∇V_i‖ > e_v/k} (safety.barriers' gradient, one robot at a time):
    proved cells lie inside it (sound) and cover most of it away from the edges (tight)."""
    r = gains[k]
    rng = np.random.default_rng(1)
    cells = r.boxes[r.status == 0]
    pts = cells[:, :2] + rng.random((len(cells), 2)) * (cells[:, 2:] - cells[:, :2])
    ok = (np.linalg.norm(pts, axis=1) > 2.2) & (np.linalg.norm(pts, axis=1) < 11.9)
    assert np.all(_grad_norm(pts[ok]) > 0.05 / k)
    if k == 1.0:
        return  # at k = 1 the margin lives where the 0.25 m enclosures are loose (next to the human)
    # tight: grid points with a clear margin (‖∇V‖ > 2 e_v/k), off the human's barrier and the
    # workspace edge, are mostly proved
    g = np.stack(np.meshgrid(np.linspace(-11, 11, 67), np.linspace(-11, 11, 67)), -1).reshape(-1, 2)
    g = g[(np.linalg.norm(g, axis=1) > 4.5) & (np.linalg.norm(g, axis=1) < 11.0)]
    clear = g[_grad_norm(g) > 2 * 0.05 / k]
    inside = np.any((r.boxes[None, :, 0] <= clear[:, None, 0]) & (clear[:, None, 0] <= r.boxes[None, :, 2])
                    & (r.boxes[None, :, 1] <= clear[:, None, 1]) & (clear[:, None, 1] <= r.boxes[None, :, 3])
                    & (r.status[None] == 0), axis=1)
    assert inside.mean() > 0.9, inside.mean()


def test_gain_of_the_scenario_reaches_the_certificate():
    """control.gain flows into Theorem 4's problem and changes its certificate (the region it proves:
    test_gain_20_certifies_a_larger_region_than_gain_1); the worst V̇ itself grows with k near the goal,
    where an estimation error turns ∇V_i·∇V_i|_X̂ negative."""
    from analysis.certify.certify import _settings, human_error_bounds

    worst = {}
    for k in (1.0, 20.0):
        sc = load_scenario("paper-sim-consistent").with_overrides({"control.gain": k})
        st = _settings(sc, "robust", 0, np.zeros(2), human_error_bounds(sc), 4)
        assert st.gain == k
        # 600 boxes: with the corners' e_v (1.19 m/s) 200 boxes reach only the k = 20 counterexamples
        # of 0.03 while the 0.88 lies a few splits further
        r = verify_decrease(st, Resolution(cell=2.0, initial=4.0, max_boxes=600))
        worst[k] = max(c.W for c in r.counterexamples)
    assert worst[20.0] > worst[1.0] > 0


# --- honest domains -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tight_goal():
    """The issue's case: ‖d_i‖ = 3, d_s,robust = 2.844 (= d_s + 2ρ₁), ρ₁ = 0.372, e_x = 0.2."""
    s2 = (0.372 / 3.0) ** 2 / 2.0
    return load_scenario("paper-sim").with_overrides(
        {"robots.initial": [[0.0, 4.0]], "robots.offsets": [[0.0, 3.0]], "human.waypoints": [],
         "noise.sigma_x2": s2, "noise.sigma_y2": s2, "barrier.d_s_robust": 2.1 + 2 * 0.372})


def test_goal_inside_the_robust_zone_is_a_failed_check_with_its_numbers(tight_goal):
    checks = check_scenario(tight_goal, e_x=0.2)
    c = _by_name(checks, "goal clear of the human's robust zone")
    assert not c.passed and c.lhs == pytest.approx(3.0) and c.rhs == pytest.approx(2.844 + 0.372 + 0.2, abs=1e-3)
    # every other Theorem-4 check passes: only the new one sees it
    assert [k.name for k in checks if k.theorem4 and not k.passed] == [c.name]
    na = _by_name(checks, "another in its sensing zone")
    assert not na.applicable and na.passed and "not applicable" in na.line()


def test_law_undefined_cells_are_exactly_where_an_admissible_estimate_leaves_the_domain(tight_goal):
    """Reference: safety.barriers.domain_violations with the law's parameters at the estimates."""
    pl = tight_goal.robust_params()
    st = Setting(params_V=tight_goal.nominal_params(), params_law=pl, offset=(0.0, 3.0), human=(0.0, 0.0),
                 rho1=tight_goal.rho1, e_x=0.2)
    lo = np.stack(np.meshgrid(np.arange(-6, 6, 0.5), np.arange(-6, 6, 0.5)), -1).reshape(-1, 2)
    hi = lo + 0.5
    flag = law_undefined(st, lo, hi)
    rng = np.random.default_rng(3)

    def undefined_somewhere(l, h, n=12):
        corners = np.array([[l[0], l[1]], [l[0], h[1]], [h[0], l[1]], [h[0], h[1]]])
        x = np.vstack([np.clip(np.zeros(2), l, h), corners, l + rng.random((n, 2)) * (h - l)])  # nearest point, corners
        x = x[np.linalg.norm(x, axis=1) > 2.1]  # states only: V_i's own domain
        if not len(x):
            return False
        u = x / np.linalg.norm(x, axis=1)[:, None]
        e = np.ones((len(x), 1))  # full errors, estimates pulled together: the closest x̂_i − x̂_h
        for xi, ei, eh in zip(x, -st.rho1 * e * u, st.e_x * e * u):  # estimates pulled together
            if domain_violations((xi + ei)[None], eh, np.array([[0.0, 3.0]]), pl):
                return True
        return False

    for k in range(len(lo)):
        if np.linalg.norm(np.maximum(np.abs(lo[k]), np.abs(hi[k]))) <= 2.1:
            continue  # wholly inside the safety disc: not states
        assert flag[k] == undefined_somewhere(lo[k], hi[k]), (lo[k], flag[k])
    assert flag[np.all(lo <= [0, 3], 1) & np.all(hi >= [0, 3], 1)].all()  # the goal's own cell


def test_undefined_cells_count_against_rho(tight_goal):
    st = Setting(params_V=tight_goal.nominal_params(), params_law=tight_goal.robust_params(), offset=(0.0, 3.0),
                 human=(0.0, 0.0), rho1=tight_goal.rho1, e_x=0.2)
    r = verify_decrease(st, Resolution(cell=0.5, initial=2.0, max_boxes=3000))
    und = r.boxes[r.status == 3]
    assert len(und) and r.areas()["undefined"] > 0
    far = np.max(np.hypot(np.maximum(np.abs(und[:, 0] - 0), np.abs(und[:, 2] - 0)),
                          np.maximum(np.abs(und[:, 1] - 3), np.abs(und[:, 3] - 3))))
    assert r.rho_certified >= far
    # and no proved cell holds a state at which the law is undefined for some admissible error
    proved = r.boxes[r.status == 0]
    assert not law_undefined(st, proved[:, :2], proved[:, 2:]).any()


def test_the_measured_simulation_stopping_is_a_reason(tight_goal):
    """certify's own simulation of the issue's case leaves the law's domain; the verdict says so."""
    cert = certify(tight_goal.with_overrides({"duration": 10.0}), e_x=0.2,
                   resolution=Resolution(cell=2.0, initial=4.0, max_boxes=100), bar=False)
    assert cert["measured"]["completed"] is False
    stop = [r for r in cert["verdict"]["reasons"] if "own simulation stopped early" in r]
    assert len(stop) == 1 and "human collision" in stop[0]


# --- the paper as printed ----------------------------------------------------------------------------
def test_paper_sim_printed_lists_the_failing_checks_with_their_numbers():
    sc = load_scenario("paper-sim-printed")
    rho1 = 3 * math.sqrt(0.2)
    checks = check_scenario(sc, e_x=0.0)
    assert sc.robust_params().d_s == pytest.approx(2.1 + 2 * rho1)  # Assumption 3's own value
    goal = _by_name(checks, "every goal outside the human's safety disc")
    spacing = _by_name(checks, "goals pairwise farther")
    zone = _by_name(checks, "full avoidance zone")
    # Assumption 3's d_s,robust = d_s + 2ρ₁ = 2.1 + 6·sqrt(0.1 + 0.1) = 2.1 + 2.6833 = 4.7833
    ds_rob = 2.1 + 2 * rho1
    assert ds_rob == pytest.approx(4.7833, abs=1e-4)
    assert not goal.passed and goal.lhs == 3.0 and goal.rhs == pytest.approx(ds_rob, rel=1e-12)
    # neighbouring goals (0, 3) and (−3, 0) are 3·√2 = 4.243 m apart
    assert not spacing.passed and spacing.lhs == pytest.approx(3 * math.sqrt(2)) and spacing.rhs == pytest.approx(ds_rob, rel=1e-12)
    assert not zone.passed and zone.rhs == 3.0
    assert _by_name(checks, "robust safety distance covers").passed


def test_paper_sim_says_its_d_s_robust_is_a_choice_against_assumption_3():
    from analysis.certify.certify import parameter_choices

    notes = parameter_choices(load_scenario("paper-sim"), "robust")
    assert len(notes) == 1 and "2.5" in notes[0] and "violates Assumption 3" in notes[0] and "4.783" in notes[0]
    assert parameter_choices(load_scenario("paper-sim-printed"), "robust") == []
