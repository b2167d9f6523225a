"""The `formsafe` command line, run as a user would (the installed console script)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXE = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"


def run(*args, cwd=None):
    return subprocess.run([EXE, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_help_of_the_installed_command():
    """The console script itself (each subcommand's --help is tested in-process: test_cli_paths)."""
    top = run("--help")
    assert top.returncode == 0 and "simulate" in top.stdout and "Exit codes" in top.stdout
    r = run("simulate", "--help")
    assert r.returncode == 0 and "usage: formsafe simulate" in r.stdout


def test_scenarios_lists_presets_and_schema():
    r = run("scenarios")
    assert r.returncode == 0 and "paper-sim" in r.stdout and "paper-experiment" in r.stdout
    s = run("scenarios", "--schema")
    assert "barrier.d_s_robust" in s.stdout and "Assumption 3" in s.stdout


def test_simulate_writes_metrics_plots_and_report(tmp_path):
    out = tmp_path / "run"
    r = run("simulate", "paper-sim-consistent", "--out", str(out), "--law", "nominal", "--seed", "3",
            "--set", "duration=12")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in ("min_interrobot_distance", "min_human_distance", "max_critical_ratio", "max_radius",
                "final_goal_error", "mean_goal_error_last_20pct", "safety_violations", "steps", "wall_time_s",
                "seed", "scenario", "formsafe_version"):
        assert key in m, key
    assert m["seed"] == 3 and m["steps"] == 240 and m["law"] == "nominal"
    for png in ("snapshots.png", "goal_distance.png", "critical_ratio.png", "estimation_errors.png"):
        assert (out / png).stat().st_size > 10_000
    page = (out / "report.html").read_text()
    assert "<img" in page
    _check_report_metrics(page, m)
    again = run("report", str(out))
    assert again.returncode == 0 and "report.html" in again.stdout
    _check_report_metrics((out / "report.html").read_text(), json.loads((out / "metrics.json").read_text()))


def _check_report_metrics(page: str, metrics: dict) -> None:
    """Every number of metrics.json is in report.html's metrics table, at the 6 significant digits
    the report prints (parsed from its <tr><th>key</th><td>value</td></tr> rows)."""
    import html
    import re

    cells = {html.unescape(k): html.unescape(v)
             for k, v in re.findall(r"<tr><th>([^<]+)</th><td[^>]*>([^<]*)</td></tr>", page)}
    checked = 0
    for key, value in metrics.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        assert key in cells, key
        if value != value:   # NaN (e.g. a figure undefined for this run) is printed as nan
            assert cells[key] == "nan", (key, cells[key])
            continue
        assert float(cells[key]) == pytest.approx(value, rel=5e-4, abs=0), (key, cells[key], value)  # 4 digits
        checked += 1
    assert checked >= 10


def test_stopped_run_exit_code_3(tmp_path):
    r = run("simulate", "paper-sim", "--out", str(tmp_path / "x"), "--law", "nominal", "--own-estimator",
            "measurement", "--estimator", "measurement", "--seed", "1")
    assert r.returncode == 3 and "human collision (8)" in r.stderr
    assert (tmp_path / "x" / "metrics.json").is_file()


@pytest.mark.parametrize("args,needle", [
    (("simulate", "nope", "--out", "o"), "no such file and no such preset"),
    (("simulate", "paper-sim", "--out", "o", "--set", "noise.sigmax=1"), "unknown key"),
    (("simulate", "paper-sim", "--out", "o", "--set", "barrier.R_z=7"), "R_z < R_s"),
    (("simulate", "paper-sim", "--out", "o", "--seed", "-4"), "must be ≥ 0"),
])
def test_bad_input_exit_code_2_one_line(tmp_path, args, needle):
    r = run(*args, cwd=tmp_path)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


def test_unknown_law_is_a_usage_error(tmp_path):
    r = run("simulate", "paper-sim", "--out", "o", "--law", "fastest", cwd=tmp_path)
    assert r.returncode == 2 and "invalid choice" in r.stderr
