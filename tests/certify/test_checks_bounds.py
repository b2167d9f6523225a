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


def test_sphere_bounds_and_identity(consistent):
    p = consistent.nominal_params()
    d = consistent.offsets
    sb = sphere_bounds(p, d[0], [0, 0], [d[j] for j in range(1, 4)], 1.342, 0.0, 0.0, radii=np.linspace(0.5, 3, 6))
    assert sb.lam > 0 and sb.rho2 == 0.5 and sb.rho_max == pytest.approx(1.342)
    # λ really bounds ‖∇V‖/V on the spheres examined (dense check on one sphere)
    assert all(r >= sb.lam - 1e-12 for r in sb.min_ratio)
    it = identity_test(p, d[0], [0, 0], [d[j] for j in range(1, 4)], np.random.default_rng(0), n=200)
    assert not it.holds[0] and it.median_rel[0] > 1e-3  # the connectivity term breaks (16)'s identity
