"""`formsafe certify --synthesize gain|warmup`, and options refused before any computation."""

import argparse
import json
import math

import numpy as np
import pytest

from analysis.certify.certify import ErrorBounds
from analysis.certify.checks import check_scenario
from analysis.certify.cli import EXIT_BAD_INPUT, add_certify_arguments, run_certify
from analysis.certify.synthesis import rho1_at, synthesize_warmup
from analysis.certify.verify import Resolution
from analysis.scenario import load_scenario

LONE = """
name = "lone"
dt = 0.05
duration = 20.0
law = "robust"
[workspace]
R0 = 30.0
x0 = [0.1, 0.1]
r_a = 1.0
[barrier]
d_s = 2.1
d_s_robust = 2.5
R_z = 3.0
R_s = 6.0
delta = 3.0
[robots]
initial = [[0.0, 5.0]]
offsets = [[0.0, 3.0]]
[human]
start = [0.0, 0.0]
[noise]
sigma_x2 = 0.1
sigma_y2 = 0.1
delta_p = 0.5
delta_v = 0.1
[estimation]
own = "kalman"
human = "measurement"
"""


def _args(*argv):
    p = argparse.ArgumentParser()
    add_certify_arguments(p)
    return p.parse_args(list(argv))


@pytest.mark.parametrize("option, value, words", [
    ("--e-x", "-1", "≥ 0"), ("--e-v", "nan", "finite"), ("--max-boxes", "0", "≥ 1"),
    ("--synthesize", "speed", "gain or warmup"),
    ("--resolution", "0", "> 0"),
])
def test_bad_options_are_refused_before_any_computation(tmp_path, capsys, option, value, words):
    out = tmp_path / "o"
    assert run_certify(_args("paper-sim", "--out", str(out), f"{option}={value}")) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert option in err and value in err and words in err
    assert not out.exists()  # nothing computed, nothing written


