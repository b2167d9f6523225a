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
from analysis.certify.vehicle_checks import vehicle_checks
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


@pytest.mark.parametrize("law", ["robust", "robust+qp"])
def test_paper_sim_px4_is_safe_and_every_assumption_holds(law):
    """The PX4 preset passes every pre-flight check of its vehicle, and its runs are safe, converge
    (gain 5 against the vehicle's lag and wander: mean goal error < 1.5 m; gain 1 leaves metres) and
    keep every assumption and bound the guarantee rests on.  Among them ρ₁ (P = 0.9995 per robot and
    step) of the vehicle's own filter, against the true own-position errors of runs in which the
    vehicle's reported position is exactly the modelled x + b (+ its white part): it holds, and it
    is tight (a bound far above what it bounds is a finding)."""
    s = load_scenario("paper-sim-px4")
    assert all(c.passed for c in vehicle_checks(s, law, flight=True))
    assert s.rho1 < 0.9 < 1.34  # well below the paper's Σ_ε-based 3·sqrt(0.2)
    err, rho = [], []
    for seed in (1, 4):
        r = simulate(s, law=law, seed=seed)
        err.append(np.linalg.norm(r.arrays["x_true"] - r.arrays["x_hat"], axis=-1).ravel())
        rho.append(r.arrays["rho1"].ravel())
        m = r.metrics
        assert m["completed"] and m["safe"], m
        assert m["assumption_breaches"] == 0, m["first_assumption_breach"]
        for name, rec in m["bounds"].items():
            assert rec["held_fraction"] >= 0.997, (name, rec)
        assert m["min_human_distance"] > 2.1
        assert m["margin_held_fraction"] >= 0.99 and m["mean_goal_error_last_20pct"] < 1.5
    err, rho = np.concatenate(err), np.concatenate(rho)
    assert np.mean(err <= rho) >= 0.997
    assert np.quantile(err / rho, 0.99) > 0.6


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


def test_every_vehicle_or_noise_set_is_judged_after_any_other_and_under_the_law_given():
    """A --set of another key before it does not end the search; the terms are the given law's (the
    nominal law's robust distances are d_s itself, which no noise moves); every smaller term named."""
    from analysis.budget import weakened_terms

    base = load_scenario("paper-sim-px4")
    (line,) = weakened_terms(base, {"control.gain": 2.0, "noise.delta_v": 0.01})
    ref, changed = margin_budget(base), margin_budget(base.with_overrides({"noise.delta_v": 0.01}))
    assert line == ("--set noise.delta_v=0.01 (was 0.1) weakens the margins: "
                    f"e_x {ref.value('e_x'):.3g} → {changed.value('e_x'):.3g}, "
                    f"e_v {ref.value('e_v'):.3g} → {changed.value('e_v'):.3g}, "
                    f"d_s,h,robust {ref.value('d_s_h_robust'):.3g} → {changed.value('d_s_h_robust'):.3g}")
    (nominal,) = weakened_terms(base, {"noise.delta_v": 0.01}, law="nominal")
    assert "e_v" in nominal and "d_s,h,robust" not in nominal
    # a scenario whose own law is nominal, judged for the robust law: both budgets are the robust law's
    assert weakened_terms(load_scenario("paper-sim-px4", {"law": "nominal"}), {"noise.delta_v": 0.01},
                          law="robust") == [line]


def test_the_dry_run_prints_the_budget_then_a_warning_per_weakening_set_or_that_none_weakens():
    from analysis.budget import preflight_budget_text, weakened_terms

    base = load_scenario("paper-sim-px4", {"law": "nominal"})  # flown with the robust law: its budget is printed
    weak = {"noise.delta_v": 0.01}
    flown = base.with_overrides(weak)
    assert margin_budget(flown, "robust").table() != margin_budget(flown).table()
    table = margin_budget(flown, "robust").table()
    assert preflight_budget_text(flown, "robust") == table  # no overrides named: the table alone
    assert preflight_budget_text(flown, "robust", weak) == table  # nothing to compare against without the base
    assert preflight_budget_text(flown, "robust", weak, base) == "\n".join(
        [table] + [f"warning: {w}" for w in weakened_terms(base, weak, "robust")])
    stronger = {"noise.delta_v": 0.2}
    assert preflight_budget_text(base.with_overrides(stronger), "robust", stronger, base) == "\n".join(
        [margin_budget(base.with_overrides(stronger), "robust").table(), "no --set weakens a margin term"])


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


# --- unit tests pinned by mutation testing (`make mutation`): each catches a class of real bug ---------
from types import SimpleNamespace  # noqa: E402

from analysis.monitor import (BOUND_TOLERANCE, BREACH_SIGNIFICANCE, AssumptionWatch, assumption_watch,  # noqa: E402
                              estimate_depths)


def test_a_bound_holds_within_its_design_tolerance_and_not_beyond():
    """1e-9 relative (plus 1e-12 m absolute) is the whole slack: 10× it is a breach."""
    assert BOUND_TOLERANCE == 1e-9
    for bound in (1.0, 40.0):
        rec = BoundRecord("e_x", "t", "m")
        assert not rec.observe(0.0, np.array([bound * (1 + 0.5e-9)]), np.array([bound])).any()
        assert rec.observe(0.0, np.array([bound * (1 + 1e-8)]), np.array([bound])).all()
    zero = BoundRecord("sensing", "t", "robots")  # a bound of 0 (every robot reached): 1e-12 absolute
    assert not zero.observe(0.0, np.array([0.5e-12]), np.array([0.0])).any()
    assert zero.observe(0.0, np.array([1.0]), np.array([0.0])).all() and zero.breached()
    assert zero.worst_value == 1.0 and zero.worst_bound == 0.0 and zero.worst_ratio > 1e100


