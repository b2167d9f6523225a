"""Frames: every vehicle's telemetry into the scenario's world frame (x east, y north).

Each PX4 vehicle has its own local NED frame whose origin is wherever its estimator
started, so local positions of two vehicles cannot be compared.  Two mappings are
offered (the `[flight] frame` key):

* ``"geodetic"`` (default): a common geodetic origin (lat₀, lon₀, alt₀) is the world
  origin; vehicle i's world position is the east/north part of
  ``pymap3d.geodetic2enu(lat_i, lon_i, alt_i, lat₀, lon₀, alt₀)`` of its *global*
  position (GLOBAL_POSITION_INT).  Without a configured origin, vehicle 0's home is used.
* ``"offsets"``: vehicle i's local NED position plus a configured world offset o_i of
  its local origin, x_i = (east_i + o_ix, north_i + o_iy) (for indoor flights without
  GPS, where motion capture gives every vehicle the same local frame, o_i = 0).

NED appears only at the MAVSDK boundary (`world_velocity_to_ned`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray



class FrameError(ValueError):
    """A frame is configured inconsistently (names the key and the rule)."""


@dataclass(frozen=True)
class GeodeticOrigin:
    """The geodetic point (degrees, degrees, metres AMSL) that is the world origin."""

    lat: float
    lon: float
    alt: float

    def __post_init__(self) -> None:
        # the altitude bounds are flight.origin's (analysis.flight_options.check_origin): beyond them the
        # ECEF conversions overflow (an altitude of 1e308 m gives NaN homes, not an error)
        if not (np.isfinite([self.lat, self.lon, self.alt]).all() and -90 <= self.lat <= 90
                and -180 <= self.lon <= 180 and -1000 <= self.alt <= 20000):  # 1e308 m: NaN homes
            raise FrameError(f"origin = ({self.lat}, {self.lon}, {self.alt}): latitude must be in [-90, 90], "
                             "longitude in [-180, 180], altitude in [-1000, 20000] m, all finite")

    @classmethod
    def parse(cls, text: str | Sequence[float]) -> "GeodeticOrigin":
        """From "lat,lon,alt" or a sequence of three numbers."""
        parts = text.split(",") if isinstance(text, str) else list(text)
        try:
            lat, lon, alt = (float(p) for p in parts)
        except (TypeError, ValueError):
            raise FrameError(f"origin = {text!r}: expected three numbers lat,lon,alt") from None
        return cls(lat, lon, alt)

    def to_world(self, lat: ArrayLike, lon: ArrayLike, alt: ArrayLike) -> NDArray[np.float64]:
        """World positions (…, 2) = (east, north) of geodetic points."""
        e, n, _u = pymap3d.geodetic2enu(np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float),
                                        self.lat, self.lon, self.alt)
        return np.stack([np.asarray(e, float), np.asarray(n, float)], axis=-1)

    def to_geodetic(self, world: ArrayLike, alt: float = 0.0) -> NDArray[np.float64]:
        """(…, 3) lat, lon, alt of world points (x east, y north) at height `alt` above the origin."""
        w = np.asarray(world, float)
        lat, lon, h = pymap3d.enu2geodetic(w[..., 0], w[..., 1], np.full(w.shape[:-1], alt), self.lat, self.lon,
                                           self.alt)
        return np.stack([np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)], axis=-1)


@dataclass(frozen=True)
class OffsetFrame:
    """World position = local (east, north) + offset of that vehicle's local origin."""

    offsets: NDArray[np.float64]  # (N, 2)

    def to_world(self, i: int, north: float, east: float) -> NDArray[np.float64]:
        return np.array([east, north], float) + self.offsets[i]


def homes_for_positions(origin: GeodeticOrigin, positions: ArrayLike) -> list[tuple[float, float, float]]:
    """Homes (lat, lon, alt) that put vehicles at the given world positions (N, 2) on the ground."""
    g = origin.to_geodetic(np.asarray(positions, float).reshape(-1, 2))
    return [(float(a), float(b), float(c)) for a, b, c in g]


def world_velocity_to_ned(u: ArrayLike) -> tuple[float, float]:
    """(north, east) components of a world-frame velocity (x east, y north)."""
    u = np.asarray(u, float)
    return float(u[1]), float(u[0])


def parse_offsets(value: Optional[Sequence[Sequence[float]]], n: int) -> NDArray[np.float64]:
    """Per-vehicle offsets (N, 2) for the "offsets" frame, checked."""
    if value is None:
        raise FrameError('frame = "offsets" needs flight.offsets = [[x, y], ...], one per vehicle')
    arr = np.asarray(value, float)
    if arr.shape != (n, 2) or not np.all(np.isfinite(arr)):
        raise FrameError(f"flight.offsets: expected {n} finite [x, y] pairs (one per vehicle), got {value!r}")
    return arr
