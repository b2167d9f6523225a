"""Runtime assurance (analysis.monitor.AssumptionWatch) and the margin budget (analysis.budget).

References are independent of the code they check: Assumption 2's connectivity against
scipy's connected components, ρ₁ against the true own-position errors of a simulation (held
and tight), the robot–human margin against its sum written out here, the smallest offsets
against the certification checks just above and just below them."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components

from analysis.budget import margin_budget, smallest_offsets
from analysis.certify.checks import check_scenario
from analysis.cli import run_exit_code
from analysis.monitor import BoundRecord, sensing_connected
from analysis.scenario import ScenarioError, load_scenario
from analysis.simulate import simulate

REPO = Path(__file__).resolve().parents[2]
EXE = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"


def _reference_reach(x: np.ndarray, xh: np.ndarray, R_s: float) -> int:
    """Robots in a component of the graph ‖x_i − x_j‖ ≤ R_s that holds a robot within R_s of the human."""
    adj = np.linalg.norm(x[:, None] - x[None], axis=2) <= R_s
    _, label = connected_components(adj, directed=False)
    seeing = np.linalg.norm(x - xh, axis=1) < R_s
    return int(np.isin(label, label[seeing]).sum())


@pytest.mark.parametrize("seed", range(40))
def test_sensing_connectivity_matches_graph_components(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    x = rng.uniform(-15, 15, (n, 2))
    xh = rng.uniform(-15, 15, 2)
    ok, reached = sensing_connected(x, xh, 8.0)
    want = _reference_reach(x, xh, 8.0)
    assert reached == want
    assert ok == (want == n)


def test_deterministic_bound_breaks_on_one_step_and_holds_at_equality():
    rec = BoundRecord("e_x", "test", "m")
    rec.observe(0.0, np.array([0.5, 1.0]), np.array([1.0, 1.0]))  # equal to the bound: holds
    assert not rec.breached() and rec.held_fraction == 1.0
    rec.observe(0.05, np.array([1.0 + 1e-6]), np.array([1.0]))
    assert rec.breached() and rec.worst_value == pytest.approx(1.0 + 1e-6)


def test_probabilistic_bound_is_judged_by_its_rate_not_one_step():
    p = 0.99
    ok = BoundRecord("rho1", "test", "m", probability=p)
    for k in range(10000):  # exactly the claimed failure rate: no breach
        ok.observe(k, np.array([2.0 if k % 100 == 0 else 0.5]), np.array([1.0]))
    assert ok.held_fraction == pytest.approx(p) and not ok.breached()
    bad = BoundRecord("rho1", "test", "m", probability=p)
    for k in range(10000):  # four times the claimed rate over 10 000 independent steps
        bad.observe(k, np.array([2.0 if k % 25 == 0 else 0.5]), np.array([1.0]))
    assert bad.breached()


def test_exit_code_order_unsafe_then_assumption_then_stopped():
    assert run_exit_code({"safe": False, "assumption_breaches": 2, "completed": True}) == 6
    assert run_exit_code({"safe": True, "assumption_breaches": 1, "completed": True}) == 7
    assert run_exit_code({"safe": True, "assumption_breaches": 1, "completed": False, "stop_reason": "stiff"}) == 7
    assert run_exit_code({"safe": True, "assumption_breaches": 0, "completed": True}) == 0


def test_robot_human_margin_is_its_own_sum():
    s = load_scenario("paper-sim-px4")
    b = margin_budget(s)
    rho1, rt, ex = b.value("rho1"), b.value("rho_track"), b.value("e_x")
    assert b.value("d_s_h_robust") == pytest.approx(2.1 + rho1 + ex + rt, abs=1e-12)
    assert b.value("d_s_robust") == pytest.approx(2.1 + 2 * rho1 + 2 * rt, abs=1e-12)
    assert b.value("R_robust") == pytest.approx(30.0 - 1.0 - rho1 - rt, abs=1e-12)
    # the set-membership set over a held step: √2·(Δ_p + Δ_v·dt + a_max·dt²), a_max the default 10 m/s²
    assert ex == pytest.approx(math.sqrt(2) * (0.3 + 0.1 * 0.05 + 10.0 * 0.05 ** 2))
    paper = margin_budget(load_scenario("paper-sim-px4", {"barrier.human_margin": "paper"}))
    assert paper.value("d_s_h_robust") == pytest.approx(paper.value("d_s_robust"))  # the paper's reading


def _goal_check(scenario) -> bool:
    eb = scenario.human_error()
    (c,) = [c for c in check_scenario(scenario, e_x=eb.e_x) if c.name.startswith("goal clear of the human")]
    return c.passed


def test_smallest_offsets_is_where_the_checks_change():
    s = load_scenario("paper-sim-px4")
    r = smallest_offsets(s)
    assert 5.0 < r < 6.0  # the 6 m formation fits, with less than a metre to spare
    for scale, passes in ((r / 6.0 * 1.001, True), (r / 6.0 * 0.999, False)):
        off = (np.asarray(s.get("robots.offsets")) * scale).tolist()
        assert _goal_check(s.with_overrides({"robots.offsets": off})) is passes


def test_a_filter_margin_needs_the_reported_position_error():
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-sim-px4", {"vehicle.position_error_std": 0.0})
    assert "vehicle.position_error_std" in str(err.value) and "> 0" in str(err.value)


def test_rho1_from_the_vehicle_filter_holds_and_is_tight():
    """ρ₁ (P = 0.9995 per robot and step) against the true own-position errors of simulations in
    which the vehicle's reported position is exactly the modelled x + b (+ its white part)."""
    s = load_scenario("paper-sim-px4", {"duration": 60.0})
    err, rho = [], []
    for seed in (1, 2):
        a = simulate(s, seed=seed).arrays
        err.append(np.linalg.norm(a["x_true"] - a["x_hat"], axis=-1).ravel())
        rho.append(a["rho1"].ravel())
    err, rho = np.concatenate(err), np.concatenate(rho)
    assert np.mean(err <= rho) >= 0.997
    assert np.quantile(err / rho, 0.99) > 0.6  # a bound far above what it bounds is a finding
    assert s.rho1 < 0.9 < 1.34  # and well below the paper's Σ_ε-based 3·sqrt(0.2)


