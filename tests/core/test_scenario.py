"""Scenario validation: every bad input of the core issue is refused with file, key, value and rule."""

import textwrap

import pytest

from analysis.scenario import ScenarioError, load_scenario, parse_set, preset_names

BASE = textwrap.dedent("""
    name = "t"
    dt = 0.05
    duration = 5.0
    law = "robust"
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
    initial = [[-1.3, 3.57], [-3.57, -1.3], [1.3, -3.57], [3.57, 1.3]]
    offsets = [[0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [3.0, 0.0]]
    [human]
    start = [0.0, 0.0]
    waypoints = [{ position = [5.0, 0.0], speed = 0.5, wait = 1.0 }]
    [noise]
    sigma_x2 = 0.01
    sigma_y2 = 0.01
""")


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_presets_load():
    names = preset_names()
    assert {"paper-sim", "paper-experiment", "paper-sim-consistent"} <= set(names)
    for n in names:
        s = load_scenario(n)
        assert s.n_robots == 4


def test_base_is_valid(tmp_path):
    s = load_scenario(write(tmp_path, BASE))
    assert s.R == pytest.approx(29.0) and s.human_path.times[-1] == pytest.approx(11.0)


@pytest.mark.parametrize("old,new,key,rule", [
    ("d_s = 2.1", "d_s = 2.1\nbogus = 1", "barrier.bogus", "unknown key"),
    ("delta = 3.0\n", "", "barrier.delta", "missing"),
    ("R_s = 6.0", 'R_s = "six"', "barrier.R_s", "expected float"),
    ("R0 = 30.0", "R0 = -30.0", "workspace.R0", "0 < R0 ≤ 1e5"),
    ("r_a = 1.0", "r_a = 0.0", "workspace.r_a", "0 < r_a"),
    ("R0 = 30.0", "R0 = 1e12", "workspace.R0", "0 < R0 ≤ 1e5"),
    ("dt = 0.05", "dt = 1e-13", "dt", "1e-4 ≤ dt ≤ 10"),
    ("d_s = 2.1", "d_s = 2.0", "barrier.d_s", "d_s > 2 r_a"),
    ("R_z = 3.0", "R_z = 6.0", "barrier.R_z", "R_z < R_s"),
    ("delta = 3.0", "delta = 0.5", "barrier.delta", "1 ≤ δ"),
    ("[[-1.3, 3.57],", "[[-1.3, 35.0],", "robots.initial[0]", "outside W_c"),
    ("[3.57, 1.3]]\noff", "[-1.3, 4.5]]\noff", "robots.initial", "closer than d_s"),
    ("[3.57, 1.3]]\noff", "[20.0, 1.3]]\noff", "robots.initial", "not connected"),
    ("position = [5.0, 0.0]", "position = [45.0, 0.0]", "human.waypoints", "inside W_c"),
    ("sigma_x2 = 0.01", "sigma_x2 = -0.01", "noise.sigma_x2", "0 ≤ σ²"),
    ("sigma_x2 = 0.01", "sigma_x2 = 1000.0", "noise.sigma_x2", "R_robust"),
    ('law = "robust"', 'law = "fast"', "law", "one of"),
    ("speed = 0.5", "speed = -0.5", "human.waypoints[0].speed", "0 < speed"),
    ("speed = 0.5", "speed = 1e308", "human.waypoints[0].speed", "0 < speed ≤ 100"),
])
def test_bad_values_are_refused_with_file_key_value_rule(tmp_path, old, new, key, rule):
    text = BASE.replace(old, new, 1)
    assert text != BASE
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert str(path) in msg and key in msg and rule in msg, msg


def test_human_start_outside(tmp_path):
    path = write(tmp_path, BASE.replace("start = [0.0, 0.0]", "start = [31.0, 0.0]"))
    with pytest.raises(ScenarioError, match="human"):
        load_scenario(path)


def test_robot_too_close_to_human(tmp_path):
    path = write(tmp_path, BASE.replace("start = [0.0, 0.0]", "start = [-1.0, 2.5]"))
    with pytest.raises(ScenarioError, match="closer than d_s"):
        load_scenario(path)


def test_set_overrides_and_unknown_key(tmp_path):
    s = load_scenario(write(tmp_path, BASE), parse_set(["noise.sigma_x2=0.2", "control.gain=2"]))
    assert s.get("noise.sigma_x2") == 0.2 and s.get("control.gain") == 2.0
    with pytest.raises(ScenarioError, match=r"^--set noise\.sigma=0\.2: noise\.sigma = 0\.2: unknown key"):
        s.with_overrides(parse_set(["noise.sigma=0.2"]))  # the --set is named, not the file
    with pytest.raises(ScenarioError, match="d_s > 2 r_a"):
        s.with_overrides({"barrier.d_s": 1.5})


def test_trajectory_file(tmp_path):
    (tmp_path / "walk.csv").write_text("t,x,y\n0,0,0\n10,5,0\n20,5,5\n")
    text = BASE.replace('waypoints = [{ position = [5.0, 0.0], speed = 0.5, wait = 1.0 }]', 'trajectory = "walk.csv"')
    s = load_scenario(write(tmp_path, text))
    pos, vel = s.human_path.state(15.0)
    assert pos.tolist() == pytest.approx([5.0, 2.5]) and vel.tolist() == pytest.approx([0.0, 0.5])
    (tmp_path / "walk.csv").write_text("t,x,y\n0,0,0\n10,5,0\n5,5,5\n")
    with pytest.raises(ScenarioError, match="increase strictly"):
        load_scenario(tmp_path / "s.toml")
    (tmp_path / "walk.csv").write_text("t,x,y\n0,0,0\n10,five,0\n")
    with pytest.raises(ScenarioError, match="three numbers"):
        load_scenario(tmp_path / "s.toml")


def test_unknown_preset_lists_presets():
    with pytest.raises(ScenarioError, match="paper-sim"):
        load_scenario("no-such-scenario")


def test_invalid_toml(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "name = \n"))
