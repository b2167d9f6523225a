"""Geodetic frames (flight.frames) against coordinates computed by hand, not round trips.

A point 100 m north and 50 m east of an origin at latitude φ has, on the WGS-84 ellipsoid
(a = 6378137 m, f = 1/298.257223563, e² = f(2 − f)), to first order in distance/radius:
  Δφ = 100 / (M + h),  M = a(1 − e²)/(1 − e² sin²φ)^{3/2}  (meridian radius of curvature)
  Δλ = 50 / ((N + h) cos φ),  N = a/(1 − e² sin²φ)^{1/2}    (prime-vertical radius)
The neglected terms are of order d²/R ≈ 100²/6.4e6 m ≈ 2 mm, so 1 cm is the tolerance.
An east/north swap would be off by 50·√2 ≈ 71 m, a sign error by 100 m."""

import math

import numpy as np
import pytest

from flight.frames import GeodeticOrigin, homes_for_positions, world_velocity_to_ned

A_WGS84, F_WGS84 = 6378137.0, 1 / 298.257223563
E2 = F_WGS84 * (2 - F_WGS84)


def _hand_offset(lat0, h0, north, east):
    """(Δlat, Δlon) in degrees for a small north/east displacement at height h0."""
    s2 = math.sin(math.radians(lat0)) ** 2
    M = A_WGS84 * (1 - E2) / (1 - E2 * s2) ** 1.5
    N = A_WGS84 / math.sqrt(1 - E2 * s2)
    return (math.degrees(north / (M + h0)), math.degrees(east / ((N + h0) * math.cos(math.radians(lat0)))))


@pytest.mark.parametrize("lat0,lon0,alt0", [(42.2936, -83.7101, 270.0), (47.397742, 8.545594, 488.0),
                                           (-33.9, 151.2, 10.0)])
def test_a_point_100_m_north_and_50_m_east(lat0, lon0, alt0):
    o = GeodeticOrigin(lat0, lon0, alt0)
    dlat, dlon = _hand_offset(lat0, alt0, 100.0, 50.0)
    # At 42.29° N: Δlat ≈ 8.99e-4°, Δlon ≈ 6.08e-4° (1° of longitude is ≈ 82.4 km there).
    world = o.to_world(lat0 + dlat, lon0 + dlon, alt0)
    assert world == pytest.approx([50.0, 100.0], abs=0.01)   # x east, y north
    lat, lon, alt = o.to_geodetic([50.0, 100.0])
    assert lat == pytest.approx(lat0 + dlat, abs=1e-7)      # 1e-7° ≈ 1.1 cm
    assert lon == pytest.approx(lon0 + dlon, abs=1e-7)
    assert alt == pytest.approx(alt0, abs=0.01)             # curvature drop over 112 m is ~1 mm
    homes = homes_for_positions(o, [[50.0, 100.0], [0.0, 0.0]])
    assert homes[0][:2] == pytest.approx((lat0 + dlat, lon0 + dlon), abs=1e-7)
    assert homes[1] == pytest.approx((lat0, lon0, alt0), abs=1e-6)


def test_one_degree_of_latitude_and_longitude_by_hand_at_the_equator():
    """At φ = 0: M = a(1 − e²) = 6 335 439 m, so 1e-3° of latitude is 110.574 m; N = a, so 1e-3° of
    longitude is 111.319 m (2πa/360/1000)."""
    o = GeodeticOrigin(0.0, 0.0, 0.0)
    assert o.to_world(1e-3, 0.0, 0.0)[1] == pytest.approx(A_WGS84 * (1 - E2) * math.radians(1e-3), abs=1e-3)
    assert o.to_world(0.0, 1e-3, 0.0)[0] == pytest.approx(A_WGS84 * math.radians(1e-3), abs=1e-3)
    assert A_WGS84 * (1 - E2) * math.radians(1e-3) == pytest.approx(110.574, abs=1e-3)


def test_world_velocity_to_ned_puts_north_first():
    """World (east 1, north 2) m/s is NED (north 2, east 1)."""
    assert world_velocity_to_ned([1.0, 2.0]) == (2.0, 1.0)
