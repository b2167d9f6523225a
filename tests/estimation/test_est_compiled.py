"""The compiled active–passive update against today's NumPy implementation (compiled=False),
piece by piece and over whole runs: the sensing graph, the Bessel coefficients of the
Chebyshev flow, Δ̂'s closed form, and the exact flow."""

import math

import numpy as np
import pytest
from scipy.special import ive

import estimation.active_passive as ap
import estimation.active_passive_flow as flow
from estimation import ActivePassiveConfig, ActivePassiveEstimator, human_measurements, sensing_graph
from safety.neighbours import neighbour_lists

D_SIM = np.array([[0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [3.0, 0.0]])


def walk(t):
    return (np.array([10 * math.cos(0.05 * t), 10 * math.sin(0.05 * t)]),
            np.array([-0.5 * math.sin(0.05 * t), 0.5 * math.cos(0.05 * t)]))


@pytest.mark.parametrize("n, cfg", [
    (4, ActivePassiveConfig()),
    (4, ActivePassiveConfig(delta_hat_max_p=0.5, delta_hat_max_v=0.1)),   # (23)'s band: split steps
    (12, ActivePassiveConfig(R_k=1.0)),
])
def test_compiled_exact_update_equals_numpy_update(n, cfg):
    """Robots around a walking human, Δ_p = 5 m, Δ_v = 1 m/s, a dropped sample now and then:
    the compiled update and the NumPy one stay within 1e-12 (relative) over 200 steps and
    split the same steps."""
    side = math.ceil(math.sqrt(n))
    offsets = D_SIM if n == 4 else np.array([(3.0 * (i % side) - 3.0, 3.0 * (i // side) - 3.0) for i in range(n)])
    rng = np.random.default_rng(n)
    fast, ref = (ActivePassiveEstimator(n, cfg, integrator="exact", compiled=c) for c in (True, False))
    xh, vh = walk(0.0)
    samples = human_measurements(rng, xh, vh, xh + offsets, 5.0, 1.0, 6.0)
    for e in (fast, ref):
        e.reset(*samples, xh + offsets)
    split = 0
    for step in range(200):
        xh, vh = walk(0.05 * step)
        pos, vel = human_measurements(rng, xh, vh, xh + offsets, 5.0, 1.0, 6.0)
        if step % 17 == 3:
            pos[1], vel[2, 0] = np.nan, np.inf
        for e in (fast, ref):
            e.update(pos, vel, xh + offsets, 0.05)
        assert fast.substeps == ref.substeps
        split += fast.substeps > 1
        for a, b in ((fast.xi, ref.xi), (fast.p, ref.p), (fast.delta_hat, ref.delta_hat), (fast.k, ref.k)):
            assert np.all(np.abs(a - b) <= 1e-12 * max(np.abs(b).max(), 1.0))
    assert (split > 0) == (cfg.delta_hat_max_p < 1.0)


@pytest.mark.parametrize("n", [5, 64, 65, 300])
def test_sensing_lists_equal_the_dense_graph_and_the_law_lists(n):
    """On a lattice (pairs at exactly R_s) shifted off the representable grid, with a missing row."""
    rng = np.random.default_rng(n)
    side = math.ceil(math.sqrt(n))
    x = np.array([(3.0 * (i % side), 3.0 * (i // side)) for i in range(n)]) + rng.uniform(-1, 1, 2)
    x[n // 3] = np.nan
    start, cols = flow.sensing_lists(x, 6.0)
    A = sensing_graph(x, 6.0)
    assert [list(cols[start[i]:start[i + 1]]) for i in range(n)] == [list(np.flatnonzero(r)) for r in A]
    nb = neighbour_lists(x, 6.0, inclusive=True)
    assert np.array_equal(start, nb.start) and np.array_equal(cols, nb.cols)


@pytest.mark.parametrize("c", [1e-3, 0.4, 6.0, 12.75, 40.0])
def test_bessel_coefficients_and_their_truncation(c):
    a = flow.bessel_coefficients(c, 1e-10)
    k = np.arange(len(a) + 60)
    exact = ive(k, c)
    np.testing.assert_allclose(a, exact[:len(a)], rtol=1e-12, atol=1e-300)
    assert 2 * exact[len(a):].sum() <= 1e-10 < 2 * exact[len(a) - 1:].sum()


def test_delta_hat_closed_form_equals_numpy_inside_and_through_the_band():
    rng = np.random.default_rng(8)
    n = 400
    dmax = np.array([0.5, 0.5, 0.1, 0.1])
    Gamma = np.array([5.0, 5.0, 8.0, 8.0])
    dh0 = rng.uniform(-1, 1, (n, 4)) * dmax
    b = rng.uniform(-3, 3, (n, 4)) * dmax
    k = np.where(rng.random((n, 4)) < 0.2, 0.0, rng.uniform(0, 1, (n, 4)))
    informed = (k > 0) & (rng.random((n, 4)) < 0.9)
    ref = ap._delta_hat_path(dh0, b, k, informed, np.broadcast_to(Gamma, (n, 4)), np.broadcast_to(dmax, (n, 4)), 0.05)
    got = flow.delta_hat_path(dh0, b, k, informed, Gamma, dmax, 0.05, ap.PROJ_EPS)
    assert ref[3] and got[3]
    for r, g in zip(ref[:3], got[:3]):
        np.testing.assert_allclose(g, r, rtol=1e-13, atol=1e-15)


def test_reused_candidate_lists_give_the_fresh_graphs_results():
    """200 robots drifting 0.1 m per step (skin/2 = 0.75 m): the update on Verlet-reused
    candidate lists equals, bit for bit, the update on lists built afresh every step."""
    rng = np.random.default_rng(6)
    side = 15
    robots = np.array([(3.0 * (i % side), 3.0 * (i // side)) for i in range(200)]) + rng.uniform(-0.5, 0.5, (200, 2))
    reused, fresh = ActivePassiveEstimator(200), ActivePassiveEstimator(200)
    xh = robots.mean(axis=0)
    samples = human_measurements(rng, xh, np.zeros(2), robots, 0.5, 0.1, 6.0)
    for e in (reused, fresh):
        e.reset(*samples, robots)
    for step in range(20):
        robots = robots + [0.1, 0.0] + rng.uniform(-0.02, 0.02, robots.shape)
        pos, vel = human_measurements(rng, xh, np.zeros(2), robots, 0.5, 0.1, 6.0)
        fresh._verlet = None
        for e in (reused, fresh):
            e.update(pos, vel, robots, 0.05)
        assert np.array_equal(reused.xi, fresh.xi) and np.array_equal(reused.p, fresh.p)
    assert 1 < reused.lists_built < 10 and fresh.lists_built == 20
