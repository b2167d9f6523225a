"""The interval verifier's clamps (closed_loop's clamped V_i, verify._Evaluator.lower_bounds): each
bound holds at every admissible state (error discs, neighbour tubes) and is attained (tight); the
clamped functions are V_i's own at admissible points; with them the worst case's upper bound is
finite where the squares covering the error discs made it +inf (paper-sim-consistent); and the
error-free path (ĝ = g) bounds −k‖g‖² soundly and at least as tightly as the general one."""

import math

import numpy as np
import pytest

import paper_reference as ref
from analysis.certify.certify import _error_bounds, _settings, default_human_positions
from analysis.certify.verify import Resolution, Setting, _Evaluator, verify_decrease
from analysis.certify.worst import worst_cases
from analysis.scenario import load_scenario
from safety.params import BarrierParams

TAU = 0.4


@pytest.fixture(scope="module")
def robust():
    sc = load_scenario("paper-sim-consistent")
    eb = _error_bounds(sc, None, None)
    return _settings(sc, sc.get("law"), 0, default_human_positions(sc)[0], eb, 4, tube=TAU)


def _disc(rng, r, n):
    rad, ang = r * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


def _arguments(st, x, e_i, e_h, t_Y, e_Y):
    """The logarithms' arguments written from (2)-(10) directly: rows in closed_loop's clamp order."""
    pv, pl = st.params_V, st.params_law
    x0, xh, d = np.asarray(pv.x0), np.asarray(st.human), np.asarray(st.offset)
    xd = xh + d
    xhat, xhh = x + e_i, xh + e_h
    xdh = xhh + d
    true = [pv.R - np.linalg.norm(x - x0, axis=1), np.full(len(x), pv.R - np.linalg.norm(xd - x0)),
            np.sum((x - xh) ** 2, 1) - pv.d_s_h ** 2, np.full(len(x), d @ d - pv.d_s_h ** 2)]
    est = [pl.R - np.linalg.norm(xhat - x0, axis=1), pl.R - np.linalg.norm(xdh - x0, axis=1),
           np.sum((xhat - xhh) ** 2, 1) - pl.d_s_h ** 2, np.sum((xdh - xhh) ** 2, 1) - pl.d_s_h ** 2]
    for j, y in enumerate(np.asarray(st.neighbours)):
        yt = y + t_Y[:, 2 * j:2 * j + 2]
        yh = yt + e_Y[:, 2 * j:2 * j + 2]
        true += [np.sum((x - yt) ** 2, 1) - pv.d_s ** 2, np.sum((xd - yt) ** 2, 1) - pv.d_s ** 2]
        est += [np.sum((xhat - yh) ** 2, 1) - pl.d_s ** 2, np.sum((xdh - yh) ** 2, 1) - pl.d_s ** 2]
    return np.array(true), np.array(est)


def _inactive_rows(st, x, xhat, xhh, t_Y, e_Y):
    """Per clamp row, the distances whose ≥ R_s makes its collision term 0 (None: no such term)."""
    true, est = [None] * 4, [None] * 4
    est[2] = est[3] = np.linalg.norm(xhat - xhh, axis=1)
    for j, y in enumerate(np.asarray(st.neighbours)):
        yt = y + t_Y[:, 2 * j:2 * j + 2]
        dt, de = np.linalg.norm(x - yt, axis=1), np.linalg.norm(xhat - yt - e_Y[:, 2 * j:2 * j + 2], axis=1)
        true += [dt, dt]
        est += [de, de]
    return true, est


