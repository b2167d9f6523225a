"""Decision points of the critical-point search (analysis/certify/critical.py) on cases worked out by hand
or checked against the transcription (tests/paper_reference.py): Krawczyk's strict inclusion at the edge
of a box, the tightening of a certified enclosure, the sign-change certificate's tolerance to the line
and its orientation, the starts on the bump's slope, and what `find_critical_points` hands on (its
starts, the mirror line through the goal x_h + d_i, the exhaustive pass's smallest side and budget, the
early stop of Newton from the pass's boxes)."""

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from analysis.certify import critical as C
from analysis.certify import intervals as I
from analysis.certify.krawczyk import krawczyk_bounds
from safety.params import BarrierParams

P = BarrierParams(R=29.0, x0=(0.0, 0.0), d_s=2.1)  # Section V-A's numbers, W_c centred on the human
OFFSET = (0.0, 3.0)
RIDGE = 4.452508377875146  # the lone robot's ridge saddle behind the human (test_critical_exhaustive)


def _dVdy(y: float, offset=OFFSET) -> float:
    """∂V_i/∂y of the lone robot on the y axis, in the transcription."""
    def V(u):
        return ref.V_i((0.0, u), (0.0, 0.0), offset, [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    return float(mp.diff(V, mp.mpf(y)))


def _axis_zero(near: float) -> float:
    return float(mp.findroot(_dVdy, (near - 1e-3, near + 1e-3), solver="bisect", tol=1e-20))


@pytest.fixture(scope="module")
def lone():
    return C._Field(P, OFFSET, (0.0, 0.0), np.zeros((0, 2)))


# --- Krawczyk's test at the edge of the box -------------------------------------------------------------

class _PointGradient:
    """A field whose g at the box centre is the point (2, 0) (the operator reads only g(c))."""

    def gradient(self, lo, hi):
        g = np.array([[2.0], [0.0]])
        return I.Interval(g, g.copy(), np.zeros(g.shape, bool))


H2 = np.array([[2.0], [0.0], [0.0], [2.0]])  # H = 2I over X (column-major), a point: mid(H)⁻¹ = I/2


def _touching(which: str) -> float:
    """The half-width w of X = [−w, w] × [−1, 1] at which K(X)'s lower (``"lo"``) or upper (``"hi"``) x-bound
    is exactly −w.  By hand: c = 0, Y = I/2, g(c) = (2, 0), I − Y H = 0, so K(X) = (−1, 0) for every w;
    the outward rounding of each operation widens it by a few ulps, so the w sought is a few ulps from 1
    (found by iterating w ← −bound, which is constant in w up to those ulps)."""
    w = 1.0
    for _ in range(20):
        klo, khi = krawczyk_bounds(np.array([[-w, -1.0]]), np.array([[w, 1.0]]), np.zeros((1, 2)),
                                   np.array([[2.0], [0.0]]), np.array([[2.0], [0.0]]), H2, H2,
                                   np.array([[0.5], [0.0], [0.0], [0.5]]))
        nw = -float((klo if which == "lo" else khi)[0, 0])
        if nw == w:
            assert abs(w - 1.0) < 1e-14 and khi[0, 1] < 1.0 and klo[0, 1] > -1.0
            return w
        w = nw
    raise AssertionError("no fixed point")


@pytest.mark.parametrize("operator", [C._krawczyk_operator, C._krawczyk_operator_numpy])
def test_krawczyk_needs_k_of_x_strictly_inside_x_and_wholly_outside_it(operator):
    """K(X) ⊂ int X proves a unique zero; K(X) on X's boundary (inside the closed box) proves neither
    uniqueness nor that X holds no zero, and neither does K(X) ∩ X = one boundary point."""
    H = I.Interval(H2, H2.copy(), np.zeros(H2.shape, bool))
    det = np.array([4.0])

    def run(w):
        return operator(_PointGradient(), np.array([[-w, -1.0]]), np.array([[w, 1.0]]), H, H2, det)

    w = _touching("lo")  # K(X) ⊂ X with its lower x-bound on X's edge x = −w
    klo, khi, inside, misses = run(w)
    assert klo[0, 0] == -w and not inside[0] and not misses[0]
    assert run(np.nextafter(w, 2.0))[2][0]  # one ulp wider, K(X) ⊂ int X: unique

    w = _touching("hi")  # K(X) left of X but for its upper x-bound, on X's edge x = −w
    klo, khi, inside, misses = run(w)
    assert klo[0, 0] == khi[0, 0] == -w and not inside[0] and not misses[0]
    assert run(np.nextafter(w, 0.0))[3][0]  # one ulp narrower, K(X) ∩ X = ∅: no zero


# --- the tightening of a certified enclosure --------------------------------------------------------------

def test_a_certified_zero_is_tightened_from_a_loose_box_to_nanometres(lone):
    """The saddle behind the human (on the axis, ∂V/∂y = 0 in the transcription near y = −2.909, its Hessian's
    diagonal of opposite signs there): certified on a box 0.2 mm wide, its enclosure is tightened by
    X ← X ∩ K(X) to under a nanometre and still holds it."""
    y = _axis_zero(-2.909)

    def V(u, w):
        return ref.V_i((u, w), (0.0, 0.0), OFFSET, [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    at = (mp.mpf(0), mp.mpf(y))
    assert float(mp.diff(V, at, (2, 0))) * float(mp.diff(V, at, (0, 2))) < 0  # on the mirror axis: the eigenvalues
    lo, hi = np.array([[-1e-4, y - 1e-4]]), np.array([[1e-4, y + 1e-4]])
    assert C._krawczyk(lone, lo, hi)[1][0]  # the loose box passes Krawczyk's test
    [cp] = C._certify_points(lone, 0, "V", lo, hi)
    e = cp.enclosure
    assert e[0] <= 0.0 <= e[2] and e[1] <= y <= e[3]
    assert max(e[2] - e[0], e[3] - e[1]) < 1e-9
    assert cp.type == "saddle"


# --- the sign-change certificate ------------------------------------------------------------------------

def test_sign_change_accepts_a_candidate_within_a_micrometre_of_the_line(lone):
    """`_sign_change_point` takes a candidate within 1e-6 m of the mirror line (Newton's point, off it by
    rounding) and certifies the zero at its projection: 0.5 µm across the y axis the ridge is still found."""
    line = C.symmetry_line(P, (0.0, 0.0), OFFSET, np.zeros((0, 2)), offset=True)
    on = C._sign_change_point(lone, 0, "V", np.array([0.0, RIDGE]), line, 0.25)
    off = C._sign_change_point(lone, 0, "V", np.array([5e-7, RIDGE]), line, 0.25)
    assert on is not None and off is not None and off.certificate == C.SIGN_CHANGE
    assert off.enclosure[0] <= 0.0 <= off.enclosure[2] and off.enclosure[1] <= RIDGE + 1e-9
    assert RIDGE - 1e-9 <= off.enclosure[3]
    assert C._sign_change_point(lone, 0, "V", np.array([2e-6, RIDGE]), line, 0.25) is None  # beyond 1e-6 m


def test_sign_change_on_a_mirror_line_along_x():
    """The lone robot turned a quarter (goal (3, 0)): the mirror line is the x axis, the gradient's
    component along it is ∂V/∂x, and the ridge behind the human at (4.4525, 0) is certified there
    (its component across, ∂V/∂y, is 0 on the line and tells nothing)."""
    fld = C._Field(P, (3.0, 0.0), (0.0, 0.0), np.zeros((0, 2)))
    line = C.symmetry_line(P, (0.0, 0.0), (3.0, 0.0), np.zeros((0, 2)), offset=True)
    cp = C._sign_change_point(fld, 0, "V", np.array([RIDGE, 0.0]), line, 0.25)
    assert cp is not None and cp.certificate == C.SIGN_CHANGE
    assert cp.enclosure[0] - 1e-9 <= RIDGE <= cp.enclosure[2] + 1e-9 and cp.enclosure[1] <= 0.0 <= cp.enclosure[3]
    assert "not a minimum" in cp.note


def test_sign_change_at_a_minimum_along_the_line_says_not_a_maximum(lone):
    """At the lone robot's deadlock beyond the goal (∂V/∂y rising through 0 near y = 5.998 in the
    transcription) V_i along the line has a strict minimum: the note says it is not a maximum."""
    y = _axis_zero(5.998)
    assert _dVdy(y - 1e-6) < 0 < _dVdy(y + 1e-6)
    line = C.symmetry_line(P, (0.0, 0.0), OFFSET, np.zeros((0, 2)), offset=True)
    cp = C._sign_change_point(lone, 0, "V", np.array([0.0, y]), line, 0.25)
    assert cp is not None and cp.enclosure[1] <= y <= cp.enclosure[3]
    assert cp.note.endswith("; the only zero on the segment, and V_i along the line has a strict minimum there: "
                            "not a maximum")


# --- the starts on the bump's slope -----------------------------------------------------------------------

def test_band_starts_lie_on_the_bumps_slope_down_to_a_millimetre_below_R_s():
    """48 starts on each of 10 circles around the human and around each neighbour, every one strictly
    between R_z = 3 m and R_s = 6 m from its centre, the closest to R_s within 2 mm of it (the lone robot's
    deadlock sits 2 mm inside R_s, in a narrow radial basin).  By hand: five radii evenly between R_z and
    R_s (3.5 … 5.5 m) and R_s − 0.5, 0.1, 0.02, 0.004, 0.001 m (5.5 m twice: nine distinct circles)."""
    fld = C._Field(P, OFFSET, (0.0, 0.0), np.array([[20.0, 0.0]]))  # 20 m apart: each start has one centre
    s = C._band_starts(fld)
    for c in (np.zeros(2), np.array([20.0, 0.0])):
        d = np.linalg.norm(s - c, axis=1)
        mine = d < P.R_s + 1.0
        assert mine.sum() == 480
        assert np.all((P.R_z < d[mine]) & (d[mine] < P.R_s))
        assert np.unique(np.round(d[mine], 9)).tolist() == [3.5, 4.0, 4.5, 5.0, 5.5, 5.9, 5.98, 5.996, 5.999]
        assert P.R_s - d[mine].max() <= 0.002


# --- what find_critical_points hands on -------------------------------------------------------------------

def test_every_start_given_is_tried_and_one_outside_the_domain_is_not():
    base = C.find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), np.zeros((0, 2)))
    more = C.find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), np.zeros((0, 2)),
                                  starts=[[0.0, 10.0], [7.0, -7.0], [0.0, 0.5]])  # the last in the human's disc
    assert more.evaluated == base.evaluated + 2


