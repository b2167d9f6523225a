"""The runtime safety monitor (analysis.monitor): true distances against d_s every substep,
episodes with what the estimates said, exit 6 for an unsafe run, deadlock events."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from analysis.cli import main
from analysis.log import read_events
from analysis.monitor import SafetyMonitor, StuckDetector
from analysis.scenario import load_scenario
from analysis.simulate import simulate

VEHICLE = Path(__file__).resolve().parents[2] / "scenarios" / "vehicles" / "px4-sih.toml"
# One robot 6 m north of a human who walks north at 2 m/s while the robot may do 0.5 m/s:
# no law can keep the distance (the robot is an identified PX4 vehicle, so the estimate
# can be kept outside its robust disc while the truth is not).
RUN_OVER = f"""
name = "run-over"
dt = 0.05
duration = 8.0
law = "robust"
[workspace]
R0 = 40.0
x0 = [0.0, 0.0]
r_a = 1.0
[barrier]
d_s = 2.1
d_s_robust = 2.5
R_z = 4.0
R_s = 7.0
delta = 3.0
[robots]
initial = [[0.0, 6.0]]
offsets = [[0.0, 6.0]]
max_speed = 0.5
[human]
start = [0.0, 0.0]
waypoints = [{{ position = [0.0, 30.0], speed = 2.0 }}]
[noise]
sigma_x2 = 0.001
sigma_y2 = 0.001
[estimation]
own = "kalman"
human = "measurement"
[vehicle]
file = "{VEHICLE}"
"""


def test_a_forced_violation_exits_6_with_the_event_in_the_log(tmp_path, capsys):
    scen = tmp_path / "run-over.toml"
    scen.write_text(RUN_OVER)
    assert main(["simulate", str(scen), "--out", str(tmp_path / "out")]) == 6
    err = capsys.readouterr().err
    assert "UNSAFE" in err and "robot 0 and the human" in err
    events = read_events(tmp_path / "out" / "log")
    start = next(e for e in events if e["event"] == "violation" and e["phase"] == "start")
    assert start["kind"] == "robot-human" and start["robots"] == [0] and start["worst"] < 2.1
    assert start["estimated"] is not None and start["robust_limit"] == 2.5
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["safe"] is False and metrics["violation_events"] >= 1 and metrics["safety_violations"] > 0
    # the time of the event is when the true distance first went below d_s (from the substep minima)
    from analysis.log import read_log

    _, a = read_log(tmp_path / "out" / "log")
    first_bad = a["t"][np.flatnonzero(a["min_dist_human"][:, 0] < 2.1)[0]]
    assert first_bad <= start["t_start"] <= first_bad + 0.05 + 1e-9
    html = (tmp_path / "out" / "report.html").read_text()
    assert "UNSAFE" in html and "robot 0 and the human" in html


def test_a_safe_run_has_no_events_and_says_so():
    r = simulate(load_scenario("paper-sim-consistent", {"duration": 10.0}), law="nominal")
    assert r.outcome["safe"] and r.outcome["violations"] == 0 and r.metrics["safe"]
    assert r.metrics["stuck_robots"] == 0


def test_monitor_episodes_pairs_and_estimates():
    events = []
    m = SafetyMonitor(d_s=2.0, d_s_h=2.0, R=10.0, x0=np.zeros(2), sink=events.append)
    far = np.array([[0.0, 5.0], [5.0, 0.0], [-5.0, 0.0]])
    m.observe(0.0, far, np.zeros(2))
    m.end_step(0.05)
    close = far.copy()
    close[2] = [3.5, 0.2]  # robot 2 within 1.52 m of robot 1
    m.observe(0.1, close, np.zeros(2), x_hat=far, human_hat=np.zeros((3, 2)))
    close[2] = [3.8, 0.1]  # closer still: 1.2 m
    m.observe(0.15, close, np.zeros(2), x_hat=close, human_hat=np.zeros((3, 2)))
    m.end_step(0.2)
    m.observe(0.25, far, np.zeros(2))
    m.end_step(0.3)
    assert [(e["phase"], e["robots"]) for e in events] == [("start", [1, 2]), ("end", [1, 2])]
    end = events[-1]
    assert end["worst"] == pytest.approx(np.hypot(1.2, 0.1)) and end["t_worst"] == 0.15
    assert end["estimated"] == pytest.approx(np.hypot(1.2, 0.1)) and end["t_end"] == 0.3
    assert events[0]["estimated"] == pytest.approx(10.0)  # at the start the estimates were far apart
    m.observe(0.35, np.array([[0.0, 1.0], [5.0, 0.0], [-11.0, 0.0]]), np.zeros(2))
    m.finish(0.4)
    kinds = sorted(e["kind"] for e in events if e["phase"] == "start")
    assert kinds == ["robot-human", "robot-robot", "workspace"]


def test_deadlock_is_an_event_once_per_stay():
    events = []
    d = StuckDetector(speed=0.02, duration=2.0, distance=0.5, sink=events.append)
    for k in range(100):
        t = 0.1 * k
        moving = 3.0 < t < 4.0
        d.step(t, np.array([0.5 if moving else 0.001, 0.001]), np.array([3.0, 0.1]))
    assert [e["robot"] for e in events] == [0, 0]  # robot 1 is at its goal; robot 0 stopped twice
    assert events[0]["t_since"] == 0.0 and events[1]["t_since"] == pytest.approx(4.0)
    assert "robot 0 at rest 3.00 m from its goal since t = 0.0 s" == events[0]["message"]


LONE = """
name = "lone-robot"
dt = 0.05
duration = 40.0
law = "nominal"
[workspace]
R0 = 30.0
x0 = [0.1, 0.1]
r_a = 1.0
[barrier]
d_s = 2.1
R_z = 3.0
R_s = 6.0
delta = 3.0
[robots]
initial = [[0.0, 5.0]]
offsets = [[0.0, 3.0]]
[human]
start = [0.0, 0.0]
[noise]
sigma_x2 = 0.1
sigma_y2 = 0.1
"""


def test_the_lone_robot_deadlock_is_reported_and_the_run_still_exits_0(tmp_path, capsys):
    """Section V's radii, one robot started 5 m from a static human on its goal ray (goal 3 m
    out): the σ′q² term pushes it out to a spurious equilibrium ≈ 6 m from the human (issue 11's
    certified minimum), where the law is at rest 3 m from the goal."""
    scen = tmp_path / "lone.toml"
    scen.write_text(LONE)
    assert main(["simulate", str(scen), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "deadlock: robot 0 at rest" in err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["stuck_robots"] == 1 and metrics["safe"] is True
    ev = next(e for e in read_events(tmp_path / "out" / "log") if e["event"] == "stuck")
    assert ev["goal_distance"] == pytest.approx(3.0, abs=0.05)


# --- unit tests pinned by mutation testing (`make mutation`): each catches a class of real bug ---------
from types import SimpleNamespace  # noqa: E402

from analysis.monitor import MONITOR_DEFAULTS, MonitorConfigError, RunWatch, Violation, monitor_options  # noqa: E402

# Limits that differ between the pair kinds, so that swapping d_s and d_s_h (or the robust ones) shows.
ROBUST = SimpleNamespace(d_s=2.5, d_s_h=3.5, R=9.0)


def _monitor(events: list) -> SafetyMonitor:
    return SafetyMonitor(d_s=2.0, d_s_h=3.0, R=10.0, x0=np.array([1.0, 1.0]), robust=ROBUST, sink=events.append)


def test_each_pair_kind_has_its_own_limit_and_robust_limit():
    """A robot pair at 2.5 m is safe (d_s = 2), a robot 2.5 m from the human is not (d_s_h = 3);
    each event carries its own kind's true and robust limit."""
    events = []
    m = _monitor(events)
    x = np.array([[1.0, 3.5], [1.0, 6.0], [1.0 + 10.5, 1.0]])  # 0–1: 2.5 m; 0–human 2.5 m; robot 2 out of W_c
    new = m.observe(0.0, x, np.array([1.0, 1.0]))
    assert sorted((v.kind, tuple(v.robots), v.limit, v.robust_limit) for v in new) == [
        ("robot-human", (0,), 3.0, 3.5), ("workspace", (2,), 10.0, 9.0)]
    x[1] = [1.0, 5.0]  # the pair at 1.5 m
    (pair,) = m.observe(0.05, x, np.array([1.0, 1.0]))
    assert (pair.kind, pair.robots, pair.limit, pair.robust_limit) == ("robot-robot", [0, 1], 2.0, 2.5)
    assert [e["phase"] for e in events] == ["start"] * 3


