"""`compare` end to end on a short run of the consistent paper scenario."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from analysis.compare import add_compare_arguments, compare, run_compare
from analysis.log import read_log
from analysis.scenario import load_scenario


@pytest.fixture(scope="module")
def short():
    return load_scenario("paper-sim-consistent", {"duration": 2.0})


# compare.md's columns after "law", in order, and how compare aggregates each over the seeds
COLUMNS = ["completed", "min_interrobot_distance", "min_human_distance", "max_critical_ratio", "safety_violations",
           "mean_goal_error_last_20pct", "control_effort", "smoothness", "intervention_rate", "mean_intervention",
           "qp_active_fraction", "qp_max_correction", "infeasible_steps", "qp_ms_per_call", "ms_per_step"]
HOW = {"min_interrobot_distance": min, "min_human_distance": min, "max_critical_ratio": max, "safety_violations": sum}


def _check_table_against_runs(out, data):
    """compare.json's rows are the aggregates of the runs' own metrics.json (min of minima, max of
    maxima, sum of counts): recomputed here from the files of each law/seed."""
    for law in data["laws"]:
        runs = [json.loads((out / law / f"seed-{s}" / "metrics.json").read_text()) for s in data["seeds"]]
        row = data["table"][law]
        assert row["runs"] == len(runs) and row["completed"] == sum(bool(r["completed"]) for r in runs)
        for key, how in HOW.items():
            assert row[key] == pytest.approx(how(r[key] for r in runs), rel=1e-12), (law, key)
        assert row["mean_goal_error_last_20pct"] == pytest.approx(
            np.mean([r["mean_goal_error_last_20pct"] for r in runs]), rel=1e-12)


def _check_markdown_against_json(md, data):
    """Every cell of compare.md is the JSON value at 4 significant digits ('–' for None)."""
    for law in data["laws"]:
        line = next(ln for ln in md.splitlines() if ln.startswith(f"| {law} |"))
        cells = [c.strip() for c in line.strip("|").split("|")][1:]
        assert len(cells) == len(COLUMNS)
        row = data["table"][law]
        assert cells[0] == f"{row['completed']}/{row['runs']}"
        for key, cell in zip(COLUMNS[1:], cells[1:]):
            if row[key] is None:
                assert cell == "–", (law, key, cell)
            else:
                assert float(cell) == pytest.approx(row[key], rel=5e-4, abs=0), (law, key, cell, row[key])


def test_compare_writes_table_json_and_plot_for_each_law(short, tmp_path):
    # 0.8 m/s leaves room to keep clear of a human walking at 0.5 m/s plus the e_v ball;
    # at 0.5 m/s the robust rows can be infeasible (seed 2, step 32) and the filter falls back.
    compare(short, ["robust", "robust+qp", "qp"], [1, 2], tmp_path, qp_overrides={"speed_limit": 0.8})
    for name in ("compare.json", "compare.md", "compare.png"):
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "compare.json").read_text())
    assert data["laws"] == ["robust", "robust+qp", "qp"] and data["seeds"] == [1, 2]
    md = (tmp_path / "compare.md").read_text()
    assert all(f"| {law} |" in md for law in data["laws"])
    table = data["table"]
    _check_table_against_runs(tmp_path, data)
    _check_markdown_against_json(md, data)
    assert table["robust"]["intervention_rate"] is None  # no filter in the gradient law
    assert table["qp"]["intervention_rate"] > 0 and table["qp"]["infeasible_steps"] == 0
    # the speed limit of the filter holds on every command it sent
    _, arrays = read_log(tmp_path / "qp" / "seed-1" / "log")
    assert np.linalg.norm(arrays["u_cmd"], axis=-1).max() <= 0.8 + 1e-6
    # same seed, same noise: the first own-position measurements coincide across laws
    z = [read_log(tmp_path / law / "seed-2" / "log")[1]["x_meas"][0] for law in data["laws"]]
    np.testing.assert_array_equal(z[0], z[1])
    np.testing.assert_array_equal(z[0], z[2])


def test_compare_refuses_bad_laws_and_seeds(short, tmp_path, capsys):
    with pytest.raises(ValueError, match="laws"):
        compare(short, ["robust", "lqr"], [0], tmp_path)
    p = argparse.ArgumentParser()
    add_compare_arguments(p)
    assert run_compare(p.parse_args(["paper-sim-consistent", "--laws", "robust,lqr", "--out", str(tmp_path)])) == 2
    assert "lqr" in capsys.readouterr().err
    assert run_compare(p.parse_args(["paper-sim-consistent", "--seeds", "0", "--out", str(tmp_path)])) == 2


@pytest.mark.parametrize("given", [["nominal", "robust"], ["nominal,robust"], ["nominal robust"], ["nominal, robust"]])
def test_compare_takes_the_laws_in_every_form_campaign_takes(tmp_path, given):
    p = argparse.ArgumentParser()
    add_compare_arguments(p)
    args = p.parse_args(["paper-sim-consistent", "--laws", *given, "--set", "duration=0.5", "--no-plots",
                         "--no-progress", "--out", str(tmp_path / "c")])
    assert run_compare(args) == 0
    assert json.loads((tmp_path / "c" / "compare.json").read_text())["laws"] == ["nominal", "robust"]