def test_the_mirror_line_goes_through_the_goal_human_plus_offset():
    """The lone robot moved by (1, −2) (x0 and the human at (1, −2), goal (1, 1)): the mirror line is
    x = 1, through the human and the goal x_h + d_i, and the ridge's sign change is on it at 4.4525 m
    behind the human (y = 2.4525)."""
    p = BarrierParams(R=29.0, x0=(1.0, -2.0), d_s=2.1)
    cs = C.find_critical_points(p, 0, np.array(OFFSET), np.array([1.0, -2.0]), np.zeros((0, 2)))
    assert sorted(cs.symmetry_line) == [[1.0, -2.0], [1.0, 1.0]]
    [ridge] = [q for q in cs.points if q.certificate == C.SIGN_CHANGE]
    assert ridge.centre[0] == pytest.approx(1.0, abs=1e-12) and ridge.centre[1] == pytest.approx(RIDGE - 2.0, abs=1e-8)


@pytest.fixture(scope="module")
def cells():
    from analysis.certify.verify import Resolution, Setting, verify_decrease

    st = Setting(params_V=P, params_law=P, offset=OFFSET, human=(0.0, 0.0))
    r = verify_decrease(st, Resolution(), np.random.default_rng(0))
    out = r.boxes[r.status != 0]
    assert np.all(out[:, 2:] - out[:, :2] == 0.25)  # the decrease verifier's cells, 1/4 m
    return out


