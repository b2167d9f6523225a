"""The critical-point search's shortcuts (issue 20 item 10) against the slow paths they replace:
the g-only enclosure against (g, H)'s g, the point test against the box test on degenerate boxes,
and Newton with its early stops against Newton without them (the same zeros)."""

import numpy as np
import pytest

from analysis.certify import critical as K
from analysis.scenario import load_scenario


@pytest.fixture(scope="module")
def field():
    """paper-sim's robot 0 (goal (0, 3)) with three neighbours at their goals, the human at the origin."""
    p = load_scenario("paper-sim").nominal_params()
    return K._Field(p, (0.0, 3.0), (0.0, 0.0), [(3.0, 0.0), (-3.0, 0.0), (0.0, -3.0)])


def test_gradient_only_encloses_exactly_what_the_hessian_function_gives_for_g(field):
    rng = np.random.default_rng(1)
    lo = rng.uniform(-30, 30, (500, 2))
    hi = lo + rng.uniform(0, 0.5, (500, 2)) * (rng.random((500, 1)) < 0.5)  # boxes and points
    g, _ = field(lo, hi)
    g1 = field.gradient(lo, hi)
    assert np.array_equal(g.bad, g1.bad)
    ok = ~g.bad
    assert np.array_equal(g.lo[ok], g1.lo[ok]) and np.array_equal(g.hi[ok], g1.hi[ok])


def test_outside_points_is_outside_of_the_degenerate_boxes(field):
    rng = np.random.default_rng(2)
    x = np.vstack([rng.uniform(-60, 60, (4000, 2)),
                   # on and near the circles: the safety discs of the human and a neighbour, the workspace's edge
                   np.c_[0.0, 0.0] + field.params.d_s_h * np.c_[np.cos(t := rng.uniform(0, 7, 200)), np.sin(t)],
                   np.c_[3.0, 0.0] + field.params.d_s * np.c_[np.cos(t), np.sin(t)],
                   np.asarray(field.params.x0) + field.params.R * np.c_[np.cos(t), np.sin(t)]])
    assert np.array_equal(field.outside_points(x), field.outside(x, x))
    assert field.outside_points(x).any() and not field.outside_points(x).all()


def test_early_newton_gates_lose_zeros_from_far_starts_and_the_default_ones_do_not(field):
    """From a 0.25 m grid over 16 m × 16 m (starts far from most zeros) the 60-step search without gates
    finds a zero near (4.25, 4.17) only from starts that crawl at ‖g‖ ~ 1e-2 for 40 steps: gates after
    5, 10, 20 steps miss it (why the gates sit later, and why the grid search, with no exhaustive pass
    to catch a miss, takes every step); the default gates keep every zero of this grid."""
    g = np.arange(-8, 8, 0.25) + 0.1
    x = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    x = x[~field.outside_points(x)]
    plain = np.asarray(K._newton(field, x.copy(), 0.25))
    early = np.asarray(K._newton(field, x.copy(), 0.25, gates=((5, 1e-2), (10, 1e-3), (20, 1e-4))))
    d = np.linalg.norm(plain[:, None] - early[None], axis=2)
    assert np.all(d.min(0) < 1e-9)  # the early-gated zeros are the plain search's ...
    assert (d.min(1) > 1e-3).sum() >= 1  # ... but not all of them
    gated = np.asarray(K._newton(field, x.copy(), 0.25, gates=K._NEWTON_GATES))
    d = np.linalg.norm(plain[:, None] - gated[None], axis=2)
    assert np.all(d.min(0) < 1e-9) and np.all(d.min(1) < 1e-9)


def _key(p):
    return (p.type, p.certificate, tuple(np.round(p.centre, 7)))


