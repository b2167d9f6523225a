"""The compiled law kernel against the CasADi model, and the neighbour search against brute force.

Reference: `barrier_function(K, δ)`, the CasADi Function of `symbolic_barrier` (the one
definition of (2)–(14)), evaluated robot by robot with the neighbours found by brute force.
The fast path (generated per-pair terms over neighbour lists, combined by (13)–(14)) must
agree to 1e-12 relative."""

from pathlib import Path

import numpy as np
import pytest

import safety.barriers as barriers
from safety import BarrierParams, barrier_distances, neighbour_lists, value_and_gradient
from safety.barriers import barrier_function, param_vector
from safety.codegen import module_source
from safety.neighbours import VerletLists, nearest_distances


def casadi_reference(x, xh, off, p):
    """V_i and ∇V_i of every robot from the CasADi Function, brute-force neighbours."""
    N = len(x)
    V, G = np.zeros(N), np.zeros((N, 2))
    for i in range(N):
        d = np.sqrt(((x - x[i]) ** 2).sum(axis=1))
        near = [j for j in range(N) if j != i and d[j] < p.R_s]
        K = max(1, len(near))
        Y = np.full((2, K), 1e6) + x[i][:, None]
        mask = np.zeros((1, K))
        for k, j in enumerate(near):
            Y[:, k], mask[0, k] = x[j], 1.0
        v, g = barrier_function(K, p.delta)(x[i], xh[i], off[i], Y, mask, param_vector(p))
        V[i], G[i] = float(v), np.asarray(g).ravel()
    return V, G


