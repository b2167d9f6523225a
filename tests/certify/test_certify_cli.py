"""`formsafe certify` through the command line on a scenario that certifies (exit 0,
certified: true), its numbers against independent derivations, --e-x/--e-v, --all-tasks, and the
report's claimed-vs-measured table.

The scenario (tests/certify/scenarios/certifiable.toml, its comment says why it is built so):
one robot, goal d = (0, 5) from a human at rest at (0, −5.01), W_c of R = 5.5 around 0, d_s = 1.2,
exact own and human positions, Δ_v = 0.35355, gain k = 5.  Independently:
  ρ₁ = 3·sqrt(σ_x² + σ_y²) = 0                              (Lemma 3, Assumption 3)
  e_x = √2·Δ_p = 0, e_v = √2·Δ_v = 0.499995                 (uniform per coordinate, measurement)
  λ = min over the spheres ‖x − x_id‖ = ρ of ‖∇V_i‖/V_i      (30), from tests/paper_reference.py
  ρ₂: the smallest sphere from which min V_i ≥ e_v/(kλ)      (30) with the gain: (31) reads e_v < k‖∇V_i‖
  ρ_max = max(ρ₁ + e_x, ρ₂)                                  (32)
"""

from __future__ import annotations

import html
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCENARIO = Path(__file__).parent / "scenarios" / "certifiable.toml"
EXE = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"
R, GOAL, HUMAN, D, D_S, R_Z, R_S, DELTA, K = 5.5, (0.0, -0.01), (0.0, -5.01), (0.0, 5.0), 1.2, 5.2, 6.0, 3.0, 5.0
DELTA_V = 0.35355


def run(*args):
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def certified(tmp_path_factory):
    out = tmp_path_factory.mktemp("cert") / "out"
    r = run("certify", str(SCENARIO), "--out", str(out), "--no-progress")
    return r, out, json.loads((out / "certificate.json").read_text())


def _sphere(rho, n=120):
    """Points of the sphere ‖x − x_id‖ = ρ inside V_i's domain (inside W_c, outside the human's disc)."""
    th = np.linspace(0, 2 * math.pi, n, endpoint=False)
    pts = np.array(GOAL) + rho * np.column_stack([np.cos(th), np.sin(th)])
    keep = (np.linalg.norm(pts, axis=1) < R) & (np.linalg.norm(pts - HUMAN, axis=1) > D_S)
    return pts[keep]


def _reference(fn, pts):
    import paper_reference as ref

    args = (HUMAN, D, [], R, (0.0, 0.0), D_S, R_Z, R_S, DELTA)
    if fn == "V":
        return np.array([float(ref.V_i(p, *args)) for p in pts])
    out = []
    for p in pts:
        g = ref.grad_V_i(p, *args)
        out.append(math.hypot(float(g[0]), float(g[1])) / float(ref.V_i(p, *args)))
    return np.array(out)


def test_certify_exits_0_with_certified_true(certified):
    r, out, cert = certified
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "CERTIFIED" in r.stdout and "NOT CERTIFIABLE" not in r.stdout
    assert cert["verdict"] == {"certified": True, "reasons": []}
    assert cert["complete"] and all(c["passed"] for c in cert["checks"])
    th4 = next(e for e in cert["decrease"] if e["theorem"] == 4)
    assert th4["rho_certified"] <= th4["rho_max_paper"] and th4["agrees_with_rho_max"]


