"""Fixtures for flight tests: a test scenario and simulated vehicles that are always
stopped (threads joined, sockets closed) after the test.

Every flight test runs on a lockstep clock (`flight.clock.LockstepClock`) shared by its
simulated vehicles and `fly`, so that what a flight does depends on its seeds, not on how
busy the machine is, and a flight takes as long as its computation.  A test of real time
itself (a process flying against the vehicles, a stalled loop, a signal racing a take-off)
is marked ``real_time`` and runs on `time.monotonic()`."""

from __future__ import annotations

import pytest
from flight_helpers import HERE

import flight.clock
from analysis.scenario import load_scenario
from flight.clock import LockstepClock
from flight.sim_vehicle import SimFleet


def pytest_configure(config):
    config.addinivalue_line("markers", "real_time: a flight test on real time (no lockstep clock)")


@pytest.fixture
def scenario():
    return load_scenario(HERE / "formation4.toml")


@pytest.fixture
def clock(request, monkeypatch):
    """The test's clock: a fresh LockstepClock that `fly` uses by default, or None (real time:
    every fleet its own RealClock)."""
    if request.node.get_closest_marker("real_time"):
        return None
    lockstep = LockstepClock()
    monkeypatch.setattr(flight.clock, "DEFAULT_CLOCK", lockstep)
    return lockstep


@pytest.fixture
def fleet_factory(clock):
    """fleet_factory(configs[, clock]) → a started SimFleet on the test's clock, stopped at teardown."""
    fleets: list[SimFleet] = []

    def make(configs, own_clock=None):
        f = SimFleet(configs, clock=own_clock or clock).start()
        fleets.append(f)
        return f

    yield make
    for f in fleets:
        f.stop()