def test_an_unknown_law_is_refused_by_the_usage_that_lists_the_laws(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        _args("paper-sim", "--out", str(tmp_path / "o"), "--law=fastest")
    err = capsys.readouterr().err
    assert stop.value.code == EXIT_BAD_INPUT and "invalid choice: 'fastest'" in err
    assert "nominal" in err and "robust+qp" in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("rng, words", [("5:1", "0 < LO < HI"), ("1", "LO:HI"), ("0:3", "0 < LO < HI")])
def test_bad_gain_range(tmp_path, capsys, rng, words):
    assert run_certify(_args("paper-sim", "--out", str(tmp_path), "--synthesize", "gain", f"--range={rng}")) \
        == EXIT_BAD_INPUT
    assert words in capsys.readouterr().err


def test_range_without_synthesis_is_refused(tmp_path, capsys):
    assert run_certify(_args("paper-sim", "--out", str(tmp_path), "--range", "1:2")) == EXIT_BAD_INPUT
    assert "--range" in capsys.readouterr().err


@pytest.fixture(scope="module")
def gain_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("syn")
    sc = d / "lone.toml"
    sc.write_text(LONE)
    code = run_certify(_args(str(sc), "--out", str(d), "--resolution", "1.0", "--initial-cell", "4",
                             "--max-boxes", "600", "--no-simulation", "--no-progress", "--synthesize", "gain",
                             "--range", "1:30"))
    return code, d


def test_gain_synthesis_table_is_stored_printed_and_plotted(gain_run, capsys):
    code, d = gain_run
    cert = json.loads((d / "certificate.json").read_text())
    syn = cert["synthesis"]
    gains = [r["gain"] for r in syn["table"]]
    assert gains == sorted(gains) and gains[0] == 1.0 and gains[-1] == 30.0
    refuted = {r["gain"]: r["area_share"]["refuted"] for r in syn["table"]}
    assert refuted[30.0] < 0.5 * refuted[1.0]  # where V̇ > 0 is confirmed shrinks as the gain grows
    for r in syn["table"]:
        assert r["refuted"] == (r["annulus"] is None)
        if r["refuted"] and r["best_counterexample"]:
            assert r["best_counterexample"]["Vdot_fd"] >= -1e-9
    html = (d / "report.html").read_text()
    assert "Synthesis (gain)" in html and "alt='synthesis'" in html


def test_warmup_matches_the_discrete_kalman_recursion():
    """Reference: the scalar Kalman update P ← P R/(P + R) from P = R, one sample per dt: the first
    sample after which ρ₁ = 3·sqrt(2P) meets Assumption 3's need (d_s_robust − d_s)/2."""
    sc = load_scenario("paper-sim").with_overrides({"robots.initial": [[0.0, 5.0]], "robots.offsets": [[0.0, 3.0]],
                                                     "human.waypoints": []})
    need = (2.5 - 2.1) / 2
    P, k = 0.1, 0
    while 3 * math.sqrt(2 * P) > need + 1e-12:
        P, k = P * 0.1 / (P + 0.1), k + 1
    eb = ErrorBounds(math.sqrt(2) * 0.5, math.sqrt(2) * 0.1, "test")
    out = synthesize_warmup(sc, "robust", 0.0, 10.0, np.zeros((1, 2)), eb,
                            Resolution(cell=1.0, initial=4.0, max_boxes=300))
    assert out["t_assumptions_3_4"] == pytest.approx(k * 0.05, rel=1e-9)
    assert rho1_at(sc, out["t_assumptions_3_4"]) == pytest.approx(need, rel=1e-12)

    def a3(t):
        return next(c for c in check_scenario(sc, "robust", e_x=eb.e_x, rho1=rho1_at(sc, t))
                    if "Assumption 3" in c.reference)

    t = out["t_assumptions_3_4"]
    assert a3(t).passed and not a3(0.98 * t).passed  # the earliest time, tight
    # the goal check needs ρ₁ < ‖d_i‖ − d_s,robust − e_x < 0: it never holds, so no time passes every check
    assert out["t_all_checks"] is None
    assert out["certificate"]["t"] == pytest.approx(t) and out["certificate"]["rho1"] == pytest.approx(need)


def test_warmup_states_both_readings_of_26_and_uses_the_filters():
    """(26) read literally, Σ̇ = −Σ Σ_ε⁻¹ Σ in seconds, solves to Σ(t) = Σ_ε/(1 + t) (reference: the
    scalar Riccati equation integrated by scipy), so Assumption 3's need ρ₁ = 3·sqrt(2Σ) is met 1/dt times
    later than under the intensity reading, which the discrete filter follows (the test above)."""
    from scipy.integrate import solve_ivp

    sc = load_scenario("paper-sim").with_overrides({"robots.initial": [[0.0, 5.0]], "robots.offsets": [[0.0, 3.0]],
                                                     "human.waypoints": []})
    need = (2.5 - 2.1) / 2
    hit = lambda t, y: 3 * math.sqrt(2 * y[0]) - need  # noqa: E731
    hit.terminal = True
    sol = solve_ivp(lambda t, y: [-y[0] ** 2 / 0.1], (0, 100), [0.1], events=hit, rtol=1e-12, atol=1e-15)
    literal = float(sol.t_events[0][0])
    eb = ErrorBounds(math.sqrt(2) * 0.5, math.sqrt(2) * 0.1, "test")
    out = synthesize_warmup(sc, "robust", 0.0, 10.0, np.zeros((1, 2)), eb,
                            Resolution(cell=1.0, initial=4.0, max_boxes=300))
    used, lit = out["readings"]
    assert used["used"] and not lit["used"] and used["reading"] == "intensity" and lit["reading"] == "literal"
    assert used["t_assumptions_3_4"] == out["t_assumptions_3_4"]
    assert lit["t_assumptions_3_4"] == pytest.approx(literal, rel=1e-6)
    assert lit["t_assumptions_3_4"] == pytest.approx(used["t_assumptions_3_4"] / 0.05, rel=1e-9)
    assert rho1_at(sc, literal, "literal") == pytest.approx(need, rel=1e-6)
    assert f"from t = {lit['t_assumptions_3_4']:.4g} s" in out["statement"] and "read literally" in out["statement"]


def test_no_gain_statement_names_the_obstruction_it_computed(gain_run):
    """Where no gain certifies, the statement says why, from the runs: the gains whose box budget ran
    out, and a confirmed state where g·ĝ ≤ 0, so V̇ ≥ e_v‖g‖ > 0 for every k (v_h = 0 here) — checked
    against the transcription's gradients (tests/paper_reference.py) at the reported errors."""
    import mpmath as mp

    import paper_reference as ref

    _, d = gain_run
    syn = json.loads((d / "certificate.json").read_text())["synthesis"]
    assert syn["chosen_gain"] is None and "no gain in the range certifies" in syn["statement"]
    short = [r["gain"] for r in syn["table"] if r["budget_exhausted"]]
    if short:
        assert "the box budget ran out at k = " + ", ".join(f"{k:.4g}" for k in short) in syn["statement"]
    else:
        assert "budget ran out" not in syn["statement"]
    obs = [r["obstruction"] for r in syn["table"] if r["obstruction"]]
    assert obs, "LONE's errors (ρ₁ = 1.34 m) turn ĝ against g somewhere"
    ob = obs[-1]
    sc = load_scenario(d / "lone.toml")
    P, L = sc.nominal_params(), sc.law_params("robust")
    x, e_i, e_h = np.asarray(ob["x"]), np.asarray(ob["e_i"]), np.asarray(ob["e_h"])
    assert np.linalg.norm(e_i) <= sc.rho1 + 1e-12
    g = ref.grad_V_i(x, (0.0, 0.0), (0.0, 3.0), [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta, P.d_s_h)
    gh = ref.grad_V_i(x + e_i, e_h, (0.0, 3.0), [], L.R, L.x0, L.d_s, L.R_z, L.R_s, L.delta, L.d_s_h)
    dot = float(g[0] * gh[0] + g[1] * gh[1])
    assert dot <= 1e-12 and dot == pytest.approx(ob["g_dot_ghat"], rel=1e-4, abs=1e-12)
    e_v = math.sqrt(2) * 0.1  # the measurement estimator's √2·Δ_v
    assert ob["floor"] == pytest.approx(e_v * float(mp.sqrt(g[0] ** 2 + g[1] ** 2)), rel=1e-6)
    assert f"= {ob['floor']:.3g} > 0 there whatever the gain" in syn["statement"]
