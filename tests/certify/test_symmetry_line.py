"""The mirror line behind the sign-change certificate: found only where x0, the goal, the human and
every neighbour are exactly collinear (one ulp off is no line), and a sign change is claimed only where
the transcription's gradient along the line really changes sign (tests/paper_reference.py)."""

import math

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from analysis.certify.critical import (SIGN_CHANGE, _Field, _sign_change_point, find_critical_points,
                                       symmetry_line)
from safety.params import BarrierParams

P = BarrierParams(R=29.0, x0=(0.0, 0.0), d_s=2.1)
RIDGE = 4.452508377875146  # the lone robot's ridge saddle behind the human (test_critical_exhaustive)


def test_line_only_when_exactly_collinear():
    assert symmetry_line(P, (0.0, 0.0), (0.0, 3.0), np.zeros((0, 2)), offset=True) is not None
    # human, goal and workspace centre on a slanted line, a neighbour on it too
    q = BarrierParams(R=29.0, x0=(1.0, 2.0), d_s=2.1)
    assert symmetry_line(q, (3.0, 4.0), (2.0, 2.0), np.array([[-1.0, 0.0]]), offset=True) is not None
    # one ulp off the line, or a neighbour off it: no mirror line
    assert symmetry_line(q, (3.0, 4.0), (2.0, math.nextafter(2.0, 3.0)), np.zeros((0, 2)), offset=True) is None
    assert symmetry_line(P, (0.0, 0.0), (0.0, 3.0), np.array([[3.0, 0.0]]), offset=True) is None
    # decided exactly: (1/3, 1) in floats is not on the line through (0, 0) and (1, 3), although the
    # cross product computed in floats says it is
    third = 1.0 / 3.0
    assert 1.0 * 1.0 - 3.0 * third == 0.0
    assert symmetry_line(P, (1.0, 3.0), (third, 1.0), np.zeros((0, 2))) is None
    assert symmetry_line(P, (1.0, 3.0), (0.5, 1.5), np.zeros((0, 2))) is not None

