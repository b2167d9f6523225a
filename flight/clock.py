"""The clock of a flight: real time, or a lockstep simulated time shared by `flight.runtime`
and the simulated vehicles of `flight.sim_vehicle` (issue 23: flight tests independent of
the machine's load).

`RealClock` is `time.monotonic()`: the runtime sleeps until each control tick, the
vehicles step their physics every `SimFleet` tick of real time.  It is what `formsafe fly`
and `formsafe sim-vehicles` use, and what the flight tests of real time itself use.

`LockstepClock` is one simulated time for the runtime and the vehicles of one process.
Outside the formation loop (connection, arming, take-off, landing) it runs freely at
`speedup` × real time.  In the formation loop (`lockstep`) it moves only when the runtime
asks for its next tick (`sleep_until`): the vehicles then step to exactly that time, and
the call returns once

* the vehicles have stepped there (in ticks of the fleet's physics step), and
* every position message they sent on the way has reached the runtime's telemetry
  callbacks (counted per MAVLink system id on both sides: `sent` / `delivered`);

and a vehicle steps past a tick only after the velocity setpoint the runtime sent at that
tick has reached it (`command` / the vehicle's last setpoint, compared in float32, the
type MAVLink carries).  A step then sees the telemetry of its instant and its setpoint acts
from its instant, whatever the machine's load: a 30 s formation takes as long as its
computation, and no tick is dropped or delayed.  (The set-up runs freely, so where the
vehicles are, and their random streams' state, when the formation starts still depend on
scheduling: a prediction starts from there.)  Each wait is bounded in real time
(`delivery_timeout`, counted in `late_deliveries`): a datagram lost on the loopback costs
that bound once, and what the runtime sees then is a stale telemetry (its failsafe),
never a hang.  The bound stays below MAVSDK's 3 s heartbeat timeout, and while simulated
time stands still the vehicles keep sending heartbeats in real time
(`SimVehicle.keep_alive`): a pause of the lockstep is not a lost link.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from typing import Iterable, Optional, Protocol, Sequence

import numpy as np

POSITION_KINDS = ("ned", "global")  # LOCAL_POSITION_NED, GLOBAL_POSITION_INT: what the runtime's step reads


class Clock(Protocol):
    """What the runtime (now, sleep_until, the lockstep bracket, delivered, command) and the
    simulated vehicles (sent, and the fleet_* steps of `SimFleet`'s thread) ask of a clock."""

    lockstep_active: bool

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...

    def start_lockstep(self) -> None: ...

    def stop_lockstep(self) -> None: ...

    def sent(self, system_id: int, kind: str) -> None: ...

    def delivered(self, system_id: int, kind: str) -> None: ...

    def command(self, system_id: int, ned: Sequence[float]) -> None: ...

    def fleet_start(self) -> None: ...

    def poll_timeout(self, tick: float) -> float: ...

    def fleet_step(self, tick: float, vehicles: Iterable[object]) -> Optional[tuple[float, float]]: ...

    def fleet_done(self, t: float) -> None: ...


class RealClock:
    """Real time (`time.monotonic()`); every lockstep hook is a no-op."""

    lockstep_active = False

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        time.sleep(max(0.0, t - time.monotonic()))

    def start_lockstep(self) -> None:
        pass

    def stop_lockstep(self) -> None:
        pass

    def sent(self, system_id: int, kind: str) -> None:
        pass

    def delivered(self, system_id: int, kind: str) -> None:
        pass

    def command(self, system_id: int, ned: Sequence[float]) -> None:
        pass

    # --- the fleet's side -----------------------------------------------------------------------
    def fleet_start(self) -> None:
        """The tick of one `SimFleet` (each fleet takes its own RealClock, its default)."""
        if hasattr(self, "_next"):
            raise RuntimeError("a RealClock keeps the tick of one SimFleet; give a second fleet its own clock")
        self._last = time.monotonic()
        self._next = self._last

    def poll_timeout(self, tick: float) -> float:
        return max(0.0, self._next - time.monotonic())

    def fleet_step(self, tick: float, vehicles: Iterable[object]) -> Optional[tuple[float, float]]:
        """(time to step to, dt) once a tick of real time has passed, else None."""
        now = time.monotonic()
        if now < self._next:
            return None
        dt, self._last = now - self._last, now
        self._next = now + tick
        return now, dt

    def fleet_done(self, t: float) -> None:
        pass


class LockstepClock:
    """A simulated time shared by one runtime and its simulated vehicles (module docstring)."""

    def __init__(self, speedup: float = 4.0, delivery_timeout: float = 1.0, start: float = 1000.0):
        if not (speedup > 0 and delivery_timeout > 0):
            raise ValueError(f"speedup = {speedup}, delivery_timeout = {delivery_timeout}: must be > 0")
        self.speedup, self.delivery_timeout = float(speedup), float(delivery_timeout)
        self._cv = threading.Condition()
        self._now = float(start)  # away from 0: a stamp of -inf or 0 is never "fresh" by accident
        self._target: Optional[float] = None  # None: running freely
        self._sent: dict[tuple[int, str], int] = defaultdict(int)
        self._delivered: dict[tuple[int, str], int] = defaultdict(int)
        self._base: dict[tuple[int, str], int] = {}
        self._commanded: dict[int, np.ndarray] = {}
        self._waiting_since: Optional[float] = None
        self._stepping = False  # the fleet took a free-running step it has not published yet
        self.lockstep_active = False
        self.late_deliveries = 0  # waits that ended by delivery_timeout (a lost datagram), for tests
        self.late: list[str] = []  # what each of them waited for

    def now(self) -> float:
        return self._now

    @property
    def target(self) -> Optional[float]:
        """The tick the runtime waits for (None: running freely)."""
        return self._target

    # --- the runtime's side ----------------------------------------------------------------------
    def start_lockstep(self) -> None:
        """From here time moves only through `sleep_until`; messages in flight count as delivered.
        A free-running step the fleet has taken is published first: read before it, the loop's
        start would lie behind the vehicles' time and its first tick would be long (seen on a busy
        machine: 0.068 s then 0.032 s instead of 0.05 s twice)."""
        with self._cv:
            self._cv.wait_for(lambda: not self._stepping, timeout=self.delivery_timeout)
            self._target = self._now
            self._base = {k: self._sent[k] - self._delivered[k] for k in set(self._sent) | set(self._delivered)}
            self.lockstep_active = True

    def stop_lockstep(self) -> None:
        """Back to free running (the landing)."""
        with self._cv:
            self._target = None
            self.lockstep_active = False
            self._commanded.clear()
            self._cv.notify_all()

    def sleep_until(self, t: float) -> None:
        """Let the vehicles step to t, and return when they are there and their telemetry is in."""
        if not self.lockstep_active:  # free running: wait for the vehicles' time to get there
            with self._cv:
                self._cv.wait_for(lambda: self._now >= t,
                                  timeout=max(0.0, t - self._now) / self.speedup + self.delivery_timeout)
            return
        with self._cv:
            self._target = max(t, self._now)
            self._cv.notify_all()
            # (a stop_lockstep meanwhile, target None, ends the wait: time runs freely again)
            self._wait(lambda: self._target is None or self._now >= self._target, "the vehicles' step")
            self._wait(self._all_delivered, "position messages")

    def _wait(self, ready, what: str) -> None:
        """Wait for ready() (under the lock), at most delivery_timeout of real time."""
        if not self._cv.wait_for(ready, timeout=self.delivery_timeout):
            self.late_deliveries += 1
            pending = {k: self._sent[k] - self._delivered[k] - self._base.get(k, 0) for k in self._sent}
            self.late.append(f"t = {self._now:.3f}: {what} (undelivered {dict((k, v) for k, v in pending.items() if v > 0)})")
            # a datagram that never arrives is written off: the counts start again from here (else every
            # later tick would wait for it too)
            self._base = {k: self._sent[k] - self._delivered[k] for k in set(self._sent) | set(self._delivered)}

    def _all_delivered(self) -> bool:
        return all(self._sent[k] - self._delivered[k] <= self._base.get(k, 0) for k in list(self._sent))

    def sent(self, system_id: int, kind: str) -> None:
        """A simulated vehicle sent a position message of `kind` (POSITION_KINDS)."""
        with self._cv:
            self._sent[(system_id, kind)] += 1

    def delivered(self, system_id: int, kind: str) -> None:
        """The runtime's telemetry callback received one."""
        with self._cv:
            self._delivered[(system_id, kind)] += 1
            self._cv.notify_all()

    def command(self, system_id: int, ned: Sequence[float]) -> None:
        """The runtime is sending this velocity setpoint (north, east, down) to that vehicle."""
        if self.lockstep_active:
            with self._cv:
                self._commanded[system_id] = np.asarray(ned, np.float32).astype(float)

    # --- the fleet's side -----------------------------------------------------------------------
    def fleet_start(self) -> None:
        """One `SimFleet` per lockstep clock: two threads stepping one time would each move it."""
        with self._cv:
            if getattr(self, "_fleet", False):
                raise RuntimeError("a LockstepClock drives one SimFleet; give a second fleet its own clock")
            self._fleet = True
        self._last_real = time.monotonic()

    def poll_timeout(self, tick: float) -> float:
        return 0.0005 if self.lockstep_active else tick / self.speedup

    def fleet_step(self, tick: float, vehicles: Iterable[object]) -> Optional[tuple[float, float]]:
        """(time to step to, dt): free running, the real time since the last step × speedup;
        in lockstep, one tick toward the runtime's target once every setpoint has arrived."""
        real = time.monotonic()
        with self._cv:
            if not self.lockstep_active:
                dt = (real - self._last_real) * self.speedup
                if dt < tick:
                    return None
                self._last_real = real
                self._stepping = True
                return self._now + dt, dt
            self._last_real = real
            if self._target is None or self._now >= self._target:
                return None
            if not self._setpoints_arrived(vehicles):
                if self._waiting_since is None:
                    self._waiting_since = real
                if real - self._waiting_since < self.delivery_timeout:
                    return None
                self.late_deliveries += 1
                self.late.append(f"t = {self._now:.3f}: setpoints")
            self._waiting_since = None
            left = self._target - self._now
            return (self._target, left) if left <= tick * (1 + 1e-9) else (self._now + tick, tick)

    def _setpoints_arrived(self, vehicles: Iterable[object]) -> bool:
        for v in vehicles:
            want = self._commanded.get(v.cfg.system_id)
            if want is None or not v.link_up:
                continue
            got = getattr(v, "v_cmd_offboard", None)
            if got is None or not np.array_equal(np.asarray(got, float), want):
                return False
        return True

    def fleet_done(self, t: float) -> None:
        """The vehicles stepped to t and sent what was due: publish it."""
        with self._cv:
            self._now = t
            self._stepping = False
            self._cv.notify_all()


DEFAULT_CLOCK: Optional[Clock] = None  # None: real time; a test fixture sets a LockstepClock here


def default_clock() -> Clock:
    """The clock `flight.runtime.fly` uses when it is given none: real time, unless a test has
    put the lockstep clock of its simulated vehicles here (its `fly` then runs on that time)."""
    return DEFAULT_CLOCK if DEFAULT_CLOCK is not None else RealClock()
