"""Closed loop: Theorem 1 on scenarios that satisfy it, determinism, substeps near barriers,
domain stops with a report and the log kept, and failure when assumptions are violated."""

import json

import numpy as np
import pytest

from analysis.log import read_log
from analysis.scenario import load_scenario
from analysis.simulate import simulate


@pytest.mark.parametrize("name", ["paper-sim", "paper-sim-consistent", "paper-experiment"])
def test_theorem_1_perfect_knowledge_converges_safely(name):
    """Nominal law (15), truth estimators: converges to the formation, never closer than d_s, stays in W_c."""
    s = load_scenario(name)
    r = simulate(s, law="nominal")
    m = r.metrics
    assert m["completed"] and m["safety_violations"] == 0
    assert m["min_interrobot_distance"] > s.get("barrier.d_s")
    assert m["min_human_distance"] > s.get("barrier.d_s")
    assert m["max_radius"] < s.R
    assert m["mean_goal_error_last_20pct"] < 0.05
    assert max(m["final_goal_error"]) < 0.05
    # V_i decreases while the human stands still at its last task (v_h = 0: (16) is exact).
    still = np.flatnonzero(np.all(r.arrays["human_vel_true"] == 0, axis=1) & (r.arrays["t"] > s.human_path.times[-1]))
    V = r.arrays["V"][still]
    assert np.all(np.diff(V, axis=0) <= 1e-12)


def test_robust_law_with_perfect_estimates_keeps_the_robust_distance():
    """The robust law (27) at exact estimates keeps every distance above d_s_robust (critical ratio < 1)."""
    s = load_scenario("paper-sim-consistent")
    m = simulate(s, law="robust", own="truth", human="truth").metrics
    assert m["completed"] and m["safety_violations"] == 0 and m["max_critical_ratio"] < 1.0
    assert m["mean_goal_error_last_20pct"] < 0.05


def test_deterministic_for_a_seed():
    s = load_scenario("paper-sim-consistent", {"duration": 10.0})
    a = simulate(s, law="robust", seed=5).arrays
    b = simulate(s, law="robust", seed=5).arrays
    c = simulate(s, law="robust", seed=6).arrays
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["x_true"], c["x_true"])


def test_substeps_shrink_near_barriers_and_never_jump_across():
    """A strong gain makes the repulsion stiff; the integrator takes more substeps instead of crossing d_s."""
    s = load_scenario("paper-sim", {"control.gain": 50.0})
    r = simulate(s, law="nominal")
    assert r.metrics["completed"]
    assert r.arrays["substeps"].max() > 1
    assert r.metrics["min_interrobot_distance"] > s.get("barrier.d_s")
    assert r.metrics["min_human_distance"] > s.get("barrier.d_s")


