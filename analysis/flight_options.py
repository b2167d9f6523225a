"""The ``[flight]`` table: the settings of `formsafe fly`, validated when the scenario loads.

It lives here, below the CLI, so that a scenario's [flight] table is checked by every
command that loads the scenario (a typo in it must not wait for the first flight);
`flight.runtime` flies with these options (CLI flags override the table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, Optional

VIOLATION_REACTIONS = ("continue", "hold", "land")
FAILSAFE_ACTIONS = ("hold", "land")  # what the remaining vehicles do after a failsafe, before landing
FRAMES = ("geodetic", "offsets")

# number fields: (low, high, low open); beyond them a value is refused, not clipped
RANGES: dict[str, tuple[float, float, bool]] = {
    "rate": (0.0, 200.0, True), "altitude": (0.0, 500.0, True), "max_speed": (0.0, 50.0, True),
    "altitude_gain": (0.0, 100.0, True), "max_climb": (0.0, 20.0, True), "telemetry_timeout": (0.0, 60.0, True),
    "hold_time": (0.0, 3600.0, True), "connect_timeout": (0.0, 3600.0, True), "health_timeout": (0.0, 3600.0, True),
    "arm_timeout": (0.0, 3600.0, True), "takeoff_timeout": (0.0, 3600.0, True), "offboard_timeout": (0.0, 3600.0, True),
    "land_timeout": (0.0, 3600.0, True), "duration": (0.0, 86400.0, True), "yaw_deg": (-360.0, 360.0, False),
    "telemetry_rate": (0.0, 500.0, True), "discovery_window": (0.0, 60.0, False),
}
UNITS = {"rate": "Hz", "altitude": "m", "max_speed": "m/s", "altitude_gain": "1/s", "max_climb": "m/s",
         "telemetry_timeout": "s", "hold_time": "s", "connect_timeout": "s", "health_timeout": "s", "arm_timeout": "s",
         "takeoff_timeout": "s", "offboard_timeout": "s", "land_timeout": "s", "duration": "s", "yaw_deg": "deg",
         "telemetry_rate": "Hz", "discovery_window": "s"}


class FlightOptionError(ValueError):
    """A [flight] value breaks a rule: names the key (flight.<name>), the value and the rule."""

    def __init__(self, key: str, value: Any, rule: str):
        self.key, self.value, self.rule = key, value, rule
        super().__init__(f"{key} = {value!r}: {rule}")


@dataclass
class FlightOptions:
    """Settings of a flight; the scenario's ``[flight]`` table sets them, CLI flags override.

    rate: control rate [Hz]; altitude: z_h above home [m]; max_speed: horizontal command
    limit [m/s] (also capped by robots.max_speed); altitude_gain [1/s] and max_climb [m/s]
    of the altitude hold loop; telemetry_timeout [s]: older position telemetry is a lost
    link; failsafe_action: "hold" (brake and hold `hold_time` s, then land) or "land";
    frame: "geodetic" (common origin `origin` = [lat, lon, alt], default vehicle 0's home)
    or "offsets" (`offsets`, one [x, y] per vehicle; `leader_offset` for a vehicle leader);
    *_timeout: bounds on each stage [s]; duration: formation time [s] (default: the
    scenario's duration); yaw_deg: heading held during the flight; telemetry_rate [Hz]
    (default 2·rate, at most 50); on_violation: what a measured distance below d_s
    (analysis.monitor) does: "continue" (the default: the law keeps pushing the robots
    apart; holding would leave a robot in the way of a walking human), "hold" (brake and
    hold hold_time, then land) or "land" (land at once); in every case the event is
    logged and the flight exits 6.
    system_ids: the MAVLink system id each vehicle must answer with (default k + 1 for
    vehicle k, as PX4 SITL instance k and `formsafe sim-vehicles`); leader_system_id: the
    leader vehicle's (default N + 1); discovery_window [s]: after a URL's first system,
    how long `fly` listens for a second one on the same URL (longer than the vehicles'
    heartbeat period: PX4 sends one a second) before it takes the next URL.
    """

    rate: float = 20.0
    altitude: float = 2.5
    max_speed: float = 2.0
    altitude_gain: float = 1.0
    max_climb: float = 1.0
    telemetry_timeout: float = 0.5
    failsafe_action: str = "hold"
    hold_time: float = 2.0
    frame: str = "geodetic"
    origin: Optional[Any] = None
    offsets: Optional[list] = None
    leader_offset: Optional[list] = None
    connect_timeout: float = 10.0
    health_timeout: float = 20.0
    arm_timeout: float = 10.0
    takeoff_timeout: float = 30.0
    offboard_timeout: float = 5.0
    land_timeout: float = 40.0
    duration: Optional[float] = None
    yaw_deg: float = 0.0
    telemetry_rate: Optional[float] = None
    on_violation: str = "continue"
    system_ids: Optional[list] = None
    leader_system_id: Optional[int] = None
    discovery_window: float = 1.5

    def __post_init__(self) -> None:
        for name, (lo, hi, open_lo) in RANGES.items():
            v = getattr(self, name)
            if v is None and name in ("duration", "telemetry_rate"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise FlightOptionError(f"flight.{name}", v, f"must be a finite number [{UNITS[name]}]")
            if (v <= lo if open_lo else v < lo) or v > hi:
                raise FlightOptionError(f"flight.{name}", v, f"must be {'>' if open_lo else '≥'} {lo:g} and ≤ {hi:g} "
                                                              f"{UNITS[name]}")
        for name, allowed in (("on_violation", VIOLATION_REACTIONS), ("failsafe_action", FAILSAFE_ACTIONS),
                              ("frame", FRAMES)):
            if getattr(self, name) not in allowed:
                raise FlightOptionError(f"flight.{name}", getattr(self, name), f"must be one of {', '.join(allowed)}")
        if self.origin is not None:
            check_origin(self.origin)
        _check_system_ids(self.system_ids, self.leader_system_id)
        for name in ("offsets", "leader_offset"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), (list, tuple)):
                raise FlightOptionError(f"flight.{name}", getattr(self, name), "a list of [x, y] metres")


def _is_system_id(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 254


def _check_system_ids(ids: Any, leader: Any) -> None:
    """MAVLink system ids are integers 1..254, one per vehicle, all different."""
    if ids is not None and (not isinstance(ids, (list, tuple)) or not all(_is_system_id(v) for v in ids)
                            or len(set(ids)) != len(ids)):
        raise FlightOptionError("flight.system_ids", ids, "a list of distinct MAVLink system ids 1..254, one per "
                                                          "vehicle")
    if leader is not None and (not _is_system_id(leader) or leader in (ids or [])):
        raise FlightOptionError("flight.leader_system_id", leader, "a MAVLink system id 1..254 no vehicle uses")


def expected_system_ids(opts: "FlightOptions", n: int) -> tuple[list[int], int]:
    """(one id per vehicle, the leader's): the configured ones, else PX4 SITL's k + 1 and N + 1."""
    ids = list(opts.system_ids) if opts.system_ids is not None else list(range(1, n + 1))
    if len(ids) != n:
        raise FlightOptionError("flight.system_ids", opts.system_ids, f"expected {n} ids, one per vehicle")
    leader = opts.leader_system_id if opts.leader_system_id is not None else max(ids) + 1
    if leader in ids or leader > 254:
        raise FlightOptionError("flight.leader_system_id", leader, "a MAVLink system id 1..254 no vehicle uses")
    return ids, leader


def check_origin(value: Any) -> tuple[float, float, float]:
    """(lat, lon, alt) of an origin given as "lat,lon,alt", three numbers, or an object with
    lat/lon/alt (flight.frames.GeodeticOrigin); raises FlightOptionError naming flight.origin."""
    if all(hasattr(value, k) for k in ("lat", "lon", "alt")):
        parts = [value.lat, value.lon, value.alt]
    elif isinstance(value, str):
        parts = value.split(",")
    else:
        parts = list(value) if isinstance(value, (list, tuple)) else [value]
    try:
        lat, lon, alt = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise FlightOptionError("flight.origin", value, "expected three numbers lat,lon,alt") from None
    if not (math.isfinite(lat + lon + alt) and -90 <= lat <= 90 and -180 <= lon <= 180 and -1e4 < alt < 1e5):
        raise FlightOptionError("flight.origin", value, "latitude in [-90, 90], longitude in [-180, 180], altitude "
                                                        "in metres, all finite")
    return lat, lon, alt


def options_from_table(table: Optional[Mapping[str, Any]], **overrides: Any) -> FlightOptions:
    """FlightOptions from a [flight] table, then overrides (None ignored); unknown keys refused."""
    table = dict(table or {})
    known = {f.name for f in fields(FlightOptions)}
    for key in sorted(set(table) - known):
        raise FlightOptionError(f"flight.{key}", table[key], f"unknown key; allowed: {', '.join(sorted(known))}")
    table.update({k: v for k, v in overrides.items() if v is not None})
    return FlightOptions(**table)


def schema_lines() -> list[str]:
    """The [flight] keys for `formsafe scenarios --schema`."""
    out = ["[flight] (formsafe fly; CLI flags override):"]
    for f in fields(FlightOptions):
        if f.name in RANGES:
            lo, hi, open_lo = RANGES[f.name]
            rule = f"[{UNITS[f.name]}] {'>' if open_lo else '≥'} {lo:g}, ≤ {hi:g}"
        else:
            rule = {"failsafe_action": " | ".join(FAILSAFE_ACTIONS), "frame": " | ".join(FRAMES),
                    "on_violation": " | ".join(VIOLATION_REACTIONS), "origin": "[lat, lon, alt]",
                    "offsets": "[[x, y], ...] m, one per vehicle", "leader_offset": "[x, y] m",
                    "system_ids": "[id, ...] 1..254, one per vehicle (default k+1)",
                    "leader_system_id": "1..254 (default N+1)"}[f.name]
        out.append(f"  {f.name:<20} default {str(f.default):<10} {rule}")
    return out
