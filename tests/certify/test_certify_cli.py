"""`formsafe certify` through the command line on a scenario whose certificate holds everywhere but
in the band of cells meeting W_c's edge (exit 4, and that is the only reason), its numbers against
independent derivations, --e-x/--e-v, the scope (every task by default, printed first), and the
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

import argparse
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


def test_certify_says_the_decrease_is_certified_nowhere_when_only_the_edge_band_is_unproved(certified):
    """ρ_max = 5.5 m reaches into the band of cells that meet W_c's edge, which no enclosure bounds:
    counted as unproved, they leave V̇ < 0 certified nowhere (exit 4), and that is the only reason;
    without them the region would be certified outside ρ_max (what the certificate used to claim)."""
    r, out, cert = certified
    assert r.returncode == 4, (r.stdout, r.stderr)
    assert "NOT CERTIFIABLE" in r.stdout
    assert all(c["passed"] for c in cert["checks"]) and cert["complete"] and cert["interrupted"] is None
    th4 = next(e for e in cert["decrease"] if e["theorem"] == 4)
    reach = math.dist(GOAL, (0.0, 0.0)) + R                             # 5.51: the farthest point of W_c
    assert th4["workspace_reach"] == pytest.approx(reach, abs=1e-12)
    assert th4["counts"]["edge"] > 0 and th4["areas"]["edge"] > 0
    assert th4["rho_certified"] >= reach and not th4["agrees_with_rho_max"]
    assert th4["rho_certified_off_edge"] <= th4["rho_max_paper"] < reach
    [reason] = cert["verdict"]["reasons"]
    assert "certified nowhere" in reason and "edge of V_i's domain" in reason and f"{th4['counts']['edge']} cells" in reason
    assert reason in r.stdout
    # the edge cells (merged into rectangles of whole edge cells) lie on W_c's circle or the human's
    # safety circle: each rectangle reaches inside and outside one of them
    cells = np.asarray(th4["cells"])
    edge = cells[cells[:, 4] == 4]

    def near_far(p):
        lo, hi = edge[:, 0:2] - p, edge[:, 2:4] - p
        near = np.linalg.norm(np.maximum(np.maximum(lo, -hi), 0.0), axis=1)
        return near, np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi)), axis=1)

    n0, f0 = near_far(np.zeros(2))
    nh, fh = near_far(np.asarray(HUMAN))
    assert np.all(((n0 <= R) & (f0 >= R)) | ((nh <= D_S + 1e-9) & (fh >= D_S - 1e-9))
                  | (np.abs(edge[:, 0]) < 1e-9) | (np.abs(edge[:, 2]) < 1e-9))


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


def test_the_default_scope_is_the_start_and_every_task_and_is_printed_first(tmp_path, capsys):
    """The human positions the scope names (printed first, and in certificate.json) are exactly those
    verified: by default the start and every task; --start-only the start; --human-at the given ones."""
    from analysis.certify.cli import add_certify_arguments, run_certify

    waypoint = "human.waypoints=[{position = [0.0, -4.9], speed = 0.5}]"
    runs = {}
    for name, flag in (("default", []), ("start", ["--start-only"]), ("all", ["--all-tasks"]),
                       ("given", ["--human-at", "0.1,-4.8"])):
        out = tmp_path / name
        p = argparse.ArgumentParser()
        add_certify_arguments(p)
        code = run_certify(p.parse_args([str(SCENARIO), "--out", str(out), "--no-progress", "--no-simulation",
                                         "--set", waypoint, "--resolution", "0.5", "--worst-boxes", "200",
                                         "--max-boxes", "3000", *flag]))
        stdout = capsys.readouterr().out
        assert code == 4
        cert = json.loads((out / "certificate.json").read_text())
        verified = sorted({tuple(e["human"]) for e in cert["decrease"]})
        assert sorted(map(tuple, cert["scope"]["human_positions"])) == verified
        assert stdout.splitlines()[0].startswith("scope: Theorem 4")
        printed = re.search(r"human at: (.*?) — (.*?); (\d+) position", stdout)
        assert int(printed.group(3)) == len(verified)
        assert [tuple(map(float, p.split(", "))) for p in re.findall(r"\(([-\d.e]+, [-\d.e]+)\)", printed.group(1))] \
            == [tuple(p) for p in cert["scope"]["human_positions"]]
        runs[name] = verified
    assert runs["default"] == runs["all"] == sorted([HUMAN, (0.0, -4.9)])
    assert runs["start"] == [HUMAN]
    assert runs["given"] == [(0.1, -4.8)]


def test_advice_names_the_largest_e_v_that_gives_30_a_solution_and_it_is_tight(tmp_path):
    """--e-v 0.6 leaves (30) without a solution; the advice's largest e_v (kλ·min V_i on the last sphere)
    gives it one just below and none just above, and the smallest gain likewise (each a certification)."""
    from analysis.certify.certify import certify
    from analysis.certify.verify import Resolution
    from analysis.scenario import load_scenario

    out = tmp_path / "o"
    r = run("certify", str(SCENARIO), "--out", str(out), "--no-progress", "--no-simulation",
            "--resolution", "0.5", "--worst-boxes", "200", "--e-v", "0.6")
    assert r.returncode == 4, r.stderr
    cert = json.loads((out / "certificate.json").read_text())
    adv = {a["quantity"]: a for a in cert["advice"]}
    e_v_max, k_min = adv["e_v"]["would_pass"], adv["gain k"]["would_pass"]
    s = cert["sphere"][0]
    assert e_v_max == pytest.approx(K * s["lam"] * s["min_V"][-1], rel=1e-12) and e_v_max < 0.6
    assert k_min == pytest.approx(0.6 / (s["lam"] * s["min_V"][-1]), rel=1e-12) and k_min > K
    assert "what would pass" in r.stdout and adv["e_v"]["text"] in r.stdout
    assert all(a in cert["verdict"]["advice"] for a in (adv["e_v"]["text"], adv["gain k"]["text"]))
    sc = load_scenario(SCENARIO)
    coarse = Resolution(cell=2.0, initial=2.0, max_boxes=50)  # (30) is solved on spheres, not by the cells

    def rho2(scenario, e_v):
        c = certify(scenario, resolution=coarse, e_v=e_v, bar=False, measure=False, worst_budget=10)
        return c["sphere"][0]["rho2"]

    assert rho2(sc, e_v_max * (1 - 1e-6)) is not None and rho2(sc, e_v_max * (1 + 1e-6)) is None
    assert rho2(sc.with_overrides({"control.gain": k_min * (1 + 1e-6)}), 0.6) is not None
