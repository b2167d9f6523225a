"""`simulate --seed` says when the seed changes nothing: the nominal law with truth/truth
estimates on the paper's integrator draws no random number, so seed 7 is seed 1."""

from __future__ import annotations

import json

from analysis.cli import main

NOTE = "changes nothing here"


def _run(tmp_path, capsys, law, seed):
    out = tmp_path / f"{law}-{seed}"
    code = main(["simulate", "paper-sim", "--law", law, "--seed", str(seed), "--set", "duration=3", "--no-plots",
                 "--no-progress", "--out", str(out)])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    return metrics, capsys.readouterr().err


def test_a_seed_that_changes_nothing_is_said(tmp_path, capsys):
    one, _ = _run(tmp_path, capsys, "nominal", 1)
    seven, err = _run(tmp_path, capsys, "nominal", 7)
    for key in ("min_interrobot_distance", "min_human_distance", "mean_goal_error_last_20pct", "final_goal_error"):
        assert one[key] == seven[key], key  # what the note claims, checked
    assert f"--seed 7 {NOTE}" in err and "truth/truth" in err


def test_no_note_where_the_seed_matters(tmp_path, capsys):
    one, _ = _run(tmp_path, capsys, "robust", 1)
    seven, err = _run(tmp_path, capsys, "robust", 7)
    assert one["final_goal_error"] != seven["final_goal_error"]
    assert NOTE not in err
