"""The certificate's decision points one at a time, on boxes and numbers chosen by hand: every
strict and non-strict comparison of the decrease verifier (which box is outside the domain, on
its edge, where the law is undefined, proved, refuted, which ρ and which annuli follow), of the
critical-point search (Krawczyk's inclusion, the Hessian's type, the exhaustive pass) and of the
worst-case search (projection onto the error discs, the ascent, the mapped calls) is pinned on
both sides of its boundary.

Distances are chosen so that the boundary cases are exact in floating point (3-4-5 triangles,
boxes on integer or binary-fraction coordinates); the expected values are worked out by hand in
the comments, never by calling the code under test."""

from __future__ import annotations

import math
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from analysis.certify import critical, refute, verify
from analysis.certify import intervals as I
from analysis.certify.critical import (KRAWCZYK, SIGN_CHANGE, CriticalSearch, Exhaustion, _box_dist, _candidates,
                                       _classify, _cluster, _overlap, exhaust)
from analysis.certify.refute import _padded, ascend, call_mapped
from analysis.certify.verify import (STATUSES, DecreaseResult, Resolution, Setting, _annulus_meets, _centres,
                                     _far_dist, _initial_boxes, _merge, _near_dist, _outside, _refute, _split,
                                     _split_x, law_undefined, on_domain_edge)
from safety.params import BarrierParams

P = STATUSES.index


def params(R=20.0, d_s=2.0, R_z=4.0, R_s=8.0, delta=3.0, d_s_human=None, x0=(0.0, 0.0)):
    return BarrierParams(R=R, x0=x0, d_s=d_s, R_z=R_z, R_s=R_s, delta=delta, d_s_human=d_s_human)


def setting(pV=None, pL=None, **kw):
    pV = pV or params()
    kw.setdefault("offset", (0.0, 0.0))
    kw.setdefault("human", (0.0, 0.0))
    return Setting(pV, pL or pV, **kw)


def box(x0, y0, x1, y1):
    return np.array([[x0, y0]], float), np.array([[x1, y1]], float)


def boxes(*rows):
    a = np.array(rows, float)
    return a[:, 0:2], a[:, 2:4]


# --- Setting and Resolution ----------------------------------------------------------------------------
def test_setting_refuses_what_no_certificate_can_use():
    with pytest.raises(ValueError, match="delta"):
        Setting(params(delta=3.0), params(delta=2.0), (0, 0), (0, 0))
    for gain in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="gain"):
            setting(gain=gain)
    for name in ("v_max", "rho1", "e_x", "e_v", "neighbour_tube"):
        with pytest.raises(ValueError, match=name):
            setting(**{name: -1e-12})
        with pytest.raises(ValueError, match=name):
            setting(**{name: math.inf})
        setting(**{name: 0.0})  # zero is allowed
    with pytest.raises(ValueError, match="neighbour_error"):
        setting(neighbour_error=-0.1)
    with pytest.raises(ValueError, match="neighbour_error"):
        setting(neighbour_error=math.nan)
    st = setting(neighbour_error=0.0, rho1=0.5, offset=(1.0, 2.0), human=(3.0, -1.0),
                 neighbours=((5.0, 5.0), (6.0, 6.0)))
    assert st.ne == 0.0 and st.K == 2 and st.goal.tolist() == [4.0, 1.0]
    assert setting(rho1=0.5).ne == 0.5


def test_resolution_limits():
    for name in ("cell", "initial"):
        for bad in (0.0, -1.0, math.inf, math.nan):
            with pytest.raises(ValueError, match=name):
                Resolution(**{name: bad, **({"initial": 4.0} if name == "cell" else {"cell": 0.1})})
    with pytest.raises(ValueError, match="initial = 0.2 < cell = 0.25"):
        Resolution(cell=0.25, initial=0.2)
    Resolution(cell=0.25, initial=0.25)  # equal: one level
    r = Resolution(cell=0.25)
    assert r.error_side(0.4) == 0.25 and r.error_side(1.0) == 0.5
    assert Resolution(cell=0.25, error=0.1).error_side(1.0) == 0.1
    assert r.inner == 0.25 and Resolution(rho_min=1.5).inner == 1.5


# --- distances to boxes ---------------------------------------------------------------------------------
def test_box_distances():
    lo, hi = boxes([3.0, 0.0, 4.0, 1.0], [-1.0, -1.0, 1.0, 1.0], [-5.0, -4.0, -3.0, 2.0])
    p = np.zeros(2)
    np.testing.assert_allclose(_near_dist(lo, hi, p), [3.0, 0.0, 3.0])
    np.testing.assert_allclose(_far_dist(np.hstack([lo, hi]), p), [math.hypot(4, 1), math.sqrt(2), math.hypot(5, 4)])
    near, far = _box_dist(lo, hi, p)
    np.testing.assert_allclose(near, [3.0, 0.0, 3.0])
    np.testing.assert_allclose(far, [math.hypot(4, 1), math.sqrt(2), math.hypot(5, 4)])
    # from another point
    np.testing.assert_allclose(_near_dist(lo, hi, np.array([3.5, 5.0])), [4.0, math.hypot(2.5, 4.0), math.hypot(6.5, 3)])


def test_annulus_meets_open_and_closed_ends():
    p = np.zeros(2)
    # degenerate boxes (points) at distances 3, 4 and 5 from p (3-4-5: exact)
    lo, hi = boxes([3.0, 0.0, 3.0, 0.0], [0.0, 4.0, 0.0, 4.0], [3.0, 4.0, 3.0, 4.0])
    # {3 < r ≤ 5}: the point at 3 is outside, the one at 5 inside
    assert _annulus_meets(lo, hi, p, 3.0, 5.0, closed_outer=True).tolist() == [False, True, True]
    # {3 ≤ r < 5}: the point at 3 inside, the one at 5 outside
    assert _annulus_meets(lo, hi, p, 3.0, 5.0, closed_outer=False).tolist() == [True, True, False]
    assert not _annulus_meets(lo, hi, p, 5.0, 5.0, closed_outer=True).any()  # an empty annulus
    assert not _annulus_meets(lo, hi, p, 6.0, 5.0, closed_outer=False).any()
    # a box across the whole annulus meets it
    assert _annulus_meets(*box(-10, -10, 10, 10), p, 3.0, 5.0, closed_outer=True).tolist() == [True]


# --- V_i's domain: outside, edge, law undefined ----------------------------------------------------------------
def test_a_box_is_outside_from_r_on_and_inside_a_safety_disc_up_to_d_s():
    st = setting(params(R=10.0, d_s=2.0, d_s_human=3.0), human=(0.0, 0.0), neighbours=((6.0, 0.0),))
    lo, hi = boxes([10.0, 0.0, 11.0, 1.0],  # near 10 = R: outside
                   [9.0, 0.0, 10.0, 1.0],  # near 9: inside the disc
                   [1.8, 0.0, 3.0 - 1.2, 2.4],  # far = hypot(1.8, 2.4) = 3 = d_s_h: all within the human's disc
                   [1.8, 0.0, 1.8, 2.5],  # far = hypot(1.8, 2.5) > 3
                   [6.0, 0.0, 7.2, 1.6],  # far from the neighbour = hypot(1.2, 1.6) = 2 = d_s
                   [6.0, 0.0, 7.2, 1.7])
    lo4 = np.hstack([lo, np.zeros((len(lo), 4))])
    hi4 = np.hstack([hi, np.zeros((len(hi), 4))])
    assert _outside(st, lo4, hi4).tolist() == [True, False, True, False, True, False]
    tube = setting(params(R=10.0, d_s=2.0, d_s_human=3.0), neighbours=((6.0, 0.0),), neighbour_tube=0.75)
    # a neighbour anywhere within its tube: only boxes within d_s − τ = 1.25 of its listed position
    lo, hi = boxes([6.0, 0.0, 6.75, 1.0], [6.0, 0.0, 7.2, 1.6])  # far 1.25, far 2
    assert _outside(tube, np.hstack([lo, np.zeros((2, 4))]), np.hstack([hi, np.zeros((2, 4))])).tolist() == \
        [True, False]


def test_the_domain_edge_is_the_circle_r_and_each_safety_circle():
    st = setting(params(R=10.0, d_s=2.0, d_s_human=3.0), human=(0.0, 0.0), neighbours=((6.0, 0.0),))
    lo, hi = boxes([6.0, 6.0, 6.0, 8.0],  # far = 10 = R, near < R: meets the circle
                   [6.0, 6.0, 6.0, 7.9],  # far < R: inside
                   [10.0, 0.0, 11.0, 1.0],  # near = R: beyond it
                   [1.8, 2.4, 3.0, 4.0],  # near = 3 = d_s_h, far > 3: meets the human's circle
                   [0.0, 0.0, 1.8, 2.4],  # far = 3: inside the human's disc, does not cross it
                   [7.2, 1.6, 7.5, 2.0],  # near the neighbour = 2 = d_s, far > 2: meets its circle
                   [6.0, 0.0, 7.2, 1.6])  # far = 2 = d_s: inside
    assert on_domain_edge(st, lo, hi).tolist() == [True, False, False, True, False, True, False]
    tube = setting(params(R=10.0, d_s=2.0, d_s_human=3.0), neighbours=((6.0, 0.0),), neighbour_tube=0.5)
    lo, hi = boxes([6.0, 2.5, 6.0, 2.5],  # a point 2.5 = d_s + τ from the neighbour: on the swept band
                   [6.0, 2.6, 6.0, 2.6],  # beyond it
                   [6.0, 1.5, 6.0, 1.5],  # 1.5 = d_s − τ: not strictly beyond
                   [6.0, 1.6, 6.0, 1.6])
    assert on_domain_edge(tube, lo, hi).tolist() == [True, False, False, True]


def test_law_undefined_when_the_goal_estimate_can_leave_the_laws_disc():
    pV, pL = params(R=20.0), params(R=10.0)
    # ‖goal − x0‖ = 5 (3-4-5), e_x = 5: 5 + 5 = R_law: every box
    st = setting(pV, pL, offset=(3.0, 4.0), e_x=5.0)
    assert law_undefined(st, *boxes([-1, -1, 0, 0], [15, 0, 16, 1])).tolist() == [True, True]
    st = setting(pV, pL, offset=(3.0, 4.0), e_x=4.999)
    assert law_undefined(st, *box(-1, -1, 0, 0)).tolist() == [False]


