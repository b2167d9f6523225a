"""Campaign workers that pay their start-up once.

A worker's start-up is an interpreter importing NumPy, SciPy, CasADi, Numba, python-control …
and Numba loading the compiled kernels from its cache at their first call: 1.5–2.5 s of CPU,
more than a whole short trial costs.  Here it is paid once per worker and process:

* `warm_up()` does all of it now (imports, every kernel of a control step, a two-step
  simulation of each law family) so that the first trial starts warm;
* `local_pool(K)` is a process pool of K spawned workers that ran `warm_up()` as their
  initializer, started on first use and reused by every later campaign of this process
  (`close_pools()` ends them; a pool that broke is replaced);
* `WarmWorkers` is the same for a Dask cluster: a worker plugin, registered once per
  client, that runs `warm_up()` on every worker, those that join later included;
* `chunks(tasks, workers)` batches trials per task, large first and small last (guided
  scheduling: few round trips, and no worker left idle long at the end).

A local worker never outlives the campaign process, even one killed with SIGKILL (which
runs no clean-up): on Linux it asks the kernel for SIGKILL when its parent dies
(prctl PR_SET_PDEATHSIG), and everywhere a watchdog thread ends it once its parent
process id changes (it was re-parented: the parent is gone).  The kernel sends that
signal when the *thread* that started the worker ends, so every pool is started from
one daemon thread that lives as long as the process (`_Spawner`).  The workers leave
SIGINT and SIGHUP to the parent (a terminal sends them to the whole process group),
which stores what finished and ends them; SIGTERM ends a worker (ProcessPoolExecutor
stops the rest of a broken pool with it).
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import contextlib
import ctypes
import multiprocessing
import os
import queue
import signal
import threading
import time
from typing import Any, Callable, Iterator, Sequence, TypeVar

from .spec import TrialTask
from .trial import run_trial

# One trial is a sequence of tiny matrix operations: BLAS threads inside a worker only
# contend with the other workers for the same cores (measured on 2 cores: 1.65× from 1 to 2
# workers with OpenBLAS's default threads, 1.80× with one thread each).  The workers are
# spawned with these set unless the user set them; BLAS reads them when it loads.
_ONE_BLAS_THREAD = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
MAX_CHUNK = 8


def warm_up() -> None:
    """Import what a trial needs and load (or compile) every kernel it calls, now."""
    import osqp  # noqa: F401  the QP laws' solver, imported at their first solve otherwise

    from ..scenario import load_scenario
    from ..simulate import simulate
    from ..stack import compile_kernels

    compile_kernels()
    s = load_scenario("paper-sim-consistent")
    # the compiled blocks (the gradient law, both estimators: analysis.fastloop), the QP filter, the metrics
    for law in ("robust", "robust+qp", "qp"):
        simulate(s.with_overrides({"duration": 2 * s.get("dt")}), law=law)


PR_SET_PDEATHSIG = 1  # linux/prctl.h
WATCH_SECONDS = 1.0  # how often the watchdog looks at the parent process id


def die_with_parent(parent: int, interval: float = WATCH_SECONDS) -> None:
    """End this process when process `parent` dies: the kernel's parent-death signal where
    there is one (Linux), and a watchdog thread on os.getppid() everywhere."""
    with contextlib.suppress(OSError, AttributeError):  # no libc prctl: not Linux
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:  # it died before the request was made: nobody will signal
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent, interval), daemon=True, name="formsafe-parent-watch").start()


def _watch_parent(parent: int, interval: float) -> None:
    while os.getppid() == parent:
        time.sleep(interval)
    os._exit(1)  # re-parented: the campaign is gone, and with it whoever would read our results


def _init_worker(parent: int) -> None:
    # A terminal's Ctrl-C and hang-up (sent to the whole process group) are for the parent,
    # which stores what finished (see analysis.campaign.runner); the parent's death ends this
    # worker.  SIGTERM keeps its default: the pool ends its workers with it when one broke.
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    die_with_parent(parent)
    warm_up()


def _pid() -> int:
    return os.getpid()


def run_chunk(tasks: Sequence[TrialTask]) -> list[dict[str, Any]]:
    """The rows of a batch of trials, in order (one pool task)."""
    return [run_trial(t) for t in tasks]


def chunks(tasks: Sequence[TrialTask], workers: int) -> list[list[TrialTask]]:
    """Batches of about a quarter of each worker's remaining share, at most MAX_CHUNK trials."""
    out, i = [], 0
    while i < len(tasks):
        size = max(1, min(MAX_CHUNK, -(-(len(tasks) - i) // (4 * max(workers, 1)))))
        out.append(list(tasks[i:i + size]))
        i += size
    return out


@contextlib.contextmanager
def _single_threaded_blas_for_children() -> Iterator[None]:
    added = [k for k in _ONE_BLAS_THREAD if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


_POOLS: dict[int, cf.ProcessPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


T = TypeVar("T")


class _Spawner:
    """Runs calls on one daemon thread that lives as long as the process: the workers'
    parent-death signal comes when the thread that started them ends (see the module
    docstring), so a pool started from a campaign's own thread would die with it."""

    def __init__(self) -> None:
        self._calls: queue.Queue = queue.Queue()
        threading.Thread(target=self._serve, daemon=True, name="formsafe-pool-spawner").start()

    def _serve(self) -> None:
        while True:
            fn, future = self._calls.get()
            try:
                future.set_result(fn())
            except BaseException as exc:  # handed to the caller, whatever it is
                future.set_exception(exc)

    def call(self, fn: Callable[[], T]) -> T:
        future: cf.Future = cf.Future()
        self._calls.put((fn, future))
        return future.result()


_SPAWNER: list[_Spawner] = []  # started with the first pool (workers import this module too)


def local_pool(workers: int) -> cf.ProcessPoolExecutor:
    """The pool of `workers` warm worker processes, started (and warmed) on first use."""
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is not None and not getattr(pool, "_broken", False):
            return pool
        if not _SPAWNER:
            _SPAWNER.append(_Spawner())
        pool = _SPAWNER[0].call(lambda: _start_pool(workers))
        _POOLS[workers] = pool
        return pool


def _start_pool(workers: int) -> cf.ProcessPoolExecutor:
    # spawn: fresh interpreters (no forked CasADi/BLAS thread state), the same on every OS
    pool = cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_init_worker, initargs=(os.getpid(),))
    with _single_threaded_blas_for_children():  # one task per worker now: all of them start and warm
        # each submit starts one more process (none is idle yet), here, in the spawner's thread
        pids = [pool.submit(_pid) for _ in range(workers)]
        cf.wait(pids)
    return pool


def start_pool(workers: int) -> float:
    """Start and warm the pool of `workers` now (if it is not running); the seconds it took."""
    t0 = time.perf_counter()
    local_pool(workers)
    return time.perf_counter() - t0


def pool_pids(workers: int) -> list[int]:
    """Process ids of the warm pool of `workers` (starting it if needed)."""
    return sorted(local_pool(workers)._processes)  # ProcessPoolExecutor's own table of its workers


def forget_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Drop a pool that failed (a worker died), so that the next campaign starts a new one."""
    with _POOLS_LOCK:
        for k, p in list(_POOLS.items()):
            if p is pool:
                del _POOLS[k]
    pool.shutdown(wait=False, cancel_futures=True)


def close_pools() -> None:
    """End every warm pool of this process."""
    with _POOLS_LOCK:
        pools = list(_POOLS.values())
        _POOLS.clear()
    for p in pools:
        p.shutdown(wait=True, cancel_futures=True)


# Pools end at exit while the modules they need are still loaded (left to garbage collection
# at interpreter teardown, their finaliser meets half-unloaded modules and prints errors).
atexit.register(close_pools)


def warm_dask(client: Any) -> None:
    """Register `WarmWorkers` with a Dask client (its workers warm up before their first trial)."""
    from .dask_warm import WarmWorkers

    client.register_plugin(WarmWorkers(), name=WarmWorkers.name)
