"""The runtime's stages that talk to vehicles, without vehicles: connecting and checking them
(the rates asked for, the health and telemetry waits, a system that spoke up late), the plan
printed before arming, the log's meta, the formation's set-up and ending, and `fly`'s own
refusals and defaults.

The flights (tests/flight/test_flights.py, test_setup_failures.py) show these stages end to
end on simulated MAVLink vehicles in seconds each; these tests pin each stage's decisions and
texts in milliseconds, on fake links (tests/flight/test_failsafe_decisions.py's), so that
`make mutation` can afford them.  Every wait here is on links that are ready, or refused on
their first look (a timeout of 0 s): nothing sleeps."""

from __future__ import annotations

import math
from dataclasses import fields
from types import SimpleNamespace

import numpy as np
import pytest
from mavsdk.plugins.telemetry import FlightMode, LandedState
from flight_helpers import HERE
from test_failsafe_decisions import FakeClock, FakeLink, FakeStop, flight

from analysis.flight_options import FlightOptions
from analysis.scenario import load_scenario
from flight import runtime
from flight.failsafe import Check, Failsafe, PreflightReport
from flight.frames import FrameError, GeodeticOrigin
from flight.leader import LeaderSpec
from flight.runtime import (_Loop, _World, frame_description, has_position, late_systems_refusal, request_rates,
                            telemetry_rate)
from flight.vehicles import FlightError, Sample

URLS4 = [f"udpin://127.0.0.1:{24000 + k}" for k in range(4)]


@pytest.fixture(scope="module")
def scen():
    return load_scenario(HERE / "formation4.toml")


# --- the rates asked for, and which telemetry counts as a position ----------------------------------------------------
def test_the_telemetry_rate_is_the_options_or_twice_the_control_rate_up_to_50_hz():
    assert telemetry_rate(FlightOptions(rate=20.0)) == 40.0
    assert telemetry_rate(FlightOptions(rate=10.0)) == 20.0
    assert telemetry_rate(FlightOptions(rate=30.0)) == 50.0  # 60 Hz would be asked: capped
    assert telemetry_rate(FlightOptions(rate=25.0)) == 50.0  # exactly the cap
    assert telemetry_rate(FlightOptions(rate=20.0, telemetry_rate=7.5)) == 7.5
    assert telemetry_rate(FlightOptions(rate=100.0, telemetry_rate=80.0)) == 80.0  # an explicit rate is not capped


class FakeTelemetry:
    """The rate requests and the home position of one vehicle's MAVSDK telemetry plugin."""

    def __init__(self, refuse=(), home=(42.5, -83.25, 250.5)):
        self.asked = []
        self.refuse = set(refuse)
        self._home = home

    def _request(self, stream, rate):
        self.asked.append((stream, rate))
        if stream in self.refuse:
            raise RuntimeError(f"{stream} unsupported")

    def set_rate_position(self, rate):
        self._request("position", rate)

    def set_rate_position_velocity_ned(self, rate):
        self._request("ned", rate)

    def set_rate_landed_state(self, rate):
        self._request("landed", rate)

    def home(self):
        lat, lon, alt = self._home
        return SimpleNamespace(latitude_deg=lat, longitude_deg=lon, absolute_altitude_m=alt)


def test_each_vehicle_is_asked_for_both_positions_at_the_rate_and_its_landed_state_at_5_hz():
    lk = SimpleNamespace(telemetry=FakeTelemetry())
    assert request_rates(lk, 40.0) == [None, None, None]
    assert lk.telemetry.asked == [("position", 40.0), ("ned", 40.0), ("landed", 5.0)]


def test_a_refused_rate_request_is_returned_in_its_place_and_the_others_still_asked():
    lk = SimpleNamespace(telemetry=FakeTelemetry(refuse={"ned"}))
    got = request_rates(lk, 12.0)
    assert got[0] is None and got[2] is None
    assert isinstance(got[1], RuntimeError) and str(got[1]) == "ned unsupported"
    assert [s for s, _ in lk.telemetry.asked] == ["position", "ned", "landed"]


def test_a_position_is_a_latitude_in_the_geodetic_frame_and_a_ned_north_in_the_offsets_frame():
    nothing = Sample()
    global_only = Sample(lat=42.0, lon=-83.0, abs_alt=250.0)
    local_only = Sample(ned=(1.0, 2.0, -3.0))
    assert has_position("geodetic", global_only) is True and has_position("geodetic", local_only) is False
    assert has_position("offsets", local_only) is True and has_position("offsets", global_only) is False
    assert has_position("geodetic", nothing) is False and has_position("offsets", nothing) is False
    assert has_position("offsets", Sample(ned=(0.0, np.nan, np.nan))) is True  # north is what is looked at


# --- a system that spoke up late -------------------------------------------------------------------------------------
def test_no_late_system_is_no_refusal():
    assert late_systems_refusal([], [FakeLink(0)]) is None


def test_a_late_system_is_refused_naming_every_url_and_every_vehicles_id():
    everyone = [FakeLink(0), FakeLink(1), FakeLink(None)]  # ids 1, 2 and the leader's 1
    everyone[2].system_id = 9
    err = late_systems_refusal([5, 7], everyone)
    assert isinstance(err, FlightError)
    assert (err.vehicle, err.stage) == (-1, "connect")
    assert err.url == "udpin://127.0.0.1:24000, udpin://127.0.0.1:24001, udpin://127.0.0.1:24099"
    assert err.reason == ("system id(s) 5, 7 also speak on these URLs besides the vehicles' "
                          "(vehicle 0: 1, vehicle 1: 2, leader: 9); refusing to fly")
    assert str(err).startswith("vehicles (udpin://127.0.0.1:24000, ")  # the whole team, not one vehicle


# --- the connect stage ------------------------------------------------------------------------------------------------
class ConnectLink(FakeLink):
    """A link as `connect` returns it: telemetry rates, health flags and a position sample."""

    def __init__(self, index, missing=(), ned=(0.0, 0.0, -0.0), lat=np.nan, refuse=()):
        super().__init__(index, ned=ned, armed=False, landed=LandedState.ON_GROUND)
        self.state.lat, self.state.lon, self.state.abs_alt = lat, -83.0, 250.0
        self.missing = list(missing)
        self.telemetry = FakeTelemetry(refuse=refuse)

    def health_missing(self):
        return list(self.missing)

    def error(self, stage, reason):
        return FlightError(self.index, self.url, stage, str(reason))


class FakeMavsdk:
    """The systems one MAVSDK instance has heard (their ids)."""

    def __init__(self, ids):
        self.ids = list(ids)

    def get_systems(self):
        return [SimpleNamespace(get_system_id=lambda i=i: i) for i in self.ids]


def connecting(scen, monkeypatch, links, leader=None, heard=None, leader_spec=None, **opts):
    """A `_Flight` whose `connect` returns `links` (and `leader`), recording what it was asked."""
    o = FlightOptions(**{"frame": "offsets", "offsets": [[0.0, 0.0]] * len(links), **opts})
    o.health_timeout = 0.0  # below the options' range: a wait refuses on its first look, it never sleeps
    f = flight(scen, n=len(links), opts=o, clock=FakeClock())
    f.links, f.leader, f.world = [], None, None
    if leader_spec is not None:
        f.leader_spec = leader_spec
    everyone = links + ([leader] if leader is not None else [])
    f.mavsdk = FakeMavsdk(heard if heard is not None else [lk.system_id for lk in everyone])
    asked = {}

    def fake_connect(mavsdk, urls, timeout, leader_url=None, expected=None, window=0.0, clock=None):
        asked.update(mavsdk=mavsdk, urls=urls, timeout=timeout, leader_url=leader_url, expected=expected,
                     window=window, clock=clock)
        return links, leader

    monkeypatch.setattr(runtime, "connect", fake_connect)
    return f, asked


def test_connecting_asks_for_each_url_its_expected_id_then_checks_and_maps_every_vehicle(scen, monkeypatch):
    links = [ConnectLink(k, ned=(1.0 * k, 2.0, -0.1)) for k in range(4)]
    f, asked = connecting(scen, monkeypatch, links, connect_timeout=7.5, discovery_window=0.75, rate=10.0)
    f._connect_and_check()
    assert asked["mavsdk"] is f.mavsdk and asked["urls"] == URLS4 and asked["timeout"] == 7.5
    assert asked["leader_url"] is None and asked["window"] == 0.75 and asked["clock"] is f.clock
    assert asked["expected"] == [1, 2, 3, 4, 5]  # PX4 SITL's k + 1, then the leader's N + 1
    assert f.links == links and f.leader is None
    for lk in links:
        assert lk.telemetry.asked == [("position", 20.0), ("ned", 20.0), ("landed", 5.0)]
    assert isinstance(f.world, _World) and f.world.mode == "offsets"
    x, _, _, _ = f._world_positions()
    np.testing.assert_allclose(x, [[2.0, 0.0], [2.0, 1.0], [2.0, 2.0], [2.0, 3.0]])  # (east, north)


def test_connecting_asks_for_the_configured_system_ids_and_the_leaders(scen, monkeypatch):
    links = [ConnectLink(k) for k in range(4)]
    leader = ConnectLink(None)
    leader.system_id = 42
    f, asked = connecting(scen, monkeypatch, links, leader=leader, system_ids=[11, 12, 13, 14], leader_system_id=42,
                          leader_offset=[0.0, 0.0],
                          leader_spec=LeaderSpec("vehicle", url="udpin://127.0.0.1:24099"))
    f._connect_and_check()
    assert asked["expected"] == [11, 12, 13, 14, 42] and asked["leader_url"] == "udpin://127.0.0.1:24099"
    assert f.leader is leader
    assert leader.telemetry.asked == [("position", 40.0), ("ned", 40.0), ("landed", 5.0)]  # the leader too


