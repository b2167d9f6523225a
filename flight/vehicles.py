"""The MAVSDK side of a flight: one `Mavsdk` instance, one connection per vehicle.

Facts of MAVSDK-Python 4.1 and PX4 respected here:

* more than 16 `Mavsdk` instances in one process corrupt memory in 4.1.0, so the whole
  team shares one instance with one ``add_any_connection`` per vehicle; a vehicle is
  the new MAVLink system that appears after its connection is added, so vehicles sharing
  one instance need distinct system ids (PX4 SITL instance k has MAV_SYS_ID k + 1);
* ``offboard.start()`` fails with NO_SETPOINT_SET unless a setpoint was set first;
* ``offboard.is_active()`` reports MAVSDK's own streaming, not the vehicle's mode, so
  offboard is confirmed by the flight mode in telemetry, which can lag about 1 s.

Telemetry arrives on MAVSDK's callback thread; each `VehicleLink` keeps the latest
sample with its arrival time on the flight's clock (`flight.clock`: real time, or the
lockstep time of the flight tests), which is what the staleness failsafe and the
telemetry-to-setpoint latency are measured against.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Optional, Sequence, TypeVar

import numpy as np
from mavsdk import ComponentType, Configuration, LogLevel, Mavsdk, log_subscribe
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

from .clock import Clock, RealClock

T = TypeVar("T")
HEALTH_FLAGS = ("is_local_position_ok", "is_global_position_ok", "is_home_position_ok", "is_armable")


class FlightError(RuntimeError):
    """A vehicle failed a stage of the flight: names the vehicle, its URL, the stage and why."""

    def __init__(self, vehicle: Optional[int], url: str, stage: str, reason: str):
        self.vehicle, self.url, self.stage, self.reason = vehicle, url, stage, reason
        # vehicle None is the leader, a negative index the whole team
        who = "leader" if vehicle is None else ("vehicles" if vehicle < 0 else f"vehicle {vehicle}")
        super().__init__(f"{who} ({url}): {stage}: {reason}")


@dataclass
class Sample:
    """Latest telemetry of one vehicle (NaN / None until received)."""

    t_global: float = -np.inf  # arrival time of the last global position
    lat: float = np.nan
    lon: float = np.nan
    abs_alt: float = np.nan
    rel_alt: float = np.nan
    t_ned: float = -np.inf
    ned: tuple[float, float, float] = (np.nan, np.nan, np.nan)
    vel_ned: tuple[float, float, float] = (np.nan, np.nan, np.nan)
    flight_mode: FlightMode = FlightMode.UNKNOWN
    armed: bool = False
    landed: LandedState = LandedState.UNKNOWN


class VehicleLink:
    """One vehicle: its MAVSDK system, plugins and latest telemetry."""

    def __init__(self, index: Optional[int], url: str, system: object, clock: Optional[Clock] = None):
        self.index, self.url, self.system = index, url, system
        self.clock = clock if clock is not None else RealClock()
        self.system_id = system.get_system_id()
        self.telemetry = Telemetry(system)
        self.action = Action(system)
        self.offboard = Offboard(system)
        self._lock = threading.Lock()
        self._s = Sample()
        self.offboard_started = False
        # set before the command is sent: a call cut short (Ctrl-C) may have reached the vehicle
        self.arm_requested = False
        self.takeoff_requested = False
        tel = self.telemetry
        tel.subscribe_position(self._on_position)
        tel.subscribe_position_velocity_ned(self._on_ned)
        tel.subscribe_flight_mode(lambda m, _u: self._set(flight_mode=m))
        tel.subscribe_armed(lambda a, _u: self._set(armed=bool(a)))
        tel.subscribe_landed_state(lambda s, _u: self._set(landed=s))

    @property
    def name(self) -> str:
        return "leader" if self.index is None else f"vehicle {self.index}"

    def _set(self, **fields: object) -> None:
        with self._lock:
            for k, v in fields.items():
                setattr(self._s, k, v)

    def _on_position(self, p: object, _ud: object) -> None:
        self._set(t_global=self.clock.now(), lat=p.latitude_deg, lon=p.longitude_deg,
                  abs_alt=p.absolute_altitude_m, rel_alt=p.relative_altitude_m)
        self.clock.delivered(self.system_id, "global")

    def _on_ned(self, pv: object, _ud: object) -> None:
        pos, vel = pv.position, pv.velocity
        self._set(t_ned=self.clock.now(), ned=(pos.north_m, pos.east_m, pos.down_m),
                  vel_ned=(vel.north_m_s, vel.east_m_s, vel.down_m_s))
        self.clock.delivered(self.system_id, "ned")

    def sample(self) -> Sample:
        with self._lock:
            return Sample(**vars(self._s))

    def is_connected(self) -> bool:
        return bool(self.system.is_connected())

    def health_missing(self) -> list[str]:
        """Names of the health flags MAVSDK reports as not ok (empty: healthy and armable)."""
        h = self.telemetry.health()
        return [f for f in HEALTH_FLAGS if not getattr(h, f)]

    def send_velocity(self, north: float, east: float, down: float, yaw_deg: float) -> None:
        self.clock.command(self.system_id, (north, east, down))  # a lockstep clock waits for it to arrive
        self.offboard.set_velocity_ned(VelocityNedYaw(north, east, down, yaw_deg))

    def error(self, stage: str, reason: object) -> FlightError:
        return FlightError(self.index, self.url, stage, str(reason))


def quiet_mavsdk_log(min_level: LogLevel = LogLevel.WARN) -> None:
    """Keep MAVSDK's own log to warnings and errors (it prints every discovery at INFO/DEBUG)."""
    log_subscribe(lambda level, _msg, _file, _line: level < min_level)


