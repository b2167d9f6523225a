"""The compiled Krawczyk operator (`analysis.certify.krawczyk`) against the NumPy one it replaced
(`critical._krawczyk_operator_numpy`, `intervals`' arithmetic one array operation at a time): the same
bounds bit for bit and the same decisions, on boxes around real zeros (where the test passes), random
boxes of every size, points, and boxes whose enclosures are unbounded."""

import numpy as np
import pytest

from analysis.certify import critical as K
from analysis.certify import intervals as I
from analysis.certify.krawczyk import krawczyk_bounds
from analysis.scenario import load_scenario


@pytest.fixture(scope="module")
def field():
    p = load_scenario("paper-sim").nominal_params()
    return K._Field(p, (0.0, 3.0), (0.0, 0.0), [(3.0, 0.0), (-3.0, 0.0), (0.0, -3.0)])


def _operands(field, lo, hi):
    _, H = field(lo, hi)
    with np.errstate(invalid="ignore"):
        Hm = np.where(np.isfinite(H.lo) & np.isfinite(H.hi), 0.5 * (H.lo + H.hi), 0.0)
    det = Hm[0] * Hm[3] - Hm[2] * Hm[1]
    k = np.flatnonzero(~H.bad.any(0) & (np.abs(det) > 1e-300))
    return lo[k], hi[k], K._sub(H, k), Hm[:, k], det[k]


def test_compiled_operator_is_the_numpy_operator_bit_for_bit(field):
    g = np.arange(-8, 8, 0.5) + 0.1
    x = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    z = np.asarray(K._newton(field, x[~field.outside_points(x)], 0.25))
    assert len(z) >= 3
    r = np.asarray(K._RADII + K._COVER_RADII)
    rng = np.random.default_rng(7)
    lo = rng.uniform(-25, 25, (20000, 2))
    hi = lo + rng.choice([0.0, 1e-9, 1e-6, 1e-3, 1 / 64, 1 / 4, 2.0], (20000, 1)) * rng.uniform(0.5, 1, (20000, 2))
    lo = np.vstack([(z[:, None] - r[None, :, None]).reshape(-1, 2), lo])
    hi = np.vstack([(z[:, None] + r[None, :, None]).reshape(-1, 2), hi])
    args = _operands(field, lo, hi)
    a = K._krawczyk_operator(field, *args)
    b = K._krawczyk_operator_numpy(field, *args)
    for u, v in zip(a, b):
        assert np.array_equal(u, v)
    assert a[2].sum() >= len(z) and a[3].sum() > 1000  # both decisions exercised


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf·0 and overflow are the point of these inputs
def test_compiled_bounds_with_unbounded_and_zero_entries():
    """Infinite enclosures (0·∞ = 0, ∞ − ∞ the whole line) and exact zeros, against `intervals`."""
    rng = np.random.default_rng(8)
    n = 4000
    vals = np.array([0.0, -0.0, 1.0, -2.5, 1e-300, 1e300, np.inf, -np.inf, 3.0])

    def iv(shape):
        a, b = rng.choice(vals, shape), rng.choice(vals, shape)
        a = np.where(rng.random(shape) < 0.5, a, rng.normal(size=shape))
        b = np.where(rng.random(shape) < 0.5, b, rng.normal(size=shape))
        return np.minimum(a, b), np.maximum(a, b)

    lo = rng.normal(size=(n, 2)) * rng.choice([0.0, 1.0, 1e300], (n, 1))  # X finite, points among them
    hi = lo + rng.choice([0.0, 1e-300, 1e-9, 1.0], (n, 2))
    c = 0.5 * (lo + hi)
    gl, gh = iv((2, n))
    Hl, Hh = iv((4, n))
    Y = rng.choice(vals, (4, n)) * (rng.random((4, n)) < 0.7) + rng.normal(size=(4, n))
    Klo, Khi = krawczyk_bounds(lo, hi, c, gl, gh, Hl, Hh, Y)
    # the reference: intervals' operations, as critical._krawczyk_operator_numpy composes them
    P = lambda a: I.Interval.of(np.where(np.isfinite(a), a, 0.0))  # noqa: E731
    gc = [I.Interval(gl[r], gh[r], np.zeros(n, bool)) for r in range(2)]
    Hr = [I.Interval(Hl[r], Hh[r], np.zeros(n, bool)) for r in range(4)]
    dev = [I.sub(I.Interval.of(lo[:, q], hi[:, q]), I.Interval.of(c[:, q])) for q in range(2)]
    for r in range(2):
        acc = I.sub(I.Interval.of(c[:, r]), I.add(I.mul(P(Y[r]), gc[0]), I.mul(P(Y[r + 2]), gc[1])))
        for q in range(2):
            YH = I.add(I.mul(P(Y[r]), Hr[2 * q]), I.mul(P(Y[r + 2]), Hr[1 + 2 * q]))
            acc = I.add(acc, I.mul(I.sub(I.Interval.of(np.full(n, float(r == q))), YH), dev[q]))
        assert np.array_equal(Klo[:, r], acc.lo) and np.array_equal(Khi[:, r], acc.hi)
    assert np.isinf(Klo).any() and np.isfinite(Klo).any()
