"""Shared by every test folder.

Pytest puts this folder on sys.path (prepend import mode: this conftest is not in a package), so
`import paper_reference` works from any test file.  That also makes tests/estimation and
tests/flight importable as namespace packages named `estimation` and `flight`; the repository
root goes on sys.path too, so the real (regular) packages win whether pytest is started as
`python -m pytest` (which adds the working directory) or as `pytest`."""

from __future__ import annotations

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parent.parent)
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