def test_a_bound_counts_each_robot_skips_unknown_values_and_keeps_its_worst_ratio():
    rec = BoundRecord("rho1", "own", "m", probability=0.9, correlation_steps=1.0)
    assert rec.summary()["max_measured"] is None and rec.held_fraction is None
    rec.observe(1.0, np.array([0.5, np.nan, 2.0, 1.0]), np.array([1.0, 1.0, 4.0, np.inf]))
    assert (rec.steps, rec.held, rec.t_worst, rec.worst_ratio) == (2, 2, 1.0, 0.5)
    assert rec.observe(2.0, np.array([0.3, 3.0]), np.array([1.0, 2.0])).tolist() == [False, True]
    rec.observe(3.0, np.array([1.2]), np.array([1.0]))  # worse than the first, milder than 1.5
    assert not rec.observe(4.0, np.array([np.nan]), np.array([1.0])).any() and rec.steps == 5
    assert rec.summary() == {"what": "own", "unit": "m", "probability": 0.9, "steps": 5, "held_fraction": 3 / 5,
                             "max_measured": 3.0, "bound_at_max": 2.0, "max_ratio": 1.5, "t_max": 2.0,
                             "breached": rec.breached()}


def _binomial_tail(k: int, n: int, q: float) -> float:
    """P(at least k failures in n independent trials of failure probability q), summed here."""
    return sum(math.comb(n, j) * q ** j * (1 - q) ** (n - j) for j in range(k, n + 1))


def test_a_probabilistic_bound_counts_independent_stretches_not_steps():
    """1000 steps of an error correlated over 10 steps are 100 trials; 4 stretches beyond a
    P = 0.99 bound are not yet too many at 1e-3, 6 are (the reference binomial tail decides)."""
    assert BREACH_SIGNIFICANCE == 1e-3
    verdict = {}
    for stretches in range(1, 9):
        rec = BoundRecord("rho1", "own", "m", probability=0.99, correlation_steps=10.0)
        for k in range(1000):
            rec.observe(k, np.array([2.0 if k < 10 * stretches else 0.5]), np.array([1.0]))
        verdict[stretches] = rec.breached()
        assert verdict[stretches] == (_binomial_tail(stretches, 100, 0.01) < 1e-3)
    assert not verdict[4] and verdict[6]  # both sides of the threshold are exercised
    white = BoundRecord("rho1", "own", "m", probability=0.99)  # the same 40 failures, uncorrelated
    for k in range(1000):
        white.observe(k, np.array([2.0 if k % 25 == 0 else 0.5]), np.array([1.0]))
    assert white.breached() == (_binomial_tail(40, 1000, 0.01) < 1e-3) is True


def _watch(events: list, **kw) -> AssumptionWatch:
    args = dict(R_s=6.0, speed_limit=1.0, rho_track=0.4, watch_own=True, watch_human=True, rho1_probability=None)
    return AssumptionWatch(events.append, **{**args, **kw})


def test_e_v_is_watched_up_to_the_next_sample_where_the_path_turns():
    """The law holds v̂_h over the step; a corner of the human's path inside it changes v_h at
    once.  A watch that knows the path judges the held estimate also against the velocity just
    after each corner before the next sample.  dt = 0.25 s, the estimate exact at every sample;
    the human slows from 1 to 0.5 m/s at t = 1.1 s (inside the step from 1.0 s: the held 1 m/s is
    0.5 off), stops at 1.5 s, exactly at a sample (the step from 1.25 s ends there: not its
    corner), and walks on at 0.25 m/s from 1.6 s, inside the last step judged; e_v = 0.1.  The
    samples are judged together (a simulation's block of 8)."""
    from analysis.scenario import HumanPath

    path = HumanPath(np.array([0.0, 1.1, 1.5, 1.6, 3.0]),
                     np.array([[0.0, 0.0], [1.1, 0.0], [1.3, 0.0], [1.3, 0.0], [1.65, 0.0]]), np.zeros((0, 2)))
    x = np.array([[0.0, 3.0], [3.0, 0.0]])
    results = {}
    for knows in (False, True):
        events = []
        w = _watch(events, speed_limit=None, rho_track=0.0, watch_own=False, watch_sensing=False, block=8)
        if knows:
            w.corners = (path, 0.25)
        for t in (0.5, 0.75, 1.0, 1.25, 1.5):
            xh, vh = path.state(t)
            w.sample(t, x, xh, human_hat=np.tile(xh, (2, 1)), human_vel_hat=np.tile(vh, (2, 1)), vh=vh,
                     e_x=0.1, e_v=0.1)
        w.finish(1.75)
        results[knows] = (w.bounds["e_v"], [e for e in events if e["bound"] == "e_v"])
    blind, none = results[False]
    assert blind.steps == 10 and blind.held == 10 and blind.worst_value == 0.0 and none == []
    seen, episodes = results[True]  # robot-steps: 2 robots × 5 samples; the steps from 1.0 s and 1.5 s are off
    assert seen.steps == 10 and seen.held == 6 and seen.worst_value == pytest.approx(0.5)
    assert [e["t_start"] for e in episodes if e["phase"] == "start"] == [1.0, 1.5]


def test_the_watch_watches_only_what_applies():
    assert list(_watch([]).bounds) == ["sensing", "speed", "rho1", "rho_track", "e_x", "e_v"]
    none = _watch([], speed_limit=None, rho_track=0.0, watch_own=False, watch_human=False, watch_sensing=False)
    assert none.bounds == {}
    w = _watch([], rho1_probability=0.999, own_correlation_steps=7.0)
    assert (w.bounds["rho1"].probability, w.bounds["rho1"].correlation_steps) == (0.999, 7.0)
    assert all(w.bounds[k].probability is None for k in ("sensing", "speed", "rho_track", "e_x", "e_v"))
    assert w.bounds["e_v"].unit == "m/s" and w.bounds["sensing"].unit == "robots"


