"""constraint_value: the quantity a BarrierDomainError compared, at other positions (the true
or measured ones), by hand for each constraint of (2), (8), (10)."""

import math

import numpy as np
import pytest

from safety import BarrierDomainError, BarrierParams, constraint_value, domain_violations

P = BarrierParams(R=10.0, x0=(0.0, 0.0), d_s=2.0, R_z=3.0, R_s=6.0, delta=3.0)
OFFSETS = np.array([[0.0, 3.0], [3.0, 0.0]])


@pytest.mark.parametrize("prefix, x, human, expect", [
    # robot 0 at 10.5 m from x0: outside the disc of (2)
    ("connectivity (2): ", [[10.5, 0.0], [0.0, -4.0]], [0.0, -9.0], 10.5),
    # robot 0 1.5 m from the human (d_s = 2)
    ("human collision", [[1.5, 0.0], [0.0, -4.0]], [0.0, 0.0], 1.5),
    # robots 1.2 m apart
    ("robot collision", [[0.0, 0.0], [1.2, 0.0]], [0.0, -4.5], 1.2),
])
def test_the_error_value_is_recomputed_and_true_positions_give_theirs(prefix, x, human, expect):
    errors = [e for e in domain_violations(np.array(x), np.array(human), OFFSETS, P) if e.constraint.startswith(prefix)]
    assert errors, [e.constraint for e in domain_violations(np.array(x), np.array(human), OFFSETS, P)]
    err = errors[0]
    value, inside = constraint_value(err, x, human, OFFSETS, P.x0)
    assert value == pytest.approx(err.value, abs=1e-12) == pytest.approx(expect) and not inside
    # the true positions: robot 0 moved 3 m further from x0, the human, and robot 1 along +y
    true_x = np.array(x) + [[0.0, 0.0], [0.0, 0.0]]
    true_x[0] = np.array(x[0]) + ([-3.0, 0.0] if prefix.startswith("connectivity") else [0.0, 3.0])
    value, inside = constraint_value(err, true_x, human, OFFSETS, P.x0)
    other = np.array(P.x0) if prefix.startswith("connectivity") else \
        (np.array(human) if prefix.startswith("human") else true_x[1])
    assert value == pytest.approx(math.dist(true_x[0], other)) and inside


def test_goal_constraints_use_the_goal_of_the_human_given():
    """(10): the goal x_0d = x_h + d_0 inside robot 1's disc; with the human seen 2 m east the
    goal is 2 m from robot 1 (at the limit d_s: not inside), 3 m east it is 3 m."""
    err = BarrierDomainError(0, "goal inside a neighbour's safety disc (10): ‖x_id − x_j‖ > d_s", 1.0, 2.0, 1)
    x = np.array([[5.0, 5.0], [4.0, 3.0]])
    assert constraint_value(err, x, [2.0, 0.0], OFFSETS, P.x0) == (pytest.approx(2.0), False)
    assert constraint_value(err, x, [1.0, 0.0], OFFSETS, P.x0) == (pytest.approx(3.0), True)
    far = BarrierDomainError(1, "connectivity (2) at the goal: ‖x_id − x0‖ < R", 11.0, 10.0, None)
    assert constraint_value(far, x, [6.0, 0.0], OFFSETS, P.x0) == (pytest.approx(9.0), True)