def test_the_exhaustive_pass_splits_down_to_min_side_within_its_budget(cells):
    """With a budget it does not use up, the pass leaves each unresolved box off the domain's edge at the
    first side at or below ``min_side`` (cells of 1/4 m quartered three times: 1/32 m for min_side = 1/32),
    the edge band at its 1/4 m; with a budget of 100 boxes it stops with the budget exhausted."""
    cs = C.find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), np.zeros((0, 2)), cells=cells,
                                min_side=1 / 32, budget=10 ** 6)
    ex = cs.exhaustion
    side = (ex.unresolved[:, 2:] - ex.unresolved[:, :2]).max(1)
    assert not ex.budget_exhausted and ex.evaluated > len(cells)
    assert ex.on_edge.any() and (~ex.on_edge).any()
    assert np.all(side[~ex.on_edge] == 1 / 32) and np.all(side[ex.on_edge] == 0.25)
    assert cs.summary()["complete"] is False
    short = C.find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), np.zeros((0, 2)), cells=cells,
                                   min_side=1 / 32, budget=100)
    assert short.exhaustion.budget_exhausted and short.summary()["budget_exhausted"]


def test_newtons_stall_rule_from_the_passs_boxes_is_the_one_given():
    """Without a mirror line (a neighbour at (8, −8)), the zeros the exhaustive pass leaves in its boxes are
    certified by Newton from their centres.  A stall rule that stops every start after one step certifies
    fewer of them than the default, and every zero it then misses stays inside a box left unresolved."""
    from analysis.certify.verify import Resolution, Setting, verify_decrease

    Y = np.array([[8.0, -8.0]])
    st = Setting(params_V=P, params_law=P, offset=OFFSET, human=(0.0, 0.0), neighbours=((8.0, -8.0),))
    r = verify_decrease(st, Resolution(), np.random.default_rng(0))
    cells = r.boxes[r.status != 0]
    full = C.find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), Y, cells=cells)
    cut = C.find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), Y, cells=cells, newton_stall=(1, 1, 0.0))
    assert full.symmetry_line is None and len(full.points) >= 4
    assert len(cut.points) < len(full.points)
    b = cut.exhaustion.unresolved
    for q in full.points:
        x = np.asarray(q.centre)
        found = [c for c in cut.points if np.all(np.asarray(c.enclosure[:2]) <= x) and np.all(x <= c.enclosure[2:])]
        assert found or np.any(np.all((b[:, :2] <= x) & (x <= b[:, 2:]), axis=1)), q
