"""The flight commands' inputs and messages (issue 21): each bad value is exit 2 with a line naming
the argument and the rule, never a traceback; a southern or western origin parses; a refused `fly`
leaves no --out behind; the leader line reads as a path, not a speed; px4-homes follows --set."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.scenario import ScenarioError

import analysis.cli as cli
from analysis.metrics import safety_summary
from analysis.scenario import load_scenario, load_trajectory_csv
from flight.failsafe import leader_speed_check, retreat_command
from flight.leader import parse_leader
from flight_helpers import HERE

SCENARIO = str(HERE / "formation4.toml")


@pytest.mark.parametrize("argv, words", [
    (["px4-homes", SCENARIO, "--origin", "47,8,1e308"], "--origin"),
    (["px4-homes", SCENARIO, "--origin", "47,8,488", "--build", "{tmp}/no-such-build"], "no such folder"),
    (["px4-homes", SCENARIO, "--origin", "47,8,488", "--build", "{tmp}"], "no bin/px4 in it"),
    (["sim-vehicles", "1", "--seed", "-1"], "--seed -1: must be ≥ 0"),
    (["fly", SCENARIO, "--origin", "47,8,1e308", "--vehicle", "udpin://127.0.0.1:24990"], "flight.origin"),
    (["fly", SCENARIO, "--set", "flight.system_ids=[1, 1, 2, 3]"] + ["--vehicle", "udpin://127.0.0.1:24990"] * 4,
     "flight.system_ids = [1, 1, 2, 3]: a list of distinct MAVLink system ids"),
    (["fly", SCENARIO, "--set", "flight.system_ids=[1, 2]"] + ["--vehicle", "udpin://127.0.0.1:24990"] * 4,
     "flight.system_ids = [1, 2]: expected 4 ids, one per vehicle"),
    (["fly", SCENARIO, "--set", "flight.leader_system_id=2"] + ["--vehicle", "udpin://127.0.0.1:24990"] * 4,
     "flight.leader_system_id = 2: a MAVLink system id 1..254 no vehicle uses"),
])
def test_flight_command_lines_are_exit_2_naming_the_argument(argv, words, tmp_path, capsys):
    code = cli.main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert code == cli.EXIT_INPUT and words in err and "Traceback" not in err, err
    assert "nan" not in capsys.readouterr().out.lower()


def test_px4_homes_prints_no_home_for_an_origin_it_cannot_convert(capsys):
    assert cli.main(["px4-homes", SCENARIO, "--origin", "47,8,1e308"]) == cli.EXIT_INPUT
    assert "PX4_HOME_LAT" not in capsys.readouterr().out


def test_px4_homes_places_the_instances_of_a_scenario_changed_by_set(capsys):
    assert cli.main(["px4-homes", SCENARIO, "--origin", "0,0,0"]) == 0
    plain = capsys.readouterr().out
    moved = "robots.initial=[[-4.13, 7.89], [-9.87, -7.89], [0.89, -2.87], [-14.89, 2.87]]"  # 3 m east
    assert cli.main(["px4-homes", SCENARIO, "--origin", "0,0,0", "--set", moved]) == 0
    text = capsys.readouterr().out
    assert text != plain and "robot 0 at x = (-4.13, 7.89) m" in text
    lon = [float(t.split("PX4_HOME_LON=")[1].split()[0]) for t in (plain, text)]
    assert lon[1] - lon[0] == pytest.approx(3.0 / 111319.49, rel=1e-3)  # 3 m east at the equator (111.32 km/°)


@pytest.mark.parametrize("command", ["fly", "sim-vehicles", "px4-homes"])
def test_a_southern_western_origin_parses_without_an_equals_sign(command):
    first = {"fly": [SCENARIO, "--vehicle", "udpin://127.0.0.1:24990"], "sim-vehicles": ["1"],
             "px4-homes": [SCENARIO]}[command]
    args = cli.build_parser().parse_args([command, *first, "--origin", "-33.86,151.2,0"])
    assert args.origin == "-33.86,151.2,0"
    args = cli.build_parser().parse_args([command, *first, "--origin", "-33.86,-151.2,-5"])
    assert args.origin == "-33.86,-151.2,-5"


def test_a_refused_fly_leaves_no_out_folder_it_created(tmp_path, capsys):
    out = tmp_path / "new-out"
    # three URLs for four robots: refused before anything connects
    argv = ["fly", SCENARIO, "--out", str(out)] + ["--vehicle", "udpin://127.0.0.1:24990"] * 3
    assert cli.main(argv) == cli.EXIT_INPUT
    assert "3 --vehicle URL(s) for a scenario of 4 robots" in capsys.readouterr().err
    assert not out.exists()
    mine = tmp_path / "mine"
    mine.mkdir()  # the user's own (empty) folder is theirs: left in place
    assert cli.main(["fly", SCENARIO, "--out", str(mine)] + ["--vehicle", "udpin://127.0.0.1:24990"] * 3) == 2
    assert mine.is_dir()


def test_the_leader_line_names_points_and_duration_not_a_speed(tmp_path):
    f = tmp_path / "walk.csv"
    f.write_text("t,x,y\n" + "".join(f"{t},{t},0\n" for t in (0, 10, 20, 30, 40, 50, 97.1)))
    text = parse_leader(f"trajectory:{f}", load_scenario(SCENARIO)).describe()
    assert text == f"trajectory {f}: 7 points over 97.1 s"


def test_a_leader_path_jumping_10_5_m_in_0_05_s_is_refused_and_a_fast_one_fails_the_preflight_check(tmp_path):
    """A jump of 10.5 m in 0.05 s (210 m/s) is a broken file, refused where it is read, naming the
    rows and the speed; a path merely faster than the followers' speed limit is a failing check."""
    f = tmp_path / "jump.csv"
    f.write_text("t,x,y\n0,-10,0\n3,-10,0\n3.05,0.5,0\n9,0.5,0\n")
    with pytest.raises(ScenarioError) as err:
        load_trajectory_csv(f, "--leader")
    assert "rows 2–3" in str(err.value) and "210 m/s" in str(err.value)
    run = tmp_path / "run.csv"
    run.write_text("t,x,y\n0,-10,0\n3,-10,0\n6,0.5,0\n9,0.5,0\n")  # 10.5 m in 3 s: 3.5 m/s
    check = leader_speed_check(load_trajectory_csv(run, "--leader"), 1.5)
    assert not check.ok and "10.5 m in 3 s from t = 3 s (3.5 m/s)" in check.detail, check.detail
    walk = tmp_path / "walk.csv"
    walk.write_text("t,x,y\n0,-10,0\n7,0.5,0\n")  # 1.5 m/s: the followers can keep up, exactly
    assert leader_speed_check(load_trajectory_csv(walk, "--leader"), 1.5).ok
    faster = tmp_path / "faster.csv"
    faster.write_text("t,x,y\n0,-10,0\n6.99,0.5,0\n")  # 1.502 m/s: just above
    assert not leader_speed_check(load_trajectory_csv(faster, "--leader"), 1.5).ok


