"""Worst-case counterexamples: the search over every admissible error finds a larger V̇ than the
zero-error evaluation, nearly as large as brute force over the error discs (the reference uses
safety.barriers' gradient and its own V̇ formula), and every reported point is confirmed."""

import numpy as np
import pytest

from analysis.certify.refute import PointModel, ascend, ascent_draws, confirm
from analysis.certify.verify import Resolution, Setting, verify_decrease
from safety.barriers import value_and_gradient
from safety.params import BarrierParams

P = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1)
PL = P.with_(R=27.66, d_s=2.5)
ST = Setting(params_V=P, params_law=PL, offset=(0.0, 3.0), human=(0.0, 0.0), rho1=1.342, e_x=0.7, e_v=0.14)


def _vdot_reference(x, e_i, e_h):
    """V̇ = ∇V·(v̂_h − ∇V|_X̂) + ∇_{x_h}V·v_h, maximised over ‖v_h‖ = 0 (static) and ‖ε_v‖ ≤ e_v:
    −∇V·∇V|_X̂ + e_v‖∇V‖, with safety.barriers' gradients."""
    _, g = value_and_gradient(x[None], np.zeros(2), np.array([[0.0, 3.0]]), P)
    _, gh = value_and_gradient((x + e_i)[None], e_h, np.array([[0.0, 3.0]]), PL)
    return float(-g[0] @ gh[0] + ST.e_v * np.linalg.norm(g[0]))


def _disc(r, n):
    a, rr = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(0, r, 5))
    return np.column_stack([(rr * np.cos(a)).ravel(), (rr * np.sin(a)).ravel()])


@pytest.mark.parametrize("x", [(0.0, 5.0), (3.5, 4.0), (-2.0, 5.0)])  # law defined for every error
def test_ascent_beats_zero_error_and_matches_brute_force(x):
    x = np.asarray(x)
    pm = PointModel(ST)
    z, W = ascend(pm, x[None], x[None], np.random.default_rng(0), starts=4, iters=12)
    zero = _vdot_reference(x, np.zeros(2), np.zeros(2))
    brute = max(_vdot_reference(x, ei, eh) for ei in _disc(ST.rho1, 12) for eh in _disc(ST.e_x, 8))
    assert W[0] >= zero  # the worst case over the errors is at least the zero-error value
    assert brute > zero + 1e-4  # ... and here it matters
    assert W[0] >= brute - 0.02 * abs(brute)  # nearly the brute-force maximum (a grid: a lower bound) ...
    assert W[0] <= _vdot_reference(x, z[0, 2:4], z[0, 4:6]) + 1e-9  # ... and attained at admissible errors
    assert np.linalg.norm(z[0, 2:4]) <= ST.rho1 + 1e-12 and np.linalg.norm(z[0, 4:6]) <= ST.e_x + 1e-12


def test_counterexamples_carry_their_errors_and_are_confirmed():
    """Four robots: every counterexample names its own, human and neighbours' errors (admissible),
    and an independent central difference of safety.barriers' V_i confirms V̇ ≥ 0 there."""
    Y = ((-3.0, 0.0), (0.0, -3.0), (3.0, 0.0))
    st = Setting(params_V=P, params_law=PL, offset=(0.0, 3.0), human=(0.0, 0.0), neighbours=Y, rho1=0.6, e_x=0.3,
                 e_v=0.3, v_max=0.5)
    r = verify_decrease(st, Resolution(cell=1.0, initial=4.0, max_boxes=600))
    assert r.counterexamples
    pm = PointModel(st)
    for c in r.counterexamples[:20]:
        assert len(c.e_Y) == 3 and all(np.linalg.norm(e) <= st.rho1 + 1e-12 for e in c.e_Y)
        assert np.linalg.norm(c.e_i) <= st.rho1 + 1e-12 and np.linalg.norm(c.e_h) <= st.e_x + 1e-12
        z = np.concatenate([c.x, c.e_i, c.e_h, np.ravel(c.e_Y)])[None]
        fd = confirm(st, z, np.asarray(c.v_h)[None], np.asarray(c.eps_v)[None])[0]
        assert fd >= -1e-9 and fd == pytest.approx(c.W, rel=1e-5, abs=1e-7)
        assert pm.worst_velocities(z)[0][0] == pytest.approx(c.W, rel=1e-12)


def test_every_point_the_ascent_returns_lies_in_its_cell_with_admissible_errors():
    """A counterexample refutes the cell it lies in: whatever direction W rises in, the ascent keeps
    x_i inside its own cell (both faces) and every error inside its disc."""
    x = np.arange(-6.0, 6.0, 1.5)
    lo = np.array([(a, b) for a in x for b in x])
    hi = lo + 0.75
    pm = PointModel(ST)
    z, W = ascend(pm, lo, hi, np.random.default_rng(3), starts=3, iters=8)
    assert np.isfinite(W).any()
    assert np.all(z[:, 0:2] >= lo) and np.all(z[:, 0:2] <= hi)
    assert np.all(np.linalg.norm(z[:, 2:4], axis=1) <= ST.rho1 * (1 + 1e-12))
    assert np.all(np.linalg.norm(z[:, 4:6], axis=1) <= ST.e_x * (1 + 1e-12))
    # W rises out of some cells through their upper faces: the ascent pressed against them
    assert np.any(np.isclose(z[:, 0:2], hi)) and np.any(np.isclose(z[:, 0:2], lo))


@pytest.mark.parametrize("m, starts", [(1, 2), (7, 2), (5, 3)])
def test_skipping_the_ascent_leaves_the_random_stream_where_the_ascent_would(m, starts):
    """A region that skips the search (nothing to find) draws what the ascent would have drawn, so
    every later region and worst case of the run gets the numbers it got before."""
    pm = PointModel(ST)
    lo = np.column_stack([np.arange(m, dtype=float), np.full(m, 4.0)])
    searched, skipped = np.random.default_rng(11), np.random.default_rng(11)
    ascend(pm, lo, lo + 0.5, searched, starts=starts, iters=2)
    if starts == 2:
        ascent_draws(pm, m, skipped)  # the default number of starts is the ascent's
    else:
        ascent_draws(pm, m, skipped, starts=starts)
    assert np.array_equal(searched.random(4), skipped.random(4))
    untouched = np.random.default_rng(11)
    ascent_draws(pm, 0, untouched)
    assert untouched.random() == np.random.default_rng(11).random()