def test_law_undefined_near_the_laws_edge():
    """‖x̂_i − x0‖ ≥ R_law for some ‖e_i‖ ≤ ρ₁ exactly where ‖x_i − x0‖ ≥ R_law − ρ₁ (and x_i in
    V_i's disc, ‖x_i − x0‖ < R)."""
    pV, pL = params(R=20.0, R_s=1.0, R_z=0.5, d_s=0.4), params(R=10.0, R_s=1.0, R_z=0.5, d_s=0.4)
    st = setting(pV, pL, human=(-2.0, 0.0), rho1=1.0)
    lo, hi = boxes([9.0, 0.0, 9.0, 0.0],  # at R_law − ρ₁ = 9: some estimate reaches 10
                   [8.99, 0.0, 8.99, 0.0],
                   [19.0, 0.0, 19.0, 0.0],  # inside V's disc
                   [20.0, 0.0, 20.0, 0.0])  # at R: not a state
    assert law_undefined(st, lo, hi).tolist() == [True, False, True, False]


def test_law_undefined_near_the_human():
    """The human's term is active (d_s_h,law < R_s): undefined where ‖x_i − x_h‖ ≤ d_s_h,law + ρ₁ + e_x
    and > d_s_h,V (inside d_s_h,V the state is not in V_i's domain)."""
    pV = params(R=50.0, d_s=1.0, d_s_human=2.0, R_z=6.0, R_s=10.0)
    pL = params(R=50.0, d_s=1.0, d_s_human=3.0, R_z=6.0, R_s=10.0)
    st = setting(pV, pL, human=(0.0, 0.0), offset=(0.0, 8.0), rho1=0.5, e_x=0.5)  # reach 3 + 1 = 4
    pts = [[4.0, 0.0], [4.0001, 0.0], [2.0, 0.0], [2.0001, 0.0]]
    lo = np.array(pts)
    assert law_undefined(st, lo, lo).tolist() == [True, False, False, True]
    # d_s_h,law ≥ R_s: the human's term is never active, nothing undefined there
    pL2 = params(R=50.0, d_s=1.0, d_s_human=10.0, R_z=6.0, R_s=10.0)
    st2 = setting(pV, pL2, human=(0.0, 0.0), offset=(0.0, 12.0), rho1=0.5, e_x=0.5)
    assert not law_undefined(st2, lo, lo).any()


def test_law_undefined_everywhere_near_a_human_whose_goal_is_inside_d_s_h():
    """‖d_i‖ ≤ d_s_h,law: the goal term (10) is itself undefined wherever the human's term is
    active, i.e. ‖x̂_i − x̂_h‖ < R_s: ‖x_i − x_h‖ < R_s + ρ₁ + e_x."""
    pV = params(R=50.0, d_s=1.0, d_s_human=2.0, R_z=6.0, R_s=10.0)
    pL = params(R=50.0, d_s=1.0, d_s_human=3.0, R_z=6.0, R_s=10.0)
    for offset in ((0.0, 3.0), (0.0, 2.5)):  # ‖d_i‖ = d_s_h,law exactly, and below
        st = setting(pV, pL, human=(0.0, 0.0), offset=offset, rho1=0.5, e_x=0.5)
        lo = np.array([[10.999, 0.0], [11.0, 0.0]])
        assert law_undefined(st, lo, lo).tolist() == [True, False]
    st = setting(pV, pL, human=(0.0, 0.0), offset=(0.0, 3.001), rho1=0.5, e_x=0.5)
    lo = np.array([[10.999, 0.0]])
    assert law_undefined(st, lo, lo).tolist() == [False]


def test_law_undefined_near_a_neighbour():
    pV = params(R=50.0, d_s=2.0, d_s_human=1.0, R_z=6.0, R_s=10.0)
    pL = params(R=50.0, d_s=3.0, d_s_human=1.0, R_z=6.0, R_s=10.0)
    # goal (0, 20) far from the neighbour at (20, 0): ‖x̂_i − x̂_j‖ ≤ d_s,law from ‖x_i − y‖ ≤ 3 + ρ₁ + ne + τ
    st = setting(pV, pL, human=(0.0, 0.0), offset=(0.0, 20.0), neighbours=((20.0, 0.0),), rho1=0.5,
                 neighbour_error=0.25, neighbour_tube=0.25)  # reach 3 + 0.5 + 0.25 + 0.25 = 4
    lo = np.array([[24.0, 0.0], [24.0001, 0.0], [22.0, 0.0], [22.0001, 0.0]])
    assert law_undefined(st, lo, lo).tolist() == [True, False, False, True]
    # a goal whose estimate can come within d_s,law of the neighbour's: undefined wherever that
    # neighbour's term is active (‖x_i − y‖ < R_s + reach); ‖goal − y‖ = 5 (3-4-5), e_x = 0.5,
    # ne = 0.25, τ = 1.25: 5 − 2 = 3 = d_s,law
    st = setting(pV, pL, human=(0.0, 0.0), offset=(3.0, 4.0), neighbours=((0.0, 0.0),), rho1=0.5, e_x=0.5,
                 neighbour_error=0.25, neighbour_tube=1.25)
    lo = np.array([[12.0 - 1e-3, 0.0], [12.0, 0.0]])  # R_s + 0.5 + 0.25 + 1.25 = 12
    assert law_undefined(st, lo, lo).tolist() == [True, False]


# --- the B&B's bookkeeping ---------------------------------------------------------------------------------
def test_initial_boxes_cover_the_disc_outside_the_inner_ball():
    st = setting(params(R=4.0, R_z=1.0, R_s=2.0, d_s=0.5), human=(0.0, 0.0), offset=(1.0, 0.0), rho1=0.25, e_x=0.5)
    lo, hi = _initial_boxes(st, Resolution(cell=0.25, initial=2.0, rho_min=1.0))
    # a 4×4 grid of 2 m boxes on [−4, 4]²: all meet the disc (near < 4, the corners' hypot(2, 2)); no
    # box lies within 1 m of the goal (1, 0) (the nearest's far corner: hypot(1, 2)): all kept
    assert len(lo) == 16
    np.testing.assert_array_equal(lo[:, 2:], np.tile([-0.25, -0.25, -0.5, -0.5], (16, 1)))
    np.testing.assert_array_equal(hi[:, 2:], np.tile([0.25, 0.25, 0.5, 0.5], (16, 1)))
    # an inner ball drops the boxes wholly inside it (far ≤ ρ_min): from the goal (1, 0) the two boxes
    # [0, 2] × [±2, 0] reach hypot(1, 2), the four [−2, 0] × ·, [2, 4] × · (y in [−2, 2]) hypot(3, 2)
    lo, _ = _initial_boxes(st, Resolution(cell=0.25, initial=2.0, rho_min=math.hypot(3.0, 2.0)))
    assert len(lo) == 16 - 6
    lo, _ = _initial_boxes(st, Resolution(cell=0.25, initial=2.0, rho_min=math.nextafter(math.hypot(3.0, 2.0), 0)))
    assert len(lo) == 16 - 2
    # a disc that misses the corner boxes: near = hypot(2, 2) = R, not < R
    lo, _ = _initial_boxes(setting(params(R=math.hypot(2.0, 2.0), R_z=1.0, R_s=2.0, d_s=0.5)),
                           Resolution(cell=0.25, initial=1.0))
    assert len(lo) == 36 - 4  # 6×6 of 1 m boxes on [−3, 3]², minus the 4 corners
    lo, _ = _initial_boxes(setting(params(R=math.nextafter(math.hypot(2.0, 2.0), 9), R_z=1.0, R_s=2.0, d_s=0.5)),
                           Resolution(cell=0.25, initial=1.0))
    assert len(lo) == 36


def test_split_bisects_the_widest_group_and_stops_at_its_limit():
    st = setting(rho1=1.0, e_x=0.0)
    res = Resolution(cell=0.5, initial=1.0)  # error side max(0.5, 1/2) = 0.5
    lo = np.array([[0.0, 0.0, -1.0, -1.0, 0.0, 0.0], [0.0, 0.0, -0.25, -0.25, 0.0, 0.0],
                   [0.0, 0.0, -0.25, -0.25, 0.0, 0.0]])
    hi = np.array([[0.5, 0.5, 1.0, 1.0, 0.0, 0.0], [2.0, 1.0, 0.25, 0.25, 0.0, 0.0],
                   [0.5, 0.5, 0.25, 0.25, 0.0, 0.0]])
    clo, chi, final = _split(lo, hi, st, res)
    assert final.tolist() == [False, False, True]  # box 2: x side 0.5 = cell, error side 0.5: final
    # box 0: the error group (2 / 0.5 = 4 > 1 = x's) is halved: 4 quarters of [−1, 1]², all meet the disc
    # box 1: x (2 / 0.5 = 4 > 1) is quartered
    assert len(clo) == 8
    err_kids = [(tuple(a[2:4]), tuple(b[2:4])) for a, b in zip(clo, chi) if a[0] == 0.0 and b[0] == 0.5]
    assert sorted(err_kids) == [((-1.0, -1.0), (0.0, 0.0)), ((-1.0, 0.0), (0.0, 1.0)), ((0.0, -1.0), (1.0, 0.0)),
                                ((0.0, 0.0), (1.0, 1.0))]
    x_kids = sorted((tuple(a[0:2]), tuple(b[0:2])) for a, b in zip(clo, chi) if b[0] - a[0] == 1.0)
    assert x_kids == [((0.0, 0.0), (1.0, 0.5)), ((0.0, 0.5), (1.0, 1.0)), ((1.0, 0.0), (2.0, 0.5)),
                      ((1.0, 0.5), (2.0, 1.0))]


def test_split_drops_error_sub_boxes_that_miss_their_disc():
    st = setting(rho1=1.0)
    res = Resolution(cell=4.0, initial=4.0, error=0.1)
    lo = np.array([[0.0, 0.0, 0.5, 0.5, 0.0, 0.0]])
    hi = np.array([[1.0, 1.0, 1.0, 1.0, 0.0, 0.0]])
    clo, chi, _ = _split(lo, hi, st, res)
    # quarters of [0.5, 1]²: the one from (0.75, 0.75) has near distance hypot(.75, .75) > 1: dropped;
    # (0.5, 0.75)… near hypot(.5, .75) = 0.901 ≤ 1 kept
    assert len(clo) == 3 and not any((a[2] == 0.75 and a[3] == 0.75) for a in clo)
    # a sub-box touching the disc (near = ρ₁ exactly) is kept — 3-4-5 scaled: (0.375, 0.5), ρ₁ = 0.625
    lo = np.array([[0.0, 0.0, 0.25, 0.25, 0.0, 0.0]])
    hi = np.array([[1.0, 1.0, 0.5, 0.75, 0.0, 0.0]])
    clo, _, _ = _split(lo, hi, setting(rho1=0.625), res)
    assert len(clo) == 4 and any(a[2] == 0.375 and a[3] == 0.5 for a in clo)
    clo, _, _ = _split(lo, hi, setting(rho1=math.nextafter(0.625, 0)), res)
    assert len(clo) == 3 and not any(a[2] == 0.375 and a[3] == 0.5 for a in clo)


