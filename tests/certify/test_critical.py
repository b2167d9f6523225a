"""Certified critical points: the lone robot's deadlock beyond its goal, checked against
safety.barriers' own gradient (a gradient flow from 5 m ends in the certified enclosure, the
gradient vanishes there and a finite-difference Hessian has the certified type)."""

import numpy as np
import pytest
from scipy.optimize import root

from analysis.certify.certify import certify
from analysis.certify.critical import find_critical_points
from analysis.certify.verify import Resolution
from analysis.scenario import load_scenario
from safety.barriers import value_and_gradient

GOAL_OFFSET = np.array([0.0, 3.0])


@pytest.fixture(scope="module")
def lone():
    """One robot, goal (0, 3) from a static human at the origin, Section V-A's parameters."""
    return load_scenario("paper-sim").with_overrides(
        {"robots.initial": [[0.0, 5.0]], "robots.offsets": [GOAL_OFFSET.tolist()], "human.waypoints": []})


@pytest.fixture(scope="module")
def lone_cert(lone):
    return certify(lone, resolution=Resolution(cell=0.5, initial=2.0, max_boxes=4000), bar=False, measure=False)


def _grad(x, params):
    return value_and_gradient(np.atleast_2d(x), np.zeros(2), GOAL_OFFSET[None], params)[1][0]


def _fd_hessian(x, params, h=1e-6):
    cols = [(_grad(x + h * e, params) - _grad(x - h * e, params)) / (2 * h) for e in np.eye(2)]
    return np.column_stack(cols)


def test_lone_robot_has_a_certified_spurious_minimum_beyond_its_goal(lone, lone_cert):
    minima = [c for c in lone_cert["critical_points"] if c["type"] == "minimum"]
    fields = {c["field"] for c in minima}
    assert fields == {"V", "law"}
    for c in minima:
        x = np.asarray(c["centre"])
        # near 6 m from the human, on the far side of the goal (3 m beyond it, on the goal ray)
        assert c["distance_to_human"] == pytest.approx(6.0, abs=0.01)
        assert c["distance_to_goal"] == pytest.approx(3.0, abs=0.02)
        assert np.dot(x - GOAL_OFFSET, GOAL_OFFSET) > 0 and abs(x[0]) < 0.2
        lo, hi = np.asarray(c["enclosure"][:2]), np.asarray(c["enclosure"][2:])
        assert np.all(hi - lo < 1e-6) and np.all(lo <= x) and np.all(x <= hi)
        params = lone.nominal_params() if c["field"] == "V" else lone.robust_params()
        # the independent reference: safety.barriers' gradient vanishes in the enclosure ...
        ref = root(lambda p: _grad(p, params), x, tol=1e-14).x
        assert np.all(lo - 1e-9 <= ref) and np.all(ref <= hi + 1e-9)
        # ... and its finite-difference Hessian is positive definite there (a minimum)
        assert np.all(np.linalg.eigvalsh(0.5 * (_fd_hessian(ref, params) + _fd_hessian(ref, params).T)) > 0)
    # the verdict names the deadlock in words
    assert any("robot 0 can stop 6 m from the human, 3 m from its goal" in r for r in lone_cert["verdict"]["reasons"])


def test_gradient_flow_from_5_m_stops_in_the_certified_enclosure(lone, lone_cert):
    """u = −∇V_i (15) with the human at rest, integrated with safety.barriers: the robot started
    5 m from the human on the goal ray comes to rest at the certified minimum, not at its goal."""
    params = lone.nominal_params()
    c = next(c for c in lone_cert["critical_points"] if c["type"] == "minimum" and c["field"] == "V")
    x = np.array([0.0, 5.0])
    path = [x]
    for _ in range(4000):  # 2000 s of (15); the slow direction (eigenvalue ~1e-4) is still closing in
        x = x - 0.5 * _grad(x, params)
        path.append(x)
    assert np.linalg.norm(_grad(x, params)) < 1e-5  # at rest
    assert np.linalg.norm(x) == pytest.approx(c["distance_to_human"], abs=1e-3)
    assert np.linalg.norm(x - GOAL_OFFSET) == pytest.approx(c["distance_to_goal"], abs=0.01)
    gap = [np.linalg.norm(p - np.asarray(c["centre"])) for p in path[2000::500]]
    assert all(b < a for a, b in zip(gap, gap[1:]))  # still moving towards the certified minimum


