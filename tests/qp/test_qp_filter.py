"""The robust QP safety filter: agreement of the two formulations, constraint satisfaction
checked against the CBF conditions written out independently, the human-velocity ball,
fixed sparsity, fallbacks and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from safety import BarrierDomainError, BarrierParams, QPFilter, goal_tracking_law
from safety.qp_filter import HUMAN, ROBOT, SPEED

GAMMA = 1.3
E_V = 0.2


def _filters(params, mode, **kw):
    return (QPFilter(params, mode=mode, backend="osqp", gamma=GAMMA, e_v=E_V, **kw),
            QPFilter(params, mode=mode, backend="cvxpy", gamma=GAMMA, e_v=E_V, **kw))


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
@pytest.mark.parametrize("speed_limit", [None, 3.0])
def test_fast_path_agrees_with_cvxpy_reference(params, random_instance, mode, speed_limit):
    rng = np.random.default_rng(7)
    fast, ref = _filters(params, mode, speed_limit=speed_limit)
    active_total = 0
    for trial in range(6):
        N = int(rng.integers(3, 13))
        x, xh, vh, ul = random_instance(rng, N, params)
        u1, i1 = fast.filter(x, xh, vh, ul)
        u2, i2 = ref.filter(x, xh, vh, ul)
        assert i1.status == "optimal" and i2.status == "optimal", (i1.fallback_reason, i2.fallback_reason)
        np.testing.assert_allclose(u1, u2, atol=1e-5, rtol=0)
        active_total += len(i1.active)
    assert active_total >= 6  # the instances do exercise the constraints


def _independent_residuals(params, x, xh, vh, u, mode, e_v, gamma, n_angles=64):
    """CBF conditions written out from (2) and (8), with the human velocity sampled on its ball."""
    out = []
    x0 = np.asarray(params.x0)
    for i in range(len(x)):
        r = np.linalg.norm(x[i] - x0)
        out.append(-(x[i] - x0) @ u[i] / r + gamma * (params.R - r))  # d/dt(R − ‖x − x0‖) + γh
        p = x[i] - xh
        h = p @ p - params.d_s_h**2
        for th in np.linspace(0, 2 * np.pi, n_angles, endpoint=False):
            v = vh + e_v * np.array([np.cos(th), np.sin(th)])
            out.append((2 * p @ (u[i] - v) + gamma * h) / (2 * np.linalg.norm(p)))
        for j in range(len(x)):
            dij = np.linalg.norm(x[i] - x[j])
            if j == i or dij >= params.R_s:
                continue
            pij = x[i] - x[j]
            hij = pij @ pij - params.d_s**2
            if mode == "centralized":
                out.append((2 * pij @ (u[i] - u[j]) + gamma * hij) / (2 * np.sqrt(2) * dij))
            else:
                out.append((2 * pij @ u[i] + gamma * hij / 2) / (2 * dij))
    return np.array(out)


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_filtered_command_satisfies_every_robust_condition(params, random_instance, mode):
    rng = np.random.default_rng(11)
    f = QPFilter(params, mode=mode, gamma=GAMMA, e_v=E_V, speed_limit=2.5)
    for _ in range(8):
        x, xh, vh, ul = random_instance(rng, int(rng.integers(4, 11)), params)
        u, info = f.filter(x, xh, vh, ul)
        assert info.status == "optimal"
        res = _independent_residuals(params, x, xh, vh, u, mode, E_V, GAMMA)
        assert res.min() >= -1e-6
        assert np.all(np.linalg.norm(u, axis=1) <= 2.5 + 1e-7)
        assert np.all(info.residual >= -1e-6)
        # and the record's residual of u_law is the same condition evaluated at u_law
        law_res = _independent_residuals(params, x, xh, vh, ul, mode, E_V, GAMMA)
        cbf = info.rows.pattern.kind != SPEED
        assert (law_res.min() < -1e-7) == (info.residual_law[cbf].min() < -1e-7)


def test_decentralized_halves_add_up_to_the_pair_condition(params, random_instance):
    rng = np.random.default_rng(3)
    f = QPFilter(params, mode="decentralized", gamma=GAMMA)
    x, xh, vh, ul = random_instance(rng, 10, params, spread=1.6)
    u, info = f.filter(x, xh, vh, ul)
    assert info.status == "optimal"
    assert _independent_residuals(params, x, xh, vh, u, "centralized", 0.0, GAMMA).min() >= -1e-6


def test_human_row_is_the_worst_case_over_the_velocity_ball(params):
    """The active human row is tight for the worst velocity in the ball: the margin is 0 there."""
    x = np.array([[0.0, 4.0]])
    xh, vh = np.zeros(2), np.array([0.3, 0.0])
    f = QPFilter(params, mode="centralized", gamma=GAMMA, e_v=0.5)
    u, info = f.filter(x, xh, vh, np.array([[0.0, -3.0]]))
    assert info.status == "optimal" and HUMAN in info.rows.pattern.kind[info.active]
    p = x[0] - xh
    worst = vh + 0.5 * p / np.linalg.norm(p)  # the human heading straight at the robot
    h = p @ p - params.d_s_h**2
    assert 2 * p @ (u[0] - worst) + GAMMA * h == pytest.approx(0.0, abs=1e-6)


def test_centralized_pattern_fixed_under_small_motion_and_only_neighbour_rows(params, random_instance):
    rng = np.random.default_rng(5)
    x, xh, vh, ul = random_instance(rng, 40, params, spread=2.6)
    fast, ref = _filters(params, "centralized")
    for step in range(6):
        xs = x + 0.1 * step * np.array([1.0, 0.5])  # a rigid translation well inside skin/2
        u1, i1 = fast.filter(xs, xh + 0.1 * step, vh, ul)
        u2, _ = ref.filter(xs, xh + 0.1 * step, vh, ul)
        np.testing.assert_allclose(u1, u2, atol=1e-5, rtol=0)
    assert fast.solver.setups == 1 and ref.solver.setups == 1
    rows = i1.rows
    n_pairs = int(np.sum(rows.pattern.kind == ROBOT))
    assert n_pairs < 40 * 39 / 2 / 3
    d = np.linalg.norm(xs[:, None] - xs[None], axis=2)
    within = int(np.sum(np.triu(d < params.R_s, 1)))
    assert int(np.sum(rows.enforced & (rows.pattern.kind == ROBOT))) == within


def test_layout_is_rebuilt_when_robots_move_beyond_the_skin(params, random_instance):
    rng = np.random.default_rng(9)
    x, xh, vh, ul = random_instance(rng, 12, params)
    fast, ref = _filters(params, "decentralized")
    fast.filter(x, xh, vh, ul)
    ref.filter(x, xh, vh, ul)
    y = x.copy()
    y[0] = y[0] + np.array([params.R_s, 0.0])  # one robot moves far
    if np.min(np.linalg.norm(np.delete(y, 0, axis=0) - y[0], axis=1)) < params.d_s + 0.3:
        y[0] = y[0] + np.array([0.0, params.R_s])
    u1, i1 = fast.filter(y, xh, vh, ul)
    u2, _ = ref.filter(y, xh, vh, ul)
    assert fast.verlet.builds == 2
    np.testing.assert_allclose(u1, u2, atol=1e-5, rtol=0)


def _simulate_single_robot(params, law, qp: QPFilter | None, steps=160, dt=0.05):
    """One robot 4 m east of a human who walks at it at 1.5 m/s while the estimate says 0 m/s."""
    x = np.array([[4.0, 0.0]])
    xh, v_true, v_hat = np.array([0.0, 0.0]), np.array([1.5, 0.0]), np.zeros(2)
    d_min, law_violated_cbf = np.inf, False
    for _ in range(steps):
        try:
            u = law.step(x, xh, v_hat).u
        except BarrierDomainError as err:  # the law is outside its domain: the robust disc is already breached
            # only the human's disc can be breached here (one robot, far from W_c's edge)
            assert err.other == "human" and err.constraint.startswith("human collision (8)"), err
            assert err.value <= params.d_s_h
            return float(np.linalg.norm(x[0] - xh)), True
        if qp is not None:
            u, info = qp.filter(x, xh, v_hat, u)
            assert not info.fallback
            law_violated_cbf |= len(info.law_violations) > 0
        x = x + dt * u
        xh = xh + dt * v_true
        d_min = min(d_min, float(np.linalg.norm(x[0] - xh)))
    return d_min, law_violated_cbf


def test_filter_prevents_a_violation_the_robust_gradient_law_commits(params):
    from safety.laws import FormationController

    law = FormationController(params, offsets=[[4.0, 0.0]])
    d_law, _ = _simulate_single_robot(params, law, None)
    assert d_law < params.d_s_h  # the gradient law alone lets the human inside d_s_robust
    qp = QPFilter(params, mode="centralized", gamma=2.0, e_v=1.5)
    d_qp, flagged = _simulate_single_robot(params, law, qp)
    assert d_qp >= params.d_s_h - 1e-9
    assert flagged  # the per-step record shows the law alone would have violated the row


@pytest.mark.parametrize("backend", ["osqp", "cvxpy"])
def test_infeasible_qp_falls_back_to_least_violation_with_rows_reported(params, backend):
    # The human is believed to run at the robot at 2 m/s; the robot may only do 0.5 m/s.
    x, xh, vh = np.array([[2.7, 0.0]]), np.zeros(2), np.array([2.0, 0.0])
    f = QPFilter(params, backend=backend, speed_limit=0.5, gamma=GAMMA)
    u, info = f.filter(x, xh, vh, np.array([[-1.0, 0.0]]))
    assert info.fallback and info.status == "fallback_slack"
    assert np.all(np.isfinite(u)) and np.linalg.norm(u[0]) <= 0.5 + 1e-7
    # The human row asks 2pᵀ(u − v̂_h) ≥ −γh with p = (2.7, 0), h = 2.7² − 2.5² = 1.04:
    # u_x ≥ 2 − 1.3·1.04/5.4 = 1.75, beyond the speed limit.  The slack QP keeps the speed rows
    # and flees as fast as they allow along +x: the octagon's face with normal (1, 0) lies at
    # u_max·cos(π/8) (vertices at (2k+1)π/8 on the circle ‖u‖ = u_max, half-angle π/8).
    assert u[0, 0] == pytest.approx(0.5 * np.cos(np.pi / 8), abs=1e-4)  # flee at the top speed
    # Centralised row layout [boundary N | human N | pairs | speed 4N] with N = 1: row 0 is the
    # boundary, row 1 the human's.
    assert [int(k) for k in info.violated] == [1]
    assert "human" in info.describe(info.violated)[0]
    rep = f.check_feasible(x, xh, vh)
    assert not rep.feasible and any("human" in c for c in rep.conflicts)


def test_brake_fallback_and_conflicts_before_a_run(params):
    x, xh, vh = np.array([[2.7, 0.0]]), np.zeros(2), np.array([2.0, 0.0])
    f = QPFilter(params, speed_limit=0.5, fallback="brake")
    u, info = f.filter(x, xh, vh, np.array([[1.0, 1.0]]))
    assert info.status == "fallback_brake" and np.all(u == 0.0) and len(info.violated) == 1
    close = np.array([[0.0, 5.0], [1.0, 5.5]])  # 1.1 m apart < d_s_robust
    rep = QPFilter(params).check_feasible(close, xh, np.zeros(2))
    assert not rep.feasible and any("robot 0 – robot 1" in s for s in rep.outside)
    assert "outside the robust set" in str(rep)


def test_non_finite_input_never_reaches_the_solver(params, random_instance):
    rng = np.random.default_rng(1)
    x, xh, vh, ul = random_instance(rng, 5, params)
    f = QPFilter(params)
    for bad in ("positions", "human", "human_velocity"):
        args = {"positions": x.copy(), "human": xh.copy(), "human_velocity": vh.copy()}
        args[bad].flat[0] = np.nan if bad != "human_velocity" else np.inf
        u, info = f.filter(args["positions"], args["human"], args["human_velocity"], ul)
        assert info.status == "bad_input" and info.fallback and np.all(u == 0.0)
        assert bad in info.fallback_reason and info.solver_status == "not called"
    assert f.solver.setups == 0
    ul2 = ul.copy()
    ul2[2] = [np.nan, 0.0]
    u, info = f.filter(x, xh, vh, ul2)
    assert info.status == "fallback_law" and list(info.fallback_robots) == [2]
    assert np.all(np.isfinite(u)) and np.all(info.residual >= -1e-6)
    ok_u, _ = f.filter(x, xh, vh, np.where(np.isnan(ul2), 0.0, ul2))
    np.testing.assert_allclose(u, ok_u, atol=1e-6)


def test_bad_arguments_are_refused_by_name(params):
    with pytest.raises(ValueError, match="mode"):
        QPFilter(params, mode="central")
    with pytest.raises(ValueError, match="backend"):
        QPFilter(params, backend="gurobi")
    with pytest.raises(ValueError, match="e_v"):
        QPFilter(params, e_v=-1.0)
    with pytest.raises(ValueError, match="speed_limit"):
        QPFilter(params, speed_limit=0.0)
    with pytest.raises(ValueError, match="gamma|class-K"):
        QPFilter(params, gamma=float("nan"))
    f = QPFilter(params)
    with pytest.raises(ValueError, match="u_law"):
        f.filter(np.zeros((3, 2)) + [[0, 5], [5, 0], [-5, 0]], np.zeros(2), np.zeros(2), np.zeros((2, 2)))


def test_goal_tracking_nominal(params):
    x = np.array([[1.0, 2.0], [0.0, -3.0]])
    off = np.array([[1.0, 2.0], [0.0, -2.0]])
    vh = np.array([0.4, -0.1])
    u = goal_tracking_law(x, np.zeros(2), vh, off, gain=2.0)
    np.testing.assert_allclose(u[0], vh)  # at its goal: move with the human
    np.testing.assert_allclose(u[1], vh - 2.0 * np.array([0.0, -1.0]))
    with pytest.raises(ValueError, match="gain"):
        goal_tracking_law(x, np.zeros(2), vh, off, gain=0.0)
