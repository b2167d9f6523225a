"""CPU time to certify each preset at the default resolution, and one static single-robot
region at 1/64 m, against the targets of issues 11 and 20 (PASS/MISS; a benchmark measures, it
does not gate):

    every preset ≤ 10 s of CPU (certify as `formsafe certify PRESET` runs it by default: checks,
    bounds, decrease regions of Theorems 4 and 1 at every human position of the scope, worst
    cases, critical points, the measured simulation);
    the single-robot region (paper parameters, goal (0, 3), human at rest at the origin,
    Theorem 1's V̇ = −‖∇V_i‖²) at cell 1/64 m ≤ 2 s (the region alone, in this process);
    the same region as a whole command (`formsafe certify` of that lone robot at --resolution
    0.015625 with a budget that completes, writing certificate.json and report.html, in a
    child process: its CPU from getrusage) at the prototype's radius (8.736 m, the radius
    without the edge band) in ≤ 0.5 × the numpy prototype's 3.5 s (issue 20 item 10).

    .venv/bin/python benchmarks/bench_certify.py [SCENARIO ...]

CPU seconds are process time (this process, all threads), after one warm-up run that loads
Numba's cached kernels, so they do not depend on what else the machine runs.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")
PRESET_TARGET, REGION_TARGET = 10.0, 2.0
PROTOTYPE_RHO, PROTOTYPE_CPU = 8.736, 3.5  # issue 20: the numpy prototype's radius and CPU at 1/64 m
LONE_COMMAND = ["certify", "paper-sim", "--law", "nominal", "--set", "robots.initial=[[0,5]]", "--set",
                "robots.offsets=[[0,3]]", "--set", "human.waypoints=[]", "--resolution", "0.015625",
                "--max-boxes", "200000", "--no-simulation", "--no-progress", "--overwrite"]


def _cpu(fn):
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def region() -> tuple[float, object]:
    from analysis.certify.verify import Resolution, Setting, verify_decrease
    from analysis.scenario import load_scenario

    p = load_scenario("paper-sim").nominal_params()
    st = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0))
    return _cpu(lambda: verify_decrease(st, Resolution(cell=1 / 64)))


def whole_command() -> tuple[float, dict]:
    """The lone-robot 1/64 m certificate as one `formsafe certify` process: (CPU s, its at-rest region)."""
    import json
    import resource
    import subprocess
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, "-m", "analysis.cli", *LONE_COMMAND, "--out", str(Path(tmp) / "out")],
                       check=False, capture_output=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cert = json.loads((Path(tmp) / "out" / "certificate.json").read_text())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    [e] = [e for e in cert["decrease"] if e["theorem"] == "1 (human at rest)"]
    return cpu, e


def _region_complete():
    """The same region with a budget that completes (the default budget runs out at 1/64 m)."""
    from analysis.certify.verify import Resolution, Setting, verify_decrease
    from analysis.scenario import load_scenario

    p = load_scenario("paper-sim").nominal_params()
    st = Setting(params_V=p, params_law=p, offset=(0.0, 3.0), human=(0.0, 0.0))
    return verify_decrease(st, Resolution(cell=1 / 64, max_boxes=200_000))


def _mark(fast: bool, complete: bool) -> str:
    """PASS only for a complete result within the target: a budget that ran out is no result."""
    if not complete:
        return "INCOMPLETE (box budget ran out)"
    return "PASS" if fast else "MISS"


def main(names: list[str]) -> None:
    from analysis.certify.certify import certify, default_human_positions, where_certified
    from analysis.scenario import load_scenario, preset_names

    warnings.simplefilter("ignore", RuntimeWarning)
    region()  # warm-up: Numba's kernels from its cache, CasADi's Functions built
    for name in names or preset_names():
        sc = load_scenario(name)
        # the scope `formsafe certify PRESET` verifies: the start and every task location
        dt, cert = _cpu(lambda: certify(sc, bar=False))  # the default resolution and --max-boxes auto
        v = cert["verdict"]
        print(f"{name}: {dt:.1f} s CPU  {_mark(dt <= PRESET_TARGET, cert['complete'])} (target ≤ {PRESET_TARGET:g} s)  "
              f"{len(default_human_positions(sc))} human position(s)  "
              f"{'CERTIFIED' if v['certified'] else 'NOT CERTIFIABLE'}  (e_x = {cert['bounds']['e_x']:.3g}, "
              f"e_v = {cert['bounds']['e_v']:.3g})")
        for e in cert["decrease"]:
            if "error" in e:
                print(f"  Theorem {e['theorem']} robot {e['robot']}: error {e['error']}")
                continue
            print(f"  Theorem {e['theorem']} robot {e['robot']} human at {e['human']}: {where_certified(e)}, "
                  f"annuli {[[round(a, 2) for a in x] for x in e['annuli']]}, areas [m²] "
                  f"{ {k: round(a, 1) for k, a in e['areas'].items()} }, boxes {e['boxes_evaluated']}"
                  + (", BUDGET EXHAUSTED" if e["budget_exhausted"] else ""))
        mins = [c for c in cert.get("critical_points", []) if c["type"] == "minimum"]
        print(f"  critical points: {len(cert.get('critical_points', []))} certified ({len(mins)} spurious minima), "
              f"{len(cert.get('critical_candidates', []))} uncertified clusters")
    dt, res = _cpu(lambda: _region_complete())
    print(f"single-robot region at 1/64 m: {dt:.2f} s CPU  {_mark(dt <= REGION_TARGET, not res.budget_exhausted)} "
          f"(target ≤ {REGION_TARGET:g} s)  certified outside ρ = {res.rho_certified:.3g} m (without the edge "
          f"cells {res.rho_certified_off_edge:.4g} m; the prototype's {PROTOTYPE_RHO:g} m), boxes {res.n_evaluated}, "
          f"cells {res.summary()['counts']}{', budget exhausted' if res.budget_exhausted else ''}")
    dt, e = whole_command()
    same = e["rho_certified_off_edge"] <= PROTOTYPE_RHO + 1e-3
    print(f"single-robot region at 1/64 m as a whole command (formsafe {' '.join(LONE_COMMAND)}): {dt:.2f} s CPU  "
          f"{_mark(dt <= 0.5 * PROTOTYPE_CPU and same, not e['budget_exhausted'])} (target ≤ 0.5 × the prototype's "
          f"{PROTOTYPE_CPU:g} s at its radius {PROTOTYPE_RHO:g} m)  radius without the edge band "
          f"{e['rho_certified_off_edge']:.4g} m, boxes {e['boxes_evaluated']}")


if __name__ == "__main__":
    main(sys.argv[1:])