def test_a_refused_rate_request_does_not_stop_the_connection(scen, monkeypatch):
    links = [ConnectLink(k, refuse={"position", "ned", "landed"}) for k in range(4)]
    f, _ = connecting(scen, monkeypatch, links)
    f._connect_and_check()
    assert f.world is not None


def test_an_unhealthy_vehicle_is_refused_naming_its_missing_flags(scen, monkeypatch):
    links = [ConnectLink(0), ConnectLink(1, missing=["is_home_position_ok", "is_armable"]), ConnectLink(2),
             ConnectLink(3, missing=["is_armable"])]
    f, _ = connecting(scen, monkeypatch, links)
    with pytest.raises(FlightError) as err:
        f._connect_and_check()
    assert (err.value.vehicle, err.value.stage) == (1, "health")
    assert err.value.reason == "not healthy: is_home_position_ok, is_armable still false after 0 s (also vehicle 3)"
    assert f.world is None  # nothing mapped, nothing armed


def test_a_leader_vehicle_need_not_be_armable(scen, monkeypatch):
    links = [ConnectLink(k) for k in range(4)]
    leader = ConnectLink(None, missing=["is_armable", "is_home_position_ok"])
    f, _ = connecting(scen, monkeypatch, links, leader=leader, leader_offset=[0.0, 0.0],
                      leader_spec=LeaderSpec("vehicle", url="udpin://127.0.0.1:24099"))
    f._connect_and_check()
    assert f.leader is leader and f.world is not None


def test_a_vehicle_without_position_telemetry_in_the_frame_is_refused(scen, monkeypatch):
    # offsets: a NED position is needed; vehicle 2 has only a global one
    links = [ConnectLink(k) for k in range(4)]
    links[2].state.ned, links[2].state.lat = (np.nan, np.nan, np.nan), 42.0
    f, _ = connecting(scen, monkeypatch, links)
    with pytest.raises(FlightError) as err:
        f._connect_and_check()
    assert (err.value.vehicle, err.value.stage, err.value.reason) == (2, "telemetry", "no position telemetry after 0 s")


def test_in_the_geodetic_frame_a_global_position_is_needed_and_vehicle_0s_home_is_the_origin(scen, monkeypatch):
    links = [ConnectLink(k, lat=42.0) for k in range(4)]
    links[3].state.lat = np.nan  # only a NED position: not enough in the geodetic frame
    f, _ = connecting(scen, monkeypatch, links, frame="geodetic", offsets=None)
    with pytest.raises(FlightError, match="vehicle 3 .*telemetry: no position telemetry"):
        f._connect_and_check()
    links[3].state.lat = 42.0
    f._connect_and_check()
    assert f.world.mode == "geodetic"
    assert (f.o.origin.lat, f.o.origin.lon, f.o.origin.alt) == (42.5, -83.25, 250.5)  # vehicle 0's home


def test_a_leader_without_position_telemetry_is_refused(scen, monkeypatch):
    links = [ConnectLink(k) for k in range(4)]
    leader = ConnectLink(None, ned=(np.nan, np.nan, np.nan))
    f, _ = connecting(scen, monkeypatch, links, leader=leader, leader_offset=[0.0, 0.0],
                      leader_spec=LeaderSpec("vehicle", url="udpin://127.0.0.1:24099"))
    with pytest.raises(FlightError) as err:
        f._connect_and_check()
    assert err.value.vehicle is None and err.value.stage == "telemetry"


def test_a_system_heard_besides_the_vehicles_and_the_leader_is_refused(scen, monkeypatch):
    links = [ConnectLink(k) for k in range(4)]
    leader = ConnectLink(None)
    leader.system_id = 5
    spec = LeaderSpec("vehicle", url="udpin://127.0.0.1:24099")
    # the leader's own id is claimed: heard, but not refused
    f, _ = connecting(scen, monkeypatch, links, leader=leader, leader_offset=[0.0, 0.0], leader_spec=spec)
    f._connect_and_check()
    assert f.world is not None
    f, _ = connecting(scen, monkeypatch, links, leader=leader, heard=[1, 2, 3, 4, 5, 8, 6], leader_offset=[0.0, 0.0],
                      leader_spec=spec)
    with pytest.raises(FlightError) as err:
        f._connect_and_check()
    assert (err.value.vehicle, err.value.stage) == (-1, "connect")
    assert err.value.reason.startswith("system id(s) 6, 8 also speak on these URLs")
    assert "leader: 5" in err.value.reason and f.world is None


def test_a_bad_frame_is_found_after_the_checks_pass(scen, monkeypatch):
    links = [ConnectLink(k) for k in range(4)]
    f, _ = connecting(scen, monkeypatch, links)
    f.o.offsets = [[0.0, 0.0]] * 3  # one offset short
    with pytest.raises(FrameError, match="expected 4 finite"):
        f._connect_and_check()


# --- the plan ---------------------------------------------------------------------------------------------------------
def test_the_world_frame_line_gives_the_origin_to_a_centimetre_or_says_offsets():
    o = FlightOptions(origin=GeodeticOrigin(42.29361234, -83.7101, 270.456))
    assert frame_description(o) == "geodetic, origin lat 42.2936123 lon -83.7101000 alt 270.46"
    assert frame_description(FlightOptions(frame="offsets", offsets=[[0, 0]])) == "per-vehicle offsets"


def test_the_plan_names_every_setting_every_vehicle_and_ends_with_the_checks(scen, monkeypatch):
    import analysis.budget

    budget = []
    monkeypatch.setattr(analysis.budget, "preflight_budget_text",
                        lambda s, law: budget.append((s, law)) or "BUDGET LINES")
    o = FlightOptions(origin=GeodeticOrigin(42.0, -83.5, 270.0), rate=20.0, altitude=2.5, max_speed=2.0,
                      duration=12.5, failsafe_action="land", telemetry_timeout=0.75, hold_time=3.0)
    f = flight(scen, opts=o)
    f.leader_spec = SimpleNamespace(describe=lambda: "LEADER", path=None)
    pre = PreflightReport([Check("first", True, "1 < 2"), Check("second", False, "")])
    x = np.array([[1.0, 2.0], [-3.456, 4.0], [0.0, 0.0], [10.125, -7.5]])
    lines = f._plan(x, pre).split("\n")
    assert lines[:4] == [
        "formsafe fly: scenario flight-formation4, law robust, 4 vehicles, 20 Hz, z_h = 2.5 m, speed limit 1.5 m/s",
        "  leader: LEADER",
        "  world frame: geodetic, origin lat 42.0000000 lon -83.5000000 alt 270.00",
        "  duration: 12.5 s; failsafe: land (telemetry timeout 0.75 s, hold 3 s), then land"]
    assert lines[4:8] == [
        "  vehicle 0: udpin://127.0.0.1:24000 (system 1) at x = (1.00, 2.00) m, goal offset [0.0, 8.0]",
        "  vehicle 1: udpin://127.0.0.1:24001 (system 2) at x = (-3.46, 4.00) m, goal offset [0.0, -8.0]",
        "  vehicle 2: udpin://127.0.0.1:24002 (system 3) at x = (0.00, 0.00) m, goal offset [8.0, 0.0]",
        "  vehicle 3: udpin://127.0.0.1:24003 (system 4) at x = (10.12, -7.50) m, goal offset [-8.0, 0.0]"]
    assert lines[8:] == ["BUDGET LINES", "pre-flight checks:", pre.text().split("\n")[0], pre.text().split("\n")[1]]
    assert budget == [(f.s, "robust")]


def test_the_plan_says_offsets_and_the_scenarios_duration(scen, monkeypatch):
    import analysis.budget

    monkeypatch.setattr(analysis.budget, "preflight_budget_text", lambda s, law: "B")
    f = flight(scen, n=4)
    lines = f._plan(np.zeros((4, 2)), PreflightReport()).split("\n")
    assert lines[2] == "  world frame: per-vehicle offsets"
    assert lines[3].startswith("  duration: 14 s; failsafe: hold (telemetry timeout 0.5 s, hold 2 s)")


# --- the log's meta -----------------------------------------------------------------------------------------------------
def test_the_logs_meta_holds_the_scenario_the_law_the_vehicles_the_options_and_the_checks(scen):
    from analysis import __version__

    params = SimpleNamespace(R=29.0, d_s=2.5, d_s_h=3.5, R_z=12.0, R_s=15.0, delta=3.0)
    stack = SimpleNamespace(params=params, own_kind="kalman", human_kind="measurement")
    o = FlightOptions(origin=GeodeticOrigin(42.0, -83.5, 270.25), rate=10.0)
    f = flight(scen, opts=o, stack=stack)
    f.leader_spec = SimpleNamespace(describe=lambda: "LEADER")
    f.links[2].system_id = 33
    pre = PreflightReport([Check("a", True, "1 < 2"), Check("b", False, "")])
    meta = f._meta(pre)
    assert set(meta) == {"scenario", "scenario_source", "scenario_sha256", "scenario_data", "law", "seed",
                         "formsafe_version", "n_robots", "estimators", "params", "source", "vehicles",
                         "flight_mode_names", "leader", "flight_options", "preflight"}
    assert meta["scenario"] == "flight-formation4" and meta["scenario_source"] == scen.source
    assert meta["scenario_sha256"] == scen.digest() and meta["scenario_data"] is scen.data
    assert (meta["law"], meta["seed"], meta["formsafe_version"], meta["n_robots"]) == ("robust", 1, __version__, 4)
    assert meta["estimators"] == {"own": "kalman", "human": "measurement"}
    assert meta["params"] == {"R": 29.0, "d_s": 2.5, "d_s_h": 3.5, "R_z": 12.0, "R_s": 15.0, "delta": 3.0,
                              "rho1": scen.rho1}
    assert meta["source"] == "flight" and meta["leader"] == "LEADER"
    assert meta["vehicles"] == [{"url": "udpin://127.0.0.1:24000", "system_id": 1},
                                {"url": "udpin://127.0.0.1:24001", "system_id": 2},
                                {"url": "udpin://127.0.0.1:24002", "system_id": 33},
                                {"url": "udpin://127.0.0.1:24003", "system_id": 4}]
    names = meta["flight_mode_names"]
    assert names[int(FlightMode.OFFBOARD)] == "OFFBOARD" and names[int(FlightMode.HOLD)] == "HOLD"
    assert len(names) == len(FlightMode) and all(isinstance(k, int) for k in names)
    opts = meta["flight_options"]
    assert set(opts) == {fl.name for fl in fields(FlightOptions)}
    assert opts["origin"] == [42.0, -83.5, 270.25] and opts["rate"] == 10.0 and opts["frame"] == "geodetic"
    assert meta["preflight"] == [{"name": "a", "ok": True, "detail": "1 < 2"}, {"name": "b", "ok": False, "detail": ""}]


