"""Helpers for flight tests: free UDP ports away from PX4 SITL's 14540–14549 (one band per
pytest-xdist worker), simulated vehicles and flight options with room for a busy machine."""

from __future__ import annotations

import itertools
import os
import socket
from pathlib import Path

from flight.frames import GeodeticOrigin, homes_for_positions
from flight.runtime import FlightOptions, options_from_scenario
from flight.sim_vehicle import fleet_configs

HERE = Path(__file__).resolve().parent
ORIGIN = GeodeticOrigin(42.2936, -83.7101, 270.0)
# Every pytest-xdist worker (PYTEST_XDIST_WORKER = gw0, gw1, ...) probes its own band of
# PORT_BAND ports, so two workers never hand out the same base; the bands stay below the
# kernel's ephemeral ports (32768 and up), where the vehicles' own sockets are bound.
PORT_LOW, PORT_BAND, PORT_STRIDE = 24100, 800, 17  # a stride above the 5 ports a test takes
# Timeouts that are bounds, not speed requirements: on a loaded machine MAVSDK's and the
# vehicles' threads can stall for a second; the tests of the 0.5 s rules themselves set
# their own numbers.
ROOMY = 5.0
# The test vehicles send heartbeats at 10 Hz and positions at 30 Hz (fast_configs): a second system on a
# URL is heard within this (PX4's 1 Hz heartbeat is why flight.discovery_window defaults to 1.5 s).
DISCOVERY = 0.25


def _worker_index() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    if PORT_LOW + (index + 1) * PORT_BAND > 32768:
        raise RuntimeError(f"{worker}: more xdist workers than port bands below 32768")
    return index


def _band_bases() -> itertools.cycle:
    low = PORT_LOW + _worker_index() * PORT_BAND
    return itertools.cycle(range(low, low + PORT_BAND - PORT_STRIDE, PORT_STRIDE))


_next_base = _band_bases()


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_ports(n: int) -> int:
    """A base port P with P..P+n−1 (n ≤ the stride) free on 127.0.0.1, in this worker's band."""
    if not 1 <= n <= PORT_STRIDE:
        raise ValueError(f"n = {n}: 1..{PORT_STRIDE} ports per base")
    for _ in range(PORT_BAND // PORT_STRIDE):
        base = next(_next_base)
        if all(_udp_free(base + k) for k in range(n)):
            return base
    raise RuntimeError("no free UDP ports in this worker's band")


def fast_configs(n: int, base: int, homes, **kw):
    """Vehicles that climb and land quickly and send heartbeats at 10 Hz instead of PX4's 1 Hz
    (so discovery, health and flight-mode changes are seen sooner); speed is not what the tests are about.
    Their offboard-loss time is ROOMY: a stalled test process must not drop them to hold."""
    kw.setdefault("land_speed", 1.5)
    kw.setdefault("max_climb", 3.0)
    kw.setdefault("offboard_loss", ROOMY)
    configs = fleet_configs(n, base, homes, **kw)
    for c in configs:
        # PX4 streams these at 1-5 Hz; health (home, GPS fix, armable) and the landed state are seen sooner
        c.rates.update(HEARTBEAT=10.0, SYS_STATUS=10.0, GPS_RAW_INT=10.0, HOME_POSITION=5.0, EXTENDED_SYS_STATE=10.0)
    return configs


def flight_options(scenario, **kw) -> FlightOptions:
    base = dict(origin=ORIGIN, altitude=1.5, max_climb=1.5, connect_timeout=30.0, health_timeout=30.0,
                arm_timeout=30.0, takeoff_timeout=30.0, offboard_timeout=30.0, land_timeout=30.0, hold_time=1.0,
                telemetry_timeout=ROOMY, discovery_window=DISCOVERY)
    base.update(kw)
    return options_from_scenario(scenario, **base)


def homes_at(scenario) -> list:
    return homes_for_positions(ORIGIN, scenario.initial_positions)


# The same room for `formsafe fly` run from its command line on the test scenario.
ROOMY_FLAGS = ("--set", f"flight.telemetry_timeout={ROOMY}", "--set", "flight.connect_timeout=30",
               "--set", "flight.health_timeout=30", "--set", "flight.offboard_timeout=30",
               "--set", "flight.land_timeout=30", "--set", f"flight.discovery_window={DISCOVERY}")

WAIT = 120.0  # a bound on every wait for an event (a hung flight fails the test), never a speed requirement


def urls(base: int, n: int) -> list[str]:
    """The MAVSDK URLs of vehicles base..base+n−1 on 127.0.0.1."""
    return [f"udpin://127.0.0.1:{base + k}" for k in range(n)]


def on_ground(vehicle) -> bool:
    from pymavlink.dialects.v20 import common as mav

    return vehicle.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and vehicle.pos[2] > -0.05


def all_on_ground(fleet, skip=()) -> bool:
    return all(on_ground(v) for i, v in enumerate(fleet.vehicles) if i not in skip)


def wait_for(predicate, what: str, bound: float = WAIT) -> None:
    """Wait for an event (predicate() true); fail naming it after `bound` seconds."""
    import time

    deadline = time.monotonic() + bound
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {bound:g} s")
        time.sleep(0.02)


def fly_args(scenario, base: int, n: int, *extra: str):
    """`formsafe fly` arguments for the test scenario on vehicles base..base+n−1, parsed by
    the CLI's own parser, with the ROOMY timeouts before `extra` (a later --set wins)."""
    import argparse

    from flight.cli import add_fly_arguments

    parser = argparse.ArgumentParser()
    add_fly_arguments(parser)
    return parser.parse_args([str(scenario.source), "--origin", f"{ORIGIN.lat},{ORIGIN.lon},{ORIGIN.alt}",
                              "--altitude", "1.5", *ROOMY_FLAGS, *extra]
                             + sum((["--vehicle", u] for u in urls(base, n)), []))


def kept_copy(folder: Path, name: str) -> Path:
    """A copy of a flight's folder under build/failed-flights/ (git ignores build/), for a test whose
    flight did not go as predicted: pytest rotates its temporary folders away after three runs, and
    such a flight is replayed with `formsafe predict FOLDER` to see why."""
    import shutil
    import time

    target = Path(__file__).resolve().parents[2] / "build" / "failed-flights" / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    shutil.copytree(folder, target)
    return target
