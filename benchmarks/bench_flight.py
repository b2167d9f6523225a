"""Flight runtime benchmark: loop rate achieved, telemetry-to-setpoint latency and CPU of
the runtime process for 4 and 16 vehicles at 20 Hz, through real MAVSDK connections to
simulated PX4 vehicles running in a separate process (so their CPU is not counted).

    .venv/bin/python benchmarks/bench_flight.py [--vehicles 4 16] [--rate 20] [--duration 20]

Latency is measured per vehicle and step from the arrival (MAVSDK callback) of the
position sample the step used to the return of its ``set_velocity_ned`` call; it
includes the sample's age when the step started (telemetry streams at 2×rate).
It prints figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from analysis.scenario import load_scenario  # noqa: E402
from flight.frames import GeodeticOrigin, homes_for_positions  # noqa: E402
from flight.leader import parse_leader  # noqa: E402
from flight.runtime import fly, options_from_scenario  # noqa: E402

ORIGIN = GeodeticOrigin(42.2936, -83.7101, 270.0)


def ring_scenario(n: int):
    """n robots on a ring of radius r around a human walking east at 0.3 m/s, starting at
    their goals; the spacing 2πr/n and r keep 30 % above the robust law's d_s_robust
    (which covers the vehicle's tracking lag, Assumption 3′)."""
    base = load_scenario(ROOT / "tests" / "flight" / "formation4.toml")
    clearance = 1.3 * base.robust_params().d_s
    r = max(clearance, clearance * n / (2 * np.pi))
    ang = 2 * np.pi * np.arange(n) / n
    offsets = np.c_[r * np.cos(ang), r * np.sin(ang)]
    start = np.array([-6.0, 0.0])
    return base.with_overrides({"name": f"bench-ring{n}", "robots.initial": (start + offsets).round(3).tolist(),
                                "robots.offsets": offsets.round(3).tolist(), "human.start": start.tolist(),
                                "human.waypoints": [{"position": [6.0, 0.0], "speed": 0.3}],
                                "workspace.R0": 40.0})


def free_base(n: int, start: int = 25200) -> int:
    base = start
    while True:
        try:
            socks = []
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            base += n + 1
        finally:
            for s in socks:
                s.close()


def start_simulator(n: int, base: int, homes) -> subprocess.Popen:
    homes_arg = ";".join(f"{a:.9f},{b:.9f},{c:.3f}" for a, b, c in homes)
    code = ("import sys, argparse; from flight.cli import add_sim_vehicles_arguments, run_sim_vehicles; "
            "p = argparse.ArgumentParser(); add_sim_vehicles_arguments(p); "
            "sys.exit(run_sim_vehicles(p.parse_args(sys.argv[1:])))")
    return subprocess.Popen([sys.executable, "-c", code, str(n), "--base-port", str(base), "--homes", homes_arg],
                            cwd=ROOT, stdout=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(ROOT)})


def run(n: int, rate: float, duration: float) -> dict:
    s = ring_scenario(n)
    base = free_base(n)
    sim = start_simulator(n, base, homes_for_positions(ORIGIN, s.initial_positions))
    cpu: list[float] = []
    wall: list[float] = []

    def probe(t, z_own, z_hp, z_hv):
        cpu.append(time.process_time())
        wall.append(time.perf_counter())
        return z_own, z_hp, z_hv

    try:
        time.sleep(0.5)
        opts = options_from_scenario(s, origin=ORIGIN, rate=rate, duration=duration, altitude=2.0)
        res = fly(s, [f"udpin://127.0.0.1:{base + k}" for k in range(n)], parse_leader(None, s), options=opts,
                  measurement_hook=probe, echo=lambda _s: None)
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    a = res.arrays
    if "phase" not in a:
        raise SystemExit(f"bench_flight: the {n}-vehicle flight did not fly (exit {res.exit_code}): "
                         f"{res.outcome.get('message', res.outcome)}")
    form = a["phase"] == 0
    t = a["t"][form]
    periods = np.diff(t)
    lat = a["latency"][form]
    return {"n": n, "exit": res.exit_code, "steps": int(form.sum()),
            "rate_hz": (len(t) - 1) / (t[-1] - t[0]), "period_p99_ms": 1e3 * np.percentile(periods, 99),
            "period_max_ms": 1e3 * periods.max(),
            "latency_med_ms": 1e3 * np.nanmedian(lat), "latency_p95_ms": 1e3 * np.nanpercentile(lat, 95),
            "cpu_pct": 100.0 * (cpu[-1] - cpu[0]) / (wall[-1] - wall[0])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, nargs="+", default=[4, 16])
    p.add_argument("--rate", type=float, default=20.0)
    p.add_argument("--duration", type=float, default=20.0)
    args = p.parse_args()
    print(f"{'N':>3} {'exit':>4} {'steps':>5} {'rate Hz':>8} {'p99 period ms':>13} {'max ms':>7} "
          f"{'latency med ms':>14} {'p95 ms':>7} {'CPU % of 1 core':>15}")
    for n in args.vehicles:
        r = run(n, args.rate, args.duration)
        print(f"{r['n']:>3} {r['exit']:>4} {r['steps']:>5} {r['rate_hz']:>8.2f} {r['period_p99_ms']:>13.1f} "
              f"{r['period_max_ms']:>7.1f} {r['latency_med_ms']:>14.1f} {r['latency_p95_ms']:>7.1f} "
              f"{r['cpu_pct']:>15.1f}", flush=True)


if __name__ == "__main__":
    main()
