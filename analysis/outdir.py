"""`--out`: checked after the inputs and before any work; `--overwrite` deletes only what
formsafe wrote there.

Every command that writes a folder records, when it ends (normally, on an error, on
SIGINT/SIGTERM/SIGHUP), what it wrote there in ``FOLDER/.formsafe-manifest.json``: the
relative path, size and modification time of each file that appeared or changed while it
ran, and the folders it made.  Files an earlier formsafe command wrote and that are still
unchanged stay listed.  A run killed with SIGKILL records nothing: its files are then
unclaimed, and `--overwrite` refuses the folder (the safe side).

An --out that is a file, or a folder that cannot be written, is refused at once.  An --out
that already holds a formsafe run (a log, a certificate, a campaign store, a demo page, a
manifest listing files) is refused unless ``--overwrite``.  `--overwrite` first decides,
then deletes: every entry under the folder is walked without following a symbolic link;
the command's own inputs (its scenario, trajectory, vehicle file, log...) are kept; a file
listed in a manifest there and unchanged since (same size and time) is deleted, as is a
folder listed there once it is empty; anything else (a user's file, a file changed since
formsafe wrote it, any symbolic link, a FIFO, a folder formsafe did not make) makes the
command refuse the whole folder, naming the first such entry, before anything is deleted.
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

from .inputfile import CSV_BYTES, read_bytes

MANIFEST = ".formsafe-manifest.json"
MARKERS = ("log", "metrics.json", "report.html", "certificate.json", "campaign.json", "results", "summary.html",
           "summary.md", "summary.json", "compare.json", "compare.md", "compare.png", "identify.json", "vehicle.toml",
           "index.html", "predict.json", "predict.md")

Stamp = tuple[int, int, int]  # (inode, size, mtime_ns) of a regular file


class OutDirError(ValueError):
    """--out cannot be used (names the folder and why)."""


@dataclass
class Snapshot:
    """The regular files (with their stamps) and real folders under a folder, by relative path."""

    files: dict[str, Stamp] = field(default_factory=dict)
    folders: set[str] = field(default_factory=set)


def _walk(folder: Path) -> Iterable[tuple[str, os.stat_result]]:
    """(relative path, lstat) of every entry under folder, never following a symbolic link."""
    for top, dirs, names in os.walk(folder, followlinks=False):
        for name in sorted(dirs + names):
            full = os.path.join(top, name)
            try:
                yield os.path.relpath(full, folder), os.lstat(full)
            except FileNotFoundError:  # gone while walking
                continue
        dirs.sort()


def snapshot(folder: Path) -> Snapshot:
    """What is in folder now (symbolic links and special files are never formsafe's)."""
    snap = Snapshot()
    if not Path(folder).is_dir():
        return snap
    for rel, st in _walk(folder):
        if stat.S_ISREG(st.st_mode):
            snap.files[rel] = (st.st_ino, st.st_size, st.st_mtime_ns)
        elif stat.S_ISDIR(st.st_mode):
            snap.folders.add(rel)
    return snap


def read_manifest(folder: Path) -> tuple[dict[str, tuple[int, int]], set[str]]:
    """(file → (size, mtime_ns), folders) listed in folder's manifest (empty if none or unreadable)."""
    path = Path(folder) / MANIFEST
    try:
        doc = json.loads(read_bytes(path, CSV_BYTES)) if path.is_file() and not path.is_symlink() else {}
        files = {str(k): (int(v[0]), int(v[1])) for k, v in doc.get("files", {}).items()}
        return files, {str(d) for d in doc.get("folders", [])}
    except (ValueError, TypeError, AttributeError, IndexError, OSError, RecursionError):
        return {}, set()  # an unreadable manifest claims nothing: the folder is then refused, never cleared


def _owned(folder: Path) -> tuple[dict[str, tuple[int, int]], set[str]]:
    """Every manifest under folder (a sub-run's own too), as paths relative to folder."""
    files, folders = read_manifest(folder)
    for rel, st in _walk(folder):
        if os.path.basename(rel) == MANIFEST and stat.S_ISREG(st.st_mode) and os.path.dirname(rel):
            sub = os.path.dirname(rel)
            f, d = read_manifest(folder / sub)
            files.update({os.path.join(sub, k): v for k, v in f.items()})
            folders.update(os.path.join(sub, k) for k in d)
    return files, folders


def holds_a_run(folder: Path) -> list[str]:
    """The formsafe outputs already in folder (empty: none)."""
    if not Path(folder).is_dir():
        return []
    found = sorted(p.name for p in Path(folder).iterdir() if p.name in MARKERS)
    listed = read_manifest(folder)[0]
    if not found and any((Path(folder) / rel).exists() for rel in listed):
        found = [MANIFEST]
    return found


def _is_within(path: str, roots: set[str]) -> bool:
    return any(path == r or path.startswith(r.rstrip(os.sep) + os.sep) for r in roots)


def _protected(inputs: Iterable[Path | str]) -> set[str]:
    """Absolute paths of the inputs, as given and with links resolved (both are kept)."""
    out = set()
    for p in inputs:
        if p is not None:
            out |= {os.path.abspath(p), os.path.realpath(p)}
    return out


def _reason(rel: str, st: os.stat_result, owned: dict[str, tuple[int, int]]) -> Optional[str]:
    """Why a non-folder entry is not formsafe's to delete (None: it is)."""
    if stat.S_ISLNK(st.st_mode):
        return "a symbolic link"
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if os.path.basename(rel) == MANIFEST:
        return None
    if rel not in owned:
        return "not written by formsafe"
    if owned[rel] != (st.st_size, st.st_mtime_ns):
        return "changed since formsafe wrote it"
    return None


def _kept(folder: Path, rel: str, keep: set[str]) -> bool:
    """An input, inside one, or a folder holding one (the folder's path as given or resolved)."""
    for base in {os.path.abspath(folder), os.path.realpath(folder)}:
        full = os.path.join(base, rel)
        if _is_within(full, keep) or any(k.startswith(full + os.sep) for k in keep):
            return True
    return False


def _plan_clearing(folder: Path, inputs: Iterable[Path | str]) -> tuple[list[Path], list[Path]]:
    """(files, folders deepest first) to delete; refuses (OutDirError) if anything else is there."""
    keep = _protected(inputs)
    owned, owned_folders = _owned(folder)
    files, folders, foreign = [], [], []
    for rel, st in _walk(folder):
        if _kept(folder, rel, keep):
            continue
        if stat.S_ISDIR(st.st_mode):
            (folders if rel in owned_folders else foreign).append((rel, "a folder formsafe did not make"))
            continue
        why = _reason(rel, st, owned)
        (foreign if why else files).append((rel, why))
    if foreign:
        rel, why = foreign[0]
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise OutDirError(f"--out {folder}: holds {folder / rel} ({why}){more}; not clearing it (--overwrite "
                          f"deletes only the files formsafe wrote there, listed in {MANIFEST}): move it away, or "
                          "give another --out")
    return [folder / r for r, _ in files], sorted((folder / r for r, _ in folders), key=lambda p: -len(p.parts))


def clear(folder: Path, inputs: Iterable[Path | str] = ()) -> None:
    """Delete what formsafe wrote in folder (decided whole before the first deletion)."""
    files, folders = _plan_clearing(Path(folder), inputs)
    for p in files:
        p.unlink(missing_ok=True)
    for d in folders:
        try:
            d.rmdir()
        except OSError:  # still holds an input: kept
            pass


def _check_writable(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not folder.stat().st_mode & stat.S_IWUSR:
            raise PermissionError("read-only folder")
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".tmp-probe-"):
            pass
    except OSError as exc:
        raise OutDirError(f"--out {folder}: cannot write there ({exc.strerror or exc})") from None


def prepare_out(folder: Path, overwrite: bool = False, resume: bool = False,
                inputs: Iterable[Path | str] = ()) -> None:
    """Check (and with overwrite, clear) an --out folder before anything is computed."""
    folder = Path(folder)
    if folder.is_symlink() and not folder.is_dir():
        raise OutDirError(f"--out {folder}: is a symbolic link to no folder")
    if folder.exists() and not folder.is_dir():
        raise OutDirError(f"--out {folder}: is a file, not a folder")
    found = holds_a_run(folder)
    if found and not resume:
        if not overwrite:
            raise OutDirError(f"--out {folder}: already holds a run ({', '.join(found[:4])}); give another --out, "
                              "or --overwrite to clear it first")
        clear(folder, inputs)
    _check_writable(folder)


@dataclass
class Claim:
    """An output folder a command writes, with what was there before it began."""

    folder: Path
    before: Snapshot

    def record(self) -> None:
        """Write the manifest: the files that appeared or changed since the claim, and the
        earlier formsafe files still unchanged; nothing if the folder is gone or unwritable."""
        if not self.folder.is_dir():
            return
        after = snapshot(self.folder)
        old_files, old_folders = read_manifest(self.folder)
        files = {}
        for rel, stamp in after.files.items():
            if os.path.basename(rel) == MANIFEST:
                continue
            mine = self.before.files.get(rel) != stamp
            if mine or old_files.get(rel) == stamp[1:]:
                files[rel] = list(stamp[1:])
        folders = sorted(d for d in after.folders if d not in self.before.folders or d in old_folders)
        unchanged = ({k: tuple(v) for k, v in files.items()}, set(folders)) == (old_files, old_folders)
        if unchanged:
            return  # nothing written (a refused or read-only run): the folder is left as it was
        from .log import write_json_atomic

        doc = {"about": "files formsafe wrote in this folder (size, mtime_ns): `--overwrite` deletes only these",
               "files": files, "folders": folders}
        try:
            write_json_atomic(self.folder / MANIFEST, doc)
        except OSError:
            pass  # a read-only folder: nothing of ours was written there either


def claim_out(args: argparse.Namespace, inputs: Iterable[Path | str] = (), folder: Optional[Path] = None,
              fresh: bool = True) -> Optional[Claim]:
    """Call once the command's inputs are validated, before its work: checks `folder`
    (default ``args.out``) and, for a fresh run, refuses or (--overwrite) clears it; the
    claim is recorded by `finish_out` when the command ends.  ``fresh=False``: the folder is
    the run being reported on (report, predict without --out), updated in place (the
    caller has checked that it may be written)."""
    folder = Path(folder if folder is not None else args.out)
    if fresh:
        prepare_out(folder, getattr(args, "overwrite", False), getattr(args, "resume", False), inputs)
    claim = Claim(folder, snapshot(folder))
    args.out_claim = claim
    return claim


def finish_out(args: argparse.Namespace) -> None:
    """Record the command's claim, if it made one (every ending of `formsafe` calls this)."""
    claim = getattr(args, "out_claim", None)
    if claim is not None:
        args.out_claim = None
        claim.record()