def test_split_x_quarters_in_x_only():
    lo = np.array([[0.0, 0.0, -1.0, -2.0]])
    hi = np.array([[2.0, 4.0, 1.0, 2.0]])
    clo, chi = _split_x(lo, hi)
    assert sorted(map(tuple, np.hstack([clo[:, :2], chi[:, :2]]))) == [(0, 0, 1, 2), (0, 2, 1, 4), (1, 0, 2, 2),
                                                                       (1, 2, 2, 4)]
    assert np.all(clo[:, 2:] == [-1.0, -2.0]) and np.all(chi[:, 2:] == [1.0, 2.0])


def test_box_centres_pull_their_errors_into_the_discs():
    st = setting(rho1=1.0, e_x=0.5, neighbours=((9.0, 9.0),))
    lo = np.array([[0.0, 0.0, 0.0, 0.0, -0.5, -0.5], [0.0, 0.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.2, 0.4, 0.2, 0.0]])
    hi = np.array([[2.0, 2.0, 0.0, 0.0, 0.5, 0.5], [2.0, 2.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.4, 1.2, 0.4, 0.4]])
    z = _centres(lo, hi, st)
    assert z.shape == (3, 8) and np.all(z[:, 6:] == 0.0)
    np.testing.assert_allclose(z[0], [1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(z[1, 2:4], [math.sqrt(0.5)] * 2)  # (1, 1) onto the unit circle
    np.testing.assert_allclose(z[2, 2:6], [0.3, 0.8, 0.3, 0.2])  # inside both discs: unchanged


def test_merge_keeps_the_worst_status_of_a_cell():
    """refuted > undefined > undecided > edge > proved."""
    cell = [0.0, 0.0, 1.0, 1.0]
    other = [1.0, 0.0, 2.0, 1.0]
    order = ["proved", "edge", "undecided", "undefined", "refuted"]
    for k, worse in enumerate(order[1:], start=1):
        for better in order[:k]:
            b, s = _merge(np.array([cell, cell, other]), np.array([P(better), P(worse), P(better)]))
            got = dict(zip(map(tuple, b), s))
            assert got[tuple(cell)] == P(worse) and got[tuple(other)] == P(better), (worse, better)
    b, s = _merge(np.zeros((0, 4)), np.zeros(0, np.int64))
    assert b.shape == (0, 4) and s.shape == (0,)


# --- ρ, annuli, areas ------------------------------------------------------------------------------------------
def _result(rows, statuses, cex=(), cell=0.25, rho_min=None, R=20.0):
    st = setting(params(R=R), human=(0.0, 0.0), offset=(0.0, 0.0))
    return DecreaseResult(st, Resolution(cell=cell, rho_min=rho_min), np.array(rows, float),
                          np.array([P(s) for s in statuses]), list(cex))


def test_rho_is_the_farthest_unproved_point_and_edge_counts_only_in_rho():
    r = _result([[3, 0, 4, 1], [10, 0, 11, 1], [12, 0, 13, 1], [1, 1, 2, 2]], ["refuted", "edge", "proved", "undecided"])
    assert r.rho_certified == pytest.approx(math.hypot(11, 1))  # the edge box's far corner
    assert r.rho_certified_off_edge == pytest.approx(math.hypot(4, 1))
    for status in ("refuted", "undecided", "undefined", "edge"):
        assert _result([[5, 0, 6, 0]], [status]).rho_certified == 6.0
    assert _result([[5, 0, 6, 0]], ["proved"]).rho_certified == 0.25  # all proved: the inner radius
    assert _result([[5, 0, 6, 0]], ["proved"], rho_min=2.0).rho_certified == 2.0
    assert _result([[5, 0, 6, 0]], ["edge"]).rho_certified_off_edge == 0.25


def test_annuli_are_the_gaps_between_unproved_boxes_at_least_two_cells_wide():
    r = _result([[3, 0, 4, 0], [10, 0, 11, 0], [12, 0, 13, 0]], ["refuted", "edge", "proved"])
    # unproved spans (3, 4) and (10, 11); reach = R + ‖x_id − x0‖ = 20
    assert r.reach == 20.0
    assert r.annuli() == [(0.25, 3.0), (4.0, 10.0), (11.0, 20.0)]
    assert r.annuli(min_width=2.75) == [(0.25, 3.0), (4.0, 10.0), (11.0, 20.0)]  # 3 − 0.25 = 2.75 exactly: kept
    assert r.annuli(min_width=2.76) == [(4.0, 10.0), (11.0, 20.0)]
    assert r.annuli(min_width=9.0) == [(11.0, 20.0)]  # 20 − 11 = 9 exactly
    # default width two cells: a 0.5 m gap is an annulus, 0.49 is not
    r = _result([[3, 0, 4, 0], [4.5, 0, 5, 0], [5.49, 0, 19.5, 0]], ["undecided"] * 3)
    assert r.annuli() == [(0.25, 3.0), (4.0, 4.5), (19.5, 20.0)]
    # overlapping spans: the start never moves back
    r = _result([[3, 0, 9, 0], [5, 0, 6, 0]], ["refuted", "refuted"])
    assert r.annuli() == [(0.25, 3.0), (9.0, 20.0)]


def test_reach_areas_counts_and_summary():
    st = setting(params(R=20.0, x0=(0.0, 0.0)), human=(3.0, 0.0), offset=(0.0, 4.0))
    r = DecreaseResult(st, Resolution(), np.array([[0, 0, 1, 2], [1, 0, 2, 1], [2, 0, 4, 4]], float),
                       np.array([P("proved"), P("refuted"), P("proved")]),
                       [SimpleNamespace(dist_to_goal=2.5), SimpleNamespace(dist_to_goal=4.0)], n_evaluated=7)
    assert r.reach == 25.0  # 20 + ‖(3, 4)‖
    assert r.areas() == {"proved": 10.0, "refuted": 1.0, "undecided": 0.0, "undefined": 0.0, "edge": 0.0}
    assert r.count("proved") == 2 and r.count("refuted") == 1 and r.count("edge") == 0
    assert r.rho_refuted == 4.0
    s = r.summary()
    assert s["counts"] == {"proved": 2, "refuted": 1, "undecided": 0, "undefined": 0, "edge": 0}
    assert s["boxes_evaluated"] == 7 and s["budget_exhausted"] is False and s["rho_refuted"] == 4.0
    assert s["rho_certified"] == r.rho_certified and s["annuli"] == [list(a) for a in r.annuli()]
    assert _result([[0, 0, 1, 1]], ["proved"]).rho_refuted == 0.0
    empty = DecreaseResult(st, Resolution(), np.zeros((0, 4)), np.zeros(0, np.int64))
    assert empty.areas() == {s: 0.0 for s in STATUSES}


# --- refutation: which candidates count ---------------------------------------------------------------------------
class FakePM:
    def __init__(self, W):
        self.Wv = np.asarray(W, float)

    def worst_velocities(self, z):
        n = len(z)
        return self.Wv[:n], np.tile([0.5, 0.0], (n, 1)), np.tile([0.0, 0.1], (n, 1))


def _refuted(monkeypatch, W, fd, owner=None, max_cex=200):
    st = setting(human=(1.0, 0.0), offset=(0.0, 0.0))
    pts = np.column_stack([np.arange(len(W), dtype=float) + 3.0, np.zeros((len(W), 5))])
    seen = {}

    def confirm(st_, z, vh, ev):
        seen["rows"] = z[:, 0].tolist()
        return np.asarray(fd, float)[[int(x - 3) for x in z[:, 0]]]

    monkeypatch.setattr(verify, "confirm", confirm)
    owner = np.arange(len(W)) if owner is None else np.asarray(owner)
    cex = []
    found = _refute(SimpleNamespace(pm=FakePM(W)), st, pts, owner, int(owner.max()) + 1, cex, max_cex)
    return found, cex, seen


def test_a_candidate_needs_w_at_least_zero(monkeypatch):
    found, cex, seen = _refuted(monkeypatch, [0.0, -1e-15, 2.0, np.nan], [1.0, 1.0, 1.0, 1.0])
    assert found.tolist() == [True, False, True, False]
    assert sorted(seen["rows"]) == [3.0, 5.0]  # only the candidates are confirmed


def test_a_candidate_needs_its_confirmation_within_a_relative_tolerance(monkeypatch):
    """fd ≥ −1e-9 · max(1, |W|): W = 0 → −1e-9 accepted, a hair below not; W = 1000 → −1e-6."""
    W = [0.0, 0.0, 1000.0, 1000.0, 0.5, 0.5]
    fd = [-1e-9, -1.0000001e-9, -1e-6, -1.0000001e-6, math.nan, math.inf]
    found, cex, _ = _refuted(monkeypatch, W, fd)
    assert found.tolist() == [True, False, True, False, False, False]
    assert [c.Vdot_fd for c in cex] == [-1e-9, -1e-6]


def test_one_candidate_per_box_its_largest_w(monkeypatch):
    found, cex, seen = _refuted(monkeypatch, [0.1, 0.7, 0.3, 0.0], [1.0, -5.0, 1.0, 1.0], owner=[0, 0, 0, 1])
    # box 0's largest W (0.7, row 1) is confirmed, and fails: the box is not refuted by its other rows
    assert sorted(seen["rows"]) == [4.0, 6.0] and found.tolist() == [False, True]


def test_counterexamples_carry_the_point_and_stop_at_the_limit(monkeypatch):
    found, cex, _ = _refuted(monkeypatch, [1.0, 2.0, 3.0], [0.5, 0.5, 0.5], max_cex=2)
    assert found.all() and len(cex) == 2  # every box refuted, two kept
    c = cex[0]
    assert c.x == [c.x[0], 0.0] and c.dist_to_goal == pytest.approx(c.x[0] - 1.0)
    assert c.v_h == [0.5, 0.0] and c.eps_v == [0.0, 0.1] and c.e_Y == [] and c.W in (1.0, 2.0, 3.0)
    assert set(c.to_dict()) == {"x", "dist_to_goal", "e_i", "e_h", "v_h", "eps_v", "W", "Vdot_fd", "e_Y"}


def test_nothing_to_refute(monkeypatch):
    st = setting()
    assert _refute(SimpleNamespace(pm=FakePM([])), st, np.zeros((0, 6)), np.zeros(0, int), 3, [], 10).tolist() == \
        [False] * 3
    found, cex, seen = _refuted(monkeypatch, [-1.0, -2.0], [1.0, 1.0])
    assert not found.any() and not cex and "rows" not in seen


# --- the branch and bound's own decisions ----------------------------------------------------------------------------
class FakeEvaluator:
    """upper_bound from a function of the box centre; a point model whose W is never ≥ 0."""

    def __init__(self, st, U):
        self.U = U
        self.pm = SimpleNamespace(worst_velocities=lambda z: (np.full(len(z), -1.0), np.zeros((len(z), 2)),
                                                              np.zeros((len(z), 2))))

    def upper_bound(self, lo, hi):
        c = 0.5 * (lo[:, 0:2] + hi[:, 0:2])
        return self.U(c), np.zeros(len(lo), bool)


def _bnb(monkeypatch, U, rho1=0.0, **res):
    st = setting(params(R=4.0, R_z=1.0, R_s=2.0, d_s=0.5, d_s_human=0.5), human=(-3.0, 0.0), offset=(3.0, 0.0),
                 rho1=rho1)
    monkeypatch.setattr(verify, "_Evaluator", lambda s: FakeEvaluator(s, U))
    monkeypatch.setattr(verify, "ascend", lambda pm, lo, hi, rng: (np.zeros((len(lo), 6)), np.full(len(lo), -1.0)))
    # the fake W is not −k‖∇V_i‖²: the counterexample search runs as it does for a moving human
    monkeypatch.setattr(verify, "nothing_to_refute", lambda s: False)
    return verify.verify_decrease(st, Resolution(**{"cell": 1.0, "initial": 2.0, **res}))


def test_a_box_is_proved_only_where_its_bound_is_negative(monkeypatch):
    # U = −1 in the half-plane x < 0, exactly 0 for x ≥ 0: nothing with x ≥ 0 is proved
    r = _bnb(monkeypatch, lambda c: np.where(c[:, 0] < 0, -1.0, 0.0))
    proved = r.boxes[r.status == P("proved")]
    other = r.boxes[r.status != P("proved")]
    assert len(proved) and len(other)
    assert np.all(proved[:, 2] <= 0.0) and np.all(0.5 * (other[:, 0] + other[:, 2]) >= 0.0)
    assert not r.budget_exhausted and r.n_evaluated > 0
    assert set(r.status.tolist()) <= {P("proved"), P("undecided"), P("edge"), P("undefined")}


def test_the_box_budget_ends_the_search_with_the_rest_undecided(monkeypatch):
    r = _bnb(monkeypatch, lambda c: np.zeros(len(c)), max_boxes=4, batch=4)
    assert r.budget_exhausted and r.n_evaluated == 4
    assert r.count("proved") == 0 and r.count("undecided") > 0
    # the boxes left when the budget runs out: undefined where the law may be, else undecided
    r = _bnb(monkeypatch, lambda c: np.zeros(len(c)), rho1=0.25, max_boxes=4, batch=4)
    und = law_undefined(r.setting, r.boxes[:, 0:2], r.boxes[:, 2:4])
    assert r.budget_exhausted and und.any() and (~und).any()
    assert np.array_equal(r.status == P("undefined"), und)
    free = _bnb(monkeypatch, lambda c: np.zeros(len(c)), max_boxes=10_000)
    assert not free.budget_exhausted and free.n_evaluated > 4


# --- critical points: Krawczyk, types, the exhaustive pass --------------------------------------------------------
def _iv(lo, hi=None):
    return I.Interval.of(np.asarray(lo, float), None if hi is None else np.asarray(hi, float))


def test_hessian_types_with_their_strict_bounds():
    """H rows column-major (h00, h10, h01, h11); det = h00·h11 − h01·h10, tr = h00 + h11, as intervals."""
    def H(h00, h10, h01, h11):
        rows = [np.atleast_1d(np.asarray(v, float)) for v in (h00, h10, h01, h11)]
        lo = np.array([r[0] for r in rows])[:, None]
        hi = np.array([r[-1] for r in rows])[:, None]
        return _iv(lo, hi)

    assert _classify(H(2.0, 0.0, 0.0, 3.0), 0)[0] == "minimum"
    assert _classify(H(-2.0, 0.0, 0.0, -3.0), 0)[0] == "maximum"
    assert _classify(H(2.0, 0.0, 0.0, -3.0), 0)[0] == "saddle"
    kind, det, tr = _classify(H(2.0, 0.0, 0.0, 3.0), 0)
    assert det[0] <= 6.0 <= det[1] and det[1] - det[0] < 1e-12 and tr[0] <= 5.0 <= tr[1]  # outward rounding
    # det exactly 0 at its lower end: not > 0 → not a minimum; at its upper end: not < 0 → not a saddle
    assert _classify(H([0.0, 1.0], 0.0, 0.0, 1.0), 0)[0] == "undetermined"  # det ∈ [0, 1]
    assert _classify(H([-1.0, 0.0], 0.0, 0.0, 1.0), 0)[0] == "undetermined"  # det ∈ [−1, 0]
    # det > 0 but the trace straddles 0 (or touches it): undetermined
    assert _classify(H(1.0, 0.0, 0.0, [1.0, 2.0]), 0)[0] == "minimum"
    assert _classify(H([-1.0, 2.0], 1.0, -1.0, [-1.0, 2.0]), 0)[0] == "undetermined"
    assert _classify(H([1.0, 1.0], 2.0, -2.0, [-1.0, -1.0]), 0)[0] == "undetermined"  # det 3, tr exactly 0
    assert _classify(H([-1.0, -1.0], 2.0, -2.0, [-1.0, -1.0]), 0)[0] == "maximum"  # det 5, tr −2


class LinearField:
    """g(x) = A (x − z), H = A: an exact interval field with one zero at z."""

    def __init__(self, A, z, outside=lambda lo, hi: np.zeros(len(lo), bool), edge=None):
        self.A, self.z = np.asarray(A, float), np.asarray(z, float)
        self._outside, self._edge = outside, edge
        self.goal, self.human = np.array([100.0, 100.0]), np.array([-100.0, -100.0])
        self.calls = 0

    def __call__(self, lo, hi):
        self.calls += 1
        d_lo, d_hi = (lo - self.z).T, (hi - self.z).T  # (2, n)
        g_lo, g_hi = [], []
        for r in range(2):
            a = self.A[r][:, None]
            g_lo.append(np.sum(np.minimum(a * d_lo, a * d_hi), 0))
            g_hi.append(np.sum(np.maximum(a * d_lo, a * d_hi), 0))
        n = len(lo)
        Hcol = self.A.reshape(-1, order="F")[:, None].repeat(n, 1)
        return _iv(np.array(g_lo), np.array(g_hi)), _iv(Hcol)

    def gradient(self, lo, hi):
        """g alone, as critical._Field.gradient (Krawczyk's g at the centres): __call__'s g."""
        return self(lo, hi)[0]

    def outside(self, lo, hi):
        return self._outside(lo, hi)

    def on_edge(self, lo, hi):
        return np.zeros(len(lo), bool) if self._edge is None else self._edge(lo, hi)


def test_krawczyk_proves_a_unique_zero_excludes_a_far_box_and_leaves_a_touching_one():
    fld = LinearField([[2.0, 0.5], [0.5, 1.0]], [1.0, 2.0])
    lo = np.array([[0.5, 1.5], [5.0, 5.0], [1.0, 2.0]])
    hi = np.array([[1.5, 2.5], [6.0, 6.0], [1.5, 2.5]])
    none, one, klo, khi, _ = critical._krawczyk(fld, lo, hi)
    assert none.tolist() == [False, True, False] and one.tolist() == [True, False, False]
    # for a linear g with Y = A⁻¹, K(X) is the zero itself
    np.testing.assert_allclose(klo[0], [1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(khi[0], [1.0, 2.0], atol=1e-12)
    # box 2 has the zero on its corner: K(X) = {z} is not inside the open box: not proved unique


def test_krawczyk_with_an_unbounded_or_singular_hessian_proves_nothing():
    fld = LinearField([[0.0, 0.0], [0.0, 0.0]], [1.0, 2.0])  # det H = 0
    none, one, *_ = critical._krawczyk(fld, np.array([[0.5, 1.5]]), np.array([[1.5, 2.5]]))
    assert not one[0] and not none[0]


def test_exhaust_resolves_boxes_and_leaves_the_rest_at_the_smallest_side():
    # zero at (1, 1) and a singular direction nowhere: boxes are excluded, one holds the zero
    fld = LinearField([[1.0, 0.0], [0.0, 1.0]], [1.0 + 2 ** -6, 1.0 + 2 ** -7])
    ex = exhaust(fld, np.array([[0.0, 0.0]]), np.array([[4.0, 4.0]]), min_side=0.25, budget=1000)
    assert len(ex.unique) >= 1 and not ex.budget_exhausted
    lo_k, hi_k = ex.unique[0]
    assert np.all(lo_k <= fld.z) and np.all(fld.z <= hi_k)
    assert ex.searched_area == 16.0 and ex.unresolved.shape == (0, 4) and ex.evaluated >= 1
    # the linear field's Krawczyk test holds at once on the whole box: one evaluation
    assert ex.evaluated == 1
    # a budget of one evaluation on a field that resolves nothing (singular H): the first box is
    # evaluated, its four children are left unresolved
    flat = LinearField([[0.0, 0.0], [0.0, 0.0]], [1.0, 1.0])
    ex = exhaust(flat, np.array([[0.0, 0.0]]), np.array([[4.0, 4.0]]), min_side=0.25, budget=1)
    assert ex.budget_exhausted and ex.evaluated == 1 and len(ex.unresolved) == 4


def test_exhaust_stops_at_min_side_and_at_edge_side_on_the_domains_edge():
    """A field that proves nothing (singular H, zero inside every box): boxes are quartered down to
    min_side; those meeting the domain's edge stop at edge_side."""
    fld = LinearField([[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0])
    ex = exhaust(fld, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]), min_side=0.5, budget=1000)
    assert len(ex.unresolved) == 4 and np.all(ex.unresolved[:, 2] - ex.unresolved[:, 0] == 0.5)
    ex = exhaust(fld, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]), min_side=0.25, budget=1000)
    assert len(ex.unresolved) == 16
    edge = LinearField([[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0], edge=lambda lo, hi: lo[:, 0] < 0.5)
    ex = exhaust(edge, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]), min_side=0.125, budget=1000, edge_side=0.5)
    sides = ex.unresolved[:, 2] - ex.unresolved[:, 0]
    assert sorted(set(sides.tolist())) == [0.125, 0.5]
    assert np.all(ex.unresolved[sides == 0.5, 0] == 0.0)  # the edge half stops at 0.5
    assert ex.on_edge.tolist() == (ex.unresolved[:, 0] < 0.5).tolist()
    # boxes outside the domain are never evaluated
    out = LinearField([[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0], outside=lambda lo, hi: lo[:, 1] >= 0.5)
    ex = exhaust(out, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]), min_side=0.5, budget=1000)
    assert len(ex.unresolved) == 2 and np.all(ex.unresolved[:, 1] == 0.0)
    gone = exhaust(out, np.array([[0.0, 0.5]]), np.array([[1.0, 1.0]]), min_side=0.5, budget=1000)
    assert gone.evaluated == 0 and gone.unresolved.shape == (0, 4) and gone.searched_area == 0.5