@pytest.mark.parametrize("human, neighbours", [((0.0, 0.0), []), ((0.0, 0.0), [(3.0, 0.0), (-3.0, 0.0), (0.0, -3.0)])])
def test_exhaustive_search_certifies_the_same_zeros_with_and_without_the_gates(human, neighbours):
    """The exhaustive pass over the cells a decrease region (Theorem 1, human at rest, 0.25 m cells)
    leaves unproved, then Newton from its boxes: the same certified zeros and the same uncertified
    candidates with the gates and the stall stop as without (the reference: every start takes all 60 steps)."""
    from analysis.certify.verify import Resolution, Setting, verify_decrease

    p = load_scenario("paper-sim").nominal_params()
    st = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=human, neighbours=tuple(neighbours))
    r = verify_decrease(st, Resolution(cell=0.25, max_boxes=20_000))
    cells = r.boxes[r.status != 0]
    a = K.find_critical_points(p, 0, (0.0, 3.0), human, neighbours, cells=cells, budget=4000)
    b = K.find_critical_points(p, 0, (0.0, 3.0), human, neighbours, cells=cells, budget=4000, newton_gates=(),
                               newton_stall=None)
    assert len(a.points) >= 1
    assert sorted(map(_key, a.points)) == sorted(map(_key, b.points))
    assert [c["centre"] for c in a.candidates] == [c["centre"] for c in b.candidates]
    assert a.summary()["complete"] == b.summary()["complete"]


def test_a_static_human_verifies_theorem_1_once_and_both_entries_are_that_region():
    """With no human path (v_max = 0) Theorem 1's problem is Theorem 1-at-rest's: one region serves both,
    and it is what verify_decrease gives for that problem on its own (the reference)."""
    from analysis.certify.certify import THEOREM_1_AT_REST, certify
    from analysis.certify.verify import Resolution, Setting, verify_decrease

    sc = load_scenario("paper-sim").with_overrides(
        {"robots.initial": [[0.0, 5.0]], "robots.offsets": [[0.0, 3.0]], "human.waypoints": []})
    res = Resolution(cell=0.5, initial=2.0, max_boxes=4000)
    cert = certify(sc, law="nominal", resolution=res, bar=False, measure=False)
    regions = {th: r for th, _, _, r in cert["_results"]}
    assert set(regions) == {1, THEOREM_1_AT_REST} and regions[1] is regions[THEOREM_1_AT_REST]
    p = sc.nominal_params()
    ref = verify_decrease(Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0),
                                  gain=float(sc.get("control.gain"))), res)
    assert np.array_equal(ref.boxes, regions[1].boxes) and np.array_equal(ref.status, regions[1].status)
    e1, e0 = ([e for e in cert["decrease"] if e["theorem"] == th][0] for th in (1, THEOREM_1_AT_REST))
    assert e1["areas"] == e0["areas"] and e1["rho_certified"] == e0["rho_certified"]


def test_a_moving_human_still_verifies_theorem_1_apart():
    from analysis.certify.certify import THEOREM_1_AT_REST, certify
    from analysis.certify.verify import Resolution

    sc = load_scenario("paper-sim").with_overrides({"robots.initial": [[0.0, 5.0]], "robots.offsets": [[0.0, 3.0]]})
    cert = certify(sc, law="nominal", resolution=Resolution(cell=1.0, initial=2.0, max_boxes=2000), bar=False,
                   measure=False, human_positions=np.array([[0.0, 0.0]]))
    regions = {th: r for th, _, _, r in cert["_results"]}
    assert regions[1] is not regions[THEOREM_1_AT_REST]


def test_krawczyk_evaluates_centres_only_where_the_box_test_left_the_box_open(field):
    """Boxes far from every zero are excluded by g over X alone (no g(c) evaluated for them); a small box
    around a zero Newton finds is proved to hold exactly one, with that zero in K(X) ∩ X."""
    calls = []
    real = field.gradient

    def counting(lo, hi):
        calls.append(len(lo))
        return real(lo, hi)

    field.gradient = counting
    try:
        far = np.array([[20.0, 20.0], [-25.0, 10.0]])
        none, one, *_ = K._krawczyk(field, far, far + 0.1)
        assert none.all() and not one.any() and calls == []
        g = np.arange(-8, 8, 0.5) + 0.1
        x = np.array(np.meshgrid(g, g)).reshape(2, -1).T
        z = np.asarray(K._newton(field, x[~field.outside_points(x)], 0.25))[0]
        none, one, klo, khi, _ = K._krawczyk(field, (z - 1e-6)[None], (z + 1e-6)[None])
        assert one[0] and not none[0] and calls == [1]
        assert np.all(klo[0] <= z) and np.all(z <= khi[0])
    finally:
        del field.gradient