@pytest.mark.parametrize("law", ["robust", "robust+qp"])
def test_paper_sim_px4_is_safe_and_every_assumption_holds(law):
    for seed in (1, 4):
        m = simulate(load_scenario("paper-sim-px4"), law=law, seed=seed).metrics
        assert m["completed"] and m["safe"], m
        assert m["assumption_breaches"] == 0, m["first_assumption_breach"]
        for name, rec in m["bounds"].items():
            assert rec["held_fraction"] >= 0.997, (name, rec)
        assert m["min_human_distance"] > 2.1


def test_a_broken_certified_bound_exits_7_with_the_breach_logged(tmp_path):
    """paper-sim-consistent with the PX4 vehicle: the robots fall out of sensing range and the
    human estimate goes metres beyond the certified e_x; the run must not exit 0."""
    out = tmp_path / "px4sim"
    vehicle = REPO / "scenarios" / "vehicles" / "px4-sih.toml"
    proc = subprocess.run([EXE, "simulate", "paper-sim-consistent", "--set", f"vehicle.file={vehicle}", "--out",
                           str(out), "--no-plots", "--no-progress"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 7, proc.stderr
    assert "GUARANTEE VOID" in proc.stderr
    events = [json.loads(line) for line in (out / "log" / "events.jsonl").read_text().splitlines()]
    starts = {e["bound"] for e in events if e.get("event") == "assumption" and e["phase"] == "start"}
    assert {"sensing", "e_x"} <= starts
    ex = next(e for e in events if e.get("event") == "assumption" and e["bound"] == "e_x" and e["phase"] == "end")
    assert ex["value"] > 3 * ex["limit"] and ex["t_end"] > ex["t_start"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["assumption_breaches"] >= 2 and m["bounds"]["e_x"]["breached"]


def test_margins_command_prints_every_term_and_refuses_bad_counts():
    proc = subprocess.run([EXE, "margins", "paper-sim-px4"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for term in ("ρ₁", "ρ_track", "e_x", "e_v", "d_s,robust", "d_s,h,robust", "R_robust", "smallest ‖d_i‖"):
        assert term in proc.stdout
    bad = subprocess.run([EXE, "margins", "paper-sim-px4", "--measure", "-3"], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "--measure -3" in bad.stderr and "Traceback" not in bad.stderr


def test_critical_ratio_divides_each_distance_by_its_own_robust_distance():
    """Fig. 3's ratio with a robot–human robust distance that differs from the robots' (4 m, 5 m):
    a robot 4.4 m from the human is outside its disc (ratio 0.91), not inside the robots' (1.14)."""
    from analysis.metrics import critical_ratio

    a = {"min_dist_robot": np.array([[10.0, 4.0, 20.0]]), "min_dist_human": np.array([[4.4, 8.0, 3.6]])}
    got = critical_ratio(a, 5.0, 4.0)
    assert got[0].tolist() == pytest.approx([4.0 / 4.4, 5.0 / 4.0, 4.0 / 3.6])
    assert critical_ratio(a, 5.0)[0].tolist() == pytest.approx([5.0 / 4.4, 5.0 / 4.0, 5.0 / 3.6])
    m = simulate(load_scenario("paper-sim-px4", {"duration": 20.0})).metrics
    assert m["max_critical_ratio"] < 1.0  # safe and, per kind, outside every robust disc


def test_consistency_watch_fires_on_an_overconfident_filter_only():
    """Windowed NIS sums against χ²(2W): χ²(2) innovations of a consistent filter never alarm over
    2000 windows; innovations 3× larger in variance (a filter that thinks its error is 1.7× smaller)
    alarm, and exactly at the window whose sum first passes the quantile."""
    from scipy.stats import chi2

    from analysis.monitor import NIS_FALSE_ALARM, NIS_WINDOW, AssumptionWatch

    rng = np.random.default_rng(8)
    events = []
    ok = AssumptionWatch(events.append, 12.0, None, 0.0, False, False, None, watch_sensing=False)
    for k in range(2000 * NIS_WINDOW):
        ok.sample_nis(0.05 * k, rng.chisquare(2, size=3))
    assert ok.finish(100.0)["assumption_breaches"] == 0 and not events
    bad = AssumptionWatch(events.append, 12.0, None, 0.0, False, False, None, watch_sensing=False)
    sums = []
    for k in range(40 * NIS_WINDOW):
        nis = 3.0 * rng.chisquare(2, size=3)
        bad.sample_nis(0.05 * k, nis)
        sums.append(nis)
    out = bad.finish(100.0)
    assert out["assumption_breaches"] >= 1 and events[0]["bound"] == "consistency"
    limit = chi2.ppf(1.0 - NIS_FALSE_ALARM, 2 * NIS_WINDOW)
    per_window = np.array(sums).reshape(-1, NIS_WINDOW, 3).sum(axis=1)
    first = int(np.flatnonzero((per_window > limit).any(axis=1))[0])
    assert events[0]["t_start"] == pytest.approx(0.05 * ((first + 1) * NIS_WINDOW - 1))


def test_a_set_that_weakens_a_fitted_term_is_named_and_one_that_strengthens_is_not():
    from analysis.budget import weakened_terms

    base = load_scenario("paper-sim-px4")
    lines = weakened_terms(base, {"vehicle.wander_std": 0.1, "vehicle.position_error_std": [0.3, 0.2],
                                  "noise.delta_p": 0.1, "control.gain": 2.0})
    assert len(lines) == 2
    assert lines[0].startswith("--set vehicle.wander_std=0.1") and "ρ_track" in lines[0]
    assert lines[1].startswith("--set noise.delta_p=0.1") and "e_x" in lines[1]


def test_a_human_set_contradicted_by_its_samples_is_a_breach():
    """The set-membership estimator's own flag (a step's samples contradicted the set, which would
    be empty) is an assumption breach, worded, counted, and exit 7; a consistent step is none."""
    from analysis.monitor import AssumptionWatch

    events = []
    w = AssumptionWatch(events.append, 12.0, None, 0.0, False, False, None, watch_sensing=False)
    w.sample_human_set(1.0, {"consistent": True})
    w.sample_human_set(1.05, None)  # another estimator: nothing to watch
    assert not events
    w.sample_human_set(2.0, {"consistent": False})
    out = w.finish(3.0)
    assert out["assumption_breaches"] == 1 and events[0]["bound"] == "human_set"
    assert "emptied" in events[0]["message"] and events[0]["t_start"] == 2.0
    assert run_exit_code({"safe": True, "completed": True, **out}) == 7


def test_a_worst_case_rho1_exceeded_once_is_a_counted_breach():
    """With the paper's constant margin on an integrator, ρ₁ is a worst case: one robot-step beyond
    it opens an episode that counts in assumption_breaches (not only a 'breached' row of the table)."""
    from analysis.monitor import AssumptionWatch

    events = []
    w = AssumptionWatch(events.append, 12.0, None, 0.0, True, False, None, watch_sensing=False)
    x = np.array([[0.0, 0.0], [5.0, 0.0]])
    w.sample(0.0, x, np.zeros(2), x_hat=x + [[0.5, 0.0], [0.0, 0.0]], rho1=np.full(2, 1.0))
    w.sample(0.05, x, np.zeros(2), x_hat=x + [[1.2, 0.0], [0.0, 0.0]], rho1=np.full(2, 1.0))
    out = w.finish(0.1)
    assert out["assumption_breaches"] == 1 and out["bounds"]["rho1"]["breached"]
    assert events[0]["bound"] == "rho1" and events[0]["value"] == pytest.approx(1.2)