def test_each_robot_is_held_to_its_own_bound():
    """Three robots: only robot 2 is too fast; ρ₁(t) per robot (robot 1's is the tighter); a robot
    with no human estimate (NaN) has no error, the others each their own."""
    events = []
    w = _watch(events)
    x = np.array([[0.0, 3.0], [3.0, 0.0], [0.0, -3.0]])
    nan = [np.nan, np.nan]
    w.sample(0.0, x, np.zeros(2), u_cmd=np.array([[0.6, 0.0], [0.0, 0.9], [0.8, 0.8]]),
             x_hat=x + [[0.3, 0.0], [0.3, 0.0], [0.0, 0.0]], rho1=np.array([0.5, 0.2, 0.5]),
             human_hat=np.array([[0.1, 0.0], nan, [0.0, 0.2]]), human_vel_hat=np.array([[0.0, 0.0], nan, [0.0, 0.15]]),
             vh=np.zeros(2), e_x=0.15, e_v=0.1)
    b = w.bounds
    assert (b["speed"].steps, b["speed"].held) == (3, 2) and b["speed"].worst_value == pytest.approx(0.8 * math.sqrt(2))
    assert (b["rho1"].steps, b["rho1"].held, b["rho1"].worst_bound) == (3, 2, 0.2)
    assert (b["e_x"].steps, b["e_x"].held) == (2, 1) and b["e_x"].worst_value == pytest.approx(0.2)
    assert (b["e_v"].steps, b["e_v"].held) == (2, 1) and b["e_v"].worst_value == pytest.approx(0.15)
    assert (b["sensing"].steps, b["sensing"].held, b["rho_track"].steps) == (1, 1, 0)
    starts = {e["bound"]: e for e in events if e["phase"] == "start"}
    assert sorted(starts) == ["e_v", "e_x", "rho1", "speed"]  # the worst-case ρ₁ (no probability) too
    assert starts["speed"]["limit"] == 1.0 and starts["e_x"]["value"] == pytest.approx(0.2)
    w.sample(0.05, x, np.zeros(2), u_cmd=np.zeros((3, 2)), x_hat=x, rho1=0.5, human_hat=np.zeros((3, 2)),
             human_vel_hat=np.zeros((3, 2)), vh=np.zeros(2), e_x=0.15)  # no e_v: velocities not judged
    assert b["rho1"].steps == 6 and b["e_v"].steps == 2 and sorted(w.open) == ["e_v"]
    assert [(e["bound"], e["t_end"]) for e in events if e["phase"] == "end"] == [("speed", 0.05), ("rho1", 0.05),
                                                                                   ("e_x", 0.05)]


def test_an_episode_keeps_its_worst_ratio_and_closes_when_the_bound_holds_again():
    events = []
    w = _watch(events, speed_limit=2.0)
    x = np.array([[0.0, 3.0], [3.0, 0.0]])
    for t, u in ((0.0, [2.5, 2.2]), (0.1, [2.1, 3.0]), (0.2, [2.4, 0.0]), (0.3, [1.0, 1.0]), (0.4, [1.0, 2.2])):
        w.sample(t, x, np.zeros(2), u_cmd=np.column_stack([u, [0.0, 0.0]]))
    first, second = w.episodes[0], w.open["speed"]
    assert (first.t_start, first.t_end, first.worst, first.bound) == (0.0, 0.3, 3.0, 2.0)
    assert (second.t_start, second.t_end, second.worst) == (0.4, None, 2.2)
    assert first.describe() == "t = 0.00 s until t = 0.30 s: a command of 3 m/s above the speed limit 2 m/s the margins assume"
    assert [e["phase"] for e in events] == ["start", "end", "start"] and events[0]["value"] == 2.5
    out = w.finish(0.5)
    assert out["assumption_breaches"] == 2 and out["first_assumption_breach"] == first.describe()
    assert events[-1] == {"event": "assumption", "phase": "end", "bound": "speed", "t_start": 0.4, "t_end": 0.5,
                          "value": 2.2, "limit": 2.0,
                          "message": "t = 0.40 s until t = 0.50 s: a command of 2.2 m/s above the speed limit 2 m/s the "
                                     "margins assume"}


def test_sensing_breaks_when_one_robot_is_cut_off_and_says_how_many_it_reaches():
    events = []
    w = _watch(events, R_s=6.0)
    x = np.array([[0.0, 3.0], [0.0, 8.0], [0.0, 20.0]])  # robot 2 is 12 m from robot 1: out of the graph
    w.sample(2.0, x, np.zeros(2))
    (start,) = events
    assert start["bound"] == "sensing" and start["value"] == 1.0 and start["limit"] == 0.0
    assert start["message"] == ("t = 2.00 s: Assumption 2 failed: 1 robot(s) out of reach of the human's information "
                                "(the human's information reaches 2 of 3 robots (R_s = 6 m))")
    x[2] = [0.0, 13.0]
    w.sample(2.05, x, np.zeros(2))
    assert w.open == {} and w.episodes[0].t_end == 2.05 and w.bounds["sensing"].held == 1
    summary = w.bounds["sensing"].summary()  # the number the report prints beside its words
    assert summary["max_measured"] == 1.0 and summary["bound_at_max"] == 0.0 and "out of reach" in summary["what"]


def test_rho_track_bounds_half_a_pair_depth_and_the_whole_human_and_disc_depths():
    w = _watch([], rho_track=0.4)
    x = np.zeros((2, 2))
    w.sample(0.0, x, np.zeros(2), depth=(np.array([0.8]), np.array([0.4, 0.1]), np.array([0.0, 0.4])))
    assert w.open == {} and w.bounds["rho_track"].steps == 5 and w.bounds["rho_track"].worst_ratio == 1.0
    w.sample(0.05, x, np.zeros(2), depth=(np.array([0.81]), np.array([0.0, 0.0]), np.array([0.0, 0.0])))
    assert w.open["rho_track"].worst == pytest.approx(0.405)
    w.sample(0.1, x, np.zeros(2), depth=(np.array([0.0]), np.array([0.0, 0.0]), np.array([0.41, 0.0])))
    assert w.open["rho_track"].worst == pytest.approx(0.41)  # the disc's full depth, not half of it
    assert _watch([], rho_track=0.0).bounds.get("rho_track") is None


