"""The offboard runtime: the robust law (27) (or (15), + QP filter) flying PX4 vehicles.

`fly` does, for a scenario and one MAVSDK URL per robot:

1. load the leader (a malformed trajectory is refused before anything connects);
2. connect every vehicle through one `Mavsdk` and wait until each is healthy (local and
   global position, home, armable), mapping each into the world frame (`flight.frames`);
3. run the pre-flight assumption checks on the measured start (`flight.failsafe`);
   refuse unless ``force``; ``dry_run`` stops here and returns the plan;
4. arm, take off to z_h (`flight.altitude`), set a zero setpoint, start offboard and
   wait for OFFBOARD in each vehicle's telemetry;
5. every 1/rate s: own-position measurements from telemetry, human measurements from
   the leader with the scenario's noise, one `ControlStack` step (the simulator's
   object), a sanitized and saturated command, the altitude hold loop on relative
   altitude, ``set_velocity_ned``, and one log record in the simulator's format;
6. at the end (duration, Ctrl-C, or a failsafe) brake and hold (or land at once),
   stop offboard and land every vehicle, and wait for touchdown.

Failsafes (checked every step): a vehicle whose link is lost (MAVSDK reports it
disconnected) or whose position telemetry is older than `telemetry_timeout` ends the
run: the others brake and hold for `hold_time` (``failsafe_action = "hold"``) or land
at once (``"land"``), then all are commanded to land.  A vehicle leaving W_c
(‖x_i − x0‖ ≥ R0), or estimates leaving the barriers' domain, do the same.  In the
failsafe phase a robot whose measured distance to the human is below the law's robust
d_s_h backs away from the human at the speed limit (`flight.failsafe.retreat_command`)
until it is outside, then holds; the phase lasts up to `hold_time` longer while one does.

Connecting, each URL must answer with one MAVLink system, of the expected id
(`[flight] system_ids`, default k + 1); time is a `flight.clock` clock: real, or the
lockstep time shared with simulated vehicles in the same process (the flight tests).
"""

from __future__ import annotations

import json
import math
import signal
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from analysis import __version__
from analysis.flight_options import FlightOptions, check_origin, expected_system_ids, options_from_table
from analysis.log import LogWriter, MemoryLog, read_log, write_text_atomic
from analysis.monitor import RunWatch
from analysis.progress import progress_bar
from analysis.scenario import Scenario
from analysis.signals import StopFlag
from analysis.stack import ControlStack
from safety import BarrierDomainError, constraint_value

from .clock import Clock, default_clock
from .failsafe import (Failsafe, PreflightReport, altitude_command, preflight_checks, retreat_command,
                       sanitize_command)
from .frames import FrameError, GeodeticOrigin, OffsetFrame, parse_offsets
from .leader import LeaderSpec, human_measurements
from .vehicles import (FlightError, FlightMode, LandedState, Sample, VehicleLink, connect, new_mavsdk, parallel,
                       raise_first, unclaimed_systems, url_problem, wait_until)

MeasurementHook = Callable[[float, NDArray, NDArray, NDArray], tuple[NDArray, NDArray, NDArray]]
PHASE_FORMATION, PHASE_HOLD = 0, 1


def options_from_scenario(scenario: Scenario, **overrides: Any) -> FlightOptions:
    """FlightOptions from the scenario's [flight] table (`analysis.flight_options`), then the
    given overrides (None ignored); the origin as a `GeodeticOrigin`."""
    opts = options_from_table(scenario.data.get("flight"), **overrides)
    return with_origin(opts)


def with_origin(opts: FlightOptions) -> FlightOptions:
    if opts.origin is not None and not isinstance(opts.origin, GeodeticOrigin):
        opts.origin = GeodeticOrigin(*check_origin(opts.origin))
    return opts


@dataclass
class FlightResult:
    """What a flight did: exit code (see `EXIT_CODES`), outcome (as in meta.json), the
    pre-flight report, the plan text and, when a log was written, its folder and metrics."""

    exit_code: int
    outcome: dict
    preflight: Optional[PreflightReport] = None
    plan: str = ""
    log_dir: Optional[Path] = None
    metrics: Optional[dict] = None
    arrays: dict = field(default_factory=dict)
    x_start: Optional[NDArray] = None  # measured world positions (N, 2) before arming


LANDED_RATE = 5.0  # Hz asked for the landed state (EXTENDED_SYS_STATE), which confirms each touchdown

EXIT_CODES = {
    0: "flight completed and every vehicle landed (or the dry run connected and passed the checks)",
    2: "bad input, nothing armed: scenario, leader file, vehicle count, options or frame",
    3: "stopped early: a failsafe, or a vehicle failed to connect, become healthy, arm, take off or start "
       "offboard (the message names it); every reachable vehicle was commanded to land",
    4: "pre-flight assumption checks failed and force was not given; nothing armed",
    5: "landing not confirmed for some vehicle within land_timeout (a vehicle whose link was lost: never)",
    6: "a measured distance fell below d_s (or a vehicle left W_c): the events are in LOG/events.jsonl",
    130: "interrupted (Ctrl-C; 143 SIGTERM, 129 SIGHUP); every vehicle was commanded to land",
}


