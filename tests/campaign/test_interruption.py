"""Ctrl-C, SIGTERM and SIGHUP during a real campaign (in the process, and on a pool of two
workers): the finished trials are stored and summarised in a summary marked interrupted,
the exit code is 128 + the signal (130, 143, 129), and --resume finishes the campaign to
the numbers of an uninterrupted run."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from analysis.campaign import plan_campaign, run
from analysis.campaign.cli import main
from analysis.campaign.store import ResultStore

from campaign_helpers import numbers, wait_for

REPO = Path(__file__).resolve().parents[2]
ARGS = ["paper-sim-consistent", "--trials", "20", "--laws", "nominal", "robust", "--set", "duration=5",
        "--own-estimator", "measurement", "--estimator", "measurement", "--seed", "2", "--batch-size", "2",
        "--no-progress"]
NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}


@pytest.fixture(scope="module")
def reference(short_scenario, tmp_path_factory):
    spec = plan_campaign(short_scenario, 20, ["nominal", "robust"], seed=2, own_estimator="measurement",
                         human_estimator="measurement")
    return numbers(run(spec, tmp_path_factory.mktemp("reference"), workers=0, summary=False).rows)


@pytest.mark.parametrize("sig, workers", [(signal.SIGINT, "0"), (signal.SIGTERM, "0"), (signal.SIGHUP, "0"),
                                          (signal.SIGTERM, "2")])
def test_a_signal_stores_and_summarises_the_finished_trials_and_resume_finishes(tmp_path, reference, sig, workers):
    out = tmp_path / "c"
    store = ResultStore(out)
    # the formsafe command line; SIGINT back to its default in the child, so that Python turns it
    # into KeyboardInterrupt (a shell that starts jobs in the background would have it ignored)
    proc = subprocess.Popen([sys.executable, "-m", "analysis.cli", "campaign", *ARGS, "--workers", workers,
                             "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    wait_for(store.files, "the first results file", proc)
    proc.send_signal(sig)
    _, err = proc.communicate()
    err = err.decode()
    assert proc.returncode == 128 + sig, err
    assert f"interrupted ({NAMES[sig]}); finished trials are stored" in err and "Traceback" not in err
    rows = store.read_rows()
    assert 2 <= len(rows) < 40 and all(r["status"] == "ok" for r in rows)
    assert not list((out / "results").glob(".tmp-*"))

    doc = json.loads((out / "summary.json").read_text())  # the partial summary, of exactly what is stored
    assert doc["interrupted"] == NAMES[sig] and doc["complete"] is False
    assert doc["stored_trials"] == len(rows) == sum(g["runs"] for g in doc["groups"])
    assert f"INTERRUPTED ({NAMES[sig]})" in (out / "summary.md").read_text()
    assert f"INTERRUPTED ({NAMES[sig]})" in (out / "summary.html").read_text()

    assert main([*ARGS, "--workers", "0", "--out", str(out), "--resume"]) == 0
    finished = json.loads((out / "summary.json").read_text())
    assert finished["interrupted"] is None and finished["complete"] is True and finished["stored_trials"] == 40
    assert numbers(store.read_rows()) == reference


def test_a_killed_pool_worker_is_exit_3_with_a_partial_summary(tmp_path):
    """A worker killed under the campaign (SIGKILL, as the OOM killer does): the finished
    trials are stored and summarised, the summary says why it is partial, exit 3 (a run that
    stopped early), not 1; --resume finishes it."""
    import os

    out = tmp_path / "c"
    store = ResultStore(out)
    proc = subprocess.Popen([sys.executable, "-m", "analysis.cli", "campaign", *ARGS, "--workers", "2",
                             "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_for(store.files, "the first results file", proc)
    victim = int(store.read_rows()[0]["worker"].rsplit(":", 1)[1])  # a process of this campaign's pool
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate()
    err = err.decode()
    assert proc.returncode == 3, err
    assert "stopped early: the local process pool failed" in err and "Traceback" not in err, err
    doc = json.loads((out / "summary.json").read_text())
    assert doc["interrupted"] == "a local worker process died" and doc["complete"] is False
    assert doc["stored_trials"] == len(store.read_rows()) < 40
    assert "INTERRUPTED (a local worker process died)" in (out / "summary.md").read_text()
    assert main([*ARGS, "--workers", "0", "--out", str(out), "--resume"]) == 0