def test_krawczyk_g_first_decides_every_box_as_the_full_test_and_skips_h_where_g_excludes(field):
    """The exhaustive pass's g-first mode: the same (no zero, unique, K ∩ X) for every box as the test that
    evaluates (g, H) on all of them, with (g, H) evaluated only on the boxes that g alone does not exclude."""
    rng = np.random.default_rng(3)
    lo = rng.uniform(-30, 30, (3000, 2))
    hi = lo + rng.uniform(1e-4, 1.0, (3000, 1))
    g = np.arange(-8, 8, 0.5) + 0.1
    x = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    z = np.asarray(K._newton(field, x[~field.outside_points(x)], 0.25))
    lo, hi = np.vstack([lo, z - 1e-6, z - 1e-3]), np.vstack([hi, z + 1e-6, z + 1e-3])  # boxes that hold zeros
    keep = ~field.outside(lo, hi)
    lo, hi = lo[keep], hi[keep]
    full = K._krawczyk(field, lo, hi)
    calls = []
    real = type(field).__call__

    def counting(self, a, b):
        calls.append(len(a))
        return real(self, a, b)

    type(field).__call__ = counting
    try:
        first = K._krawczyk(field, lo, hi, g_first=True)
    finally:
        type(field).__call__ = real
    for a, b in zip(full[:4], first[:4]):
        assert np.array_equal(a, b)
    assert first[1].any() and first[0].any() and not (first[0] & first[1]).any()
    gx = field.gradient(lo, hi)
    excluded = ~gx.bad.any(0) & K._excludes_zero(gx)
    assert excluded.sum() > len(lo) // 4 and calls == [int((~excluded).sum())]


def test_compiled_lm_step_is_the_numpy_step_bit_for_bit(field):
    """`_lm_step` (compiled loops, `analysis.certify.lm`) against `_lm_step_numpy` (the NumPy operations it
    replaced) over 40 steps from a grid that meets the safety discs and the workspace's edge: the same
    points, gradients, Hessians, norms and damping, bit for bit, with steps both kept and undone."""
    from analysis.certify.compiled import compiled_float

    f = compiled_float(field.f.f)
    fixed = [v.reshape(-1, 1) for v in field.fixed]
    gH = lambda p: tuple(a.T for a in f([p.T] + fixed))  # noqa: E731
    g = np.arange(-30, 30, 0.37) + 0.01
    x = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    x = x[~field.outside_points(x)]
    g0, H0 = gH(x)
    a = (x, g0, H0, np.where(np.all(np.isfinite(g0), 1), np.linalg.norm(g0, axis=1), np.inf), np.full(len(x), 1e-6))
    a = tuple(v[np.isfinite(a[3])] for v in a)
    b = tuple(v.copy() for v in a)
    kept = undone = 0
    for _ in range(40):
        a2 = K._lm_step(field, gH, *a)
        b2 = K._lm_step_numpy(field, gH, *b)
        for u, v in zip(a2, b2):
            assert np.array_equal(u, v, equal_nan=True)
        kept += int((a2[3] < a[3]).sum())
        undone += int((a2[4] > a[4]).sum())
        a, b = a2, b2
    assert kept > 1000 and undone > 1000