def test_limits_are_strict_for_distances_and_inclusive_for_the_disc():
    """Problem 1: a distance equal to d_s (d_s_h) is not below it; a radius equal to R0 − r_a is out of W_c."""
    m = SafetyMonitor(d_s=2.0, d_s_h=3.0, R=10.0, x0=np.zeros(2))
    at = np.array([[0.0, 3.0], [2.0, 3.0]])  # pair exactly 2 m, robot 0 exactly 3 m from the human
    assert m.observe(0.0, at, np.zeros(2)) == []
    assert not m.any_below(np.array([2.0]), np.array([3.0]), np.array([9.0]))
    assert m.any_below(np.array([2.0 - 1e-12]), np.array([3.0]), np.array([9.0]))
    assert m.any_below(np.array([2.0]), np.array([3.0 - 1e-12]), np.array([9.0]))
    assert m.any_below(np.array([2.0]), np.array([3.0]), np.array([10.0]))
    (v,) = m.observe(0.0, np.array([[10.0, 0.0]]), np.array([0.0, -5.0]))
    assert v.kind == "workspace" and v.worst == 10.0
    assert m.observe(0.0, np.array([[0.0, 0.0], [2.0 - 1e-12, 0.0]]), np.array([0.0, 9.0]))[0].kind == "robot-robot"


