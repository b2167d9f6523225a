"""The failsafes' decisions, one at a time and without vehicles: which telemetry is a lost link
or a stale one, who left W_c, what a failsafe does to the loop (hold, land, back away from the
human), what is sent to whom, how a run's ending becomes its exit code, how the landing is
commanded, and the command, retreat and altitude rules with several robots.

The flights themselves (tests/flight/test_failsafes.py) show each failsafe end to end on the
simulated vehicles; these tests force every branch of the decisions directly, so that a branch
no flight reaches (or that another branch would only reach later) is pinned too, and so that
`make mutation` can afford them (milliseconds each)."""

from __future__ import annotations

import json
import math
import signal
from types import SimpleNamespace

import numpy as np
import pytest
from flight_helpers import HERE
from mavsdk.plugins.telemetry import FlightMode, LandedState

from analysis.flight_options import FlightOptions
from analysis.scenario import load_scenario
from flight import runtime
from flight.failsafe import (Check, Failsafe, PreflightReport, _connected, _pairwise, altitude_command,
                             leader_speed_check, preflight_checks, retreat_command, sanitize_command)
from flight.leader import LeaderSpec
from flight.runtime import (PHASE_FORMATION, PHASE_HOLD, _Flight, _json_safe, _Loop, _unreachable, _World,
                            flown_scenario, retry_on_timeout, write_metrics)
from flight.vehicles import Sample
from safety import BarrierDomainError


@pytest.fixture(scope="module")
def scen():
    return load_scenario(HERE / "formation4.toml")


# --- fakes -------------------------------------------------------------------------------------------
class FakeClock:
    """A clock that jumps to each time asked for (and can be made to fall behind)."""

    def __init__(self, t=100.0):
        self.t = t
        self.lag = {}  # tick time → extra time that passes while that tick runs

    def now(self):
        return self.t

    def sleep_until(self, t):
        self.t = max(self.t, t)

    def start_lockstep(self):
        pass

    def stop_lockstep(self):
        pass


class FakeStop:
    def __init__(self):
        self.requested, self.count = None, 0

    @property
    def name(self):
        return "Ctrl-C"

    @property
    def exit_code(self):
        return 130


class FakeAction:
    def __init__(self, link):
        self.link = link
        self.calls = []

    def land(self):
        self.calls.append("land")
        if self.link.refuse_land:
            raise RuntimeError("land refused")
        self.link.landing = True

    def disarm(self):
        self.calls.append("disarm")
        if self.link.refuse_disarm:
            raise RuntimeError("COMMAND_DENIED")
        self.link.state.armed = False


class FakeOffboard:
    def __init__(self, link):
        self.link = link
        self.stopped = 0

    def stop(self):
        self.stopped += 1
        if self.link.refuse_offboard_stop:
            raise RuntimeError("offboard stop failed")


class FakeLink:
    """What `_Flight` asks of a `VehicleLink`: its index, URL, telemetry sample, link state,
    setpoints and landing actions."""

    def __init__(self, index, ned=(0.0, 0.0, -2.0), stamp=100.0, connected=True, armed=True,
                 landed=LandedState.IN_AIR, fail_send=False):
        self.index, self.url = index, f"udpin://127.0.0.1:{24000 + (index if index is not None else 99)}"
        self.system_id = (index or 0) + 1
        self.connected = connected
        self.state = Sample(t_ned=stamp, ned=ned, vel_ned=(0.3, -0.2, 0.0), rel_alt=-ned[2], armed=armed,
                            landed=landed, flight_mode=FlightMode.OFFBOARD)
        self.fail_send = fail_send
        self.sent = []
        self.action, self.offboard = FakeAction(self), FakeOffboard(self)
        self.offboard_started = True
        self.arm_requested = self.takeoff_requested = True
        self.refuse_land = self.refuse_disarm = self.refuse_offboard_stop = False
        self.landing = False

    @property
    def name(self):
        return "leader" if self.index is None else f"vehicle {self.index}"

    def is_connected(self):
        return self.connected

    def sample(self):
        if self.landing:  # lands at once, disarms on the next look
            if self.state.landed == LandedState.ON_GROUND:
                self.state.armed = False
            self.state.landed, self.state.ned, self.state.rel_alt = LandedState.ON_GROUND, (0, 0, -0.1), 0.1
        return self.state

    def send_velocity(self, north, east, down, yaw):
        if self.fail_send:
            raise RuntimeError("send failed")
        self.sent.append((north, east, down, yaw))


def flight(scen, n=4, opts=None, links=None, leader=None, clock=None, stack=None):
    """A `_Flight` of the test scenario on fake links (offsets frame: world = (east, north) + offset)."""
    o = opts or FlightOptions(frame="offsets", offsets=[[0.0, 0.0]] * n, land_timeout=30.0)
    f = _Flight(scen, [f"udpin://127.0.0.1:{24000 + k}" for k in range(n)], LeaderSpec("trajectory", path=scen.human_path),
                "robust", o, stack or SimpleNamespace(), None, lambda s: None, 1, None, FakeStop(),
                clock or FakeClock())
    f.links = links if links is not None else [FakeLink(k) for k in range(n)]
    f.leader = leader
    f.world = _World(o, f.links, leader) if o.frame == "offsets" and not leader else None
    f.echoed = []
    f.echo = f.echoed.append
    return f


# --- links and telemetry ---------------------------------------------------------------------------
def test_every_vehicle_connected_and_fresh_is_no_failsafe(scen):
    f = flight(scen)
    now = 100.0
    assert f._check_links(now, np.full(4, now - 0.49), 3.0) is None


def test_a_lost_link_names_the_vehicle(scen):
    f = flight(scen)
    f.links[2].connected = False
    fs = f._check_links(100.0, np.full(4, 100.0), 3.0)
    assert fs == Failsafe("link_lost", 2, 3.0, f"vehicle 2 ({f.links[2].url}): MAVSDK reports the link lost")


def test_telemetry_older_than_the_timeout_is_stale_and_the_timeout_itself_is_not(scen):
    f = flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, telemetry_timeout=0.5))
    now = 100.0
    stamps = np.array([now, now - 0.5, now - 0.2, now])  # vehicle 1 exactly at the timeout
    assert f._check_links(now, stamps, 1.0) is None
    stamps[3] = now - 0.51
    fs = f._check_links(now, stamps, 1.0)
    assert (fs.reason, fs.vehicle, fs.t) == ("telemetry_stale", 3, 1.0)
    assert fs.message == (f"vehicle 3 ({f.links[3].url}): position telemetry 0.51 s old (> 0.5 s): "
                          "link lost or vehicle silent")
    # each vehicle against its own stamp: only vehicle 0 is old here
    fs = f._check_links(now, np.array([now - 2.0, now, now, now]), 1.0)
    assert fs.vehicle == 0


def test_the_first_vehicle_in_order_is_reported_and_a_lost_link_before_its_staleness(scen):
    f = flight(scen)
    f.links[1].connected = False
    f.links[3].connected = False
    stamps = np.array([100.0, 0.0, 100.0, 100.0])
    assert f._check_links(100.0, stamps, 0.0).vehicle == 1
    assert f._check_links(100.0, stamps, 0.0).reason == "link_lost"


def test_a_silent_or_lost_leader_vehicle_is_a_failsafe_without_a_vehicle_index(scen):
    o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, leader_offset=[1.0, 2.0], telemetry_timeout=0.5)
    leader = FakeLink(None, stamp=100.0)
    f = flight(scen, opts=o, leader=leader)
    f.world = _World(o, f.links, leader)
    fresh = np.full(4, 100.0)
    assert f._check_links(100.2, fresh, 2.0) is None
    leader.state.t_ned = 99.0  # the leader's own stamp, read from its sample
    fs = f._check_links(100.2, fresh, 2.0)
    assert (fs.reason, fs.vehicle) == ("telemetry_stale", None) and fs.message.startswith(f"leader ({leader.url})")
    leader.connected = False
    assert f._check_links(100.2, fresh, 2.0).reason == "link_lost"


def test_leaving_w_c_is_at_r0_itself_and_names_the_farthest_vehicle(scen):
    f = flight(scen)
    x0, R0 = np.array([0.1, 0.1]), 30.0
    x = np.tile(x0, (4, 1))
    assert f._check_workspace(x, 1.0) is None
    x[1] = x0 + [0.0, 29.999]
    assert f._check_workspace(x, 1.0) is None
    x[1] = x0 + [0.0, R0]  # ‖x − x0‖ = R0: outside W_c (an open disc)
    fs = f._check_workspace(x, 2.5)
    assert (fs.reason, fs.vehicle, fs.t) == ("left_workspace", 1, 2.5)
    assert fs.message == f"vehicle 1 ({f.urls[1]}): ‖x − x0‖ = 30.00 m ≥ R0 = 30.0 m (left W_c)"
    x[3] = x0 + [-40.0, 0.0]
    assert f._check_workspace(x, 2.5).vehicle == 3


def test_only_a_link_failsafe_makes_its_vehicle_unreachable():
    assert _unreachable(None) is None
    for reason in ("link_lost", "telemetry_stale"):
        assert _unreachable(Failsafe(reason, 2, 0.0, "")) == 2
    for reason in ("left_workspace", "barrier_domain", "control_error", "violation", "assumption"):
        assert _unreachable(Failsafe(reason, 2, 0.0, "")) is None
    assert _unreachable(Failsafe("link_lost", None, 0.0, "")) is None  # the leader: every vehicle gets setpoints


# --- what a failsafe does to the loop ------------------------------------------------------------------
@pytest.mark.parametrize("action, land, until", [("hold", None, 5.0 + 2.0), ("land", None, 5.0),
                                                  ("hold", True, 5.0), ("land", False, 7.0)])
def test_a_failsafe_holds_for_hold_time_or_lands_at_once(scen, action, land, until):
    f = flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, failsafe_action=action, hold_time=2.0))
    loop = _Loop()
    fs = Failsafe("left_workspace", 0, 5.0, "left")
    f._raise_failsafe(loop, 5.0, fs, land=land)
    assert loop.failsafe is fs and loop.hold_until == until
    assert loop.retreating is True  # until the first failsafe step has measured who is inside d_s,robust
    assert f.echoed == ["FAILSAFE at t = 5.00 s: left"]


