"""Campaign throughput: trials per second on paper-sim-consistent (robust law, the paper's
estimators) with 1 and 2 warm local workers and on a warm 2-worker Dask LocalCluster, for
20 trials × 20 s and 200 trials × 110 s (issue 13's target: ≥ 1.8× from 1 to 2 local workers
on the short campaign).  Prints figures; it does not gate.

    .venv/bin/python benchmarks/bench_campaign.py [--quick] [--law robust]

Workers pay their start-up once (`analysis.campaign.workers`): a pool is started and warmed
(imports, compiled kernels) on first use and kept for later campaigns of the process, a Dask
worker plugin does the same on a cluster.  So the start-up is measured on its own (starting
and warming a pool of k workers) and the campaigns run on warm workers, as every campaign
after the first in a process, or on a running cluster, does.  The machine's other load
counts too: on a shared 2-core machine the ratio says as much about the neighbours as about
formsafe (the load is printed before and after).  "Σ trial walls" is the sum of the trials'
own wall times: when two workers take twice as long per trial as one, the second core was
busy with something else, not waiting for formsafe.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.campaign import plan_campaign, run  # noqa: E402
from analysis.campaign.workers import close_pools, start_pool, warm_dask  # noqa: E402
from analysis.scenario import load_scenario  # noqa: E402

TARGET = 1.8


def _campaign(trials: int, duration: float, law: str, seed: int):
    return plan_campaign(load_scenario("paper-sim-consistent", {"duration": duration}), trials, [law], seed=seed)


BUSY: dict[float, float] = {}  # campaign wall time -> the sum of its trials' wall times


def _timed(spec, **where) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = run(spec, Path(tmp) / "c", summary=False, **where)
        elapsed = time.perf_counter() - t0
    assert result.complete and result.failed == 0, "benchmark trials failed"
    BUSY[elapsed] = sum(r["wall_time_s"] for r in result.rows)
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="only the 20 trials × 20 s campaign")
    ap.add_argument("--law", default="robust", help="law (default robust)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of the short campaign per setting (best counts)")
    args = ap.parse_args()
    sizes = [(20, 20.0)] + ([] if args.quick else [(200, 110.0)])
    print(f"paper-sim-consistent, law {args.law}; {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    close_pools()
    startup = {k: start_pool(k) for k in (1, 2)}
    print("start-up of a warm pool (spawn, imports, kernels from cache, warm-up runs): "
          + ", ".join(f"{k} worker{'s' if k > 1 else ''} {s:.2f} s" for k, s in startup.items()))
    times: dict[tuple, dict[str, float]] = {}
    for trials, duration in sizes:  # the local pools first, with no cluster running beside them
        spec = _campaign(trials, duration, args.law, seed=1)
        reps = args.repeat if trials <= 20 else 1
        runs = {1: [], 2: []}
        for _ in range(reps):  # alternating, so that a busy spell of the machine hits both
            for k in (1, 2):
                runs[k].append(_timed(spec, workers=k))
        best = {k: min(v) for k, v in runs.items()}
        times[(trials, duration)] = {f"local pool, {k} worker{'s' if k > 1 else ''}": t for k, t in best.items()}
        times[(trials, duration)]["load"] = os.getloadavg()[0]
    close_pools()
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        t0 = time.perf_counter()
        warm_dask(client)
        print(f"Dask LocalCluster, 2 workers: plugin warm-up {time.perf_counter() - t0:.2f} s")
        for trials, duration in sizes:
            spec = _campaign(trials, duration, args.law, seed=1)
            times[(trials, duration)]["Dask LocalCluster, 2 workers"] = _timed(spec, client=client)
    spec = _campaign(20, 20.0, args.law, seed=1)
    times[(20, 20.0)]["in process (workers=0)"] = min(_timed(spec, workers=0) for _ in range(args.repeat))
    for (trials, duration), rows in times.items():
        load = rows.pop("load")
        print(f"\n{trials} trials × {duration:g} s simulated (load {load:.2f} after the local pools)")
        print(f"{'where':<30} {'wall s':>8} {'trials/s':>9} {'Σ trial walls s':>16}")
        for name, wall in rows.items():
            print(f"{name:<30} {wall:8.2f} {trials / wall:9.3f} {BUSY[wall]:16.2f}")
        one, two = rows["local pool, 1 worker"], rows["local pool, 2 workers"]
        print(f"speed-up 1 -> 2 local workers: {one / two:.2f}x; Dask 2 workers vs 1 local worker: "
              f"{one / rows['Dask LocalCluster, 2 workers']:.2f}x")
    short = times[(20, 20.0)]
    r = short["local pool, 1 worker"] / short["local pool, 2 workers"]
    print(f"\n{'PASS' if r >= TARGET else 'MISS'}: 20 trials × 20 s, 2 warm local workers vs 1: {r:.2f}x "
          f"(target ≥ {TARGET}x; best of {args.repeat}; load now {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
