"""Helpers shared by the campaign tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

import subprocess
import threading
from typing import Any, Callable, Optional

from analysis.campaign.store import RUN_COLUMNS


def numbers(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """trial_id -> the row without its run-describing columns (wall time, worker, traceback)."""
    return {r["trial_id"]: {k: v for k, v in r.items() if k not in RUN_COLUMNS} for r in rows}


GENEROUS = 300.0  # [s] turns a hang into a failure; never reached when all is well, however busy the machine


def wait_for(condition: Callable[[], Any], what: str, proc: Optional[subprocess.Popen] = None) -> None:
    """Wait for an event (a file, a process gone, a state), polling; if `proc` ends first the
    wait fails with its stderr.  The bound is no timing assumption: only a hang reaches it."""
    timeout = threading.Event()
    timer = threading.Timer(GENEROUS, timeout.set)
    timer.start()
    try:
        while not condition():
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f"the campaign ended before {what}: {proc.stderr.read().decode()}")
            if timeout.wait(0.01):
                raise AssertionError(f"not within {GENEROUS:.0f} s: {what}")
    finally:
        timer.cancel()
