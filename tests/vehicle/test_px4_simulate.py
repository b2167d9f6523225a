"""simulate with the vehicle model identified from real PX4 SIH data: the robust laws safe,
the own-position estimate within its bound, the lag-aware checks, and what the paper's
integrator assumptions do to the same vehicle."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.scenario import load_scenario
from analysis.simulate import simulate

PX4 = {"vehicle.file": "vehicles/px4-sih.toml"}


@pytest.mark.parametrize("law", ["robust", "robust+qp"])
def test_paper_sim_consistent_with_the_identified_vehicle_is_safe(law):
    """The issue's check: zero violations and ‖x − x̂‖ ≤ ρ₁ at ≥ 99 % of the steps (the filter is
    the vehicle model's own; the setpoints are held per sample, as in flight)."""
    r = simulate(load_scenario("paper-sim-consistent", PX4), law=law, seed=2)
    m = r.metrics
    assert m["completed"] and m["safe"] and m["safety_violations"] == 0, m.get("stop_message")
    assert m["margin_held_fraction"] >= 0.99
    assert m["min_interrobot_distance"] > 2.1 and m["min_human_distance"] > 2.1


def test_the_paper_filter_on_the_same_vehicle_breaks_its_margin():
    """(26) as printed on the identified vehicle: the estimate drifts metres past ρ₁ (what the
    px4-sih flight robust1 showed: 5 m, margin held 44 % of the steps)."""
    s = load_scenario("paper-sim-consistent", {**PX4, "estimation.kalman.prediction": "command"})
    m = simulate(s, law="robust", seed=2).metrics
    assert m["max_own_estimation_error"] > 2.0 and m["margin_held_fraction"] < 0.9


def test_far_from_the_leader_gain_brings_the_formation_back():
    """A lagging, wandering vehicle behind its goal feels only the flat V_i0 (∇ ≈ 0.01 m/s per
    metre): at the paper's gain 1 the formation trails by metres; control.gain = 5 brings it in."""
    goal = {}
    for gain in (1.0, 5.0):
        s = load_scenario("paper-sim-consistent", {**PX4, "control.gain": gain, "duration": 60.0})
        goal[gain] = simulate(s, law="nominal", seed=1).metrics["mean_goal_error_last_20pct"]
    assert goal[1.0] > 2.0 and goal[5.0] < 0.4 * goal[1.0]


def test_an_integrator_scenario_simulates_exactly_as_before_the_vehicle_model():
    """No [vehicle] table: the paper's integrator; the vehicles' random stream is apart from the
    measurements', so adding the model layer changed nothing for the paper presets."""
    s = load_scenario("paper-sim-consistent", {"duration": 5.0})
    a = simulate(s, law="robust", seed=4).arrays
    b = simulate(s.with_overrides({"vehicle.model": "integrator"}), law="robust", seed=4).arrays
    np.testing.assert_array_equal(a["x_true"], b["x_true"])
