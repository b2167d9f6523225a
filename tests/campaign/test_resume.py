"""A campaign killed mid-way (SIGKILL, no chance to clean up; a pool worker killed) resumes
with --resume and ends with exactly the trials and numbers of an uninterrupted run.
Every wait is for an event (a results file), never for a duration."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

from analysis.campaign import plan_campaign, run
from analysis.campaign.cli import main
from analysis.campaign.store import ResultStore

from campaign_helpers import numbers, wait_for

REPO = Path(__file__).resolve().parents[2]
# measurement estimators: a few hundredths of a second per trial, noise reaching both laws
ARGS = ["paper-sim-consistent", "--trials", "25", "--laws", "nominal", "robust", "--set", "duration=5",
        "--own-estimator", "measurement", "--estimator", "measurement",
        "--sweep", "noise.delta_v=0.0,0.1", "--seed", "9", "--workers", "0", "--batch-size", "4", "--no-progress"]


def _start(out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "analysis.campaign", *ARGS, "--out", str(out)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _kill_after_batches(proc: subprocess.Popen, store: ResultStore, batches: int) -> int:
    """SIGKILL the campaign once `batches` files are stored; the rows they held then."""
    wait_for(lambda: len(store.files()) >= batches, f"{batches} results files", proc)
    seen = len(store.read_rows())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return seen


def test_killed_campaign_resumes_to_the_uninterrupted_result(short_scenario, tmp_path):
    out = tmp_path / "killed"
    store = ResultStore(out)
    proc = _start(out)
    seen = _kill_after_batches(proc, store, batches=3)
    assert proc.returncode == -signal.SIGKILL
    stored = store.read_rows()
    # killed mid-way: what was stored before the kill is on disk (batches of ≤ 4: the 5-s flush
    # may write fewer on a busy machine), not all of it
    assert 3 <= seen <= len(stored) < 100

    # without --resume the folder is refused; with it, only the missing trials run
    assert main([*ARGS, "--out", str(out)]) == 2
    assert main([*ARGS, "--out", str(out), "--resume"]) == 0
    resumed = store.read_rows()
    assert len(resumed) == 100

    spec = plan_campaign(short_scenario, 25, ["nominal", "robust"], [("noise.delta_v", [0.0, 0.1])], seed=9,
                         own_estimator="measurement", human_estimator="measurement")
    reference = run(spec, tmp_path / "uninterrupted", workers=0, summary=False)
    assert numbers(resumed) == numbers(reference.rows)
    # the trials stored before the kill were kept, not recomputed
    before = numbers(stored)
    assert all(numbers(resumed)[k] == v for k, v in before.items())
    assert sum(1 for r in resumed if r["worker"].endswith(f":{proc.pid}")) == len(stored)


def test_resume_refuses_another_campaign(tmp_path):
    out = tmp_path / "c"
    small = ["paper-sim-consistent", "--trials", "2", "--set", "duration=1", "--workers", "0", "--no-progress",
             "--own-estimator", "measurement"]
    assert main([*small, "--out", str(out)]) == 0
    assert main([*small, "--out", str(out), "--resume", "--seed", "1"]) == 2  # another seed: other trials
    assert main([*small, "--out", str(out), "--resume"]) == 0  # the same: nothing to compute
    assert len(ResultStore(out).read_rows()) == 2
    first = numbers(ResultStore(out).read_rows())
    grown = [*small, "--out", str(out), "--resume", "--trials", "3"]
    assert main(grown) == 0  # more trials: only the third one runs
    rows = numbers(ResultStore(out).read_rows())
    assert len(rows) == 3 and all(rows[k] == v for k, v in first.items())


def test_killed_pool_worker_stops_the_campaign_and_resume_finishes_it(short_scenario, tmp_path):
    import threading

    from analysis.campaign import CampaignAborted

    spec = plan_campaign(short_scenario, 30, ["nominal"], seed=3, own_estimator="measurement",
                         human_estimator="measurement")
    out, store, outcome = tmp_path / "pool", ResultStore(tmp_path / "pool"), {}

    def campaign() -> None:
        try:
            run(spec, out, workers=2, batch_size=2, flush_seconds=math.inf, summary=False)
        except CampaignAborted as exc:
            outcome["aborted"] = str(exc)

    worker = threading.Thread(target=campaign)
    worker.start()
    wait_for(lambda: store.files() or not worker.is_alive(), "the first results file")
    assert worker.is_alive(), "the campaign ended before a worker was killed"
    seen = store.read_rows()
    victim = int(seen[0]["worker"].rsplit(":", 1)[1])  # a process of this campaign's pool
    os.kill(victim, signal.SIGKILL)
    worker.join()
    assert "the local process pool failed" in outcome["aborted"]
    # flush_seconds=inf: each file holds batch_size rows, whatever the machine's speed
    assert 2 <= len(seen) <= len(store.read_rows()) < 30
    resumed = run(spec, out, workers=0, resume=True, summary=False)
    reference = run(spec, tmp_path / "reference", workers=0, summary=False)
    assert resumed.complete and numbers(resumed.rows) == numbers(reference.rows)