def test_exhaustion_summary_splits_goal_edge_and_the_rest():
    b = np.array([[0.0, 0.0, 0.1, 0.1],  # far from the goal (0, 0) = hypot(.1, .1) ≤ 0.25: the goal's own zero
                  [0.2, 0.0, 0.25, 0.0],  # far 0.25 exactly: the goal's
                  [0.2, 0.0, 0.3, 0.0],  # far 0.3: not
                  [5.0, 5.0, 6.0, 6.0]])
    ex = Exhaustion([], b, 9, False, np.zeros(2), np.array([10.0, 0.0]), 0.25, 40.0,
                    np.array([False, False, False, True]))
    s = ex.summary()
    assert s["complete"] is False and s["exhaustive_area"] == 40.0 and s["boxes_evaluated"] == 9
    assert s["unresolved_area"] == pytest.approx(0.0 + 1.0)  # the 0.3 line has no area, the edge box 1
    assert s["unresolved_where"]["boxes"] == 1 and s["unresolved_edge_band"]["boxes"] == 1
    assert s["unresolved_where"]["distance_to_goal"] == [pytest.approx(0.2), pytest.approx(0.3)]
    assert s["unresolved_edge_band"]["distance_to_human"] == [pytest.approx(math.hypot(4, 5)), pytest.approx(math.hypot(5, 6))]
    done = Exhaustion([], b[:2], 9, False, np.zeros(2), np.zeros(2), 0.25, 40.0, np.array([False, False]))
    assert done.summary()["complete"] is True and done.summary()["unresolved_where"] is None
    assert done.summary()["unresolved_area"] == 0.0


