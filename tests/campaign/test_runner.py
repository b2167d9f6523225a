"""The same campaign in this process, on a local process pool and on a real Dask
LocalCluster gives the same rows; a trial that raises is recorded and the others run;
a run that stops early is not safe; the statistics and summaries follow the rows."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal

import pyarrow.parquet as pq
import pytest

from analysis.campaign import plan_campaign, run, trial_seed
from analysis.campaign.store import ResultStore
from analysis.campaign.workers import local_pool

from campaign_helpers import numbers, wait_for

LAWS = ["nominal", "robust"]
SWEEP = [("noise.delta_p", [0.1, 0.3])]


@pytest.fixture(scope="module")
def spec(short_scenario):
    # measurement estimators for both laws, so the nominal law sees noise too
    return plan_campaign(short_scenario, 3, LAWS, SWEEP, seed=42, own_estimator="measurement",
                         human_estimator="measurement")


@pytest.fixture(scope="module")
def reference(spec, tmp_path_factory):
    return run(spec, tmp_path_factory.mktemp("serial"), workers=0)


def test_reference_has_every_trial_with_its_seed(spec, reference):
    assert reference.complete and reference.computed == 12 and reference.failed == 0
    for r in reference.rows:
        assert r["status"] == "ok" and r["steps"] == 100
        assert r["seed"] == trial_seed(42, r["law"], r["point_key"], r["trial"])
    # different seeds give different noise, hence different numbers
    assert len({r["max_own_estimation_error"] for r in reference.rows}) == 12


def test_process_pool_gives_the_same_numbers(spec, reference, tmp_path):
    pooled = run(spec, tmp_path, workers=2, batch_size=5, flush_seconds=math.inf)
    assert numbers(pooled.rows) == numbers(reference.rows)
    # 12 trials in 6 pool tasks of 2 (workers.chunks), all run by the warm pool's workers and none
    # in this process (which worker takes which task is the scheduler's: on a busy machine one
    # worker may take them all)
    assert {r["worker"] for r in pooled.rows} <= set(_pool_workers())
    assert len(_pool_workers()) == 2 and not any(r["worker"].endswith(f":{os.getpid()}") for r in pooled.rows)
    # 12 rows in batches of 5 (no time-based flush): 5, 5 and the last 2
    assert sorted(len(pq.read_table(f)) for f in ResultStore(tmp_path).files()) == [2, 5, 5]


def test_the_warm_pool_serves_later_campaigns_and_a_broken_one_is_replaced(spec, reference, tmp_path):
    first = run(spec, tmp_path / "a", workers=2, summary=False)
    second = run(spec, tmp_path / "b", workers=2, summary=False)
    assert numbers(second.rows) == numbers(first.rows) == numbers(reference.rows)
    workers = {r["worker"] for r in first.rows} | {r["worker"] for r in second.rows}
    assert workers <= set(_pool_workers())  # the same processes: start-up paid once
    pool = local_pool(2)
    os.kill(int(next(iter(workers)).rsplit(":", 1)[1]), signal.SIGKILL)
    # the event: the pool's manager has seen the dead worker and marked the pool broken
    wait_for(lambda: getattr(pool, "_broken", False), "the pool marked broken")
    third = run(spec, tmp_path / "c", workers=2, summary=False)  # on a new pool, not the broken one
    assert numbers(third.rows) == numbers(reference.rows)
    assert not {r["worker"] for r in third.rows} & workers


def _pool_workers() -> list[str]:
    import socket

    from analysis.campaign.workers import pool_pids

    return [f"{socket.gethostname()}:{pid}" for pid in pool_pids(2)]


def test_chunks_cover_the_tasks_in_order_large_first(spec):
    from analysis.campaign.workers import MAX_CHUNK, chunks

    tasks = spec.tasks() * 10  # 120 tasks
    batches = chunks(tasks, 2)
    assert [t for b in batches for t in b] == tasks
    sizes = [len(b) for b in batches]
    assert max(sizes) == MAX_CHUNK and sizes[-1] == 1 and sizes == sorted(sizes, reverse=True)


def test_dask_local_cluster_gives_the_same_numbers(spec, reference, tmp_path):
    from distributed import Client, LocalCluster

    # two workers in this process (threads): the plugin warms them, the trial lock takes turns
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        on_dask = run(spec, tmp_path, client=client)
        assert all("formsafe-warm" in w.plugins for w in cluster.workers.values())  # warmed before the trials
    assert numbers(on_dask.rows) == numbers(reference.rows)
    assert on_dask.statistics == reference.statistics


def test_a_trial_that_raises_is_recorded_and_the_others_complete(spec, tmp_path):
    # a law the stack does not know raises ValueError at stack construction, inside the trial
    broken = dataclasses.replace(spec, laws=("robust", "no-such-law"), trials=2)
    result = run(broken, tmp_path, workers=0)
    assert result.complete and result.failed == 4
    bad = [r for r in result.rows if r["law"] == "no-such-law"]
    assert all(r["status"] == "error" and r["error_type"] == "StackConfigError" and "no-such-law" in r["error"]
               for r in bad)
    assert all(r["seed"] == trial_seed(42, "no-such-law", r["point_key"], r["trial"]) for r in bad)
    assert all(r["status"] == "ok" and r["completed"] for r in result.rows if r["law"] == "robust")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["failed_trials"] == 4 and {f["trial_id"] for f in summary["failures"]} == {r["trial_id"] for r in bad}
    group = next(g for g in summary["groups"] if g["law"] == "no-such-law")
    # the two errors are counted in n; with no outcome known, the interval is all of [0, 1]
    assert group["errors"] == 2 and group["runs"] == 0 and group["safety"]["n"] == 2
    assert group["safety"]["p"] is None and group["safety"]["ci95"] == [0.0, 1.0]
    assert "no-such-law" in (tmp_path / "summary.md").read_text()


def test_a_run_that_stops_early_is_not_safe(short_scenario, tmp_path):
    # σ² = 0.15 makes d_s_robust = d_s + 2ρ₁ larger than the formation allows: the robust
    # law's estimates leave the barriers' domain after a few steps, with no true violation
    noisy = plan_campaign(short_scenario.with_overrides({"noise.sigma_x2": 0.15, "noise.sigma_y2": 0.15}),
                          3, ["robust"], seed=1, own_estimator="measurement", human_estimator="measurement")
    result = run(noisy, tmp_path, workers=0)
    assert all(not r["completed"] and r["stop_reason"] == "barrier_domain" and r["steps"] > 0 for r in result.rows)
    assert all(r["safety_violations"] == 0 for r in result.rows)
    assert all(not r["safe"] for r in result.rows)
    g = result.statistics[0]
    assert g["safety"]["k"] == 0 and g["safety"]["n"] == 3 and g["stopped_early"] == {"barrier_domain": 3}
    assert g["safety"]["verdict"] == "below"


def test_statistics_count_the_rows(reference):
    for g in reference.statistics:
        rows = [r for r in reference.rows if r["law"] == g["law"] and r["point"] == g["point"]]
        assert g["runs"] == len(rows) == 3
        assert g["safety"]["k"] == sum(r["safe"] for r in rows)
        assert g["margin_every_step"]["k"] == sum(r["margin_held_all"] for r in rows)
        assert g["distributions"]["min_distance"]["q00"] == min(r["min_distance"] for r in rows)
        lo, hi = g["safety"]["ci95"]
        assert lo <= g["safety"]["p"] <= hi

    # the files say what the statistics say: summary.json holds them, and every table row of
    # summary.md and summary.html shows the counts the rows give
    doc = json.loads((reference.out_dir / "summary.json").read_text())
    assert doc["groups"] == json.loads(json.dumps(reference.statistics))
    assert doc["stored_trials"] == len(reference.rows) == 12 and doc["complete"] and doc["failed_trials"] == 0
    md = (reference.out_dir / "summary.md").read_text()
    page = (reference.out_dir / "summary.html").read_text()
    for g in reference.statistics:
        rows = [r for r in reference.rows if r["law"] == g["law"] and r["point"] == g["point"]]
        safe = sum(r["safe"] for r in rows)
        lo, hi = g["safety"]["ci95"]
        cells = [g["law"], g["label"], f"{len(rows)}/3", f"{safe}/3", f"{safe / 3:.4f} [{lo:.4f}, {hi:.4f}]"]
        line = next(x for x in md.splitlines() if x.startswith(f"| {g['law']} | {g['label']} |"))
        assert all(f"| {c} |" in line for c in cells), (cells, line)
        assert "".join(f"<td>{c}</td>" for c in cells[:2]) in page
        assert f"<td>{safe}/3</td><td>{safe / 3:.4f} [{lo:.4f}, {hi:.4f}]</td>" in page
    for name in ("p_safe.png", "min_distance.png", "max_critical_ratio.png", "goal_error.png"):
        assert (reference.out_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f'src="{name}"' in page


def test_ctrl_c_surfacing_from_compiled_code_is_an_interruption_not_a_failed_trial():
    """Numba hands arrays back through a Python call; a Ctrl-C pending there comes out as a
    SystemError caused by the KeyboardInterrupt.  The trial runner treats that chain as Ctrl-C."""
    from analysis.signals import is_interruption as _interrupted

    def chained():
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as ki:
                raise SystemError("returned a result with an exception set") from ki
        except SystemError as exc:
            return exc

    assert _interrupted(chained())
    assert not _interrupted(ValueError("a real failure"))
    assert not _interrupted(SystemError("no cause"))
