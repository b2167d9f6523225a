"""The CBF-QP's optimum against a problem built here from the constraints (2) and (8) and solved
by another solver (scipy's SLSQP), not from `safety.qp_rows`.

Barrier functions (positive inside the robust set), single integrators ẋ_i = u_i:
  h_i0 = R − ‖x_i − x0‖ (2)           ḣ_i0 = −n_iᵀu_i, n_i = (x_i − x0)/‖x_i − x0‖
  h_ij = ‖x_i − x_j‖² − d_s² (8)      ḣ_ij = 2(x_i − x_j)ᵀ(u_i − u_j)
  h_ih = ‖x_i − x̂_h‖² − d_s_h² (8)    ḣ_ih = 2(x_i − x̂_h)ᵀ(u_i − v_h), v_h anywhere in ‖v_h − v̂_h‖ ≤ e_v
CBF condition ḣ ≥ −γh; for the human the worst v_h in the ball gives 2pᵀ(u_i − v̂_h) − 2e_v‖p‖ ≥ −γh
(Cauchy–Schwarz).  Pairs only within the sensing radius R_s.  Decentralised: robot i's QP over u_i
alone with the pair condition halved, 2(x_i − x_j)ᵀu_i ≥ −γh_ij/2 (each robot takes half of ḣ_ij).
Speed limit ‖u_i‖ ≤ u_max by the regular octagon inscribed in that disc: vertices at angles
(2k+1)π/8 on the circle, so each face has its normal at angle kπ/4 and lies at the distance
u_max·cos(π/8) from 0 (half the vertex angle 2π/8 is π/8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from safety import QPFilter

GAMMA, E_V = 1.3, 0.2


def _constraints(x, xh, vh, params, u_max, mode, i=None):
    """Affine functions g(u) ≥ 0 of the stacked u (all robots, or robot i alone)."""
    N = len(x)
    robots = range(N) if i is None else [i]
    col = (lambda k: slice(2 * k, 2 * k + 2)) if i is None else (lambda k: slice(0, 2))
    rows = []   # (a, b): a·u ≥ b
    x0 = np.asarray(params.x0)
    for k in robots:
        a = np.zeros(2 * N if i is None else 2)
        r = np.linalg.norm(x[k] - x0)
        a[col(k)] = -(x[k] - x0) / r
        rows.append((a, -GAMMA * (params.R - r)))
        p = x[k] - xh
        a = np.zeros_like(a)
        a[col(k)] = 2 * p
        rows.append((a, -GAMMA * (p @ p - params.d_s_h ** 2) + 2 * p @ vh + 2 * E_V * np.linalg.norm(p)))
        for j in range(N):
            pij = x[k] - x[j]
            if j == k or np.linalg.norm(pij) >= params.R_s:
                continue
            hij = pij @ pij - params.d_s ** 2
            a = np.zeros_like(a)
            if i is None:
                if j < k:
                    continue   # one row per unordered pair
                a[col(k)], a[col(j)] = 2 * pij, -2 * pij
                rows.append((a, -GAMMA * hij))
            else:
                a[col(k)] = 2 * pij
                rows.append((a, -GAMMA * hij / 2))
        if u_max is not None:
            for m in range(4):
                c = np.array([math.cos(m * math.pi / 4), math.sin(m * math.pi / 4)])
                for sgn in (1, -1):
                    a = np.zeros_like(a)
                    a[col(k)] = -sgn * c
                    rows.append((a, -u_max * math.cos(math.pi / 8)))
    return rows


def _solve_reference(x, xh, vh, ul, params, u_max, mode):
    """min Σ‖u_i − u_law,i‖² under the constraints above, by SLSQP (one QP, or one per robot)."""
    def qp(target, rows):
        scale = np.array([np.linalg.norm(a) for a, _ in rows])   # unit rows: same set, better conditioned
        A = np.array([a for a, _ in rows]) / scale[:, None]
        b = np.array([b for _, b in rows]) / scale
        res = minimize(lambda u: float((u - target) @ (u - target)), target.copy(), jac=lambda u: 2 * (u - target),
                       constraints=[{"type": "ineq", "fun": lambda u: A @ u - b, "jac": lambda u: A}],
                       method="SLSQP", options={"ftol": 1e-13, "maxiter": 500})
        assert res.success, res.message
        return res.x
    if mode == "centralized":
        return qp(ul.ravel(), _constraints(x, xh, vh, params, u_max, mode)).reshape(-1, 2)
    return np.array([qp(ul[i], _constraints(x, xh, vh, params, u_max, mode, i)) for i in range(len(x))])


@pytest.mark.parametrize("mode,backend", [("centralized", "osqp"), ("centralized", "cvxpy"),
                                          ("decentralized", "exact"), ("decentralized", "osqp")])
@pytest.mark.parametrize("u_max", [None, 3.0])
def test_filter_optimum_equals_the_independently_built_qp(params, random_instance, mode, backend, u_max):
    rng = np.random.default_rng(21)
    f = QPFilter(params, mode=mode, backend=backend, gamma=GAMMA, e_v=E_V, speed_limit=u_max,
                 osqp_settings={"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True} if backend == "osqp" else None)
    moved = 0
    for _ in range(5):
        N = int(rng.integers(3, 9))
        x, xh, vh, ul = random_instance(rng, N, params)
        u, info = f.filter(x, xh, vh, ul)
        assert info.status == "optimal"
        ref = _solve_reference(x, xh, vh, ul, params, u_max, mode)
        np.testing.assert_allclose(u, ref, atol=2e-6, rtol=0)
        moved += float(np.abs(ref - ul).max()) > 1e-3
    assert moved >= 3   # the constraints did change the command in most instances