def test_critical_search_summary_says_whether_it_was_exhaustive():
    pts = [SimpleNamespace(certificate=KRAWCZYK), SimpleNamespace(certificate=SIGN_CHANGE)]
    s = CriticalSearch(points=pts, candidates=[{}], evaluated=30).summary()
    assert s["complete"] is False and s["certified"] == 2 and s["uncertified"] == 1 and s["starts"] == 30
    assert s["certified_unique"] == 1 and s["certified_exist_only"] == 1
    assert "not an exhaustive search" in s["note"]
    ex = Exhaustion([], np.zeros((0, 4)), 3, False, np.zeros(2), np.zeros(2), 0.25, 1.0, np.zeros(0, bool))
    s = CriticalSearch(evaluated=5, exhaustion=ex).summary()
    assert s["complete"] is True and s["boxes_evaluated"] == 3 and s["starts"] == 5


def test_enclosures_that_touch_are_the_same_zero():
    a = [0.0, 0.0, 1.0, 1.0]
    assert _overlap(a, [1.0, 1.0, 2.0, 2.0])  # a shared corner
    assert _overlap(a, [0.5, -1.0, 0.6, 0.0])
    assert not _overlap(a, [1.0 + 1e-12, 0.0, 2.0, 1.0])
    assert not _overlap(a, [0.0, 1.0 + 1e-12, 1.0, 2.0])
    assert not _overlap([1.0 + 1e-12, 0.0, 2.0, 1.0], a) and not _overlap([0.0, -2.0, 1.0, -1e-12], a)


def test_candidates_cluster_within_the_radius_around_the_smallest_gradient():
    def c(x, g):
        return {"centre": [x, 0.0], "gradient_norm": g}

    out = _cluster([c(0.0, 3.0), c(0.5, 1.0), c(1.0, 2.0), c(1.6, 0.5), c(5.0, 4.0)])
    # sorted by ‖g‖: 1.6 (0.5) first; 0.5 (1.0) is 1.1 away: a new cluster; 1.0 (2.0) within 0.5 of
    # 0.5 and … 0.6 of 1.6: joins 0.5's; 0.0 (3.0) within 0.5 of 0.5: joins; 5.0 alone
    assert [o["centre"] for o in out] == [[1.6, 0.0], [0.5, 0.0], [5.0, 0.0]]
    assert [o["count"] for o in out] == [1, 3, 1]
    assert out[1]["extent"] == [0.0, 0.0, 1.0, 0.0]
    # a member at exactly the radius joins (≤), through a member as well as the centre
    out = _cluster([c(0.0, 1.0), c(0.5, 2.0), c(1.0, 3.0), c(1.50001, 4.0)])
    assert [o["count"] for o in out] == [3, 1]


def test_field_domain_and_edge_tests(monkeypatch):
    fld = object.__new__(critical._Field)
    fld.params = params(R=10.0, d_s=2.0, d_s_human=3.0)
    fld.human, fld.Y = np.zeros(2), np.array([[6.0, 0.0]])
    lo, hi = boxes([10.0, 0.0, 11.0, 1.0], [9.0, 0.0, 10.0, 1.0], [0.0, 0.0, 1.8, 2.4], [6.0, 0.0, 7.2, 1.6],
                   [6.0, 6.0, 6.0, 8.0], [1.8, 2.4, 3.0, 4.0], [7.2, 1.6, 7.5, 2.0])
    assert fld.outside(lo, hi).tolist() == [True, False, True, True, False, False, False]
    assert fld.on_edge(lo, hi).tolist() == [False, True, False, False, True, True, True]


def test_the_start_grid_covers_the_disc():
    lo, hi = critical._grid(params(R=3.0, x0=(1.0, -1.0)), 2.0)
    assert len(lo) == 16 and lo.min(0).tolist() == [-3.0, -5.0] and hi.max(0).tolist() == [5.0, 3.0]
    np.testing.assert_array_equal(hi - lo, 2.0)


# --- the worst-case search ---------------------------------------------------------------------------------------------
def test_padded_sizes():
    assert [_padded(n) for n in (0, 1, 64, 65, 100, 128, 129, 4096)] == [64, 64, 64, 128, 128, 128, 256, 4096]


def test_call_mapped_evaluates_every_row_in_pieces():
    x, c = ca.SX.sym("x", 2), ca.SX.sym("c", 1)
    f = ca.Function("f", [x, c], [x * c, ca.sum1(x)])
    rows = np.column_stack([np.arange(5000.0), -np.arange(5000.0) / 2])
    a, b = call_mapped(f, [rows], [np.array([3.0])])
    assert a.shape == (5000, 2) and b.shape == (5000, 1)
    np.testing.assert_array_equal(a, 3.0 * rows)
    np.testing.assert_array_equal(b[:, 0], rows.sum(1))
    a, _ = call_mapped(f, [rows[:3]], [np.array([2.0])])
    np.testing.assert_array_equal(a, 2.0 * rows[:3])


def _pm(radii, dim=None):
    pm = object.__new__(refute.PointModel)
    pm.radii = np.asarray(radii, float)
    pm.dim = dim or 2 + 2 * len(radii)
    return pm


def test_project_clips_x_to_its_cell_and_each_error_into_its_disc():
    pm = _pm([1.0, 0.5, 0.25])
    z = np.array([[5.0, -5.0, 3.0, 4.0, 0.3, 0.4, 0.0, 0.25],
                  [0.5, 0.5, 0.6, 0.8, 0.0, -0.5, 0.1, 0.1]])
    lo, hi = np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[1.0, 1.0], [1.0, 1.0]])
    p = pm.project(z, lo, hi)
    np.testing.assert_allclose(p[0], [1.0, 0.0, 0.6, 0.8, 0.3, 0.4, 0.0, 0.25])  # (3, 4) onto the unit circle
    np.testing.assert_allclose(p[1], z[1])  # on or inside every disc: unchanged
    assert z[0, 0] == 5.0  # the input is not changed


def test_random_errors_fill_their_discs():
    pm = _pm([1.0, 0.5])
    e = pm.random_errors(np.random.default_rng(3), 20_000)
    assert e.shape == (20_000, 4)
    r1, r2 = np.linalg.norm(e[:, 0:2], axis=1), np.linalg.norm(e[:, 2:4], axis=1)
    assert r1.max() <= 1.0 and r2.max() <= 0.5 and r1.max() > 0.99 and r2.max() > 0.495
    # uniform on the disc: E r² = r_max²/2 (standard error ≈ 0.3/√n of it)
    assert np.mean(r1 ** 2) == pytest.approx(0.5, rel=0.02) and np.mean(r2 ** 2) == pytest.approx(0.125, rel=0.02)
    assert abs(np.mean(e[:, 0])) < 0.02 and abs(np.mean(e[:, 3])) < 0.01


def test_worst_velocities_attain_w():
    pm = _pm([0.0])
    pm.st = SimpleNamespace(gain=2.0, v_max=1.5, e_v=0.5)
    g = np.array([[3.0, 4.0], [0.0, 0.0]])
    gh = np.array([[1.0, 0.0], [1.0, 1.0]])
    s = np.array([[0.0, 2.0], [0.0, 0.0]])
    pm.values = lambda z: (g, gh, s)
    W, vh, ev = pm.worst_velocities(np.zeros((2, 4)))
    # W = −k g·ĝ + v_max ‖s‖ + e_v ‖g‖ = −2·3 + 1.5·2 + 0.5·5 = −0.5; the second: 0
    np.testing.assert_allclose(W, [-0.5, 0.0])
    np.testing.assert_allclose(vh, [[0.0, 1.5], [0.0, 0.0]])
    np.testing.assert_allclose(ev, [[0.3, 0.4], [0.0, 0.0]])