def test_a_second_failsafe_or_none_changes_nothing(scen):
    f = flight(scen)
    loop = _Loop()
    f._raise_failsafe(loop, 1.0, None)
    assert loop.failsafe is None and loop.hold_until is None and not loop.retreating and f.echoed == []
    first = Failsafe("link_lost", 1, 1.0, "first")
    f._raise_failsafe(loop, 1.0, first)
    f._raise_failsafe(loop, 1.5, Failsafe("violation", 0, 1.5, "second"), land=True)
    assert loop.failsafe is first and loop.hold_until == 1.0 + 2.0 and len(f.echoed) == 1


class TickFlight:
    """`_Flight._ticks` with its tick's parts replaced: positions, the link and workspace checks
    (a failsafe at a chosen tick), and `_step` (recording the ticks it ran, and whether a robot
    still backs away from the human)."""

    def __init__(self, scen, action="hold", hold_time=1.0, rate=10.0, duration=2.0, failsafe_at=None,
                 retreat_until=None, stop_at=None, stall=None):
        o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, failsafe_action=action, hold_time=hold_time,
                          rate=rate, duration=duration)
        self.clock = FakeClock(t=50.0)
        self.f = flight(scen, opts=o, clock=self.clock)
        self.steps = []
        fs_at, f = failsafe_at, self.f

        def check_links(now, stamps, t):
            return Failsafe("link_lost", 1, t, "lost") if fs_at is not None and t >= fs_at - 1e-9 else None

        def step(log, loop, t, now, period, x, alt, stamps, samples):
            self.steps.append((round(t, 6), loop.failsafe is not None))
            if loop.failsafe is not None:
                loop.retreating = retreat_until is not None and t < retreat_until
            if stop_at is not None and t >= stop_at - 1e-9:
                f.stop.requested = signal.SIGINT
            if stall is not None and abs(t - stall[0]) < 1e-9:
                self.clock.t += stall[1]  # this tick took stall[1] seconds

        f._world_positions = lambda: (np.zeros((4, 2)), np.full(4, 2.0), np.full(4, self.clock.t), [])
        f._check_links = check_links
        f._check_workspace = lambda x, t: None
        f._step = step

    def run(self):
        loop = _Loop()
        o = self.f.o
        self.f._ticks(None, loop, None, self.clock, 1.0 / o.rate, o.duration)
        return loop


def test_the_loop_runs_to_its_duration_one_tick_per_period(scen):
    tf = TickFlight(scen, rate=10.0, duration=2.0)
    loop = tf.run()
    assert loop.stop_reason == "duration" and loop.failsafe is None
    assert [t for t, _ in tf.steps] == [round(0.1 * k, 6) for k in range(20)]  # 0 … 1.9 s; t = 2.0 ends it
    assert loop.k == 20


def test_a_hold_failsafe_steps_on_for_hold_time_then_ends(scen):
    tf = TickFlight(scen, rate=10.0, duration=10.0, failsafe_at=1.0, hold_time=0.5)
    loop = tf.run()
    assert loop.failsafe.reason == "link_lost" and loop.stop_reason is None
    held = [t for t, failing in tf.steps if failing]
    assert held == [1.0, 1.1, 1.2, 1.3, 1.4]  # the hold steps, then t = 1.5 = hold_until ends it
    assert tf.steps[-1][0] == 1.4


def test_a_land_failsafe_takes_one_failsafe_step_then_ends(scen):
    """With "land" one failsafe step still follows: it decides whether a robot must first back away
    from the human (and, when none must, the loop ends at the next tick)."""
    tf = TickFlight(scen, action="land", rate=10.0, duration=10.0, failsafe_at=0.5)
    tf.run()
    assert [t for t, failing in tf.steps if failing] == [0.5]


def test_a_robot_backing_away_from_the_human_gets_up_to_hold_time_more(scen):
    # still backing away at 1.5 (hold_until) … up to 1.5 + hold_time = 2.0: ends at 2.0 at the latest
    tf = TickFlight(scen, rate=10.0, duration=10.0, failsafe_at=1.0, hold_time=0.5, retreat_until=99.0)
    tf.run()
    assert [t for t, failing in tf.steps if failing][-1] == 1.9
    # outside d_s,robust again at 1.7: the loop ends at the next tick
    tf = TickFlight(scen, rate=10.0, duration=10.0, failsafe_at=1.0, hold_time=0.5, retreat_until=1.7)
    tf.run()
    assert [t for t, failing in tf.steps if failing][-1] == 1.7
    # a land failsafe with a robot inside: it backs away for up to hold_time
    tf = TickFlight(scen, action="land", rate=10.0, duration=10.0, failsafe_at=1.0, hold_time=0.5,
                    retreat_until=99.0)
    tf.run()
    assert [t for t, failing in tf.steps if failing] == [1.0, 1.1, 1.2, 1.3, 1.4]


def test_a_failsafe_outlives_the_duration(scen):
    """A failsafe near the end still holds (and backs away) for its whole time: the duration does
    not cut the failsafe phase short."""
    tf = TickFlight(scen, rate=10.0, duration=1.0, failsafe_at=0.9, hold_time=0.5)
    loop = tf.run()
    assert loop.stop_reason is None and [t for t, f in tf.steps if f] == [0.9, 1.0, 1.1, 1.2, 1.3]


def test_a_stop_request_ends_the_loop_at_the_next_tick(scen):
    tf = TickFlight(scen, rate=10.0, duration=10.0, stop_at=0.3)
    loop = tf.run()
    assert loop.stop_reason == "interrupted" and tf.steps[-1][0] == 0.3
    assert tf.f.echoed == ["interrupted (Ctrl-C): landing every vehicle"]


def test_a_loop_that_fell_behind_drops_the_missed_ticks(scen):
    # tick 0.3 takes 0.35 s: t = 0.65 when it ends, more than two periods behind tick 4 (0.4)
    tf = TickFlight(scen, rate=10.0, duration=1.0, stall=(0.3, 0.35))
    tf.run()
    times = [t for t, _ in tf.steps]
    assert times[:4] == [0.0, 0.1, 0.2, 0.3] and times[4] == 0.7  # ticks 0.4 … 0.6 dropped
    # less than two periods late: the ticks are caught up, none dropped
    tf = TickFlight(scen, rate=10.0, duration=1.0, stall=(0.3, 0.15))
    tf.run()
    times = [t for t, _ in tf.steps]
    assert len(times) == 10 and times[4] == pytest.approx(0.45)


# --- one tick in the failsafe phase ----------------------------------------------------------------------
class FakeStack:
    def __init__(self, n, d_s_h=3.0):
        self.params = SimpleNamespace(d_s_h=d_s_h)
        self.rho1 = 0.5
        self.own = SimpleNamespace(cov=np.zeros((n, 2, 2)))
        self.advanced = []
        self.calls = []
        self.qp_filter = None

    def advance(self, u, h):
        self.advanced.append((np.array(u), h))

    def reset(self, *a):
        self.calls.append("reset")

    def measure(self, z_own, z_hp, z_hv, period):
        self.calls.append(("measure", period))

    def command(self):
        raise AssertionError("no control step in the failsafe phase")


class MemLog:
    def __init__(self):
        self.rows = []

    def append(self, r):
        self.rows.append(r)


def _failsafe_tick(scen, x, human, failsafe):
    n = len(x)
    stack = FakeStack(n, d_s_h=3.0)
    f = flight(scen, n=n, stack=stack, links=[FakeLink(k) for k in range(n)])
    f.s = scen.with_overrides({"noise.delta_p": 0.0, "noise.delta_v": 0.0,
                               "robots.offsets": [[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 0.0]][:n],
                               "robots.initial": [[-7.13, 7.89], [-12.87, -7.89], [-2.11, -2.87],
                                                  [-17.89, 2.87]][:n]}) if n != 4 else \
        scen.with_overrides({"noise.delta_p": 0.0, "noise.delta_v": 0.0})
    f._leader_truth = lambda t: (np.asarray(human, float), np.zeros(2), None)
    f._monitor = lambda *a, **k: None
    loop = _Loop(failsafe=failsafe, initialised=True, u_prev=np.ones((n, 2)), t_control=4.0, retreating=True)
    log = MemLog()
    x = np.asarray(x, float)
    f._step(log, loop, 4.25, 104.25, 0.05, x, np.full(n, 2.0), np.full(n, 104.2), [f.links[k].sample() for k in range(n)])
    return f, loop, log.rows[-1], stack