def test_the_meta_of_a_flight_without_an_origin_keeps_it_none(scen):
    stack = SimpleNamespace(params=SimpleNamespace(R=1, d_s=1, d_s_h=1, R_z=1, R_s=1, delta=1), own_kind="o",
                            human_kind="h")
    f = flight(scen, stack=stack)
    f.leader_spec = SimpleNamespace(describe=lambda: "L")
    meta = f._meta(PreflightReport())
    assert meta["flight_options"]["origin"] is None and meta["flight_options"]["frame"] == "offsets"
    assert meta["flight_options"]["offsets"] == [[0.0, 0.0]] * 4 and meta["preflight"] == []


# --- the formation's set-up and ending -----------------------------------------------------------------------------------
class RecordingLog:
    """A log that keeps a copy of each outcome it is closed with, and its events."""

    def __init__(self):
        self.closed, self.events = [], []

    def close(self, outcome):
        self.closed.append(dict(outcome))

    def event(self, record):
        self.events.append(record)

    def arrays(self):
        return {}


class FakeWatch:
    """`analysis.monitor.RunWatch`: what it was built and attached with, and its summary."""

    built = []

    def __init__(self, scenario, params, sink):
        FakeWatch.built.append(self)
        self.scenario, self.params, self.sink = scenario, params, sink
        self.attached, self.finished = None, []

    def attach(self, scenario, stack, flight=False):
        self.attached = (scenario, stack, flight)

    def finish(self, t):
        self.finished.append(t)
        return {"safe": True, "violations": 0}


def formation(scen, monkeypatch, loop_does, landing=None):
    """A `_Flight` whose formation loop is `loop_does(flight, log, loop)`, on a recording log and
    watch, wall times 1000 s, 1003 s, 1004.5 s, ... and a landing that records what it is told."""
    stack = SimpleNamespace(params="PARAMS")
    f = flight(scen, stack=stack)
    log = RecordingLog()
    opened = []
    monkeypatch.setattr(runtime, "_open_log", lambda out_dir, meta: opened.append((out_dir, meta)) or log)
    FakeWatch.built.clear()
    monkeypatch.setattr(runtime, "RunWatch", FakeWatch)
    walls = iter([1000.0, 1003.0, 1004.5, 1006.0, 1007.0])
    monkeypatch.setattr(runtime, "time", SimpleNamespace(time=lambda: next(walls)))
    f._meta = lambda pre: {"meta of": pre}
    f._run_loop = lambda log_, loop: loop_does(f, log_, loop)
    landed = []
    f._land_all = lambda lost, signals=None: landed.append((lost, signals, len(log.closed))) or (
        landing if landing is not None else {"vehicle 0": {"landed": True}})
    f.x_start = np.zeros((4, 2))
    return f, log, opened, landed


def test_the_formation_logs_what_flew_before_it_awaits_the_landing(scen, monkeypatch):
    def loop_does(f, log, loop):
        loop.k, loop.t, loop.stop_reason = 280, 14.0, "duration"
        f.stop.count = 1  # a signal during the formation (already met by the loop)

    f, log, opened, landed = formation(scen, monkeypatch, loop_does)
    pre = PreflightReport()
    res = f._formation(None, pre, "PLAN")
    assert opened == [(None, {"meta of": pre})]
    watch = FakeWatch.built[0]
    assert (watch.scenario, watch.params) == (f.s, "PARAMS") and watch.attached == (f.s, f.stack, True)
    assert watch.finished == [14.0]
    first = log.closed[0]  # on disk before the landing: what flew, the landing in progress
    assert first == {"completed": True, "stop_reason": "duration", "steps": 280, "landing": {}, "all_landed": True,
                     "safe": True, "violations": 0, "landing_state": "in progress", "wall_time_s": 3.0}
    assert landed == [(set(), 1, 1)]  # the log was closed once when the landing began
    final = log.closed[1]
    assert final == {"completed": True, "stop_reason": "duration", "steps": 280,
                     "landing": {"vehicle 0": {"landed": True}}, "all_landed": True, "safe": True, "violations": 0,
                     "wall_time_s": 4.5}
    assert res.exit_code == 0 and res.outcome == final and res.plan == "PLAN" and res.preflight is pre
    assert res.metrics is None and res.log_dir is None


@pytest.mark.parametrize("failsafe, lost", [(Failsafe("link_lost", 2, 3.0, "lost"), {2}),
                                            (Failsafe("telemetry_stale", 1, 3.0, "stale"), {1}),
                                            (Failsafe("left_workspace", 3, 3.0, "left"), set()),
                                            (Failsafe("violation", 0, 3.0, "close"), set())])
def test_only_a_vehicle_whose_link_failed_is_landed_as_lost(scen, monkeypatch, failsafe, lost):
    def loop_does(f, log, loop):
        loop.k, loop.t, loop.failsafe = 60, 3.0, failsafe

    f, log, _, landed = formation(scen, monkeypatch, loop_does, landing={"vehicle 0": {"landed": False}})
    res = f._formation(None, PreflightReport(), "PLAN")
    assert landed[0][0] == lost
    assert log.closed[0]["stop_reason"] == failsafe.reason and log.closed[0]["failsafe"] == failsafe.as_dict()
    assert res.exit_code == 5  # a failsafe (3), and a landing not confirmed


def test_a_signal_while_the_log_is_written_still_ends_the_landing_wait(scen, monkeypatch):
    """The landing wait counts the signals from before the log was closed: one that arrives
    while the log is written is already a further signal for it."""
    def loop_does(f, log, loop):
        loop.stop_reason = "interrupted"
        f.stop.count = 1

    f, log, _, landed = formation(scen, monkeypatch, loop_does)
    closing = log.close

    def close_and_signal(outcome):
        f.stop.count += 1
        closing(outcome)

    log.close = close_and_signal
    f._formation(None, PreflightReport(), "PLAN")
    assert landed[0][1] == 1


def test_a_bug_in_the_formation_loop_lands_every_vehicle_and_is_raised(scen, monkeypatch):
    def loop_does(f, log, loop):
        loop.k = 3
        raise ZeroDivisionError("bug")

    f, log, _, landed = formation(scen, monkeypatch, loop_does)
    seen = []
    f._emergency_landing = lambda log_, loop, exc: seen.append((log_, loop.k, exc))
    with pytest.raises(ZeroDivisionError):
        f._formation(None, PreflightReport(), "PLAN")
    assert seen[0][0] is log and seen[0][1] == 3 and str(seen[0][2]) == "bug"
    assert landed == []  # the emergency landing did it


def test_the_watchs_events_go_to_the_log_with_their_wall_time(scen, monkeypatch):
    def loop_does(f, log, loop):
        FakeWatch.built[0].sink({"kind": "violation", "t": 2.5})

    f, log, _, _ = formation(scen, monkeypatch, loop_does)
    f._formation(None, PreflightReport(), "PLAN")
    assert log.events == [{"kind": "violation", "t": 2.5, "wall_time": 1003.0}]


class ProgressBar:
    def __init__(self):
        self.closed = 0

    def close(self):
        self.closed += 1


@pytest.mark.parametrize("fails", [False, True])
def test_the_formation_runs_under_a_progress_bar_that_is_always_closed(scen, monkeypatch, fails):
    asked, bar = [], ProgressBar()
    monkeypatch.setattr(runtime, "progress_bar", lambda *a, **k: asked.append((a, k)) or bar)
    f = flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, duration=12.34))
    f.progress = True
    ran = []

    def loop_ticks(log, loop, bar_):
        ran.append((log, loop, bar_))
        if fails:
            raise RuntimeError("stopped")

    f._loop_ticks = loop_ticks
    loop = _Loop()
    if fails:
        with pytest.raises(RuntimeError):
            f._run_loop("LOG", loop)
    else:
        f._run_loop("LOG", loop)
    assert asked == [((True, 12.3, "formation", "s"), {"bar_format": "{desc}: {n:.1f}/{total} s |{bar}| {elapsed}"})]
    assert ran == [("LOG", loop, bar)] and bar.closed == 1


def test_without_progress_the_formation_has_no_bar(scen, monkeypatch):
    asked = []
    monkeypatch.setattr(runtime, "progress_bar", lambda enabled, *a, **k: asked.append(enabled) and None)
    f = flight(scen)  # `fly` sets progress; a flight without it shows none
    ran = []
    f._loop_ticks = lambda log, loop, bar: ran.append(bar)
    f._run_loop("LOG", _Loop())
    assert asked == [False] and ran == [None]


class LockstepRecorder(FakeClock):
    def __init__(self):
        super().__init__()
        self.calls = []

    def start_lockstep(self):
        self.calls.append("start")

    def stop_lockstep(self):
        self.calls.append("stop")