def test_finish_judges_probabilistic_bounds_and_orders_the_breaches_by_time():
    events = []
    w = _watch(events, rho1_probability=0.99, speed_limit=1.0)
    x = np.array([[0.0, 3.0]])
    for k in range(200):  # 20 % beyond a 99 % bound
        w.sample(1.0 + 0.05 * k, x, np.zeros(2), x_hat=x + (0.5 if k % 5 == 0 else 0.0), rho1=np.array([0.5]))
    w.sample(12.0, x, np.zeros(2), u_cmd=np.array([[2.0, 0.0]]))
    w.event(11.0, "human_set", 1.0, 0.0, "the human's set is empty")
    out = w.finish(13.0)
    assert out["assumption_breaches"] == 3 and out["bounds"]["rho1"]["breached"] is True
    assert out["first_assumption_breach"].startswith("t = 0.00 s until t = 13.00 s: own-position error beyond ρ₁ on "
                                                     "a share 20.000% of robot-steps, against 1 − P = 1.000%")
    assert "40 of 200 robot-steps beyond the bound: too many for P = 0.99" in out["first_assumption_breach"]
    assert [(e["phase"], e["bound"]) for e in events] == [("start", "speed"), ("point", "human_set"),
                                                          ("end", "speed"), ("verdict", "rho1")]
    assert events[1]["message"] == ("t = 11.00 s until t = 11.00 s: the human's set emptied: a sample contradicts it "
                                    "(Δ_p, Δ_v or human.accel_max does not hold) (the human's set is empty)")
    ok = _watch([], rho1_probability=0.99)
    ok.sample(0.0, x, np.zeros(2), x_hat=x, rho1=np.array([0.5]))
    assert ok.finish(1.0) == {"assumption_breaches": 0, "bounds": {k: r.summary() for k, r in ok.bounds.items()}}


def test_estimate_depths_per_pair_robot_and_disc_around_x0():
    p = SimpleNamespace(d_s=3.0, d_s_h=2.0, R=10.0, x0=(5.0, 5.0))
    x_hat = np.array([[5.0, 7.0], [5.0, 9.0], [16.0, 5.0]])
    human_hat = np.array([[5.0, 5.5], [np.nan, np.nan], [5.0, 5.0]])
    pair, human, disc = estimate_depths(x_hat, human_hat, p)
    np.testing.assert_allclose(pair, [1.0, 0.0, 0.0])  # pairs (0,1), (0,2), (1,2): only 0–1 within d_s
    np.testing.assert_allclose(human, [0.5, 0.0, 0.0])  # robot 1 has no estimate of the human: no depth
    np.testing.assert_allclose(disc, [0.0, 0.0, 1.0])


class _Stack(SimpleNamespace):
    """What assumption_watch reads of a ControlStack."""


def _stack(law="robust", own="kalman", human="set-membership", margin="filter", p=0.9999, e_x=0.4) -> _Stack:
    return _Stack(law=law, own_kind=own, human_kind=human, e_x=e_x,
                  own=SimpleNamespace(config=SimpleNamespace(margin=margin, margin_probability=p)))


def test_assumption_watch_follows_the_law_the_estimators_and_the_vehicle():
    px4 = load_scenario("paper-sim-px4")
    w = assumption_watch(px4, _stack(), print)
    assert w.R_s == px4.get("barrier.R_s") and w.U == px4.speed_limit == 1.0
    assert w.rho_track == px4.tracking_margin().rho > 0
    rho1 = w.bounds["rho1"]
    # the slowest error time constant of the PX4 vehicle (the reported position's, 3.427 s), twice, in steps
    assert rho1.probability == 0.9999 and rho1.correlation_steps == pytest.approx(2 * 3.427 / 0.05)
    assert {"sensing", "e_x", "e_v"} <= set(w.bounds)
    assert "rho_track" not in assumption_watch(px4.with_overrides({"barrier.lag_margins": False}), _stack(), print).bounds
    nominal = assumption_watch(px4, _stack(law="nominal"), print)
    assert "rho1" not in nominal.bounds and "rho_track" not in nominal.bounds
    assert "rho1" not in assumption_watch(px4, _stack(own="truth"), print).bounds
    for human, e_x in (("truth", 0.0), ("lowpass", None), ("active-passive", None)):
        assert "e_x" not in assumption_watch(px4, _stack(human=human, e_x=e_x), print).bounds
    assert "sensing" not in assumption_watch(px4, _stack(human="truth"), print).bounds
    assert "sensing" in assumption_watch(px4, _stack(human="lowpass", e_x=None), print).bounds
    consistent = load_scenario("paper-sim-consistent")  # the paper's integrator: white errors, one step
    paper = assumption_watch(consistent, _stack(margin="paper"), print).bounds["rho1"]
    assert paper.correlation_steps == 1.0 and paper.probability is None
    assert assumption_watch(consistent, _stack(own="kalman-q", margin="paper"), print).bounds["rho1"].probability is None
    assert assumption_watch(consistent, _stack(own="ekf", margin="paper"), print).bounds["rho1"].probability == 0.9999
    assert assumption_watch(px4, _stack(margin="paper"), print).bounds["rho1"].probability == 0.9999


from analysis.budget import MarginBudget, Term, human_error_bounds  # noqa: E402


