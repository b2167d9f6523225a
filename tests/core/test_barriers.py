"""The barrier model (2)–(14): CasADi gradient against finite differences, range, goal,
domain errors, neighbour search."""

import numpy as np
import pytest

from safety import BarrierDomainError, BarrierParams, domain_violations, neighbour_lists, value_and_gradient

P = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1, R_z=3.0, R_s=6.0, delta=3.0)
OFFSETS = np.array([[0, 3], [-3, 0], [0, -3], [3, 0]], float)


def _fd_gradient(x, human, offsets, p, h=1e-6):
    g = np.zeros_like(x)
    for i in range(len(x)):
        for k in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            g[i, k] = (value_and_gradient(xp, human, offsets, p)[0][i] -
                       value_and_gradient(xm, human, offsets, p)[0][i]) / (2 * h)
    return g


def _random_valid(rng, kind):
    """A random configuration inside the domain; kind picks which barrier it sits near."""
    while True:
        human = rng.uniform(-10, 10, 2)
        x = human + OFFSETS + rng.normal(0, 1.0, (4, 2))
        if kind == "pair":  # robot 1 just outside d_s of robot 0
            u = rng.normal(size=2)
            x[1] = x[0] + (P.d_s + rng.uniform(0.01, 0.3)) * u / np.linalg.norm(u)
        elif kind == "human":
            u = rng.normal(size=2)
            x[0] = human + (P.d_s + rng.uniform(0.01, 0.3)) * u / np.linalg.norm(u)
        elif kind == "boundary":
            human = np.array([0.1, 0.1]) + np.array([P.R - 6.0, 0.0])
            x = human + OFFSETS + rng.normal(0, 0.5, (4, 2))
            x[3] = np.array([0.1, 0.1]) + np.array([P.R - rng.uniform(0.02, 0.5), rng.uniform(-1, 1)])
        elif kind == "bump":  # a neighbour in the bump's sloping band
            u = rng.normal(size=2)
            x[1] = x[0] + rng.uniform(P.R_z, P.R_s) * u / np.linalg.norm(u)
        if not domain_violations(x, human, OFFSETS, P):
            return x, human


@pytest.mark.parametrize("kind", ["free", "pair", "human", "boundary", "bump"])
def test_gradient_matches_finite_differences(kind):
    rng = np.random.default_rng(["free", "pair", "human", "boundary", "bump"].index(kind))
    checked = 0
    while checked < 45:
        x, human = _random_valid(rng, kind)
        V, g = value_and_gradient(x, human, OFFSETS, P)
        fd = _fd_gradient(x, human, OFFSETS, P)
        scale = np.maximum(np.abs(g), 1e-3 * np.abs(g).max() + 1e-12)
        # Central differences with h = 1e-6 are good to ~1e-8 absolute here; relative 1e-6
        # is asked where the component is not vanishingly small.
        assert np.all(np.abs(fd - g) <= 1e-6 * scale + 1e-8), (kind, x, human, g, fd)
        checked += 1


def test_values_in_unit_interval_and_zero_at_goal():
    rng = np.random.default_rng(1)
    for _ in range(50):
        x, human = _random_valid(rng, "free")
        V, _ = value_and_gradient(x, human, OFFSETS, P)
        assert np.all((V >= 0) & (V < 1))
    human = np.array([2.0, -1.0])
    V, g = value_and_gradient(human + OFFSETS, human, OFFSETS, P)
    assert np.all(V == 0.0) and np.all(g == 0.0)


def test_goal_at_disc_centre_has_finite_gradient():
    """(5) divides by ‖x_id − x0‖; with the goal exactly at x0 the regularised norm keeps it finite."""
    p = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=0.5, R_z=0.6, R_s=1.0, delta=3.0, d_s_human=0.2)
    x = np.array([[3.0, 4.0]])
    V, g = value_and_gradient(x, np.array([0.1, 0.1]), np.array([[0.0, 0.0]]), p)
    assert np.all(np.isfinite(V)) and np.all(np.isfinite(g)) and V[0] > 0 and np.linalg.norm(g) > 0