def test_estimates_are_per_robot_and_against_x0():
    """What the estimates said, for the robot that offended: its own x̂_i, its own x̂_h,i, and W_c's centre."""
    m = _monitor([])
    x = np.array([[1.0, 8.0], [1.0, 3.0], [12.0, 1.0]])  # robot 1: 2 m from the human; robot 2 out of W_c
    x_hat = np.array([[1.0, 8.0], [1.0, 4.0], [10.0, 1.0]])
    human_hat = np.array([[5.0, 5.0], [1.0, 0.5], [7.0, 7.0]])  # each robot its own estimate of the human
    got = {v.kind: v for v in m.observe(0.0, x, np.array([1.0, 1.0]), x_hat, human_hat)}
    assert got["robot-human"].robots == [1] and got["robot-human"].estimated == pytest.approx(3.5)
    assert got["workspace"].robots == [2] and got["workspace"].worst == pytest.approx(11.0)
    assert got["workspace"].estimated == pytest.approx(9.0)
    only_x = m.observe(0.0, np.array([[1.0, 8.0], [1.0, 3.0], [1.0, 3.5]]), np.array([1.0, 1.0]), x_hat)
    (pair,) = [v for v in only_x if v.kind == "robot-robot"]
    assert pair.robots == [1, 2] and pair.estimated == pytest.approx(np.hypot(9.0, 3.0))
    assert m.open[("robot-human", 1)].estimated == pytest.approx(3.5)  # no human estimate given: kept from before


def test_the_worst_of_an_episode_is_the_deepest_point_for_each_kind():
    """Distances: the smallest is the worst; the disc: the largest radius.  A later, milder step
    changes neither the worst nor its time nor the estimates recorded then."""
    m = _monitor([])
    xh = np.array([1.0, 1.0])
    for t, r, d in ((0.0, 11.0, 2.0), (0.1, 12.0, 1.0), (0.2, 10.5, 2.5)):
        x = np.array([[1.0 + r, 1.0], [1.0, 1.0 + d]])
        m.observe(t, x, xh, x_hat=x + 0.25 * t, human_hat=np.tile(xh, (2, 1)))
        m.end_step(t + 0.05)
    w, h = m.open[("workspace", 0)], m.open[("robot-human", 1)]
    assert (w.worst, w.t_worst, w.t_start) == (12.0, 0.1, 0.0)
    assert (h.worst, h.t_worst) == (1.0, 0.1)
    assert h.estimated == pytest.approx(np.hypot(0.025, 1.025))
    assert w.describe() == ("t = 0.00 s: robot 0: ‖x − x0‖ = 12.000 m ≥ 10.000 m (left W_c) (worst at t = 0.10 s); "
                            "the estimates said 12.025 m then")


