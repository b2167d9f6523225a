"""Huge finite inputs (1e15…1e200 m/s, positions 1e25 m away) never raise from a solver: every
backend returns its documented fallback (slack solution or brake to u = 0), flagged and
counted, and a run's metrics count the fallback steps by status."""

import numpy as np
import pytest

from analysis.metrics import qp_metrics
from analysis.scenario import load_scenario
from analysis.simulate import simulate
from safety import QPFilter

BACKENDS = [("centralized", "osqp"), ("centralized", "cvxpy"), ("decentralized", "osqp"),
            ("decentralized", "exact"), ("decentralized", "cvxpy")]
POSITIONS = np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0], [0.0, -5.0]])


@pytest.mark.parametrize("mode, backend", BACKENDS)
@pytest.mark.parametrize("case", ["u_law 1e15", "u_law 1e30", "u_law 1e200", "human velocity 1e30",
                                  "positions 1e25"])
def test_huge_inputs_end_in_a_flagged_fallback_within_the_speed_limit(params, mode, backend, case):
    f = QPFilter(params, mode=mode, backend=backend, speed_limit=2.0)
    x, vh, u_law = POSITIONS.copy(), np.zeros(2), np.zeros((4, 2))
    what, size = case.rsplit(" ", 1)
    if what == "u_law":
        u_law[:] = float(size)
    elif what == "human velocity":
        vh[:] = float(size)
    else:
        x *= float(size)
    u, info = f.filter(x, np.zeros(2), vh, u_law)
    assert np.all(np.isfinite(u))
    if not info.fallback:  # a huge nominal projected exactly onto the feasible polygon is an answer
        assert info.status == "optimal" and what == "u_law" and np.all(info.residual >= -f.feas_tol)
    else:
        assert info.status.startswith("fallback_") and info.fallback_reason
    assert np.all(np.linalg.norm(u, axis=1) <= 2.0 * (1 + 1e-6))
    if info.status == "fallback_brake":
        assert np.all(u == 0.0) and "braking to u = 0" in info.fallback_reason


def test_a_run_counts_its_fallback_steps_by_status():
    """A team limited to 0.3 m/s cannot outrun the human's approach: the robust rows become
    infeasible under the speed octagon, the brake fallback is taken, and every such step is
    counted in metrics.json by its status."""
    s = load_scenario("paper-sim-consistent", {"duration": 20.0, "qp.fallback": "brake", "robots.max_speed": 0.3})
    r = simulate(s, law="robust+qp", seed=1)
    steps = int(np.any(r.arrays["qp_fallback"], axis=1).sum())
    assert steps > 0 and r.metrics["qp_fallback_steps"] == steps
    assert r.metrics["qp_fallback_by_status"] == {"fallback_brake": steps}
    assert qp_metrics(r.arrays) == {"qp_fallback_steps": steps, "qp_fallback_by_status": {"fallback_brake": steps}}