@pytest.mark.parametrize("fails", [False, True])
def test_the_ticks_run_at_the_control_period_inside_the_clocks_lockstep(scen, fails):
    clock = LockstepRecorder()
    f = flight(scen, clock=clock, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, rate=8.0, duration=5.0))
    ran = []

    def ticks(log, loop, bar, clock_, period, duration):
        ran.append((log, loop, bar, clock_, period, duration, list(clock.calls)))
        if fails:
            raise RuntimeError("stopped")

    f._ticks = ticks
    loop = _Loop()
    if fails:
        with pytest.raises(RuntimeError):
            f._loop_ticks("LOG", loop, "BAR")
    else:
        f._loop_ticks("LOG", loop, "BAR")
    assert ran == [("LOG", loop, "BAR", clock, 0.125, 5.0, ["start"])]
    assert clock.calls == ["start", "stop"]  # stopped on every path: simulated vehicles move on


# --- the flight's own settings ----------------------------------------------------------------------------------------
def new_flight(scen, opts=None, seed=None):
    return runtime._Flight(scen, URLS4, LeaderSpec("trajectory", path=getattr(scen, "human_path", None)), "robust",
                           opts or FlightOptions(), SimpleNamespace(), None, print, seed, None, FakeStop(), FakeClock())


def test_a_flight_starts_with_no_vehicles_the_scenarios_seed_and_the_smaller_speed_limit(scen):
    f = new_flight(scen)
    assert f.links == [] and f.leader is None and f.urls == URLS4
    assert f.seed == 7  # the scenario's
    assert f.max_speed == 1.5  # the scenario's 1.5 m/s below the options' 2 m/s
    np.testing.assert_allclose(f.x0, [0.1, 0.1])
    assert new_flight(scen, FlightOptions(max_speed=1.0)).max_speed == 1.0
    # a scenario without a speed limit of its own: the options'
    unlimited = SimpleNamespace(get={"seed": 5, "robots.max_speed": None, "workspace.x0": [1.0, 2.0]}.get)
    f = new_flight(unlimited, FlightOptions(max_speed=1.75))
    assert f.max_speed == 1.75 and f.seed == 5


def test_a_given_seed_wins_and_seeds_the_measurement_noise(scen):
    a, b, c = new_flight(scen, seed=3), new_flight(scen, seed=np.int64(3)), new_flight(scen, seed=4)
    assert a.seed == 3 and type(b.seed) is int
    first = a.rng.normal(size=4)
    np.testing.assert_array_equal(first, b.rng.normal(size=4))
    assert not np.array_equal(first, c.rng.normal(size=4))
    d, e = new_flight(scen), new_flight(scen, seed=7)  # no seed: the scenario's 7
    np.testing.assert_array_equal(d.rng.normal(size=4), e.rng.normal(size=4))


# --- fly: its refusals before anything connects, and what it hands the flight ------------------------------------------
class Spy:
    """`fly`'s collaborators: the MAVSDK instance, the control stack and the flight, recorded."""

    def __init__(self, monkeypatch, run=None):
        self.made, self.destroyed, self.stacks, self.flights = 0, 0, [], []
        spy = self

        def new_mavsdk():
            spy.made += 1
            return SimpleNamespace(destroy=lambda: setattr(spy, "destroyed", spy.destroyed + 1))

        def control_stack(scenario, law, qp_filter=None):
            if law == "no-such-law":
                raise ValueError("unknown law 'no-such-law'")
            spy.stacks.append((scenario, law, qp_filter))
            return SimpleNamespace(name="STACK")

        class Flight:
            def __init__(self, *args):
                (self.scenario, self.urls, self.leader, self.law, self.opts, self.stack, self.mavsdk, self.echo,
                 self.seed, self.hook, self.stop, self.clock) = args
                self.raising_at_start = self.stop.raising
                spy.flights.append(self)

            def run(self, out_dir, dry_run, force):
                self.ran = (out_dir, dry_run, force, self.progress)
                if run is not None:
                    return run(self)
                return "RESULT"

        monkeypatch.setattr(runtime, "new_mavsdk", new_mavsdk)
        monkeypatch.setattr(runtime, "ControlStack", control_stack)
        monkeypatch.setattr(runtime, "_Flight", Flight)


def trajectory(scen):
    return LeaderSpec("trajectory", path=scen.human_path)


def test_fly_hands_the_flight_everything_it_was_given(scen, monkeypatch):
    spy = Spy(monkeypatch)
    echo, hook, qp, clock = (lambda s: None), (lambda *a: a), object(), FakeClock()
    opts = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, max_speed=1.0)
    res = runtime.fly(scen, URLS4, trajectory(scen), law="nominal", options=opts, out_dir="OUT", dry_run=True,
                      force=True, seed=11, measurement_hook=hook, qp_filter=qp, echo=echo, progress="lines",
                      clock=clock)
    assert res == "RESULT" and spy.made == 1 and spy.destroyed == 1
    fl = spy.flights[0]
    assert fl.urls == URLS4 and fl.law == "nominal" and fl.opts is opts and fl.stack.name == "STACK"
    assert fl.echo is echo and fl.seed == 11 and fl.hook is hook and fl.clock is clock
    assert fl.ran == ("OUT", True, True, "lines")
    assert fl.raising_at_start is True  # until the formation a signal ends a setup stage at once
    flown, law, qp_seen = spy.stacks[0]
    assert law == "nominal" and qp_seen is qp
    assert flown.get("robots.max_speed") == 1.0 and fl.scenario is flown  # the flight's own speed limit


def test_fly_defaults_to_the_scenarios_law_and_the_default_clock(scen, monkeypatch):
    spy = Spy(monkeypatch)
    sentinel = FakeClock()
    monkeypatch.setattr(runtime, "default_clock", lambda: sentinel)
    runtime.fly(scen, URLS4, trajectory(scen), echo=lambda s: None)
    fl = spy.flights[0]
    assert fl.law == "robust" and spy.stacks[0][1] == "robust" and spy.stacks[0][2] is None
    assert fl.clock is sentinel and fl.seed is None and fl.hook is None
    assert fl.ran == (None, False, False, False)


def test_the_mavsdk_instance_is_destroyed_when_the_flight_raises(scen, monkeypatch):
    def run(fl):
        raise RuntimeError("bug")

    spy = Spy(monkeypatch, run=run)
    with pytest.raises(RuntimeError, match="bug"):
        runtime.fly(scen, URLS4, trajectory(scen), echo=lambda s: None)
    assert spy.destroyed == 1


@pytest.mark.parametrize("kwargs, message", [
    ({"law": "no-such-law"}, "unknown law 'no-such-law'"),
    ({"options": FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, system_ids=[1, 2])},
     "flight.system_ids = [1, 2]: expected 4 ids, one per vehicle"),
])
def test_bad_input_is_refused_before_anything_connects(scen, monkeypatch, kwargs, message):
    spy = Spy(monkeypatch)
    res = runtime.fly(scen, URLS4, trajectory(scen), echo=lambda s: None, **kwargs)
    assert res.exit_code == 2 and res.outcome == {"completed": False, "stop_reason": "bad_input", "message": message}
    assert spy.made == 0 and spy.flights == []


# --- the stages in order: what each hands the next --------------------------------------------------------------------
class Stages:
    """`_Flight.run` with its stages replaced by recorders: the measured start, the pre-flight
    checks (given), the plan, arming (or its failure) and the formation."""

    def __init__(self, scen, monkeypatch, failures=(), arm=None):
        self.f = f = flight(scen)
        self.x = np.arange(8.0).reshape(4, 2)
        self.pre = PreflightReport([Check("ok", True, "")] + [Check(n, False, "") for n in failures])
        self.got = {}
        f.stack = SimpleNamespace(qp_filter="QP")
        f.leader_spec = SimpleNamespace(path="PATH", describe=lambda: "L")
        f._connect_and_check = lambda: None
        f._world_positions = lambda: (self.x, "ALT", "STAMPS", "SAMPLES")

        def preflight(s, law, x_start, path, qp):
            self.got["preflight"] = (s, law, x_start, path, qp)
            return self.pre

        monkeypatch.setattr(runtime, "preflight_checks", preflight)
        f._plan = lambda x_start, pre: self.got.setdefault("plan", (x_start, pre)) and "THE PLAN"
        f.echoed = []
        f.echo = f.echoed.append
        f._land_all = lambda lost, signals=None: {"vehicle 0": {"landed": True}}

        def arming():
            if arm is not None:
                raise arm

        f._arm_takeoff_offboard = arming
        f._formation = lambda out_dir, pre, plan: ("FORMATION", out_dir, pre, plan)


def test_the_measured_start_goes_to_the_checks_and_the_plan_and_the_plan_is_echoed(scen, monkeypatch):
    st = Stages(scen, monkeypatch)
    res = st.f.run("OUT", False, False)
    assert res == ("FORMATION", "OUT", st.pre, "THE PLAN")
    s, law, x_start, path, qp = st.got["preflight"]
    assert s is st.f.s and law == "robust" and x_start is st.x and path == "PATH" and qp == "QP"
    assert st.got["plan"] == (st.x, st.pre) and st.f.echoed == ["THE PLAN"]
    assert st.f.x_start is st.x


def test_a_dry_run_returns_the_checks_the_plan_and_the_measured_start(scen, monkeypatch):
    st = Stages(scen, monkeypatch, failures=["b", "c"])
    res = st.f.run(None, True, False)
    assert res.exit_code == 4 and res.preflight is st.pre and res.plan == "THE PLAN" and res.x_start is st.x
    assert res.outcome["message"] == "nothing armed; pre-flight checks failed: b; c"
    res = Stages(scen, monkeypatch).f.run(None, True, False)
    assert res.exit_code == 0 and res.outcome["completed"] is True


