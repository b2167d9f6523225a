"""Every zero of the lone robot's field is certified: the zeros on the line through the human and the
goal — found by a one-dimensional root search of ∂V_i/∂y in the transcription (tests/paper_reference.py;
∂V_i/∂x = 0 on that line by symmetry, checked there too) — are five besides the goal, four certified
unique by Krawczyk with their type, the ridge saddle behind the human (its Hessian's second eigenvalue
~1e-16, below double precision) to exist by a sign change on the mirror line; and `complete` is false
exactly when boxes are left."""

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from analysis.certify.critical import KRAWCZYK, SIGN_CHANGE, find_critical_points
from analysis.certify.verify import Resolution, Setting, verify_decrease
from safety.params import BarrierParams

P = BarrierParams(R=29.0, x0=(0.0, 0.0), d_s=2.1)  # Section V-A's numbers, W_c centred on the human
OFFSET = (0.0, 3.0)


def _dVdy(y: float) -> float:
    def V(u):
        return ref.V_i((0.0, u), (0.0, 0.0), OFFSET, [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    return float(mp.diff(V, mp.mpf(y)))


def _reference_zeros() -> list[float]:
    """Sign changes of ∂V/∂y on the axis (inside W_c, outside the human's disc, off the goal), refined."""
    ys = np.concatenate([np.arange(-P.R + 0.02, -P.d_s - 1e-3, 0.02), np.arange(P.d_s + 0.02, P.R - 0.02, 0.02)])
    d = np.array([_dVdy(y) for y in ys])
    out = []
    for k in np.flatnonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0):
        if ys[k + 1] - ys[k] > 0.05:  # across the human's disc
            continue
        y = float(mp.findroot(_dVdy, (ys[k], ys[k + 1]), solver="bisect", tol=1e-20))
        if abs(y - 3.0) > 0.05:  # the goal itself (a degenerate minimum)
            out.append(y)
    return out


@pytest.fixture(scope="module")
def search():
    st = Setting(params_V=P, params_law=P, offset=OFFSET, human=(0.0, 0.0))
    r = verify_decrease(st, Resolution(), np.random.default_rng(0))
    cells = r.boxes[r.status != 0]
    return find_critical_points(P, 0, np.array(OFFSET), np.zeros(2), np.zeros((0, 2)), cells=cells)


def _d2V(y: float, a: tuple[int, int]) -> float:
    def V(u, w):
        return ref.V_i((u, w), (0.0, 0.0), OFFSET, [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    return float(mp.diff(V, (mp.mpf(0), mp.mpf(y)), a))


def test_every_zero_on_the_axis_is_certified(search):
    zeros = _reference_zeros()
    assert len(zeros) == 5, zeros
    for y in zeros:  # the symmetry the sign-change certificate rests on, in the transcription
        assert abs(ref.grad_V_i((0.0, y), (0.0, 0.0), OFFSET, [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)[0]) < 1e-30
    enc = np.array([p.enclosure for p in search.points])
    for y in zeros:
        x = np.array([0.0, y])
        [k] = np.flatnonzero(np.all((enc[:, :2] <= x + 1e-12) & (x - 1e-12 <= enc[:, 2:]), axis=1))
        p = search.points[k]
        assert max(p.enclosure[2] - p.enclosure[0], p.enclosure[3] - p.enclosure[1]) < 1e-9  # tight
        # the transcription's Hessian at its zero: both eigenvalues (the axes, by symmetry) and its type
        hxx, hyy = _d2V(y, (2, 0)), _d2V(y, (0, 2))
        if abs(hxx) < 1e-12:  # the ridge saddle behind the human: no box can decide it
            assert p.certificate == SIGN_CHANGE and p.type == "undetermined", p
            assert hyy < 0 and "not a minimum" in p.note
        else:
            expect = "saddle" if hxx * hyy < 0 else "minimum" if hxx > 0 else "maximum"
            assert p.certificate == KRAWCZYK and p.type == expect, (y, hxx, hyy, p)
    # every certified point is one of them, each once
    assert len(search.points) == 5
    assert sorted(round(p.centre[1], 6) for p in search.points) == sorted(round(y, 6) for y in zeros)
    assert search.summary()["certified_exist_only"] == 1 and search.summary()["certified_unique"] == 4


def test_complete_only_when_no_box_is_left(search):
    s = search.summary()
    left = s["unresolved_where"] is not None or s["unresolved_edge_band"] is not None
    assert s["complete"] is (not left)
    assert not s["complete"] and s["unresolved_area"] > 0
    if s["unresolved_where"]:
        a, b = s["unresolved_where"]["distance_to_human"]
        assert 0 <= a <= b <= P.R + 1
