"""The crossing preset, where the QP filter's barrier rows bind, and the two metrics that say
how much: qp_active_fraction (share of steps where a barrier row (2)/(8) moves the command by
more than 1e-6 m/s) and qp_max_correction (the largest such change, m/s).  Clipping to the
speed limit alone never counts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis.compare import compare
from analysis.scenario import load_scenario
from safety import BarrierParams, QPFilter


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    out = tmp_path_factory.mktemp("crossing")
    scenario = load_scenario("crossing", {"duration": 12.0})
    return out, compare(scenario, ["robust", "robust+qp", "qp"], [1, 2], out)


def test_the_filter_binds_on_crossing_and_changes_the_trajectories(crossing):
    out, result = crossing
    for run in result["runs"]["robust+qp"]:
        assert run["qp_active_fraction"] > 0.05 and run["qp_max_correction"] > 0.05
        assert run["completed"] and run["safe"]
    for run in result["runs"]["robust"]:  # no filter: nothing to count, and said so (None, not 0)
        assert run["qp_active_fraction"] is None and run["qp_max_correction"] is None
    from analysis.log import read_log

    _, plain = read_log(out / "robust" / "seed-1" / "log")
    _, filtered = read_log(out / "robust+qp" / "seed-1" / "log")
    apart = np.linalg.norm(plain["x_true"] - filtered["x_true"], axis=-1).max()
    assert apart > 0.1, apart  # the same seed and noise, different trajectories
    stored = json.loads((out / "robust+qp" / "seed-2" / "metrics.json").read_text())
    assert stored["qp_active_fraction"] == result["runs"]["robust+qp"][1]["qp_active_fraction"]
    assert (out / "compare.png").stat().st_size > 0


def _one_robot_filter(speed_limit=None):
    p = BarrierParams(R=29.0, x0=(0.0, 0.0), d_s=4.0, R_z=9.0, R_s=12.0, delta=3.0)
    return QPFilter(p, mode="centralized", backend="osqp", gamma=1.0, speed_limit=speed_limit, e_v=0.5)


def test_the_barrier_deficit_is_the_distance_to_the_human_row():
    """One robot 5 m east of the human, its law heading west at 3 m/s: the human row (8),
    robust over ‖v_h − v̂_h‖ ≤ e_v, written out here from its definition
    2p·u ≥ −γh + 2p·v̂_h + 2e_v‖p‖, p = x − x_h, h = ‖p‖² − d_s²; the change the filter makes
    is the distance from u_law to that half-plane, which the record states (tight: the
    projection onto one half-plane moves the command by exactly that)."""
    x, xh, vh, u_law = np.array([[5.0, 0.0]]), np.array([0.0, 0.0]), np.array([0.2, 0.0]), np.array([[-3.0, 0.0]])
    u, info = _one_robot_filter().filter(x, xh, vh, u_law)
    p = x[0] - xh
    h = p @ p - 4.0**2
    a, b = 2 * p, -1.0 * h + 2 * p @ vh + 2 * 0.5 * np.linalg.norm(p)
    expected = (b - a @ u_law[0]) / np.linalg.norm(a)
    assert expected > 0.5
    rec = info.record()
    assert rec["qp_barrier_deficit"][0] == pytest.approx(expected, rel=1e-9)
    assert np.linalg.norm(u[0] - u_law[0]) == pytest.approx(expected, rel=1e-4)


def test_clipping_to_the_speed_limit_alone_is_no_barrier_binding():
    """Far from every barrier, a law above the speed limit is cut (an intervention) but no
    barrier row binds: deficit 0, so qp_active_fraction would not count the step."""
    x, xh, vh, u_law = np.array([[9.0, 0.0]]), np.array([0.0, 0.0]), np.zeros(2), np.array([[0.0, 5.0]])
    u, info = _one_robot_filter(speed_limit=1.0).filter(x, xh, vh, u_law)
    assert info.intervention > 3.0
    assert info.record()["qp_barrier_deficit"][0] == 0.0