@pytest.mark.parametrize("case,constraint", [
    ("outside", "connectivity (2)"),
    ("goal_outside", "connectivity (2) at the goal"),
    ("pair", "robot collision (8)"),
    ("human", "human collision (8)"),
    ("goal_in_neighbour", "goal inside a neighbour's safety disc"),
])
def test_domain_errors_name_robot_and_constraint(case, constraint):
    human = np.array([0.0, 0.0])
    x = human + OFFSETS * 1.0
    offsets = OFFSETS.copy()
    robot = 2
    if case == "outside":
        x[robot] = [P.R + 0.2, 0.1]
    elif case == "goal_outside":
        offsets[robot] = [P.R + 1.0, 0.0]
        x[robot] = [P.R - 1.0, 0.0]
    elif case == "pair":
        x[robot] = x[1] + [0.0, -P.d_s * 0.9]
    elif case == "human":
        x[robot] = human + [0.0, -P.d_s * 0.9]
    elif case == "goal_in_neighbour":
        x[1] = [0.8, -3.6]  # 1.0 from robot 2's goal (0, -3), 4.4 from robot 2 itself
        x[2] = [-3.5, -4.5]
    with pytest.raises(BarrierDomainError) as err:
        value_and_gradient(x, human, offsets, P)
    assert constraint in err.value.constraint
    assert err.value.robot == robot or (case == "pair" and err.value.robot in (1, robot))
    assert f"robot {err.value.robot}" in str(err.value)


def test_neighbour_search_grid_matches_brute_force():
    rng = np.random.default_rng(5)
    x = rng.uniform(0, 60, (300, 2))
    nb = neighbour_lists(x, 6.0)
    for i in range(300):
        expected = set(np.flatnonzero(np.linalg.norm(x - x[i], axis=1) < 6.0)) - {i}
        assert set(nb.index[i][nb.index[i] >= 0]) == expected


def test_far_neighbours_are_exactly_zero_contributions():
    human = np.array([0.0, 0.0])
    x = human + OFFSETS[:1] + 0.3
    V1, g1 = value_and_gradient(x, human, OFFSETS[:1], P)
    far = np.vstack([x, [[P.R_s + 5.0, 0.0]]])
    V2, g2 = value_and_gradient(far, human, np.vstack([OFFSETS[:1], [[3.0, 0.0]]]), P)
    assert V2[0] == V1[0] and np.all(g2[0] == g1[0])


def test_bad_shapes_and_nan_are_refused():
    with pytest.raises(ValueError, match="positions"):
        value_and_gradient(np.zeros((3,)), np.zeros(2), OFFSETS[:1], P)
    x = OFFSETS.copy()
    x[1, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        value_and_gradient(x, np.zeros(2), OFFSETS, P)


@pytest.mark.parametrize("N", [1, 5, 40, 64])
def test_small_team_neighbour_lists_match_brute_force(N):
    rng = np.random.default_rng(N)
    x = rng.uniform(0, 15, (N, 2))
    nb = neighbour_lists(x, 6.0)
    for i in range(N):
        expected = set(np.flatnonzero(np.linalg.norm(x - x[i], axis=1) < 6.0)) - {i}
        assert set(nb.index[i][nb.index[i] >= 0]) == expected
    assert nb.K >= max(1, max(len(set(r[r >= 0])) for r in nb.index))


def test_fast_domain_test_agrees_with_the_detailed_one():
    """The compiled inside-test and the list of violations agree on random configurations near every barrier."""
    from safety.barriers import _inside, _violations

    rng = np.random.default_rng(3)
    disagreements = 0
    for _ in range(2000):
        human = rng.uniform(-5, 5, 2)
        x = human + OFFSETS + rng.normal(0, 1.2, (4, 2))
        if rng.random() < 0.2:
            x[0] = [0.1 + P.R * rng.uniform(0.95, 1.05), 0.1]
        xh = np.broadcast_to(human, (4, 2))
        nb = neighbour_lists(x, P.R_s)
        disagreements += _inside(x, xh, OFFSETS, P, nb) != (not _violations(x, xh, OFFSETS, P, nb))
    assert disagreements == 0