def test_a_refused_flight_returns_every_failed_check_the_plan_and_the_start(scen, monkeypatch):
    st = Stages(scen, monkeypatch, failures=["b", "c"])
    res = st.f.run(None, False, False)
    assert res.exit_code == 4 and res.outcome["message"] == "b; c (use --force to fly anyway)"
    assert res.preflight is st.pre and res.plan == "THE PLAN" and res.x_start is st.x


def test_a_failed_arming_returns_its_message_the_landing_the_checks_and_the_plan(scen, monkeypatch):
    st = Stages(scen, monkeypatch, arm=FlightError(1, "udpin://x:2", "arm", "not armed"))
    res = st.f.run(None, False, False)
    assert res.exit_code == 3 and res.preflight is st.pre and res.plan == "THE PLAN"
    assert res.outcome == {"completed": False, "stop_reason": "setup",
                           "message": "vehicle 1 (udpin://x:2): arm: not armed",
                           "landing": {"vehicle 0": {"landed": True}}}


def test_an_interrupted_arming_returns_its_landing_the_checks_and_the_plan(scen, monkeypatch):
    from analysis.signals import StopFlag

    st = Stages(scen, monkeypatch, arm=KeyboardInterrupt())
    st.f.stop = StopFlag()
    res = st.f.run(None, False, False)
    assert res.exit_code == 130 and res.preflight is st.pre and res.plan == "THE PLAN"
    assert res.outcome == {"completed": False, "stop_reason": "interrupted",
                           "message": "interrupted (Ctrl-C) during arming/take-off",
                           "landing": {"vehicle 0": {"landed": True}}}
    assert st.f.echoed[-1] == "interrupted (Ctrl-C) before the formation: landing every vehicle"


# --- one tick: what each part of it is given ------------------------------------------------------------------------
class Bar:
    def __init__(self):
        self.n, self.seen = 0.0, []

    def update(self, delta):
        self.n += delta
        self.seen.append(self.n)


def test_each_tick_hands_its_measurements_to_the_checks_and_the_step(scen):
    clock = FakeClock(t=50.0)
    o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, rate=20.0, duration=0.3, hold_time=0.2)
    f = flight(scen, opts=o, clock=clock)
    x, alt, stamps, samples = np.ones((4, 2)), np.full(4, 2.0), np.full(4, 49.9), ["S"] * 4
    f._world_positions = lambda: (x, alt, stamps, samples)
    checked, steps = [], []

    def check_links(now, stamps_, t):
        checked.append(("links", now, stamps_, t))
        return Failsafe("link_lost", 1, t, "lost") if t >= 0.2 - 1e-9 else None

    f._check_links = check_links
    f._check_workspace = lambda x_, t: checked.append(("workspace", x_, t)) and None
    f._step = lambda *args: steps.append(args) or setattr(args[1], "retreating", False)  # nobody backs away
    bar, loop = Bar(), _Loop()
    f._ticks("LOG", loop, bar, clock, 0.05, 0.3)
    assert checked[0] == ("links", 50.0, stamps, 0.0) and checked[1] == ("workspace", x, 0.0)
    assert checked[2][0] == "links" and checked[2][1] == pytest.approx(50.05) and checked[2][2] is stamps
    log, loop_, t, now, period, x_, alt_, stamps_, samples_ = steps[1]
    assert (log, loop_, period, x_, alt_, stamps_, samples_) == ("LOG", loop, 0.05, x, alt, stamps, samples)
    assert t == pytest.approx(0.05) and now == pytest.approx(50.05)
    # the bar in tenths of a second, at most the formation's duration while the failsafe phase goes on
    assert steps[-1][2] > 0.3 + 1e-6  # the failsafe phase outlives the duration
    assert all(abs(10 * n - round(10 * n)) < 1e-9 for n in bar.seen) and bar.seen[2] == pytest.approx(0.1)
    assert bar.n == pytest.approx(0.3) and bar.seen == sorted(bar.seen)


class TickStack:
    """A control stack that records what it is given and proposes a fixed command."""

    def __init__(self, n, fail=False):
        self.params = SimpleNamespace(d_s_h=1.0)
        self.rho1, self.own, self.fail, self.got = 0.5, SimpleNamespace(cov=np.zeros((n, 2, 2))), fail, []
        self.qp_filter = None

    def advance(self, u, h):
        self.got.append(("advance", h))

    def reset(self, z_own, z_hp, z_hv):
        self.got.append(("reset", z_own, z_hp, z_hv))

    def measure(self, z_own, z_hp, z_hv, dt):
        self.got.append(("measure", z_own, z_hp, z_hv))

    def command(self):
        if self.fail:
            raise RuntimeError("boom")
        n = len(self.own.cov)
        return SimpleNamespace(u_cmd=np.full((n, 2), 0.1), extras={}, x_hat=np.zeros((n, 2)), human_hat=np.zeros(2),
                               human_vel_hat=np.zeros(2), record=lambda: {"u_law": np.zeros((n, 2)), "V": np.zeros(n),
                                                                          "saturated": np.zeros(n, bool)})


class RowLog:
    def __init__(self):
        self.rows = []

    def append(self, r):
        self.rows.append(r)


def stepping(scen, fail=False):
    stack = TickStack(4, fail=fail)
    f = flight(scen, stack=stack)
    hooked, monitored = [], []
    z_hv_hooked = np.full((4, 2), 0.25)

    def hook(t, z_own, z_hp, z_hv):
        hooked.append((t, z_own.copy(), z_hp.shape, z_hv.shape))
        return z_own + 1.0, z_hp, z_hv_hooked

    f.hook = hook
    f._leader_truth = lambda t: (np.array([-10.0, 0.0]), np.array([0.5, 0.0]), None)
    f._monitor = lambda *args: monitored.append(args)
    return f, stack, hooked, monitored, z_hv_hooked


def test_a_step_hands_the_hooks_measurements_to_the_stack_and_the_true_positions_to_the_monitor(scen):
    f, stack, hooked, monitored, z_hv = stepping(scen)
    x = np.array([[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 0.0]])
    loop = _Loop()
    f._step(RowLog(), loop, 0.5, 100.5, 0.05, x, np.full(4, 2.0), np.full(4, 100.4),
            [lk.sample() for lk in f.links])
    t, z_own, hp_shape, hv_shape = hooked[0]
    assert t == 0.5 and np.array_equal(z_own, x) and hp_shape == (4, 2) and hv_shape == (4, 2)
    _, own_seen, _, hv_seen = stack.got[0]
    np.testing.assert_array_equal(own_seen, x + 1.0)
    assert hv_seen is z_hv  # the hook's human velocity measurements, not the drawn ones
    assert loop.initialised is True and loop.failsafe is None
    loop_, t_, x_, xh, rec, u, vh = monitored[0]
    assert loop_ is loop and t_ == 0.5 and x_ is x and rec is not None
    np.testing.assert_array_equal(xh, [-10.0, 0.0])
    np.testing.assert_array_equal(vh, [0.5, 0.0])


def test_a_position_sample_read_before_is_a_dropped_sample_for_the_filter_not_a_new_measurement(scen):
    """A vehicle whose telemetry did not move on since the last tick (its stream slower than the
    control rate, its process or link stalled) gives the own filter a NaN row (a dropped sample
    it predicts through), not its old position again: fed twice, one sample would make the
    filter over-confident and fail the flight's consistency check."""
    f, stack, hooked, _, _ = stepping(scen)
    x = np.array([[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 0.0]])
    loop, samples = _Loop(), [lk.sample() for lk in f.links]
    f._step(RowLog(), loop, 0.5, 100.5, 0.05, x, np.full(4, 2.0), np.array([100.4, 100.4, 100.4, 100.4]), samples)
    log = RowLog()
    f._step(log, loop, 0.55, 100.55, 0.05, x, np.full(4, 2.0), np.array([100.53, 100.4, 100.52, 100.4]), samples)
    kind, own_seen, _, _ = stack.got[-1]
    assert kind == "measure"
    np.testing.assert_array_equal(own_seen[[0, 2]], x[[0, 2]] + 1.0)  # the hook's, as before
    assert np.isnan(own_seen[[1, 3]]).all()
    np.testing.assert_array_equal(log.rows[0]["x_meas"], x + 1.0)  # the log keeps what was read
    f._step(RowLog(), loop, 0.6, 100.6, 0.05, x, np.full(4, 2.0), np.array([100.58, 100.57, 100.52, 100.4]), samples)
    own_seen = stack.got[-1][1]
    assert np.isfinite(own_seen[[0, 1]]).all() and np.isnan(own_seen[[2, 3]]).all()


def test_a_leader_sample_read_before_is_a_dropped_sample_of_the_human_for_every_robot(scen):
    """A leader vehicle whose telemetry did not move on since the last tick gives every robot a
    NaN measurement of the human (a dropped sample its estimator runs through), not the old
    position with fresh noise again; the monitor still gets the leader's last known state."""
    f, stack, _, monitored, _ = stepping(scen)
    f.hook = None
    readings = iter([(np.array([-10.0, 0.0]), np.array([0.5, 0.0]), 7.0),
                     (np.array([-10.0, 0.0]), np.array([0.5, 0.0]), 7.0),
                     (np.array([-9.9, 0.0]), np.array([0.5, 0.0]), 7.2)])
    f._leader_truth = lambda t: next(readings)
    x = np.array([[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 0.0]])
    loop, samples = _Loop(), [lk.sample() for lk in f.links]
    for k in range(3):
        f._step(RowLog(), loop, 0.5 + 0.05 * k, 100.5 + 0.05 * k, 0.05, x, np.full(4, 2.0),
                np.full(4, 100.4 + 0.05 * k), samples)
    first, second, third = [g for g in stack.got if g[0] in ("reset", "measure")]
    assert first[0] == "reset" and np.isfinite(first[2]).all() and np.isfinite(first[3]).all()  # a new sample
    assert np.isnan(second[2]).all() and np.isnan(second[3]).all()  # read again: dropped for every robot
    assert np.isfinite(third[2]).all() and np.isfinite(third[3]).all()  # a new sample
    np.testing.assert_allclose(third[2], np.broadcast_to([-9.9, 0.0], (4, 2)), atol=scen.get("noise.delta_p") + 1e-12)
    assert [m[3].tolist() for m in monitored] == [[-10.0, 0.0], [-10.0, 0.0], [-9.9, 0.0]]


