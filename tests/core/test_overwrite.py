"""`--overwrite` deletes only what formsafe wrote in --out (issue 21, data loss): user files
beside a run, in nested folders, file and folder symbolic links, the command's own inputs
inside --out, a bad command line with --overwrite, and the commands that write beside their
input (report, predict)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from analysis.cli import main
from analysis.scenario import PRESET_DIR

EXIT_OK, EXIT_INPUT = 0, 2
SHORT = ("--set", "duration=1", "--no-progress")


def _simulate(scenario: str | Path, out: Path, *extra: str, plots: bool = False) -> int:
    """A one-second simulation into out; its plots only when asked (≈ 1.5 s of matplotlib each
    time, and what --overwrite decides does not depend on which files a run wrote)."""
    return main(["simulate", str(scenario), *SHORT, *([] if plots else ["--no-plots"]), "--out", str(out), *extra])


def _tree(folder: Path) -> dict[str, bytes]:
    """Every regular file under folder with its bytes (links not followed)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.is_symlink()}


def _user_files(out: Path) -> dict[str, bytes]:
    files = {"my_experiment.csv": b"t,v\n0,1\n", "calibration.json": b'{"k": 1}', "README.md": b"# mine\n",
             "thesis_figs/fig1.png": b"\x89PNG mine"}
    for rel, data in files.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(data)
    return files


def test_user_files_beside_a_run_refuse_the_overwrite_and_survive(tmp_path, capsys):
    out = tmp_path / "D"
    assert _simulate("paper-sim", out) == EXIT_OK
    mine = _user_files(out)
    before = _tree(out)
    capsys.readouterr()
    assert _simulate("paper-sim", out, "--overwrite") == EXIT_INPUT
    err = capsys.readouterr().err
    assert f"holds {out / 'README.md'} (not written by formsafe) and 4 more" in err, err  # the 3 others and thesis_figs/
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert _tree(out) == before  # nothing deleted, not even formsafe's own files
    assert all((out / rel).read_bytes() == data for rel, data in mine.items())


def test_overwrite_clears_exactly_what_the_earlier_run_wrote(tmp_path):
    out = tmp_path / "D"
    assert _simulate("paper-sim", out, plots=True) == EXIT_OK
    manifest = json.loads((out / ".formsafe-manifest.json").read_text())
    written = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} - {".formsafe-manifest.json"}
    assert set(manifest["files"]) == written and "log" in manifest["folders"]
    assert _simulate("paper-sim", out, "--overwrite") == EXIT_OK
    assert not (out / "report.html").exists() and not list(out.glob("*.png"))  # the old plots went
    assert (out / "metrics.json").is_file()


def test_its_own_inputs_inside_out_are_kept(tmp_path):
    out = tmp_path / "D"
    out.mkdir()
    text = (PRESET_DIR / "paper-sim-consistent.toml").read_text()
    start = next(line for line in text.splitlines() if line.startswith("start"))
    body = [line for line in text.splitlines() if not line.startswith(("waypoints", "  {")) and line.strip() != "]"]
    body.insert(body.index(start) + 1, 'trajectory = "walk.csv"')
    x, y = json.loads(start.split("=", 1)[1])
    (out / "walk.csv").write_text(f"t,x,y\n0,{x},{y}\n10,{x + 1},{y}\n")
    (out / "veh.toml").write_text('[vehicle]\nmodel = "integrator"\n')
    (out / "my.toml").write_text("\n".join(body) + '\n[vehicle]\nfile = "veh.toml"\n')
    inputs = {n: (out / n).read_bytes() for n in ("my.toml", "walk.csv", "veh.toml")}
    assert _simulate(out / "my.toml", out) == EXIT_OK
    assert _simulate(out / "my.toml", out, "--overwrite") == EXIT_OK
    assert _simulate(out / "my.toml", out, "--overwrite", "--set", "seed=3") == EXIT_OK
    assert {n: (out / n).read_bytes() for n in inputs} == inputs
    assert json.loads((out / "log" / "meta.json").read_text())["seed"] == 3