def _refuted_and_bounded(monkeypatch, theorem: int, cell: float):
    """verify_decrease on paper-sim's robot 0 (human at the origin) with the boxes refuted at their centres
    and the boxes given to the interval bound recorded."""
    from analysis.certify import verify
    from analysis.certify.certify import _error_bounds, _settings

    sc = load_scenario("paper-sim")
    st = _settings(sc, sc.get("law"), 0, np.zeros(2), _error_bounds(sc, None, None), theorem)
    refuted, bounded, at_centres = [], [], []
    real_refute, real_bound, real_centres = verify._refute, verify._Evaluator.upper_bound, verify._centres

    def centres(lo, hi, s):
        at_centres.append(np.hstack([lo, hi]))
        return real_centres(lo, hi, s)

    def refute(ev, s, pts, owner, n, cex, mx):
        found = real_refute(ev, s, pts, owner, n, cex, mx)
        if at_centres:
            refuted.append(at_centres.pop()[found])
        return found

    def bound(self, lo, hi):
        bounded.append(np.hstack([lo, hi]))
        return real_bound(self, lo, hi)

    monkeypatch.setattr(verify, "_centres", centres)
    monkeypatch.setattr(verify, "_refute", refute)
    monkeypatch.setattr(verify._Evaluator, "upper_bound", bound)
    res = verify.verify_decrease(st, verify.Resolution(cell=cell, max_boxes=4000))
    return res, np.vstack(refuted + [np.zeros((0, 12))]), np.vstack(bounded + [np.zeros((0, 12))])


def test_decrease_refutes_box_centres_before_bounding_and_bounds_only_the_rest(monkeypatch):
    """verify_decrease confirms counterexamples at the box centres first: a box refuted there is never
    given to the interval bound (no sound bound < 0 holds over a point with W ≥ 0), every other box is,
    and each box of a batch is counted once against the budget."""
    res, R, B = _refuted_and_bounded(monkeypatch, 1, 2.0)  # Theorem 1, the human walking: most boxes refuted
    assert len(R) > len(B) > 0 and res.count("refuted") > 0
    assert not set(map(tuple, R.tolist())) & set(map(tuple, B.tolist()))
    assert res.n_evaluated == len(R) + len(B)
    res, R, B = _refuted_and_bounded(monkeypatch, 4, 2.0)  # Theorem 4: every evaluated box refuted at its centre
    assert len(R) == res.n_evaluated > 0 and len(B) == 0


def test_split_names_each_childs_parent_the_box_that_holds_it():
    """worst.py takes a child's margin level from `_split`'s parent index (it searched for the parent
    whose box holds the child's centre before): every child lies in its parent, in no other box of the
    split, and every split box's children are its own."""
    from analysis.certify.verify import Resolution, Setting, _initial_boxes, _split

    p = load_scenario("paper-sim").nominal_params()
    st = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0), rho1=0.6, e_x=0.9)
    res = Resolution(cell=0.5, initial=2.0)
    lo, hi = _initial_boxes(st, res)
    for _ in range(3):  # x, then errors: children of both kinds of split
        clo, chi, final, parent = _split(lo, hi, st, res, parents=True)
        plo, phi = lo[~final], hi[~final]
        assert len(parent) == len(clo) and parent.min() == 0 and parent.max() == len(plo) - 1
        assert np.all(plo[parent] <= clo) and np.all(chi <= phi[parent])
        c = 0.5 * (clo + chi)
        holders = np.all((c[:, None] >= plo[None]) & (c[:, None] <= phi[None]), axis=2)
        assert np.array_equal(np.argmax(holders, axis=1), parent) and np.all(holders.sum(1) == 1)
        lo, hi = clo[::7], chi[::7]


def test_at_rest_without_errors_the_region_skips_the_counterexample_search_and_ends_the_same(monkeypatch):
    """With the human at rest and no error W = −k‖∇V_i‖² ≤ 0: the centres' test and the leaves' ascent can
    find nothing, and the region skips them (`verify.nothing_to_refute`) with the same cells, statuses and
    box count as with the search, and the random stream where the search would have left it."""
    from analysis.certify import verify as Vf
    from analysis.certify.refute import PointModel, ascend, ascent_draws
    from analysis.certify.verify import Resolution, Setting, verify_decrease

    p = load_scenario("paper-sim").nominal_params()
    st = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0),
                 neighbours=((3.0, 0.0), (-3.0, 0.0)))
    res = Resolution(cell=0.125, max_boxes=40_000)
    r1, g1 = np.random.default_rng(5), np.random.default_rng(5)
    fast = verify_decrease(st, res, r1)
    assert Vf.nothing_to_refute(st)
    monkeypatch.setattr(Vf, "nothing_to_refute", lambda s: False)
    slow = verify_decrease(st, res, g1)
    assert fast.count("undecided") > 0 and fast.count("proved") > 0  # leaves were left to search
    assert np.array_equal(fast.boxes, slow.boxes) and np.array_equal(fast.status, slow.status)
    assert fast.n_evaluated == slow.n_evaluated and not slow.counterexamples
    assert r1.random() == g1.random()
    # ascent_draws alone: the draws of ascend
    pm = PointModel(Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0), rho1=0.5, e_x=0.3,
                            neighbours=((3.0, 0.0),)))
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    lo = np.array([[5.0, 5.0], [6.0, 6.0], [7.0, -7.0]])
    ascend(pm, lo, lo + 0.25, a, starts=2)
    ascent_draws(pm, 3, b, starts=2)
    assert a.random() == b.random()