class ConcavePM:
    """W(z) = 1 − ‖x − c‖² − ‖e‖² (maximum 1 at x = c, zero error), its gradient exact."""

    def __init__(self, c, radii=(0.5,)):
        self.c = np.asarray(c, float)
        self.radii = np.asarray(radii, float)
        self.dim = 2 + 2 * len(radii)
        self.calls = 0

    def W(self, z):
        self.calls += 1
        d = z.copy()
        d[:, 0:2] -= self.c
        return 1.0 - np.sum(d * d, axis=1), -2.0 * d

    project = refute.PointModel.project
    random_errors = refute.PointModel.random_errors


def test_ascent_climbs_to_the_maximum_in_each_cell_and_never_loses_ground():
    pm = ConcavePM([0.3, 0.7])
    lo = np.array([[0.0, 0.0], [2.0, 0.0]])
    hi = np.array([[1.0, 1.0], [3.0, 1.0]])
    z, W = ascend(pm, lo, hi, np.random.default_rng(0), starts=3, iters=30)
    assert z.shape == (2, 4) and W.shape == (2,)
    np.testing.assert_allclose(z[0, 0:2], [0.3, 0.7], atol=1e-3)
    assert W[0] == pytest.approx(1.0, abs=1e-5)
    # the far cell: the best is its corner nearest c, (2, 0.7)
    np.testing.assert_allclose(z[1, 0:2], [2.0, 0.7], atol=5e-3)
    assert W[1] == pytest.approx(1.0 - 1.7 ** 2, abs=1e-4)
    assert np.all(z[:, 0:2] >= lo) and np.all(z[:, 0:2] <= hi) and np.linalg.norm(z[:, 2:4], axis=1).max() <= 0.5
    # no iteration: the best start (the centre, zero error, is one of them)
    z0, W0 = ascend(pm, lo, hi, np.random.default_rng(0), starts=1, iters=0)
    np.testing.assert_allclose(z0[:, 0:2], [[0.5, 0.5], [2.5, 0.5]])
    np.testing.assert_allclose(W0, [1.0 - 0.04 - 0.04, 1.0 - 2.2 ** 2 - 0.04])
    assert np.all(z0[:, 2:] == 0.0)
    _, W1 = ascend(pm, lo, hi, np.random.default_rng(0), starts=1, iters=1)
    assert np.all(W1 >= W0)


def test_ascent_with_w_undefined_everywhere_and_with_no_cells():
    pm = ConcavePM([0.0, 0.0])
    pm.W = lambda z: (np.full(len(z), np.nan), np.full(z.shape, np.nan))
    z, W = ascend(pm, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]), np.random.default_rng(0))
    assert W.tolist() == [-math.inf]
    z, W = ascend(pm, np.zeros((0, 2)), np.zeros((0, 2)), np.random.default_rng(0))
    assert z.shape == (0, 4) and W.shape == (0,)


class TracingPM(ConcavePM):
    """ConcavePM recording every z it is asked about."""

    def __init__(self, c, radii=(0.5,)):
        super().__init__(c, radii)
        self.seen = []

    def W(self, z):
        self.seen.append(z.copy())
        return super().W(z)


def test_ascent_starts_at_the_centre_and_uniformly_in_the_cell_with_admissible_errors():
    pm = TracingPM([0.0, 0.0], radii=(0.5, 0.25))
    m = 3000
    lo = np.tile([2.0, -1.0], (m, 1))
    hi = np.tile([4.0, 3.0], (m, 1))
    ascend(pm, lo, hi, np.random.default_rng(5), iters=0)
    assert len(pm.seen) == 1  # no iteration: only the starts
    z = pm.seen[0]
    assert z.shape == (2 * m, 6)  # two starts per cell by default
    np.testing.assert_array_equal(z[::2, 0:2], np.tile([3.0, 1.0], (m, 1)))  # the centre, with zero error
    assert np.all(z[::2, 2:] == 0.0)
    x = z[1::2, 0:2]
    assert np.all((x >= [2.0, -1.0]) & (x <= [4.0, 3.0]))
    np.testing.assert_allclose(x.mean(0), [3.0, 1.0], atol=0.06)  # uniform over the cell
    np.testing.assert_allclose(x.var(0), [4.0 / 12, 16.0 / 12], rtol=0.08)
    e1, e2 = np.linalg.norm(z[1::2, 2:4], axis=1), np.linalg.norm(z[1::2, 4:6], axis=1)
    assert e1.max() <= 0.5 and e2.max() <= 0.25 and e1.mean() > 0.3 and e2.mean() > 0.15


def test_each_ascent_step_moves_every_block_along_its_own_unit_gradient():
    """From the centre (zero error) of the cell [0, 2] × [0, 4], W = 1 − ‖x − c‖² − ‖e‖² with
    c = (1.5, 3): the first trial point is x + ½·(half the cell)·ĝ = (1, 2) + ½·(1, 2)·(0.5, 1)/‖·‖
    (the errors' gradients are zero: they stay), then the steps go on at that fraction or half it."""
    pm = TracingPM([1.5, 3.0], radii=(0.5,))
    lo, hi = np.array([[0.0, 0.0]]), np.array([[2.0, 4.0]])
    ascend(pm, lo, hi, np.random.default_rng(0), starts=1, iters=5)
    assert len(pm.seen) == 1 + 5  # the starts, then one evaluation per iteration
    g = np.array([0.5, 1.0]) / math.hypot(0.5, 1.0)
    np.testing.assert_allclose(pm.seen[1][0, 0:2], [1.0, 2.0] + 0.5 * np.array([1.0, 2.0]) * g)
    np.testing.assert_allclose(pm.seen[1][0, 2:4], [0.0, 0.0])
    # a step that does not improve is undone and its fraction halved: every trial is within the cell
    for zt in pm.seen[1:]:
        assert np.all(zt[:, 0:2] >= lo) and np.all(zt[:, 0:2] <= hi)
    # the errors move along their own unit gradient, scaled by their radius: from e = (0.1, 0) with
    # c at the centre, the x block stays (zero gradient) and e steps by ½·0.5 toward 0 … and is
    # projected back into its disc
    pm = TracingPM([1.0, 2.0], radii=(0.5,))
    pm.random_errors = lambda rng, n: np.tile([0.4, 0.0], (n, 1))
    ascend(pm, lo, hi, np.random.default_rng(0), starts=2, iters=1)
    np.testing.assert_allclose(pm.seen[1][1, 2:4], [0.4 - 0.25, 0.0])


def test_ascent_returns_the_best_of_each_cells_starts():
    """Two bumps: a low one at the cell's centre and a higher one in its corner; the centre's
    start climbs the low one, a random start the high one: the cell's best is the high one."""
    class TwoBumps(ConcavePM):
        def W(self, z):
            x = z[:, 0:2]
            a = np.exp(-np.sum((x - [1.0, 1.0]) ** 2, 1) / 0.05)
            b = 2.0 * np.exp(-np.sum((x - [1.9, 1.9]) ** 2, 1) / 0.05)
            grad = np.zeros_like(z)
            grad[:, 0:2] = (-2 / 0.05) * (a[:, None] * (x - [1.0, 1.0]) + b[:, None] * (x - [1.9, 1.9]))
            return a + b, grad

    pm = TwoBumps([0.0, 0.0])
    z, W = ascend(pm, np.array([[0.0, 0.0]]), np.array([[2.0, 2.0]]), np.random.default_rng(1), starts=40, iters=30)
    assert W[0] > 1.9 and np.linalg.norm(z[0, 0:2] - [1.9, 1.9]) < 0.05


def test_project_scales_a_short_error_onto_a_smaller_disc():
    pm = _pm([0.25])
    p = pm.project(np.array([[0.0, 0.0, 0.3, 0.4]]), np.zeros((1, 2)), np.ones((1, 2)))
    np.testing.assert_allclose(p[0, 2:4], [0.15, 0.2])  # norm 0.5 > 0.25: onto the circle


def test_call_mapped_with_one_output_and_an_empty_one():
    x = ca.SX.sym("x", 2)
    one = ca.Function("one", [x], [2 * x])
    (a,) = call_mapped(one, [np.arange(10.0).reshape(5, 2)], [])
    np.testing.assert_array_equal(a, 2 * np.arange(10.0).reshape(5, 2))
    empty = ca.Function("empty", [x], [x, ca.SX(0, 1)])
    a, e = call_mapped(empty, [np.ones((3, 2))], [])
    assert e.shape == (3, 0) and a.shape == (3, 2)


@pytest.fixture(scope="module")
def neighbour_setting():
    p = params(R=30.0, d_s=2.1, R_z=8.0, R_s=12.0)
    pl = params(R=28.0, d_s=2.6, R_z=8.0, R_s=12.0)
    return Setting(p, pl, offset=(0.0, 6.0), human=(0.0, 0.0), neighbours=((6.0, 0.0),), v_max=0.5, follow=True,
                   rho1=0.3, e_x=0.2, e_v=0.1, neighbour_error=0.15, gain=2.0)


def test_a_point_model_with_a_neighbour(neighbour_setting):
    pm = refute.PointModel(neighbour_setting)
    assert pm.dim == 8
    np.testing.assert_array_equal(pm.radii, [0.3, 0.2, 0.15])
    np.testing.assert_array_equal(pm.Yv, [6.0, 0.0])


def test_the_law_sees_the_estimates_where_the_errors_put_them(neighbour_setting):
    """ĝ (the law's gradient) depends only on the estimates x_i + e_i, x_h + e_h, y + e_Y: the same
    at (x, e) as at (x + e_i, 0) with the human and the neighbour moved by their errors."""
    st = neighbour_setting
    pm = refute.PointModel(st)
    x = np.array([[3.0, 5.0]])
    e = np.array([[0.1, -0.2, 0.05, 0.1, -0.1, 0.08]])
    _, gh, _ = pm.values(np.hstack([x, e]))
    from dataclasses import replace

    moved = refute.PointModel(replace(st, human=(0.05, 0.1), neighbours=((5.9, 0.08),)))
    _, gh2, _ = moved.values(np.hstack([x + [0.1, -0.2], np.zeros((1, 6))]))
    np.testing.assert_allclose(gh, gh2, rtol=1e-12, atol=1e-14)