def test_an_episode_ends_at_the_first_step_it_is_not_seen_and_finish_ends_the_rest():
    events = []
    m = _monitor(events)
    xh = np.array([1.0, 1.0])
    pair = np.array([[1.0, 8.0], [1.0, 9.0]])
    m.observe(0.0, pair, xh)
    m.end_step(0.05)
    assert list(m.open) == [("robot-robot", 0, 1)] and m.closed == []
    m.observe(0.05, pair, xh)  # seen again in the next interval: still open
    m.end_step(0.1)
    assert list(m.open) == [("robot-robot", 0, 1)]
    m.observe(0.1, np.array([[1.0, 1.5], [1.0, 9.0]]), xh)  # the pair apart, robot 0 near the human
    m.end_step(0.15)
    assert [v.t_end for v in m.closed] == [0.15] and list(m.open) == [("robot-human", 0)]
    m.observe(0.15, np.array([[1.0, 1.5], [1.0, 9.0]]), xh)
    m.finish(0.2)  # seen in this interval, yet the run is over: it ends now
    assert m.open == {} and [v.t_end for v in m.violations] == [0.15, 0.2]
    assert [(e["phase"], e["kind"], e["t_end"]) for e in events if e["phase"] == "end"] == [
        ("end", "robot-robot", 0.15), ("end", "robot-human", 0.2)]
    assert events[0]["message"] == "t = 0.00 s: robot 0 and robot 1: distance 1.000 m < d_s = 2.000 m"


def test_violation_messages_say_who_what_when_and_what_the_estimates_said():
    rr = Violation("robot-robot", [0, 3], 2.1, 1.0, 1.0, 1.5, estimated=2.4)
    rh = Violation("robot-human", [2], 3.0, 1.25, 2.5, 2.75)
    assert rr.describe() == "t = 1.00 s: robot 0 and robot 3: distance 1.500 m < d_s = 2.100 m; the estimates said 2.400 m then"
    assert rh.describe() == "t = 1.25 s: robot 2 and the human: distance 2.750 m < d_s = 3.000 m (worst at t = 2.50 s)"


def test_deadlock_thresholds_are_strict_and_the_wait_inclusive():
    """At rest: slower than stuck_speed (not equal) and farther than stuck_distance (not equal);
    reported when the stay has lasted exactly stuck_time; per robot."""
    events = []
    d = StuckDetector(speed=0.5, duration=2.0, distance=1.0, sink=events.append)
    for t in (0.0, 1.0, 2.0):
        d.step(t, np.array([0.75, 0.5, 0.25, 0.25]), np.array([3.0, 3.0, 1.0, 1.5]))
    assert [(e["robot"], e["t_since"], e["t"]) for e in events] == [(3, 0.0, 2.0)] and d.events == events
    assert events[0]["goal_distance"] == 1.5 and d.reported == {3: 0.0}
    d.step(3.0, np.array([0.75, 0.5, 0.25, 0.25]), np.array([3.0, 3.0, 1.0, 1.5]))
    assert len(events) == 1  # once per stay


def test_monitor_options_check_every_key_and_keep_the_defaults():
    assert monitor_options(None) == MONITOR_DEFAULTS
    got = monitor_options({"stuck_time": 2})
    assert got == {**MONITOR_DEFAULTS, "stuck_time": 2.0} and isinstance(got["stuck_time"], float)
    for table, rule in (({"stuck_time": 0.0}, "> 0"), ({"stuck_speed": True}, "> 0"),
                        ({"stuck_distance": float("inf")}, "> 0"), ({"stuck_speed": "1"}, "> 0"),
                        ({"stuck_speed": -1.0}, "> 0"), ({"stuck": 1.0}, "unknown key")):
        with pytest.raises(MonitorConfigError) as err:
            monitor_options(table)
        (key,) = table
        assert err.value.key == f"monitor.{key}" and err.value.value == table[key] and rule in err.value.rule
        assert str(err.value).startswith(f"monitor.{key} = {table[key]!r}: ")
    with pytest.raises(MonitorConfigError) as err:
        monitor_options({"stuck": 1.0})
    assert "stuck_speed, stuck_time, stuck_distance" in str(err.value)


