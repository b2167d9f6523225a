"""The filter's compiled passes against their NumPy references: the rows (`assemble` vs
`assemble_numpy`, both modes), the residuals, the per-robot polygons, the record."""

import numpy as np
import pytest

from safety import QPFilter
from safety.qp_exact import _robot_rows, polygons, polygons_numpy
from safety.qp_rows import assemble_numpy


def same(a, b):
    """Equal to the last bits (1e-14 relative), with NaN and ±inf in the same places."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    if a.dtype.kind != "f":
        return np.array_equal(a, b)
    fin = np.isfinite(b)
    return (np.array_equal(np.isnan(a), np.isnan(b)) and np.array_equal(a[~fin & ~np.isnan(b)], b[~fin & ~np.isnan(b)])
            and np.allclose(a[fin], b[fin], rtol=1e-14, atol=1e-300))


CASES = [(4, None, 1.0, 0.0, 0.0), (40, 1.5, 1.0, 0.3, 0.1), (150, [0.5 + 0.01 * i for i in range(150)], 2.0, 0.2, 0.0)]


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
@pytest.mark.parametrize("N, speed_limit, power, e_v, e_x", CASES)
def test_compiled_rows_residuals_polygons_and_record_equal_numpy(params, random_instance, mode, N, speed_limit, power,
                                                                 e_v, e_x):
    rng = np.random.default_rng(N)
    x, human, vh, u_law = random_instance(rng, N, params, spread=1.6)
    xh = human + rng.normal(0, 0.2, (N, 2))  # one estimate per robot
    f = QPFilter(params, mode=mode, speed_limit=speed_limit, e_v=e_v, e_x=e_x, gamma=0.7, gamma_robot=2.0,
                 class_k_power=power)
    rows = f.rows(x, xh, vh)
    ref = assemble_numpy(rows.pattern, f.verlet.slots, x, xh, np.broadcast_to(vh, (N, 2)), params, f.class_k, e_v, e_x,
                         f._u_max(N))
    for name in ("other", "h", "a_i", "a_j", "lower", "upper", "enforced"):
        assert same(getattr(rows, name), getattr(ref, name)), name
    assert rows.enforced[2 * N:].any() and not rows.enforced[2 * N:].all()  # listed pairs on both sides of R_s
    for u in (u_law, rng.normal(0, 2, (N, 2))):
        assert same(rows.residual(u), ref.residual_numpy(u))
    if mode == "decentralized":
        index = _robot_rows(rows.pattern)
        for a, b in zip(polygons(rows, index), polygons_numpy(rows, index)):
            assert same(a, b)
    _, info = f.filter(x, xh, vh, u_law)
    assert info.status == "optimal" and len(info.law_violations) > 0
    rec = info.record()
    min_law = np.full(N, np.inf)
    np.minimum.at(min_law, rows.pattern.robot[rows.enforced], info.residual_law[rows.enforced])
    n_active = np.bincount(rows.pattern.robot[info.active], minlength=N)
    assert np.array_equal(rec["qp_min_residual_law"], min_law) and np.array_equal(rec["qp_n_active"], n_active)