def test_confirm_agrees_with_the_closed_loops_worst_case(neighbour_setting):
    """`confirm` (safety.barriers' V_i by central difference along the motion) and closed_loop's W
    (the symbolic derivative) are two computations of the same V̇ at the worst velocities: equal to
    the difference's accuracy at admissible points, with a neighbour that follows the human."""
    st = neighbour_setting
    pm = refute.PointModel(st)
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.uniform(-8, 8, 40), rng.uniform(2, 12, 40)])
    z = np.hstack([x, pm.random_errors(rng, 40)])
    W, vh, ev = pm.worst_velocities(z)
    ok = np.isfinite(W)
    assert ok.sum() >= 20
    fd = refute.confirm(st, z[ok], vh[ok], ev[ok])
    np.testing.assert_allclose(fd, W[ok], rtol=1e-5, atol=1e-7)
    still = refute.PointModel(type(st)(**{**st.__dict__, "follow": False}))
    W2, vh2, ev2 = still.worst_velocities(z[ok])
    np.testing.assert_allclose(refute.confirm(still.st, z[ok], vh2, ev2), W2, rtol=1e-5, atol=1e-7)
    assert not np.allclose(W2, W[ok])  # the neighbour's motion matters here


# --- verify: more of the B&B's wiring ------------------------------------------------------------------------------
def test_split_uses_each_groups_own_ratio_and_leaves_the_other_columns():
    """ρ₁ = 1, e_x = 0.5, cell 1, error sides max(1, r/2) = 1 and 1: a box whose e_h group is the
    widest relative to its limit (4 / 1) splits e_h; an x split leaves every error column as it is."""
    st = setting(rho1=1.0, e_x=0.5)
    res = Resolution(cell=1.0, initial=1.0)
    lo = np.array([[0.0, 0.0, -1.0, -1.0, -2.0, -2.0], [0.0, 0.0, -0.5, -0.5, -0.5, -0.5]])
    hi = np.array([[2.0, 2.0, 1.0, 1.0, 2.0, 2.0], [4.0, 4.0, 0.5, 0.5, 0.5, 0.5]])
    clo, chi, final = _split(lo, hi, st, res)
    assert not final.any()
    kids_0 = [(a, b) for a, b in zip(clo, chi) if a[0] == 0.0 and b[0] == 2.0 and a[2] == -1.0]
    # box 0: x ratio 2, e_i ratio 2, e_h ratio 4: e_h is halved, x and e_i kept
    assert len(kids_0) == 4 and all(np.all(a[:4] == lo[0, :4]) and np.all(b[:4] == hi[0, :4]) for a, b in kids_0)
    assert sorted((a[4], a[5]) for a, _ in kids_0) == [(-2.0, -2.0), (-2.0, 0.0), (0.0, -2.0), (0.0, 0.0)]
    kids_1 = [(a, b) for a, b in zip(clo, chi) if b[0] - a[0] == 2.0 and a[2] == -0.5]
    assert len(kids_1) == 4 and all(np.all(a[2:] == lo[1, 2:]) and np.all(b[2:] == hi[1, 2:]) for a, b in kids_1)
    # without e_x nothing of e_h is split; with a small e_x (< 1) it is
    st_small = setting(rho1=0.0, e_x=0.25)
    lo2 = np.array([[0.0, 0.0, 0.0, 0.0, -0.25, -0.25]])
    hi2 = np.array([[0.5, 0.5, 0.0, 0.0, 0.25, 0.25]])
    clo, chi, final = _split(lo2, hi2, st_small, Resolution(cell=0.5, initial=0.5, error=0.1))
    assert not final.any() and sorted(set(clo[:, 4].tolist())) == [-0.25, 0.0]


def test_law_undefined_keeps_the_workspace_edge_beside_a_neighbour():
    pV = params(R=20.0, d_s=1.0, d_s_human=1.0, R_z=3.0, R_s=5.0)
    pL = params(R=10.0, d_s=1.5, d_s_human=1.0, R_z=3.0, R_s=5.0)
    st = setting(pV, pL, human=(-5.0, 0.0), offset=(0.0, 3.0), neighbours=((5.0, -5.0),), rho1=1.0)
    lo = np.array([[9.5, 0.0], [0.0, 0.0]])
    assert law_undefined(st, lo, lo).tolist() == [True, False]  # beyond R_law − ρ₁ = 9, far from the neighbour


class RefutingEvaluator(FakeEvaluator):
    """Proved where x < −1; every other box's centre has W = −1 (no counterexample there), and the
    final search finds W ≥ 0 in the boxes right of x = 1."""


def _bnb_full(monkeypatch, prune=False, rng=None, rho1=0.0):
    st = setting(params(R=4.0, R_z=1.0, R_s=2.0, d_s=0.5, d_s_human=0.5), human=(-3.0, 0.0), offset=(3.0, 0.0),
                 rho1=rho1)
    U = lambda c: np.where(c[:, 0] < -1.0, -1.0, 0.0)  # noqa: E731
    seen = {}

    def ascend(pm, lo, hi, rng):
        seen.setdefault("rngs", set()).add(id(rng))
        c = 0.5 * (lo + hi)
        z = np.hstack([c, np.zeros((len(lo), 4))])
        # W = 0 exactly right of x = 1: no decrease there (V̇ < 0 is strict), so a candidate to confirm
        return z, np.where(c[:, 0] > 1.0, 0.0, -1.0)

    class PM:
        def worst_velocities(self, z):
            # a box centre beyond x = 2.5 is a counterexample at once; the final search finds more
            W = np.where(z[:, 0] > (1.0 if seen.get("final") else 2.5), 1.0, -1.0)
            return W, np.zeros((len(z), 2)), np.zeros((len(z), 2))

    def evaluator(s):
        ev = FakeEvaluator(s, U)
        ev.pm = PM()
        return ev

    monkeypatch.setattr(verify, "_Evaluator", evaluator)
    monkeypatch.setattr(verify, "ascend", ascend)
    monkeypatch.setattr(verify, "confirm", lambda st_, z, vh, ev: np.ones(len(z)))
    monkeypatch.setattr(verify, "nothing_to_refute", lambda s: False)  # the fake W is not −k‖∇V_i‖²
    real_final = verify._final_leaves

    def final(ev, *a, **k):
        seen["final"] = True
        ev.pm = PM()
        try:
            return real_final(ev, *a, **k)
        finally:
            seen["final"] = False

    monkeypatch.setattr(verify, "_final_leaves", final)
    r = verify.verify_decrease(st, Resolution(cell=0.5, initial=2.0), rng=rng, prune=prune)
    return r, seen


def test_final_leaves_are_refuted_where_the_worst_case_search_confirms_a_point(monkeypatch):
    rng = np.random.default_rng(9)
    r, seen = _bnb_full(monkeypatch, rng=rng, rho1=0.25)
    assert seen["rngs"] == {id(rng)}  # the caller's generator reaches the search
    refuted = r.boxes[r.status == P("refuted")]
    assert len(refuted) and np.all(refuted[:, 2] > 1.0)
    # boxes whose centres lie left of 2.5 are refuted by the final search alone (its W = 0 candidates)
    assert np.any(0.5 * (refuted[:, 0] + refuted[:, 2]) < 2.5)
    assert r.count("proved") > 0 and len(r.counterexamples) == len(refuted)
    # every leaf the law may be undefined in is marked so, and only those
    # (a box where the law is defined has no such child: what meets the annuli, its parent meets)
    und = law_undefined(r.setting, r.boxes[:, 0:2], r.boxes[:, 2:4])
    assert und.any() and np.array_equal(r.status == P("undefined"), und)
    assert np.all(r.boxes[und, 2] - r.boxes[und, 0] <= 0.5)  # refined in x down to the cell


def test_prune_leaves_boxes_inside_the_farthest_counterexample_unrefined(monkeypatch):
    full, _ = _bnb_full(monkeypatch)
    pruned, _ = _bnb_full(monkeypatch, prune=True)
    assert pruned.rho_certified == full.rho_certified
    assert pruned.n_evaluated < full.n_evaluated
    r_ref = pruned.rho_refuted
    assert r_ref > 0
    inside = _far_dist(pruned.boxes, pruned.setting.goal) <= r_ref
    open_ = (pruned.status == P("undecided")) | (pruned.status == P("edge"))
    sides = pruned.boxes[:, 2] - pruned.boxes[:, 0]
    assert np.any(inside & open_ & (sides > 0.5))  # left at a coarser size than the cell


def test_dense_cross_check_samples_the_cells_and_the_error_discs(monkeypatch):
    seen = {}

    class Ev:
        def __init__(self, st):
            pass

        def point_values(self, x, ei, eh, eY):
            seen.update(x=x, ei=ei, eh=eh, eY=eY)
            W = np.where(x[:, 0] > 1.0, 1.0, -1.0)
            return W, None, None

    monkeypatch.setattr(verify, "_Evaluator", Ev)
    st = setting(params(R=10.0), human=(-3.0, 0.0), offset=(3.0, 0.0), rho1=0.5, e_x=0.25,
                 neighbours=((0.0, 5.0),), neighbour_error=0.125)
    r = DecreaseResult(st, Resolution(), np.array([[-2.0, -2.0, 0.0, 2.0], [0.0, -2.0, 2.0, 2.0]]),
                       np.array([P("proved"), P("refuted")]))
    out = verify.dense_cross_check(r, n=4000)
    assert set(out) == {"samples", "nonneg", "nonneg_in_proved_cells", "farthest_nonneg", "closest_nonneg",
                        "nonneg_beyond_certified_rho"}
    e1, e2, e3 = (np.linalg.norm(seen[k][:, 0:2], axis=1) for k in ("ei", "eh", "eY"))
    assert e1.max() <= 0.5 and e2.max() <= 0.25 and e3.max() <= 0.125
    assert np.mean(e1 ** 2) == pytest.approx(0.125, rel=0.05) and np.mean(e2 ** 2) == pytest.approx(0.03125, rel=0.05)
    assert np.all(np.abs(seen["ei"]) <= 0.5)  # both components within the disc
    x = seen["x"]
    assert np.all((x >= [-2.0, -2.0]) & (x <= [2.0, 2.0])) and abs(np.mean(x[:, 0] > 0) - 0.5) < 0.05
    assert out["samples"] == 4000 and out["nonneg"] == int(np.sum(x[:, 0] > 1.0))
    assert out["nonneg_in_proved_cells"] == 0
    d = np.linalg.norm(x[x[:, 0] > 1.0] - st.goal, axis=1)
    assert out["farthest_nonneg"] == pytest.approx(d.max()) and out["closest_nonneg"] == pytest.approx(d.min())
    again = verify.dense_cross_check(r, n=4000)
    assert again == out  # the default generator is seeded: the same samples


