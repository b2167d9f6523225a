"""A campaign process killed with SIGKILL (no clean-up runs) leaves no worker behind: the
pool's workers end with their parent (the kernel's parent-death signal, and a watchdog on
the parent's pid where that signal is missing).  A pool started from a thread that then
ends is not taken down with that thread."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import psutil

from analysis.campaign import plan_campaign, run
from analysis.campaign.store import ResultStore

from campaign_helpers import wait_for

REPO = Path(__file__).resolve().parents[2]


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE  # dead, waiting for whoever adopted it
    except psutil.NoSuchProcess:
        return True


def test_sigkill_of_the_campaign_ends_its_pool_workers(tmp_path):
    out = tmp_path / "c"
    proc = subprocess.Popen([sys.executable, "-m", "analysis.campaign", "paper-sim-consistent", "--trials", "500",
                             "--set", "duration=5", "--own-estimator", "measurement", "--estimator", "measurement",
                             "--workers", "2", "--batch-size", "2", "--no-progress", "--out", str(out)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    store = ResultStore(out)
    wait_for(lambda: store.files(), "the first results file", proc)  # the workers are running trials
    parent = psutil.Process(proc.pid)
    workers = [c for c in parent.children() if "multiprocessing" in " ".join(c.cmdline())]
    spawned = [c for c in workers if "spawn_main" in " ".join(c.cmdline())]
    assert len(spawned) == 2, [c.cmdline() for c in workers]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    # every child (the two workers, multiprocessing's resource tracker) ends with its parent
    wait_for(lambda: all(_gone(c.pid) for c in workers), f"the end of the workers {[c.pid for c in workers]}")


WATCHED = """
import sys
from analysis.campaign.workers import _watch_parent
print("watching", flush=True)
_watch_parent(int(sys.argv[1]), 0.05)
"""
PARENT = """
import subprocess, sys, os, time
child = subprocess.Popen([sys.executable, "-c", sys.argv[1], str(os.getpid())], stdout=subprocess.PIPE)
assert child.stdout.readline() == b"watching\\n"
print(child.pid, flush=True)
while True:
    time.sleep(60)
"""


def test_the_watchdog_alone_ends_a_worker_whose_parent_died():
    # the child asks for no parent-death signal: only the watchdog on os.getppid() can end it
    parent = subprocess.Popen([sys.executable, "-c", PARENT, WATCHED], cwd=REPO, stdout=subprocess.PIPE)
    child = int(parent.stdout.readline())
    assert not _gone(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    wait_for(lambda: _gone(child), f"the end of the watched process {child}")


def test_a_pool_started_in_a_thread_outlives_the_thread(short_scenario, tmp_path):
    from analysis.campaign.workers import pool_pids

    spec = plan_campaign(short_scenario, 3, ["nominal"], seed=1, own_estimator="measurement")  # 3 tasks: 3 workers
    first: dict = {}
    thread = threading.Thread(target=lambda: first.update(r=run(spec, tmp_path / "a", workers=3, summary=False)))
    thread.start()
    thread.join()
    pids = pool_pids(3)
    assert {int(r["worker"].rsplit(":", 1)[1]) for r in first["r"].rows} <= set(pids)
    assert all(not _gone(p) for p in pids)  # the thread that asked for the pool has ended; its workers have not
    again = run(spec, tmp_path / "b", workers=3, summary=False)
    assert {int(r["worker"].rsplit(":", 1)[1]) for r in again.rows} <= set(pids)