def test_a_failed_control_step_raises_its_failsafe_and_leaves_the_filter_uninitialised(scen):
    f, stack, _, monitored, _ = stepping(scen, fail=True)
    loop = _Loop()
    f._step(RowLog(), loop, 0.5, 100.5, 0.05, np.zeros((4, 2)), np.full(4, 2.0), np.full(4, 100.4),
            [lk.sample() for lk in f.links])
    assert loop.initialised is False  # the next step resets the estimators again
    assert loop.failsafe == Failsafe("control_error", None, 0.5, "control step failed: RuntimeError: boom")


# --- the runtime monitor: what it reads ---------------------------------------------------------------------------------
class MonitorWatch:
    def __init__(self, found=()):
        self.observed, self.sampled = [], []
        self.found = list(found)
        watch = self
        self.monitor = SimpleNamespace(observe=lambda *a: watch.observed.append(a) or watch.found)

    def sample(self, *a):
        self.sampled.append(a)


def test_the_monitor_observes_the_measured_positions_and_the_estimates_then_assures(scen):
    f = flight(scen)
    f.watch = MonitorWatch()
    assured = []
    f._assure = lambda *a: assured.append(a)
    x, xh, vh = np.full((4, 2), 2.0), np.array([1.0, -1.0]), np.array([0.5, 0.0])
    u = np.full((4, 2), 0.3)
    rec = SimpleNamespace(x_hat=np.full((4, 2), 2.1), human_hat=np.array([1.1, -0.9]),
                          human_vel_hat=np.full((4, 2), 0.4))
    loop = _Loop()
    f._monitor(loop, 3.0, x, xh, rec, u, vh)
    t, x_, xh_, x_hat, human_hat = f.watch.observed[0]
    assert t == 3.0 and x_ is x and xh_ is xh and x_hat is rec.x_hat and human_hat is rec.human_hat
    assert assured == [(loop, 3.0, x, xh, vh, rec, u)]
    f._monitor(loop, 3.5, x, xh, None, u, vh)
    assert f.watch.observed[1][3:] == (None, None)
    _, _, u_, vh_hat, _ = f.watch.sampled[1]
    assert u_ is u and vh_hat.shape == u.shape and not vh_hat.any()  # no estimate: a human at rest


def test_a_violation_raises_its_failsafe_at_its_time_with_its_description(scen):
    class V:
        robots = [3, 1]

        def describe(self):
            return "robots 3 and 1 at 1.9 m < d_s = 2.1 m"

    f = flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, on_violation="hold"))
    f.watch = MonitorWatch(found=[V()])
    loop = _Loop()
    f._observe(loop, 6.5, np.zeros((4, 2)), np.zeros(2), None)
    assert loop.failsafe == Failsafe("violation", 3, 6.5, "robots 3 and 1 at 1.9 m < d_s = 2.1 m")


# --- the geodetic frame -------------------------------------------------------------------------------------------------
def test_the_geodetic_frame_maps_the_global_position_and_stamps_with_its_arrival():
    origin = GeodeticOrigin(42.2936, -83.7101, 270.0)
    o = FlightOptions(origin=origin)
    w = _World(o, [FakeLink(0)], None)
    lat, lon, alt = origin.to_geodetic(np.array([3.0, -4.0]), alt=2.0)  # 2 m up: the height is passed on too
    s = Sample(t_global=7.5, t_ned=6.0, lat=lat, lon=lon, abs_alt=alt, ned=(100.0, 100.0, -2.0))
    np.testing.assert_allclose(w.position(s, 0), [3.0, -4.0], atol=1e-6)  # not the NED position
    assert w.stamp(s) == 7.5  # the global position's arrival time, not the NED one
    offsets = _World(FlightOptions(frame="offsets", offsets=[[0, 0]]), [FakeLink(0)], None)
    assert offsets.stamp(s) == 6.0


def test_without_an_origin_vehicle_0s_home_becomes_it():
    links = [ConnectLink(0), ConnectLink(1)]
    links[0].telemetry = FakeTelemetry(home=(42.25, -83.5, 261.5))
    links[1].telemetry = FakeTelemetry(home=(10.0, 10.0, 10.0))
    o = FlightOptions()
    w = _World(o, links, None)
    assert (w.origin.lat, w.origin.lon, w.origin.alt) == (42.25, -83.5, 261.5) and o.origin is w.origin


# --- the results: metrics and where they are written -------------------------------------------------------------------
def test_a_flight_with_an_out_dir_reads_its_log_back_and_writes_its_metrics(scen, monkeypatch, tmp_path):
    read, computed = [], []
    monkeypatch.setattr(runtime, "read_log", lambda folder: read.append(folder) or ({}, {"t": np.arange(3.0)}))
    monkeypatch.setattr(runtime, "_metrics", lambda s, law, seed, arrays, outcome: computed.append(
        (s, law, seed, arrays, outcome)) or {"steps": 3, "law": law})
    f = flight(scen)
    f.x_start = np.ones((4, 2))
    outcome = {"stop_reason": "duration", "all_landed": True}
    pre = PreflightReport()
    res = f._finish(RecordingLog(), tmp_path, outcome, pre, "PLAN")
    assert read == [tmp_path / "log"] and res.log_dir == tmp_path / "log"
    s, law, seed, arrays, outcome_ = computed[0]
    assert s is f.s and law == "robust" and seed == 1 and outcome_ is outcome
    np.testing.assert_array_equal(arrays["t"], [0.0, 1.0, 2.0])
    assert (tmp_path / "metrics.json").read_text() == '{\n  "law": "robust",\n  "steps": 3\n}\n'
    assert res.metrics == {"steps": 3, "law": "robust"} and res.arrays is arrays
    assert res.outcome is outcome and res.preflight is pre and res.plan == "PLAN" and res.x_start is f.x_start


def test_a_flight_in_memory_computes_its_metrics_from_the_logs_arrays(scen, monkeypatch):
    computed = []
    monkeypatch.setattr(runtime, "_metrics", lambda s, law, seed, arrays, outcome: computed.append(
        (s, law, seed, arrays, outcome)) or {"m": 1})
    f = flight(scen)
    f.x_start = None  # never measured: the flight stopped before
    arrays = {"t": np.zeros(2)}
    log = RecordingLog()
    log.arrays = lambda: arrays
    outcome = {"stop_reason": "duration", "all_landed": True}
    res = f._finish(log, None, outcome, PreflightReport(), "PLAN")
    assert computed == [(f.s, "robust", 1, arrays, outcome)]
    assert res.metrics == {"m": 1} and res.arrays is arrays and res.log_dir is None
    plain = SimpleNamespace(close=lambda o: None)  # a log that keeps no arrays
    res = f._finish(plain, None, outcome, PreflightReport(), "PLAN")
    assert res.metrics is None and res.arrays == {} and len(computed) == 1


def test_the_metrics_replace_non_finite_numbers_by_null_with_their_reasons(scen, monkeypatch):
    import analysis.metrics

    got = []
    made = {"rmse": np.float64(np.nan), "steps": np.int64(3), "null_reasons": {"own_error": "no truth in a flight"}}
    monkeypatch.setattr(analysis.metrics, "flight_metrics",
                        lambda s, law, seed, arrays, outcome: got.append((s, law, seed, arrays, outcome)) or made)
    m = runtime._metrics("S", "robust", 5, {"t": 1}, {"o": 1})
    assert got == [("S", "robust", 5, {"t": 1}, {"o": 1})]
    assert m == {"rmse": None, "steps": 3, "null_reasons": {"own_error": "no truth in a flight",
                                                             "rmse": "nan (not a number JSON can hold)"}}
    monkeypatch.setattr(analysis.metrics, "flight_metrics", lambda *a: {"steps": 3})
    assert runtime._metrics("S", "robust", 5, {}, {}) == {"steps": 3}  # nothing null: no reasons


def test_the_log_on_disk_is_chunked_at_most_every_second_and_every_10000_steps(tmp_path):
    log = runtime._open_log(tmp_path, {"a": 1})
    assert log.folder == tmp_path / "log" and log.chunk_steps == 10_000 and log.flush_seconds == 1.0
    log.close({"completed": True})


# --- landing and arming details ------------------------------------------------------------------------------------------
class CountingTime:
    """`time` for `_land_all`: each look at the monotonic clock is 0.5 s after the last (from
    1000 s: a boot long ago), and a sleep only records how long it was asked to be."""

    def __init__(self):
        self.t, self.slept = 1000.0, []

    def monotonic(self):
        self.t += 0.5
        return self.t

    def sleep(self, s):
        self.slept.append(s)


class HoveringLink(FakeLink):
    """Reports ON_GROUND after the landing command while still `height` m up (a landing detector's
    early call, or a vehicle on a roof)."""

    def __init__(self, index, height):
        super().__init__(index)
        self.height = height

    def sample(self):
        if self.landing:
            self.state.landed, self.state.ned, self.state.rel_alt = LandedState.ON_GROUND, (0, 0, -self.height), \
                self.height
        return self.state