def test_exhaust_takes_more_than_one_batch_of_boxes():
    fld = LinearField([[1.0, 0.0], [0.0, 1.0]], [-50.0, -50.0])  # its zero outside every box: all excluded
    k = np.arange(5000, dtype=float)
    lo = np.column_stack([k, np.zeros(5000)])
    ex = exhaust(fld, lo, lo + 0.5, min_side=0.25, budget=100_000)
    assert ex.evaluated == 5000 and ex.unresolved.shape == (0, 4) and ex.unique == []
    # two batches of g and H over the boxes; every box is excluded there, so no centre is evaluated
    assert fld.calls == 2


def test_enclosures_touching_on_the_left_or_below_are_the_same_zero():
    a = [0.0, 0.0, 1.0, 1.0]
    assert _overlap(a, [-1.0, 0.0, 0.0, 1.0]) and _overlap(a, [0.0, -1.0, 1.0, 0.0])
    assert not _overlap(a, [-1.0, 0.0, -1e-12, 1.0])


@pytest.fixture(scope="module")
def lone_field():
    p = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1)
    return p, critical._Field(p, (0.0, 3.0), (0.0, 0.0), np.zeros((0, 2)))


def _fd_hessian(p, x):
    """∂g/∂x by central differences of safety.barriers' gradient (independent of closed_loop)."""
    from safety.barriers import value_and_gradient

    h, H = 1e-5, np.zeros((2, 2))
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        gp = value_and_gradient((x + e)[None], np.zeros(2), np.array([[0.0, 3.0]]), p)[1][0]
        gm = value_and_gradient((x - e)[None], np.zeros(2), np.array([[0.0, 3.0]]), p)[1][0]
        H[:, k] = (gp - gm) / (2 * h)
    return np.linalg.eigvalsh(0.5 * (H + H.T))


@pytest.mark.parametrize("r, kind", [(0.3, "minimum"), (0.6, "saddle"), (2.0, "maximum")])
def test_an_uncertified_candidate_is_typed_by_its_float_hessian(lone_field, r, kind):
    """Above the lone robot's goal (0, 3): at 0.3 m both eigenvalues are positive but below 1 (a
    minimum), at 0.6 m of both signs, at 2 m both negative; as the difference Hessian says."""
    p, fld = lone_field
    x = np.array([0.0, 3.0 + r])
    c = _candidates(fld, 4, "law", [x])[0]
    ev = _fd_hessian(p, x)
    np.testing.assert_allclose(c["eigenvalues_float"], ev, rtol=1e-5, atol=1e-8)
    assert c["type_float"] == kind
    if kind == "minimum":
        assert 0 < min(ev) < 1
    assert set(c) == {"robot", "field", "human", "centre", "distance_to_goal", "distance_to_human", "type_float",
                      "eigenvalues_float", "gradient_norm", "why_uncertified"}
    assert (c["robot"], c["field"], c["centre"]) == (4, "law", x.tolist())
    assert c["distance_to_goal"] == pytest.approx(r) and c["distance_to_human"] == pytest.approx(3.0 + r)
    assert c["why_uncertified"] == ("Hessian nearly singular: no box x̃ ± r (r = 1e-11 … 1e-3 m) passes the "
                                    "Krawczyk test")


# --- the critical-point search's summaries and small helpers, on boxes with unequal sides ------------------------------
def test_a_box_is_measured_from_the_human_and_the_goal_by_its_own_corners():
    """The box x ∈ [1, 3], y ∈ [2, 5]: from the human at the origin its nearest corner is (1, 2) (√5)
    and its farthest (3, 5) (√34); from the goal (10, 10), nearest (7, 5) away (√74), farthest (9, 8)
    (√145); its area 2 × 3 = 6, with the unit box beside it 7."""
    box = np.array([[1.0, 2.0, 3.0, 5.0]])
    ex = Exhaustion([], box, 0, False, np.array([10.0, 10.0]), np.zeros(2), 0.25, 10.0, np.zeros(1, bool))
    w = ex._where(box)
    assert w["boxes"] == 1 and w["area"] == 6.0
    assert w["distance_to_human"] == [pytest.approx(math.sqrt(5)), pytest.approx(math.sqrt(34))]
    assert w["distance_to_goal"] == [pytest.approx(math.sqrt(74)), pytest.approx(math.sqrt(145))]
    two = np.vstack([box, [[0.0, 0.0, 1.0, 1.0]]])
    assert ex._where(two)["area"] == 7.0 and ex._where(two)["boxes"] == 2
    assert ex._where(np.zeros((0, 4))) is None


def test_a_box_is_at_the_goal_when_its_farthest_corner_is_within_the_goal_radius():
    """The box [1, 3] × [2, 5] from the goal (4, 6): farthest corner (1, 2), 3-4-5: 5 m."""
    box = np.array([[1.0, 2.0, 3.0, 5.0]])
    at = lambda r: Exhaustion([], box, 0, False, np.array([4.0, 6.0]), np.zeros(2), r, 1.0,  # noqa: E731
                              np.zeros(1, bool))._at_goal()
    assert at(5.0).tolist() == [True] and at(4.8).tolist() == [False]


def test_the_exhaustions_summary_counts_the_unresolved_area_and_names_every_part():
    box = np.array([[1.0, 2.0, 3.0, 5.0]])  # far from the goal (100, 100): 6 m² unresolved, interior
    ex = Exhaustion([], box, 4, True, np.array([100.0, 100.0]), np.zeros(2), 0.25, 50.0, np.zeros(1, bool),
                    covered=3, covered_area=0.5)
    s = ex.summary()
    assert s["unresolved_area"] == 6.0 and s["complete"] is False
    assert s["budget_exhausted"] is True and s["covered_by_certified_zeros"] == {"boxes": 3, "area": 0.5}
    assert s["goal_ball"] == "unresolved boxes within 0.25 m of the goal hold its own degenerate zero"
    assert s["note"].startswith("every box of the searched cells holds no zero, exactly one certified zero, or is "
                                "unresolved (listed; a zero certified only to exist, on the mirror line, stays in its "
                                "unresolved boxes: the rest of them may hold other zeros); boxes inside a certified "
                                "zero's uniqueness box hold no other zero (covered_by_certified_zeros); the rest of the "
                                "domain was excluded by the decrease region's proved cells (V̇ < 0 there implies ∇V ≠ 0)")
    # only boxes on the domain's edge left: still not complete
    edge = Exhaustion([], box, 4, False, np.array([100.0, 100.0]), np.zeros(2), 0.25, 50.0, np.ones(1, bool))
    assert edge.summary()["complete"] is False and edge.summary()["unresolved_where"] is None


def test_the_search_summary_counts_zeros_certified_unique_apart_from_those_only_shown_to_exist():
    pts = [SimpleNamespace(certificate=KRAWCZYK), SimpleNamespace(certificate=KRAWCZYK),
           SimpleNamespace(certificate=SIGN_CHANGE)]
    s = CriticalSearch(points=pts, evaluated=3, symmetry_line=[[0.0, 0.0], [0.0, 3.0]]).summary()
    assert s["certified_unique"] == 2 and s["certified_exist_only"] == 1 and s["certified"] == 3
    assert s["symmetry_line"] == [[0.0, 0.0], [0.0, 3.0]]
    assert s["method"] == ("Levenberg–Marquardt from the starts (and from the centre of every box the exhaustive "
                           "pass left), each zero certified unique in its enclosure by Krawczyk, or, on the exact "
                           "mirror line of V_i where no Krawczyk box passes, to exist by a certified sign change of "
                           "the gradient along the line (uniqueness off the line and type not proved)")
    assert s["note"] == "not an exhaustive search: zeros whose basin holds no start may be missing"


def test_a_point_is_inside_an_enclosure_up_to_the_pad_on_each_side():
    """The enclosure [1, 3] × [2, 5] with a pad of 0.25 (exact in binary): each edge ± the pad."""
    enc = [1.0, 2.0, 3.0, 5.0]
    inside = lambda x, y, pad=0.25: critical._inside(np.array([x, y]), enc, pad)  # noqa: E731
    assert inside(2.0, 3.0)
    for x, y in [(0.75, 3.0), (3.25, 3.0), (2.0, 1.75), (2.0, 5.25)]:  # on each padded edge: inside
        assert inside(x, y), (x, y)
    for x, y in [(0.5, 3.0), (3.5, 3.0), (2.0, 1.5), (2.0, 5.5)]:  # beyond it
        assert not inside(x, y), (x, y)
    assert not inside(10.0, 3.0) and not inside(2.0, 10.0)  # one coordinate out is out
    assert critical._inside(np.array([3.0 + 1e-6, 5.0 + 1e-6]), enc)  # the default pad: a micrometre
    assert not critical._inside(np.array([3.0 + 3e-6, 3.0]), enc)


def test_box_pairs_become_two_float_arrays_of_corners():
    lo, hi = critical._boxes_of([([0, 1], [2, 3]), ([4, 5], [6, 7])])
    assert lo.dtype == float and hi.dtype == float
    np.testing.assert_array_equal(lo, [[0.0, 1.0], [4.0, 5.0]])
    np.testing.assert_array_equal(hi, [[2.0, 3.0], [6.0, 7.0]])
    lo, hi = critical._boxes_of(iter([]))
    assert lo.shape == (0, 2) and hi.shape == (0, 2)


def test_a_point_of_the_mirror_line_is_boxed_exactly():
    """a + t (b − a) with a = (1, 2), b = (3, 6): t = 1/2 is (2, 4), a float point; t = 1/3 is
    (5/3, 10/3), boxed by the two floats around each coordinate."""
    from fractions import Fraction

    a, b = (Fraction(1), Fraction(2)), (Fraction(3), Fraction(6))
    lo, hi = critical._on_line(a, b, Fraction(1, 2))
    assert lo.tolist() == [2.0, 4.0] and hi.tolist() == [2.0, 4.0]
    lo, hi = critical._on_line(a, b, Fraction(1, 3))
    for k, exact in enumerate((Fraction(5, 3), Fraction(10, 3))):
        assert Fraction(lo[k]) < exact < Fraction(hi[k]) and math.nextafter(lo[k], math.inf) == hi[k]