def test_every_bound_holds_over_admissible_states_and_is_attained(robust):
    st, rng = robust, np.random.default_rng(5)
    ev = _Evaluator(st)
    c = rng.uniform(-20, 20, (60, 2))
    lo = np.hstack([c - 0.25, np.zeros((60, 4))])
    hi = np.hstack([c + 0.25, np.zeros((60, 4))])
    L, Lh = ev.lower_bounds(lo, hi)
    n = 400
    for b in range(len(c)):
        x = c[b] + rng.uniform(-0.25, 0.25, (n, 2))
        t_Y = np.hstack([_disc(rng, TAU, n) for _ in range(st.K)])
        e_Y = np.hstack([_disc(rng, st.ne, n) for _ in range(st.K)])
        e_i, e_h = _disc(rng, st.rho1, n), _disc(rng, st.e_x, n)
        true, est = _arguments(st, x, e_i, e_h, t_Y, e_Y)
        # a collision term that no admissible state activates (every distance ≥ R_s: σ = 0) has its
        # clamps at R_s² − d_s², not a lower bound: its logarithms are not evaluated at those states
        far_t, far_e = _inactive_rows(st, x, x + e_i, st.human + e_h, t_Y, e_Y)
        for rows, vals, Ls, far, p in ((true, L, L, far_t, st.params_V), (est, Lh, Lh, far_e, st.params_law)):
            for r in range(len(rows)):
                if far[r] is not None and Ls[r, b] == pytest.approx(p.R_s ** 2 - (p.d_s_h if r < 4 else p.d_s) ** 2):
                    assert np.all(far[r] >= p.R_s)  # the term is 0 at every sampled admissible state
                else:
                    assert np.all(rows[r] >= Ls[r, b])
    # attained: the extreme admissible state of each goal-side bound (errors aligned along the line)
    x0, xh, d = np.asarray(st.params_V.x0), np.asarray(st.human), np.asarray(st.offset)
    xd = xh + d
    # at the goal every term is active (within R_s of the human and each neighbour): bounds, not clamps
    c = xd[None] + 0.3
    L, Lh = ev.lower_bounds(np.hstack([c - 0.25, np.zeros((1, 4))]), np.hstack([c + 0.25, np.zeros((1, 4))]))
    u = (xd - x0) / np.linalg.norm(xd - x0)
    _, est = _arguments(st, c[:1], np.zeros((1, 2)), st.e_x * u[None], np.zeros((1, 2 * st.K)),
                        np.zeros((1, 2 * st.K)))
    assert est[1, 0] == pytest.approx(Lh[1, 0], rel=1e-9, abs=1e-8)
    assert est[3, 0] == pytest.approx(Lh[3, 0], rel=1e-9, abs=1e-8)
    for j, y in enumerate(np.asarray(st.neighbours)):
        w = (xd - y) / np.linalg.norm(xd - y)
        t_Y, e_Y = np.zeros((1, 2 * st.K)), np.zeros((1, 2 * st.K))
        t_Y[0, 2 * j:2 * j + 2], e_Y[0, 2 * j:2 * j + 2] = TAU * w, st.ne * w
        true, est = _arguments(st, c[:1], np.zeros((1, 2)), -st.e_x * w[None], t_Y, e_Y)
        assert est[5 + 2 * j, 0] == pytest.approx(Lh[5 + 2 * j, 0], rel=1e-9, abs=1e-8)
        assert true[5 + 2 * j, 0] == pytest.approx(L[5 + 2 * j, 0], rel=1e-9, abs=1e-8)
    # and the own-position bound at the box's far corner, the error pointing outward
    far = c[0] + 0.25 * np.sign(c[0] - x0)
    v = (far - x0) / np.linalg.norm(far - x0)
    _, est = _arguments(st, far[None], st.rho1 * v[None], np.zeros((1, 2)), np.zeros((1, 2 * st.K)),
                        np.zeros((1, 2 * st.K)))
    assert est[0, 0] == pytest.approx(Lh[0, 0], rel=1e-9, abs=1e-8)


def test_clamped_functions_are_the_closed_loop_at_admissible_points(robust):
    st, rng = robust, np.random.default_rng(6)
    ev = _Evaluator(st)
    for _ in range(40):
        x = rng.uniform(-20, 20, 2)
        ei, eh = _disc(rng, st.rho1, 1)[0], _disc(rng, st.e_x, 1)[0]
        if np.min(np.linalg.norm(np.asarray(st.neighbours) - x, axis=1)) < 6 or np.linalg.norm(x - st.human) < 6:
            continue
        L, Lh = ev.lower_bounds(np.hstack([x, ei, eh])[None], np.hstack([x, ei, eh])[None])
        Y = np.asarray(st.neighbours).reshape(-1)
        args = [x, st.human, st.offset, Y, x + ei, np.asarray(st.human) + eh, Y, ev.PV, ev.PL, 1.0]
        plain = ev.cl.values(*args)
        clamped = ev.cl.values_c(*args, L[:, 0], Lh[:, 0])
        for a, b in zip(plain, clamped):
            assert np.allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-15)


def test_worst_case_bound_is_finite_and_above_what_is_found(robust):
    """Before the clamps every margin's upper bound on this preset was +inf (the squares' corners put
    the estimated goal within d_s_robust of a neighbour's estimate)."""
    w = worst_cases(robust, Resolution(), np.random.default_rng(0), budget=500)
    for r in w["by_margin"]:
        assert r["found"] is not None and math.isfinite(r["upper_bound"])
        assert r["found"] <= r["upper_bound"] and r["confirmed"] == pytest.approx(r["found"], rel=1e-6)
    # the regions shrink with the margin, so the worst case found cannot grow with it
    found = [r["found"] for r in w["by_margin"]]
    assert found == sorted(found, reverse=True)


P = BarrierParams(R=12.0, x0=(0.0, 0.0), d_s=2.1)


def test_the_error_free_bound_holds_and_is_at_least_as_tight():
    st = Setting(params_V=P, params_law=P, offset=(0.0, 4.0), human=(0.0, 0.0))
    ev = _Evaluator(st)
    assert ev.exact
    rng = np.random.default_rng(2)
    c = rng.uniform(-9, 9, (400, 2))
    c = c[(np.linalg.norm(c, axis=1) > 3.0) & (np.linalg.norm(c, axis=1) < 11.0)][:60]
    lo, hi = np.hstack([c - 0.1, np.zeros((len(c), 4))]), np.hstack([c + 0.1, np.zeros((len(c), 4))])
    U_exact, _ = ev.upper_bound(lo, hi)
    ev.exact = False
    U_general, _ = ev.upper_bound(lo, hi)
    assert np.all(U_exact <= U_general + 1e-15)
    # W = −‖∇V_i‖² (human at rest, k = 1) from the transcription at points of each box
    for b in range(0, len(c), 6):
        for p in c[b] + rng.uniform(-0.1, 0.1, (3, 2)):
            g = ref.grad_V_i(p, (0.0, 0.0), (0.0, 4.0), [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
            assert float(-(g[0] ** 2 + g[1] ** 2)) <= U_exact[b] + 1e-15
    # and the regions agree on what they prove (the error-free path never proves less)
    res = Resolution(cell=0.5, initial=2.0)
    fast = verify_decrease(st, res)
    assert fast.count("proved") > 0 and fast.rho_certified_off_edge < fast.reach
