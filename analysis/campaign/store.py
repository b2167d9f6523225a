"""The results store of a campaign folder: Parquet files written as trials finish.

Layout of the output folder::

    campaign.json                 the campaign (scenario, laws, sweep, seed, ...), written first
    results/batch-<time>-<pid>-<n>.parquet   one file per flushed batch of finished trials
    summary.json  summary.md  summary.html  *.png     written at the end (and on Ctrl-C)

Each batch file is written to a temporary name in the same folder and renamed, so a
killed campaign leaves only whole files; `read_rows` ignores temporaries.  A trial's
identity is its `trial_id` (law | point | index); if one was stored twice (two runs
resuming the same folder at once) the first stored row is kept: results are
deterministic, so both rows hold the same numbers.  Every batch file also carries the
campaign's identity (`CampaignSpec.identity`) in its Parquet metadata.

Resuming (`open(spec, resume=True)`), what is refused and what is repaired:

* A batch file that cannot be read (zero bytes, truncated, not Parquet, other columns) is
  named, moved to ``results/corrupt/`` and its trials, missing now, are computed again.
* An unreadable or missing ``campaign.json`` is named; it is written again when every
  readable batch file carries this campaign's identity, else the folder is refused.
* Anything that would drop or replace stored results is refused (exit 2), naming the
  difference as stored value against given value: another scenario (the differing
  keys), --set, --seed, --paired or estimators; fewer --trials; a stored law left out of
  --laws; other --sweep keys or a stored sweep value left out.
* Growth that keeps every stored trial valid is allowed: more --trials, more --laws,
  more values of the same --sweep keys (in any order).  A trial's seed depends only on
  its identity (`analysis.campaign.spec`), so the stored trials are exactly those the
  grown campaign would compute.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import pyarrow as pa
import pyarrow.parquet as pq

from ..log import write_json_atomic
from .spec import CampaignError, CampaignSpec

COLUMNS = pa.schema([
    ("trial_id", pa.string()), ("law", pa.string()), ("point", pa.int32()), ("point_key", pa.string()),
    ("trial", pa.int64()), ("seed", pa.int64()), ("status", pa.string()),
    ("error_type", pa.string()), ("error", pa.string()), ("traceback", pa.string()),
    ("completed", pa.bool_()), ("stop_reason", pa.string()), ("stop_message", pa.string()),
    ("safe", pa.bool_()), ("safety_violations", pa.int64()), ("violation_robot", pa.bool_()),
    ("violation_human", pa.bool_()), ("violation_region", pa.bool_()),
    ("min_interrobot_distance", pa.float64()), ("min_human_distance", pa.float64()),
    ("min_distance", pa.float64()), ("max_critical_ratio", pa.float64()), ("max_radius", pa.float64()),
    ("goal_error", pa.float64()), ("final_goal_error_max", pa.float64()),
    ("max_own_estimation_error", pa.float64()), ("max_human_position_error", pa.float64()),
    ("margin_held_fraction", pa.float64()), ("margin_held_all", pa.bool_()),
    ("steps", pa.int64()), ("simulated_time_s", pa.float64()),
    ("wall_time_s", pa.float64()), ("worker", pa.string()),
    ("assumption_breaches", pa.int64()), ("first_assumption_breach", pa.string()), ("cpu_time_s", pa.float64()),
])
# Columns added after the first release: a batch file written before them reads with them empty
# (null), not as a file of other columns.
LATER_COLUMNS = ("assumption_breaches", "first_assumption_breach", "cpu_time_s")
# Columns that describe how a trial ran, not what it computed (differ between runs).
RUN_COLUMNS = ("wall_time_s", "worker", "traceback", "cpu_time_s")
SPEC_FILE, RESULTS_DIR, CORRUPT_DIR = "campaign.json", "results", "corrupt"
IDENTITY_KEY = b"formsafe.campaign"  # Parquet metadata: the identity of the batch's campaign
Notice = Callable[[str], None]


class ResultStore:
    """The Parquet store in `folder/results` and the campaign description beside it."""

    def __init__(self, folder: Path | str):
        self.folder = Path(folder)
        self.results = self.folder / RESULTS_DIR
        self._count = 0
        self._identity: dict[str, Any] = {}

    def files(self) -> list[Path]:
        if not self.results.is_dir():
            return []
        return sorted(p for p in self.results.glob("batch-*.parquet"))

    def exists(self) -> bool:
        return (self.folder / SPEC_FILE).is_file() or bool(self.files())

    def open(self, spec: CampaignSpec, resume: bool, notice: Optional[Notice] = None) -> None:
        """Prepare the folder for `spec` (see the module docstring for what resuming checks)."""
        if self.exists():
            if not resume:
                raise CampaignError(f"{self.folder} already holds a campaign: pass --resume to finish it, "
                                    "or choose another --out")
            self._check_resume(spec, notice or _stderr)
        self.results.mkdir(parents=True, exist_ok=True)
        self._identity = spec.identity()
        write_json_atomic(self.folder / SPEC_FILE, spec.to_json())

    def _check_resume(self, spec: CampaignSpec, notice: Notice) -> None:
        identities = self._readable_batches(notice)
        stored = self._stored_spec()
        if isinstance(stored, str):  # unreadable: recoverable only if every batch says whose it is
            unknown = [n for n, i in identities.items() if i is None]
            if unknown:
                raise CampaignError(f"--resume {self.folder}: {SPEC_FILE} {stored}, and results/{unknown[0]} does "
                                    "not say which campaign it belongs to: not resuming an unknown campaign "
                                    f"(restore {SPEC_FILE}, or give another --out)")
        else:
            differences = resume_differences(stored, spec)
            if differences:
                raise CampaignError(f"--resume {self.folder}: the campaign as given would replace stored results: "
                                    + "; ".join(differences) + " (give the stored values, or another --out)")
        for name, identity in identities.items():
            if identity is not None and identity != spec.identity():
                raise CampaignError(f"--resume {self.folder}: results/{name} belongs to another campaign: "
                                    + "; ".join(_identity_differences(identity, spec)))
        planned = {t.trial_id for t in spec.tasks()}
        outside = [r["trial_id"] for r in self.read_rows() if r["trial_id"] not in planned]
        if outside:
            raise CampaignError(f"--resume {self.folder}: {len(outside)} stored trial(s) are not part of the "
                                f"campaign as given (e.g. {outside[0]}): it would leave them out")
        if isinstance(stored, str):
            notice(f"{SPEC_FILE} {stored}; every results file carries this campaign's identity: "
                   f"writing {SPEC_FILE} again")

    def _stored_spec(self) -> dict[str, Any] | str:
        """campaign.json's content, or what is wrong with it."""
        path = self.folder / SPEC_FILE
        if not path.is_file():
            return "is missing"
        try:
            stored = json.loads(path.read_bytes())
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # JSONDecodeError is a ValueError
            return f"is unreadable (truncated or not JSON: {exc})"
        missing = [k for k in (*IDENTITY_FIELDS, "trials", "laws", "points") if not isinstance(stored, dict)
                   or k not in stored]
        if missing:
            return f"is not a campaign description (no {missing[0]!r})"
        return stored

    def _readable_batches(self, notice: Notice) -> dict[str, Optional[dict[str, Any]]]:
        """Batch file name -> the campaign identity it carries (None: written without one).
        Unreadable files are moved to results/corrupt/ (named in a notice)."""
        out: dict[str, Optional[dict[str, Any]]] = {}
        for path in self.files():
            try:
                schema = pq.read_schema(path)
                meta = schema.metadata or {}
                missing = [name for name in COLUMNS.names if name not in schema.names and name not in LATER_COLUMNS]
                if missing:  # read with schema=COLUMNS it would give rows of nulls (trial_id None)
                    raise _OtherColumns(f"other columns (no {missing[0]!r})")
                pq.read_table(path, schema=COLUMNS)
            except (pa.ArrowException, OSError, _OtherColumns) as exc:
                self._quarantine(path, exc, notice)
                continue
            out[path.name] = json.loads(meta[IDENTITY_KEY]) if IDENTITY_KEY in meta else None
        return out

    def _quarantine(self, path: Path, exc: BaseException, notice: Notice) -> None:
        size = path.stat().st_size
        why = ("zero bytes" if size == 0 else f"{size} bytes, not a results batch: {exc}"
               if isinstance(exc, _OtherColumns) else f"{size} bytes, truncated or not Parquet: {exc}")
        target = self.results / CORRUPT_DIR / path.name
        target.parent.mkdir(exist_ok=True)
        os.replace(path, target)
        notice(f"results/{path.name} is unreadable ({why}); moved to results/{CORRUPT_DIR}/, its trials are "
               "computed again")

    def write_batch(self, rows: list[dict[str, Any]]) -> Path | None:
        """Write finished rows as one Parquet file (temporary name, then rename)."""
        if not rows:
            return None
        table = pa.Table.from_pylist([{c: r.get(c) for c in COLUMNS.names} for r in rows], schema=COLUMNS)
        if self._identity:
            table = table.replace_schema_metadata({IDENTITY_KEY: json.dumps(self._identity, sort_keys=True)})
        self._count += 1
        name = f"batch-{time.time_ns():020d}-{os.getpid()}-{self._count:05d}.parquet"
        tmp = self.results / f".tmp-{name}"
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.results / name)
        except BaseException:  # a signal (Terminated) mid-write: the caller writes the rows again
            tmp.unlink(missing_ok=True)
            raise
        return self.results / name

    def read_rows(self) -> list[dict[str, Any]]:
        """Every stored row, one per trial_id (first stored wins)."""
        rows: dict[str, dict[str, Any]] = {}
        for path in self.files():
            for row in pq.read_table(path, schema=COLUMNS).to_pylist():
                rows.setdefault(row["trial_id"], row)
        return list(rows.values())