def test_human_error_bounds_of_each_estimator():
    """Raw measurements: the corner of the uniform box, √2·Δ per coordinate; truth: none; the
    set-membership set: the box widened over one held step; `kind` overrides the scenario's."""
    s = load_scenario("paper-sim-px4", {"noise.delta_p": 0.25, "noise.delta_v": 0.15})
    meas = human_error_bounds(s, "measurement")
    assert (meas.e_x, meas.e_v) == (pytest.approx(math.sqrt(2) * 0.25), pytest.approx(math.sqrt(2) * 0.15))
    assert meas.source == ("human estimator 'measurement': √2·Δ_p, √2·Δ_v at the sample (uniform per coordinate; "
                           "not the path's corners before the next sample)")
    assert human_error_bounds(s, "truth").source == "human estimator 'truth': no error"
    assert (human_error_bounds(s, "truth").e_x, human_error_bounds(s, "truth").e_v) == (0.0, 0.0)
    sm = human_error_bounds(s)
    dt, a = s.get("dt"), s.get("human.accel_max")
    assert sm.e_x == pytest.approx(math.sqrt(2) * (0.25 + 0.15 * dt + a * dt * dt), rel=1e-12)
    assert sm.e_v == pytest.approx(math.sqrt(2) * (0.15 + a * dt), rel=1e-12)
    assert sm.source == ("set-membership: √2·(Δ_p + Δ_v·dt + a_max·dt²) and √2·(Δ_v + a_max·dt) over the hold, "
                         "while some robot senses the human (per step at run time: the set's radii)")
    ap = human_error_bounds(load_scenario("paper-sim-consistent"))
    assert ap.e_x > math.sqrt(2) * 0.3 and ap.e_v > math.sqrt(2) * 0.1  # Theorem 2's, not the box's
    assert ap.source == ("the active–passive estimator's certified worst-case error (robots at the formation, the "
                         "path's corners as velocity jumps)")


def test_an_estimator_bound_that_cannot_be_computed_falls_back_to_the_measurement_bound_and_says_so():
    s = load_scenario("paper-sim-consistent", {"human.waypoints": []})  # a human who never moves: one point
    b = human_error_bounds(s, "active-passive")
    assert (b.e_x, b.e_v) == (pytest.approx(math.sqrt(2) * 0.3), pytest.approx(math.sqrt(2) * 0.1))
    assert b.source == ("estimator 'active-passive': its bound could not be computed (the human path has a single "
                        "point); measurement bound used")


def test_the_nominal_budget_is_the_nominal_distances_and_no_goal_checks():
    s = load_scenario("paper-sim-consistent", {"barrier.d_s_human": 2.6})
    b = margin_budget(s, "nominal")
    assert (b.value("d_s_robust"), b.value("d_s_h_robust"), b.value("R_robust")) == (2.1, 2.6, 29.0)
    assert b.law == "nominal" and "offset_min" not in [t.name for t in b.terms]
    assert smallest_offsets(s, "nominal") == 0.0


def test_the_goal_checks_add_the_larger_error_to_each_distance():
    """spacing: d_s,robust + ρ₁ + max(ρ₁, e_x), on both sides of e_x = ρ₁; offset: d_s,h,robust + ρ₁ + e_x."""
    for dp in (0.2, 1.5):  # e_x = √2·Δ_p below and above ρ₁ = 3·sqrt(0.2) = 1.342 m
        s = load_scenario("paper-sim-consistent", {"estimation.human": "measurement", "noise.delta_p": dp})
        b = margin_budget(s)
        rho1, e_x = 3 * math.sqrt(0.2), math.sqrt(2) * dp
        assert b.value("rho1") == pytest.approx(rho1) and b.value("e_x") == pytest.approx(e_x)
        assert b.value("spacing_min") == pytest.approx(2.1 + 2 * rho1 + rho1 + max(rho1, e_x), rel=1e-12)
        assert b.value("offset_min") == pytest.approx(2.1 + 2 * rho1 + rho1 + e_x, rel=1e-12)


def test_which_terms_vary_at_run_time_and_where_each_comes_from():
    px4 = margin_budget(load_scenario("paper-sim-px4"))
    assert [t.name for t in px4.terms] == ["rho1", "rho_track", "e_x", "e_v", "d_s_robust", "d_s_h_robust",
                                           "R_robust", "offset_min", "spacing_min"]
    assert {t.name for t in px4.terms if t.time_varying} == {"rho1", "e_x", "e_v", "d_s_h_robust"}
    assert [px4[k].unit for k in ("rho1", "e_v", "R_robust")] == ["m", "m/s", "m"]
    assert px4["rho_track"].source.startswith("tracking_margin at U = 1 m/s: sampling ")
    assert px4["d_s_robust"].source == "d_s + 2ρ₁ + 2ρ_track (Assumptions 3, 3′)"
    assert 'barrier.human_margin = "estimator"' in px4["d_s_h_robust"].source
    off = margin_budget(load_scenario("paper-sim-px4", {"barrier.lag_margins": False}))
    assert off.value("rho_track") == 0.0 and "barrier.lag_margins = false" in off["rho_track"].source
    consistent = margin_budget(load_scenario("paper-sim-consistent"))
    assert not any(t.time_varying for t in consistent.terms)
    assert consistent["rho_track"].source == "the paper's single integrator (1): no lag"
    assert 'human_margin = "paper"' in consistent["d_s_h_robust"].source
    assert margin_budget(load_scenario("paper-sim"))["d_s_robust"].source == "given in the scenario"
    with pytest.raises(KeyError, match="nonsense"):
        consistent["nonsense"]
    assert px4["rho1"].symbol == "ρ₁ own position" and "at P = 0.9999 in 2-D" in px4["rho1"].source
    p = load_scenario("paper-sim-px4").tracking_margin().parts
    assert px4["rho_track"].source == (f"tracking_margin at U = 1 m/s: sampling {p['sampling']:.3f} + response "
                                       f"{p['response']:.3f} + wander {p['wander']:.3f} (axis {p['axis']})")
    assert (px4["rho_track"].symbol, px4["rho_track"].unit) == ("ρ_track tracking", "m")
    assert "ρ_track tracking" in px4.table() and px4.table().splitlines()[2].endswith(
        "in 2-D (time-varying at run time; this is the value certify and fly check)")