def test_in_the_failsafe_phase_a_robot_inside_d_s_h_backs_away_and_the_others_hold(scen):
    """Four robots, human at the origin, d_s_h = 3: robot 0 at 2 m (inside) backs away at the speed
    limit, robot 1 at exactly 3 m holds (outside: the domain is ‖x − x_h‖ > d_s_h), robots 2–3 far
    away hold; no control step runs; the commands are those sent."""
    x = [[2.0, 0.0], [0.0, -3.0], [10.0, 0.0], [-6.0, 6.0]]
    fs = Failsafe("left_workspace", 2, 4.0, "left")
    f, loop, row, stack = _failsafe_tick(scen, x, [0.0, 0.0], fs)
    vmax = f.max_speed
    assert vmax == 1.5
    np.testing.assert_allclose(row["u_cmd"], [[vmax, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(row["retreat"], [True, False, False, False])
    assert loop.retreating is True and row["phase"] == PHASE_HOLD
    assert stack.calls == []  # the hold phase runs no control step
    # the estimators were propagated over the time that really passed (0.25 s, not the period)
    assert stack.advanced[0][1] == pytest.approx(0.25)
    # every vehicle gets its setpoint, (north, east) = (u_y, u_x)
    assert f.links[0].sent[-1][:2] == (0.0, vmax) and f.links[1].sent[-1][:2] == (0.0, 0.0)
    # no estimate to propagate from a failsafe step: the next step propagates nothing
    assert loop.u_prev is None and loop.t_control == 4.25


def test_in_the_failsafe_phase_nobody_inside_ends_the_retreat(scen):
    x = [[5.0, 0.0], [0.0, -3.5], [10.0, 0.0], [-6.0, 6.0]]
    f, loop, row, _ = _failsafe_tick(scen, x, [0.0, 0.0], Failsafe("violation", 0, 4.0, "v"))
    assert loop.retreating is False and not row["retreat"].any()
    np.testing.assert_array_equal(row["u_cmd"], np.zeros((4, 2)))


def test_an_unreachable_vehicle_is_sent_nothing_and_recorded_as_holding(scen):
    """Robot 1 lost its link while inside d_s_h: nothing reaches it (PX4's own offboard-loss failsafe
    holds it), so its record says 0 and not backing away; robot 0 inside backs away."""
    x = [[2.0, 0.0], [0.0, -1.0], [10.0, 0.0], [-6.0, 6.0]]
    f, loop, row, _ = _failsafe_tick(scen, x, [0.0, 0.0], Failsafe("telemetry_stale", 1, 4.0, "stale"))
    np.testing.assert_array_equal(row["retreat"], [True, False, False, False])
    np.testing.assert_allclose(row["u_cmd"][1], [0.0, 0.0])
    assert f.links[1].sent == [] and len(f.links[0].sent) == 1
    np.testing.assert_array_equal(row["setpoint_sent"], [True, False, True, True])
    assert loop.retreating is True
    # only the lost one inside: nobody else needs to back away
    x = [[5.0, 0.0], [0.0, -1.0], [10.0, 0.0], [-6.0, 6.0]]
    _, loop, row, _ = _failsafe_tick(scen, x, [0.0, 0.0], Failsafe("link_lost", 1, 4.0, "lost"))
    assert loop.retreating is False and not row["retreat"].any()


# --- the control step ------------------------------------------------------------------------------------
class StepStack(FakeStack):
    def __init__(self, n, u=None, error=None):
        super().__init__(n)
        self.u, self.error = u, error

    def command(self):
        if self.error is not None:
            raise self.error
        return SimpleNamespace(u_cmd=self.u, extras={"saturated": np.array([False, True, False])})


def test_the_control_step_resets_then_measures_over_the_period(scen):
    stack = StepStack(3, u=np.zeros((3, 2)))
    f = flight(scen, n=3, stack=stack)
    z = np.zeros((3, 2))
    f._control(PHASE_FORMATION, False, z, z, z, 0.05)
    f._control(PHASE_FORMATION, True, z, z, z, 0.07)
    assert stack.calls == ["reset", ("measure", 0.07)]
    out, u, err = f._control(PHASE_HOLD, True, z, z, z, 0.05)
    assert out is None and err is None and u.shape == (3, 2) and not u.any()
    assert stack.calls == ["reset", ("measure", 0.07)]


def test_the_control_step_sanitizes_and_marks_what_the_runtime_changed(scen):
    """Three robots: a NaN command is replaced by a brake (flagged), a command above the speed limit
    is scaled to it (saturated by the runtime), one within it passes; the stack's own saturation
    flags are kept."""
    raw = np.array([[np.nan, 1.0], [3.0, 4.0], [0.3, -0.4]])
    stack = StepStack(3, u=raw)
    f = flight(scen, n=3, stack=stack)
    f.max_speed = 2.5
    z = np.zeros((3, 2))
    out, u, err = f._control(PHASE_FORMATION, True, z, z, z, 0.05)
    assert err is None
    np.testing.assert_allclose(u, [[0.0, 0.0], [1.5, 2.0], [0.3, -0.4]])
    np.testing.assert_array_equal(out.extras["command_replaced"], [True, False, False])
    np.testing.assert_array_equal(out.extras["saturated"], [False, True, False])
    stack.u = np.array([[0.1, 0.0], [0.0, 0.1], [2.0, 2.0]])  # robot 2 over the limit: saturated here
    out, u, _ = f._control(PHASE_FORMATION, True, z, z, z, 0.05)
    np.testing.assert_array_equal(out.extras["saturated"], [False, True, True])
    np.testing.assert_allclose(u[2], [2.5 / math.sqrt(2)] * 2)


def test_a_failed_control_step_brakes_and_says_why(scen):
    z = np.zeros((3, 2))
    f = flight(scen, n=3, stack=StepStack(3, error=RuntimeError("solver exploded")))
    out, u, err = f._control(PHASE_FORMATION, True, z, z, z, 0.05)
    assert out is None and not u.any() and u.shape == (3, 2)
    assert err == ("control_error", None, "control step failed: RuntimeError: solver exploded")


def test_estimates_leaving_the_domain_name_the_robot_and_both_numbers(scen):
    """A BarrierDomainError of robot 2 (the estimate 1.5 m from the human, d_s_h 2.0): the failsafe
    names robot 2 and gives the measured positions' distance beside the estimate's."""
    exc = BarrierDomainError(2, "human distance (10)", 1.5, 2.0, "human")
    z_own = np.array([[0.0, 10.0], [0.0, -10.0], [3.0, 0.0]])  # measured: robot 2 3 m from the human
    z_hp = np.zeros((3, 2))
    f = flight(scen, n=3, stack=StepStack(3, error=exc))
    f.s = SimpleNamespace(offsets=np.zeros((3, 2)))
    f.x0 = np.zeros(2)
    _, u, err = f._control(PHASE_FORMATION, True, z_own, z_hp, z_hp, 0.05)
    assert err[0] == "barrier_domain" and err[1] == 2 and not u.any()
    assert err[2] == (f"estimates left the barriers' domain: {exc} (estimated); the measured positions give 3, "
                      "inside it")
    # a stale sample (NaN for the filter) still quotes the position read this tick
    stale = z_own.copy()
    stale[0] = np.nan
    _, _, err_stale = f._control(PHASE_FORMATION, True, stale, z_hp, z_hp, 0.05, measured=z_own)
    assert err_stale == err
    closer = z_own.copy()
    closer[2] = [1.0, 0.0]
    assert f._domain_message(exc, closer, z_hp).endswith("the measured positions give 1, outside it too")
    # no finite measurement of the human (or of the robots): only the estimate's number
    lost = np.full((3, 2), np.nan)
    assert f._domain_message(exc, z_own, lost) == f"estimates left the barriers' domain: {exc} (estimated)"
    holed = z_own.copy()
    holed[0] = np.nan
    assert f._domain_message(exc, holed, z_hp) == f"estimates left the barriers' domain: {exc} (estimated)"
    # the human's measurement is the mean of the robots' finite ones
    some = np.array([[np.nan, np.nan], [2.0, 0.0], [0.0, 0.0]])
    # (1, 0) to (3, 0): 2, exactly the limit, which the domain's strict > leaves outside
    assert f._domain_message(exc, z_own, some).endswith("the measured positions give 2, outside it too")


# --- setpoints -----------------------------------------------------------------------------------------
def test_setpoints_go_to_every_reachable_vehicle_with_their_latency(scen):
    clock = FakeClock(t=200.0)
    links = [FakeLink(0), FakeLink(1, fail_send=True), FakeLink(2), FakeLink(3)]
    f = flight(scen, links=links, clock=clock, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, yaw_deg=30.0))
    u = np.array([[1.0, 2.0], [0.5, 0.5], [-1.0, 0.0], [0.0, -0.7]])
    vz = np.array([0.1, 0.2, 0.3, 0.4])
    stamps = np.array([199.9, 199.8, 199.7, 199.6])
    sent, latency = f._send(u, vz, Failsafe("link_lost", 3, 0.0, "lost"), stamps)
    np.testing.assert_array_equal(sent, [True, False, True, False])
    np.testing.assert_allclose(latency, [0.1, np.nan, 0.3, np.nan])
    assert links[0].sent == [(2.0, 1.0, 0.1, 30.0)] and links[2].sent == [(0.0, -1.0, 0.3, 30.0)]
    assert links[3].sent == []
    sent, _ = f._send(u, vz, Failsafe("left_workspace", 3, 0.0, "left"), stamps)
    assert sent[3] and links[3].sent == [(-0.7, 0.0, 0.4, 30.0)]
    sent, _ = f._send(u, vz, None, stamps)
    np.testing.assert_array_equal(sent, [True, False, True, True])


# --- the command, retreat and altitude rules, per robot ----------------------------------------------------
def test_sanitize_each_row_on_its_own():
    u = np.array([[3.0, 4.0], [1.2, 1.6], [1.5, 2.0], [np.inf, 0.0], [0.0, 0.0], [1e308, -1e308], [-0.1, 0.0]])
    safe, replaced = sanitize_command(u, 2.5)
    np.testing.assert_allclose(safe, [[1.5, 2.0], [1.2, 1.6], [1.5, 2.0], [0.0, 0.0], [0.0, 0.0],
                                      [2.5 / math.sqrt(2), -2.5 / math.sqrt(2)], [-0.1, 0.0]], rtol=1e-15)
    np.testing.assert_array_equal(replaced, [False, False, False, True, False, False, False])
    assert u[0, 0] == 3.0  # the input is not changed
    # exactly at the limit: not scaled (no rounding error added)
    exact, _ = sanitize_command(np.array([[1.5, 2.0], [0.0, -2.5]]), 2.5)
    assert exact.tolist() == [[1.5, 2.0], [0.0, -2.5]]


def test_retreat_per_robot_inside_at_and_outside_d_s_h():
    """Five robots around a human at (1, 1), d_s_h = 2, speed 1.5: inside → straight away at the
    speed; at exactly d_s_h → holds; outside → holds; a NaN measurement → holds; exactly on the
    human's measurement → along its fallback (normalised), or east without one."""
    z_h = np.array([1.0, 1.0])
    x = np.array([[2.0, 1.0], [1.0, 3.0], [5.0, 5.0], [np.nan, 1.0], [1.0, 1.0], [1.0, 1.0], [0.0, 0.0]])
    fallback = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [0.0, -4.0], [0.0, 0.0], [0, 0]], float)
    u, ret = retreat_command(x, np.tile(z_h, (7, 1)), 2.0, 1.5, fallback)
    np.testing.assert_array_equal(ret, [True, False, False, False, True, True, True])
    np.testing.assert_allclose(u, [[1.5, 0.0], [0, 0], [0, 0], [0, 0], [0.0, -1.5], [1.5, 0.0],
                                   [-1.5 / math.sqrt(2), -1.5 / math.sqrt(2)]])
    # each robot measures the human itself
    u, ret = retreat_command(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 1.0], [0.0, 5.0]]), 2.0, 1.0,
                             np.zeros((2, 2)))
    np.testing.assert_array_equal(ret, [True, False])
    np.testing.assert_allclose(u, [[0.0, -1.0], [0.0, 0.0]])


def test_altitude_command_per_vehicle_with_gain_and_clip():
    """Each vehicle on its own altitude; a non-finite altitude (NaN or ±inf: bad data) gives no
    vertical command, not the clip's full climb or descent."""
    vz = altitude_command(2.0, np.array([1.5, 2.5, -10.0, 30.0, np.inf, -np.inf, np.nan, 2.0]), gain=0.8,
                          vz_max=1.2)
    np.testing.assert_allclose(vz, [-0.4, 0.4, -1.2, 1.2, 0.0, 0.0, 0.0, 0.0])


