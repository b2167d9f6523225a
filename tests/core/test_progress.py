"""Progress bars: on stderr when asked (--progress) or on a terminal, never on stdout, none
when stderr is a pipe unless asked; the same flags on every long command."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

FORMSAFE = [shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"]
COMMANDS = {
    "simulate": (["simulate", "paper-sim-consistent", "--set", "duration=3", "--no-plots"], "simulate paper-sim"),
    "compare": (["compare", "paper-sim-consistent", "--laws", "robust", "--set", "duration=3", "--no-plots"],
                "compare paper-sim"),
    # the lone robot of tests/certify/test_critical.py: a certification of a few seconds
    "certify": (["certify", "paper-sim", "--set", "robots.initial=[[0, 5]]", "--set", "robots.offsets=[[0, 3]]",
                 "--set", "human.waypoints=[]", "--resolution", "4", "--initial-cell", "4", "--max-boxes", "200",
                 "--no-simulation"], "certify"),
}


def run(args, tmp_path, *extra):
    env = {**os.environ, "COLUMNS": "100"}
    return subprocess.run(FORMSAFE + args + ["--out", str(tmp_path / "out"), *extra], capture_output=True, text=True,
                          env=env, timeout=600)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_progress_on_stderr_only_when_asked_or_on_a_terminal(command, tmp_path):
    args, desc = COMMANDS[command]
    asked = run(args, tmp_path / "asked", "--progress")
    assert asked.returncode in (0, 4), asked.stderr
    assert desc in asked.stderr and "%|" in asked.stderr
    assert "%|" not in asked.stdout
    piped = run(args, tmp_path / "piped")
    assert piped.returncode == asked.returncode
    assert "%|" not in piped.stderr and "%|" not in piped.stdout
    if command == "certify":  # without a terminal, one plain line per stage (issue 22: it printed nothing)
        assert f"{desc}: started" in piped.stderr, piped.stderr


def test_progress_flags_exclude_each_other(tmp_path):
    r = run(COMMANDS["simulate"][0], tmp_path, "--progress", "--no-progress")
    assert r.returncode == 2 and "not allowed with argument --progress" in r.stderr


@pytest.mark.parametrize("command", ["simulate", "compare", "certify", "demo", "fly", "campaign", "report", "predict",
                                     "identify"])
def test_every_long_command_takes_both_flags(command):
    from analysis.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(_minimal(command) + ["--progress"]).progress is True
    assert parser.parse_args(_minimal(command) + ["--no-progress"]).progress is False
    assert parser.parse_args(_minimal(command)).progress is None  # decided by the terminal


def _minimal(command):
    """The shortest argument list the command's parser accepts."""
    return {"simulate": ["simulate", "s", "--out", "o"], "compare": ["compare", "s", "--out", "o"],
            "certify": ["certify", "s", "--out", "o"], "demo": ["demo"],
            "fly": ["fly", "s", "--vehicle", "udpin://127.0.0.1:1"], "campaign": ["campaign", "s", "--out", "o", "--trials", "1"],
            "report": ["report", "d"], "predict": ["predict", "d"], "identify": ["identify", "f", "--out", "o"]}[command]


def test_without_a_terminal_each_stage_is_one_line_on_stderr(tmp_path):
    """No flag and stderr a pipe: no bar, but one plain line per stage (a long run is never
    silent in a log file), none on stdout; --no-progress silences them."""
    args = ["compare", "paper-sim-consistent", "--laws", "robust,nominal", "--set", "duration=3", "--no-plots"]
    piped = run(args, tmp_path / "piped")
    assert piped.returncode == 0, piped.stderr
    lines = [ln for ln in piped.stderr.splitlines() if ln.startswith("compare paper-sim-consistent: ")]
    assert len(lines) == 3, piped.stderr  # started, after the first run, the second run done
    assert lines[0].startswith("compare paper-sim-consistent: started, 2 run(s)")
    assert "1/2 run(s), robust, seed 1" in lines[1] and lines[-1].startswith("compare paper-sim-consistent: 2/2 run(s) done")
    assert "simulate " not in piped.stderr  # the runs inside a stage print no lines of their own
    assert "%|" not in piped.stderr and "started" not in piped.stdout
    quiet = run(args, tmp_path / "quiet", "--no-progress")
    assert "started" not in quiet.stderr


def test_report_prints_its_stages(tmp_path):
    sim = run(["simulate", "paper-sim-consistent", "--set", "duration=2", "--no-plots", "--no-progress"], tmp_path)
    assert sim.returncode == 0, sim.stderr
    env = {**os.environ, "COLUMNS": "100"}
    rep = subprocess.run(FORMSAFE + ["report", str(tmp_path / "out")], capture_output=True, text=True, env=env,
                         timeout=600)
    assert rep.returncode == 0, rep.stderr
    assert "3/3 stage(s) done, report.html written" in rep.stderr and "plots drawn" in rep.stderr