def test_the_table_shows_a_measured_column_only_when_something_was_measured():
    b = MarginBudget("s", "robust", [Term("rho1", "ρ₁", 0.5, "m", "src"), Term("e_x", "e_x", math.inf, "m", "box")])
    lines = b.table().splitlines()
    assert lines[0] == "margin budget of s (robust law)" and "sim" not in lines[1] and "PX4" not in lines[1]
    b.terms[0].measured, b.terms[0].measured_where = 0.25, "3 seeds"
    b.terms[1].measured_px4, b.terms[1].px4_where = 0.125, "run3"
    lines = b.table().splitlines()
    assert lines[1].split() == ["term", "bound", "unit", "sim", "PX4", "source"]
    assert lines[2].split() == ["ρ₁", "0.500", "m", "0.250", "—", "src"]
    assert lines[-2:] == ["sim: 3 seeds", "PX4: run3"]
    b.terms[1].measured, b.terms[1].measured_where = 0.5, "1 seed"
    assert b.table().splitlines()[-2] == "sim: 1 seed; 3 seeds"
    d = b.to_dict()
    assert d["terms"][1]["value"] is None and d["terms"][0]["measured"] == 0.25  # JSON has no infinity
    assert (d["scenario"], d["law"]) == ("s", "robust")


def test_smallest_offsets_of_one_robot_is_the_human_condition_alone():
    s = load_scenario("paper-sim-consistent", {"robots.initial": [[0.0, 9.0]], "robots.offsets": [[0.0, 9.0]]})
    assert smallest_offsets(s) == pytest.approx(margin_budget(s).value("offset_min"), rel=1e-12)
    # two robots 3 m apart, 9 m out: their spacing, not the human, sets the scale (×7.731/3 of ‖d_i‖ = 9)
    two = load_scenario("paper-sim-consistent", {"robots.initial": [[0.0, 9.0], [3.0, 9.0]],
                                                 "robots.offsets": [[0.0, 9.0], [3.0, 9.0]]})
    spacing = margin_budget(two).value("spacing_min")
    assert smallest_offsets(two) == pytest.approx(spacing / 3.0 * 9.0, rel=1e-12)


def test_an_unobserved_bound_has_no_worst():
    s = BoundRecord("e_v", "v", "m/s").summary()
    assert (s["max_measured"], s["bound_at_max"], s["max_ratio"], s["t_max"], s["breached"]) == (
        None, None, None, None, False)


def test_sensing_sees_the_human_strictly_within_R_s_and_links_robots_at_R_s():
    """The human is sensed at ‖x_i − x_h‖ < R_s; two robots are linked at ‖x_i − x_j‖ ≤ R_s."""
    assert sensing_connected(np.array([[6.0, 0.0]]), np.zeros(2), 6.0) == (False, 0)
    assert sensing_connected(np.array([[5.0, 0.0], [11.0, 0.0]]), np.zeros(2), 6.0) == (True, 2)
    assert sensing_connected(np.array([[5.0, 0.0], [11.0 + 1e-9, 0.0]]), np.zeros(2), 6.0) == (False, 1)


def test_an_episode_is_judged_by_its_ratio_when_the_bound_moves():
    """e_x(t) changes from step to step: the worst of an episode is the largest value/bound, the
    first of equal ones, and the worst robot of a step is the one furthest beyond its own bound."""
    w = _watch([])
    over = np.array([True])
    w._deterministic(0.0, "e_x", over, np.array([0.3]), np.array([0.1]))   # 3× its bound
    w._deterministic(0.1, "e_x", over, np.array([0.5]), np.array([0.25]))  # 2×: milder
    w._deterministic(0.2, "e_x", over, np.array([0.6]), np.array([0.2]))   # 3× again: not worse
    assert (w.open["e_x"].worst, w.open["e_x"].bound) == (0.3, 0.1)
    w._deterministic(0.3, "e_x", np.array([True, True]), np.array([0.5, 0.9]), np.array([0.05, 0.3]))
    assert (w.open["e_x"].worst, w.open["e_x"].bound) == (0.5, 0.05)  # 10× beats the larger 0.9 (3×)
    v = _watch([])
    v._deterministic(0.0, "e_x", np.array([True, True]), np.array([0.5, 0.9]), np.array([0.05, 0.3]))
    assert v.open["e_x"].worst == 0.5


def test_assumption_events_carry_every_field():
    events = []
    w = _watch(events, speed_limit=1.0)
    w.sample(0.5, np.array([[0.0, 3.0]]), np.zeros(2), u_cmd=np.array([[1.5, 0.0]]))
    w.event(0.75, "filter", 12.5, 5.99, "normalised innovation")
    assert events == [
        {"event": "assumption", "phase": "start", "bound": "speed", "t_start": 0.5, "value": 1.5, "limit": 1.0,
         "message": "t = 0.50 s: a command of 1.5 m/s above the speed limit 1 m/s the margins assume"},
        {"event": "assumption", "phase": "point", "bound": "filter", "t_start": 0.75, "t_end": 0.75, "value": 12.5,
         "limit": 5.99, "message": "t = 0.75 s until t = 0.75 s: filter: 12.5 against 5.99 (normalised innovation)"}]


def test_a_robot_without_an_own_estimate_has_no_depth_in_the_human_disc():
    p = SimpleNamespace(d_s=3.0, d_s_h=2.0, R=10.0, x0=(0.0, 0.0))
    _, human, _ = estimate_depths(np.array([[np.nan, np.nan], [0.0, 1.0]]), np.zeros((2, 2)), p)
    assert human.tolist() == [0.0, 1.0]


