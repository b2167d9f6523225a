"""The per-step log: one format written by the simulator and by flight.

A log is a folder: ``meta.json`` (scenario, seed, law, versions, N, and at the end the
outcome) and ``steps/chunk-00000.npz``, ``chunk-00001.npz`` … each holding the arrays of
a run of consecutive steps, stacked along axis 0.  Each chunk is written to a temporary
name and renamed, so an interrupted run leaves only whole chunks; everything up to the
last flush survives.  `read_log` concatenates the chunks.

A step record is a dict of name → array (fixed shape per name); the standard names are
in `STANDARD_FIELDS`.  Other names (e.g. a QP filter's) are kept as given.

Events (a safety violation, a deadlock, a failsafe; `analysis.monitor`) are not per
step: each is one JSON line appended to ``events.jsonl`` and flushed at once, so a run
that dies keeps every event up to its death.  Steps are flushed every ``chunk_steps``
steps and at least every ``flush_seconds`` of wall time (a flight at 20 Hz loses at
most its last second when it is killed).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .inputfile import CSV_BYTES, UnreadableInput, decode_text, read_bytes

STANDARD_FIELDS = {
    "t": "time [s]",
    "x_true": "true positions (N,2) (flight: telemetry in the world frame)",
    "x_meas": "own-position measurements (N,2) (NaN for a dropped sample)",
    "x_hat": "own-position estimates (N,2)",
    "x_cov": "own-position estimate covariance (N,2,2)",
    "rho1": "margin ρ₁ in use (N,)",
    "human_true": "true human position (2,) (flight: leader truth/telemetry)",
    "human_vel_true": "true human velocity (2,)",
    "human_hat": "each robot's human-position estimate (N,2)",
    "human_vel_hat": "each robot's human-velocity estimate (N,2)",
    "goal_true": "goals x_h + d_i at the true human position (N,2)",
    "u_law": "command of the gradient law (N,2)",
    "u_cmd": "command sent (N,2) (after QP filter and saturation)",
    "V": "barrier value V_i at the estimates (N,)",
    "min_dist_robot": "smallest true distance to another robot over the step (N,)",
    "min_dist_human": "smallest true distance to the human over the step (N,)",
    "max_radius": "largest true ‖x_i − x0‖ over the step (N,)",
    "substeps": "integration substeps used in the step",
    # set-membership human estimator only (older logs and other estimators lack them)
    "human_e_x": "certified radius e_x(t) of the human-position set at the sample [m]",
    "human_e_v": "certified radius e_v(t) of the human-velocity set at the sample [m/s]",
    "human_e_x_hold": "e_x covering the extrapolated estimate over the step (what the law and QP use) [m]",
    "human_set_consistent": "false when the step's samples left nothing of the predicted set (an assumption broke)",
    "d_s_h_law": "the human's robust disc radius the law used, d_s_h + ½(d_s_robust − d_s) + e_x_hold [m]",
}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()  # what open() would give (0644 under the usual umask), not mkstemp's 0600


def publish(tmp: str | Path, path: Path) -> None:
    """Rename a finished temporary file into place with the mode of an ordinary file."""
    os.chmod(tmp, FILE_MODE)
    os.replace(tmp, path)


NULL_REASONS = "null_reasons"  # the key of a record that says why some of its values are null


def _finite(obj: Any, where: str, nulls: dict[str, str]) -> Any:
    """obj as plain JSON values, each NaN/±inf replaced by None and named in nulls."""
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    elif isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        nulls[where or "(value)"] = f"not finite ({obj!r})"
        return None
    if isinstance(obj, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k), nulls) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{where}[{i}]", nulls) for i, v in enumerate(obj)]
    return obj


def record_json(obj: Any, **dump_options: Any) -> str:
    """The one JSON text of every record formsafe writes (metrics, summaries, events): never
    NaN or Infinity (invalid JSON, refused by JSON.parse); such a value is written null, and
    a dict record says why under ``null_reasons`` ({"min_human_distance": "not finite (nan)"})."""
    nulls: dict[str, str] = {}
    clean = _finite(obj, "", nulls)
    if nulls and isinstance(clean, dict):
        clean[NULL_REASONS] = {**(clean.get(NULL_REASONS) or {}), **nulls}
    return json.dumps(clean, allow_nan=False, default=_json_default, **dump_options)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write a record as JSON (`record_json`) to path through a temporary file and a rename."""
    write_text_atomic(path, record_json(obj, indent=2, sort_keys=True))


