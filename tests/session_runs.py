"""Commands that several test modules check, run once per test session and shared by every
pytest-xdist worker (each a separate process): whichever worker asks first runs it, the others
wait on a file lock (an event, not a duration) and read its record."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

# The quick demo as the README's tour runs it ("formsafe demo --out out/demo --overwrite" with its
# "[test: --quick]"); tests/core/test_readme_tour.py checks that its line is this command.
QUICK_DEMO_ARGS = ("demo", "--overwrite", "--quick")


def session_folder(tmp_path_factory) -> Path:
    """A folder every worker of this session shares (the workers' temporary folders' parent),
    or this process's own when there are no workers."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def run_once_per_session(tmp_path_factory, name: str, args: tuple[str, ...],
                         timeout: float = 900) -> tuple[subprocess.CompletedProcess, Path]:
    """`formsafe ARGS --out FOLDER` run once in this session: (the completed process, FOLDER)."""
    shared = session_folder(tmp_path_factory)
    out, record = shared / name / "out", shared / f"{name}.json"
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not record.is_file():
            exe = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"
            proc = subprocess.run([exe, *args, "--out", str(out)], capture_output=True, text=True, timeout=timeout)
            record.write_text(json.dumps({"args": proc.args, "returncode": proc.returncode,
                                          "stdout": proc.stdout, "stderr": proc.stderr}))
    done = json.loads(record.read_text())
    return subprocess.CompletedProcess(done["args"], done["returncode"], done["stdout"], done["stderr"]), out