def test_a_touchdown_is_on_the_ground_below_30_cm_then_the_disarm_is_awaited(scen, monkeypatch):
    clock = CountingTime()
    monkeypatch.setattr(runtime, "time", clock)
    links = [FakeLink(0), HoveringLink(1, 0.3), HoveringLink(2, 0.29)]
    f = flight(scen, n=3, links=links, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 3, land_timeout=20.0))
    infos = f._land_all(set())
    assert clock.slept and max(clock.slept) <= 0.1  # looks at least ten times a second: the landed state is at 5 Hz
    assert infos["vehicle 1"]["landed"] is False  # 0.3 m up is not down
    assert infos["vehicle 2"]["landed"] is True and infos["vehicle 2"]["disarmed"] is False  # it never disarms
    v0 = infos["vehicle 0"]
    assert v0["landed"] is True and v0["disarmed"] is True
    assert 0.0 < v0["time_to_land"] <= v0["time_to_disarm"] < 20.0


def test_a_vehicle_whose_landing_command_fails_is_recorded_with_its_url_and_error(scen):
    f = flight(scen, n=2, links=[FakeLink(0), FakeLink(1)])
    commanding = f._command_landing

    def command(lk, lost):
        if lk.index == 1:
            raise RuntimeError("link gone")
        return commanding(lk, lost)

    f._command_landing = command
    infos = f._land_all(set())
    assert infos["vehicle 1"] == {"url": "udpin://127.0.0.1:24001", "error": "link gone", "landed": False}
    assert infos["vehicle 0"]["landed"] is True


def test_a_vehicle_that_never_armed_is_landed_and_disarmed_as_it_stands(scen):
    lk = FakeLink(0, armed=False, landed=LandedState.ON_GROUND, ned=(0, 0, -0.05))
    lk.arm_requested = False
    info = flight(scen, n=1, links=[lk])._command_landing(lk, set())
    assert info == {"url": lk.url, "commanded": False, "landed": True, "time_to_land": 0.0,
                    "final_altitude": pytest.approx(0.05), "disarmed": True}


def test_each_arming_stage_names_itself_when_it_fails(scen):
    from test_failsafe_decisions import ArmingLink

    def fails(refuse_at, **opts):
        links = [ArmingLink(0), ArmingLink(1)]
        o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 2, altitude=2.5)
        for k, v in opts.items():
            setattr(o, k, v)  # 0 s bounds: a wait refuses on its first look
        refuse_at(links[1])
        f = flight(scen, n=2, links=links, opts=o)
        with pytest.raises(FlightError) as err:
            f._arm_takeoff_offboard()
        return err.value

    def no_altitude(lk):
        def refuse(h):
            raise RuntimeError("DENIED")
        lk.action.set_takeoff_altitude = refuse

    err = fails(no_altitude)
    assert (err.vehicle, err.stage, err.reason) == (1, "takeoff altitude", "DENIED")

    def never_armed(lk):
        lk.action.arm = lambda: lk.asked.append("arm")

    err = fails(never_armed, arm_timeout=0.0)
    assert (err.vehicle, err.stage, err.reason) == (1, "arm", "not armed after 0 s")

    def no_takeoff(lk):
        def refuse():
            raise RuntimeError("TAKEOFF DENIED")
        lk.action.takeoff = refuse

    err = fails(no_takeoff)
    assert (err.vehicle, err.stage, err.reason) == (1, "takeoff rejected", "TAKEOFF DENIED")

    def stays_low(lk):
        lk.action.takeoff = lambda: setattr(lk.state, "rel_alt", 1.25)

    err = fails(stays_low, takeoff_timeout=0.0)
    assert (err.vehicle, err.stage, err.reason) == (1, "takeoff", "altitude 1.25 m below z_h = 2.5 after 0 s")


def test_several_bad_urls_are_named_together(scen):
    res = runtime.fly(scen, ["bogus", URLS4[1], "nonsense", URLS4[3]], trajectory(scen), echo=lambda s: None)
    assert res.exit_code == 2
    first, second = res.outcome["message"].split("; vehicle 2: ")
    assert first.startswith("vehicle 0: 'bogus': not a MAVSDK connection URL (schemes: udpin://, ")
    assert second.startswith("'nonsense': not a MAVSDK connection URL")


def test_setpoints_sent_are_flags(scen):
    f = flight(scen, n=2, links=[FakeLink(0), FakeLink(1, fail_send=True)])
    sent, _ = f._send(np.zeros((2, 2)), np.zeros(2), None, np.zeros(2))
    assert sent.dtype == bool and sent.tolist() == [True, False]


# --- one formation step end to end (fake stack, fake links): the record it logs --------------------------------------------
def formation_step(scen, hook=None, u_prev=None, initialised=False, error=None):
    """One `_step` in the formation phase of four robots on fake links (clock at 100.5 s), with
    the real measurements, control step, setpoints and record, and the monitor replaced."""
    stack = TickStack(4)
    if error is not None:
        def command():
            raise error
        stack.command = command
    stack.measured = []
    stack.measure = lambda z_own, z_hp, z_hv, h: stack.measured.append((z_own, z_hp, z_hv, h))
    f = flight(scen, stack=stack, clock=FakeClock(t=100.5))
    f.s = scen.with_overrides({"noise.delta_p": 0.0, "noise.delta_v": 0.0})  # measurements = truth
    f.hook = hook
    truth_at, monitored = [], []
    xh, vh = np.array([-10.0, 1.0]), np.array([0.5, -0.25])
    f._leader_truth = lambda t: truth_at.append(t) or (xh, vh, None)
    f._monitor = lambda *args: monitored.append(args)
    x = np.array([[0.0, 8.0], [0.0, -8.0], [8.0, 0.0], [-8.0, 0.0]])
    alt, stamps = np.array([2.0, 2.1, 1.9, 2.0]), np.array([100.4, 100.3, 100.45, 100.5])
    loop = _Loop(initialised=initialised, u_prev=u_prev, t_control=None if u_prev is None else 0.4)
    log = RowLog()
    f._step(log, loop, 0.5, 100.5, 0.05, x, alt, stamps, [lk.sample() for lk in f.links])
    return SimpleNamespace(f=f, stack=stack, loop=loop, row=log.rows[0], x=x, xh=xh, vh=vh, alt=alt, stamps=stamps,
                           truth_at=truth_at, monitored=monitored)


def test_a_formation_step_logs_the_truth_the_measurements_and_what_was_sent(scen):
    st = formation_step(scen)
    r = st.row
    assert st.truth_at == [0.5]
    assert r["t"] == 0.5 and r["phase"] == runtime.PHASE_FORMATION and r["substeps"] == 1
    assert r["x_true"] is st.x
    np.testing.assert_array_equal(r["x_meas"], st.x)
    assert r["human_true"] is st.xh and r["human_vel_true"] is st.vh and r["altitude"] is st.alt
    np.testing.assert_allclose(r["u_cmd"], np.full((4, 2), 0.1))  # the stack's command, within the limit
    np.testing.assert_allclose(r["telemetry_age"], [0.1, 0.2, 0.05, 0.0], atol=1e-9)
    np.testing.assert_allclose(r["latency"], [0.1, 0.2, 0.05, 0.0], atol=1e-9)  # sent at 100.5 s
    np.testing.assert_array_equal(r["setpoint_sent"], [True] * 4)
    assert r["retreat"].dtype == bool and not r["retreat"].any()
    np.testing.assert_allclose(r["min_dist_human"], np.linalg.norm(st.x - [-10.0, 1.0], axis=1))
    assert r["min_dist_human"][3] == pytest.approx(math.hypot(2.0, 1.0))  # (−8, 0) from (−10, 1)
    np.testing.assert_allclose(r["max_radius"], [math.hypot(0.1, 7.9), math.hypot(0.1, 8.1), math.hypot(7.9, 0.1),
                                                 math.hypot(8.1, 0.1)])  # from x0 = (0.1, 0.1)
    np.testing.assert_array_equal(r["x_cov"], np.zeros((4, 2, 2)))
    np.testing.assert_array_equal(r["human_vel_hat"], [0.0, 0.0])
    assert r["command_replaced"].dtype == bool and r["saturated"].dtype == bool
    for lk in st.f.links:  # (north, east) = (u_y, u_x), and the altitude hold towards z_h = 2.5 m
        assert lk.sent[0][:2] == (0.1, 0.1)
    assert st.f.links[0].sent[0][2] == pytest.approx(-0.5)  # 0.5 m below: climb (NED: negative is up)
    # the monitor sees the true positions, the leader's truth, the step's estimate and the sent command
    loop, t, x, xh, rec, u, vh = st.monitored[0]
    assert t == 0.5 and x is st.x and xh is st.xh and vh is st.vh and rec is not None
    np.testing.assert_allclose(u, r["u_cmd"])
    # what the next step propagates the estimators with: this command, from this time
    assert st.loop.u_prev is u and st.loop.t_control == 0.5


def test_the_first_step_resets_the_estimators_on_the_measurements_and_the_next_measure_them(scen):
    st = formation_step(scen)
    _, z_own, z_hp, z_hv = st.stack.got[0]
    np.testing.assert_allclose(z_own, st.x)
    np.testing.assert_allclose(z_hp, np.tile(st.xh, (4, 1)))  # noise-free: each robot measures the truth
    np.testing.assert_allclose(z_hv, np.tile(st.vh, (4, 1)))
    st = formation_step(scen, u_prev=np.full((4, 2), 0.2), initialised=True)
    assert st.stack.got[0] == ("advance", pytest.approx(0.1))  # from t_control 0.4 to 0.5
    z_own, z_hp, z_hv, h = st.stack.measured[0]
    np.testing.assert_allclose(z_own, st.x)
    np.testing.assert_allclose(z_hp, np.tile(st.xh, (4, 1)))
    np.testing.assert_allclose(z_hv, np.tile(st.vh, (4, 1)))
    assert h == pytest.approx(0.1)