# Connection schemes MAVSDK's add_any_connection accepts (udp/tcp take host:port, serial a device[:baud]).
URL_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp", "serial", "serial_flowcontrol")


def url_problem(url: str) -> Optional[str]:
    """Why `url` is not a MAVSDK connection URL, or None.  Checked before anything connects,
    because MAVSDK only logs an unknown scheme and then waits for a heartbeat that never comes."""
    scheme, sep, rest = str(url).partition("://")
    if not sep or scheme not in URL_SCHEMES:
        return f"{url!r}: not a MAVSDK connection URL (schemes: {', '.join(s + '://' for s in URL_SCHEMES)})"
    if scheme.startswith(("udp", "tcp")):
        host, colon, port = rest.rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
            return f"{url!r}: expected {scheme}://HOST:PORT with a port in 1–65535"
    elif not rest:
        return f"{url!r}: expected {scheme}://DEVICE[:BAUD]"
    return None


def new_mavsdk() -> Mavsdk:
    """The one MAVSDK instance of a run (a ground station, system id 245)."""
    quiet_mavsdk_log()
    return Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))


def connect(mavsdk: Mavsdk, urls: Sequence[str], timeout: float, leader_url: Optional[str] = None,
            poll: float = 0.02, expected: Optional[Sequence[Optional[int]]] = None,
            window: float = 0.0, clock: Optional[Clock] = None) -> tuple[list[VehicleLink], Optional[VehicleLink]]:
    """Add one connection per URL and claim the MAVLink system that appears on it.

    `expected`: the system id each URL must answer with (vehicles in order, then the
    leader; None: any).  After a URL's system appears, the URL is listened to for `window`
    seconds more: a second system there is refused (two autopilots on one URL would be
    flown as one robot, or one of them not at all).  Raises `FlightError` naming the URL
    (and the ids) when the connection cannot be added, no new system sends a heartbeat
    within `timeout` seconds, the id is not the expected one, or more than one system
    speaks."""
    links: list[VehicleLink] = []
    claimed: set[int] = set()
    entries: list[tuple[Optional[int], str]] = [(i, u) for i, u in enumerate(urls)]
    if leader_url is not None:
        entries.append((None, leader_url))
    wanted = list(expected) if expected is not None else [None] * len(entries)
    leader = None
    for (index, url), want in zip(entries, wanted):
        try:
            mavsdk.add_any_connection(url)
        except Exception as exc:  # MAVSDK raises its own ConnectionError with the result code
            raise FlightError(index, url, "connect", f"cannot open the connection ({exc})") from None
        system = _wait_new_system(mavsdk, claimed, timeout, poll)
        if system is None:
            raise FlightError(index, url, "connect",
                              f"no new MAVLink autopilot sent a heartbeat within {timeout:g} s (unreachable URL, "
                              "wrong port, or a system id already used by another vehicle)")
        heard = [system.get_system_id()] + _other_systems(mavsdk, claimed | {system.get_system_id()}, window, poll)
        _check_heard(index, url, heard, want)
        link = VehicleLink(index, url, system, clock)
        claimed.add(link.system_id)
        if index is None:
            leader = link
        else:
            links.append(link)
    return links, leader


