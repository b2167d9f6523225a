"""The lockstep clock on its own (flight/clock.py), with a stand-in for the vehicles' thread: time
moves only to the tick the runtime asks for, in the fleet's physics steps, and a tick returns only
when the position messages sent on the way were delivered; a datagram that never arrives is
written off once, not waited for at every later tick; a vehicle steps past a tick only once the
tick's setpoint has reached it."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from flight.clock import LockstepClock, RealClock
from flight_helpers import wait_for


class _Fleet:
    """The `SimFleet` loop without sockets: each step sends one position message per vehicle."""

    def __init__(self, clock: LockstepClock, vehicles, tick: float = 0.01):
        self.clock, self.vehicles, self.tick = clock, vehicles, tick
        self.steps: list[tuple[float, float]] = []
        self.drop: set[int] = set()  # step numbers whose message is lost
        self.stop = threading.Event()
        clock.fleet_start()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self) -> None:
        while not self.stop.is_set():
            step = self.clock.fleet_step(self.tick, self.vehicles)
            if step is None:
                self.stop.wait(0.0005)
                continue
            now, dt = step
            self.steps.append((now, dt))
            for v in self.vehicles:
                self.clock.sent(v.cfg.system_id, "ned")
                if len(self.steps) not in self.drop:
                    threading.Thread(target=self.clock.delivered, args=(v.cfg.system_id, "ned")).start()
            self.clock.fleet_done(now)


def _vehicle(system_id: int):
    return SimpleNamespace(cfg=SimpleNamespace(system_id=system_id), link_up=True, v_cmd_offboard=None)


def test_time_moves_to_each_tick_in_physics_steps_and_waits_for_the_messages():
    clock = LockstepClock(delivery_timeout=5.0)
    vehicles = [_vehicle(1), _vehicle(2)]
    fleet = _Fleet(clock, vehicles)
    clock.start_lockstep()
    fleet.thread.start()
    t0 = clock.now()
    for k in range(1, 6):
        clock.sleep_until(t0 + 0.05 * k)
        assert clock.now() == t0 + 0.05 * k  # exactly the tick, not a step past it
    fleet.stop.set()
    times = np.array([t for t, _ in fleet.steps])
    np.testing.assert_allclose(np.diff(np.concatenate([[t0], times])), 0.01, rtol=1e-6)  # 5 steps a tick
    assert len(times) == 25 and clock.late_deliveries == 0


def test_a_lost_datagram_is_written_off_once():
    clock = LockstepClock(delivery_timeout=0.05)
    fleet = _Fleet(clock, [_vehicle(1)])
    fleet.drop = {3}  # the third step's message never arrives
    clock.start_lockstep()
    fleet.thread.start()
    t0 = clock.now()
    for k in range(1, 9):
        clock.sleep_until(t0 + 0.05 * k)
    fleet.stop.set()
    assert clock.late_deliveries == 1 and "(1, 'ned'): 1" in clock.late[0], clock.late


def test_a_vehicle_steps_past_a_tick_only_once_its_setpoint_arrived():
    """fleet_step, as the vehicles' thread calls it: no step while the vehicle's last setpoint
    differs from the one the runtime sent at this tick (compared in float32), a step once it is in."""
    clock = LockstepClock(delivery_timeout=60.0)
    v = _vehicle(3)
    clock.fleet_start()
    clock.start_lockstep()
    t0 = clock.now()
    threading.Thread(target=clock.sleep_until, args=(t0 + 0.05,), daemon=True).start()  # the runtime's tick
    wait_for(lambda: clock.target == t0 + 0.05, "the runtime's tick asked for")
    clock.command(3, (0.5, -0.25, 0.1))
    v.v_cmd_offboard = np.array([0.5, -0.25, 0.0])  # the previous setpoint
    assert clock.fleet_step(0.01, [v]) is None and clock.fleet_step(0.01, [v]) is None
    v.v_cmd_offboard = np.array([0.5, -0.25, float(np.float32(0.1))])  # arrived: 0.1 as MAVLink's float32
    step = clock.fleet_step(0.01, [v])
    assert step is not None and step[0] == pytest.approx(t0 + 0.01) and step[1] == pytest.approx(0.01)
    v.link_up = False  # a vehicle whose link is down is not waited for
    clock.command(3, (9.0, 9.0, 9.0))
    assert clock.fleet_step(0.01, [v]) is not None
    assert clock.late_deliveries == 0
    clock.stop_lockstep()


def test_clocks_refuse_a_second_fleet():
    for clock in (LockstepClock(), RealClock()):
        clock.fleet_start()
        with pytest.raises(RuntimeError, match="second fleet its own clock"):
            clock.fleet_start()
