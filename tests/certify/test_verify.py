"""The verifier proves a case where decrease provably holds and refutes one where it does not."""

import numpy as np

from analysis.certify.verify import Resolution, Setting, _Evaluator, confirm_counterexample, verify_decrease
from safety.barriers import barrier_function, param_vector
from safety.laws import FormationController
from safety.params import BarrierParams

P = BarrierParams(R=12.0, x0=(0.0, 0.0), d_s=2.1)
RES = Resolution(cell=0.25, initial=2.0, max_boxes=20_000)


def _critical_point_behind_the_human() -> float:
    """The zero of ∂V_i/∂y on the axis x = 0 between the human's disc and W_c's edge, for the
    setting below, by the mpmath transcription of (2)–(14) (tests/paper_reference.py)."""
    import mpmath as mp

    import paper_reference as ref

    args = ([0.0, 0.0], [0.0, 4.0], [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    return float(mp.findroot(lambda y: ref.grad_V_i((0.0, y), *args)[1], (-3.4, -3.1), solver="anderson"))


def test_proves_decrease_for_one_robot_without_noise_or_motion():
    """One robot, no neighbours, static human, exact knowledge: V̇ = −‖∇V_i‖² < 0 off the goal."""
    st = Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0))
    r = verify_decrease(st, RES)
    assert r.count("refuted") == 0 and not r.counterexamples
    assert r.count("proved") > 0
    # at this resolution the enclosures are too loose only inside the human's sensing
    # disc (two terms mix) and within 3.2 m of the goal (∇V_i small): elsewhere every
    # cell is proved or touches the domain edge
    und = r.boxes[r.status == 2]
    centre = 0.5 * (und[:, :2] + und[:, 2:])
    half_diag = 0.5 * np.hypot(und[:, 2] - und[:, 0], und[:, 3] - und[:, 1])
    near_human = np.linalg.norm(centre - np.asarray(st.human), axis=1) < P.R_s + 2 * half_diag
    near_goal = np.linalg.norm(centre - st.goal, axis=1) < 3.2
    assert np.all(near_human | near_goal)
    # Two-sided, from the paper transcription: V_i has a critical point on the goal ray behind
    # the human, at (0, y_c) with y_c ≈ −3.26 (∂V/∂y = 0 there; ∂V/∂x = 0 on the axis by
    # symmetry), where V̇ = −‖∇V‖² = 0 cannot be proved negative: the certified radius is at
    # least ‖(0, y_c) − x_id‖ = 4 − y_c ≈ 7.26.  At 0.25 m cells it is within two cells'
    # width (0.5 m) of it.
    y_c = _critical_point_behind_the_human()
    assert -3.3 < y_c < -3.2
    assert 4.0 - y_c <= r.rho_certified_off_edge <= 4.0 - y_c + 0.5, (r.rho_certified_off_edge, y_c)
    # the cells meeting W_c's edge are not proved: with them ρ reaches the workspace's reach
    assert r.count("edge") > 0 and r.rho_certified >= r.reach
    # no certified annulus runs through an unproved cell, edge cells included: between the critical
    # point's undecided cells (out to ~7.5 m) and W_c's edge band (from 12 − 4 − 0.25 m) no gap is two
    # cells wide, so there is none (leaving the edge cells out claimed one out to 16 m through them)
    rim = r.boxes[(r.status == 4) & (np.linalg.norm(0.5 * (r.boxes[:, :2] + r.boxes[:, 2:]), axis=1) > 11.0)]
    edge_near = np.linalg.norm(np.clip(st.goal, rim[:, :2], rim[:, 2:]) - st.goal, axis=1).min()
    assert 12.0 - 4.0 - 2 * RES.cell <= edge_near <= 12.0 - 4.0 and edge_near - (4.0 - y_c) < 2 * RES.cell
    assert r.annuli() == []
    # dense sampling of the proved cells: plain evaluation agrees, and W = −‖∇V‖² there
    ev = _Evaluator(st)
    rng = np.random.default_rng(0)
    cells = r.boxes[r.status == 0]
    pts = cells[:, :2] + rng.random((len(cells), 2)) * (cells[:, 2:] - cells[:, :2])
    W, _, _ = ev.point_values(pts, np.zeros_like(pts), np.zeros_like(pts))
    fin = np.isfinite(W)
    assert np.all(W[fin] < 0)
    _, g = barrier_function(1, 3.0)(pts.T, [0, 0], [0, 4], np.full((2, 1), 1e6), np.zeros((1, 1)), param_vector(P))
    g = np.asarray(g)
    assert np.allclose(W[fin], -np.sum(g * g, axis=0)[fin], rtol=1e-8, atol=1e-14)


def test_refutes_when_velocity_error_exceeds_the_gradient_near_the_goal():
    """e_v larger than ‖∇V_i‖ near x_id: V̇ = −‖∇V‖² + e_v‖∇V‖ > 0 there."""
    st = Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0), e_v=0.3)
    r = verify_decrease(st, Resolution(cell=0.25, initial=2.0, max_boxes=5000))
    assert r.counterexamples and r.count("refuted") > 0
    cx = r.counterexamples[0]
    # independent confirmation: the law from safety.laws, V̇ by a central difference of V
    ctrl = FormationController(P, np.array([st.offset]))
    vhat = np.asarray(cx.v_h) + np.asarray(cx.eps_v)
    u = ctrl.step(np.array([cx.x]), np.asarray(st.human), vhat).u[0]
    Fb = barrier_function(1, 3.0)

    def V(t):
        return float(Fb(np.asarray(cx.x) + t * u, np.asarray(st.human) + t * np.asarray(cx.v_h), st.offset,
                        np.full((2, 1), 1e6), np.zeros((1, 1)), param_vector(P))[0])

    h = 1e-6
    vdot = (V(h) - V(-h)) / (2 * h)
    assert vdot >= 0.0
    assert abs(vdot - cx.W) <= 1e-6 * max(1.0, abs(cx.W))
    assert np.linalg.norm(cx.eps_v) <= st.e_v + 1e-12
    assert confirm_counterexample(st, cx.x, cx.e_i, cx.e_h, cx.v_h, cx.eps_v) >= 0.0


def test_moving_human_breaks_theorem_1_far_from_the_goal():
    """With ‖v_h‖ = 0.5 the dropped term of (16) makes V̇ > 0 where ∇V_i is small."""
    st = Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0), v_max=0.5)
    r = verify_decrease(st, Resolution(cell=0.5, initial=2.0, max_boxes=5000))
    assert r.counterexamples
    for c in r.counterexamples[:5]:
        assert c.W >= 0 and c.Vdot_fd >= -1e-9
        assert np.linalg.norm(c.v_h) <= 0.5 + 1e-12


def test_dense_cross_check_agrees_with_the_certificate():
    """Plain sampling never finds V̇ ≥ 0 in a proved cell; where decrease fails it finds it too."""
    from analysis.certify.verify import dense_cross_check

    proved = verify_decrease(Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0)), RES)
    d = dense_cross_check(proved, n=3000)
    assert d["samples"] == 3000 and d["nonneg_in_proved_cells"] == 0 and d["nonneg"] == 0
    refuted = verify_decrease(Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0), e_v=0.3),
                              Resolution(cell=0.25, initial=2.0, max_boxes=5000))
    d = dense_cross_check(refuted, n=3000)
    assert d["nonneg"] > 0 and d["nonneg_in_proved_cells"] == 0
