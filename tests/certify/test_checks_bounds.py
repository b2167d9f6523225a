"""Each check fails on a scenario built to violate it, with the right numbers; bounds."""

import copy
import math

import numpy as np
import pytest

from analysis.certify.bounds import identity_test, rho1_bound, sphere_bounds
from analysis.certify.checks import check_scenario
from analysis.scenario import Scenario, load_scenario


@pytest.fixture(scope="module")
def consistent():
    return load_scenario("paper-sim-consistent")


def _by_name(checks, fragment):
    found = [c for c in checks if fragment in c.name]
    assert found, fragment
    return found[0]


def test_consistent_variant_passes_every_check(consistent):
    assert all(c.passed for c in check_scenario(consistent)), [c.line() for c in check_scenario(consistent)]


def test_assumption_3_fails_with_its_numbers(consistent):
    c = _by_name(check_scenario(consistent.with_overrides({"barrier.d_s_robust": 3.0})), "robust safety distance")
    assert not c.passed and c.lhs == 3.0
    assert c.rhs == pytest.approx(2.1 + 2 * 3 * math.sqrt(0.2))
    assert "Assumption 3" in c.reference


def test_goal_inside_the_human_disc_fails(consistent):
    sc = consistent.with_overrides({"robots.offsets": [[0, 4.0], [-6, 0], [0, -6], [6, 0]]})
    checks = check_scenario(sc)
    c = _by_name(checks, "goal outside the human's safety disc")
    assert not c.passed and c.lhs == pytest.approx(4.0) and c.rhs == pytest.approx(2.1 + 2 * 3 * math.sqrt(0.2))
    assert not _by_name(checks, "barrier defined at the formation").passed


def test_full_avoidance_zone_must_contain_the_robust_distance(consistent):
    c = _by_name(check_scenario(consistent.with_overrides({"barrier.R_z": 4.0})), "full avoidance")
    # d_s,robust = d_s + 2ρ₁ = 2.1 + 2·3·sqrt(0.1 + 0.1) = 4.7833 (Assumption 3) must be ≤ R_z = 4
    assert not c.passed and c.rhs == 4.0 and c.lhs == pytest.approx(2.1 + 6 * math.sqrt(0.2), rel=1e-12)


def test_unloadable_violations_are_failed_checks_not_crashes(consistent):
    """d_s ≤ 2 r_a and a disconnected graph (refused by the loader) reach the checker as data."""
    data = copy.deepcopy(consistent.data)
    data["barrier"]["d_s"] = 1.9
    data["robots"]["initial"][3] = [25.0, 0.0]
    sc = Scenario(data, "built-in-test", consistent.human_path)
    checks = check_scenario(sc)
    c = _by_name(checks, "two footprints")
    assert not c.passed and (c.lhs, c.rhs) == (1.9, 2.0)
    comp = _by_name(checks, "connected")
    assert not comp.passed and comp.lhs == 2.0
    near = _by_name(checks, "another in its sensing zone")
    assert not near.passed and near.rhs == 12.0


def test_goal_beyond_the_robust_workspace_fails(consistent):
    sc = consistent.with_overrides({"human.waypoints": [{"position": [23.0, 0.0], "speed": 0.5}]})
    c = _by_name(check_scenario(sc), "goal inside the law's connectivity disc")
    assert not c.passed
    assert c.lhs == pytest.approx(np.hypot(29.0 - 0.1, 0.1)) and c.rhs == pytest.approx(29.0 - 3 * math.sqrt(0.2))


def test_rho1_probability_by_sampling():
    b = rho1_bound(0.1, 0.1)
    assert b.rho1 == pytest.approx(3 * math.sqrt(0.2))
    assert b.p_disc == pytest.approx(1 - math.exp(-9.0), abs=1e-9)
    rng = np.random.default_rng(7)
    e = rng.normal(0.0, math.sqrt(0.1), (400_000, 2))
    inside = np.mean(np.linalg.norm(e, axis=1) <= b.rho1)
    assert abs(inside - b.p_disc) < 4 * math.sqrt(b.p_disc * (1 - b.p_disc) / len(e)) + 1e-5
    box = np.mean(np.all(np.abs(e) <= 3 * math.sqrt(0.1), axis=1))
    assert abs(box - b.p_box) < 5e-4


RADII = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0])


