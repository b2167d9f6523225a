"""Time per update of the estimators for N = 4 … 4096 robots (prints µs; does not gate).

Robots sit on a square grid 3 m apart (each has up to 12 neighbours within R_s = 6 m, pairs
exactly at R_s included); the human is at the grid's centre, so only nearby robots are active.
"active-passive" is the default integrator for N (``ActivePassiveEstimator.method_for``:
the compiled exact flow up to 8 robots, the compiled Chebyshev flow above; "sweeps" counts
the Chebyshev terms); "numpy" is the NumPy implementation on the same inputs (compiled=False:
exact, Radau to 64 robots, explicit Euler above), the previous code.  Times are the best of
7 batches (the machine is shared; the best batch is the least disturbed one).
Targets (issue 13): the active-passive update ≤ 20 µs at N = 4 and ≤ 4 ms (≤ 1 µs/robot) at N = 4096.
Run: .venv/bin/python benchmarks/bench_estimation.py
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from estimation import (ActivePassiveEstimator, KalmanConfig, KalmanFilter, LowPassEstimator, SetMembershipConfig,
                        SetMembershipEstimator, human_measurements, rho1_filter)


def per_call(fn, repeat: int, batches: int = 7) -> float:
    fn()
    best = math.inf
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best * 1e6


def main() -> None:
    rng = np.random.default_rng(0)
    dt = 0.05
    print(f"load {os.getloadavg()[0]:.2f}")
    print(f"{'N':>5} {'kalman':>10} {'kalman-q':>10} {'rho1(t)':>10} {'active-passive':>15} {'method':>9} "
          f"{'sweeps':>6} {'numpy':>9} {'speed-up':>8} {'lowpass':>9}  [µs per update]")
    ap_us = {}
    for n in (4, 8, 16, 64, 128, 256, 1024, 4096):
        side = math.ceil(math.sqrt(n))
        grid = np.array([(3.0 * (i % side), 3.0 * (i // side)) for i in range(n)])
        xh = grid.mean(axis=0)
        z = grid + rng.normal(0, 0.3, grid.shape)
        u = rng.uniform(-1, 1, grid.shape)
        row = [n]
        for variant in ("paper", "process_noise"):
            kf = KalmanFilter(n, KalmanConfig(variant=variant), dt=dt)
            kf.reset(z)
            row.append(per_call(lambda: (kf.predict(u, dt), kf.update(z)), 200))
        row.append(per_call(lambda: rho1_filter(kf.cov, 0.9973), 20))
        pos, vel = human_measurements(rng, xh, np.zeros(2), grid, 0.5, 0.1, 6.0)
        reps = 20 if n <= 256 else 3
        for compiled in (True, False):
            ap = ActivePassiveEstimator(n, compiled=compiled)
            ap.reset(pos, vel, grid)
            row.append(per_call(lambda: ap.update(pos, vel, grid, dt), reps if compiled or n <= 1024 else 1,
                                7 if compiled or n <= 1024 else 2))
            if compiled:
                row += [ap.method, ap.substeps]
                ap_us[n] = row[-3]
        lp = LowPassEstimator(n)
        lp.reset(pos, vel, grid)
        row.append(per_call(lambda: lp.update(pos, vel, grid, dt), 200))
        print(f"{row[0]:>5} {row[1]:>10.1f} {row[2]:>10.1f} {row[3]:>10.1f} {row[4]:>15.1f} {row[5]:>9} {row[6]:>6} "
              f"{row[7]:>9.1f} {row[7] / row[4]:>7.1f}x {row[8]:>9.1f}", flush=True)
    print(f"load now {os.getloadavg()[0]:.2f}")
    set_membership(rng, dt)
    print(f"{'PASS' if ap_us[4] <= 20 else 'MISS'}: active-passive update at N = 4: {ap_us[4]:.1f} µs (target ≤ 20 µs)")
    big = ap_us[4096]
    print(f"{'PASS' if big <= 4000 else 'MISS'}: active-passive update at N = 4096: {big / 1e3:.2f} ms = "
          f"{big / 4096:.2f} µs/robot (target ≤ 4 ms, ≤ 1 µs/robot)")


def set_membership(rng: np.random.Generator, dt: float) -> None:
    """µs per update of the set-membership estimator: a walking human sampled by every robot
    (fresh draws each update, so the polygons keep their working size), and with nobody
    sensing (each prediction adds vertices until the 64-vertex reduction acts)."""
    for n in (4, 64, 1024):
        robots = rng.uniform(-3, 3, (n, 2))
        est = SetMembershipEstimator(n, SetMembershipConfig(0.3, 0.1, 10.0))
        state = {"x": np.zeros(2)}

        def seen():  # the robots walk with the human, every one within R_s
            state["x"] = state["x"] + np.array([0.4, 0.3]) * dt
            pos, vel = human_measurements(rng, state["x"], np.array([0.4, 0.3]), robots + state["x"], 0.3, 0.1, 12.0)
            est.update(pos, vel, robots, dt)

        pos, vel = human_measurements(rng, state["x"], np.array([0.4, 0.3]), robots, 0.3, 0.1, 12.0)
        est.reset(pos, vel, robots)
        us_seen = per_call(seen, 50)
        size = len(est.polygons[0])
        nan = np.full((n, 2), np.nan)
        us_unseen = per_call(lambda: est.update(nan, nan, robots, dt), 50)
        print(f"set-membership N = {n:>5}: {us_seen:8.1f} µs per update with samples ({size} vertices), "
              f"{us_unseen:8.1f} µs without ({len(est.polygons[0])} vertices)", flush=True)


if __name__ == "__main__":
    main()
