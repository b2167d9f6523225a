"""A verdict that says only what was proved: a budget that runs out is said and never complete,
signals end with a partial certificate marked interrupted (130/143/129), bad options are refused
before any computation (exit 2, one `error:` line), and the worst case of V̇ comes with a sound
upper bound that an independent search (tests/paper_reference.py) falls inside.

Independent references:
* the certifiable scenario (tests/certify/scenarios/certifiable.toml) has no position errors and a
  human at rest, so V̇ = −k‖g‖² + ε_v·g ≤ −k‖g‖² + e_v‖g‖ ≤ e_v²/(4k), with equality where
  ‖g‖ = e_v/(2k) and ε_v along g: the worst case is e_v²/(4k) wherever that level of ‖∇V_i‖ is
  reached inside the region (found here by a root search of the transcription's ‖∇V_i‖ on a ray);
* a lone robot with a moving human (‖v_h‖ ≤ 0.5, no errors): V̇ = −‖g‖² + v_h·s with
  s = ∇_{x_i}V_i + ∇_{x_h}V_i (the goal moves with the human), maximised over v_h by
  −‖g‖² + 0.5‖s‖; the test computes g and s from the transcription (mpmath derivatives of V_i,
  s as the derivative along a common translation of x_i and x_h) and searches a grid plus
  Nelder–Mead over the region.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import mpmath as mp
import numpy as np
import pytest
from scipy.optimize import minimize

import paper_reference as ref
from analysis.certify.certify import certify
from analysis.certify.verify import Resolution, Setting
from analysis.certify.worst import WORST_CELL, worst_case
from analysis.scenario import load_scenario
from safety.params import BarrierParams

SCENARIO = Path(__file__).parent / "scenarios" / "certifiable.toml"
EXE = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"
# the lone robot of tests/certify/test_critical.py, at a resolution that takes a few seconds
LONE = ["paper-sim", "--set", "robots.initial=[[0, 5]]", "--set", "robots.offsets=[[0, 3]]",
        "--set", "human.waypoints=[]", "--resolution", "0.5", "--no-simulation"]


def run(*args):
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=600)


# --- budget -----------------------------------------------------------------------------
def test_a_budget_that_runs_out_makes_the_verdict_say_so():
    cert = certify(load_scenario(SCENARIO), resolution=Resolution(cell=1 / 64, max_boxes=300), bar=False,
                   measure=False, worst_budget=200)
    ex = [e for e in cert["decrease"] if e["budget_exhausted"]]
    assert ex and not cert["complete"] and not cert["verdict"]["certified"]
    [line] = [r for r in cert["verdict"]["reasons"] if "box budget ran out" in r]
    assert "--max-boxes 300" in line and f"in {len(ex)} region(s)" in line and "not complete" in line


# --- bad options --------------------------------------------------------------------------
@pytest.mark.parametrize("flag, value, rule", [
    ("--human-at", "nan,0", "finite"),
    ("--human-at", "0,inf", "finite"),
    ("--human-at", "30,0", "outside the workspace W_c"),
    ("--human-at", "1;2", "expected X,Y"),
    ("--resolution", "1e-12", "budget would run out"),
    ("--worst-boxes", "0", "≥ 1"),
])
def test_bad_options_are_refused_before_computing(tmp_path, flag, value, rule):
    out = tmp_path / "o"
    r = run("certify", str(SCENARIO), "--out", str(out), "--no-progress", flag, value)
    assert r.returncode == 2, (r.stdout, r.stderr)
    [line] = r.stderr.strip().splitlines()
    assert line.startswith(f"formsafe certify: error: {flag}") and rule in line, line
    assert "Traceback" not in r.stderr and not (out / "certificate.json").exists()


# --- signals --------------------------------------------------------------------------------
@pytest.mark.parametrize("sig, code, name", [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM"),
                                             (signal.SIGHUP, 129, "SIGHUP")])
def test_a_signal_writes_a_partial_certificate_marked_interrupted(tmp_path, sig, code, name):
    out = tmp_path / "o"
    p = subprocess.Popen([EXE, "certify", *LONE, "--out", str(out), "--progress"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env={**os.environ, "COLUMNS": "100"})
    seen = b""
    while b"%|" not in seen:  # the regions' progress bar: the verification has started
        chunk = os.read(p.stderr.fileno(), 256)
        assert chunk, seen.decode(errors="replace")
        seen += chunk
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=300)
    stderr = (seen + stderr).decode(errors="replace")
    assert p.returncode == code, (stdout, stderr)
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["interrupted"] == {"signal": name, "exit_code": code}
    assert not cert["complete"] and not cert["verdict"]["certified"]
    assert any(r.startswith(f"interrupted by {name}") for r in cert["verdict"]["reasons"])
    assert (out / "report.html").exists() and "Interrupted" in (out / "report.html").read_text()
    assert f"interrupted ({name})" in stderr and "Traceback" not in stderr


# --- the worst case ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def certifiable():
    sc = load_scenario(SCENARIO)
    return sc, certify(sc, bar=False, measure=False)


def test_worst_case_is_the_analytic_maximum_within_the_reported_bound(certifiable):
    sc, cert = certifiable
    k, e_v = float(sc.get("control.gain")), cert["bounds"]["e_v"]
    exact = e_v ** 2 / (4 * k)
    # the transcription reaches ‖∇V_i‖ = e_v/(2k) on the ray x_id + t(1, 0), t in (0.3, 3): inside every region
    human, goal = (0.0, -5.01), (0.0, -0.01)

    def excess(t):
        g = ref.grad_V_i((goal[0] + t, goal[1]), human, (0.0, 5.0), [], 5.5, (0.0, 0.0), 1.2, 5.2, 6.0, 3.0)
        return mp.sqrt(g[0] ** 2 + g[1] ** 2) - e_v / (2 * k)

    assert excess(0.3) < 0 < excess(3.0)
    t = float(mp.findroot(excess, (0.3, 3.0), solver="anderson"))
    assert 0.5 < t < 2.5
    [e] = [e for e in cert["decrease"] if e["theorem"] == 4]
    w = e["worst"]
    assert [r["margin"] for r in w["by_margin"]] == [0.05, 0.15, 0.5] and w["found"] == w["by_margin"][0]["found"]
    for r in w["by_margin"]:
        assert r["found"] <= exact * (1 + 1e-9) and r["found"] == pytest.approx(exact, rel=1e-4)
        assert r["found"] <= r["upper_bound"] and exact <= r["upper_bound"]
        assert abs(exact - r["found"]) <= r["gap"] + 1e-12 and r["gap"] == pytest.approx(r["upper_bound"] - r["found"])
        assert r["confirmed"] == pytest.approx(r["found"], rel=1e-6)
        assert np.linalg.norm(r["errors"]["eps_v"]) == pytest.approx(e_v)
        # where it is found, ‖∇V_i‖ = e_v/(2k) by the transcription
        g = ref.grad_V_i(r["at"], human, (0.0, 5.0), [], 5.5, (0.0, 0.0), 1.2, 5.2, 6.0, 3.0)
        assert float(mp.sqrt(g[0] ** 2 + g[1] ** 2)) == pytest.approx(e_v / (2 * k), rel=1e-2)


P = BarrierParams(R=12.0, x0=(0.0, 0.0), d_s=2.1)
MOVING = dict(offset=(0.0, 4.0), human=(0.0, 0.0), v_max=0.5)


def _reference_W(x) -> float:
    """−‖g‖² + v_max‖s‖ from the transcription: g = ∇_{x_i}V_i, s = d/dε V_i(x_i + εe, x_h + εe)."""
    args = (MOVING["offset"], [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    g = ref.grad_V_i(x, MOVING["human"], *args)
    s = [mp.diff(lambda eps: ref.V_i((x[0] + eps * a, x[1] + eps * b),
                                     (MOVING["human"][0] + eps * a, MOVING["human"][1] + eps * b), *args), 0)
         for a, b in ((1, 0), (0, 1))]
    return float(-(g[0] ** 2 + g[1] ** 2) + MOVING["v_max"] * mp.sqrt(s[0] ** 2 + s[1] ** 2))


def test_worst_case_bound_holds_against_an_independent_search_with_a_moving_human():
    """The region R_m lies in {dist ≥ m} and holds {dist ≥ m + √2·h} (h = max(res.cell, WORST_CELL)/2, worst.py's
    doc), and sup over R_m lies in [found, upper_bound]: so the transcription's maximum over the inner
    set is ≤ upper_bound and its maximum over the outer set is ≥ found."""
    m, res = 0.5, Resolution(cell=0.25)
    st = Setting(params_V=P, params_law=P, **MOVING)
    w = worst_case(st, res, m, np.random.default_rng(0), budget=60_000)
    assert w.found is not None and w.found > 0 and w.found <= w.upper_bound
    assert w.confirmed == pytest.approx(w.found, rel=1e-6) and w.gap == pytest.approx(w.upper_bound - w.found)
    goal = np.asarray(st.goal)
    h = max(res.cell, WORST_CELL) / 2  # the side at which the region is built

    def region(margin):
        def inside(x) -> bool:
            return (np.linalg.norm(x) <= P.R - margin and np.linalg.norm(x - MOVING["human"]) >= P.d_s + margin
                    and np.linalg.norm(x - goal) >= res.cell + margin - m)
        return inside

    def search(inside) -> float:
        a = np.arange(-P.R, P.R + 1e-9, 1.0)
        grid = [np.array(p) for p in np.stack(np.meshgrid(a, a), -1).reshape(-1, 2) if inside(np.array(p))]
        # and the circle where W peaks: just inside the workspace's edge
        th = np.linspace(0, 2 * math.pi, 180, endpoint=False)
        grid += [p for p in (P.R - 0.5 - 1e-9) * np.column_stack([np.cos(th), np.sin(th)]) if inside(p)]
        grid += [p for p in (P.R - 0.5 - math.sqrt(2) * h - 1e-9) * np.column_stack([np.cos(th), np.sin(th)])
                 if inside(p)]
        vals = [_reference_W(p) for p in grid]
        best = max(vals)
        for j in np.argsort(vals)[-3:]:
            sol = minimize(lambda p: -_reference_W(p) if inside(p) else 1e3, grid[j], method="Nelder-Mead",
                           options={"xatol": 1e-5, "fatol": 1e-10, "maxiter": 200})
            best = max(best, -sol.fun)
        return best

    inner = search(region(m + math.sqrt(2) * h))
    assert inner <= w.upper_bound + 1e-12  # sound: nothing in the region beats the bound
    outer = search(region(m))
    assert outer >= w.found - 1e-9  # the found value is attained in the region (the transcription agrees)
