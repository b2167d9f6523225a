"""The OSQP fast path keeps a polished answer only if its multipliers have the signs of the
bounds they press on (`safety.qp_solvers._duals_consistent`): checked against OSQP's own
multipliers on a QP whose active set is known by hand."""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from safety.qp_solvers import _duals_consistent


def _solve(lower, upper):
    """min ½‖u − (1, 1)‖² s.t. lower ≤ u₁ + u₂ ≤ upper: the bound is active when (1, 1) breaks it."""
    s = osqp.OSQP()
    s.setup(sp.identity(2, format="csc"), -np.ones(2), sp.csc_matrix([[1.0, 1.0]]), np.array([lower]),
            np.array([upper]), verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True)
    return s.solve(raise_error=True)


def test_an_active_lower_bound_pulls_with_a_negative_multiplier():
    res = _solve(3.0, np.inf)            # u₁ + u₂ ≥ 3 active: u = (1.5, 1.5), y = −0.5
    assert np.allclose(res.x, [1.5, 1.5], atol=1e-7) and res.y[0] < -0.4
    assert _duals_consistent(res.y, np.array([3.0]), np.array([np.inf]))
    assert not _duals_consistent(-res.y, np.array([3.0]), np.array([np.inf]))  # a pull toward +∞


def test_an_active_upper_bound_pulls_with_a_positive_multiplier():
    res = _solve(-np.inf, 1.0)           # u₁ + u₂ ≤ 1 active: u = (0.5, 0.5), y = +0.5
    assert np.allclose(res.x, [0.5, 0.5], atol=1e-7) and res.y[0] > 0.4
    assert _duals_consistent(res.y, np.array([-np.inf]), np.array([1.0]))
    assert not _duals_consistent(-res.y, np.array([-np.inf]), np.array([1.0]))


def test_an_inactive_bound_has_no_multiplier_and_passes():
    res = _solve(0.0, np.inf)            # (1, 1) already satisfies u₁ + u₂ ≥ 0
    assert np.allclose(res.x, [1.0, 1.0], atol=1e-7) and abs(res.y[0]) < 1e-7
    assert _duals_consistent(res.y, np.array([0.0]), np.array([np.inf]))
