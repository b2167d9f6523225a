"""Round 9's shortcuts against the formulas they replace (the same answers, bit for bit):
the cover's inside/meets tests one cover at a time against the (boxes × covers × 2) broadcast, the first
start per grid cell from integer keys against np.unique of the rows, the distance comparisons of the
compiled Levenberg–Marquardt step against np.hypot's, and Newton's compacted points against each start
run alone."""

import numpy as np
import pytest

from analysis.certify import critical as K
from analysis.certify import lm
from analysis.scenario import load_scenario


@pytest.fixture(scope="module")
def field():
    """paper-sim's robot 0 (goal (0, 3)) with three neighbours at their goals, the human at the origin."""
    p = load_scenario("paper-sim").nominal_params()
    return K._Field(p, (0.0, 3.0), (0.0, 0.0), [(3.0, 0.0), (-3.0, 0.0), (0.0, -3.0)])


def _broadcast(b, U):
    inside = np.any(np.all(b[:, None, 0:2] >= U[None, :, 0:2], 2) & np.all(b[:, None, 2:4] <= U[None, :, 2:4], 2), 1)
    meets = ~inside & np.any(np.all(b[:, None, 0:2] <= U[None, :, 2:4], 2)
                             & np.all(b[:, None, 2:4] >= U[None, :, 0:2], 2), 1)
    return inside, meets


def test_inside_meets_is_the_broadcast_formula():
    rng = np.random.default_rng(3)
    # a grid of 1/16 m boxes (edges shared exactly with the covers' edges) and random ones
    g = np.arange(-16, 16) / 16
    gx, gy = np.meshgrid(g, g, indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel(), gx.ravel() + 1 / 16, gy.ravel() + 1 / 16], 1)
    lo = rng.uniform(-1, 1, (3000, 2))
    rand = np.hstack([lo, lo + rng.uniform(0, 0.2, (3000, 2))])
    b = np.vstack([grid, rand])
    U = np.vstack([[-0.25, -0.25, 0.25, 0.25], [0.5, -0.125, 0.5625, 0.0], [-1.0, 0.75, -0.5, 1.0]])
    for covers in (U, U[:1], U[1:]):
        inside, meets = K._inside_meets(b, covers)
        ref_inside, ref_meets = _broadcast(b, covers)
        assert np.array_equal(inside, ref_inside) and np.array_equal(meets, ref_meets)
        assert inside.any() and meets.any() and not (inside | meets).all()


def test_first_per_cell_is_np_unique_of_the_floored_rows():
    rng = np.random.default_rng(4)
    pts = np.vstack([rng.uniform(-30, 30, (5000, 2)), rng.uniform(-0.2, 0.2, (3000, 2)),
                     np.repeat(rng.uniform(-5, 5, (50, 2)), 4, axis=0)])  # exact repeats too
    pts = pts[rng.permutation(len(pts))]
    for cell in (1 / 16, 1 / 8, 1.0):
        _, first = np.unique(np.floor(pts / cell), axis=0, return_index=True)
        got = K._first_per_cell(pts, cell)
        assert np.array_equal(got, np.sort(first))
    assert len(K._first_per_cell(pts[:0], 1 / 16)) == 0
    assert np.array_equal(K._first_per_cell(pts[:1], 1 / 16), [0])


def test_hypot_comparisons_are_np_hypots():
    rng = np.random.default_rng(5)
    r = 1.3
    t = rng.uniform(0, 2 * np.pi, 4000)
    a0, b0 = np.abs(r * np.cos(t)), np.abs(r * np.sin(t))
    # on the circle and a few ulps either side, far inside and outside, and the exact cases
    a = np.concatenate([a0, np.nextafter(a0, np.inf), np.nextafter(a0, 0), a0 * (1 + 1e-12), a0 * (1 - 1e-12),
                        rng.uniform(0, 3, 4000), [3.0, 0.0, 0.0, np.inf, np.nan, 1.3, 1e-200, 0.0]])
    b = np.concatenate([b0, b0, b0, b0, b0, rng.uniform(0, 3, 4000), [4.0, 0.0, 1.3, 1.0, 1.0, 0.0, 1e-200, np.nan]])
    for radius in (r, 5.0, 0.0):
        lo2, hi2 = radius * radius * (1 - lm._SURE), radius * radius * (1 + lm._SURE)
        got = np.array([lm._hypot_cmp(x, y, radius, lo2, hi2) for x, y in zip(a, b)])
        h = np.hypot(a, b)
        assert np.array_equal(got[:, 0], h >= radius) and np.array_equal(got[:, 1], h <= radius)
    # the circle itself is where both answers are taken from np.hypot: some of these are on it
    assert (np.hypot(a0, b0) == r).any()


def test_newton_from_many_starts_is_each_start_alone(field):
    rng = np.random.default_rng(6)
    x = np.asarray(field.goal) + rng.uniform(-6, 6, (60, 2))
    x = x[~field.outside_points(x)]
    kw = dict(gates=K._NEWTON_GATES, stall=K._NEWTON_STALL)
    together = K._newton(field, x.copy(), 0.25, **kw)
    alone = [p for k in range(len(x)) for p in K._newton(field, x[k:k + 1].copy(), 0.25, **kw)]
    assert len(together) > 0
    # _newton sorts by ‖g‖ and keeps one per 1e-6 m cell: the same set of points, bit for bit
    key = lambda ps: sorted(map(tuple, np.asarray(ps).reshape(-1, 2).tolist()))  # noqa: E731
    _, first = np.unique(np.floor(np.asarray(alone) / 1e-6), axis=0, return_index=True)
    assert set(key(together)) <= set(key(alone))
    assert len(together) == len(first)


def test_unique_rows_is_np_unique_of_the_rows():
    from analysis.certify.verify import _unique_rows

    rng = np.random.default_rng(7)
    g = np.arange(-8, 8) / 4
    rows = np.stack([rng.choice(g, 4000), rng.choice(g, 4000), rng.choice(g, 4000), rng.choice(g, 4000)], 1)
    for b in (rows, np.vstack([rows, rng.uniform(-3, 3, (500, 4))]), rows[:1], rows[:0],
              np.array([[0.0, 1.0, 2.0, 3.0], [-0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 2.0, 3.0]])):  # a signed zero
        keys, inv = _unique_rows(b)
        ref_keys, ref_inv = np.unique(b, axis=0, return_inverse=True)
        assert np.array_equal(keys, ref_keys) and np.array_equal(inv, ref_inv.ravel())
        assert np.array_equal(np.signbit(keys), np.signbit(ref_keys))
    assert len(_unique_rows(rows)[0]) < len(rows)  # duplicates merged


def test_critical_point_to_dict_is_asdict(field):
    from dataclasses import asdict

    s = K.find_critical_points(field.params, 0, (0.0, 3.0), (0.0, 0.0), field.Y, grid=3.0)
    assert s.points
    for p in s.points:
        d = p.to_dict()
        assert d == asdict(p) and list(d) == list(asdict(p))
        assert d["enclosure"] is not p.enclosure  # a copy, as asdict's