def test_every_term_says_what_it_is_in_its_unit_and_where_it_comes_from():
    """What `formsafe margins` prints for each term: symbol, unit, source, for both laws."""
    s = load_scenario("paper-sim-consistent")
    human = human_error_bounds(s).source
    rho1 = "3·sqrt(σ_x² + σ_y²) from Σ_ε (Assumption 3, Lemma 3)"
    integrator = "the paper's single integrator (1): no lag"
    head = [("rho1", "ρ₁ own position", "m", rho1), ("rho_track", "ρ_track tracking", "m", integrator),
            ("e_x", "e_x human position", "m", human), ("e_v", "e_v human velocity", "m/s", human)]
    nominal = margin_budget(s, "nominal")
    assert [(t.name, t.symbol, t.unit, t.source) for t in nominal.terms] == head + [
        ("d_s_robust", "d_s (law)", "m", "the nominal law (15) uses d_s"),
        ("d_s_h_robust", "d_s,h (law)", "m", "the nominal law (15) uses d_s_h"),
        ("R_robust", "R (law)", "m", "R = R0 − r_a")]
    assert nominal.scenario == "paper-sim-consistent" and nominal.value("e_v") == human_error_bounds(s).e_v
    robust = margin_budget(s)
    assert [(t.name, t.symbol, t.unit, t.source) for t in robust.terms] == head + [
        ("d_s_robust", "d_s,robust", "m", "d_s + 2ρ₁ + 2ρ_track (Assumptions 3, 3′)"),
        ("d_s_h_robust", "d_s,h,robust", "m",
         "d_s_h + (d_s,robust − d_s) (barrier.human_margin = \"paper\": sound only when e_x ≤ ρ₁)"),
        ("R_robust", "R_robust", "m", "R − ρ₁ − ρ_track (Assumptions 4, 4′)"),
        ("offset_min", "smallest ‖d_i‖", "m",
         "‖d_i‖ > d_s,h,robust + ρ₁ + e_x: the law defined at the goal for every admissible error"),
        ("spacing_min", "smallest ‖d_i − d_j‖", "m", "‖d_i − d_j‖ > d_s,robust + ρ₁ + max(ρ₁, e_x)")]
    assert robust.scenario == "paper-sim-consistent" and robust.law == "robust"
    assert margin_budget(load_scenario("paper-sim-px4"))["d_s_h_robust"].source == (
        "d_s_h + ρ₁ + e_x + ρ_track (barrier.human_margin = \"estimator\")")


def test_a_value_on_the_tolerance_edge_holds_and_equal_ratios_keep_the_first_worst():
    rec = BoundRecord("e_x", "t", "m")
    edge = 2.0 * (1.0 + BOUND_TOLERANCE) + 1e-12  # the largest value that still holds, in floating point
    assert not rec.observe(0.0, np.array([edge]), np.array([2.0])).any()
    rec.observe(1.0, np.array([1.0]), np.array([0.5]))
    rec.observe(2.0, np.array([3.0]), np.array([1.5]))  # the same ratio 2 later: not a new worst
    assert (rec.t_worst, rec.worst_value, rec.worst_bound) == (1.0, 1.0, 0.5)


def test_fewer_steps_than_one_correlation_length_are_one_trial():
    """5 steps of an error correlated over 10 are one independent trial: one failure of a bound
    claimed at P = 0.9993 is then already too many at 1e-3 (as the reference tail says), which
    it would not be were the 5 steps counted as 2 trials or more."""
    rec = BoundRecord("rho1", "own", "m", probability=0.9993, correlation_steps=10.0)
    for k in range(5):
        rec.observe(k, np.array([2.0 if k == 0 else 0.5]), np.array([1.0]))
    assert rec.breached() is (_binomial_tail(1, 1, 0.0007) < 1e-3) is True
    assert (_binomial_tail(1, 2, 0.0007) < 1e-3) is False


def test_each_watched_bound_says_what_it_compares_in_its_unit():
    w = _watch([])
    assert [(k, r.what, r.unit, r.correlation_steps) for k, r in w.bounds.items()] == [
        ("sensing", "robots out of reach of the human's information (Assumption 2: none)", "robots", 1.0),
        ("speed", "‖u_i‖ against the speed limit the margins assumed", "m/s", 1.0),
        ("rho1", "‖x_i − x̂_i‖ against ρ₁(t)", "m", 1.0),
        ("rho_track", "depth of the estimates inside a robust disc against ρ_track", "m", 1.0),
        ("e_x", "‖x_h − x̂_h‖ against e_x(t)", "m", 1.0),
        ("e_v", "‖v_h − v̂_h‖ against e_v(t)", "m/s", 1.0)]
    assert w.bounds["e_v"].summary()["what"] == "‖v_h − v̂_h‖ against e_v(t)"


def test_depths_are_ignored_without_a_tracking_margin_and_a_bound_failing_always_is_judged_so():
    w = _watch([], rho_track=0.0, rho1_probability=0.99)
    x = np.array([[0.0, 3.0]])
    w.sample(0.0, x, np.zeros(2), depth=(np.array([]), np.array([5.0]), np.array([0.0])))
    assert "rho_track" not in w.bounds and w.open == {}
    for k in range(20):
        w.sample(0.05 * k, x, np.zeros(2), x_hat=x + 1.0, rho1=np.array([0.5]))
    (verdict,) = [e for e in w.finish(1.0)["bounds"].items() if e[0] == "rho1"]
    ep = w.episodes[-1]
    assert (ep.name, ep.worst, ep.bound) == ("rho1_rate", 1.0, pytest.approx(0.01)) and verdict[1]["held_fraction"] == 0.0


def test_human_errors_are_measured_against_where_the_human_is():
    """The human away from the origin, moving: the error is x̂_h − x_h (and v̂_h − v_h), not a sum."""
    w = _watch([])
    xh, vh = np.array([10.0, -4.0]), np.array([1.0, 0.5])
    x = xh + np.array([[0.0, 3.0], [3.0, 0.0]])
    w.sample(0.0, x, xh, human_hat=xh + [[0.1, 0.0], [0.0, 0.0]], human_vel_hat=vh + [[0.0, 0.05], [0.0, 0.0]],
             vh=vh, e_x=0.15, e_v=0.1)
    assert w.bounds["e_x"].worst_value == pytest.approx(0.1) and w.bounds["e_v"].worst_value == pytest.approx(0.05)
    assert w.open == {}


