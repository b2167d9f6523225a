"""Every estimator, law and filter is translation invariant, as the paper's equations are:
shifting the workspace, the robots and the human's path by the same vector (1e3 m, 1e6 m)
gives the same run to 1e-6 relative (issue 12: the active–passive estimator's leaks used
to pull its estimates toward the world origin, which left the barriers' domain at +1 km)."""

import numpy as np
import pytest

from analysis.scenario import load_scenario
from analysis.simulate import simulate

METRICS = ("min_interrobot_distance", "min_human_distance", "mean_goal_error_last_20pct", "max_radius",
           "max_own_estimation_error", "max_human_position_error", "max_human_velocity_error")


def shifted(name: str, d: float, overrides: dict):
    """The preset with every position moved by (d, d): written out here, key by key."""
    data = load_scenario(name).data
    move = lambda p: [p[0] + d, p[1] + d]  # noqa: E731
    shift = {"workspace.x0": move(data["workspace"]["x0"]),
             "robots.initial": [move(p) for p in data["robots"]["initial"]],
             "human.start": move(data["human"]["start"]),
             "human.waypoints": [{**w, "position": move(w["position"])} for w in data["human"]["waypoints"]]}
    return load_scenario(name, {**shift, **overrides})


def run(name: str, law: str, d: float, overrides: dict) -> dict:
    r = simulate(shifted(name, d, overrides), law=law, seed=3)
    assert r.completed, r.outcome.get("message")
    return {k: r.metrics[k] for k in METRICS}


@pytest.mark.parametrize("name, law, overrides", [
    ("paper-sim-consistent", "robust", {}),
    ("paper-sim-consistent", "nominal", {}),
    ("paper-sim-consistent", "robust+qp", {"qp.mode": "centralized"}),
    ("paper-sim-consistent", "qp", {}),
    ("paper-sim-consistent", "robust", {"estimation.human": "lowpass"}),
    ("paper-sim-px4", "robust", {}),  # the lag vehicle, its filter and the wander compensation
    ("paper-experiment", "robust", {}),
])
def test_a_shifted_world_gives_the_same_run(name, law, overrides):
    overrides = {"duration": 15.0, **overrides}
    base = run(name, law, 0.0, overrides)
    for d in (1e3, 1e6):
        moved = run(name, law, d, overrides)
        for key in METRICS:
            assert moved[key] == pytest.approx(base[key], rel=1e-6, abs=1e-9), (d, key)


def test_far_from_the_origin_the_human_estimate_stays_unbiased():
    """At +9.9e6 m (near the largest coordinate a scenario may hold, 1e7 m) the estimate of the human is as
    good as at the origin: errors of a few Δ_p, not kilometres."""
    far = simulate(shifted("paper-sim-consistent", 9.9e6, {"duration": 15.0}), law="robust", seed=3)
    assert far.completed and far.metrics["max_human_position_error"] < 1.0
    assert far.metrics["mean_goal_error_last_20pct"] < 1.0
