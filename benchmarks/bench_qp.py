"""Per-step time of the robust QP safety filter against a dense all-pairs baseline.

    .venv/bin/python benchmarks/bench_qp.py [--sizes 4 16 64 256] [--steps 40] [--no-cvxpy]

Robots sit on a jittered square grid of spacing 3.5 m (constant density), the human in the
middle; every step they drift and jitter a little and the law command pulls them together
(so pair rows are active).  For each N it times:

* QPFilter centralized / decentralized with the OSQP fast path, decentralized with the
  exact planar solver (backend "exact", that mode's default) and both with the cvxpy
  reference (CLARABEL), with the boundary, human (e_v = 0.3 m/s), neighbour-pair and speed
  rows;
* the baseline: the Robotarium simulator's single-integrator barrier certificate, i.e. the
  dense QP over *all* pairs, h = ‖x_i − x_j‖² − d², ḣ ≥ −γ h³, solved with cvxopt `qp`
  every step with that simulator's cvxopt options (reltol = feastol = 1e-2, maxiters 50),
  magnitude limit applied before the QP as it does; A and b are built with NumPy here
  (the Robotarium builds them in Python loops), so the baseline's figure is, if anything,
  flattering to it.

It measures and prints; it does not gate.  Times are wall-clock per filter call (assembly,
update, solve, checks), median over the timed steps after two warm-up steps.  It ends with
PASS/MISS against the issue's targets (the fastest formulation of each mode counts):
centralized ≥ 20× faster than the dense baseline at N = 64 (same run) and ≤ 8 ms at
N = 256 (issue 13; it was 10 ms), decentralized ≤ 1.5 ms at N = 256, and cost linear in N (log-log slope of the
time over the sizes ≥ 16 at most 1.25; quadratic would be 2).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from safety import BarrierParams, QPFilter  # noqa: E402

SPACING = 3.5
FORMULATIONS = (("centralized", "osqp"), ("decentralized", "osqp"), ("decentralized", "exact"))


def grid(N: int, rng: np.random.Generator) -> np.ndarray:
    """N grid points nearest the origin but the origin itself (where the human stands), jittered."""
    n = int(np.ceil(np.sqrt(N + 1))) + 1
    ij = np.array([(i, j) for i in range(-n, n + 1) for j in range(-n, n + 1) if (i, j) != (0, 0)], float)
    ij = ij[np.argsort(np.linalg.norm(ij, axis=1), kind="stable")][:N]
    return ij * SPACING + rng.uniform(-0.3, 0.3, (N, 2))


def params_for(x: np.ndarray) -> BarrierParams:
    R = float(np.max(np.linalg.norm(x, axis=1))) + 15.0
    return BarrierParams(R=R, x0=(0.0, 0.0), d_s=2.5, R_z=3.0, R_s=6.0, delta=3.0)


def trajectory(N: int, steps: int, seed: int = 0):
    """Positions and law commands for `steps` steps (the same for every formulation)."""
    rng = np.random.default_rng(seed)
    x = grid(N, rng)
    out = []
    for _ in range(steps):
        u_law = -0.4 * x + rng.normal(0.0, 0.5, (N, 2))
        out.append((x.copy(), u_law))
        x = x + 0.01 * np.array([1.0, 0.3]) + rng.normal(0.0, 0.005, (N, 2))
    return out


def time_filter(mode: str, backend: str, traj, human, vh, params) -> tuple[float, int, int]:
    f = QPFilter(params, mode=mode, backend=backend, gamma=1.0, e_v=0.3, speed_limit=2.0)
    times, fallbacks = [], 0
    for k, (x, u_law) in enumerate(traj):
        t0 = time.perf_counter()
        _, info = f.filter(x, human, vh, u_law)
        dt = time.perf_counter() - t0
        fallbacks += info.fallback
        if k >= 2:
            times.append(dt)
    return float(np.median(times)), fallbacks, f.solver.setups


def robotarium_dense_cvxopt(dxi: np.ndarray, x: np.ndarray, barrier_gain=100.0, safety_radius=2.5,
                            magnitude_limit=2.0) -> np.ndarray:
    """Single-integrator barrier certificate in the Robotarium's style, (N, 2) arrays."""
    from cvxopt import matrix, sparse
    from cvxopt.solvers import options, qp

    options.update(show_progress=False, reltol=1e-2, feastol=1e-2, maxiters=50)
    N = len(x)
    I, J = np.triu_indices(N, 1)
    err = x[I] - x[J]
    h = np.einsum("ij,ij->i", err, err) - safety_radius**2
    A = np.zeros((len(I), 2 * N))
    r = np.arange(len(I))
    A[r, 2 * I], A[r, 2 * I + 1] = -2 * err[:, 0], -2 * err[:, 1]
    A[r, 2 * J], A[r, 2 * J + 1] = 2 * err[:, 0], 2 * err[:, 1]
    b = barrier_gain * h**3
    norms = np.linalg.norm(dxi, axis=1)
    dxi = np.where((norms > magnitude_limit)[:, None], dxi * (magnitude_limit / np.maximum(norms, 1e-12))[:, None], dxi)
    H = sparse(matrix(2.0 * np.identity(2 * N)))
    f = -2.0 * dxi.ravel()
    res = qp(H, matrix(f), matrix(A), matrix(b))["x"]
    return np.asarray(res).reshape(N, 2)


