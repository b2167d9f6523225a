"""The bump between (11) and (12): C¹, σ(R_z) = 1, σ(R_s) = 0, zero slope at both ends."""

import numpy as np
import pytest

from safety import bump

CASES = [(3.0, 6.0), (5.5, 10.0), (0.5, 0.7), (9.0, 12.0)]


@pytest.mark.parametrize("R_z,R_s", CASES)
def test_values_at_the_ends(R_z, R_s):
    assert bump(R_z, R_z, R_s) == pytest.approx(1.0, abs=1e-12)
    assert bump(R_s, R_z, R_s) == pytest.approx(0.0, abs=1e-12)
    inside = bump(np.linspace(R_z, R_s, 101), R_z, R_s)
    assert np.all(np.diff(inside) <= 1e-15) and inside.min() >= 0 and inside.max() <= 1


@pytest.mark.parametrize("R_z,R_s", CASES)
def test_continuously_differentiable(R_z, R_s):
    h = 1e-7 * (R_s - R_z)
    for end in (R_z, R_s):
        left = (bump(end, R_z, R_s) - bump(end - h, R_z, R_s)) / h
        right = (bump(end + h, R_z, R_s) - bump(end, R_z, R_s)) / h
        assert abs(left) < 1e-5 and abs(right) < 1e-5
    d = np.linspace(R_z - 1, R_s + 1, 20001)
    slope = np.diff(bump(d, R_z, R_s)) / np.diff(d)
    # No jump in the derivative anywhere: between grid points it changes at most by
    # max|σ''|·Δd = 6/(R_s − R_z)²·Δd, while a kink would change it by O(1/(R_s − R_z)).
    assert np.max(np.abs(np.diff(slope))) <= 1.01 * 6 / (R_s - R_z) ** 2 * (d[1] - d[0])


def test_printed_coefficient_is_a_typo():
    """bump() is the cubic with B = 3(R_z+R_s)/(R_z−R_s)³, not the seed's B = 3(R_z+R_s)³.

    With s = (d − R_z)/(R_s − R_z) the corrected cubic is the smoothstep 1 − 3s² + 2s³ (expand
    A d³ + B d² + C d + D with d = R_z + s(R_s − R_z)): σ = 1/2 at the midpoint, 27/32 at s = 1/4,
    5/32 at s = 3/4, whatever the radii.  The printed B adds (3(R_z+R_s)³ − 3(R_z+R_s)/(R_z−R_s)³)·d²,
    which at R_z = 3, R_s = 6 and d = R_z is (2187 + 1)·9 = 19692 too much."""
    for R_z, R_s in CASES:
        for s, expected in ((0.25, 27 / 32), (0.5, 0.5), (0.75, 5 / 32)):
            d = R_z + s * (R_s - R_z)
            assert float(bump(d, R_z, R_s)) == pytest.approx(expected, rel=1e-12, abs=1e-14), (R_z, R_s, s)
    R_z, R_s = 3.0, 6.0
    den = (R_z - R_s) ** 3
    printed_excess = (3 * (R_z + R_s) ** 3 - 3 * (R_z + R_s) / den) * R_z**2
    assert printed_excess == pytest.approx(19692.0)
    assert float(bump(R_z + 1e-12, R_z, R_s)) == pytest.approx(1.0, abs=1e-9)   # not 1 + 19692


def test_bump_refuses_inverted_radii():
    with pytest.raises(ValueError, match="R_z < R_s"):
        bump(1.0, 6.0, 3.0)
