"""The certificate's scope names only what applies to the scenario verified: the estimation errors
of Theorem 4 only where Theorem 4 is verified, the path between the listed human positions only
where the human leaves them, the interconnected system only for a team."""

import numpy as np

from analysis.certify.certify import default_human_positions, scope, _error_bounds
from analysis.scenario import load_scenario

LONE_AT_REST = {"robots.initial": [[0, 5]], "robots.offsets": [[0, 3]], "human.waypoints": []}


def _scope(name, law, overrides=None, H=None):
    sc = load_scenario(name, overrides or {})
    H = default_human_positions(sc) if H is None else H
    return scope(sc, law, H, "test", _error_bounds(sc, None, None))


def test_a_lone_robot_with_the_human_at_rest_leaves_out_only_the_edge_cells():
    s = _scope("paper-sim", "nominal", LONE_AT_REST)
    assert "Theorem 4" not in s["theorems"]
    assert s["not_verified"] == ["cells meeting the edge of V_i's domain (status edge): counted as unproved"]
    assert "e_x" not in s["errors"] and "Theorem 4" not in s["errors"]


def test_a_team_around_a_walking_human_leaves_out_the_path_and_the_interconnected_system():
    s = _scope("paper-sim", "robust")
    eb = _error_bounds(load_scenario("paper-sim"), None, None)
    assert f"e_x = {eb.e_x:.4g} m" in s["errors"] and f"e_v = {eb.e_v:.4g} m/s" in s["errors"]
    assert len(s["not_verified"]) == 3
    assert s["not_verified"][0].startswith("human positions other than those listed")
    assert s["not_verified"][1].startswith("the interconnected system")


def test_a_human_at_rest_away_from_the_listed_position_is_named_as_not_verified():
    s = _scope("paper-sim", "nominal", LONE_AT_REST, H=np.array([[1.0, 0.0]]))
    assert s["not_verified"][0].startswith("human positions other than those listed")
    assert len(s["not_verified"]) == 2  # no team