# --- pre-flight checks ------------------------------------------------------------------------------------
def test_checks_report_their_lines_and_failures():
    rep = PreflightReport([Check("a", True, "1 < 2"), Check("b", False, "3 > 2"), Check("c", False, "x")])
    assert not rep.ok and rep.failures() == ["b", "c"]
    assert rep.text() == "  [ok] a: 1 < 2\n  [FAIL] b: 3 > 2\n  [FAIL] c: x"
    assert PreflightReport([Check("a", True, "")]).ok and PreflightReport().ok


def test_the_sensing_graph_is_connected_at_r_s_itself():
    x = np.array([[0.0, 0.0], [15.0, 0.0], [30.0, 0.0]])
    assert _connected(x, 15.0)  # edges ‖x_i − x_j‖ ≤ R_s
    assert not _connected(x, 14.999)
    assert not _connected(np.array([[0.0, 0.0], [1.0, 0.0], [40.0, 0.0]]), 15.0)
    d = _pairwise(np.array([[0.0, 0.0], [3.0, 4.0]]))
    assert d.tolist() == [[math.inf, 5.0], [5.0, math.inf]]


def test_leader_speed_at_the_limit_passes_and_above_fails():
    path = SimpleNamespace(times=[0.0, 2.0, 3.0, 5.0], points=np.array([[0, 0], [2.0, 0], [3.5, 0], [4.0, 0]], float))
    c = leader_speed_check(path, 1.5)  # fastest: 1.5 m in 1 s from t = 2
    assert c.ok and c.detail == ("fastest segment 1.5 m in 1 s from t = 2 s (1.5 m/s), speed limit u_max = 1.5 m/s")
    assert not leader_speed_check(path, 1.49).ok
    c = leader_speed_check(path, None)
    assert c.ok and "u_max = inf m/s" in c.detail
    single = leader_speed_check(SimpleNamespace(times=[0.0], points=np.zeros((1, 2))), 0.1)
    assert single.ok and single.detail == "a single point: the leader stands"


@pytest.fixture(scope="module")
def measured_checks(scen):
    """The measured checks of preflight_checks at and around their strict boundaries."""
    p = scen.law_params("robust")
    x0 = np.asarray(scen.get("workspace.x0"), float)
    return p, x0


def _measured(scen, x_start, leader=None, qp=None):
    rep = preflight_checks(scen, "robust", np.asarray(x_start, float), leader, qp)
    return {c.name.split(" (")[0] if c.name.startswith("measured") else c.name: c for c in rep.checks}


def test_measured_start_checks_are_strict_at_their_limits(scen, measured_checks):
    p, x0 = measured_checks
    start = scen.initial_positions.copy()
    ok = _measured(scen, start)
    assert ok["measured: vehicles start inside the law's disc"].ok
    assert ok["measured: start separation > d_s of the law"].ok
    assert ok["measured: sensing graph connected"].ok
    on_R = start.copy()
    on_R[2] = x0 + [p.R, 0.0]  # on the law's circle: outside the open disc
    c = _measured(scen, on_R)["measured: vehicles start inside the law's disc"]
    assert not c.ok and "(vehicle 2)" in c.detail
    assert _measured(scen, start + 0.0)["measured: vehicles start inside the law's disc"].ok
    touching = start.copy()
    touching[1] = touching[0] + [p.d_s, 0.0]  # exactly d_s apart: not in the domain of (8)
    c = _measured(scen, touching)["measured: start separation > d_s of the law"]
    assert not c.ok and f"min ‖x_i − x_j‖ = {p.d_s:.3f} m" in c.detail
    apart = start.copy()
    apart[1] = apart[0] + [p.d_s + 1e-6, 0.0]
    assert _measured(scen, apart)["measured: start separation > d_s of the law"].ok


def test_measured_leader_checks_are_strict_at_their_limits(scen, measured_checks):
    p, x0 = measured_checks
    start = scen.initial_positions.copy()
    R0 = scen.get("workspace.R0")
    times = np.array([0.0, 100.0])

    def leader(points):
        return SimpleNamespace(times=times, points=np.asarray(points, float))

    here = leader([[-10.0, 0.0], [-9.0, 0.0]])
    c = _measured(scen, start, here)
    assert c["leader path inside W_c (Assumption 2)"].ok
    dstart = float(np.linalg.norm(start - [-10.0, 0.0], axis=1).min())
    assert c["measured: vehicles start clear of the leader"].ok and dstart > p.d_s_h
    # the leader on W_c's circle: outside
    edge = leader([[-10.0, 0.0], x0 + [R0, 0.0]])
    assert not _measured(scen, start, edge)["leader path inside W_c (Assumption 2)"].ok
    inside = leader([[-10.0, 0.0], x0 + [R0 - 1e-6, 0.0]])
    assert _measured(scen, start, inside)["leader path inside W_c (Assumption 2)"].ok
    # a goal x_h + d_i on the law's circle: outside
    off = scen.offsets
    goal_edge = leader([[-10.0, 0.0], x0 + [p.R, 0.0] - off[2]])
    assert not _measured(scen, start, goal_edge)["goals x_h + d_i along the leader path inside the law's disc ((2), (6))"].ok
    # a vehicle exactly d_s_h from the leader's start: not clear of it
    close = start.copy()
    close[3] = np.array([-10.0, 0.0]) + [0.0, p.d_s_h]
    c = _measured(scen, close, here)["measured: vehicles start clear of the leader"]
    assert not c.ok and f"min ‖x_i − x_h(0)‖ = {p.d_s_h:.3f} m" in c.detail


def test_the_qp_feasibility_check_runs_at_the_measured_start_and_the_leaders_first_point(scen):
    seen = {}

    class QP:
        def check_feasible(self, x, xh, vh):
            seen.update(x=np.array(x), xh=np.array(xh), vh=np.array(vh))
            return _Infeasible()

    class _Infeasible:
        feasible = False

        def __str__(self):
            return "infeasible at robot 1"

    start = scen.initial_positions.copy()
    lead = SimpleNamespace(times=np.array([0.0, 100.0]), points=np.array([[-10.0, 0.0], [-9.0, 0.0]]))
    c = _measured(scen, start, lead, QP())["robust QP feasible at the measured start"]
    assert not c.ok and c.detail == "infeasible at robot 1"
    np.testing.assert_array_equal(seen["x"], start)
    np.testing.assert_array_equal(seen["xh"], np.tile([-10.0, 0.0], (4, 1)))
    np.testing.assert_array_equal(seen["vh"], np.zeros((4, 2)))
    # without a leader path (a vehicle leader) no leader checks run
    names = _measured(scen, start, None, QP())
    assert "robust QP feasible at the measured start" not in names and "leader path inside W_c (Assumption 2)" \
        not in names


# --- how a run ends -------------------------------------------------------------------------------------
class ClosingLog:
    def __init__(self):
        self.closed = None

    def close(self, outcome):
        self.closed = outcome


@pytest.mark.parametrize("failsafe, stop_reason, landed, extra, code", [
    (None, "duration", True, {}, 0),
    (Failsafe("left_workspace", 0, 1.0, "left"), None, True, {}, 3),
    (None, "duration", False, {}, 5),
    (Failsafe("link_lost", 1, 1.0, "lost"), None, False, {}, 5),
    (None, "interrupted", False, {}, 130),  # an interrupted run keeps its signal's code
    (None, "duration", True, {"assumption_breaches": 2}, 7),
    (Failsafe("assumption", None, 1.0, "broken"), None, True, {"assumption_breaches": 1}, 7),
    (None, "duration", False, {"assumption_breaches": 1}, 5),  # an unconfirmed landing first
    (None, "duration", True, {"safe": False, "assumption_breaches": 1}, 6),  # a violated d_s wins
    (None, "interrupted", True, {"safe": False}, 6),
    (None, "interrupted", True, {"assumption_breaches": 1}, 130),
])
def test_a_runs_ending_becomes_its_exit_code(scen, failsafe, stop_reason, landed, extra, code):
    f = flight(scen)
    landing = {"vehicle 0": {"landed": True}, "vehicle 1": {"landed": landed}}
    outcome = f._outcome(failsafe, stop_reason, landing, 17)
    assert outcome["steps"] == 17 and outcome["all_landed"] is landed and outcome["landing"] is landing
    assert outcome["completed"] is (failsafe is None and stop_reason == "duration")
    assert outcome["stop_reason"] == (failsafe.reason if failsafe else stop_reason)
    if failsafe is not None:
        assert outcome["failsafe"] == failsafe.as_dict() and outcome["message"] == failsafe.message
    elif stop_reason == "interrupted":
        assert outcome["message"] == "interrupted (Ctrl-C); every vehicle was commanded to land"
    else:
        assert "message" not in outcome and "failsafe" not in outcome
    outcome.update(extra)
    log = ClosingLog()
    f.x_start = np.zeros((4, 2))
    res = f._finish(log, None, outcome, PreflightReport(), "plan")
    assert res.exit_code == code and log.closed is outcome and res.plan == "plan" and res.metrics is None


def test_failsafe_as_dict():
    assert Failsafe("link_lost", 2, 1.5, "m").as_dict() == {"reason": "link_lost", "vehicle": 2, "t": 1.5,
                                                             "message": "m"}


# --- landing ----------------------------------------------------------------------------------------------
def test_landing_commands_each_vehicle_as_its_state_needs(scen):
    """Vehicle 0 flies: land commanded, touchdown and disarm awaited. Vehicle 1 never armed and
    stands: nothing to land. Vehicle 2 armed on the ground, never took off: disarmed. Vehicle 3
    on the ground but disarm refused: landed instead. A vehicle whose link is lost: commanded to
    land, never confirmed."""
    links = [FakeLink(0), FakeLink(1, armed=False, landed=LandedState.ON_GROUND, ned=(0, 0, 0)),
             FakeLink(2, landed=LandedState.ON_GROUND, ned=(0, 0, 0)),
             FakeLink(3, landed=LandedState.ON_GROUND, ned=(0, 0, 0))]
    links[1].arm_requested = links[1].takeoff_requested = False
    links[2].takeoff_requested = False
    links[3].takeoff_requested = False
    links[3].refuse_disarm = True
    f = flight(scen, links=links)
    infos = f._land_all(set())
    assert links[0].action.calls == ["land"] and infos["vehicle 0"]["commanded"] is True
    assert infos["vehicle 0"]["landed"] is True and infos["vehicle 0"]["disarmed"] is True
    assert infos["vehicle 0"]["final_altitude"] == pytest.approx(0.1)
    assert links[1].action.calls == [] and infos["vehicle 1"]["landed"] is True \
        and infos["vehicle 1"]["time_to_land"] == 0.0
    assert links[2].action.calls == ["disarm"] and infos["vehicle 2"]["commanded"] is False
    assert links[3].action.calls == ["disarm", "land"] and infos["vehicle 3"]["disarm_error"] == "COMMAND_DENIED"
    assert all(lk.offboard.stopped == 1 for lk in links)