def test_run_watch_uses_the_true_limits_and_reports_the_first_violation_in_time():
    """RunWatch takes Problem 1's d_s, d_s_h and R0 − r_a from the scenario (not the law's robust
    ones, which only go into the events) and orders the outcome by the time each episode began."""
    s = load_scenario("paper-sim-consistent", {"barrier.d_s_human": 2.6, "monitor.stuck_time": 1.0})
    events = []
    w = RunWatch(s, ROBUST, events.append)
    nominal = s.nominal_params()
    assert (w.monitor.d_s, w.monitor.d_s_h, w.monitor.R) == (nominal.d_s, 2.6, nominal.R)
    assert w.stuck.duration == 1.0 and w.stuck.speed == MONITOR_DEFAULTS["stuck_speed"]
    x0 = np.asarray(s.get("workspace.x0"), float)
    far = x0 + np.array([[0.0, 8.0], [8.0, 0.0], [0.0, -8.0], [-8.0, 0.0]])
    xh = x0.copy()
    est = lambda: (far, np.tile(xh, (4, 1)))  # noqa: E731
    near = far.copy()
    near[1] = x0 + [2.5, 0.0]  # 2.5 m from the human: below d_s_h = 2.6, above d_s = 2.1
    w.substep(0.5, near, xh, np.full(4, 8.0), np.array([8.0, 2.5, 8.0, 8.0]), np.full(4, 8.0), est)
    near[3] = near[2] + [0.0, 1.0]  # and later a pair 1 m apart
    w.substep(1.0, near, xh, np.array([8.0, 8.0, 1.0, 1.0]), np.array([8.0, 2.5, 8.0, 8.0]), np.full(4, 8.0), est)
    w.substep(1.5, far, xh, np.full(4, 8.0), np.full(4, 8.0), np.full(4, 8.0), est)  # all clear: not observed
    for t in (0.0, 1.0, 2.0):
        w.sample(t + 0.05, t, np.zeros((4, 2)), np.zeros(2), np.array([0.0, 0.0, 0.0, 3.0]))
    out = w.finish(2.0)
    assert out["safe"] is False and out["violations"] == 2 and out["first_violation_t"] == 0.5
    assert out["first_violation"].startswith("t = 0.50 s: robot 1 and the human: distance 2.500 m < d_s = 2.600 m")
    assert out["stuck"] == ["robot 3 at rest 3.00 m from its goal since t = 0.0 s"]
    assert "assumption_breaches" not in out
    assert RunWatch(s, ROBUST, events.append).finish(1.0) == {"safe": True, "violations": 0}


def test_a_later_step_as_deep_as_the_worst_does_not_move_it():
    """The worst of an episode is its first deepest point (the disc's largest radius, the smallest
    distance): a later step at the same depth keeps the time and the estimates of the first."""
    m = _monitor([])
    xh = np.array([1.0, 1.0])
    for t in (0.0, 0.1):
        x = np.array([[13.0, 1.0], [1.0, 2.0]])  # radius 12 from x0, robot 1 at 1 m from the human
        m.observe(t, x, xh, x_hat=x + t, human_hat=np.tile(xh, (2, 1)))
    assert m.open[("workspace", 0)].t_worst == 0.0 and m.open[("robot-human", 1)].t_worst == 0.0
    assert m.open[("workspace", 0)].estimated == pytest.approx(12.0)


def test_episode_end_events_are_violation_events_with_their_message():
    events = []
    m = _monitor(events)
    m.observe(0.0, np.array([[1.0, 8.0], [1.0, 9.0]]), np.array([1.0, 1.0]))
    m.finish(0.5)
    end = events[-1]
    assert (end["event"], end["phase"], end["t_end"]) == ("violation", "end", 0.5)
    assert end["message"] == "t = 0.00 s: robot 0 and robot 1: distance 1.000 m < d_s = 2.000 m"


def test_a_later_stay_waits_its_own_stuck_time():
    """A stay that begins at t = 5 s is reported at 7 s (stuck_time 2 s after its start), not earlier."""
    events = []
    d = StuckDetector(speed=0.5, duration=2.0, distance=1.0, sink=events.append)
    for t in (4.0, 5.0, 6.0, 7.0):
        d.step(t, np.array([1.0 if t < 5.0 else 0.0]), np.array([3.0]))
    assert [(e["t_since"], e["t"]) for e in events] == [(5.0, 7.0)]