class _World:
    """Maps telemetry samples into world positions (x east, y north) and velocities."""

    def __init__(self, opts: FlightOptions, links: Sequence[VehicleLink], leader: Optional[VehicleLink]):
        self.mode = opts.frame
        if self.mode == "offsets":
            self.offsets = OffsetFrame(parse_offsets(opts.offsets, len(links)))
            self.leader_offset = None if leader is None else np.asarray(opts.leader_offset or [np.nan, np.nan], float)
            if leader is not None and not np.all(np.isfinite(self.leader_offset)):
                raise FrameError('frame = "offsets" with a vehicle leader needs flight.leader_offset = [x, y]')
        else:
            if opts.origin is None:
                home = links[0].telemetry.home()
                opts.origin = GeodeticOrigin(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
            self.origin = opts.origin

    def position(self, s: Sample, i: Optional[int]) -> NDArray[np.float64]:
        if self.mode == "geodetic":
            return self.origin.to_world(s.lat, s.lon, s.abs_alt)
        off = self.leader_offset if i is None else self.offsets.offsets[i]
        return np.array([s.ned[1], s.ned[0]], float) + off

    def stamp(self, s: Sample) -> float:
        return s.t_global if self.mode == "geodetic" else s.t_ned

    @staticmethod
    def velocity(s: Sample) -> NDArray[np.float64]:
        return np.array([s.vel_ned[1], s.vel_ned[0]], float)

    @staticmethod
    def altitude(s: Sample) -> float:
        return s.rel_alt if math.isfinite(s.rel_alt) else -s.ned[2]


def fly(scenario: Scenario, urls: Sequence[str], leader: LeaderSpec, law: Optional[str] = None,
        options: Optional[FlightOptions] = None, out_dir: Optional[Path | str] = None, dry_run: bool = False,
        force: bool = False, seed: Optional[int] = None, measurement_hook: Optional[MeasurementHook] = None,
        qp_filter: Any = None, echo: Callable[[str], None] = print, progress: bool = False,
        clock: Optional[Clock] = None) -> FlightResult:
    """Fly the scenario's formation with one vehicle per URL around `leader` (see the module
    docstring).  Returns a `FlightResult`; setup failures come back as exit codes 2/3 with
    a message naming the vehicle, never as a traceback.  `measurement_hook(t, z_own, z_hp,
    z_hv)` may replace the measurements of a step (fault injection for tests).  `clock`:
    real time (default: `flight.clock.DEFAULT_CLOCK`), or the lockstep clock of simulated
    vehicles in the same process (`flight.clock.LockstepClock`)."""
    opts = with_origin(options) if options is not None else options_from_scenario(scenario)
    if len(urls) != scenario.n_robots:
        return FlightResult(2, {"completed": False, "stop_reason": "bad_input", "message":
                                f"{len(urls)} --vehicle URL(s) for a scenario of {scenario.n_robots} robots"})
    bad_urls = [f"vehicle {i}: {why}" for i, u in enumerate(urls) if (why := url_problem(u))]
    if leader.url is not None and (why := url_problem(leader.url)):
        bad_urls.append(f"leader: {why}")
    if bad_urls:
        return FlightResult(2, {"completed": False, "stop_reason": "bad_input", "message": "; ".join(bad_urls)})
    law = law or scenario.get("law")
    try:
        scenario = flown_scenario(scenario, opts)
        expected_system_ids(opts, len(urls))  # refused here, before anything connects
        stack = ControlStack(scenario, law, qp_filter=qp_filter)
    except ValueError as exc:
        return FlightResult(2, {"completed": False, "stop_reason": "bad_input", "message": str(exc)})
    mavsdk = new_mavsdk()
    with StopFlag() as stop:
        stop.raising = True  # until the formation loop: a signal ends a setup stage like Ctrl-C
        try:
            flight = _Flight(scenario, urls, leader, law, opts, stack, mavsdk, echo, seed, measurement_hook, stop,
                             clock if clock is not None else default_clock())
            flight.progress = progress
            return flight.run(out_dir, dry_run, force)
        finally:
            mavsdk.destroy()


def _ask(set_rate: Callable[[float], Any], rate: float) -> Optional[BaseException]:
    """One telemetry rate request; a refusal is returned, not raised (see `_connect_and_check`)."""
    try:
        set_rate(rate)
    except Exception as exc:  # noqa: BLE001 - MAVSDK's TelemetryError: the stream keeps its own rate
        return exc
    return None


def retry_on_timeout(call: Callable[[], Any], attempts: int = 3) -> Any:
    """An idempotent request (a parameter write) sent again when MAVSDK reports a timeout: a
    lost datagram on a busy link is not a refusal.  Any other error is raised at once."""
    for k in range(attempts):
        try:
            return call()
        except Exception as exc:  # MAVSDK's ActionError carries its ActionResult (an enum with a name)
            if getattr(getattr(exc, "result", None), "name", "") != "TIMEOUT" or k == attempts - 1:
                raise


def flown_scenario(scenario: Scenario, opts: FlightOptions) -> Scenario:
    """The scenario as flown: robots.max_speed becomes the flight's speed limit (the smaller
    of --max-speed and the scenario's own), so the law saturates, and the tracking margin
    is computed, at the speed the vehicles are really sent."""
    limit = min(opts.max_speed, scenario.speed_limit or math.inf)
    if scenario.get("robots.max_speed") == limit:
        return scenario
    return scenario.with_overrides({"robots.max_speed": float(limit)})


def telemetry_rate(opts: FlightOptions) -> float:
    """The rate [Hz] asked of every vehicle's position streams: ``flight.telemetry_rate``, by
    default twice the control rate (each tick then finds a sample about half a period old at
    most), capped at 50 Hz."""
    return opts.telemetry_rate or min(50.0, 2.0 * opts.rate)


def request_rates(link: VehicleLink, rate: float) -> list[Optional[BaseException]]:
    """Ask one vehicle for its global and local position streams at `rate` and its landed state
    at `LANDED_RATE` (MAVSDK asks for 1 Hz, which confirms a touchdown up to a second late).
    Returns each request's refusal, in that order (None: accepted); none is raised."""
    tel = link.telemetry
    return [_ask(tel.set_rate_position, rate), _ask(tel.set_rate_position_velocity_ned, rate),
            _ask(tel.set_rate_landed_state, LANDED_RATE)]


def has_position(frame: str, s: Sample) -> bool:
    """Whether a telemetry sample holds the position `frame` maps into the world: a global
    one (latitude) for ``"geodetic"``, a local NED one for ``"offsets"``."""
    return bool(np.isfinite(s.lat if frame == "geodetic" else s.ned[0]))


def late_systems_refusal(extra: Sequence[int], everyone: Sequence[VehicleLink]) -> Optional[FlightError]:
    """The refusal of systems that spoke up after their URL's discovery window (`extra`, their
    ids; on one of the URLs: every connection is this run's), naming every URL and the
    vehicles' own ids; None when there are none.  Raised before anything arms."""
    if not extra:
        return None
    return FlightError(-1, ", ".join(lk.url for lk in everyone), "connect",
                       f"system id(s) {', '.join(map(str, extra))} also speak on these URLs besides the "
                       f"vehicles' ({', '.join(f'{lk.name}: {lk.system_id}' for lk in everyone)}); refusing to fly")


def frame_description(opts: FlightOptions) -> str:
    """The plan's line for the world frame: the geodetic origin (to 1 cm), or the offsets."""
    if opts.frame != "geodetic":
        return "per-vehicle offsets"
    o = opts.origin
    return f"geodetic, origin lat {o.lat:.7f} lon {o.lon:.7f} alt {o.alt:.2f}"


class _Flight:
    def __init__(self, scenario: Scenario, urls: Sequence[str], leader: LeaderSpec, law: str, opts: FlightOptions,
                 stack: ControlStack, mavsdk: Any, echo: Callable[[str], None], seed: Optional[int],
                 hook: Optional[MeasurementHook], stop: StopFlag, clock: Clock):
        self.s, self.urls, self.leader_spec, self.law, self.o = scenario, list(urls), leader, law, opts
        self.clock = clock
        self.stack, self.mavsdk, self.echo, self.hook, self.stop = stack, mavsdk, echo, hook, stop
        self.seed = scenario.get("seed") if seed is None else int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.links: list[VehicleLink] = []
        self.leader: Optional[VehicleLink] = None
        self.max_speed = min(opts.max_speed, scenario.get("robots.max_speed") or math.inf)
        self.x0 = np.asarray(scenario.get("workspace.x0"), float)

    # ---- stages ------------------------------------------------------------------------------------
    def run(self, out_dir: Optional[Path | str], dry_run: bool, force: bool) -> FlightResult:
        try:
            self._connect_and_check()
        except (FlightError, FrameError) as exc:
            self._abort_all()
            return FlightResult(3 if isinstance(exc, FlightError) else 2,
                                {"completed": False, "stop_reason": "setup", "message": str(exc)})
        x_start = self.x_start = self._world_positions()[0]
        pre = preflight_checks(self.s, self.law, x_start, self.leader_spec.path, self.stack.qp_filter)
        plan = self._plan(x_start, pre)
        self.echo(plan)
        if dry_run:
            return FlightResult(0 if pre.ok else 4, {"completed": pre.ok, "stop_reason": "dry_run",
                                                     "message": "nothing armed" + ("" if pre.ok else
                                                                 "; pre-flight checks failed: " + "; ".join(pre.failures()))},
                               pre, plan, x_start=x_start)
        if not pre.ok and not force:
            return FlightResult(4, {"completed": False, "stop_reason": "preflight", "message":
                                    "; ".join(pre.failures()) + " (use --force to fly anyway)"},
                                pre, plan, x_start=x_start)
        try:
            self._arm_takeoff_offboard()
        except FlightError as exc:
            self.echo(f"error: {exc}; landing every vehicle")
            landing = self._land_all(set())
            return FlightResult(3, {"completed": False, "stop_reason": "setup", "message": str(exc),
                                    "landing": landing}, pre, plan)
        except KeyboardInterrupt as exc:
            self.stop.raising = False
            self.stop.request(getattr(exc, "signum", signal.SIGINT))
            self.echo(f"interrupted ({self.stop.name}) before the formation: landing every vehicle")
            landing = self._land_all(set())
            return FlightResult(self.stop.exit_code, {"completed": False, "stop_reason": "interrupted", "message":
                                f"interrupted ({self.stop.name}) during arming/take-off", "landing": landing},
                                pre, plan)
        self.stop.raising = False  # from here a signal sets a flag the loop reads: no call is cut in half
        return self._formation(out_dir, pre, plan)

    def _connect_and_check(self) -> None:
        o = self.o
        ids, leader_id = expected_system_ids(o, len(self.urls))
        self.links, self.leader = connect(self.mavsdk, self.urls, o.connect_timeout, self.leader_spec.url,
                                          expected=ids + [leader_id], window=o.discovery_window, clock=self.clock)
        everyone = self.links + ([self.leader] if self.leader else [])
        rate = telemetry_rate(o)
        # A refused rate request is not fatal: PX4 may already stream faster (telemetry is checked below).
        parallel(everyone, lambda lk: request_rates(lk, rate))
        # only the followers are armed: of a leader vehicle only its position telemetry is awaited
        wait_until(self.links, lambda lk: not lk.health_missing(), o.health_timeout, "health",
                   lambda lk: "not healthy: " + ", ".join(lk.health_missing()) + " still false")
        wait_until(everyone, lambda lk: has_position(o.frame, lk.sample()), o.health_timeout, "telemetry",
                   lambda lk: "no position telemetry")
        refusal = late_systems_refusal(unclaimed_systems(self.mavsdk, {lk.system_id for lk in everyone}), everyone)
        if refusal is not None:
            raise refusal
        self.world = _World(o, self.links, self.leader)

    def _plan(self, x_start: NDArray, pre: PreflightReport) -> str:
        o = self.o
        lines = [f"formsafe fly: scenario {self.s.name}, law {self.law}, {len(self.links)} vehicles, "
                 f"{o.rate:g} Hz, z_h = {o.altitude:g} m, speed limit {self.max_speed:g} m/s",
                 f"  leader: {self.leader_spec.describe()}", f"  world frame: {frame_description(o)}",
                 f"  duration: {self._duration():g} s; failsafe: {o.failsafe_action} "
                 f"(telemetry timeout {o.telemetry_timeout:g} s, hold {o.hold_time:g} s), then land"]
        for lk, x in zip(self.links, x_start):
            lines.append(f"  {lk.name}: {lk.url} (system {lk.system_id}) at x = ({x[0]:.2f}, {x[1]:.2f}) m, "
                         f"goal offset {self.s.offsets[lk.index].tolist()}")
        from analysis.budget import preflight_budget_text

        lines.append(preflight_budget_text(self.s, self.law))
        lines.append("pre-flight checks:")
        lines.append(pre.text())
        return "\n".join(lines)

    def _duration(self) -> float:
        return self.o.duration if self.o.duration is not None else float(self.s.get("duration"))

    def _arm_takeoff_offboard(self) -> None:
        o = self.o
        raise_first(parallel(self.links, lambda lk: retry_on_timeout(lambda: lk.action.set_takeoff_altitude(o.altitude))),
                    "takeoff altitude")
        for lk in self.links:
            lk.arm_requested = True
        results = parallel(self.links, lambda lk: lk.action.arm())
        raise_first(results, "arm rejected")
        wait_until(self.links, lambda lk: lk.sample().armed, o.arm_timeout, "arm", lambda lk: "not armed")
        for lk in self.links:
            lk.takeoff_requested = True
        results = parallel(self.links, lambda lk: lk.action.takeoff())
        raise_first(results, "takeoff rejected")
        wait_until(self.links, lambda lk: self.world.altitude(lk.sample()) >= o.altitude - 0.3, o.takeoff_timeout,
                   "takeoff", lambda lk: f"altitude {self.world.altitude(lk.sample()):.2f} m below z_h = {o.altitude}")
        # A setpoint must exist before offboard.start() (NO_SETPOINT_SET otherwise).
        raise_first(parallel(self.links, lambda lk: lk.send_velocity(0.0, 0.0, 0.0, o.yaw_deg)), "setpoint")
        results = parallel(self.links, lambda lk: lk.offboard.start())
        for lk, res in results:
            lk.offboard_started = not isinstance(res, BaseException)
        raise_first(results, "offboard start rejected")
        wait_until(self.links, lambda lk: lk.sample().flight_mode == FlightMode.OFFBOARD, o.offboard_timeout,
                   "offboard", lambda lk: f"flight mode still {lk.sample().flight_mode.name}")

    # ---- the loop -------------------------------------------------------------------------------------
    def _world_positions(self) -> tuple[NDArray, NDArray, NDArray, list[Sample]]:
        samples = [lk.sample() for lk in self.links]
        x = np.array([self.world.position(s, lk.index) for s, lk in zip(samples, self.links)])
        alt = np.array([self.world.altitude(s) for s in samples])
        stamps = np.array([self.world.stamp(s) for s in samples])
        return x, alt, stamps, samples

    def _leader_truth(self, t: float) -> tuple[NDArray, NDArray, Optional[float]]:
        """The human's position and velocity at t, and the time of the leader vehicle's sample they
        come from (None for a path leader: its state is exact at every t)."""
        if self.leader is None:
            xh, vh = self.leader_spec.path.state(t)
            return xh, vh, None
        s = self.leader.sample()
        return self.world.position(s, None), self.world.velocity(s), self.world.stamp(s)

    def _check_links(self, now: float, stamps: NDArray, t: float) -> Optional[Failsafe]:
        everyone = self.links + ([self.leader] if self.leader else [])
        all_stamps = list(stamps) + ([self.world.stamp(self.leader.sample())] if self.leader else [])
        for lk, stamp in zip(everyone, all_stamps):
            if not lk.is_connected():
                return Failsafe("link_lost", lk.index, t, f"{lk.name} ({lk.url}): MAVSDK reports the link lost")
            age = now - stamp
            if age > self.o.telemetry_timeout:
                return Failsafe("telemetry_stale", lk.index, t, f"{lk.name} ({lk.url}): position telemetry "
                                f"{age:.2f} s old (> {self.o.telemetry_timeout:g} s): link lost or vehicle silent")
        return None

    def _formation(self, out_dir: Optional[Path | str], pre: PreflightReport, plan: str) -> FlightResult:
        """The control loop (module docstring, step 5), then the landing; the log is flushed at
        least every second and closed on every path, before the landing is awaited."""
        log = _open_log(out_dir, self._meta(pre))
        self.watch = RunWatch(self.s, self.stack.params, lambda e: self._event(log, e))
        self.watch.attach(self.s, self.stack, flight=True)
        self.t_wall0 = time.time()
        loop = _Loop()
        try:
            self._run_loop(log, loop)
        except BaseException as exc:  # a bug in the loop must not leave vehicles flying
            self._emergency_landing(log, loop, exc)
            raise
        safety = self.watch.finish(loop.t)
        signals = self.stop.count  # a signal from here on (even while the log is written) ends the landing wait
        lost = {loop.failsafe.vehicle} if loop.failsafe is not None and loop.failsafe.reason in (
            "link_lost", "telemetry_stale") else set()
        outcome = self._outcome(loop.failsafe, loop.stop_reason, {}, loop.k)
        outcome.update(safety, landing_state="in progress", wall_time_s=time.time() - self.t_wall0)
        log.close(outcome)  # what flew is on disk before anything waits for a touchdown
        landing = self._land_all(lost, signals)
        outcome = self._outcome(loop.failsafe, loop.stop_reason, landing, loop.k)
        outcome.update(safety, wall_time_s=time.time() - self.t_wall0)
        return self._finish(log, out_dir, outcome, pre, plan)

    def _run_loop(self, log: Any, loop: "_Loop") -> None:
        bar = progress_bar(bool(getattr(self, "progress", False)), round(self._duration(), 1), "formation", "s",
                           bar_format="{desc}: {n:.1f}/{total} s |{bar}| {elapsed}")
        try:
            self._loop_ticks(log, loop, bar)
        finally:
            if bar is not None:
                bar.close()

    def _loop_ticks(self, log: Any, loop: "_Loop", bar: Any) -> None:
        o, clock = self.o, self.clock
        period, duration = 1.0 / o.rate, self._duration()
        clock.start_lockstep()  # a lockstep clock moves from here only when a tick asks it to
        try:
            self._ticks(log, loop, bar, clock, period, duration)
        finally:
            clock.stop_lockstep()

    def _ticks(self, log: Any, loop: "_Loop", bar: Any, clock: Clock, period: float, duration: float) -> None:
        o = self.o
        t_start = clock.now()
        while True:
            clock.sleep_until(t_start + loop.k * period)
            now = clock.now()
            loop.t = t = now - t_start
            if self.stop.requested is not None:
                loop.stop_reason = "interrupted"
                self.echo(f"interrupted ({self.stop.name}): landing every vehicle")
                return
            x, alt, stamps, samples = self._world_positions()
            if loop.failsafe is None:
                # with "land" too one failsafe step follows: it decides whether a robot must first back away
                # from the human, and checks the positions that ended the flight against d_s and W_c
                self._raise_failsafe(loop, t, self._check_links(now, stamps, t) or self._check_workspace(x, t))
            if loop.hold_until is not None and t >= loop.hold_until and not (
                    loop.retreating and t < loop.hold_until + o.hold_time):
                return  # a robot still backing away from the human gets up to hold_time more
            if loop.failsafe is None and t >= duration:
                loop.stop_reason = "duration"
                return
            self._step(log, loop, t, now, period, x, alt, stamps, samples)
            if bar is not None:
                bar.update(round(min(t, duration), 1) - bar.n)
            loop.k += 1
            if clock.now() - t_start > (loop.k + 2) * period:  # fell behind: drop missed ticks
                loop.k = int((clock.now() - t_start) / period) + 1

    def _step(self, log: Any, loop: "_Loop", t: float, now: float, period: float, x: NDArray, alt: NDArray,
              stamps: NDArray, samples: list[Sample]) -> None:
        """One tick: measurements, the control step, the runtime monitor, the setpoints, the log."""
        o, s = self.o, self.s
        xh, vh, leader_stamp = self._leader_truth(t)
        z_own = x.copy()
        z_hp, z_hv = human_measurements(self.rng, s, len(x), xh, vh)
        if self.hook is not None:
            z_own, z_hp, z_hv = self.hook(t, z_own, z_hp, z_hv)
        z_filter = _fresh_samples(z_own, stamps, loop.stamps)
        loop.stamps = stamps
        if leader_stamp is not None and leader_stamp == loop.leader_stamp:
            # a leader vehicle's sample read before: its old position with fresh noise is no sample of
            # where the human is now (17)–(23); every robot's is dropped, as a stale own sample is
            z_hp, z_hv = np.full_like(z_hp, np.nan), np.full_like(z_hv, np.nan)
        loop.leader_stamp = leader_stamp
        phase = PHASE_FORMATION if loop.failsafe is None else PHASE_HOLD
        # the time since the last control step, not the nominal period: a busy loop drops ticks,
        # and the estimators must be propagated over the time that really passed
        h = period if loop.t_control is None else t - loop.t_control
        if loop.u_prev is not None:
            self.stack.advance(loop.u_prev, h)
        rec, u, err = self._control(phase, loop.initialised, z_filter, z_hp, z_hv, h, measured=z_own)
        loop.initialised = loop.initialised or rec is not None
        if err is not None and loop.failsafe is None:
            self._raise_failsafe(loop, t, Failsafe(err[0], err[1], t, err[2]))
            u = np.zeros_like(u)
        retreat = np.zeros(len(x), bool)
        if phase == PHASE_HOLD:
            u, retreat = retreat_command(z_own, z_hp, self.stack.params.d_s_h, self.max_speed, s.offsets)
            unreachable = _unreachable(loop.failsafe)
            if unreachable is not None:  # nothing is sent to it (`_send`): its record says so
                u[unreachable], retreat[unreachable] = 0.0, False
            loop.retreating = bool(retreat.any())
        self._monitor(loop, t, x, xh, rec, u, vh)
        vz = altitude_command(o.altitude, alt, o.altitude_gain, o.max_climb)
        sent, latency = self._send(u, vz, loop.failsafe, stamps)
        record = self._record(t, phase, x, z_own, xh, vh, rec, u, alt, stamps, now, latency, sent, samples)
        log.append({**record, "retreat": retreat})
        loop.u_prev, loop.t_control = (u if rec is not None else None), t

    def _monitor(self, loop: "_Loop", t: float, x: NDArray, xh: NDArray, rec: Any, u: NDArray,
                 vh: Optional[NDArray] = None) -> None:
        """Measured distances against d_s (analysis.monitor) and the configured reaction."""
        self._observe(loop, t, x, xh, rec)
        vh_hat = np.zeros_like(u) if rec is None else rec.human_vel_hat
        self.watch.sample(t, t, u, vh_hat, np.linalg.norm(x - (xh + self.s.offsets), axis=1))
        if rec is not None and loop.failsafe is None:
            self._assure(loop, t, x, xh, vh, rec, u)

    def _assure(self, loop: "_Loop", t: float, x: NDArray, xh: NDArray, vh: Optional[NDArray], rec: Any,
                u: NDArray) -> None:
        """Runtime assurance in the formation (analysis.monitor.AssumptionWatch, flight mode): the
        telemetry for sensing connectivity, the sent command for the speed limit, the leader's
        truth for e_x(t), e_v(t), the law's positions for ρ_track, the own filter's normalised
        innovations for its consistency; a breach is echoed and met as on_violation says."""
        from analysis.monitor import estimate_depths

        a = self.watch.assurance
        x_law = rec.extras.get("x_pred", rec.x_hat)
        depth = estimate_depths(x_law, rec.human_hat, self.stack.params) if a.rho_track > 0 else None
        a.sample(t, x, xh, u, None, None, rec.human_hat, rec.human_vel_hat, vh, self.stack.e_x, self.stack.e_v, depth)
        a.sample_nis(t, getattr(self.stack.own, "nis", None))
        a.sample_human_set(t, self.stack.human_set_bounds)
        for ep in a.take_fresh():
            self.echo(f"GUARANTEE'S ASSUMPTION BROKEN: {ep.describe()}")
            if self.o.on_violation != "continue" and loop.failsafe is None:
                self._raise_failsafe(loop, t, Failsafe("assumption", None, t, ep.describe()),
                                     land=self.o.on_violation == "land")

    def _observe(self, loop: "_Loop", t: float, x: NDArray, xh: NDArray, rec: Any) -> None:
        """The runtime monitor on measured positions: each new violation is echoed and, unless
        on_violation is "continue", raises the failsafe."""
        x_hat = None if rec is None else rec.x_hat
        human_hat = None if rec is None else rec.human_hat
        new = self.watch.monitor.observe(t, x, xh, x_hat, human_hat)
        for v in new:
            self.echo(f"SAFETY DISTANCE VIOLATED: {v.describe()}")
            if self.o.on_violation != "continue" and loop.failsafe is None:
                robot = v.robots[0]
                self._raise_failsafe(loop, t, Failsafe("violation", robot, t, v.describe()),
                                     land=self.o.on_violation == "land")

    def _raise_failsafe(self, loop: "_Loop", t: float, fs: Optional[Failsafe], land: Optional[bool] = None) -> None:
        if fs is None or loop.failsafe is not None:
            return
        loop.failsafe = fs
        loop.retreating = True  # until the first failsafe step has measured who is inside d_s,robust
        self.echo(f"FAILSAFE at t = {t:.2f} s: {fs.message}")
        if land if land is not None else self.o.failsafe_action == "land":
            loop.hold_until = t  # land at once
        else:
            loop.hold_until = t + self.o.hold_time

    def _event(self, log: Any, event: dict) -> None:
        log.event({**event, "wall_time": time.time()})

    def _emergency_landing(self, log: Any, loop: "_Loop", exc: BaseException) -> None:
        try:
            log.close({"completed": False, "stop_reason": "internal_error", "steps": loop.k,
                       "message": f"{type(exc).__name__}: {exc}", **self.watch.finish(loop.t)})
        finally:
            self._land_all(set())

    def _check_workspace(self, x: NDArray, t: float) -> Optional[Failsafe]:
        r = np.linalg.norm(x - self.x0, axis=1)
        R0 = self.s.get("workspace.R0")
        if np.any(r >= R0):
            i = int(np.argmax(r))
            return Failsafe("left_workspace", i, t, f"vehicle {i} ({self.urls[i]}): ‖x − x0‖ = {r[i]:.2f} m ≥ "
                            f"R0 = {R0} m (left W_c)")
        return None

    def _domain_message(self, exc: BarrierDomainError, z_own: NDArray, z_hp: NDArray) -> str:
        """The estimate's number and the measured positions' one: which of the two left."""
        text = f"estimates left the barriers' domain: {exc} (estimated)"
        seen = np.all(np.isfinite(z_hp), axis=1)
        if not (np.all(np.isfinite(z_own)) and seen.any()):
            return text
        value, inside = constraint_value(exc, z_own, z_hp[seen].mean(axis=0), self.s.offsets, self.x0)
        return text + f"; the measured positions give {value:.6g}, {'inside it' if inside else 'outside it too'}"

    def _control(self, phase: int, initialised: bool, z_own: NDArray, z_hp: NDArray, z_hv: NDArray,
                 period: float, measured: Optional[NDArray] = None) -> tuple[Optional[Any], NDArray, Optional[Any]]:
        """One ControlStack step (formation phase) → (step output, sanitized command, error);
        ``measured``: the positions read this tick, which a domain error quotes (default z_own; the
        filter's z_own has NaN rows for samples read before, `_fresh_samples`)."""
        n = len(z_own)
        if phase == PHASE_HOLD:
            return None, np.zeros((n, 2)), None
        try:
            if not initialised:
                self.stack.reset(z_own, z_hp, z_hv)
            else:
                self.stack.measure(z_own, z_hp, z_hv, period)
            out = self.stack.command()
        except BarrierDomainError as exc:
            seen = z_own if measured is None else measured
            return None, np.zeros((n, 2)), ("barrier_domain", exc.robot, self._domain_message(exc, seen, z_hp))
        except Exception as exc:  # noqa: BLE001 - any failure of the step (a solver's, a bug) brakes, never flies on
            return None, np.zeros((n, 2)), ("control_error", None, f"control step failed: {type(exc).__name__}: {exc}")
        u, replaced = sanitize_command(out.u_cmd, self.max_speed)
        out.extras["command_replaced"] = replaced
        # a finite row the runtime scaled to the speed limit was saturated here, not by the stack
        scaled = ~replaced & np.any(u != np.asarray(out.u_cmd, float), axis=1)
        out.extras["saturated"] = np.asarray(out.extras.get("saturated", np.zeros(n, bool)), bool) | scaled
        return out, u, None

    def _send(self, u: NDArray, vz: NDArray, failsafe: Optional[Failsafe], stamps: NDArray) -> tuple[NDArray, NDArray]:
        sent = np.zeros(len(u), bool)
        latency = np.full(len(u), np.nan)
        for i, lk in enumerate(self.links):
            if i == _unreachable(failsafe):
                continue  # nothing reaches it; PX4's own offboard-loss failsafe holds it
            north, east = float(u[i, 1]), float(u[i, 0])
            try:
                lk.send_velocity(north, east, float(vz[i]), self.o.yaw_deg)
                sent[i] = True
                latency[i] = self.clock.now() - stamps[i]
            except Exception:  # a failed set on one vehicle is logged (sent = False), not fatal
                pass
        return sent, latency

    def _record(self, t: float, phase: int, x: NDArray, z_own: NDArray, xh: NDArray, vh: NDArray, rec: Any,
                u: NDArray, alt: NDArray, stamps: NDArray, now: float, latency: NDArray, sent: NDArray,
                samples: list[Sample]) -> dict:
        n = len(x)
        nan2 = np.full((n, 2), np.nan)
        diff = x[:, None, :] - x[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        np.fill_diagonal(dist, np.inf)
        r = {"t": t, "x_true": x, "x_meas": z_own, "human_true": xh, "human_vel_true": vh,
             "goal_true": xh + self.s.offsets, "min_dist_robot": dist.min(axis=1),
             "min_dist_human": np.linalg.norm(x - xh, axis=1), "max_radius": np.linalg.norm(x - self.x0, axis=1),
             "substeps": 1, "rho1": np.full(n, self.stack.rho1), "phase": phase, "u_cmd": u, "altitude": alt,
             "v_meas": np.array([self.world.velocity(sm) for sm in samples]),
             "telemetry_age": now - stamps, "latency": latency, "setpoint_sent": sent,
             "flight_mode": np.array([int(sm.flight_mode) for sm in samples]),
             "x_cov": np.asarray(self.stack.own.cov, float), "command_replaced": np.zeros(n, bool)}
        if rec is not None:
            r.update({"x_hat": rec.x_hat, "human_hat": rec.human_hat, "human_vel_hat": rec.human_vel_hat,
                      **rec.record()})
            r["u_cmd"] = u
        else:
            r.update({"x_hat": nan2, "human_hat": nan2, "human_vel_hat": nan2, "u_law": nan2, "V": np.full(n, np.nan),
                      "saturated": np.zeros(n, bool)})
        return r

    # ---- landing -----------------------------------------------------------------------------------------
    def _land_all(self, lost: set, signals: Optional[int] = None) -> dict:
        """Stop offboard (→ hold) and land every vehicle (in parallel), then await the
        touchdowns here; a further signal ends the wait (every vehicle was commanded to land
        already, and PX4 finishes a landing by itself)."""
        infos = {lk.name: info for lk, info in
                 ((lk, res if isinstance(res, dict) else {"url": lk.url, "error": str(res), "landed": False})
                  for lk, res in parallel(self.links, lambda lk: self._command_landing(lk, lost)))}
        for lk in self.links:
            if lk.index in lost:
                infos[lk.name].update(landed=False, link_lost=True)  # nothing can confirm where it is
        waiting = [lk for lk in self.links if not infos[lk.name].get("landed") and lk.index not in lost
                   and "error" not in infos[lk.name]]
        signals_before = self.stop.count if signals is None else signals
        disarming: list[VehicleLink] = []  # landed, PX4's disarm (COM_DISARM_LAND, ~2 s later) not yet seen
        t0 = time.monotonic()
        while (waiting or disarming) and time.monotonic() - t0 < self.o.land_timeout:
            if self.stop.count > signals_before:
                for lk in waiting + disarming:
                    infos[lk.name]["wait_interrupted"] = True
                self.echo("landing wait interrupted: every vehicle was commanded to land; PX4 finishes it")
                break
            for lk in list(waiting):
                s = lk.sample()
                if s.landed == LandedState.ON_GROUND and self.world_altitude(s) < 0.3:
                    infos[lk.name].update(landed=True, time_to_land=time.monotonic() - t0,
                                          final_altitude=float(self.world_altitude(s)), disarmed=False)
                    waiting.remove(lk)
                    disarming.append(lk)
            for lk in list(disarming):
                if not lk.sample().armed:
                    infos[lk.name].update(disarmed=True, time_to_disarm=time.monotonic() - t0)
                    disarming.remove(lk)
            time.sleep(0.05)
        return infos

    def _command_landing(self, lk: VehicleLink, lost: set) -> dict:
        """Leave offboard and land one vehicle (or disarm one that never took off)."""
        info: dict[str, Any] = {"url": lk.url, "commanded": False, "landed": False}
        if lk.offboard_started:
            try:
                lk.offboard.stop()
            except Exception as exc:
                info["offboard_stop_error"] = str(exc)
        s = lk.sample()
        # telemetry's armed and landed states lag the ACKs by up to a heartbeat, and a request cut short
        # by a signal may have reached the vehicle: what was asked for counts as done
        armed = s.armed or lk.arm_requested
        if not armed and s.landed == LandedState.ON_GROUND and lk.index not in lost:
            info.update(landed=True, time_to_land=0.0, final_altitude=float(self.world_altitude(s)), disarmed=True)
            return info  # never armed: nothing to land
        try:
            if s.landed == LandedState.ON_GROUND and not lk.takeoff_requested and lk.index not in lost:
                lk.action.disarm()
                return info
        except Exception as exc:  # refused (PX4 will not disarm a vehicle in the air): land it instead
            info["disarm_error"] = str(exc)
        try:
            lk.action.land()
            info["commanded"] = True
        except Exception as exc:
            info["land_error"] = str(exc)
        return info

    @staticmethod
    def world_altitude(s: Sample) -> float:
        return _World.altitude(s)

    def _abort_all(self) -> None:
        if self.links:
            self._land_all(set())

    # ---- results ------------------------------------------------------------------------------------------
    def _meta(self, pre: PreflightReport) -> dict:
        p, o = self.stack.params, self.o
        return {"scenario": self.s.name, "scenario_source": self.s.source, "scenario_sha256": self.s.digest(),
                "scenario_data": self.s.data, "law": self.law, "seed": self.seed, "formsafe_version": __version__,
                "n_robots": self.s.n_robots, "estimators": {"own": self.stack.own_kind, "human": self.stack.human_kind},
                "params": {"R": p.R, "d_s": p.d_s, "d_s_h": p.d_s_h, "R_z": p.R_z, "R_s": p.R_s, "delta": p.delta,
                           "rho1": self.s.rho1},
                "source": "flight", "vehicles": [{"url": lk.url, "system_id": lk.system_id} for lk in self.links],
                "flight_mode_names": {int(m): m.name for m in FlightMode},
                "leader": self.leader_spec.describe(),
                "flight_options": {f.name: (getattr(o, f.name) if f.name != "origin" or o.origin is None
                                            else [o.origin.lat, o.origin.lon, o.origin.alt]) for f in fields(o)},
                "preflight": [{"name": c.name, "ok": c.ok, "detail": c.detail} for c in pre.checks]}

    def _outcome(self, failsafe: Optional[Failsafe], stop_reason: Optional[str], landing: dict, steps: int) -> dict:
        # a vehicle whose link was lost is not known to be down (it may hover where PX4's own failsafe
        # holds it): its landing is not confirmed, whatever the others did
        landed_ok = all(v.get("landed") for v in landing.values())
        out: dict[str, Any] = {"completed": failsafe is None and stop_reason == "duration",
                               "stop_reason": failsafe.reason if failsafe else stop_reason, "steps": steps,
                               "landing": landing, "all_landed": landed_ok}
        if failsafe is not None:
            out["failsafe"] = failsafe.as_dict()
            out["message"] = failsafe.message
        elif stop_reason == "interrupted":
            out["message"] = f"interrupted ({self.stop.name}); every vehicle was commanded to land"
        return out

    def _finish(self, log: Any, out_dir: Optional[Path | str], outcome: dict, pre: PreflightReport,
                plan: str) -> FlightResult:
        log.close(outcome)
        code = 0
        if outcome["stop_reason"] == "interrupted":
            code = self.stop.exit_code
        elif outcome.get("failsafe"):
            code = 3
        if not outcome["all_landed"] and code in (0, 3):
            code = 5
        if outcome.get("assumption_breaches") and code in (0, 3):
            code = 7  # a guarantee's assumption failed while it flew (6 still wins)
        if not outcome.get("safe", True):
            code = 6  # a violated safety distance wins over every other ending
        metrics, arrays, log_dir = None, getattr(log, "arrays", lambda: {})(), None
        if out_dir is not None:
            log_dir = Path(out_dir) / "log"
            _, arrays = read_log(log_dir)
            metrics = _metrics(self.s, self.law, self.seed, arrays, outcome)
            write_metrics(Path(out_dir) / "metrics.json", metrics)
        elif arrays:
            metrics = _metrics(self.s, self.law, self.seed, arrays, outcome)
        return FlightResult(code, outcome, pre, plan, log_dir, metrics, arrays, self.x_start)


def _fresh_samples(z_own: NDArray, stamps: NDArray, previous: Optional[NDArray]) -> NDArray:
    """The own-position samples for the filter (26): a vehicle whose position sample is the one
    the last tick read (its telemetry slower than the control rate, or its process or link
    stalled) gets a NaN row, a dropped sample the filter predicts through.  Fed again, the same
    sample would count as a new measurement while the filter moves the estimate on: the
    filter grows over-confident and its innovations fail the consistency check."""
    if previous is None:
        return z_own
    z = np.array(z_own, float, copy=True)
    z[np.asarray(stamps) == previous] = np.nan
    return z


def _unreachable(failsafe: Optional[Failsafe]) -> Optional[int]:
    """The vehicle a lost-link failsafe is about (no setpoint reaches it), or None."""
    if failsafe is not None and failsafe.reason in ("link_lost", "telemetry_stale"):
        return failsafe.vehicle
    return None


def _metrics(scenario: Scenario, law: str, seed: int, arrays: dict, outcome: dict) -> dict:
    """The flight's metrics (`analysis.metrics.flight_metrics`), every value JSON can hold:
    a non-finite number becomes None with its reason in ``null_reasons``."""
    from analysis.metrics import flight_metrics

    metrics = flight_metrics(scenario, law, seed, arrays, outcome)
    reasons = metrics.setdefault("null_reasons", {})
    clean = _json_safe(metrics, "", reasons)
    if not reasons:
        clean.pop("null_reasons")
    return clean


def _json_safe(value: Any, key: str, reasons: dict) -> Any:
    """`value` with numpy scalars and arrays as Python numbers and lists, and every NaN or
    inf replaced by None, its key and value noted in `reasons` (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: (_json_safe(v, f"{key}.{k}" if key else str(k), reasons) if k != "null_reasons" else v)
                for k, v in value.items()}
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [_json_safe(v, f"{key}[{i}]", reasons) for i, v in enumerate(value)]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        if not math.isfinite(value):
            reasons.setdefault(key, f"{float(value)} (not a number JSON can hold)")
            return None
        return float(value)
    return value


def write_metrics(path: Path, metrics: dict) -> None:
    """metrics.json through `analysis.log.write_text_atomic`, refusing NaN (``allow_nan=False``:
    `_metrics` has replaced each non-finite value by null and a reason)."""
    write_text_atomic(path, json.dumps(metrics, indent=2, sort_keys=True, allow_nan=False) + "\n")


def _open_log(out_dir: Optional[Path | str], meta: dict) -> Any:
    """Chunks every second of flight (at most the last second is lost to a SIGKILL)."""
    if out_dir is None:
        return MemoryLog(meta)
    return LogWriter(Path(out_dir) / "log", meta, chunk_steps=10_000, flush_seconds=1.0)


@dataclass
class _Loop:
    """The formation loop's state."""

    k: int = 0
    t: float = 0.0
    failsafe: Optional[Failsafe] = None
    stop_reason: Optional[str] = None
    hold_until: Optional[float] = None
    initialised: bool = False
    retreating: bool = False  # a robot backing away from the human in the failsafe phase (failsafe.retreat_command)
    u_prev: Optional[NDArray] = None  # the command in force since t_control (None: no estimate to propagate)
    t_control: Optional[float] = None
    stamps: Optional[NDArray] = None  # each vehicle's position-sample time the last tick read
    leader_stamp: Optional[float] = None  # the leader vehicle's sample time the last tick read
