"""Shared by every test folder.

Pytest puts this folder on sys.path (prepend import mode: this conftest is not in a package), so
`import paper_reference` works from any test file.  That also makes tests/estimation and
tests/flight importable as namespace packages named `estimation` and `flight`; the repository
root goes on sys.path too, so the real (regular) packages win whether pytest is started as
`python -m pytest` (which adds the working directory) or as `pytest`."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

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
    """`formsafe demo --quick` run once per session (about a minute on a busy machine): the
    completed process and its output folder."""
    out = tmp_path_factory.mktemp("demo") / "out"
    exe = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"
    proc = subprocess.run([exe, "demo", "--quick", "--out", str(out), "--no-progress"], capture_output=True,
                          text=True, timeout=900)
    return proc, out