class _OtherColumns(Exception):
    """A Parquet file whose columns are not a results batch's."""


def _stderr(message: str) -> None:
    print(f"formsafe campaign: {message}", file=sys.stderr)


# What each identity field is called on the command line (for the messages).
IDENTITY_FIELDS = {"scenario_sha256": "scenario", "seed": "--seed", "paired": "--paired",
                   "own_estimator": "--own-estimator", "human_estimator": "--estimator"}


def _identity_differences(stored: dict[str, Any], spec: CampaignSpec,
                          stored_data: Optional[dict[str, Any]] = None) -> list[str]:
    given = spec.identity()
    out = []
    for key, flag in IDENTITY_FIELDS.items():
        if stored.get(key) == given[key]:
            continue
        if key == "scenario_sha256":
            out.append(_scenario_difference(stored, spec, stored_data))
        else:
            out.append(f"{flag}: stored {_show(stored.get(key))}, given {_show(given[key])}")
    return out


def _scenario_difference(stored: dict[str, Any], spec: CampaignSpec, stored_data: Optional[dict[str, Any]]) -> str:
    head = (f"scenario (sha256): stored {str(stored.get('scenario_sha256'))[:12]}, "
            f"given {spec.identity()['scenario_sha256'][:12]}")
    if not isinstance(stored_data, dict):
        return head
    old, new = _flat(stored_data), _flat(json.loads(json.dumps(spec.scenario.data, default=str)))
    keys = sorted(k for k in old.keys() | new.keys() if old.get(k, _MISSING) != new.get(k, _MISSING))
    shown = [f"{k}: stored {_show(old.get(k, _MISSING))}, given {_show(new.get(k, _MISSING))}" for k in keys[:6]]
    return head + (" — " + ", ".join(shown) + (f", and {len(keys) - 6} more" if len(keys) > 6 else "")
                   if shown else "")