def test_run_watch_times_each_episode_and_feeds_the_assurance_its_sink():
    """Episodes end at the sample's end time or at the run's; W_c is centred on the scenario's x0
    (0.1, 0.1), not the origin; assumption events go to the run's sink."""
    s = load_scenario("paper-sim-consistent")
    events = []
    w = RunWatch(s, ROBUST, events.append)
    R = s.nominal_params().R
    x0 = np.asarray(s.get("workspace.x0"), float)
    assert x0.tolist() == [0.1, 0.1]
    out_of = x0 + np.array([[R, 0.0], [0.0, 8.0], [0.0, -8.0], [-8.0, 0.0]])  # robot 0 exactly on R from x0
    est = lambda: (out_of, np.tile(x0, (4, 1)))  # noqa: E731
    w.substep(0.0, out_of, x0, np.full(4, 8.0), np.full(4, 8.0), np.array([R, 8.0, 8.0, 8.0]), est)
    assert [v.kind for v in w.monitor.violations] == ["workspace"]
    w.sample(0.05, 0.0, np.zeros((4, 2)), np.zeros(2), np.zeros(4))
    w.sample(0.1, 0.05, np.zeros((4, 2)), np.zeros(2), np.zeros(4))
    assert w.monitor.closed[0].t_end == 0.1
    w.substep(0.2, out_of, x0, np.full(4, 8.0), np.full(4, 8.0), np.array([R, 8.0, 8.0, 8.0]), est)
    stack = SimpleNamespace(law="robust", own_kind="kalman", human_kind="active-passive", e_x=2.0,
                            own=SimpleNamespace(config=SimpleNamespace(margin="paper", margin_probability=0.9973)))
    a = w.attach(s, stack)
    assert w.assurance is a
    a.sample(0.2, out_of[1:], x0 + [30.0, 0.0])  # a human no robot senses
    assert a.block == 64 and events[-1]["event"] == "violation"  # a simulation's watch judges 64 samples at once
    a.flush()
    assert events[-1]["event"] == "assumption" and events[-1]["bound"] == "sensing"
    assert w.attach(s, stack, flight=True).block == 1  # a flight's judges each sample at once: it reacts
    w.assurance = a
    out = w.finish(0.3)
    assert [v.t_end for v in w.monitor.closed] == [0.1, 0.3]
    assert out["first_assumption_breach"].startswith("t = 0.20 s until t = 0.30 s: Assumption 2 failed")


def test_at_rest_is_relative_to_the_human():
    """‖u_i − v̂_h‖ (not ‖u_i‖, nor ‖u_i + v̂_h‖): a robot that keeps pace with the human 3 m from
    its goal never closes the gap (a deadlock); one standing while the human walks is moving
    relative to the formation."""
    s = load_scenario("paper-sim-consistent", {"monitor.stuck_time": 1.0})
    w = RunWatch(s, ROBUST, [].append)
    vh = np.array([0.5, 0.0])
    for t in (0.0, 1.0, 2.0):
        w.sample(t + 0.05, t, np.array([[0.5, 0.0], [0.0, 0.0]]), vh, np.array([3.0, 3.0]))
    assert [e["robot"] for e in w.stuck.events] == [0] and list(w.stuck.since) == [0]


@pytest.mark.parametrize("seed", range(4))
def test_a_block_of_samples_counts_stays_as_sample_by_sample(seed):
    """StuckDetector.step_block and RunWatch.sample_block against the step-by-step calls: robots
    resting, moving and arriving in turn, stays across block edges, deadlock events at the same times."""
    rng = np.random.default_rng(seed)
    s = load_scenario("paper-sim-consistent")
    events = {"one": [], "block": []}
    watches = {k: RunWatch(s, ROBUST, events[k].append) for k in events}
    B, n = 1600, 3  # stays of 7 s (140 samples) against the default stuck_time of 5 s
    t = np.arange(B) * 0.05
    rest = rng.random((B // 140 + 1, n)) < 0.6
    speed = np.where(np.repeat(rest, 140, axis=0)[:B], 0.0, 0.5)[:, :, None] * np.ones((1, 1, 2))
    goal = np.where(rng.random((B, n)) < 0.02, 0.1, 3.0)
    vh = np.zeros((B, n, 2))
    for k in range(B):
        watches["one"].sample(t[k] + 0.05, t[k], speed[k], vh[k], goal[k])
    for a in range(0, B, 64):
        watches["block"].sample_block(t[a:a + 64] + 0.05, t[a:a + 64], speed[a:a + 64], vh[a:a + 64], goal[a:a + 64])
    assert events["one"] and events["one"] == events["block"]
    assert watches["one"].stuck.since == watches["block"].stuck.since
    assert watches["one"].stuck.reported == watches["block"].stuck.reported
