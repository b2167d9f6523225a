"""Regression tests for the hardening classes of `formsafe simulate` and `report`: each
reproduces a command that once ended in a traceback, mixed two runs or wrote private files,
and checks the documented reaction (exit code, message, files)."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

from analysis.cli import main
from analysis.scenario import ScenarioError, load_trajectory_csv

EXIT_OK, EXIT_INPUT, EXIT_STOPPED = 0, 2, 3


def _simulate(out: Path, *extra: str) -> int:
    return main(["simulate", *extra, "--no-progress", "--out", str(out)])


def test_a_run_stopped_at_t_0_is_exit_3_and_its_empty_log_reports(tmp_path, capsys):
    # paper-experiment's seed 0 draws a first human estimate inside d_s_robust of robot 1
    out = tmp_path / "o"
    assert _simulate(out, "paper-experiment", "--seed", "0", "--set", "duration=2") == EXIT_STOPPED
    err = capsys.readouterr().err
    assert "t = 0.000 s" in err and "left the barriers' domain" in err and "Traceback" not in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False
    (out / "report.html").unlink()
    assert main(["report", str(out)]) == EXIT_OK
    assert (out / "report.html").is_file()


@pytest.mark.parametrize("dropout, seeds", [(0.05, range(20)), (0.3, range(20))])
def test_dropout_of_the_first_samples_never_crashes(tmp_path, capsys, dropout, seeds):
    """The seeds that once raised 'z0[0] = [nan, nan]: the first sample must be finite'
    (4 of 20 at 0.05, 13 of 20 at 0.3): every run now starts from the first finite sample."""
    for seed in seeds:
        code = _simulate(tmp_path / f"s{seed}", "paper-sim-consistent", "--set", f"noise.dropout={dropout}",
                         "--seed", str(seed), "--set", "duration=2", "--no-plots")
        err = capsys.readouterr().err
        assert code in (EXIT_OK, EXIT_STOPPED), (seed, err)
        assert "must be finite" not in err and "Traceback" not in err


def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("mine")
    assert _simulate(target, "paper-sim", "--set", "duration=1") == EXIT_INPUT
    assert "is a file" in capsys.readouterr().err
    assert target.read_text() == "mine"


def test_an_out_holding_another_run_needs_overwrite_which_clears_it(tmp_path, capsys):
    out = tmp_path / "o"
    assert _simulate(out, "paper-sim", "--set", "duration=1") == EXIT_OK
    stale = out / "snapshots.png"         # a file of the earlier run that the new one (no plots) does not write
    assert stale.is_file()
    capsys.readouterr()
    assert _simulate(out, "paper-sim", "--set", "duration=1", "--law", "nominal", "--no-plots") == EXIT_INPUT
    assert "already holds a run" in capsys.readouterr().err and stale.exists()
    assert _simulate(out, "paper-sim", "--set", "duration=1", "--law", "nominal", "--no-plots", "--overwrite") == EXIT_OK
    assert not stale.exists() and not (out / "report.html").exists()
    assert json.loads((out / "log" / "meta.json").read_text())["law"] == "nominal"


def test_an_out_with_foreign_files_is_never_cleared(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "thesis.tex").write_text("months of work")
    (out / "metrics.json").write_text("{}")
    assert _simulate(out, "paper-sim", "--set", "duration=1", "--overwrite") == EXIT_INPUT
    assert "metrics.json (not written by formsafe) and 1 more" in capsys.readouterr().err
    assert (out / "thesis.tex").read_text() == "months of work"


def test_every_output_file_is_0644(tmp_path):
    out = tmp_path / "o"
    assert _simulate(out, "paper-sim", "--set", "duration=1") == EXIT_OK
    files = [p for p in out.rglob("*") if p.is_file()]
    assert {".json", ".html", ".png", ".npz"} <= {p.suffix for p in files}
    modes = {str(p.relative_to(out)): oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert set(modes.values()) == {"0o644"}, modes


@pytest.mark.parametrize("setting, key", [
    ("flight.bogus=1", "flight"),            # a [flight] key simulate does not use is still checked
    ("qp.mode=bogus", "mode"),               # [qp] checked although the law has no filter
    ("vehicle.bogus=1", "vehicle"),
])
def test_every_table_is_validated_at_load_whatever_the_law(tmp_path, capsys, setting, key):
    assert _simulate(tmp_path / "o", "paper-sim", "--law", "nominal", "--set", setting) == EXIT_INPUT
    err = capsys.readouterr().err
    assert f"--set {setting.split('=')[0]}=" in err and key in err and "Traceback" not in err


def test_a_huge_name_is_refused_shortened_in_the_message(tmp_path, capsys):
    assert _simulate(tmp_path / "o", "paper-sim", "--set", f'name="{"x" * 100_000}"') == EXIT_INPUT
    err = capsys.readouterr().err
    assert "100002 characters" in err and len(err) < 2000


def test_non_utf8_scenario_and_trajectory_files_name_the_file_and_byte(tmp_path, capsys):
    scenario = tmp_path / "bad.toml"
    scenario.write_bytes(b'name = "x\xff"\n')
    assert _simulate(tmp_path / "o", str(scenario)) == EXIT_INPUT
    err = capsys.readouterr().err
    assert f"{scenario}: scenario: not UTF-8 text (byte 9)" in err and "Traceback" not in err
    walk = tmp_path / "walk.csv"
    walk.write_bytes(b"t,x,y\n0,0,0\n\xfe1,1,0\n")
    with pytest.raises(ScenarioError) as err:
        load_trajectory_csv(walk, "human.trajectory")
    assert str(walk) in str(err.value) and "not UTF-8 text (byte 12)" in str(err.value), err.value