def test_the_stall_stop_ends_creeping_starts_and_keeps_the_zeros(field, monkeypatch):
    """Newton from the centres of the exhaustive pass's unresolved boxes (paper-sim's robot 0, three
    neighbours, the cells a Theorem 1-at-rest region leaves): with the stall stop (`_NEWTON_STALL`) fewer
    point-steps, and the same converged points as with the level gates alone (each within 1e-6 m: another
    start may reach a zero first)."""
    from analysis.certify.verify import Resolution, Setting, verify_decrease

    p = field.params
    st = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0), neighbours=tuple(map(tuple, field.Y)))
    r = verify_decrease(st, Resolution(cell=0.25, max_boxes=20_000))
    cells = r.boxes[r.status != 0]
    ex = K.exhaust(field, cells[:, 0:2], cells[:, 2:4], 1 / 256, 4000)
    b = ex.unresolved[~ex._at_goal()]
    pts = 0.5 * (b[:, 0:2] + b[:, 2:4])
    _, first = np.unique(np.floor(pts / (1 / 16)), axis=0, return_index=True)
    pts = pts[np.sort(first)]
    steps = []
    real = K._lm_step
    monkeypatch.setattr(K, "_lm_step", lambda fld, gH, x, *a: (steps.append(len(x)), real(fld, gH, x, *a))[1])
    gates = np.asarray(K._newton(field, pts.copy(), 0.25, gates=K._NEWTON_GATES))
    n_gates, steps[:] = sum(steps), []
    stall = np.asarray(K._newton(field, pts.copy(), 0.25, gates=K._NEWTON_GATES, stall=K._NEWTON_STALL))
    assert sum(steps) < n_gates and len(gates) > 0
    d = np.linalg.norm(gates[:, None] - stall[None], axis=2)
    assert np.all(d.min(1) < 1e-6) and np.all(d.min(0) < 1e-6)  # one zero per 1e-6 m cell (`_newton`)


def test_box_distances_per_coordinate_are_the_array_formulas_bit_for_bit():
    """verify's and critical's box distances on rows of boxes, computed per coordinate, against the (n, 2)
    array formulas they replace (the same operations: the same floats, infinite ends included)."""
    from analysis.certify import verify as Vf

    rng = np.random.default_rng(4)
    lo = rng.uniform(-20, 20, (3000, 2))
    hi = lo + rng.uniform(0, 1, (3000, 2)) * (rng.random((3000, 1)) < 0.8)
    lo[:5, 0], hi[5:9, 1] = -np.inf, np.inf
    for p in (rng.uniform(-3, 3, 2), (0.0, 0.0)):
        near = np.hypot(*np.maximum(np.maximum(lo - np.asarray(p), np.asarray(p) - hi), 0.0).T)
        far = np.hypot(*np.maximum(np.abs(lo - np.asarray(p)), np.abs(hi - np.asarray(p))).T)
        for got, want in ((Vf._near_dist(lo, hi, p), near), (Vf._far_dist_lohi(lo, hi, p), far),
                          (K._box_dist(lo, hi, p)[0], near), (K._box_dist(lo, hi, p)[1], far)):
            assert np.array_equal(got, want)