def _dVds(y: float) -> float:
    def V(u):
        return ref.V_i((0.0, u), (0.0, 0.0), (0.0, 3.0), [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    return float(mp.diff(V, mp.mpf(y)))


def test_sign_change_holds_the_reference_zero_and_only_there():
    fld = _Field(P, (0.0, 3.0), (0.0, 0.0), np.zeros((0, 2)))
    line = symmetry_line(P, (0.0, 0.0), (0.0, 3.0), np.zeros((0, 2)), offset=True)
    y = float(mp.findroot(_dVds, (RIDGE - 1e-3, RIDGE + 1e-3), solver="bisect", tol=1e-25))
    cp = _sign_change_point(fld, 0, "V", np.array([0.0, RIDGE]), line, 0.25)
    assert cp is not None and cp.certificate == SIGN_CHANGE and cp.type == "undetermined"
    assert cp.human == [0.0, 0.0] and cp.distance_to_human == pytest.approx(y) and cp.distance_to_goal == \
        pytest.approx(abs(y - 3.0))  # the goal (0, 3), on the line too
    lo, hi = np.asarray(cp.enclosure[:2]), np.asarray(cp.enclosure[2:])
    assert lo[0] <= 0.0 <= hi[0] and lo[1] <= y <= hi[1] and hi[1] - lo[1] < 1e-9
    # along the line dV/ds falls through zero there (the transcription): not a minimum
    assert _dVds(y - 1e-6) > 0 > _dVds(y + 1e-6) and "not a minimum" in cp.note
    # 1 mm away dV/ds has one sign on every segment the certificate tries: nothing is claimed
    assert _sign_change_point(fld, 0, "V", np.array([0.0, RIDGE + 1e-3]), line, 0.25) is None
    # off the line: not its business
    assert _sign_change_point(fld, 0, "V", np.array([1e-3, RIDGE]), line, 0.25) is None


def test_no_sign_change_certificate_without_the_symmetry():
    """A neighbour off the human–goal line breaks the mirror: every point listed is Krawczyk's."""
    cs = find_critical_points(P, 0, np.array([0.0, 3.0]), np.zeros(2), np.array([[8.0, -8.0]]))
    assert cs.symmetry_line is None and cs.summary()["certified_exist_only"] == 0
    assert all(p.certificate != SIGN_CHANGE for p in cs.points)
    # with the lone robot the same search finds its ridge saddle by the sign change
    cs = find_critical_points(P, 0, np.array([0.0, 3.0]), np.zeros(2), np.zeros((0, 2)))
    assert [p.centre[1] for p in cs.points if p.certificate == SIGN_CHANGE] == [pytest.approx(RIDGE, abs=1e-9)]


def test_cover_drops_only_the_boxes_inside_a_certified_zeros_uniqueness_box():
    """The saddle at y = −2.909 sits on an edge of the exhaustive pass's 1/256 m grid (x = 0), where no box
    of the grid passes the Krawczyk test: once it is certified on a box centred on it, the boxes on both
    sides are resolved (the parts inside its uniqueness box hold no zero but it, the rest is searched
    again and excluded), and so is a box that reaches 1/8 m away; a point whose enclosure is not inside
    the uniqueness box resolves nothing."""
    from analysis.certify.critical import Exhaustion, _add_newton_points

    fld = _Field(P, (0.0, 3.0), (0.0, 0.0), np.zeros((0, 2)))
    pts: list = []
    assert _add_newton_points(fld, 0, "V", pts, [np.array([1e-7, -2.909])]) == []
    [p] = pts
    y = p.centre[1]
    s = 1 / 256
    b = np.array([[0.0, y - s / 2, s, y + s / 2], [-s, y - s / 2, 0.0, y + s / 2], [0.0, y, 1 / 8, y + s]])
    ex = Exhaustion([], b, 0, False, fld.goal, fld.human, 0.25, 1.0, np.zeros(3, bool))
    ex.cover(fld, pts)
    assert ex.covered >= 2 and len(ex.unresolved) == 0 and ex.evaluated > 0 and not ex.unique
    assert 0 < ex.covered_area < 2 * s * s
    far = Exhaustion([], b, 0, False, fld.goal, fld.human, 0.25, 1.0, np.zeros(3, bool))
    moved = type(p)(**{**p.to_dict(), "enclosure": [1.0, 1.0, 1.0 + 1e-12, 1.0 + 1e-12]})
    far.cover(fld, [moved])
    assert far.covered == 0 and len(far.unresolved) == 3


def test_the_line_roots_and_the_sign_change_move_with_the_geometry():
    """The same field moved by (1, −2) and turned a quarter (the goal 3 m from the human along x
    instead of y): the gradient's roots on the mirror line move and turn with it, and so does the
    ridge's sign change, its distance to the human unchanged."""
    from analysis.certify.critical import _line_roots

    def roots(x0, human, offset):
        p = BarrierParams(R=29.0, x0=x0, d_s=2.1)
        fld = _Field(p, offset, human, np.zeros((0, 2)))
        line = symmetry_line(p, human, offset, np.zeros((0, 2)), offset=True)
        return fld, line, np.array(sorted(map(tuple, _line_roots(fld, line, 0.25))))

    _, _, base = roots((0.0, 0.0), (0.0, 0.0), (0.0, 3.0))
    assert len(base) >= 2 and np.abs(base[:, 0]).max() < 1e-12  # on the y axis, the ridge among them
    assert np.min(np.abs(base[:, 1] - RIDGE)) < 1e-9
    fld, line, moved = roots((1.0, -2.0), (1.0, -2.0), (0.0, 3.0))
    np.testing.assert_allclose(moved, base + [1.0, -2.0], atol=1e-9)
    _, _, turned = roots((0.0, 0.0), (0.0, 0.0), (3.0, 0.0))
    np.testing.assert_allclose(turned, np.array(sorted((y, x) for x, y in base)), atol=1e-9)
    cp = _sign_change_point(fld, 0, "V", np.array([1.0, RIDGE - 2.0]), line, 0.25)
    assert cp is not None and cp.human == [1.0, -2.0]
    lo, hi = np.asarray(cp.enclosure[:2]), np.asarray(cp.enclosure[2:])
    assert lo[0] <= 1.0 <= hi[0] and lo[1] - 1e-9 <= RIDGE - 2.0 <= hi[1] + 1e-9
    assert cp.distance_to_human == pytest.approx(RIDGE, abs=1e-8)
    assert cp.distance_to_goal == pytest.approx(RIDGE - 3.0, abs=1e-8)


def test_the_search_on_a_mirror_line_reports_the_line_and_the_ridges_sign_change_for_its_robot():
    cs = find_critical_points(P, 7, np.array([0.0, 3.0]), np.zeros(2), np.zeros((0, 2)))
    assert sorted(cs.symmetry_line) == [[0.0, 0.0], [0.0, 3.0]]  # x0 and the human at the origin, the goal
    ridge = [p for p in cs.points if p.certificate == SIGN_CHANGE]
    assert len(ridge) == 1 and ridge[0].robot == 7 and ridge[0].field == "V"
    assert ridge[0].centre[1] == pytest.approx(RIDGE, abs=1e-8) and abs(ridge[0].centre[0]) < 1e-12
    assert cs.summary()["certified_exist_only"] == 1
