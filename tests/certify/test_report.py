"""certify end to end on a small scenario: certificate.json, report.html opened in headless Chromium."""

import argparse
import json
import re
import shutil
import subprocess

import pytest

from analysis.certify.cli import EXIT_BAD_INPUT, EXIT_NOT_CERTIFIABLE, add_certify_arguments, run_certify

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _args(*argv):
    p = argparse.ArgumentParser()
    add_certify_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cert")
    code = run_certify(_args("paper-sim", "--out", str(out), "--resolution", "1.0", "--initial-cell", "4",
                             "--max-boxes", "1500", "--no-progress", "--start-only", "--worst-boxes", "2000"))
    return code, out


def test_paper_sim_is_not_certifiable_with_reasons(run, capsys):
    code, out = run
    assert code == EXIT_NOT_CERTIFIABLE
    cert = json.loads((out / "certificate.json").read_text())
    assert not cert["verdict"]["certified"]
    assert any("Assumption 3" in r for r in cert["verdict"]["reasons"])
    assert cert["scenario_sha256"] and cert["formsafe_version"]
    th4 = [e for e in cert["decrease"] if e["theorem"] == 4]
    assert len(th4) == 4 and all(e["cells"] for e in th4)
    # one line per distinct reason: the four robots' identical region reasons are one line naming them all
    region_lines = [r for r in cert["verdict"]["reasons"] if "(32)" in r]
    kinds = {(e["rho_max_paper"] is None, e["rho_certified"] >= e["workspace_reach"]) for e in th4
             if not e.get("agrees_with_rho_max")}
    assert len(region_lines) == len(kinds) < len(th4)
    for e in th4:
        if not e.get("agrees_with_rho_max"):
            assert any(str(e["robot"]) in line and str(e["human"]) in line for line in region_lines)


def test_bad_scenario_is_an_input_error(tmp_path):
    assert run_certify(_args("no-such-scenario", "--out", str(tmp_path))) == EXIT_BAD_INPUT


def test_report_opens_in_headless_chromium(run, tmp_path):
    assert CHROMIUM, "headless Chromium is needed: apt-get install -y chromium"
    _, out = run
    page = out / "report.html"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'ud'}",
           "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000", "--dump-dom", page.as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    dom = res.stdout
    m = re.search(r'data-figures="(\d+)/(\d+)"', dom)
    assert m, dom[:500]
    loaded, total = int(m.group(1)), int(m.group(2))
    assert total >= 5 and loaded == total
    assert 'data-errors="0"' in dom
    assert "CONSOLE" not in res.stderr or not re.search(r"CONSOLE.*(Error|error)", res.stderr)


def test_one_map_for_one_region_answering_two_theorems():
    """Theorem 1 and Theorem 1 at rest with a human that never moves are one region: one map names both;
    a different region (other cells, or Theorem 4's field) keeps its own map."""
    import copy

    from analysis.certify.report import _same_map

    e = {"theorem": 1, "robot": 0, "human": [0.0, 0.0], "goal": [0.0, 3.0], "rho_certified": 31.9,
         "rho_max_paper": None, "cells": [[0.0, 0.0, 1.0, 1.0, 0]], "counterexamples": [], "annuli": [],
         "rho_certified_off_edge": 8.7, "workspace_reach": 50.0, "areas": {}, "counts": {}}
    rest = {**copy.deepcopy(e), "theorem": "1 (human at rest)"}
    assert _same_map(e, rest)
    assert not _same_map(e, {**rest, "cells": [[0.0, 0.0, 1.0, 1.0, 2]]})
    assert not _same_map(e, {**rest, "theorem": 4})
    assert not _same_map(e, {**rest, "robot": 1})


def test_the_shared_map_names_each_theorem_in_full(tmp_path):
    """The lone robot with a human that never moves: the one map's title reads "Theorem 1 and
    Theorem 1 (human at rest)", not "Theorem 1 and 1 (...)"."""
    import re

    from analysis.cli import main

    out = tmp_path / "lone"
    assert main(["certify", "paper-sim", "--law", "nominal", "--set", "robots.initial=[[0,5]]", "--set",
                 "robots.offsets=[[0,3]]", "--set", "human.waypoints=[]", "--resolution", "4", "--initial-cell", "4",
                 "--max-boxes", "200", "--no-simulation", "--no-progress", "--out", str(out)]) == 4
    page = (out / "report.html").read_text()
    titles = re.findall(r"Theorem 1 and Theorem 1 \(human at rest\), robot 0", page)
    assert titles and "Theorem 1 and 1" not in page



def test_a_map_draws_a_certified_radius_only_inside_the_workspaces_reach():
    """A radius at or beyond the reach is "certified nowhere" in the map's title: the map does not
    draw it as "certified ρ" too (paper-sim's maps drew ρ = 32.2 m, where the reach is 31.9 m)."""
    from analysis.certify.report import _certified_circle

    e = {"rho_certified": 12.5, "workspace_reach": 32.1}
    assert _certified_circle(e) == 12.5
    assert _certified_circle({**e, "rho_certified": 32.1}) is None
    assert _certified_circle({**e, "rho_certified": 32.2}) is None
    assert _certified_circle({**e, "rho_certified": float("inf")}) is None
