"""`--out`: checked before any computation, never silently shared by two runs.

An --out that is a file, or a folder that cannot be written, is refused at once (not
after minutes of work).  An --out that already holds a formsafe run (a log, a
certificate, a campaign store, a demo page...) is refused unless ``--overwrite``, which
clears it first, so an old report.html never stands beside new metrics.  Only a folder
that holds nothing but formsafe's own outputs is cleared: ``--out ~ --overwrite`` with
other files in it is refused too.
"""

from __future__ import annotations

import shutil
import stat
import tempfile
from pathlib import Path

MARKERS = ("log", "metrics.json", "report.html", "certificate.json", "campaign.json", "results", "summary.html",
           "summary.md", "summary.json", "compare.json", "compare.md", "compare.png", "identify.json", "vehicle.toml",
           "index.html", "predict.json", "predict.md")
# what formsafe writes besides the markers (plots, sub-runs of demo/compare, identify's plots)
OWN_SUFFIXES = (".png", ".json", ".md", ".html", ".csv", ".toml", ".npz", ".jsonl", ".parquet", ".pids")


class OutDirError(ValueError):
    """--out cannot be used (names the folder and why)."""


def holds_a_run(folder: Path) -> list[str]:
    """The formsafe outputs already in folder (empty: none)."""
    return sorted(p.name for p in folder.iterdir() if p.name in MARKERS) if folder.is_dir() else []


def _only_formsafe(folder: Path) -> bool:
    for p in folder.rglob("*"):
        if p.is_file() and not (p.suffix in OWN_SUFFIXES or p.name.startswith(".tmp-")):
            return False
    return True


def prepare_out(folder: Path, overwrite: bool = False, resume: bool = False) -> None:
    """Check (and with overwrite, clear) an --out folder before anything is computed."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutDirError(f"--out {folder}: is a file, not a folder")
    found = holds_a_run(folder)
    if found and not resume:
        if not overwrite:
            raise OutDirError(f"--out {folder}: already holds a run ({', '.join(found[:4])}); give another --out, "
                              "or --overwrite to clear it first")
        if not _only_formsafe(folder):
            raise OutDirError(f"--out {folder}: holds files formsafe did not write; not clearing it (--overwrite "
                              "clears only a folder of formsafe outputs)")
        for p in folder.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not folder.stat().st_mode & stat.S_IWUSR:
            raise PermissionError("read-only folder")
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".tmp-probe-"):
            pass
    except OSError as exc:
        raise OutDirError(f"--out {folder}: cannot write there ({exc.strerror or exc})") from None
