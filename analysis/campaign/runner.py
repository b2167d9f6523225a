"""Running a campaign: in this process, on a local process pool, or on a Dask cluster.

`run(spec, out_dir, ...)` computes the trials of `spec` that the folder's store does not
hold yet, writes them in Parquet batches as they finish, and writes the summary.  Where
the trials run changes nothing in the numbers: every trial carries its own seed
(`analysis.campaign.spec`) and `run_trial` is a pure function of its task.

* ``workers=0``: in this process, one trial after another (tests, the demo page).
* ``workers=K`` (default: every core): the warm pool of K spawned processes of
  `analysis.campaign.workers` (started and warmed once per process, kept for later
  campaigns), fed batches of trials.  The workers ignore SIGINT so that Ctrl-C reaches
  only this process, which then cancels what has not started, waits for the running
  batches (at most one per worker, and one queued) and stores them with everything else
  that finished.
* ``client=distributed.Client``: the trials are Dask tasks, keyed by campaign and trial,
  so the cluster may run them anywhere and rerun them after a lost worker; a worker plugin
  warms every worker before its first trial.  A trial that keeps killing its workers
  (KilledWorker) is recorded as a failed trial.

A failing pool or cluster (a local worker process killed: BrokenProcessPool; a lost
scheduler) stops the campaign with `CampaignAborted` and what finished stored;
``--resume`` computes the rest.
"""

from __future__ import annotations

import abc
import concurrent.futures as cf
import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

from ..signals import Terminated
from .spec import CampaignError, CampaignSpec, TrialTask
from .store import ResultStore, rows_for
from .trial import STATUS_ERROR, STATUS_INTERRUPTED, run_trial
from .workers import chunks, forget_pool, local_pool, run_chunk, warm_dask

DEFAULT_BATCH = 20


class CampaignAborted(RuntimeError):
    """The campaign could not go on (a local worker process died, the cluster failed);
    finished trials are stored and summarised.  ``reason``: in a few words, for the summary."""

    def __init__(self, message: str, reason: str = "aborted"):
        super().__init__(message)
        self.reason = reason
DEFAULT_FLUSH_SECONDS = 5.0


@dataclass
class CampaignRun:
    """What `run` did: the campaign's rows (all stored ones of this spec) and its statistics."""

    spec: CampaignSpec
    out_dir: Path
    rows: list[dict[str, Any]]
    computed: int
    statistics: list[dict[str, Any]] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def failed(self) -> int:
        return sum(r["status"] == STATUS_ERROR for r in self.rows)

    @property
    def complete(self) -> bool:
        return len(self.rows) == self.spec.planned


def connect(address: str, timeout: float = 5.0):
    """A `distributed.Client` for a scheduler address, or a `CampaignError` within `timeout`."""
    from distributed import Client

    try:
        return Client(address, timeout=timeout)
    except Exception as exc:  # OSError / TimeoutError / ValueError for a malformed address
        raise CampaignError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                            f"({type(exc).__name__}: {exc})") from None