def test_a_lost_vehicle_is_commanded_to_land_and_never_confirmed(scen):
    links = [FakeLink(0), FakeLink(1, armed=False, landed=LandedState.ON_GROUND, ned=(0, 0, 0))]
    links[1].arm_requested = False
    f = flight(scen, n=2, links=links)
    infos = f._land_all({1})
    # on the ground and never armed as far as telemetry knows, but the link is lost: land it anyway
    assert links[1].action.calls == ["land"]
    assert infos["vehicle 1"]["landed"] is False and infos["vehicle 1"]["link_lost"] is True
    assert infos["vehicle 0"]["landed"] is True


def test_landing_errors_are_recorded_not_raised(scen):
    links = [FakeLink(0)]
    links[0].refuse_land = True
    links[0].refuse_offboard_stop = True
    f = flight(scen, n=1, links=links, opts=FlightOptions(frame="offsets", offsets=[[0, 0]], land_timeout=0.2))
    info = f._land_all(set())["vehicle 0"]
    assert info["land_error"] == "land refused" and info["offboard_stop_error"] == "offboard stop failed"
    assert info["commanded"] is False and info["landed"] is False
    links = [FakeLink(0)]
    links[0].offboard_started = False
    f = flight(scen, n=1, links=links)
    f._land_all(set())
    assert links[0].offboard.stopped == 0  # offboard never started: nothing to stop


def test_a_further_signal_ends_the_landing_wait(scen):
    links = [FakeLink(0)]
    links[0].refuse_land = True  # it never lands
    f = flight(scen, n=1, links=links)
    f.stop.count = 2
    info = f._land_all(set(), signals=1)["vehicle 0"]
    assert info["wait_interrupted"] is True
    assert f.echoed == ["landing wait interrupted: every vehicle was commanded to land; PX4 finishes it"]


# --- small rules -------------------------------------------------------------------------------------------
def test_the_flown_speed_limit_is_the_smaller_one(scen):
    assert scen.get("robots.max_speed") == 1.5
    same = flown_scenario(scen, FlightOptions(max_speed=1.5))
    assert same is scen
    slower = flown_scenario(scen, FlightOptions(max_speed=1.0))
    assert slower.get("robots.max_speed") == 1.0
    assert flown_scenario(scen, FlightOptions(max_speed=3.0)).get("robots.max_speed") == 1.5


def test_a_timeout_is_asked_again_and_anything_else_raised_at_once():
    class Timeout(Exception):
        result = SimpleNamespace(name="TIMEOUT")

    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise Timeout()
        return "ok"

    assert retry_on_timeout(flaky) == "ok" and len(calls) == 3
    calls.clear()
    with pytest.raises(Timeout):
        retry_on_timeout(lambda: calls.append(1) or (_ for _ in ()).throw(Timeout()))
    assert len(calls) == 3
    calls.clear()
    with pytest.raises(Timeout):
        retry_on_timeout(lambda: calls.append(1) or (_ for _ in ()).throw(Timeout()), attempts=1)
    assert len(calls) == 1
    calls.clear()

    def refused():
        calls.append(1)
        raise RuntimeError("DENIED")

    with pytest.raises(RuntimeError):
        retry_on_timeout(refused)
    assert len(calls) == 1


def test_a_refused_rate_request_is_returned_not_raised():
    err = RuntimeError("unsupported")
    assert runtime._ask(lambda r: (_ for _ in ()).throw(err), 10.0) is err
    got = []
    assert runtime._ask(got.append, 12.5) is None and got == [12.5]


def test_json_safe_replaces_non_finite_numbers_and_names_them():
    reasons = {}
    value = {"a": np.float64(1.5), "b": [1.0, np.nan, {"c": np.inf}], "d": np.array([np.int64(3), 4]),
             "e": np.bool_(True), "f": (np.float32(-np.inf),), "g": "text", "null_reasons": {"kept": "as is"}}
    out = _json_safe(value, "", reasons)
    assert out == {"a": 1.5, "b": [1.0, None, {"c": None}], "d": [3, 4], "e": True, "f": [None], "g": "text",
                   "null_reasons": {"kept": "as is"}}
    assert reasons == {"b[1]": "nan (not a number JSON can hold)", "b[2].c": "inf (not a number JSON can hold)",
                       "f[0]": "-inf (not a number JSON can hold)"}
    assert type(out["e"]) is bool and type(out["d"][0]) is int and type(out["a"]) is float
    assert _json_safe(np.nan, "top", reasons) is None and reasons["top"].startswith("nan")


def test_metrics_refuse_nan_on_disk(tmp_path):
    write_metrics(tmp_path / "m.json", {"b": 1.0, "a": None})
    text = (tmp_path / "m.json").read_text()
    assert json.loads(text) == {"a": None, "b": 1.0} and text.index('"a"') < text.index('"b"') and text.endswith("\n")
    with pytest.raises(ValueError):
        write_metrics(tmp_path / "n.json", {"a": float("nan")})


def test_the_offsets_frame_maps_ned_to_world_with_each_vehicles_offset(scen):
    o = FlightOptions(frame="offsets", offsets=[[10.0, 0.0], [0.0, -5.0]], leader_offset=[1.0, 1.0])
    links = [FakeLink(0), FakeLink(1)]
    w = _World(o, links, FakeLink(None))
    s = Sample(t_ned=3.0, t_global=4.0, ned=(2.0, 3.0, -1.5), vel_ned=(0.5, -0.25, 0.1), rel_alt=np.nan)
    np.testing.assert_allclose(w.position(s, 0), [13.0, 2.0])
    np.testing.assert_allclose(w.position(s, 1), [3.0, -3.0])
    np.testing.assert_allclose(w.position(s, None), [4.0, 3.0])
    assert w.stamp(s) == 3.0
    np.testing.assert_allclose(_World.velocity(s), [-0.25, 0.5])
    assert _World.altitude(s) == 1.5  # no relative altitude: the NED height
    assert _World.altitude(Sample(rel_alt=2.25, ned=(0, 0, -1.0))) == 2.25
    from flight.frames import FrameError
    with pytest.raises(FrameError, match="leader_offset"):
        _World(FlightOptions(frame="offsets", offsets=[[0, 0], [0, 0]]), links, FakeLink(None))
    assert _World(FlightOptions(frame="offsets", offsets=[[0, 0], [0, 0]]), links, None).leader_offset is None


@pytest.mark.parametrize("urls, leader_url, message", [
    (["udpin://127.0.0.1:24001"] * 3, None, "3 --vehicle URL(s) for a scenario of 4 robots"),
    (["udpin://127.0.0.1:24001", "udpin://127.0.0.1:24002", "bogus", "udpin://127.0.0.1:99999"], None,
     "vehicle 2: 'bogus': not a MAVSDK connection URL"),
    (["udpin://127.0.0.1:2400%d" % k for k in range(4)], "tcp://nowhere", "leader: 'tcp://nowhere': expected"),
])
def test_bad_urls_are_refused_before_anything_connects(scen, urls, leader_url, message):
    res = runtime.fly(scen, urls, LeaderSpec("vehicle" if leader_url else "trajectory", path=scen.human_path, url=leader_url), echo=lambda s: None)
    assert res.exit_code == 2 and res.outcome["stop_reason"] == "bad_input" and res.outcome["completed"] is False
    assert message in res.outcome["message"]


# --- the stages' endings ---------------------------------------------------------------------------------------
class StageFlight:
    """`_Flight.run` with its stages replaced: connect (or fail), pre-flight checks (pass or fail),
    arm/take-off (or fail, or be interrupted), the formation (recorded)."""

    def __init__(self, scen, connect=None, preflight_ok=True, arm=None):
        from flight.failsafe import Check

        self.f = flight(scen)
        f = self.f
        f.landed_all = []
        self.formation_ran = False

        def _connect():
            if connect is not None:
                raise connect

        f._connect_and_check = _connect
        f._abort_all = lambda: f.landed_all.append("abort")
        f._world_positions = lambda: (np.zeros((4, 2)), np.zeros(4), np.zeros(4), [])
        f._plan = lambda x, pre: "PLAN"
        f._land_all = lambda lost, signals=None: f.landed_all.append(sorted(lost)) or {"vehicle 0": {"landed": True}}

        def _arm():
            if arm is not None:
                raise arm

        f._arm_takeoff_offboard = _arm

        def _formation(out_dir, pre, plan):
            self.formation_ran = True
            return "FLOWN"

        f._formation = _formation
        self.pre = PreflightReport([Check("a", True, ""), Check("b", preflight_ok, "b failed")])
        runtime_preflight = lambda *a, **k: self.pre  # noqa: E731
        self._patch = runtime_preflight

    def run(self, monkeypatch, dry_run=False, force=False):
        monkeypatch.setattr(runtime, "preflight_checks", self._patch)
        self.f.stack = SimpleNamespace(qp_filter=None)
        return self.f.run(None, dry_run, force)


def test_a_vehicle_failing_to_connect_exits_3_and_a_bad_frame_2(scen, monkeypatch):
    from flight.frames import FrameError
    from flight.vehicles import FlightError

    sf = StageFlight(scen, connect=FlightError(2, "udpin://x:1", "health", "not healthy"))
    res = sf.run(monkeypatch)
    assert res.exit_code == 3 and res.outcome == {"completed": False, "stop_reason": "setup",
                                                  "message": "vehicle 2 (udpin://x:1): health: not healthy"}
    assert sf.f.landed_all == ["abort"] and not sf.formation_ran
    sf = StageFlight(scen, connect=FrameError("flight.offsets: expected 4"))
    res = sf.run(monkeypatch)
    assert res.exit_code == 2 and res.outcome["message"] == "flight.offsets: expected 4"


