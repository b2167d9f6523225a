"""What the summary says: the "every trial is the same run" note only where no random draw
reaches the law, trials that raised counted and shown (no P(safe) claimed over the
others), --laws in every form `compare` takes, and titled plots with whole-trial counts."""

from __future__ import annotations

import json

import pytest
from scipy.stats import binomtest

import analysis.simulate
from analysis.campaign import plan_campaign, run
from analysis.campaign import summary as summary_module
from analysis.campaign.cli import add_campaign_arguments, main

from campaign_helpers import numbers

SAME_RUN = "every trial would be the same run, so it ran once (n = 1)"


def _outcomes(rows):
    """The rows' numbers without what names the trial (its id, index and seed)."""
    return [{k: v for k, v in r.items() if k not in ("trial_id", "trial", "seed")} for r in numbers(rows).values()]


def _texts(folder):
    return (folder / "summary.md").read_text(), (folder / "summary.html").read_text()


def test_a_deterministic_group_runs_once_and_claims_no_interval(short_scenario, tmp_path, capsys):
    # the nominal law's default estimators are truth/truth and the preset's vehicle is the
    # paper's integrator: the seeds draw nothing the law sees
    from analysis.simulate import simulate

    a, b = (simulate(short_scenario, law="nominal", seed=s).metrics for s in (4, 9))
    same = ("min_interrobot_distance", "min_human_distance", "max_critical_ratio", "mean_goal_error_last_20pct")
    assert all(a[k] == b[k] for k in same)  # what makes one run enough, checked on two seeds
    code = main(["paper-sim-consistent", "--set", "duration=5", "--trials", "3", "--laws", "nominal", "robust",
                 "--seed", "4", "--workers", "0", "--no-progress", "--out", str(tmp_path)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "nominal: deterministic (no random draw reaches the law): ran once, safe; no P(safe) interval" in printed
    assert "robust: P(safe) = 3/3" in printed
    doc = json.loads((tmp_path / "summary.json").read_text())
    nominal, robust = doc["groups"]
    assert nominal["deterministic"] is True and nominal["planned"] == nominal["runs"] == 1
    assert nominal["safety"]["n"] == 1 and nominal["safety"]["ci95"] is None and nominal["safety"]["verdict"] is None
    assert robust["deterministic"] is False and robust["runs"] == 3 and robust["safety"]["ci95"] is not None
    assert doc["planned_trials"] == doc["stored_trials"] == 4 and doc["complete"]
    md, page = _texts(tmp_path)
    assert "Law nominal: estimators truth/truth and a vehicle without wander or noise" in md
    for text in (md, page):
        assert SAME_RUN in text and "one deterministic run: safe (no interval)" in text


@pytest.mark.parametrize("law, overrides, own", [
    ("robust", {}, None),                                # the scenario's Kalman and active-passive estimators
    ("nominal", {}, "measurement"),                      # raw own positions reach the nominal law
    ("nominal", {"vehicle.wander_std": 0.05}, None),     # exact estimates, but the vehicles wander
])
def test_no_same_run_note_where_noise_reaches_the_law(short_scenario, tmp_path, law, overrides, own):
    spec = plan_campaign(short_scenario.with_overrides(overrides), 3, [law], seed=4, own_estimator=own)
    result = run(spec, tmp_path)
    outcomes = _outcomes(result.rows)
    assert outcomes[0] != outcomes[1] != outcomes[2] != outcomes[0]  # the trials really differ
    md, page = _texts(tmp_path)
    assert SAME_RUN not in md and SAME_RUN not in page
    assert json.loads((tmp_path / "summary.json").read_text())["groups"][0]["deterministic"] is False


def test_trials_that_raise_are_counted_and_no_p_safe_is_claimed(short_scenario, tmp_path, monkeypatch, capsys):
    spec = plan_campaign(short_scenario, 5, ["robust"], seed=8)
    crash = {t.seed for t in spec.tasks() if t.index in (1, 3)}
    real = analysis.simulate.simulate

    def simulate(scenario, *args, seed, **kwargs):  # a trial that really fails inside run_trial
        if seed in crash:
            raise RuntimeError(f"injected failure for seed {seed}")
        return real(scenario, *args, seed=seed, **kwargs)

    monkeypatch.setattr(analysis.simulate, "simulate", simulate)
    out = tmp_path / "c"
    code = main(["paper-sim-consistent", "--set", "duration=5", "--trials", "5", "--laws", "robust", "--seed", "8",
                 "--workers", "0", "--no-progress", "--out", str(out)])
    assert code == 3
    printed = capsys.readouterr()
    doc = json.loads((out / "summary.json").read_text())
    g = doc["groups"][0]
    k = sum(r["safe"] for r in doc_rows(out) if r["status"] == "ok")
    assert g["runs"] == 3 and g["errors"] == 2 and doc["failed_trials"] == 2
    s = g["safety"]
    assert s["n"] == 5 and s["k"] == k and s["errors"] == 2 and s["p"] is None
    # the interval spans every outcome of the two errors: lower end all unsafe, upper all safe
    assert s["ci95"][0] == pytest.approx(binomtest(k, 5).proportion_ci(0.95, "exact").low, abs=1e-12)
    assert s["ci95"][1] == pytest.approx(binomtest(k + 2, 5).proportion_ci(0.95, "exact").high, abs=1e-12)
    assert s["ci95"][1] > binomtest(k, 5).proportion_ci(0.95, "exact").high  # wider than errors-as-unsafe alone
    md, page = _texts(out)
    for text in (md, page):
        assert "not claimed: 2 error(s)" in text and "2 trial(s) raised an error" in text
        assert text.count("injected failure for seed") == 2
    assert {f["seed"] for f in doc["failures"]} == crash
    assert "not claimed (" in printed.out and "2 trial(s) raised" in printed.err


def doc_rows(out):
    from analysis.campaign.store import ResultStore

    return ResultStore(out).read_rows()


@pytest.mark.parametrize("given", [["nominal", "robust"], ["nominal,robust"], ["nominal, robust"],
                                   ["nominal,", "robust"], [" nominal  robust "]])
def test_laws_take_the_forms_compare_takes(given, tmp_path):
    import argparse

    from analysis.campaign.cli import _plan
    from analysis.cli import build_parser

    base = ["paper-sim-consistent", "--trials", "2", "--out", str(tmp_path)]
    args = build_parser().parse_args(["campaign", *base, "--laws", *given])
    assert _plan(args).laws == ("nominal", "robust")
    own = argparse.ArgumentParser()
    add_campaign_arguments(own)
    assert _plan(own.parse_args([*base, "--laws", *given])).laws == ("nominal", "robust")


def test_laws_naming_no_law_is_refused(tmp_path, capsys):
    assert main(["paper-sim-consistent", "--trials", "2", "--out", str(tmp_path / "c"), "--laws", ","]) == 2
    assert "--laws ',': no law named" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def _capture_plots(monkeypatch) -> dict[str, dict[str, dict]]:
    """folder name -> plot file -> its title, y ticks and y label, as drawn."""
    seen: dict[str, dict[str, dict]] = {}
    save = summary_module._save

    def capture(fig, path):
        ax = fig.axes[0]
        fig.canvas.draw()  # the ticks as they are drawn
        seen.setdefault(path.parent.name, {})[path.name] = {"title": ax.get_title(), "yticks": list(ax.get_yticks()), "ylabel": ax.get_ylabel()}
        return save(fig, path)

    monkeypatch.setattr(summary_module, "_save", capture)
    return seen


def test_plots_have_titles_naming_the_estimators_and_whole_count_ticks(short_scenario, tmp_path, monkeypatch):
    plots = _capture_plots(monkeypatch)
    for name, own in (("filters", None), ("raw", "measurement")):  # the demo's two setups of one law
        run(plan_campaign(short_scenario, 3, ["robust"], seed=2, own_estimator=own, human_estimator=own),
            tmp_path / name)
        seen = plots[name]
        assert set(seen) == {"p_safe.png", "min_distance.png", "max_critical_ratio.png", "goal_error.png",
                             "min_distance_cdf.png", "max_critical_ratio_cdf.png", "goal_error_cdf.png"}
        for png, p in seen.items():
            assert p["title"].startswith("paper-sim-consistent: "), png
            assert (tmp_path / name / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            if p["ylabel"] == "trials":  # a count axis: whole trials only (3 trials: 0.5 steps otherwise)
                assert all(float(t).is_integer() for t in p["yticks"]), (png, p["yticks"])
    assert "robust kalman/active-passive" in plots["filters"]["p_safe.png"]["title"]
    assert "robust measurement/measurement" in plots["raw"]["p_safe.png"]["title"]
    for png in plots["raw"]:
        assert plots["raw"][png]["title"] != plots["filters"][png]["title"]
    titles = [p["title"] for p in plots["raw"].values()]
    assert len(set(titles)) == len(titles)  # one title per plot


def test_p_safe_is_drawn_on_an_axis_zoomed_to_the_data_with_the_papers_line(short_scenario, tmp_path, monkeypatch):
    """All-safe trials give an interval [lo, 1]: the axis starts just below min(lo, 0.9973),
    not at 0 (where the range near 1 would be a line's width), and the paper's 99.73 % is drawn."""
    seen = {}
    save = summary_module._save

    def capture(fig, path):
        if path.name == "p_safe.png":
            ax = fig.axes[0]
            seen["ylim"] = ax.get_ylim()
            seen["lines"] = [(ln.get_label(), list(ln.get_ydata())) for ln in ax.get_lines()]
        return save(fig, path)

    monkeypatch.setattr(summary_module, "_save", capture)
    result = run(plan_campaign(short_scenario, 6, ["robust"], seed=3), tmp_path)
    s = result.statistics[0]["safety"]
    assert s["k"] == s["n"] == 6, s  # the short preset run is safe
    lo = s["ci95"][0]
    bottom, top = seen["ylim"]
    assert bottom > 0 and bottom < min(lo, 0.9973) and top >= 1.0
    assert min(lo, 0.9973) - bottom <= 0.1 * (1 - min(lo, 0.9973)) + 1e-9  # tight: zoomed, a small pad only
    paper = [y for label, y in seen["lines"] if label == "paper 99.73 %"]
    assert paper and paper[0][0] == pytest.approx(0.9973)
