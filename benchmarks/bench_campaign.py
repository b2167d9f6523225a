"""Campaign throughput on paper-sim-consistent (robust law, the paper's estimators): trials per
second, × real time per core, and the speed-up from 1 to 2 warm local workers on 100 trials × 60 s
(issue 23's targets: ≥ 1000× real time per core, ≥ 1.8× on 2 workers).  Prints figures; it does
not gate.

    .venv/bin/python benchmarks/bench_campaign.py [--trials 100] [--duration 60] [--repeat 2] [--dask]

Workers pay their start-up once (`analysis.campaign.workers`): a pool is started and warmed
(imports, compiled kernels) on first use and kept for later campaigns of the process, so the
start-up is printed on its own and the campaigns run on warm workers.  Figures:

* trials/s: trials over the campaign's wall time (best of --repeat, alternating 1 and 2 workers
  so that a busy spell of the machine hits both);
* × real time per core: simulated seconds over (wall seconds × workers), the campaign as a whole,
  and over the trials' own CPU seconds (what a trial costs its core, `cpu_time_s` of each row);
* a bare `simulate` of the same scenario in this process (CPU), for what a trial costs beside it;
* the parent's CPU seconds during the campaign (collection, Parquet batches): the serial part.

On a shared 2-core machine the ratio says as much about the neighbours as about formsafe: the
load is printed before and after.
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
from analysis.simulate import simulate  # noqa: E402

RATIO_TARGET, PER_CORE_TARGET = 1.8, 1000.0


def _timed(spec, **where) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cpu0, t0 = time.process_time(), time.perf_counter()
        result = run(spec, Path(tmp) / "c", summary=False, **where)
        wall, parent = time.perf_counter() - t0, time.process_time() - cpu0
    assert result.complete and result.failed == 0, "benchmark trials failed"
    return {"wall": wall, "parent_cpu": parent, "trial_cpu": sum(r["cpu_time_s"] for r in result.rows),
            "trial_wall": sum(r["wall_time_s"] for r in result.rows),
            "simulated": sum(r["simulated_time_s"] for r in result.rows)}


def _bare_simulate(scenario, law: str, repeat: int = 3) -> float:
    """CPU seconds of one `simulate` of the scenario in this process (best of `repeat`, warm)."""
    simulate(scenario, law=law, seed=1)
    best = float("inf")
    for seed in range(2, 2 + repeat):
        t0 = time.process_time()
        simulate(scenario, law=law, seed=seed)
        best = min(best, time.process_time() - t0)
    return best


def _line(name: str, k: int, trials: int, m: dict[str, float]) -> str:
    return (f"{name:<28} {m['wall']:8.2f} {trials / m['wall']:9.2f} {m['simulated'] / (m['wall'] * k):12.0f} "
            f"{m['simulated'] / m['trial_cpu']:12.0f} {m['trial_cpu'] / trials * 1e3:10.1f} {m['parent_cpu']:10.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=100, help="trials of the campaign (default 100)")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per trial (default 60)")
    ap.add_argument("--law", default="robust", help="law (default robust)")
    ap.add_argument("--repeat", type=int, default=2, help="timed campaigns per setting (best counts)")
    ap.add_argument("--dask", action="store_true", help="also on a warm 2-worker Dask LocalCluster")
    args = ap.parse_args()
    scenario = load_scenario("paper-sim-consistent", {"duration": args.duration})
    spec = plan_campaign(scenario, args.trials, [args.law], seed=1)
    print(f"paper-sim-consistent, law {args.law}, {args.trials} trials × {args.duration:g} s; "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    bare = _bare_simulate(scenario, args.law)
    print(f"bare simulate in this process: {bare * 1e3:.1f} ms CPU per trial = {args.duration / bare:.0f}× real time")
    close_pools()
    startup = {k: start_pool(k) for k in (1, 2)}
    print("start-up of a warm pool (spawn, imports, kernels from cache, warm-up runs): "
          + ", ".join(f"{k} worker{'s' if k > 1 else ''} {s:.2f} s" for k, s in startup.items()))
    runs: dict[int, list[dict[str, float]]] = {1: [], 2: []}
    for _ in range(args.repeat):
        for k in (1, 2):
            runs[k].append(_timed(spec, workers=k))
    best = {k: min(v, key=lambda m: m["wall"]) for k, v in runs.items()}
    rows = [(f"local pool, {k} worker{'s' if k > 1 else ''}", k, best[k]) for k in (1, 2)]
    close_pools()
    if args.dask:
        from distributed import Client, LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                Client(cluster) as client:
            warm_dask(client)
            _timed(plan_campaign(scenario, 4, [args.law], seed=99), client=client)  # every worker warm
            rows.append(("Dask LocalCluster, 2 workers", 2, _timed(spec, client=client)))
    print(f"\n{'where':<28} {'wall s':>8} {'trials/s':>9} {'×rt/core':>12} {'×rt/trialCPU':>12} "
          f"{'ms CPU/trial':>10} {'parent CPU s':>10}")
    for name, k, m in rows:
        print(_line(name, k, args.trials, m))
    ratio = best[1]["wall"] / best[2]["wall"]
    per_core = best[2]["simulated"] / (best[2]["wall"] * 2)
    print(f"\nload now {os.getloadavg()[0]:.2f}; best of {args.repeat}")
    print(f"{'PASS' if ratio >= RATIO_TARGET else 'MISS'}: 1 -> 2 warm local workers {ratio:.2f}× "
          f"(target ≥ {RATIO_TARGET}×)")
    print(f"{'PASS' if per_core >= PER_CORE_TARGET else 'MISS'}: {per_core:.0f}× real time per core on 2 workers "
          f"(target ≥ {PER_CORE_TARGET:.0f}×; one trial's CPU {best[2]['trial_cpu'] / args.trials * 1e3:.1f} ms "
          f"against a bare simulate's {bare * 1e3:.1f} ms)")


if __name__ == "__main__":
    main()