_MISSING = "(absent)"


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(data, dict):
        return {prefix: data}
    out: dict[str, Any] = {}
    for k, v in data.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _show(value: Any) -> str:
    if value is None:
        return "(the law's default)"
    if isinstance(value, bool):
        return "on" if value else "off"
    return value if value == _MISSING else repr(value)


def resume_differences(stored: dict[str, Any], spec: CampaignSpec) -> list[str]:
    """What in `spec` would replace or drop results of the `stored` campaign.json (empty: none);
    growth (more trials, laws, sweep values) is not a difference (see the module docstring)."""
    out = _identity_differences(stored, spec, stored.get("scenario_data"))
    if spec.trials < stored["trials"]:
        out.append(f"--trials: stored {stored['trials']}, given {spec.trials} (fewer would leave stored trials out)")
    dropped = [law for law in stored["laws"] if law not in spec.laws]
    if dropped:
        out.append(f"--laws: stored {' '.join(stored['laws'])}, given {' '.join(spec.laws)} "
                   f"(leaves out {', '.join(dropped)})")
    old_keys, new_keys = list(stored.get("sweep", {})), [k for k, _ in spec.sweep]
    if sorted(old_keys) != sorted(new_keys):
        out.append(f"--sweep keys: stored {', '.join(old_keys) or 'none'}, given {', '.join(new_keys) or 'none'}")
    else:
        given = {p.key for p in spec.points}
        lost = [p for p in stored["points"] if p["key"] not in given]
        if lost:
            shown = {k: list(v) for k, v in spec.sweep}
            out.append(f"--sweep: stored {_sweep_text(stored['sweep'])}, given {_sweep_text(shown)} (leaves out "
                       f"the point {', '.join(f'{k}={v}' for k, v in lost[0]['overrides'].items())})")
    return out


def _sweep_text(sweep: dict[str, list[Any]]) -> str:
    return " ".join(f"{k}={','.join(map(str, v))}" for k, v in sweep.items())


def rows_for(spec: CampaignSpec, rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The stored rows that belong to the trials of `spec`, in the spec's order, each with its
    point's index in `spec` (a grown sweep may list the stored values in another order)."""
    by_id = {r["trial_id"]: r for r in rows}
    return [{**by_id[t.trial_id], "point": t.point} for t in spec.tasks() if t.trial_id in by_id]