def test_stuck_robots_counts_robots_not_episodes():
    stuck = ["robot 0 at rest 3.00 m from its goal since t = 4.1 s", "robot 2 at rest 1.20 m from its goal since "
             "t = 5.0 s", "robot 0 at rest 2.50 m from its goal since t = 12.0 s"]
    m = safety_summary({"stuck": stuck})
    assert m["stuck_robots"] == 2 and m["stuck"] == stuck


def test_the_retreat_leaves_along_the_measured_direction_only_inside_the_distance():
    x = np.array([[0.0, 0.0], [10.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
    z_h = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    u, back = retreat_command(x, z_h, d_s_h=5.0, speed=2.0, fallback=np.array([[0, 1], [0, 1], [0, 1], [0, -3.0]]))
    # robot 0: 1 m east of it → west at 2 m/s; robot 1: 10 m away → hold; robot 2: exactly 5 m → outside, hold;
    # robot 3: on the measurement → along its fallback (south)
    np.testing.assert_allclose(u, [[-2.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, -2.0]])
    assert back.tolist() == [True, False, False, True]
    u, back = retreat_command(x, np.full((4, 2), np.nan), 5.0, 2.0, np.zeros((4, 2)))
    assert not back.any() and np.all(u == 0.0)  # no human measurement: brake, do not guess


def test_a_non_finite_metric_is_written_as_null_with_its_reason(tmp_path):
    """The flight's metrics writer: NaN/inf anywhere (nested too) become null, each named in
    null_reasons, and the file is strict JSON (JavaScript's JSON.parse reads it)."""
    import json

    from flight.runtime import _json_safe, write_metrics

    reasons: dict = {}
    clean = _json_safe({"max_x": np.float64("nan"), "per_robot": np.array([1.5, np.inf]), "ok": np.bool_(True),
                        "n": np.int64(3)}, "", reasons)
    assert clean == {"max_x": None, "per_robot": [1.5, None], "ok": True, "n": 3}
    assert set(reasons) == {"max_x", "per_robot[1]"} and "nan" in reasons["max_x"]
    write_metrics(tmp_path / "metrics.json", clean | {"null_reasons": reasons})
    json.loads((tmp_path / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    with pytest.raises(ValueError):  # the writer refuses what slipped past: never a NaN on disk
        write_metrics(tmp_path / "bad.json", {"x": float("nan")})
    assert not (tmp_path / "bad.json").exists()