def test_certificate_numbers_against_the_paper_formulas(certified):
    _, _, cert = certified
    b = cert["bounds"]
    assert b["rho1"]["rho1"] == 0.0                                     # 3·sqrt(0 + 0)
    assert b["e_x"] == 0.0 and b["e_v"] == pytest.approx(math.sqrt(2) * DELTA_V, rel=1e-12)
    s = cert["sphere"][0]
    # λ: the reference's minima of ‖∇V‖/V on the spheres around the certificate's minimiser
    radii = s["radii"]
    k = int(np.argmin(s["min_ratio"]))
    ref_min = {radii[j]: _reference("ratio", _sphere(radii[j])).min() for j in (k - 1, k, k + 1)}
    assert s["lam"] == pytest.approx(min(ref_min.values()), rel=2e-3)   # 120 samples vs ipopt's optimum
    assert s["lam"] <= min(ref_min.values()) * (1 + 1e-9)                # ipopt's minimum is at most the samples'
    # ρ₂: e_v/(kλ) lies between min V on the spheres 5.25 and 5.5 (reference), so ρ₂ = 5.5
    level = b["e_v"] / (K * s["lam"])
    v525, v55 = _reference("V", _sphere(5.25)).min(), _reference("V", _sphere(5.5)).min()
    assert v525 < level < v55, (v525, level, v55)
    assert s["rho2"] == 5.5 and s["rho_max"] == max(0.0 + 0.0, 5.5)
    assert s["min_V"][radii.index(5.25)] == pytest.approx(v525, rel=2e-3)
    assert s["min_V"][radii.index(5.5)] == pytest.approx(v55, rel=2e-3)


def test_report_shows_the_claims_beside_the_measured_values(certified):
    """certificate.json's claimed-vs-measured rows are the report's table, value for value."""
    _, out, cert = certified
    page = (out / "report.html").read_text()
    assert "Claimed and measured" in page
    m = cert["measured"]
    assert m["completed"] and m["mean_goal_error_last_20pct"] < 0.5   # the robot reached its goal region
    table = page[page.index("Claimed and measured"):]
    rows = re.findall(r"<tr><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td></tr>", table)
    by_quantity = {html.unescape(q): (html.unescape(c), b, v, mark) for q, c, b, v, mark in rows}
    for row in m["rows"]:
        claim, bound, measured, mark = by_quantity[row["quantity"]]
        assert claim == row["claim"]
        assert float(bound) == pytest.approx(row["bound"], rel=1e-4)
        if row["measured"] is None:
            assert measured == "—" and mark == "—"
        else:
            assert float(measured) == pytest.approx(row["measured"], rel=1e-4, abs=1e-12)
            assert "holds" in mark                                         # every claim held in this run
    distance = next(r for r in m["rows"] if r["quantity"] == "robot–human distance")
    assert distance["measured"] > D_S


def test_error_bounds_from_the_command_line(tmp_path):
    """--e-v larger than kλ·sup V = kλ puts e_v/(kλ) above 1 > V_i: (30) has no solution, exit 4,
    the reason says so; --e-x is recorded and enters the goal check's right-hand side."""
    out = tmp_path / "o"
    r = run("certify", str(SCENARIO), "--out", str(out), "--no-progress", "--no-simulation",
            "--e-v", "0.6", "--e-x", "0.25")
    assert r.returncode == 4, (r.stdout, r.stderr)
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["bounds"]["e_x"] == 0.25 and cert["bounds"]["e_v"] == 0.6
    assert "given on the command line" in cert["bounds"]["error_source"]
    assert 0.6 / (K * cert["sphere"][0]["lam"]) > 1.0
    assert any("ρ₂ of (30) does not exist" in reason for reason in cert["verdict"]["reasons"])
    goal = next(c for c in cert["checks"] if c["name"].startswith("goal clear of the human's robust zone"))
    assert goal["rhs"] == pytest.approx(D_S + 0.0 + 0.25)   # d_s,robust + ρ₁ + e_x
    assert "ρ₂ of (30) does not exist" in r.stdout


def test_all_tasks_verifies_at_the_start_and_every_task(tmp_path):
    waypoint = "human.waypoints=[{position = [0.0, -4.9], speed = 0.5}]"
    humans = {}
    for flag in ([], ["--all-tasks"]):
        out = tmp_path / ("all" if flag else "start")
        r = run("certify", str(SCENARIO), "--out", str(out), "--no-progress", "--no-simulation",
                "--set", waypoint, "--resolution", "0.5", *flag)
        assert r.returncode in (0, 4), r.stderr
        cert = json.loads((out / "certificate.json").read_text())
        humans[bool(flag)] = sorted({tuple(e["human"]) for e in cert["decrease"]})
    assert humans[False] == [HUMAN]
    assert humans[True] == sorted([HUMAN, (0.0, -4.9)])