def test_a_dry_run_arms_nothing_and_says_whether_the_checks_passed(scen, monkeypatch):
    sf = StageFlight(scen)
    res = sf.run(monkeypatch, dry_run=True)
    assert res.exit_code == 0 and res.outcome == {"completed": True, "stop_reason": "dry_run", "message": "nothing armed"}
    assert res.plan == "PLAN" and not sf.formation_ran and sf.f.landed_all == []
    sf = StageFlight(scen, preflight_ok=False)
    res = sf.run(monkeypatch, dry_run=True)
    assert res.exit_code == 4 and res.outcome["completed"] is False
    assert res.outcome["message"] == "nothing armed; pre-flight checks failed: b"


def test_failed_preflight_checks_refuse_to_fly_unless_forced(scen, monkeypatch):
    sf = StageFlight(scen, preflight_ok=False)
    res = sf.run(monkeypatch)
    assert res.exit_code == 4 and res.outcome == {"completed": False, "stop_reason": "preflight",
                                                  "message": "b (use --force to fly anyway)"}
    assert not sf.formation_ran
    sf = StageFlight(scen, preflight_ok=False)
    assert sf.run(monkeypatch, force=True) == "FLOWN" and sf.formation_ran
    sf = StageFlight(scen)
    assert sf.run(monkeypatch) == "FLOWN"
    assert sf.f.stop.raising is False  # from the formation on a signal sets a flag, it does not raise


def test_a_failed_take_off_lands_every_vehicle_and_exits_3(scen, monkeypatch):
    from flight.vehicles import FlightError

    sf = StageFlight(scen, arm=FlightError(1, "udpin://x:2", "arm", "not armed"))
    res = sf.run(monkeypatch)
    assert res.exit_code == 3 and res.outcome["stop_reason"] == "setup" and not sf.formation_ran
    assert res.outcome["message"] == "vehicle 1 (udpin://x:2): arm: not armed" and sf.f.landed_all == [[]]
    assert res.outcome["landing"] == {"vehicle 0": {"landed": True}}
    assert sf.f.echoed == ["PLAN", "error: vehicle 1 (udpin://x:2): arm: not armed; landing every vehicle"]


def test_a_signal_during_take_off_lands_every_vehicle_with_its_exit_code(scen, monkeypatch):
    from analysis.signals import StopFlag

    interrupt = KeyboardInterrupt()
    interrupt.signum = signal.SIGTERM
    sf = StageFlight(scen, arm=interrupt)
    sf.f.stop = StopFlag()
    res = sf.run(monkeypatch)
    assert res.exit_code == 143 and res.outcome["stop_reason"] == "interrupted" and sf.f.landed_all == [[]]
    assert res.outcome["message"] == "interrupted (SIGTERM) during arming/take-off"
    assert sf.f.stop.raising is False and sf.f.stop.requested == signal.SIGTERM
    sf = StageFlight(scen, arm=KeyboardInterrupt())  # Ctrl-C itself: SIGINT
    sf.f.stop = StopFlag()
    assert sf.run(monkeypatch).exit_code == 130


# --- a violation, a broken assumption, a bug in the loop ------------------------------------------------------------
class FakeViolation:
    def __init__(self, robots):
        self.robots = robots

    def describe(self):
        return f"robots {self.robots} closer than d_s"


@pytest.mark.parametrize("on_violation, land, hold_until", [("continue", None, None), ("hold", False, 3.0 + 2.0),
                                                            ("land", True, 3.0)])
def test_a_measured_violation_raises_the_failsafe_as_on_violation_says(scen, on_violation, land, hold_until):
    f = flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, on_violation=on_violation,
                                        failsafe_action="hold" if on_violation != "hold" else "land", hold_time=2.0))
    seen = []
    f.watch = SimpleNamespace(monitor=SimpleNamespace(
        observe=lambda t, x, xh, x_hat, hh: seen.append((t, x_hat, hh)) or [FakeViolation([2, 3])]))
    loop = _Loop()
    f._observe(loop, 3.0, np.zeros((4, 2)), np.zeros(2), None)
    assert seen == [(3.0, None, None)]
    assert f.echoed[0] == "SAFETY DISTANCE VIOLATED: robots [2, 3] closer than d_s"
    if on_violation == "continue":
        assert loop.failsafe is None and len(f.echoed) == 1
    else:
        assert loop.failsafe.reason == "violation" and loop.failsafe.vehicle == 2 and loop.hold_until == hold_until
    # a violation while a failsafe is already raised changes nothing
    loop = _Loop(failsafe=Failsafe("link_lost", 0, 1.0, "lost"), hold_until=9.0)
    f._observe(loop, 3.0, np.zeros((4, 2)), np.zeros(2), SimpleNamespace(x_hat=np.ones((4, 2)), human_hat=np.ones(2)))
    assert loop.failsafe.reason == "link_lost" and loop.hold_until == 9.0
    assert seen[-1][1].tolist() == np.ones((4, 2)).tolist()  # the estimates go to the monitor too


@pytest.mark.parametrize("on_violation", ["continue", "hold", "land"])
def test_a_broken_assumption_raises_the_failsafe_as_on_violation_says(scen, on_violation):
    class Episode:
        def describe(self):
            return "e_x exceeded"

    calls = []
    a = SimpleNamespace(rho_track=0.0, sample=lambda *args: calls.append("sample") or calls.append(args),
                        sample_nis=lambda t, nis: calls.append(("nis", nis)),
                        sample_human_set=lambda t, b: calls.append(("set", b)), take_fresh=lambda: [Episode()])
    stack = SimpleNamespace(params=None, e_x=0.1, e_v=0.2, own=SimpleNamespace(nis=np.array([1.0])),
                            human_set_bounds="bounds")
    f = flight(scen, stack=stack, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, on_violation=on_violation,
                                                     hold_time=2.0))
    f.watch = SimpleNamespace(assurance=a)
    rec = SimpleNamespace(extras={}, x_hat=np.zeros((4, 2)), human_hat=np.zeros(2), human_vel_hat=np.zeros(2))
    loop = _Loop()
    f._assure(loop, 4.0, np.zeros((4, 2)), np.zeros(2), np.zeros(2), rec, np.zeros((4, 2)))
    assert calls[0] == "sample" and calls[2][0] == "nis" and calls[3] == ("set", "bounds")
    assert calls[2][1].tolist() == [1.0]  # the own filter's normalised innovations
    assert f.echoed[0] == "GUARANTEE'S ASSUMPTION BROKEN: e_x exceeded"
    if on_violation == "continue":
        assert loop.failsafe is None
    else:
        assert loop.failsafe == Failsafe("assumption", None, 4.0, "e_x exceeded")
        assert loop.hold_until == (4.0 if on_violation == "land" else 6.0)


def test_a_bug_in_the_loop_closes_the_log_and_lands_every_vehicle(scen):
    f = flight(scen)
    closed, landed = [], []

    class Log:
        def close(self, outcome):
            closed.append(outcome)

    f.watch = SimpleNamespace(finish=lambda t: {"safe": True})
    f._land_all = lambda lost: landed.append(lost)
    loop = _Loop(k=12, t=0.6)
    f._emergency_landing(Log(), loop, ZeroDivisionError("oops"))
    assert closed == [{"completed": False, "stop_reason": "internal_error", "steps": 12,
                       "message": "ZeroDivisionError: oops", "safe": True}]
    assert landed == [set()]
    # a log that cannot be closed still lands them
    landed.clear()

    class BrokenLog:
        def close(self, outcome):
            raise OSError("disk full")

    with pytest.raises(OSError):
        f._emergency_landing(BrokenLog(), loop, ZeroDivisionError("oops"))
    assert landed == [set()]


def test_the_flights_duration_is_the_options_or_the_scenarios(scen):
    assert flight(scen)._duration() == 14.0
    assert flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, duration=3.5))._duration() == 3.5


def test_world_positions_and_the_leaders_truth(scen):
    links = [FakeLink(k, ned=(float(k), 2.0 * k, -1.5), stamp=10.0 + k) for k in range(4)]
    o = FlightOptions(frame="offsets", offsets=[[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [-1.0, -1.0]])
    f = flight(scen, opts=o, links=links)
    x, alt, stamps, samples = f._world_positions()
    np.testing.assert_allclose(x, [[1.0, 0.0], [2.0, 2.0], [4.0, 2.0], [5.0, 2.0]])  # (east, north) + offset
    np.testing.assert_allclose(alt, [1.5] * 4)
    np.testing.assert_allclose(stamps, [10.0, 11.0, 12.0, 13.0])
    assert len(samples) == 4
    xh, vh, stamp = f._leader_truth(0.0)
    assert stamp is None  # a path leader's state is exact at every t
    np.testing.assert_allclose(xh, scen.human_path.state(0.0)[0])
    leader = FakeLink(None, ned=(3.0, 4.0, -2.0))
    o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, leader_offset=[1.0, 1.0])
    f = flight(scen, opts=o, leader=leader)
    f.world = _World(o, f.links, leader)
    xh, vh, _ = f._leader_truth(5.0)
    np.testing.assert_allclose(xh, [5.0, 4.0])  # (east, north) + the leader's offset
    np.testing.assert_allclose(vh, [-0.2, 0.3])