def test_saddles_between_the_goal_and_the_deadlock(lone_cert):
    """Between the goal and the deadlock lies the crest of the human's term (‖x − x_h‖ ≈ 4.45 m):
    a ridge of nearly critical points, listed with their floating-point type and why no box
    certifies them (the Hessian's small eigenvalue is ~1e-12)."""
    crest = [c for c in lone_cert["critical_candidates"] if c["field"] == "V"]
    assert crest, lone_cert["critical_candidates"]
    for c in crest:
        assert 1.0 < c["distance_to_goal"] < 3.0 and c["distance_to_human"] == pytest.approx(4.45, abs=0.05)
        assert c["centre"][1] > GOAL_OFFSET[1]  # between the goal and the deadlock on the far side
        assert min(abs(e) for e in c["eigenvalues_float"]) < 1e-9 and "nearly singular" in c["why_uncertified"]
    assert any(c["type_float"] == "saddle" for c in crest)


def test_certified_types_agree_with_finite_differences_on_the_consistent_formation():
    sc = load_scenario("paper-sim-consistent")
    d = sc.offsets
    cs = find_critical_points(sc.nominal_params(), 0, d[0], (0.0, 0.0), d[1:], field_name="V")
    assert len(cs.points) >= 5 and {"minimum", "saddle"} <= {p.type for p in cs.points}
    Y = np.vstack([np.zeros((1, 2)) + d[j] for j in range(1, 4)])

    def grad(x):
        pos = np.vstack([x, Y])
        off = np.vstack([d[0], d[1:]])
        return value_and_gradient(pos, np.zeros(2), off, sc.nominal_params())[1][0]

    for p in cs.points:
        x = np.asarray(p.centre)
        assert np.linalg.norm(grad(x)) < 1e-8
        Hf = np.column_stack([(grad(x + 1e-6 * e) - grad(x - 1e-6 * e)) / 2e-6 for e in np.eye(2)])
        ev = np.linalg.eigvalsh(0.5 * (Hf + Hf.T))
        expect = {"minimum": ev.min() > 0, "maximum": ev.max() < 0, "saddle": ev.min() < 0 < ev.max()}
        assert expect[p.type], (p, ev)


def test_a_point_outside_the_domain_is_outside_and_a_box_whose_gradient_keeps_a_sign_holds_no_zero(lone):
    """The two cheap exclusions of the critical-point search, on numbers worked out here: a point beyond
    R from x0 or within a safety disc is outside V_i's domain (as its degenerate box is), one in between
    is not; an enclosure of g with a component wholly on one side of 0 holds no zero of g."""
    from analysis.certify import intervals as I
    from analysis.certify.critical import _excludes_zero, _Field

    p = lone.nominal_params()
    neighbour = np.array([6.0, 0.0])
    fld = _Field(p, GOAL_OFFSET, np.zeros(2), [neighbour])
    x0, R = np.asarray(p.x0, float), p.R
    pts = np.array([[0.0, 10.0],                        # inside: 10 m from the human, far from the neighbour
                    x0 + [R + 0.01, 0.0],               # just beyond the workspace's edge
                    x0 + [0.0, -(R - 0.01)],            # just inside it
                    [0.5 * p.d_s_h, 0.0],               # inside the human's safety disc
                    neighbour + [0.0, 0.9 * p.d_s],     # inside the neighbour's
                    neighbour + [0.0, 1.1 * p.d_s]])    # just outside the neighbour's
    assert fld.outside_points(pts).tolist() == [False, True, False, True, True, False]
    assert np.array_equal(fld.outside_points(pts), fld.outside(pts, pts))
    g = I.Interval.of(np.array([[0.5, -1.0, -1.0, -1.0], [-1.0, -1.0, -2.0, 1e-300]]),
                      np.array([[2.0, 1.0, 1.0, 1.0], [1.0, -0.5, -1e-300, 3.0]]))
    assert _excludes_zero(g).tolist() == [True, True, True, True]
    assert not _excludes_zero(I.Interval.of(np.array([[-1.0], [0.0]]), np.array([[1.0], [2.0]])))[0]