def time_baseline(traj, steps: int) -> float:
    times = []
    for k, (x, u_law) in enumerate(traj[: steps + 1]):
        t0 = time.perf_counter()
        robotarium_dense_cvxopt(u_law, x)
        if k >= 1 or steps == 0:
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64, 256])
    ap.add_argument("--steps", type=int, default=40, help="timed steps per OSQP run (cvxpy: a quarter)")
    ap.add_argument("--no-cvxpy", action="store_true")
    ap.add_argument("--no-baseline", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for N in args.sizes:
        traj = trajectory(N, args.steps + 2)
        params = params_for(traj[0][0])
        human, vh = np.zeros(2), np.array([0.2, 0.0])
        res = {}
        for mode, backend in FORMULATIONS:
            res[(mode, backend)] = time_filter(mode, backend, traj, human, vh, params)
        if not args.no_cvxpy:
            for mode in ("centralized", "decentralized"):
                res[(mode, "cvxpy")] = time_filter(mode, "cvxpy", traj[: max(4, args.steps // 4)], human, vh, params)
        base = None
        if not args.no_baseline:
            base = time_baseline(traj, 1 if N >= 256 else 3)
        rows.append((N, res, base))
        cen = res[("centralized", "osqp")][0]
        print(f"N={N:4d}: centralized osqp {1e3 * cen:8.3f} ms, decentralized osqp "
              f"{1e3 * res[('decentralized', 'osqp')][0]:8.3f} ms, exact {1e3 * res[('decentralized', 'exact')][0]:8.3f} ms"
              + ("" if base is None else f", dense cvxopt {1e3 * base:9.2f} ms, ratio {base / cen:7.1f}x"),
              flush=True)
    print()
    hdr = "| N | formulation | mode | ms/step | µs/robot | fallbacks | setups | dense/this |"
    print(hdr)
    print("|" + "---|" * 8)
    for N, res, base in rows:
        for (mode, backend), (t, fb, setups) in res.items():
            ratio = "" if base is None else f"{base / t:.1f}x"
            print(f"| {N} | {backend} | {mode} | {1e3 * t:.3f} | {1e6 * t / N:.1f} | {fb} | {setups} | {ratio} |")
        if base is not None:
            print(f"| {N} | dense cvxopt (Robotarium style) | centralized, all pairs | {1e3 * base:.2f} | "
                  f"{1e6 * base / N:.1f} | | | 1.0x |")
    print()
    for line in verdicts(rows):
        print(line)
    return 0


def _best(res: dict, mode: str) -> tuple[float, str]:
    """Fastest fast-path formulation of a mode (the cvxpy reference does not count)."""
    return min((t, backend) for (m, backend), (t, _, _) in res.items() if m == mode and backend != "cvxpy")


def verdicts(rows) -> list[str]:
    """PASS/MISS lines against the issue's targets for the sizes that were run."""
    by_n = {N: (res, base) for N, res, base in rows}
    out = []

    def say(ok: bool, text: str) -> None:
        out.append(f"{'PASS' if ok else 'MISS'}: {text}")

    if 64 in by_n and by_n[64][1] is not None:
        (t, b), base = _best(by_n[64][0], "centralized"), by_n[64][1]
        say(base / t >= 20.0, f"centralized ({b}) vs dense cvxopt at N=64: {base / t:.1f}x (target >= 20x)")
    if 256 in by_n:
        t, b = _best(by_n[256][0], "centralized")
        say(t <= 8e-3, f"centralized ({b}) at N=256: {1e3 * t:.2f} ms/step (target <= 8 ms, issue 13)")
        t, b = _best(by_n[256][0], "decentralized")
        say(t <= 1.5e-3, f"decentralized ({b}) at N=256: {1e3 * t:.3f} ms/step (target <= 1.5 ms)")
    sizes = sorted(N for N in by_n if N >= 16)
    if len(sizes) >= 2:
        for mode in ("centralized", "decentralized"):
            ts = [_best(by_n[N][0], mode) for N in sizes]
            slope = float(np.polyfit(np.log(sizes), np.log([t for t, _ in ts]), 1)[0])
            say(slope <= 1.25, f"{mode} ({ts[-1][1]}) linear in N: log-log slope {slope:.2f} over N = "
                f"{', '.join(map(str, sizes))} (target <= 1.25)")
    return out


if __name__ == "__main__":
    raise SystemExit(main())