def test_a_ticks_record_holds_each_robots_own_distances_and_ages(scen):
    """Three robots: each one's nearest robot, its distance to the human and to x0, its telemetry
    age and its command, as measured; without a control step the estimates are NaN."""
    stack = FakeStack(3)
    f = flight(scen, n=3, stack=stack)
    f.s = SimpleNamespace(offsets=np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0]]))
    f.x0 = np.array([0.0, 0.0])
    x = np.array([[0.0, 3.0], [4.0, 0.0], [0.0, -6.0]])
    xh = np.array([0.0, 0.0])
    samples = [f.links[k].sample() for k in range(3)]
    u = np.array([[0.1, 0.0], [0.0, 0.2], [0.3, 0.3]])
    r = f._record(2.0, PHASE_HOLD, x, x + 0.1, xh, np.zeros(2), None, u, np.array([1.0, 2.0, 3.0]),
                  np.array([9.5, 9.0, 8.0]), 10.0, np.array([0.01, np.nan, 0.03]), np.array([True, False, True]),
                  samples)
    np.testing.assert_allclose(r["min_dist_robot"], [5.0, 5.0, math.hypot(4, 6)])  # 3-4-5 between 0 and 1
    np.testing.assert_allclose(r["min_dist_human"], [3.0, 4.0, 6.0])
    np.testing.assert_allclose(r["max_radius"], [3.0, 4.0, 6.0])
    np.testing.assert_allclose(r["telemetry_age"], [0.5, 1.0, 2.0])
    np.testing.assert_allclose(r["goal_true"], [[0.0, 1.0], [1.0, 0.0], [0.0, -1.0]])
    assert r["phase"] == PHASE_HOLD and r["t"] == 2.0 and r["u_cmd"] is u
    np.testing.assert_array_equal(r["setpoint_sent"], [True, False, True])
    np.testing.assert_allclose(r["rho1"], [0.5] * 3)
    np.testing.assert_allclose(r["v_meas"], [[-0.2, 0.3]] * 3)
    assert np.isnan(r["x_hat"]).all() and np.isnan(r["V"]).all() and not r["saturated"].any()
    assert np.isnan(r["human_hat"]).all() and np.isnan(r["human_vel_hat"]).all() and np.isnan(r["u_law"]).all()
    assert r["x_hat"].shape == r["u_law"].shape == (3, 2) and r["V"].shape == (3,)  # the columns a step with one has
    assert r["saturated"].dtype == bool and r["command_replaced"].dtype == bool
    np.testing.assert_array_equal(r["flight_mode"], [int(FlightMode.OFFBOARD)] * 3)
    np.testing.assert_array_equal(r["command_replaced"], [False] * 3)
    rec = SimpleNamespace(x_hat=x + 0.2, human_hat=xh + 0.1, human_vel_hat=np.zeros(2),
                          record=lambda: {"u_law": u * 2, "V": np.ones(3), "saturated": np.array([True, False, False]),
                                          "u_cmd": "the stack's"})
    r = f._record(2.0, PHASE_FORMATION, x, x, xh, np.zeros(2), rec, u, np.ones(3), np.full(3, 10.0), 10.0,
                  np.zeros(3), np.ones(3, bool), samples)
    np.testing.assert_allclose(r["x_hat"], x + 0.2)
    np.testing.assert_allclose(r["human_hat"], xh + 0.1)
    assert r["u_cmd"] is u  # what was sent, not what the stack proposed
    np.testing.assert_allclose(r["u_law"], u * 2)


# --- pre-flight details ------------------------------------------------------------------------------------------
def test_retreat_directions_are_unit_vectors_at_any_distance_and_fallback_norm():
    """A robot 0.5 m from the human (closer than 1 m) and a fallback of norm 0.5: still the speed
    along unit directions."""
    x = np.array([[0.3, 0.4], [0.0, 0.0]])
    u, ret = retreat_command(x, np.zeros((2, 2)), 2.0, 1.5, np.array([[0.0, 0.0], [0.3, -0.4]]))
    assert ret.all()
    np.testing.assert_allclose(u, [[0.9, 1.2], [0.9, -1.2]])


def test_a_two_point_leader_path_is_checked_and_named():
    path = SimpleNamespace(times=[0.0, 2.0], points=np.array([[0.0, 0.0], [4.0, 0.0]]))
    c = leader_speed_check(path, 1.5)  # 2 m/s
    assert not c.ok and c.name == "leader path no faster than the speed limit (followers keep up, (6))"
    single = leader_speed_check(SimpleNamespace(times=[0.0], points=np.zeros((1, 2))), 0.1)
    assert single.name == "leader path no faster than the speed limit"


def _checks(scen, law, x_start, leader=None, qp=None):
    return {c.name: c for c in preflight_checks(scen, law, np.asarray(x_start, float), leader, qp).checks}


def test_the_robust_laws_preflight_checks_its_domain_with_the_human_estimate_error(scen):
    robust = _checks(scen, "robust", scen.initial_positions)
    honest = [n for n in robust if "for every admissible error" in n]
    assert len(honest) == 2 and any("e_x" in robust[n].detail for n in honest)
    assert "scenario: every goal estimate inside the law's connectivity disc ((2), (6) with x̂_h: ‖x_id − x0‖ + e_x" \
        in "\n".join(robust)
    nominal = _checks(scen, "nominal", scen.initial_positions)
    assert not any("for every admissible error" in n for n in nominal)
    # the vehicle's checks are the flown law's: the lag-aware Assumptions 3′–4′ only for the robust law
    assert any("Assumption 3′" in n for n in robust) and not any("Assumption 3′" in n for n in nominal)


def test_scenario_check_lines_carry_their_numbers_and_detail(scen):
    robust = _checks(scen, "robust", scen.initial_positions)
    c = robust["scenario: safety distance exceeds two footprints (Problem 1: d_s > 2 r_a)"]
    assert c.detail == "2.1 > 2"  # no detail: no dash
    c = robust["scenario: robots start inside W_c (Assumption 2)"]
    assert c.detail == "18.202 < 30 — robot 3"


def test_measured_checks_use_the_flown_laws_numbers_and_say_them(scen):
    start = scen.initial_positions.copy()
    for law in ("robust", "nominal"):
        p = scen.law_params(law)
        x0 = np.asarray(scen.get("workspace.x0"), float)
        near_edge = start.copy()
        near_edge[3] = x0 + [p.R - 0.15, 0.0]  # inside the law's disc, 0.15 m from its edge
        c = _checks(scen, law, near_edge)
        inside = c["measured: vehicles start inside the law's disc (Assumption 2, (2))"]
        assert inside.ok and inside.detail == (f"max ‖x_i − x0‖ = {p.R - 0.15:.3f} m (vehicle 3), "
                                               f"R used by the law = {p.R:.3f} m")
        sep = c["measured: start separation > d_s of the law (domain of (8))"]
        assert sep.detail.endswith(f"d_s used = {p.d_s:.3f} m")
        graph = c["measured: sensing graph connected (Assumption 2)"]
        assert graph.detail == f"edges ‖x_i − x_j‖ ≤ R_s = {p.R_s} m"
    assert scen.law_params("robust").R != scen.law_params("nominal").R


def test_one_vehicle_has_no_separation_to_fail_and_two_do(scen):
    one = scen.with_overrides({"robots.initial": [[-7.13, 7.89]], "robots.offsets": [[0.0, 8.0]]})
    c = _checks(one, "robust", one.initial_positions)
    sep = c["measured: start separation > d_s of the law (domain of (8))"]
    assert sep.ok and sep.detail.startswith("min ‖x_i − x_j‖ = inf m")
    two = scen.with_overrides({"robots.initial": [[-7.13, 7.89], [-2.11, -2.87]],
                               "robots.offsets": [[0.0, 8.0], [8.0, 0.0]]})
    close = np.array([[0.0, 5.0], [1.0, 5.0]])
    assert not _checks(two, "robust", close)["measured: start separation > d_s of the law (domain of (8))"].ok


def test_the_leader_checks_with_their_numbers(scen):
    p = scen.law_params("robust")
    x0 = np.asarray(scen.get("workspace.x0"), float)
    R0 = scen.get("workspace.R0")
    start = scen.initial_positions
    # asymmetric offsets: the goals x_h + d_i, not x_h − d_i
    asym = scen.with_overrides({"robots.offsets": [[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 8.0]]})
    # the leader so that the goal of robot 2 (offset (8, 0)) is 0.15 m inside the law's disc
    lead = x0 + [p.R - 0.15 - 8.0, 0.0]
    path = SimpleNamespace(times=np.array([0.0, 100.0]), points=np.array([[-10.0, 0.0], lead]))
    c = _checks(asym, "robust", start, path)
    goals = c["goals x_h + d_i along the leader path inside the law's disc ((2), (6))"]
    assert goals.ok and goals.detail == f"max ‖x_h + d_i − x0‖ = {p.R - 0.15:.3f} m, R used = {p.R:.3f} m"
    w = c["leader path inside W_c (Assumption 2)"]
    assert w.ok and w.detail == f"max ‖x_h − x0‖ = {p.R - 8.15:.3f} m, R0 = {R0} m"
    clear = c["measured: vehicles start clear of the leader (domain of (10))"]
    d0 = float(np.linalg.norm(start - [-10.0, 0.0], axis=1).min())
    assert clear.detail == f"min ‖x_i − x_h(0)‖ = {d0:.3f} m, d_s_h used = {p.d_s_h:.3f} m"
    # a leader faster than the flight's speed limit (1.5 m/s) fails the pre-flight
    fast = SimpleNamespace(times=np.array([0.0, 1.0]), points=np.array([[-10.0, 0.0], [-8.0, 0.0]]))
    assert not _checks(scen, "robust", start, fast)[
        "leader path no faster than the speed limit (followers keep up, (6))"].ok


def test_a_feasible_qp_passes_its_check(scen):
    class QP:
        def check_feasible(self, x, xh, vh):
            return SimpleNamespace(feasible=True)

    lead = SimpleNamespace(times=np.array([0.0, 100.0]), points=np.array([[-10.0, 0.0], [-9.0, 0.0]]))
    c = _checks(scen, "robust", scen.initial_positions, lead, QP())["robust QP feasible at the measured start"]
    assert c.ok is True