def write_text_atomic(path: Path, text: str) -> None:
    """Write text to path through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    publish(tmp, path)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


class LogWriter:
    """Collects step records and flushes them in chunks as the run goes."""

    def __init__(self, folder: Path | str, meta: Mapping[str, Any], chunk_steps: int = 200,
                 flush_seconds: float = 1.0):
        self.folder = Path(folder)
        (self.folder / "steps").mkdir(parents=True, exist_ok=True)
        for old in (self.folder / "steps").glob("chunk-*.npz"):
            old.unlink()
        (self.folder / "events.jsonl").unlink(missing_ok=True)
        self.meta = dict(meta)
        self.chunk_steps = chunk_steps
        self.flush_seconds = flush_seconds
        self._buffer: list[dict[str, np.ndarray]] = []
        self._chunks = 0
        self._last_flush = time.monotonic()
        self.steps = 0
        self.events: list[dict] = []
        write_json_atomic(self.folder / "meta.json", self.meta)

    def append(self, record: Mapping[str, Any]) -> None:
        self._buffer.append({k: np.asarray(v) for k, v in record.items()})
        self.steps += 1
        if len(self._buffer) >= self.chunk_steps or time.monotonic() - self._last_flush >= self.flush_seconds:
            self.flush()

    def append_block(self, block: Mapping[str, np.ndarray]) -> None:
        """Append consecutive steps given stacked along time (`analysis.fastloop`'s blocks)."""
        for i in range(len(block["t"])):
            self.append({k: v[i] for k, v in block.items()})

    def event(self, record: Mapping[str, Any]) -> None:
        """Append one event to events.jsonl now (and keep it for the outcome)."""
        line = record_json(dict(record), sort_keys=True)
        with open(self.folder / "events.jsonl", "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
        self.events.append(dict(record))

    def flush(self) -> None:
        self._last_flush = time.monotonic()
        if not self._buffer:
            return
        arrays = stack_records(self._buffer)
        path = self.folder / "steps" / f"chunk-{self._chunks:05d}.npz"
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        publish(tmp, path)
        self._chunks += 1
        self._buffer = []

    def close(self, outcome: Mapping[str, Any]) -> None:
        """Flush and record the outcome (completed or why it stopped) in meta.json."""
        self.flush()
        self.meta["outcome"] = dict(outcome)
        self.meta["steps"] = self.steps
        write_json_atomic(self.folder / "meta.json", self.meta)


class MemoryLog:
    """The same records as `LogWriter`, kept in memory (a run with no output folder)."""

    def __init__(self, meta: Mapping[str, Any]):
        self.meta: dict[str, Any] = dict(meta)
        self.records: list[dict[str, np.ndarray]] = []
        self._parts: list[dict[str, np.ndarray]] = []  # stacked runs of steps, in order, before `records`
        self.events: list[dict] = []
        self.steps = 0

    def append(self, record: Mapping[str, Any]) -> None:
        self.records.append({k: np.asarray(v) for k, v in record.items()})
        self.steps += 1

    def append_block(self, block: Mapping[str, np.ndarray]) -> None:
        """Append consecutive steps given stacked along time (kept stacked: no per-step records)."""
        if self.records:
            self._parts.append(stack_records(self.records))
            self.records = []
        self._parts.append({k: np.asarray(v) for k, v in block.items()})
        self.steps += len(block["t"])

    def event(self, record: Mapping[str, Any]) -> None:
        self.events.append(dict(record))

    def flush(self) -> None:
        """Nothing to write (kept in memory)."""

    def close(self, outcome: Mapping[str, Any]) -> None:
        self.meta["outcome"], self.meta["steps"] = dict(outcome), self.steps

    def arrays(self) -> dict[str, np.ndarray]:
        parts = self._parts + ([stack_records(self.records)] if self.records else [])
        return concatenate_parts(parts) if parts else {}


def _blank(example: np.ndarray, n: int | None = None) -> np.ndarray:
    """What a step that did not produce a field holds in it: NaN (False for flags)."""
    shape = example.shape if n is None else (n, *example.shape[1:])
    return np.zeros(shape, bool) if example.dtype == bool else np.full(shape, np.nan)


def stack_records(records: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Records stacked along time; a field some steps lack (a robot team holding before its
    first samples, a flight phase without a control step) is NaN/False in those steps."""
    examples: dict[str, np.ndarray] = {}
    for r in records:
        for k, v in r.items():
            examples.setdefault(k, v)
    return {k: np.stack([r[k] if k in r else _blank(ex) for r in records]) for k, ex in examples.items()}


def concatenate_parts(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stacked runs of steps joined along time, as `stack_records` of all their steps would be."""
    if len(parts) == 1:
        return parts[0]
    examples: dict[str, np.ndarray] = {}
    for part in parts:
        for k, v in part.items():
            examples.setdefault(k, v[0])
    steps = [len(next(iter(part.values()))) for part in parts]
    return {k: np.concatenate([part[k] if k in part else _blank(ex[None], n) for part, n in zip(parts, steps)])
            for k, ex in examples.items()}


def read_events(folder: Path | str) -> list[dict]:
    """The events of a log folder in order (a truncated last line, from a killed run, is skipped)."""
    path = Path(folder) / "events.jsonl"
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def read_log(folder: Path | str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(meta, arrays) of a log folder; arrays are the chunks concatenated along time."""
    folder = Path(folder)
    meta_path = folder / "meta.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{folder}: not a formsafe log (no meta.json)")
    try:  # bounded: a 1 GB (sparse, corrupted) meta.json is refused, not parsed
        meta = json.loads(decode_text(read_bytes(meta_path, CSV_BYTES), meta_path))
    except UnreadableInput as exc:
        raise LogError(f"{meta_path}: not valid JSON ({exc.reason})") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError; nesting deeper than json can read
        raise LogError(f"{meta_path}: not valid JSON ({type(exc).__name__}: {str(exc)[:200]})") from None
    if not isinstance(meta, dict) or "scenario_data" not in meta or "law" not in meta:
        raise LogError(f"{meta_path}: not a formsafe log's meta.json (no scenario_data or law)")
    chunks = sorted((folder / "steps").glob("chunk-*.npz"))
    loaded = []
    for c in chunks:
        try:
            with np.load(c) as z:
                loaded.append({k: z[k] for k in z.files})
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # truncated or foreign: named
            raise LogError(f"{c}: not a readable log chunk ({exc})") from None
        _check_chunk(c, loaded[-1])
    examples: dict[str, np.ndarray] = {}
    for part in loaded:
        for k, v in part.items():
            examples.setdefault(k, v)
    arrays = {}
    for k, ex in examples.items():
        pieces = [part[k] if k in part else _blank(ex, len(next(iter(part.values())))) for part in loaded]
        try:
            arrays[k] = np.concatenate(pieces)
        except ValueError:  # chunks that disagree on a field's shape
            raise LogError(f"{folder}: array {k!r} changes shape from one chunk to the next") from None
    if arrays:
        _check_fields(folder, arrays)
    return meta, arrays


class LogError(ValueError):
    """A log folder that cannot be read (names the file and why)."""


# What every reader of a log (metrics, plots, report, predict, identify) needs, with the
# shape of one step: "N" is the number of robots (x_true's), as the simulator and flight write.
REQUIRED_SHAPES = {"x_true": ("N", 2), "x_hat": ("N", 2), "u_cmd": ("N", 2), "human_true": (2,),
                   "human_vel_true": (2,), "human_hat": ("N", 2), "human_vel_hat": ("N", 2), "goal_true": ("N", 2),
                   "min_dist_robot": ("N",), "min_dist_human": ("N",), "max_radius": ("N",)}


def _check_fields(folder: Path, arrays: dict[str, np.ndarray]) -> None:
    """A log's steps hold every field its readers need, each of its step shape."""
    missing = [k for k in REQUIRED_SHAPES if k not in arrays]
    if missing:
        raise LogError(f"{folder}: no array {missing[0]!r} in the steps: not a whole formsafe log")
    x = arrays["x_true"]
    n = x.shape[1] if x.ndim == 3 and x.shape[1] > 0 else None
    for k, shape in REQUIRED_SHAPES.items():
        want = tuple(n if d == "N" else d for d in shape)
        if n is None or arrays[k].shape[1:] != want:
            raise LogError(f"{folder}: array {k!r} has steps of shape {arrays[k].shape[1:]}, expected "
                           f"{tuple('N' if d == 'N' else d for d in shape)} with N = {n} robots")


def _check_chunk(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """A chunk is one run of steps: every array as long as its time column ``t``, which is
    1-D, finite and never decreasing; arrays are numbers or flags."""
    t = arrays.get("t")
    if t is None or t.ndim != 1 or t.dtype.kind not in "fiu":
        raise LogError(f"{path}: not a log chunk (no 1-D time array t)")
    if not np.isfinite(t).all() or np.any(np.diff(t) < 0):
        k = int(np.flatnonzero(~np.isfinite(t))[0]) if not np.isfinite(t).all() else \
            int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
        raise LogError(f"{path}: t[{k}] = {float(t[k])!r}: step times must be finite and never decrease")
    for name, a in arrays.items():
        if a.ndim == 0 or len(a) != len(t) or a.dtype.kind not in "biuf":
            what = "a scalar" if a.ndim == 0 else f"{len(a)} steps of {a.dtype}"
            raise LogError(f"{path}: array {name!r} holds {what}, t {len(t)} steps: a truncated or foreign chunk")
