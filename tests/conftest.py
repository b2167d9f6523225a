"""Shared by every test folder.

Pytest puts this folder on sys.path (prepend import mode: this conftest is not in a package), so
`import paper_reference` works from any test file.  That also makes tests/estimation and
tests/flight importable as namespace packages named `estimation` and `flight`; the repository
root goes on sys.path too, so the real (regular) packages win whether pytest is started as
`python -m pytest` (which adds the working directory) or as `pytest`."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings
from session_runs import QUICK_DEMO_ARGS, run_once_per_session

# The property tests draw the same examples on every run (a CI failure reproduces); set
# FORMSAFE_HYPOTHESIS=explore to draw new ones when hunting for bugs.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("FORMSAFE_HYPOTHESIS", "ci"))

_ROOT = str(Path(__file__).resolve().parent.parent)
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory):
    """`formsafe demo --quick` run once per test session, by whichever worker asks first (the
    others wait on a lock: an event, not a duration): the completed process and its output
    folder, which no test writes to (the README tour copies it)."""
    return run_once_per_session(tmp_path_factory, "quick-demo", QUICK_DEMO_ARGS)


# FORMSAFE_TEST_CPU=FILE appends one line per test phase to FILE: the CPU seconds the test used in
# this process and in the child processes it waited for (a `formsafe` run, a vehicle), which does not
# move with the machine's load as wall time does: where to look when the suite grows slow.
_CPU_LOG = os.environ.get("FORMSAFE_TEST_CPU")
if _CPU_LOG:
    import json
    import resource

    def _cpu_seconds() -> tuple[float, float]:
        own = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime

    import time

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        own0, kids0 = _cpu_seconds()
        start = time.time()
        yield
        own1, kids1 = _cpu_seconds()
        with open(_CPU_LOG, "a") as log:  # with the worker and the wall-clock span: how the workers were kept busy
            log.write(json.dumps({"test": item.nodeid, "own": round(own1 - own0, 3),
                                  "children": round(kids1 - kids0, 3),
                                  "worker": os.environ.get("PYTEST_XDIST_WORKER", "main"),
                                  "start": round(start, 3), "end": round(time.time(), 3)}) + "\n")


# Under mutation testing (mutmut sets MUTANT_UNDER_TEST for each mutant's run) every test starts
# with formsafe's memo caches empty: mutmut forks each mutant's run from a process whose earlier
# tests filled them, and a result cached before the mutation would hide the mutated function (the
# tracking margin, the error bounds, ρ per covariance, the compiled Functions), so its mutants
# would survive whatever the tests check.
_MEMO_DICTS = ("_TRACKING_MARGINS", "_DERIVED")


@pytest.fixture(autouse=True)
def _fresh_memo_caches_under_mutation():
    if os.environ.get("MUTANT_UNDER_TEST"):
        for name, module in list(sys.modules.items()):
            if module is None or name.split(".")[0] not in ("analysis", "estimation", "safety", "flight"):
                continue
            for attr, value in list(vars(module).items()):
                if attr in _MEMO_DICTS and isinstance(value, dict):
                    value.clear()
                elif callable(getattr(value, "cache_clear", None)) and getattr(value, "__module__", None) == name:
                    value.cache_clear()
    yield