def grid_team(rng, N, spacing=4.0, jitter=0.9):
    """N robots jittered around their goals on a grid (x and y each by up to `jitter`: with
    4 m spacing the closest pairs come to 2.2 m, near d_s = 1.5, never inside it), the human
    at the origin, the centre of a grid cell; R = 3 grid widths."""
    side = int(np.ceil(np.sqrt(N)))
    idx = np.arange(N)
    grid = (np.stack([idx % side, idx // side], axis=1) - 0.5 * (side - 1) + 0.5 * (side % 2)) * spacing
    off = grid + rng.uniform(-0.2, 0.2, (N, 2))
    return grid + rng.uniform(-jitter, jitter, (N, 2)), np.zeros(2), off, 3.0 * side * spacing


def test_generated_terms_are_current():
    """safety/barrier_terms.py is what safety.codegen writes from today's CasADi model."""
    path = Path(barriers.__file__).with_name("barrier_terms.py")
    assert path.read_text(encoding="utf-8") == module_source()


@pytest.mark.parametrize("N, delta", [(1, 3.0), (4, 3.0), (9, 1.0), (30, 2.0), (40, 2.5), (100, 3.0)])
def test_fast_path_matches_casadi_model(N, delta):
    """Random teams, the human among them, every barrier nearby (pairs near d_s, robots in the
    bump's band, one near the boundary); N = 100 takes the neighbour-list path."""
    rng = np.random.default_rng(N)
    compared, values = 0, []
    for _ in range(200):
        if compared == 6:
            break
        x, xh, off, R = grid_team(rng, N)
        p = BarrierParams(R=R, x0=(0.1, 0.1), d_s=1.5, R_z=3.0, R_s=6.0, delta=delta, d_s_human=1.2)
        if N > 1 and compared == 1:
            x[-1] = [0.1 + R - rng.uniform(0.05, 0.5), 0.1]  # near the boundary (2)
            off[-1] = x[-1] - [1.0, 0.0]
        try:
            V, G = value_and_gradient(x, xh, off, p)
        except barriers.BarrierDomainError:
            continue
        Vr, Gr = casadi_reference(x, np.broadcast_to(xh, (N, 2)), off, p)
        assert np.all(np.abs(V - Vr) <= 1e-12 * np.maximum(np.abs(Vr), 1e-300))
        err = np.linalg.norm(G - Gr, axis=1)
        assert np.all(err <= 1e-12 * np.linalg.norm(Gr, axis=1) + 1e-300), err.max()
        values.append(V)
        compared += 1
    assert compared == 6
    V = np.concatenate(values)
    if N >= 4:  # the samples reach near-barrier values and quiet ones
        assert np.any(V > 0.3) and np.any((V > 0) & (V < 0.1))


def test_fast_path_at_the_goal_and_with_per_robot_human_estimates():
    rng = np.random.default_rng(11)
    x, _, off, R = grid_team(rng, 80)
    xh = rng.normal(0, 0.3, (80, 2))
    p = BarrierParams(R=R, x0=(0.0, 0.0), d_s=1.0, R_z=2.0, R_s=6.0, delta=3.0)
    x_goal = xh + off
    V, G = value_and_gradient(x_goal, xh, off, p)
    Vr, Gr = casadi_reference(x_goal, xh, off, p)
    assert np.array_equal(V == 0, Vr == 0)
    np.testing.assert_allclose(V, Vr, rtol=1e-12, atol=0)
    np.testing.assert_allclose(G, Gr, rtol=1e-12, atol=1e-300)


def test_reused_lists_give_the_fresh_lists_results():
    """A large team moving in small steps: the kernel on Verlet-reused candidate lists returns
    exactly what it returns on lists built afresh (lists cleared before every call)."""
    rng = np.random.default_rng(2)
    x, xh, off, R = grid_team(rng, 200, jitter=0.3)
    p = BarrierParams(R=R, d_s=1.0, R_z=2.0, R_s=6.0, delta=3.0)
    barriers._VERLET.clear()
    value_and_gradient(x, xh, off, p)
    lists = barriers._VERLET[(200, p.R_s)]
    for _ in range(12):  # the team drifts 0.1 m per call (skin/2 = 0.75 m) and jitters
        x = x + [0.1, 0.0] + rng.uniform(-0.02, 0.02, x.shape)
        V, G = value_and_gradient(x, xh, off, p)
        barriers._VERLET.clear()
        Vf, Gf = value_and_gradient(x, xh, off, p)
        barriers._VERLET[(200, p.R_s)] = lists
        assert np.array_equal(V, Vf) and np.array_equal(G, Gf)
    assert 1 < lists.builds < 12  # rebuilt when a robot had moved skin/2, not every call


def brute_lists(x, r, inclusive=False):
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2))
    close = (d <= r) if inclusive else (d < r)
    np.fill_diagonal(close, False)
    close &= np.isfinite(d)
    return [list(np.flatnonzero(row)) for row in close]


@pytest.mark.parametrize("N", [3, 64, 65, 500])
@pytest.mark.parametrize("inclusive", [False, True])
def test_neighbour_lists_match_brute_force_in_order(N, inclusive):
    rng = np.random.default_rng(N)
    x = np.round(rng.uniform(0, 3 * np.sqrt(N), (N, 2)), 1)  # a grid of 0.1 m: pairs exactly at r
    x[N // 2] = np.nan
    nb = neighbour_lists(x, 2.0, inclusive=inclusive)
    expected = brute_lists(x, 2.0, inclusive)
    assert [list(nb.cols[nb.start[i]:nb.start[i + 1]]) for i in range(N)] == expected
    assert nb.K >= max(1, max(map(len, expected))) and nb.K & (nb.K - 1) == 0
    rows = [list(r[r >= 0]) for r in nb.index]
    assert rows == expected


def test_verlet_lists_hold_every_pair_while_robots_move_less_than_half_the_skin():
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 80, (300, 2))
    v = VerletLists(6.0, 1.5)
    for _ in range(30):
        x = x + rng.uniform(-0.2, 0.2, x.shape)
        nb = v.lists(x)
        for i, row in enumerate(brute_lists(x, 6.0)):
            assert set(row) <= set(nb.cols[nb.start[i]:nb.start[i + 1]])
    assert 1 < v.builds < 30


@pytest.mark.parametrize("layout", ["grid", "clusters", "line", "lone"])
def test_nearest_distances_equal_all_pairs(layout):
    rng = np.random.default_rng(["grid", "clusters", "line", "lone"].index(layout))
    if layout == "grid":
        x = rng.uniform(0, 100, (400, 2))
    elif layout == "clusters":
        x = np.concatenate([rng.normal(0, 1, (100, 2)), rng.normal(500, 3, (100, 2)), [[-1e4, 2e4]]])
    elif layout == "line":
        x = np.column_stack([np.arange(150) * 1.7, np.zeros(150)])
    else:
        x = np.concatenate([rng.uniform(0, 10, (99, 2)), [[1e6, -1e6]]])
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2))
    np.fill_diagonal(d, np.inf)
    assert np.array_equal(nearest_distances(x), d.min(axis=1))
    near, human, radius = barrier_distances(x, [1.0, 2.0], [0.5, -0.5])
    assert np.array_equal(near, d.min(axis=1))
    np.testing.assert_allclose(human, np.hypot(x[:, 0] - 1.0, x[:, 1] - 2.0), rtol=1e-15)
    np.testing.assert_allclose(radius, np.hypot(x[:, 0] - 0.5, x[:, 1] + 0.5), rtol=1e-15)
    assert barrier_distances(x[:1], [0.0, 0.0], [0.0, 0.0])[0][0] == np.inf