def test_nested_folders_are_cleared_only_of_formsafe_files(tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "paper-sim", "--laws", "robust", "nominal", "--seeds", "1", "--set", "duration=1",
            "--no-progress", "--no-plots", "--out", str(out)]
    assert main(argv) == EXIT_OK
    nested = next((out / "robust").glob("seed-*"))
    assert (nested / "metrics.json").is_file()
    (nested / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert main(argv + ["--overwrite"]) == EXIT_INPUT
    assert f"holds {nested / 'notes.txt'} (not written by formsafe)" in capsys.readouterr().err
    (nested / "notes.txt").unlink()
    (nested / "metrics.json").write_text("{}")  # a formsafe file the user changed is theirs now
    assert main(argv + ["--overwrite"]) == EXIT_INPUT
    assert f"{nested / 'metrics.json'} (changed since formsafe wrote it)" in capsys.readouterr().err
    (nested / "metrics.json").unlink()
    assert main(argv + ["--overwrite"]) == EXIT_OK
    assert (nested / "metrics.json").is_file()


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_symbolic_links_are_never_followed_nor_cleared(tmp_path, capsys, kind):
    out = tmp_path / "D"
    assert _simulate("paper-sim", out) == EXIT_OK
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "precious.json").write_text('{"mine": true}')
    link = out / "link"
    link.symlink_to(elsewhere / "precious.json" if kind == "file" else elsewhere)
    before = _tree(out)
    capsys.readouterr()
    assert _simulate("paper-sim", out, "--overwrite") == EXIT_INPUT
    err = capsys.readouterr().err
    assert f"holds {link} (a symbolic link)" in err and "Traceback" not in err, err
    assert _tree(out) == before and link.is_symlink()
    assert (elsewhere / "precious.json").read_text() == '{"mine": true}'


def test_a_bad_command_with_overwrite_deletes_nothing(tmp_path, capsys):
    out = tmp_path / "D"
    assert _simulate("paper-sim", out) == EXIT_OK
    before = _tree(out)
    assert _simulate("paper-sim", out, "--overwrite", "--set", "dt=-1") == EXIT_INPUT
    assert _simulate(tmp_path / "missing.toml", out, "--overwrite") == EXIT_INPUT
    assert _tree(out) == before


def test_an_unreadable_manifest_claims_nothing(tmp_path, capsys):
    out = tmp_path / "D"
    assert _simulate("paper-sim", out) == EXIT_OK
    (out / ".formsafe-manifest.json").write_text("{not json")
    capsys.readouterr()
    assert _simulate("paper-sim", out, "--overwrite") == EXIT_INPUT
    assert f"holds {out / 'log'} (a folder formsafe did not make)" in capsys.readouterr().err
    assert (out / "metrics.json").is_file()


def test_report_has_overwrite_and_keeps_the_run_it_reads(tmp_path, capsys):
    run = tmp_path / "D" / "run"
    assert _simulate("paper-sim", run) == EXIT_OK
    other = tmp_path / "other"
    assert _simulate("paper-sim", other) == EXIT_OK
    capsys.readouterr()
    assert main(["report", str(run), "--out", str(other)]) == EXIT_INPUT
    assert "already holds a run" in capsys.readouterr().err
    assert main(["report", str(run), "--out", str(other), "--overwrite"]) == EXIT_OK
    assert not (other / "log").exists() and (other / "report.html").is_file()
    kept = _tree(run)
    assert main(["report", str(run), "--out", str(tmp_path / "D")]) == EXIT_OK
    assert main(["report", str(run), "--out", str(tmp_path / "D"), "--overwrite"]) == EXIT_OK
    assert _tree(run) == kept  # the input run (inside --out) is kept whole
    assert main(["report", str(run)]) == EXIT_OK  # beside its log: no --overwrite needed
    assert (run / "report.html").is_file()
    assert main(["simulate", "paper-sim", *SHORT, "--out", str(run), "--overwrite"]) == EXIT_OK  # report's files too


def test_predict_has_overwrite(tmp_path, capsys):
    assert "--overwrite" in _help(capsys, "predict") and "--overwrite" in _help(capsys, "report")


def _help(capsys, command: str) -> str:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    return capsys.readouterr().out


def test_a_killed_run_leaves_its_files_unclaimed_and_overwrite_refuses(tmp_path, capsys):
    """SIGKILL records no manifest: the files are unclaimed, so the folder is refused, never cleared."""
    out = tmp_path / "D"
    assert _simulate("paper-sim", out) == EXIT_OK
    (out / ".formsafe-manifest.json").unlink()   # what a run killed before its end leaves
    capsys.readouterr()
    assert _simulate("paper-sim", out, "--overwrite") == EXIT_INPUT
    assert f"holds {out / 'log'} (a folder formsafe did not make)" in capsys.readouterr().err
    shutil.rmtree(out)
    assert not os.path.exists(out)
