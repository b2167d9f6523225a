"""Core benchmark (prints, does not gate): µs per evaluation of V_i and ∇V_i for all robots
(domain checks and neighbour search included) for N = 4 … 4096 at constant density, beside
the floor measured in the same run on the same positions (a k-d tree's pairs within R_s and
their distances in NumPy), and the wall time of the paper scenario.

Targets (issue 13): value and gradient at N = 1024 ≤ 15× the floor and ≤ 1 µs/robot; the
paper scenario with the paper's estimators (Kalman filter, active–passive estimator, robust
law) ≥ 200× real time.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
from scipy.spatial import cKDTree

from analysis.scenario import load_scenario
from analysis.simulate import simulate
from safety import BarrierParams, value_and_gradient


def team(N: int, spacing: float = 4.0):
    """N robots on a jittered square grid (constant density: one robot per spacing²)."""
    side = math.ceil(math.sqrt(N))
    idx = np.arange(N)
    grid = np.stack([idx % side, idx // side], axis=1) * spacing
    centre = grid.mean(axis=0)
    rng = np.random.default_rng(0)
    x = grid - centre + rng.uniform(-0.3, 0.3, (N, 2))
    human = np.zeros(2)  # the centre of a grid cell for even sides: 2.8 m from the nearest robots
    offsets = x - human + rng.uniform(-0.2, 0.2, (N, 2))
    R = 2.0 * side * spacing
    return x, human, offsets, BarrierParams(R=R, x0=(0.0, 0.0), d_s=1.0, R_z=2.0, R_s=6.0, delta=3.0)


def best_us(fn, repeats: int, batches: int = 7) -> float:
    fn()  # compiles, or loads the compiled kernels from cache
    best = math.inf
    for _ in range(batches):
        t = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t) / repeats)
    return best * 1e6


def floor(x: np.ndarray, R_s: float) -> np.ndarray:
    """The floor: every pair within R_s from a k-d tree, and their distances."""
    pairs = cKDTree(x).query_pairs(R_s, output_type="ndarray")
    d = x[pairs[:, 0]] - x[pairs[:, 1]]
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def main() -> None:
    print(f"value and gradient for all robots (best of 7 batches), constant density; load {os.getloadavg()[0]:.2f}")
    print(f"{'N':>6} {'µs/step':>10} {'µs/robot':>10} {'floor µs':>10} {'× floor':>8}")
    at_1024 = None
    for N in (4, 16, 64, 256, 1024, 4096):
        x, human, offsets, p = team(N)
        reps = max(5, 2000 // N)
        us = best_us(lambda: value_and_gradient(x, human, offsets, p), reps)
        fl = best_us(lambda: floor(x, p.R_s), reps)
        print(f"{N:>6} {us:>10.1f} {us / N:>10.3f} {fl:>10.1f} {us / fl:>8.2f}")
        if N == 1024:
            at_1024 = (us, fl)
    simulate(load_scenario("paper-sim", {"duration": 1.0}), law="robust")  # compiles and caches the kernels
    factors = {}
    for name in ("paper-sim", "paper-sim-consistent"):
        s = load_scenario(name)
        runs = [simulate(s, law="robust").metrics for _ in range(3)]
        m = max(runs, key=lambda m: m["real_time_factor"])
        factors[name] = m["real_time_factor"]
        print(f"{name}: {m['simulated_time_s']:.0f} s simulated in {m['wall_time_s']:.2f} s wall "
              f"= {m['real_time_factor']:.0f}× real time, best of 3 ({m['steps']} steps, completed={m['completed']})")
    us, fl = at_1024
    print(f"load now {os.getloadavg()[0]:.2f}")
    print(f"{'PASS' if us <= 15 * fl else 'MISS'}: value and gradient at N = 1024: {us / fl:.2f}× the k-d tree floor "
          f"(target ≤ 15×)")
    print(f"{'PASS' if us / 1024 <= 1.0 else 'MISS'}: value and gradient at N = 1024: {us / 1024:.3f} µs/robot "
          f"(target ≤ 1 µs/robot)")
    rtf = factors["paper-sim"]
    print(f"{'PASS' if rtf >= 200 else 'MISS'}: paper scenario with the paper's estimators: {rtf:.0f}× real time "
          f"(target ≥ 200×)")


if __name__ == "__main__":
    main()