def test_leaving_the_domain_stops_with_report_and_keeps_the_log(tmp_path):
    """Theorem 1 assumes perfect knowledge: the nominal law on raw noisy measurements drives an
    estimate into the human's safety disc and the run stops, saying when, which robot, which constraint."""
    s = load_scenario("paper-sim")
    r = simulate(s, law="nominal", own="measurement", human="measurement", seed=1, out_dir=tmp_path)
    assert not r.completed
    out = r.outcome
    assert out["stop_reason"] == "barrier_domain" and out["constraint"].startswith("human collision (8)")
    assert out["robot"] in range(4) and out["t"] > 0 and "robot" in out["message"]
    meta, arrays = read_log(tmp_path / "log")
    assert meta["outcome"]["stop_reason"] == "barrier_domain"
    assert len(arrays["t"]) == out["steps"] > 0 and arrays["t"][-1] < out["t"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["completed"] is False and "human collision" in metrics["stop_message"]
    # the message tells the estimate's distance from the true one, both in numbers
    assert out["value"] <= out["limit"] and f"{out['value']:.6g} vs limit" in out["message"]
    i = out["robot"]
    last = np.linalg.norm(arrays["x_true"][-1, i] - arrays["human_true"][-1])  # one sample before the stop
    moved = (np.linalg.norm(arrays["u_cmd"][-1, i]) + np.linalg.norm(arrays["human_vel_true"][-1])) * s.get("dt")
    assert abs(out["true_value"] - last) <= moved + 1e-9 and out["true_value"] >= arrays["min_dist_human"][-1, i] - 1e-9
    assert f"the true positions give {out['true_value']:.6g}" in out["message"]
    assert ("inside it" in out["message"]) == out["true_inside"] == (out["true_value"] > out["limit"])


def test_robust_law_fails_when_assumption_3_is_violated():
    """Noise larger than the robust margin (ρ₁ = 3 m, d_s_robust = 4.8 < d_s + 2ρ₁ = 8.1) on raw
    measurements (the estimate error of Lemma 3 at every sample): the estimates leave the robust
    domain at once.  With the same noise and Assumption 3's own d_s_robust = 8.1 the formation's
    goals (6 m from the human) are inside the robust disc: the law is undefined from t = 0."""
    s = load_scenario("paper-sim-consistent", {"noise.sigma_x2": 0.5, "noise.sigma_y2": 0.5,
                                               "barrier.d_s_robust": 4.8})
    r = simulate(s, law="robust", seed=1, own="measurement", human="measurement")
    assert not r.completed and r.outcome["stop_reason"] == "barrier_domain"
    s = load_scenario("paper-sim-consistent", {"noise.sigma_x2": 0.5, "noise.sigma_y2": 0.5})
    r = simulate(s, law="robust", seed=1)
    assert not r.completed and r.outcome["stop_reason"] == "barrier_domain" and r.outcome["t"] == 0.0


def test_paper_architecture_on_consistent_variant_is_safe():
    """Kalman filter (26) + active–passive estimator (17)–(23) + robust law (27): no true violation,
    the margin ‖x_i − x̂_i‖ ≤ ρ₁ held at every step, critical ratio below 1."""
    s = load_scenario("paper-sim-consistent")
    for seed in (1, 2):
        m = simulate(s, law="robust", seed=seed).metrics
        assert m["completed"] and m["safety_violations"] == 0 and m["max_critical_ratio"] < 1.0
        assert m["margin_held_fraction"] == 1.0
        assert m["max_own_estimation_error"] < s.rho1


def test_log_chunks_are_whole_files(tmp_path):
    s = load_scenario("paper-sim-consistent", {"duration": 25.0})
    simulate(s, law="robust", out_dir=tmp_path)
    chunks = sorted((tmp_path / "log" / "steps").glob("chunk-*.npz"))
    # 25 s at dt = 0.05 s is 500 steps.  LogWriter (analysis.log) flushes after chunk_steps = 200
    # steps or after flush_seconds = 1 s of wall clock, whichever comes first: at least
    # ceil(500/200) = 3 chunks (200, 200, 100), more on a slow machine, never one above 200.
    sizes = [len(np.load(c)["x_true"]) for c in chunks]
    assert sum(sizes) == 500 and max(sizes) <= 200 and min(sizes) >= 1, sizes
    assert len(chunks) >= 3 and not list((tmp_path / "log" / "steps").glob(".tmp-*"))
    meta, arrays = read_log(tmp_path / "log")
    assert arrays["x_true"].shape == (500, 4, 2) and meta["seed"] == s.get("seed")
    assert meta["formsafe_version"] and meta["scenario_sha256"] == s.digest()


def test_qp_law_infeasible_at_start_is_reported_before_the_run():
    """Robots that start inside each other's robust disc (8.9 m apart, d_s_robust = 9.5 m): the
    robust QP rows are violated at t = 0 and the run stops before any command, naming them."""
    s = load_scenario("paper-sim-consistent", {"barrier.d_s_robust": 9.5, "barrier.R_z": 10.0})
    r = simulate(s, law="robust+qp", seed=1)
    assert not r.completed and r.outcome["stop_reason"] == "qp_infeasible_at_start"
    assert r.outcome["steps"] == 0 and r.outcome["outside"]
    assert "infeasible" in r.outcome["message"]


def test_ctrl_c_wrapped_by_compiled_code_ends_the_run_as_interrupted(tmp_path, monkeypatch):
    """A Ctrl-C pending while a Numba kernel hands a value back surfaces as a SystemError caused
    by the KeyboardInterrupt; simulate ends it as Ctrl-C (exit 130, the finished steps kept)."""
    from analysis.stack import ControlStack

    real_command, calls = ControlStack.command, {"n": 0}

    def command_then_ctrl_c(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 40:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as ki:
                raise SystemError("<built-in function> returned a result with an exception set") from ki
        return real_command(self, *args, **kwargs)

    monkeypatch.setattr(ControlStack, "command", command_then_ctrl_c)
    s = load_scenario("paper-sim-consistent", {"duration": 20.0})
    r = simulate(s, law="robust", out_dir=tmp_path, compiled=False)  # the compiled blocks: test_fastloop.py
    assert r.outcome["stop_reason"] == "interrupted" and r.outcome["exit_code"] == 130
    _, arrays = read_log(tmp_path / "log")
    assert 0 < len(arrays["t"]) == r.outcome["steps"]


def test_a_real_system_error_is_not_taken_for_ctrl_c(monkeypatch):
    from analysis.stack import ControlStack

    def broken(self, *args, **kwargs):
        raise SystemError("a genuine interpreter-level failure")

    monkeypatch.setattr(ControlStack, "command", broken)
    with pytest.raises(SystemError, match="genuine"):
        simulate(load_scenario("paper-sim-consistent", {"duration": 2.0}), law="robust")
