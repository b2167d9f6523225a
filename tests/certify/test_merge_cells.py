"""The cell list of certificate.json and the report's maps: the verifier's cells merged into rectangles
of one status without losing or moving any (every point of the plane keeps its status), on a real
decrease region (quadtree cells of several sizes) and on a hand-made case."""

import numpy as np

from analysis.certify.certify import merge_cells
from analysis.certify.verify import Resolution, Setting, verify_decrease
from safety.params import BarrierParams


def _raster(rows: np.ndarray, h: float, origin: np.ndarray, n: int) -> np.ndarray:
    g = np.full((n, n), -1)
    for r in rows:
        i0, j0 = np.round((r[:2] - origin) / h).astype(int)
        i1, j1 = np.round((r[2:4] - origin) / h).astype(int)
        assert np.all(g[i0:i1, j0:j1] == -1)  # disjoint
        g[i0:i1, j0:j1] = r[4]
    return g


def test_merge_is_lossless_on_a_decrease_region():
    p = BarrierParams(R=29.0, x0=(0.0, 0.0), d_s=2.1)
    res = verify_decrease(Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0)),
                          Resolution(), np.random.default_rng(0))
    m = merge_cells(res.boxes, res.status)
    assert len(m) < 0.7 * len(res.boxes)
    h = float((res.boxes[:, 2] - res.boxes[:, 0]).min())
    origin = res.boxes[:, :2].min(0)
    n = int(np.ceil(float((res.boxes[:, 2:4].max(0) - origin).max()) / h))
    assert np.array_equal(_raster(np.column_stack([res.boxes, res.status]), h, origin, n), _raster(m, h, origin, n))
    for s in np.unique(res.status):  # the same area per status
        a = lambda c: float(np.prod(c[:, 2:4] - c[:, 0:2], axis=1).sum())  # noqa: E731
        assert a(m[m[:, 4] == s]) == a(res.boxes[res.status == s])


def test_merge_joins_only_touching_cells_of_one_status():
    b = np.array([[0, 0, 1, 1], [1, 0, 2, 1], [2, 0, 3, 1], [0, 1, 1, 2], [1, 1, 2, 2], [2, 1, 3, 2], [4, 0, 5, 1]], float)
    st = np.array([1, 1, 2, 1, 1, 1, 1])
    m = merge_cells(b, st)
    got = sorted(map(tuple, m.tolist()))
    # row 0: [0,2] of 1, [2,3] of 2, [4,5] of 1 (a gap at 3–4); row 1: [0,3] of 1; then [0,2] of rows 0–1
    # cannot join [0,3] of row 1 (different x-range)
    assert got == sorted([(0, 0, 2, 1, 1), (2, 0, 3, 1, 2), (4, 0, 5, 1, 1), (0, 1, 3, 2, 1)])
    assert len(merge_cells(np.zeros((0, 4)), np.zeros(0))) == 0