def run(spec: CampaignSpec, out_dir: Path | str, *, workers: Optional[int] = None, client: Any = None,
        resume: bool = False, progress: bool = False, batch_size: int = DEFAULT_BATCH,
        flush_seconds: float = DEFAULT_FLUSH_SECONDS, summary: bool = True,
        notice: Optional[Callable[[str], None]] = None) -> CampaignRun:
    """Run (or finish, with resume=True) a campaign in out_dir; see the module docstring.

    notice: where resuming reports what it repaired (an unreadable results file moved aside,
    campaign.json written again); default: a line on stderr.

    Ctrl-C (or SIGTERM/SIGHUP, which the CLI turns into the same `Terminated`): finished
    trials are stored, the summary of those is written, marked interrupted, and the
    KeyboardInterrupt is raised again; ``resume=True`` later computes the rest.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise CampaignError(f"workers = {workers!r}: must be an integer ≥ 0 (0 = in this process)")
    if client is not None and workers is not None:
        raise CampaignError("workers and client exclude each other (the Dask cluster has its own workers)")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise CampaignError(f"batch size = {batch_size!r}: must be an integer ≥ 1")
    store = ResultStore(out_dir)
    store.open(spec, resume, notice)
    tasks = spec.tasks()
    stored = rows_for(spec, store.read_rows())
    done = {r["trial_id"] for r in stored}
    todo = [t for t in tasks if t.trial_id not in done]
    bar = _bar(progress, len(tasks), stored, spec)
    computed, interrupted = 0, None
    if todo:
        executor = _executor(todo, workers, client, spec)
        try:
            computed = _drain(executor, store, bar, batch_size, flush_seconds)
        except (KeyboardInterrupt, CampaignAborted) as exc:  # stored by _drain; summarised below, raised again
            interrupted = exc
    if bar is not None:
        bar.close()
    result = CampaignRun(spec, Path(out_dir), rows_for(spec, store.read_rows()), computed)
    if summary:
        from .summary import write_summary

        how = None if interrupted is None else (interrupted.reason if isinstance(interrupted, CampaignAborted)
                                                else getattr(interrupted, "signal_name", "Ctrl-C"))
        result.statistics, result.files = write_summary(spec, result.rows, Path(out_dir), interrupted=how)
    if interrupted is not None:
        raise interrupted
    return result


def _drain(executor: "_Executor", store: ResultStore, bar: Any, batch_size: int, flush_seconds: float) -> int:
    """Store rows as they come, one Parquet file per `batch_size` rows or `flush_seconds`."""
    buffer: list[dict[str, Any]] = []
    computed, last = 0, time.monotonic()
    try:
        for row in executor.completed():
            if row["status"] == STATUS_INTERRUPTED:  # the signal reached a trial in this process
                raise Terminated(int(row.get("exit_code") or 130) - 128)
            buffer.append(row)
            computed += 1
            _tick(bar, row)
            if len(buffer) >= batch_size or time.monotonic() - last >= flush_seconds:
                store.write_batch(buffer)
                buffer, last = [], time.monotonic()
    finally:
        store.write_batch(buffer)  # first, so nothing below can lose it
        executor.close()  # cancels what has not started, lets running trials finish
        late = [r for r in executor.salvage() if r["status"] != STATUS_INTERRUPTED]
        store.write_batch(late)
        computed += len(late)
    return computed


def _bar(progress: bool, total: int, stored: list[dict[str, Any]], spec: CampaignSpec):
    from ..progress import progress_bar

    bar = progress_bar(progress, total, f"campaign {spec.scenario.name}", "trial", initial=len(stored),
                       dynamic_ncols=True, leave=True)  # a bar, or one line per stage off a terminal
    if bar is None:
        return None
    bar.failed = sum(r["status"] == STATUS_ERROR for r in stored)
    bar.set_postfix_str(f"failed {bar.failed}")
    return bar


def _tick(bar: Any, row: dict[str, Any]) -> None:
    if bar is None:
        return
    if row["status"] == STATUS_ERROR:
        bar.failed += 1
        bar.set_postfix_str(f"failed {bar.failed}", refresh=False)
    bar.update(1)


# --- executors ---------------------------------------------------------------------
class _Executor(abc.ABC):
    """Runs tasks; `completed()` yields rows as they finish; after `close()`, `salvage()`
    gives the rows that finished but were not yielded (Ctrl-C, an error)."""

    @abc.abstractmethod
    def completed(self) -> Iterator[dict[str, Any]]:
        """Rows of the finished trials, as they finish."""

    def close(self) -> None:
        pass

    def salvage(self) -> list[dict[str, Any]]:
        return []


def _executor(todo: list[TrialTask], workers: Optional[int], client: Any, spec: CampaignSpec) -> _Executor:
    if client is not None:
        return _DaskExecutor(todo, client, spec)
    k = (os.cpu_count() or 1) if workers is None else workers
    return _SerialExecutor(todo) if k == 0 else _PoolExecutor(todo, min(k, len(todo)))


class _SerialExecutor(_Executor):
    def __init__(self, todo: list[TrialTask]):
        self.todo = todo

    def completed(self) -> Iterator[dict[str, Any]]:
        for task in self.todo:
            yield run_trial(task)


class _PoolExecutor(_Executor):
    def __init__(self, todo: list[TrialTask], workers: int):
        self.pool = local_pool(workers)
        self.futures = [self.pool.submit(run_chunk, batch) for batch in chunks(todo, workers)]
        self.taken: set[cf.Future] = set()

    def completed(self) -> Iterator[dict[str, Any]]:
        for fut in cf.as_completed(self.futures):
            self.taken.add(fut)
            try:
                rows = fut.result()
            except Exception as exc:  # run_trial records its own errors: this is the pool failing
                forget_pool(self.pool)
                raise CampaignAborted(f"the local process pool failed ({type(exc).__name__}: {exc}); finished "
                                      "trials are stored, run again with --resume",
                                      "a local worker process died") from None
            yield from rows

    def close(self) -> None:
        """Cancel the batches not started, wait for the running ones; the pool stays warm."""
        for f in self.futures:
            f.cancel()
        cf.wait(self.futures)

    def salvage(self) -> list[dict[str, Any]]:
        return [row for f in self.futures
                if f not in self.taken and f.done() and not f.cancelled() and f.exception() is None
                for row in f.result()]


class _DaskExecutor(_Executor):
    def __init__(self, todo: list[TrialTask], client: Any, spec: CampaignSpec):
        tag = hashlib.sha256(repr(sorted(spec.identity().items())).encode()).hexdigest()[:12]
        keys = [f"formsafe-trial-{tag}-{hashlib.sha256(t.trial_id.encode()).hexdigest()[:20]}" for t in todo]
        self.client, self.tasks = client, dict(zip(keys, todo))
        warm_dask(client)  # every worker warms up once, before its first trial
        self.futures = client.map(run_trial, todo, key=keys, pure=False)
        self.taken: set[str] = set()

    def completed(self) -> Iterator[dict[str, Any]]:
        from distributed import as_completed

        for fut in as_completed(self.futures):
            self.taken.add(fut.key)
            row = self._row(fut)
            fut.release()
            yield row

    def _row(self, fut: Any) -> dict[str, Any]:
        from distributed import KilledWorker

        try:
            return fut.result()
        except KilledWorker as exc:  # the trial took its workers down: a failed trial, not a lost one
            t = self.tasks[fut.key]
            return {"trial_id": t.trial_id, "law": t.law, "point": t.point, "point_key": t.point_key,
                    "trial": t.index, "seed": t.seed, "status": STATUS_ERROR, "error_type": "KilledWorker",
                    "error": f"the Dask workers running this trial died: {exc}"}
        except Exception as exc:  # run_trial records its own errors: this is the cluster failing
            raise CampaignAborted(f"the Dask cluster failed ({type(exc).__name__}: {exc}); finished trials "
                                  "are stored, run again with --resume", "the Dask cluster failed") from None

    def close(self) -> None:
        pending = [f for f in self.futures if f.key not in self.taken and not f.done()]
        if pending:
            self.client.cancel(pending)

    def salvage(self) -> list[dict[str, Any]]:
        return [f.result() for f in self.futures if f.key not in self.taken and f.status == "finished"]
