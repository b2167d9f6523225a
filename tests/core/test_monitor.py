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