def test_runtime_assurance_gets_every_quantity_of_the_tick(scen, monkeypatch):
    """What `_assure` hands the assumption watch: the time, the measured positions, the leader's
    truth, the sent command, the law's estimates, the estimator's bounds and, with a tracking
    margin, the law's estimated depths from its predicted positions."""
    import analysis.monitor

    got = {}
    a = SimpleNamespace(rho_track=0.0, sample=lambda *args: got.setdefault("sample", args),
                        sample_nis=lambda t, nis: got.setdefault("nis", (t, nis)),
                        sample_human_set=lambda t, b: got.setdefault("set", (t, b)), take_fresh=lambda: [])
    stack = SimpleNamespace(params="P", e_x=0.1, e_v=0.2, own=SimpleNamespace(nis="NIS"), human_set_bounds="B")
    f = flight(scen, stack=stack)
    f.watch = SimpleNamespace(assurance=a)
    x, xh, vh, u = np.full((4, 2), 1.0), np.array([2.0, 3.0]), np.array([0.5, 0.0]), np.full((4, 2), 0.25)
    rec = SimpleNamespace(extras={"x_pred": "PRED"}, x_hat="XHAT", human_hat="HH", human_vel_hat="HV")
    depths = []
    monkeypatch.setattr(analysis.monitor, "estimate_depths", lambda xl, hh, p: depths.append((xl, hh, p)) or "DEPTH")
    f._assure(_Loop(), 4.5, x, xh, vh, rec, u)
    t, x_, xh_, u_, n1, n2, hh, hv, vh_, e_x, e_v, depth = got["sample"]
    assert t == 4.5 and x_ is x and xh_ is xh and u_ is u and (n1, n2) == (None, None)
    assert (hh, hv, vh_ is vh, e_x, e_v, depth) == ("HH", "HV", True, 0.1, 0.2, None)  # no ρ_track: no depths
    assert got["nis"] == (4.5, "NIS") and got["set"] == (4.5, "B") and depths == []
    got.clear()
    a.rho_track = 0.5
    f._assure(_Loop(), 5.0, x, xh, vh, rec, u)
    assert depths == [("PRED", "HH", "P")] and got["sample"][-1] == "DEPTH"
    rec.extras = {}
    f._assure(_Loop(), 5.5, x, xh, vh, rec, u)
    assert depths[-1] == ("XHAT", "HH", "P")  # without a prediction: the estimates
    f.stack = SimpleNamespace(params="P", e_x=0.1, e_v=0.2, own=SimpleNamespace(), human_set_bounds="B")
    got.clear()
    f._assure(_Loop(), 6.0, x, xh, vh, rec, u)
    assert got["nis"] == (6.0, None)  # an own filter without innovations


def test_the_emergency_landing_reports_the_watch_at_the_loops_time(scen):
    f = flight(scen)
    seen = []
    f.watch = SimpleNamespace(finish=lambda t: seen.append(t) or {})
    f._land_all = lambda lost: None
    f._emergency_landing(SimpleNamespace(close=lambda o: None), _Loop(k=3, t=7.25), RuntimeError("x"))
    assert seen == [7.25]


def test_a_connectivity_domain_error_is_measured_from_x0(scen):
    exc = BarrierDomainError(1, "connectivity (2)", 31.0, 30.0)
    f = flight(scen, n=3, stack=StepStack(3, error=exc))
    f.s = SimpleNamespace(offsets=np.zeros((3, 2)))
    f.x0 = np.array([1.0, 1.0])
    z_own = np.array([[0.0, 0.0], [4.0, 5.0], [0.0, 0.0]])
    msg = f._domain_message(exc, z_own, np.zeros((3, 2)))
    assert msg.endswith("the measured positions give 5, inside it")  # ‖(4, 5) − (1, 1)‖ = 5 < 30


def test_with_origin_makes_a_geodetic_origin_once():
    from flight.frames import GeodeticOrigin

    assert runtime.with_origin(FlightOptions(origin=None)).origin is None
    o = runtime.with_origin(FlightOptions(origin=[42.0, -83.0, 250.0]))
    assert isinstance(o.origin, GeodeticOrigin) and (o.origin.lat, o.origin.lon, o.origin.alt) == (42.0, -83.0, 250.0)
    same = o.origin
    assert runtime.with_origin(o).origin is same


def test_fly_builds_the_flight_and_runs_it_with_its_defaults(scen, monkeypatch):
    seen = {}

    class FakeFlight:
        def __init__(self, scenario, urls, leader, law, opts, stack, mavsdk, echo, seed, hook, stop, clock):
            seen.update(law=law, opts=opts, seed=seed, scenario=scenario)
            self.progress = None

        def run(self, out_dir, dry_run, force):
            seen.update(out_dir=out_dir, dry_run=dry_run, force=force, progress=self.progress)
            return "RAN"

    destroyed = []
    monkeypatch.setattr(runtime, "_Flight", FakeFlight)
    monkeypatch.setattr(runtime, "new_mavsdk", lambda: SimpleNamespace(destroy=lambda: destroyed.append(1)))
    monkeypatch.setattr(runtime, "ControlStack", lambda s, law, qp_filter=None: SimpleNamespace())
    urls = [f"udpin://127.0.0.1:{24000 + k}" for k in range(4)]
    assert runtime.fly(scen, urls, LeaderSpec("trajectory", path=scen.human_path), echo=lambda s: None) == "RAN"
    assert seen["dry_run"] is False and seen["force"] is False and seen["progress"] is False
    assert seen["out_dir"] is None and seen["law"] == "robust" and destroyed == [1]
    assert seen["opts"].rate == 20.0 and seen["opts"].max_speed == 1.5  # the scenario's [flight] table
    own = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, origin=[42.0, -83.0, 1.0], rate=5.0)
    runtime.fly(scen, urls, LeaderSpec("trajectory", path=scen.human_path), options=own, echo=lambda s: None)
    assert seen["opts"] is own and seen["opts"].rate == 5.0 and hasattr(seen["opts"].origin, "lat")


def test_metrics_json_is_indented_sorted_and_ends_with_a_newline(tmp_path):
    write_metrics(tmp_path / "m.json", {"b": {"c": 1}, "a": 2})
    assert (tmp_path / "m.json").read_text() == '{\n  "a": 2,\n  "b": {\n    "c": 1\n  }\n}\n'


def test_sanitize_an_integer_command_without_truncating_it():
    safe, replaced = sanitize_command([[3, 4], [1, 0]], 2.5)  # integers (a hand-written command)
    np.testing.assert_allclose(safe, [[1.5, 2.0], [1.0, 0.0]])
    assert safe.dtype == float and not replaced.any()


def test_the_robust_qp_laws_preflight_checks_its_domain_with_the_human_estimate_error_too(scen):
    checks = _checks(scen, "robust+qp", scen.initial_positions)
    assert len([n for n in checks if "for every admissible error" in n]) == 2


# --- arming, take-off and offboard ----------------------------------------------------------------------------------
class ArmingLink(FakeLink):
    """A vehicle that arms, climbs to what it is asked and enters offboard as soon as it is told to."""

    def __init__(self, index, refuse=None):
        super().__init__(index, armed=False, landed=LandedState.ON_GROUND, ned=(0.0, 0.0, 0.0))
        self.state.rel_alt = 0.0
        self.state.flight_mode = FlightMode.HOLD
        self.arm_requested = self.takeoff_requested = self.offboard_started = False
        self.asked = []
        self.refuse = refuse
        link = self

        class Action:
            def set_takeoff_altitude(self, h):
                link.asked.append(("altitude", h))
                link.altitude_asked = h

            def arm(self):
                link.asked.append("arm")
                if link.refuse == "arm":
                    raise RuntimeError("COMMAND_DENIED")
                link.state.armed = True

            def takeoff(self):
                link.asked.append("takeoff")
                link.state.rel_alt = link.altitude_asked

        class Offboard:
            def start(self):
                link.asked.append("offboard")
                if link.refuse == "offboard":
                    raise RuntimeError("NO_SETPOINT_SET")
                link.state.flight_mode = FlightMode.OFFBOARD

        self.action, self.offboard = Action(), Offboard()

    def error(self, stage, reason):
        from flight.vehicles import FlightError

        return FlightError(self.index, self.url, stage, reason)

    def send_velocity(self, north, east, down, yaw):
        self.asked.append(("setpoint", north, east, down, yaw))


def test_arming_takes_off_to_z_h_sets_a_setpoint_then_starts_offboard(scen):
    links = [ArmingLink(k) for k in range(4)]
    o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, altitude=2.5, yaw_deg=15.0)
    f = flight(scen, opts=o, links=links)
    f._arm_takeoff_offboard()
    for lk in links:
        assert lk.asked == [("altitude", 2.5), "arm", "takeoff", ("setpoint", 0.0, 0.0, 0.0, 15.0), "offboard"]
        assert lk.arm_requested and lk.takeoff_requested and lk.offboard_started


def test_a_refused_arm_or_offboard_names_the_vehicle(scen):
    from flight.vehicles import FlightError

    links = [ArmingLink(0), ArmingLink(1, refuse="arm")]
    f = flight(scen, n=2, links=links, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 2))
    with pytest.raises(FlightError, match="vehicle 1 .*arm rejected: COMMAND_DENIED"):
        f._arm_takeoff_offboard()
    assert links[1].arm_requested  # asked for (it may have reached the vehicle)
    links = [ArmingLink(0), ArmingLink(1, refuse="offboard")]
    f = flight(scen, n=2, links=links, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 2))
    with pytest.raises(FlightError, match="vehicle 1 .*offboard start rejected: NO_SETPOINT_SET"):
        f._arm_takeoff_offboard()
    assert links[0].offboard_started and not links[1].offboard_started  # vehicle 0's offboard must be stopped


def test_the_monitor_reads_the_measured_positions_and_the_estimates(scen):
    f = flight(scen)
    seen = {}
    f._observe = lambda loop, t, x, xh, rec: seen.setdefault("observe", (t, rec))
    f._assure = lambda loop, t, x, xh, vh, rec, u: seen.setdefault("assure", (t, vh))
    f.watch = SimpleNamespace(sample=lambda *a: seen.setdefault("sample", a))
    u = np.full((4, 2), 0.5)
    x = np.array([[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 0.0]]) + [1.0, 0.0]
    xh = np.zeros(2)
    f._monitor(_Loop(), 2.0, x, xh, None, u, np.array([0.1, 0.0]))
    t_end, t, u_, vh_hat, goal = seen["sample"]
    assert (t_end, t) == (2.0, 2.0) and u_ is u and not vh_hat.any()
    np.testing.assert_allclose(goal, [1.0] * 4)  # each robot's distance to its goal x_h + d_i
    assert "assure" not in seen  # no control step: no runtime assurance
    rec = SimpleNamespace(human_vel_hat=np.full((4, 2), 0.3))
    seen.clear()
    f._monitor(_Loop(), 2.5, x, xh, rec, u, np.array([0.1, 0.0]))
    assert seen["sample"][3] is rec.human_vel_hat and seen["assure"][0] == 2.5
    seen.clear()
    f._monitor(_Loop(failsafe=Failsafe("violation", 0, 1.0, "v")), 3.0, x, xh, rec, u, None)
    assert "assure" not in seen  # nothing more to assure in the failsafe phase


def test_the_log_is_in_memory_without_an_out_dir_and_chunked_on_disk(tmp_path):
    from analysis.log import LogWriter, MemoryLog

    assert isinstance(runtime._open_log(None, {"a": 1}), MemoryLog)
    log = runtime._open_log(tmp_path, {"a": 1})
    assert isinstance(log, LogWriter)
    log.close({"completed": True})
    assert (tmp_path / "log" / "meta.json").is_file()
