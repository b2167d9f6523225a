"""One name per thing: `--vehicle-model FILE` on simulate, compare and campaign is the older
`--set vehicle.file=FILE`; an unknown option or command gets a did-you-mean (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis.cli import build_parser, main

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "scenarios" / "vehicles" / "px4-sih.toml"


def test_vehicle_model_is_the_set_vehicle_file_spelling(tmp_path):
    common = ["simulate", "paper-sim-consistent", "--set", "duration=3", "--no-plots", "--no-progress"]
    assert main(common + ["--vehicle-model", str(MODEL), "--out", str(tmp_path / "a")]) == 0
    assert main(common + ["--set", f"vehicle.file={MODEL}", "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / n / "metrics.json").read_text()) for n in "ab")
    assert a["final_goal_error"] == b["final_goal_error"]
    plain = tmp_path / "c"
    assert main(common + ["--out", str(plain)]) == 0
    assert json.loads((plain / "metrics.json").read_text())["final_goal_error"] != a["final_goal_error"]


@pytest.mark.parametrize("command", ["simulate", "compare", "campaign", "predict"])
def test_every_command_that_runs_a_vehicle_takes_vehicle_model(command):
    argv = {"simulate": ["simulate", "s", "--out", "o"], "compare": ["compare", "s", "--out", "o"],
            "campaign": ["campaign", "s", "--out", "o", "--trials", "1"], "predict": ["predict", "d"]}[command]
    assert build_parser().parse_args(argv + ["--vehicle-model", "m.toml"]).vehicle_model == Path("m.toml")


def test_a_missing_vehicle_model_is_one_line_naming_the_option(tmp_path, capsys):
    assert main(["simulate", "paper-sim", "--vehicle-model", str(tmp_path / "nope.toml"), "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--vehicle-model" in err and "no such file" in err


@pytest.mark.parametrize("argv, hint", [
    (["simulate", "paper-sim", "--out", "o", "--vehicle-modle", "f"], "did you mean --vehicle-model?"),
    (["simulat", "paper-sim"], "did you mean simulate?"),
    (["compare", "crossing", "--out", "o", "--lwas", "qp"], "did you mean --laws"),
])
def test_unknown_names_get_a_did_you_mean(argv, hint, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2 and hint in capsys.readouterr().err


def test_an_unknown_scenario_key_gets_the_closest_keys(tmp_path, capsys):
    assert main(["simulate", "paper-sim", "--set", "noise.sigma=0.1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "noise.sigma = 0.1: unknown key (did you mean noise.sigma_" in err and err.count("\n") == 1
    toml = (REPO / "scenarios" / "paper-sim.toml").read_text().replace("\nR_s = ", "\nR_sensing = ", 1)
    (tmp_path / "s.toml").write_text(toml)
    assert main(["simulate", str(tmp_path / "s.toml"), "--out", str(tmp_path / "p")]) == 2
    assert "barrier.R_sensing" in (err := capsys.readouterr().err) and "did you mean barrier.R_s" in err


@pytest.mark.parametrize("new, old", [
    (["sim-vehicles", "4", "paper-sim-px4"], ["sim-vehicles", "4", "--scenario", "paper-sim-px4"]),
    (["sim-vehicles", "1", "--vehicle-model", "v.toml"], ["sim-vehicles", "1", "--model", "v.toml"]),
    (["px4-homes", "paper-sim-px4", "--origin=47,8,500", "--sim-model", "x"],
     ["px4-homes", "paper-sim-px4", "--origin=47,8,500", "--model", "x"]),
    (["fly", "paper-sim-px4", "--vehicle", "udpin://127.0.0.1:1", "--failsafe-action", "land"],
     ["fly", "paper-sim-px4", "--vehicle", "udpin://127.0.0.1:1", "--failsafe", "land"]),
])
def test_one_name_per_thing_and_the_old_spelling_still_parses(new, old):
    from analysis.cli import build_parser

    a, b = build_parser().parse_args(new), build_parser().parse_args(old)
    keys = ("model", "failsafe")
    assert all(getattr(a, k, None) == getattr(b, k, None) for k in keys)
    assert (getattr(a, "scenario_pos", None) or getattr(a, "scenario", None)) == \
        (getattr(b, "scenario_pos", None) or getattr(b, "scenario", None))


def test_certify_usage_lists_its_laws():
    from analysis.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["certify", "paper-sim", "--out", "x", "--law", "robustt"])
    usage = build_parser()._subparsers._group_actions[0].choices["certify"].format_usage()
    assert "{nominal,robust,robust+qp,qp}" in usage


def test_the_top_level_help_and_the_scenario_loader_load_no_command_and_no_kernel():
    """`formsafe --help` (and a mistyped command) needs the commands' names only: no command's
    module, no Numba, no solver is imported for it; `from safety import BarrierParams` (what the
    scenario loader takes) loads safety/params.py alone."""
    import subprocess
    import sys

    probe = ("import sys, contextlib, io\n"
             "from analysis.cli import main\n"
             "with contextlib.redirect_stdout(io.StringIO()):\n"
             "    try: main(['--help'])\n"
             "    except SystemExit: pass\n"
             "from safety import BarrierParams\n"
             "print(sorted(m for m in ('numba', 'cvxpy', 'osqp', 'casadi', 'analysis.compare', 'analysis.stack',"
             " 'analysis.certify.cli', 'analysis.campaign.cli', 'flight.cli', 'safety.barriers', 'safety.qp_filter')"
             " if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
