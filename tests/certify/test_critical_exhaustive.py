"""The exhaustive pass of the critical-point search never excludes a real zero: every zero of the lone
robot's field on the line through the human and the goal — found by a one-dimensional root search of
∂V_i/∂y in the transcription (tests/paper_reference.py; ∂V_i/∂x = 0 on that line by symmetry) — lies in
a certified enclosure or in a box the search reports unresolved, and `complete` is false exactly when
boxes are left."""

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from analysis.certify.critical import find_critical_points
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


def test_every_zero_on_the_axis_is_certified_or_left_unresolved(search):
    zeros = _reference_zeros()
    assert len(zeros) >= 4
    enc = np.array([p.enclosure for p in search.points])
    un = search.exhaustion.unresolved
    for y in zeros:
        x = np.array([0.0, y])
        certified = bool(len(enc)) and np.any(np.all((enc[:, :2] <= x + 1e-9) & (x - 1e-9 <= enc[:, 2:]), axis=1))
        unresolved = np.any(np.all((un[:, :2] <= x) & (x <= un[:, 2:]), axis=1))
        assert certified or unresolved, y
    # every certified point is one of them (the transcription's zero within its enclosure's size)
    for p in search.points:
        assert abs(p.centre[0]) < 1e-6 and min(abs(p.centre[1] - y) for y in zeros) < 1e-6
    assert len(search.points) >= 3


def test_complete_only_when_no_box_is_left(search):
    s = search.summary()
    left = s["unresolved_where"] is not None or s["unresolved_edge_band"] is not None
    assert s["complete"] is (not left)
    assert not s["complete"] and s["unresolved_area"] > 0
    if s["unresolved_where"]:
        a, b = s["unresolved_where"]["distance_to_human"]
        assert 0 <= a <= b <= P.R + 1
