"""The neighbour tube: a robot's decrease verified for every position of its neighbour within τ of
the neighbour's goal.  Sound against the transcription (tests/paper_reference.py) with neighbour
positions sampled in the tube, never proving more than with the neighbour pinned, and stated in the
certificate's scope."""

import math

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from analysis.certify.certify import certify, scope_lines
from analysis.certify.verify import Resolution, Setting, verify_decrease
from analysis.scenario import load_scenario
from safety.params import BarrierParams

P = BarrierParams(R=12.0, x0=(0.0, 0.0), d_s=2.1)
HUMAN, OFFSET, NB, VMAX, TAU = (0.0, 0.0), (0.0, 4.0), (4.0, 4.0), 0.05, 0.5
RES = Resolution(cell=0.5, initial=2.0, max_boxes=8000)


def _setting(tau):
    return Setting(params_V=P, params_law=P, offset=OFFSET, human=HUMAN, neighbours=(NB,), v_max=VMAX,
                   neighbour_tube=tau)


def _reference_W(x, y) -> float:
    """−‖g‖² + v_max‖s‖ with s the derivative of V_i along a common translation of x_i, x_h, x_j."""
    def V(a, b, e1, e2):
        return ref.V_i((a + e1, b + e2), (HUMAN[0] + e1, HUMAN[1] + e2), OFFSET, [(y[0] + e1, y[1] + e2)], P.R,
                       P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    a, b = mp.mpf(x[0]), mp.mpf(x[1])
    g = [mp.diff(lambda u: V(u, b, 0, 0), a), mp.diff(lambda u: V(a, u, 0, 0), b)]
    s = [mp.diff(lambda e: V(a, b, e, 0), 0), mp.diff(lambda e: V(a, b, 0, e), 0)]
    return float(-(g[0] ** 2 + g[1] ** 2) + VMAX * mp.sqrt(s[0] ** 2 + s[1] ** 2))


@pytest.fixture(scope="module")
def pinned_and_tube():
    return verify_decrease(_setting(0.0), RES), verify_decrease(_setting(TAU), RES)


def test_a_tube_never_proves_more_than_the_pinned_neighbour(pinned_and_tube):
    pinned, tube = pinned_and_tube
    assert tube.areas()["proved"] <= pinned.areas()["proved"] + 1e-9
    assert tube.areas()["proved"] > 0


def test_proved_cells_hold_for_every_neighbour_position_in_the_tube(pinned_and_tube):
    _, tube = pinned_and_tube
    rng = np.random.default_rng(3)
    cells = tube.boxes[tube.status == 0]
    pick = cells[rng.choice(len(cells), size=120)]
    x = pick[:, :2] + rng.random((120, 2)) * (pick[:, 2:] - pick[:, :2])
    r, a = TAU * np.sqrt(rng.random(120)), 2 * math.pi * rng.random(120)
    y = np.asarray(NB) + np.column_stack([r * np.cos(a), r * np.sin(a)])
    ok = [np.linalg.norm(p - q) > P.d_s and np.linalg.norm(p) < P.R for p, q in zip(x, y)]  # states only
    W = [_reference_W(p, q) for p, q, o in zip(x, y, ok) if o]
    assert len(W) > 100 and max(W) < 0


def test_the_scope_states_the_tube_and_what_it_implies_for_the_team():
    sc = load_scenario("paper-sim-consistent")
    cert = certify(sc, resolution=Resolution(cell=2.0, initial=4.0, max_boxes=200), human_positions=np.zeros((1, 2)),
                   bar=False, measure=False, neighbour_tube=0.4, worst_budget=50, human_source="test")
    s = cert["scope"]
    assert s["neighbour_tube"] == 0.4 and "within τ = 0.4 m of its goal" in s["neighbours"]
    assert "outside its tube voids" in s["team"]
    assert any("team:" in line for line in scope_lines(s))


# --- pinned by mutation testing: the tube and the estimates' discs are two-sided --------------
def _robust_setting(tau):
    return Setting(params_V=P, params_law=P, offset=OFFSET, human=HUMAN, neighbours=(NB,), v_max=VMAX,
                   neighbour_tube=tau, rho1=0.3, e_x=0.2, e_v=0.1, neighbour_error=0.25)


def test_the_interval_inputs_hold_every_neighbour_in_its_tube_and_every_estimate_in_its_disc():
    """The closed loop's interval inputs over a box: the true neighbour anywhere within τ of its
    position, on both sides of each axis, and its estimate within τ + the neighbour error."""
    from analysis.certify.verify import _Evaluator

    ev = _Evaluator(_robust_setting(TAU))
    lo, hi = np.array([[1.0, 1.0, -0.1, -0.1, -0.1, -0.1]]), np.array([[1.5, 1.5, 0.1, 0.1, 0.1, 0.1]])
    inputs = ev._inputs(lo, hi, point_neighbours=False)
    (y_lo, y_hi), (yh_lo, yh_hi) = inputs[3], inputs[6]
    np.testing.assert_allclose(y_lo[:, 0], np.asarray(NB) - TAU)
    np.testing.assert_allclose(y_hi[:, 0], np.asarray(NB) + TAU)
    np.testing.assert_allclose(yh_lo[:, 0], np.asarray(NB) - TAU - 0.25)
    np.testing.assert_allclose(yh_hi[:, 0], np.asarray(NB) + TAU + 0.25)


def test_the_tubes_bound_is_above_the_bound_at_every_corner_of_the_tube():
    """The upper bound of W over a box with the neighbour anywhere in its tube is at least the bound
    with the neighbour pinned at each of the tube's four outermost axis points (an enclosure of a
    larger set, the pinned neighbour's estimate disc inside the tube's): a tube shifted to one side,
    or one missing a side, is below one of them."""
    from analysis.certify.verify import _Evaluator

    lo, hi = np.array([[0.5, 3.0, -0.05, -0.05, -0.05, -0.05]]), np.array([[0.75, 3.25, 0.05, 0.05, 0.05, 0.05]])
    tube = _Evaluator(_robust_setting(TAU)).upper_bound(lo, hi)[0][0]
    for dx, dy in ((TAU, 0.0), (-TAU, 0.0), (0.0, TAU), (0.0, -TAU)):
        moved = Setting(params_V=P, params_law=P, offset=OFFSET, human=HUMAN, neighbours=((NB[0] + dx, NB[1] + dy),),
                        v_max=VMAX, rho1=0.3, e_x=0.2, e_v=0.1, neighbour_error=0.25)  # its estimate's disc inside the tube's
        pinned = _Evaluator(moved).upper_bound(lo, hi)[0][0]
        assert np.isfinite(tube) and tube >= pinned - 1e-12, (dx, dy, tube, pinned)
