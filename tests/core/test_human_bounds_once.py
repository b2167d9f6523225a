"""The active–passive estimator's certified e_x, e_v (`analysis.estimators.human_bounds`) are
computed once per process for equal numbers (the stack, the margin budget and the report of
one run each ask for them): the kept result is the one a fresh computation gives, and a
scenario that differs in any input gets its own."""

import numpy as np

from analysis.estimators import active_passive_config, human_bounds
from analysis.scenario import load_scenario
from estimation import human_error_bounds


def _fresh(name: str, overrides: dict | None = None):
    """e_x, e_v computed here from the scenario's numbers, with no cache in between."""
    sc = load_scenario(name, overrides or {})
    cfg = active_passive_config(sc.data)
    pts, ts = sc.human_path.points, sc.human_path.times
    v = np.diff(pts, axis=0) / np.diff(ts)[:, None]
    jumps = np.diff(np.vstack([[0.0, 0.0], v, [0.0, 0.0]]), axis=0)  # at rest before the start and after the end
    ws, dt = sc.data["workspace"], sc.get("dt")
    b = human_error_bounds(cfg, pts[0] + sc.offsets, pts[0], dt, sc.get("noise.delta_p"), sc.get("noise.delta_v"),
                           ws["x0"], ws["R0"], np.linalg.norm(v, axis=1).max(), 0.0,
                           estimator_origin=ws["x0"], velocity_jumps=jumps, jump_spacing=np.diff(ts).min())
    return b.e_x, b.e_v


def _kept(name: str, overrides: dict | None = None):
    sc = load_scenario(name, overrides or {})
    return human_bounds(sc.data, sc.human_path, sc.offsets, sc.get("dt"))


def test_the_kept_bounds_are_a_fresh_computations_and_asked_again_the_same_object():
    first = _kept("paper-sim")
    assert (first.e_x, first.e_v) == _fresh("paper-sim")
    assert _kept("paper-sim") is first


def test_a_scenario_that_differs_in_one_number_gets_its_own_bounds():
    base = _kept("paper-sim")
    doubled = {"noise.delta_p": 2 * load_scenario("paper-sim").get("noise.delta_p")}
    wider = _kept("paper-sim", doubled)
    assert wider is not base and wider.e_x > base.e_x
    assert (wider.e_x, wider.e_v) == _fresh("paper-sim", doubled)
    other = _kept("paper-sim-consistent")
    assert (other.e_x, other.e_v) == _fresh("paper-sim-consistent") != (base.e_x, base.e_v)
