"""A whole control step of `ControlStack` for N = 4 … 4096 robots at constant density
(prints; does not gate).

    .venv/bin/python benchmarks/bench_stack.py [--sizes 4 16 64 256 1024 4096] [--steps 12]

The step: `measure` (Kalman update (26) and the active–passive update (17)–(23)), `command`
(the robust law (27), the decentralised exact QP filter, saturation at robots.max_speed) and
`advance` (the Kalman prediction over dt): what the simulator and the flight runtime run
every sample period.  The team sits on a jittered square grid 4 m apart (about 8 neighbours
within R_s = 6 m), at its goals around a human at the centre of a grid cell; the robots
within R_s of the human sample it (active), the others are passive.  Measurements are drawn
beforehand; the positions follow the filtered commands, so pair rows and barriers change a
little every step.  One ControlStack is built through its public constructor from the preset
paper-sim-consistent with the team, radii and noise overridden.

Times are the best of the timed steps (the machine is shared: the best is the least
disturbed one), after warm-up steps; the per-component split times each component's own call
on the step's inputs.  It ends with PASS/MISS against issue 13's targets: the whole step at
N = 4096 ≤ 10 ms and a log-log slope ≤ 1.1 from 256 to 4096.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.scenario import load_scenario  # noqa: E402
from analysis.stack import ControlStack  # noqa: E402
from estimation import human_measurements, own_measurements  # noqa: E402
from safety.laws import saturate  # noqa: E402

SPACING, R_S, DT = 4.0, 6.0, 0.05
TARGET_MS, TARGET_SLOPE = 10.0, 1.1


def team_scenario(N: int):
    """paper-sim-consistent with N robots on a jittered grid at their goals around a static human."""
    side = math.ceil(math.sqrt(N))
    idx = np.arange(N)
    grid = (np.stack([idx % side, idx // side], axis=1) - 0.5 * (side - 1) + 0.5 * (side % 2)) * SPACING
    rng = np.random.default_rng(N)
    x0 = grid + rng.uniform(-0.15, 0.15, grid.shape)
    overrides = {
        "robots.initial": x0.tolist(), "robots.offsets": grid.tolist(), "robots.max_speed": 2.0,
        "workspace.R0": float(1.5 * side * SPACING + 10.0), "workspace.x0": [0.0, 0.0],
        "barrier.d_s": 2.1, "barrier.R_z": 3.0, "barrier.R_s": R_S, "barrier.d_s_robust": 2.2,
        "barrier.d_s_human": 1.2,
        "noise.sigma_x2": 0.01, "noise.sigma_y2": 0.01, "noise.delta_p": 0.3, "noise.delta_v": 0.1,
        "human.start": [0.0, 0.0], "human.waypoints": [], "dt": DT,
        "law": "robust+qp", "qp.mode": "decentralized", "qp.backend": "exact",
    }
    return load_scenario("paper-sim-consistent", overrides), x0


def run_size(N: int, steps: int, warm: int = 3) -> dict:
    scenario, x = team_scenario(N)
    stack = ControlStack(scenario)
    rng = np.random.default_rng(0)
    xh, vh = np.zeros(2), np.zeros(2)
    sigma = scenario.sigma_eps

    def samples(x):
        z = own_measurements(rng, x, sigma)
        zp, zv = human_measurements(rng, xh, vh, x, 0.3, 0.1, R_S)
        return z, zp, zv

    stack.reset(*samples(x))
    whole, parts = [], {k: [] for k in ("kalman", "active-passive", "law", "qp", "saturation")}
    for step in range(warm + steps):
        z, zp, zv = samples(x)
        t0 = time.perf_counter()
        stack.measure(z, zp, zv, DT)
        out = stack.command()
        stack.advance(out.u_cmd, DT)
        t1 = time.perf_counter()
        if step >= warm:
            whole.append(t1 - t0)
            _split(stack, z, zp, zv, parts)
        x = x + out.u_cmd * DT
    return {"N": N, "step": min(whole), "parts": {k: min(v) for k, v in parts.items()}}


def _split(stack: ControlStack, z, zp, zv, parts: dict) -> None:
    """Each component's own call on this step's inputs (state copies, so the run is unchanged)."""
    import copy

    own, human = copy.deepcopy(stack.own), copy.deepcopy(stack.human)
    t = time.perf_counter()
    own.update(z)
    own.predict(np.zeros_like(z), DT)
    parts["kalman"].append(time.perf_counter() - t)
    t = time.perf_counter()
    human.update(zp, zv, own.mean, DT)
    parts["active-passive"].append(time.perf_counter() - t)
    x_hat, xh, vh = stack.estimates()
    t = time.perf_counter()
    law = stack.controller.step(x_hat, xh, vh)
    parts["law"].append(time.perf_counter() - t)
    qp = copy.deepcopy(stack.qp_filter)
    t = time.perf_counter()
    u, _ = qp(x_hat, xh, vh, law.u)
    parts["qp"].append(time.perf_counter() - t)
    t = time.perf_counter()
    saturate(u, stack.max_speed)
    parts["saturation"].append(time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64, 256, 1024, 4096])
    ap.add_argument("--steps", type=int, default=12, help="timed steps per size (best counts)")
    args = ap.parse_args()
    print(f"ControlStack step (measure + command + advance), robust+qp decentralized exact; "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    names = ("kalman", "active-passive", "law", "qp", "saturation")
    print(f"{'N':>5} {'step ms':>9} {'µs/robot':>9}   " + "  ".join(f"{n:>14}" for n in names))
    rows = []
    for N in args.sizes:
        r = run_size(N, args.steps)
        rows.append(r)
        total = sum(r["parts"].values())
        split = "  ".join(f"{r['parts'][n] * 1e3:7.3f} ({100 * r['parts'][n] / total:3.0f}%)" for n in names)
        print(f"{N:>5} {r['step'] * 1e3:9.3f} {r['step'] * 1e6 / N:9.2f}   {split}", flush=True)
    by_n = {r["N"]: r["step"] for r in rows}
    print(f"load now {os.getloadavg()[0]:.2f}")
    if 4096 in by_n:
        ok = by_n[4096] * 1e3 <= TARGET_MS
        print(f"{'PASS' if ok else 'MISS'}: whole step at N = 4096: {by_n[4096] * 1e3:.2f} ms (target ≤ {TARGET_MS:g} ms)")
    if 256 in by_n and 4096 in by_n:
        slope = math.log(by_n[4096] / by_n[256]) / math.log(4096 / 256)
        print(f"{'PASS' if slope <= TARGET_SLOPE else 'MISS'}: log-log slope 256 -> 4096: {slope:.2f} "
              f"(target ≤ {TARGET_SLOPE})")


if __name__ == "__main__":
    main()
