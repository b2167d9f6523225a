"""Compile every Numba kernel formsafe runs into Numba's on-disk cache, once, in one process.

    .venv/bin/python -m analysis.kernels

The kernels are compiled at first use and cached beside their sources (``cache=True``), keyed
on the source file: a fresh clone compiles them all again (about 50 s of CPU on the 2-core
machine).  `make test` runs this first, so that its pytest workers load the kernels from the
cache instead of each compiling the same ones at once (three workers on two cores paid that
three times); the simulator's and certification's kernels compile in two processes at once; `make demo` and `make bench` run it too, so that no figure they print includes
a compilation.  With a warm cache it only loads them (about 2 s).

What runs: the campaign workers' warm-up (the control step of every law, both estimators, the
QP filter, the metrics), a lag-vehicle simulation and the vehicle model's exact response
(identification), a team large enough for the sparse paths (neighbour lists, the Chebyshev
flow), and one static decrease verification (the interval kernels of certification).
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np


def _large_team() -> None:
    """81 robots on a 4 m grid at their goals around a standing human: the neighbour-list,
    Chebyshev-flow and decentralised exact QP paths (the small teams take the dense ones)."""
    import numpy as np

    from .scenario import load_scenario
    from .simulate import simulate

    side, spacing = 9, 4.0  # 81 robots: above the all-pairs size of the estimator's graph (64)
    cells = np.stack(np.divmod(np.arange(side * side), side), axis=1)[:, ::-1]
    grid = (cells - 0.5 * (side - 1) + 0.5) * spacing  # the human stands between robots
    base = load_scenario("paper-sim-consistent", {
        "robots.initial": grid.tolist(), "robots.offsets": grid.tolist(), "robots.max_speed": 2.0,
        "workspace.R0": 1.5 * side * spacing + 10.0, "workspace.x0": [0.0, 0.0], "barrier.d_s": 2.1,
        "barrier.R_z": 3.0, "barrier.R_s": 6.0, "barrier.d_s_robust": 2.2, "barrier.d_s_human": 1.2,
        "noise.sigma_x2": 0.01, "noise.sigma_y2": 0.01, "human.start": [0.0, 0.0], "human.waypoints": [],
        "qp.mode": "decentralized", "qp.backend": "exact"})
    short = base.with_overrides({"duration": 3 * base.get("dt")})  # the third step reuses the Verlet lists
    for law in ("robust", "robust+qp"):
        simulate(short, law=law)


def simulator_kernels() -> None:
    """The simulator's and the flight loop's kernels (the campaign workers' warm-up, a lag
    vehicle, a large team) and the identification model's exact response."""
    from .campaign.workers import warm_up
    from .scenario import load_scenario
    from .simulate import simulate
    from estimation.vehicle import axis_response

    warm_up()
    px4 = load_scenario("paper-sim-px4")
    simulate(px4.with_overrides({"duration": 2 * px4.get("dt")}), law="robust")
    _large_team()
    axis_response([0.0, 1.0], [1.0, 0.0], 1.0, 0.1, 0.2, 1.0, 0.5, [0.0, 2.0])  # identification's model


def certification_kernels() -> None:
    """Certification's kernels: the interval evaluator of a static decrease verification, the
    critical-point search's Krawczyk operator (one box compiles its one signature) and its
    Newton (Levenberg–Marquardt) step."""
    from .certify.krawczyk import krawczyk_bounds
    from .certify.lm import lm_step
    from .certify.verify import Resolution, Setting, verify_decrease
    from .scenario import load_scenario

    p = load_scenario("paper-sim").nominal_params()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        setting = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0))
        verify_decrease(setting, Resolution(cell=1 / 4))
    one, col = np.zeros((1, 2)), np.zeros((2, 1))
    krawczyk_bounds(one, one, one, col, col, np.zeros((4, 1)), np.zeros((4, 1)), np.eye(2).reshape(4, 1))
    lm_step(lambda p: (np.ones((1, 2)), np.ones((1, 4))), np.zeros((1, 2)), np.ones((1, 2)), np.ones((1, 4)),
            np.ones(1), np.ones(1), np.zeros(2), 1.0, np.ones((1, 2)), np.ones(1))


def compile_all(parallel: bool = True) -> None:
    """Load (or compile) every kernel of the simulator, the flight loop and certification.
    ``parallel``: certification's kernels in a second process meanwhile (on two free cores a
    fresh clone's ≈ 60 s of compilation then takes the simulator's ≈ 50 s).  Were a kernel in
    both sets, both would write the same cache file: Numba writes each through a temporary
    file and a rename, so the last (identical) copy wins."""
    if not parallel or (os.cpu_count() or 1) < 2:
        simulator_kernels()
        certification_kernels()
        return
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        certification = pool.submit(certification_kernels)
        simulator_kernels()
        certification.result()


def main() -> int:
    t0 = time.perf_counter()
    compile_all()
    print(f"formsafe kernels ready ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