def test_a_verdict_event_carries_every_field():
    events = []
    w = _watch(events, rho1_probability=0.99, speed_limit=None)
    x = np.array([[0.0, 3.0]])
    for k in range(10):
        w.sample(0.1 * k, x, np.zeros(2), x_hat=x + 1.0, rho1=np.array([0.5]))
    w.finish(2.0)
    assert events == [{"event": "assumption", "phase": "verdict", "bound": "rho1", "t_start": 0.0, "t_end": 2.0,
                       "value": 1.0, "limit": pytest.approx(0.01), "message": events[0]["message"]}]
    assert events[0]["message"].startswith("t = 0.00 s until t = 2.00 s: own-position error beyond ρ₁ on a share "
                                           "100.000% of robot-steps, against 1 − P = 1.000% (10 of 10 robot-steps")


def test_assumption_watch_margins_of_the_paper_integrator():
    """The vehicle filter's margin at P on the paper's integrator is probabilistic; a wander alone
    sets the correlation length (2 τ_w / dt); the low-pass human filter is never judged."""
    consistent = load_scenario("paper-sim-consistent")
    assert assumption_watch(consistent, _stack(margin="filter"), print).bounds["rho1"].probability == 0.9999
    wander = load_scenario("paper-sim-consistent", {"vehicle.wander_std": 0.1, "vehicle.wander_tau": 4.0})
    assert assumption_watch(wander, _stack(), print).bounds["rho1"].correlation_steps == pytest.approx(2 * 4.0 / 0.05)
    assert "e_x" not in assumption_watch(consistent, _stack(human="lowpass", e_x=0.5), print).bounds


@pytest.mark.parametrize("seed", range(6))
def test_judging_samples_in_blocks_changes_nothing(seed):
    """A simulation's watch judges 64 samples at a time in arrays: the same counts, worst cases,
    episodes (times, worst, words) and events as judging each sample when it comes, with steps
    where an input is missing (not judged), estimates that come and go, episodes that open and
    close inside a block and across its edge, and a probabilistic ρ₁ beside the worst cases."""
    rng = np.random.default_rng(seed)
    n, steps = 3, 300
    watches = {b: AssumptionWatch([].append, 6.0, 1.0, 0.4, True, True, 0.99 if seed % 2 else None,
                                  own_correlation_steps=3.0, block=b) for b in (1, 64)}
    events = {b: [] for b in watches}
    for b, w in watches.items():
        w.sink = events[b].append
    for k in range(steps):
        t = 0.05 * k
        x = rng.uniform(-8, 8, (n, 2))
        xh = rng.uniform(-2, 2, 2)
        hh = xh + rng.normal(0, 0.1, (n, 2))
        hh[rng.random(n) < 0.2] = np.nan
        law = (x + rng.normal(0, 0.2, (n, 2)), hh,
               SimpleNamespace(d_s=rng.uniform(1, 4), d_s_h=2.0, R=9.0, x0=(0.1, 0.1)))
        args = dict(u_cmd=None if k % 17 == 5 else rng.uniform(-0.9, 0.9, (n, 2)),
                    x_hat=x + rng.normal(0, 0.3, (n, 2)), rho1=rng.uniform(0.4, 0.8, n),
                    human_hat=None if k % 23 == 7 else hh, human_vel_hat=rng.normal(0, 0.1, (n, 2)),
                    vh=np.zeros(2), e_x=0.15, e_v=None if k % 11 == 3 else 0.2,
                    law_state=None if k % 13 == 4 else law)
        nis = rng.chisquare(2, n) if k % 2 else np.full(n, 30.0)
        for w in watches.values():
            w.sample(t, x, xh, **args)
            w.sample_nis(t, nis)
    out = {b: w.finish(0.05 * steps) for b, w in watches.items()}
    assert out[1] == out[64]
    assert out[1]["assumption_breaches"] > 5  # episodes did open and close
    key = lambda e: (e["t_start"], e["bound"], e["phase"])  # noqa: E731
    assert sorted(events[1], key=key) == sorted(events[64], key=key)
    eps = {b: sorted((e.name, e.t_start, e.t_end, e.worst, e.bound, e.detail) for e in w.episodes)
           for b, w in watches.items()}
    assert eps[1] == eps[64]


def test_a_signal_inside_the_estimators_bound_ends_the_run_instead_of_a_fallback_bound(monkeypatch):
    """A signal that compiled code handed back as a SystemError while the active–passive bound was
    computed is the user's interruption: it is raised (SIGTERM's, with exit 143), not reported as a
    bound that could not be computed (which would go on with the measurement bound)."""
    import analysis.estimators
    from analysis.budget import human_error_bounds

    import signal

    from analysis.signals import Terminated

    def interrupted(*args):
        try:
            raise Terminated(signal.SIGTERM)
        except KeyboardInterrupt as term:
            raise SystemError("<numba> returned a result with an exception set") from term

    monkeypatch.setattr(analysis.estimators, "human_bounds", interrupted)
    with pytest.raises(KeyboardInterrupt) as caught:  # the signal itself, so the run ends with its own code
        human_error_bounds(load_scenario("paper-sim-consistent"), "active-passive")
    assert isinstance(caught.value, Terminated) and caught.value.exit_code == 143
    monkeypatch.setattr(analysis.estimators, "human_bounds", lambda *a: None)  # a failure of its own: the fallback
    s = load_scenario("paper-sim-consistent")
    b = human_error_bounds(s, "active-passive")
    assert "could not be computed" in b.source
    assert (b.e_x, b.e_v) == (np.sqrt(2) * s.get("noise.delta_p"), np.sqrt(2) * s.get("noise.delta_v"))