def _check_heard(index: Optional[int], url: str, heard: list[int], want: Optional[int]) -> None:
    """One system on the URL, with the expected id; else the refusal naming URL and ids."""
    if len(heard) > 1:
        raise FlightError(index, url, "connect", f"more than one MAVLink system speaks on this URL (system ids "
                          f"{', '.join(map(str, sorted(heard)))}): another program's vehicles, or two autopilots "
                          "sending to one port; refusing to fly either")
    if want is not None and heard[0] != want:
        raise FlightError(index, url, "connect", f"system id {heard[0]} answered, expected {want} "
                          "(flight.system_ids; PX4 SITL instance k is k + 1): not the vehicle this robot is")


def unclaimed_systems(mavsdk: Mavsdk, claimed: set[int]) -> list[int]:
    """Ids of the systems MAVSDK knows that no link claimed (a vehicle that spoke up late)."""
    return sorted(s.get_system_id() for s in mavsdk.get_systems() if s.get_system_id() not in claimed)


def _other_systems(mavsdk: Mavsdk, claimed: set[int], window: float, poll: float) -> list[int]:
    """Ids of the systems beyond `claimed` heard within `window` seconds."""
    deadline = time.monotonic() + window
    while True:
        extra = unclaimed_systems(mavsdk, claimed) if mavsdk.system_count() > len(claimed) else []
        if extra or time.monotonic() >= deadline:
            return extra
        time.sleep(poll)


def _wait_new_system(mavsdk: Mavsdk, claimed: set[int], timeout: float, poll: float) -> Optional[object]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if mavsdk.system_count() > len(claimed):
            for s in mavsdk.get_systems():
                if s.get_system_id() not in claimed and s.is_connected():
                    return s
        time.sleep(poll)
    return None


def parallel(links: Sequence[VehicleLink], fn: Callable[[VehicleLink], T]) -> list[tuple[VehicleLink, object]]:
    """Run fn on every vehicle at once (MAVSDK's blocking calls release the GIL); returns
    (link, result or the exception raised) in order."""
    if not links:
        return []
    with ThreadPoolExecutor(max_workers=len(links)) as pool:
        futures = [pool.submit(fn, link) for link in links]
        out = []
        for link, fut in zip(links, futures):
            try:
                out.append((link, fut.result()))
            except Exception as exc:  # collected and reported per vehicle by the caller
                out.append((link, exc))
        return out


def raise_first(results: list[tuple[VehicleLink, object]], stage: str) -> None:
    for link, res in results:
        if isinstance(res, BaseException):
            raise link.error(stage, _reason(res))


def _reason(exc: BaseException) -> str:
    result = getattr(exc, "result", None)
    return f"{result.name} ({exc})" if result is not None and hasattr(result, "name") else str(exc)


def wait_until(links: Sequence[VehicleLink], ok: Callable[[VehicleLink], bool], timeout: float, stage: str,
               why: Callable[[VehicleLink], str], poll: float = 0.05) -> None:
    """Wait until ok(link) for every link; on timeout raise for the first one still failing."""
    deadline = time.monotonic() + timeout
    pending = list(links)
    while pending:
        pending = [lk for lk in pending if not ok(lk)]
        if not pending:
            return
        if time.monotonic() >= deadline:
            lk = pending[0]
            others = f" (also {', '.join(p.name for p in pending[1:])})" if len(pending) > 1 else ""
            raise lk.error(stage, f"{why(lk)} after {timeout:g} s{others}")
        time.sleep(poll)