def test_the_estimators_are_propagated_with_the_command_in_force(scen):
    u_prev = np.full((4, 2), 0.2)
    advanced = []
    stack = TickStack(4)
    stack.advance = lambda u, h: advanced.append(u)
    stack.measure = lambda *a: None
    f = flight(scen, stack=stack, clock=FakeClock(t=100.5))
    f._leader_truth = lambda t: (np.zeros(2), np.zeros(2), None)
    f._monitor = lambda *a: None
    f._step(RowLog(), _Loop(initialised=True, u_prev=u_prev, t_control=0.4), 0.5, 100.5, 0.05, np.zeros((4, 2)),
            np.full(4, 2.0), np.full(4, 100.5), [lk.sample() for lk in f.links])
    assert advanced[0] is u_prev


def test_estimates_leaving_the_domain_raise_the_failsafe_naming_the_robot(scen):
    from safety import BarrierDomainError

    st = formation_step(scen, error=BarrierDomainError(2, "human distance (10)", 1.5, 2.0, "human"))
    fs = st.loop.failsafe
    assert (fs.reason, fs.vehicle, fs.t) == ("barrier_domain", 2, 0.5)
    assert fs.message.startswith("estimates left the barriers' domain")
    np.testing.assert_array_equal(st.row["u_cmd"], np.zeros((4, 2)))  # braked
    assert st.loop.u_prev is None  # no estimate to propagate


def test_the_control_step_measures_each_kind_of_measurement_in_its_place(scen):
    stack = TickStack(3)
    got = []
    stack.measure = lambda z_own, z_hp, z_hv, h: got.append((z_own, z_hp, z_hv, h))
    stack.reset = lambda z_own, z_hp, z_hv: got.append((z_own, z_hp, z_hv))
    stack.own = SimpleNamespace(cov=np.zeros((3, 2, 2)))
    f = flight(scen, n=3, stack=stack)
    a, b, c = np.full((3, 2), 1.0), np.full((3, 2), 2.0), np.full((3, 2), 3.0)
    f._control(runtime.PHASE_FORMATION, False, a, b, c, 0.05)
    f._control(runtime.PHASE_FORMATION, True, a, b, c, 0.07)
    assert got[0][0] is a and got[0][1] is b and got[0][2] is c
    assert got[1][0] is a and got[1][1] is b and got[1][2] is c and got[1][3] == 0.07


def test_a_domain_error_brakes_every_robot_in_the_plane(scen):
    from safety import BarrierDomainError

    stack = TickStack(3)
    stack.measure = lambda *a: None
    stack.command = lambda: (_ for _ in ()).throw(BarrierDomainError(1, "connectivity (2)", 31.0, 30.0))
    f = flight(scen, n=3, stack=stack)
    z = np.zeros((3, 2))
    out, u, err = f._control(runtime.PHASE_FORMATION, True, z, z, z, 0.05)
    assert out is None and u.shape == (3, 2) and not u.any() and err[:2] == ("barrier_domain", 1)


# --- the rest of the stages' details -------------------------------------------------------------------------------------
def test_a_violation_seen_by_the_monitor_raises_the_loops_failsafe(scen):
    class V:
        robots = [0]

        def describe(self):
            return "too close"

    f = flight(scen, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 4, on_violation="land"))
    f.watch = MonitorWatch(found=[V()])
    loop = _Loop()
    f._monitor(loop, 2.0, np.zeros((4, 2)), np.zeros(2), None, np.zeros((4, 2)), None)
    assert loop.failsafe == Failsafe("violation", 0, 2.0, "too close") and loop.hold_until == 2.0


def test_the_formations_log_goes_to_its_folder_and_the_loop_and_the_result(scen, monkeypatch, tmp_path):
    def loop_does(f, log, loop):
        loop.seen_log = log
        loop.failsafe = Failsafe("left_workspace", 1, 2.0, "left")

    f, log, opened, _ = formation(scen, monkeypatch, loop_does)
    finished = []
    f._finish = lambda *args: finished.append(args) or "DONE"
    pre = PreflightReport()
    assert f._formation(tmp_path, pre, "PLAN") == "DONE"
    assert opened[0][0] == tmp_path
    log_, out_dir, outcome, pre_, plan = finished[0]
    assert log_ is log and out_dir == tmp_path and pre_ is pre and plan == "PLAN"
    assert outcome["failsafe"] == Failsafe("left_workspace", 1, 2.0, "left").as_dict()  # in the final outcome too
    assert outcome["stop_reason"] == "left_workspace" and outcome["landing"] == {"vehicle 0": {"landed": True}}


def test_the_formation_loop_writes_to_the_flights_log(scen, monkeypatch):
    seen = []
    f, log, _, _ = formation(scen, monkeypatch, lambda f, log_, loop: seen.append(log_))
    f._formation(None, PreflightReport(), "PLAN")
    assert seen == [log]


def test_an_abort_lands_the_connected_vehicles_with_none_lost(scen):
    f = flight(scen)
    landed = []
    f._land_all = lambda lost, signals=None: landed.append(lost)
    f._abort_all()
    assert landed == [set()]
    f.links = []
    f._abort_all()  # nothing connected: nothing to land
    assert landed == [set()]


def test_a_vehicle_armed_without_being_asked_is_disarmed_where_it_stands(scen):
    lk = FakeLink(0, armed=True, landed=LandedState.ON_GROUND, ned=(0, 0, 0))
    lk.arm_requested = lk.takeoff_requested = False  # armed by someone else (a remote control)
    info = flight(scen, n=1, links=[lk])._command_landing(lk, set())
    assert lk.action.calls == ["disarm"] and info["landed"] is False


def test_after_connecting_the_leader_vehicle_is_mapped_with_its_offset(scen, monkeypatch):
    links = [ConnectLink(k) for k in range(4)]
    leader = ConnectLink(None, ned=(3.0, 4.0, -1.0))
    f, _ = connecting(scen, monkeypatch, links, leader=leader, leader_offset=[1.0, -1.0],
                      leader_spec=LeaderSpec("vehicle", url="udpin://127.0.0.1:24099"))
    f._connect_and_check()
    xh, _, _ = f._leader_truth(0.0)
    np.testing.assert_allclose(xh, [5.0, 2.0])  # (east, north) + the leader's offset


def test_a_vehicle_leader_without_its_offset_is_refused_saying_what_to_set():
    with pytest.raises(FrameError) as err:
        _World(FlightOptions(frame="offsets", offsets=[[0, 0]]), [FakeLink(0)], FakeLink(None))
    assert str(err.value) == 'frame = "offsets" with a vehicle leader needs flight.leader_offset = [x, y]'


def test_fly_hands_the_flight_its_leader_and_its_mavsdk(scen, monkeypatch):
    spy = Spy(monkeypatch)
    leader = trajectory(scen)
    runtime.fly(scen, URLS4, leader, echo=lambda s: None)
    fl = spy.flights[0]
    assert fl.leader is leader and fl.mavsdk is not None and hasattr(fl.mavsdk, "destroy")


def test_a_non_finite_metric_is_named_even_without_reasons_of_its_own(monkeypatch):
    import analysis.metrics

    monkeypatch.setattr(analysis.metrics, "flight_metrics", lambda *a: {"rmse": float("inf")})
    assert runtime._metrics("S", "robust", 5, {}, {}) == {"rmse": None, "null_reasons": {
        "rmse": "inf (not a number JSON can hold)"}}


def test_the_setpoint_and_offboard_stages_name_themselves_when_they_fail(scen):
    from test_failsafe_decisions import ArmingLink

    links = [ArmingLink(0), ArmingLink(1)]
    sending = links[1].send_velocity

    def refuse(north, east, down, yaw):
        sending(north, east, down, yaw)
        raise RuntimeError("CONNECTION_ERROR")

    links[1].send_velocity = refuse
    f = flight(scen, n=2, links=links, opts=FlightOptions(frame="offsets", offsets=[[0, 0]] * 2))
    with pytest.raises(FlightError) as err:
        f._arm_takeoff_offboard()
    assert (err.value.vehicle, err.value.stage, err.value.reason) == (1, "setpoint", "CONNECTION_ERROR")
    links = [ArmingLink(0), ArmingLink(1)]
    links[1].offboard.start = lambda: None  # accepted, but the vehicle stays in HOLD
    o = FlightOptions(frame="offsets", offsets=[[0, 0]] * 2)
    o.offboard_timeout = 0.0
    f = flight(scen, n=2, links=links, opts=o)
    with pytest.raises(FlightError) as err:
        f._arm_takeoff_offboard()
    assert (err.value.vehicle, err.value.stage, err.value.reason) == (1, "offboard",
                                                                      "flight mode still HOLD after 0 s")


def test_a_take_off_30_cm_short_of_z_h_is_high_enough(scen):
    from test_failsafe_decisions import ArmingLink

    links = [ArmingLink(0)]
    links[0].action.takeoff = lambda: setattr(links[0].state, "rel_alt", 2.2)  # z_h = 2.5: exactly 0.3 short
    o = FlightOptions(frame="offsets", offsets=[[0, 0]], altitude=2.5)
    o.takeoff_timeout = 0.0  # a wait refuses on its first look
    flight(scen, n=1, links=links, opts=o)._arm_takeoff_offboard()
    assert links[0].state.flight_mode == FlightMode.OFFBOARD


def test_a_loop_exactly_two_periods_late_catches_up_without_dropping_a_tick(scen):
    from test_failsafe_decisions import TickFlight

    # 0.5 s periods (exact in binary); tick 0 takes 1.5 s: ends exactly two periods behind tick 1
    tf = TickFlight(scen, rate=2.0, duration=3.0, stall=(0.0, 1.5))
    tf.run()
    # ticks 1-3 (due at 0.5, 1.0, 1.5 s) run at once at 1.5 s, none is dropped; tick 4 on time
    assert [t for t, _ in tf.steps][:5] == [0.0, 1.5, 1.5, 1.5, 2.0]
