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
    # set-membership: the latest box (Δ_p) widened over one held step by Δ_v·dt and a_max·dt², per coordinate
    dp, dv, dt, a = (s.get(k) for k in ("noise.delta_p", "noise.delta_v", "dt", "human.accel_max"))
    assert ex == pytest.approx(math.sqrt(2) * (dp + dv * dt + a * dt ** 2), rel=1e-12)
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