@pytest.fixture(scope="module")
def sphere_reference(consistent):
    """min V_i and min ‖∇V_i‖/V_i over each sphere ‖x − x_id‖ = ρ by the paper transcription
    (tests/paper_reference.py): 120 angles, then a bounded scalar search around the best three
    local minima."""
    from scipy.optimize import minimize_scalar

    import paper_reference as ref

    p, d = consistent.nominal_params(), consistent.offsets
    others = [d[j] for j in range(1, 4)]
    args = ([0.0, 0.0], d[0], others, p.R, p.x0, p.d_s, p.R_z, p.R_s, p.delta, p.d_s_h)

    def point(rho, th):
        return d[0] + rho * np.array([math.cos(th), math.sin(th)])

    def V(rho, th):
        return float(ref.V_i(point(rho, th), *args))

    def ratio(rho, th):
        g = ref.grad_V_i(point(rho, th), *args)
        return math.hypot(float(g[0]), float(g[1])) / V(rho, th)

    def sphere_min(f, rho, n=120):
        th = np.linspace(0, 2 * math.pi, n, endpoint=False)
        vals = np.array([f(rho, t) for t in th])
        # every local minimum of the samples (circularly), the best three refined: two basins
        # of nearly equal depth exist on some spheres
        local = np.flatnonzero((vals <= np.roll(vals, 1)) & (vals <= np.roll(vals, -1)))
        best = float(vals.min())
        for k in local[np.argsort(vals[local])][:3]:
            h = 2 * math.pi / n
            res = minimize_scalar(lambda t: f(rho, t), bounds=(th[k] - h, th[k] + h), method="bounded",
                                  options={"xatol": 1e-9})
            best = min(best, float(res.fun))
        return best

    return [sphere_min(V, r) for r in RADII], [sphere_min(ratio, r) for r in RADII]


def test_sphere_bounds_lambda_and_rho2_against_the_paper_transcription(consistent, sphere_reference):
    """(30)–(32) on paper-sim-consistent's robot 0 (human at 0, the others at their goals):
    λ = min over the spheres of min ‖∇V‖/V, ρ₂ = the smallest radius from which min V ≥ e_v/λ on
    every larger sphere, ρ_max = max(ρ₁ + e_x, ρ₂), each recomputed from the reference."""
    p, d = consistent.nominal_params(), consistent.offsets
    ref_V, ref_ratio = sphere_reference
    lam = min(ref_ratio)
    assert np.all(np.diff(ref_V) > 0)   # min V grows with the radius here: ρ₂ is where it crosses e_v/λ
    rho1 = 3 * math.sqrt(0.2)
    level = 0.5 * (ref_V[2] + ref_V[3])  # between the spheres 1.5 and 2.0
    for e_x, rho_max in ((0.0, 2.0), (1.5, rho1 + 1.5)):
        sb = sphere_bounds(p, d[0], [0, 0], [d[j] for j in range(1, 4)], rho1, e_x, lam * level, radii=RADII)
        assert sb.min_V == pytest.approx(ref_V, rel=1e-6)
        assert sb.min_ratio == pytest.approx(ref_ratio, rel=1e-6)
        assert sb.lam == pytest.approx(lam, rel=1e-6)
        assert sb.rho2 == 2.0
        assert sb.rho_max == pytest.approx(rho_max, rel=1e-12)


def test_sphere_bounds_say_when_30_has_no_solution(consistent, sphere_reference):
    """V_i < 1 everywhere (14), so e_v ≥ λ puts e_v/λ ≥ 1 above every min V: (30) has no solution,
    ρ₂ and ρ_max are undefined (the README's case on the presets)."""
    p, d = consistent.nominal_params(), consistent.offsets
    lam = min(sphere_reference[1])
    sb = sphere_bounds(p, d[0], [0, 0], [d[j] for j in range(1, 4)], 1.342, 0.0, 1.01 * lam, radii=RADII)
    assert sb.rho2 is None and sb.rho_max is None
    assert any("(30) has no solution" in n for n in sb.notes)
    # just below the largest sphere's min V, (30) is solved on that sphere alone
    sb = sphere_bounds(p, d[0], [0, 0], [d[j] for j in range(1, 4)], 1.342, 0.0,
                       0.999 * lam * sphere_reference[0][-1], radii=RADII)
    assert sb.rho2 == 3.0 and sb.rho_max == 3.0


def test_identity_fails_for_the_connectivity_term(consistent):
    p = consistent.nominal_params()
    d = consistent.offsets
    it = identity_test(p, d[0], [0, 0], [d[j] for j in range(1, 4)], np.random.default_rng(0), n=200)
    assert not it.holds[0] and it.median_rel[0] > 1e-3  # the connectivity term breaks (16)'s identity
