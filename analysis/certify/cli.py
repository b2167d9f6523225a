"""`formsafe certify SCENARIO --out DIR [--resolution M ...]` (wired by analysis/cli.py).

Exit codes: 0 when everything Theorem 4 needs holds (every check it relies on passes and
V̇_i < 0 is soundly certified outside ρ_max (32) for every robot and every human position of
the scope, the run complete); 4 when the scenario is not certifiable (the reasons are
printed; a box budget that runs out is one); 2 when the scenario cannot be loaded or an
option is invalid (refused before any computation); 130 on Ctrl-C, 143 on SIGTERM, 129 on
SIGHUP, with the partial certificate written and marked ``interrupted``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from ..outdir import claim_out
from ..progress import add_progress_arguments, progress_choice

EXIT_CERTIFIED = 0
EXIT_BAD_INPUT = 2
EXIT_NOT_CERTIFIABLE = 4  # formsafe's exit code for "not certifiable" (analysis.cli)


def add_certify_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="preset name or path to a scenario TOML")
    parser.add_argument("--out", required=True, type=Path, help="folder for certificate.json and report.html")
    parser.add_argument("--resolution", type=float, default=0.25,
                        help="smallest cell side of the branch and bound [m] (default 0.25)")
    parser.add_argument("--initial-cell", type=float, default=2.0, help="side of the initial grid [m] (default 2)")
    parser.add_argument("--error-resolution", type=float, default=None,
                        help="smallest side of an estimation-error sub-box [m] (default: max(resolution, radius/2))")
    parser.add_argument("--max-boxes", default="auto", metavar="{auto,N}",
                        help="box budget per region: auto (the default) starts at 15000 and doubles while the "
                             "boxes still queued fit in the doubled budget, up to 120000; N: a fixed budget. "
                             "The critical-point search gets the start (15000 or N)")
    parser.add_argument("--worst-boxes", type=int, default=1000,
                        help="box budget of the worst-case search of each region (all margins share one "
                             "branch and bound), beyond the region's first pass (default 1000)")
    parser.add_argument("--law", default=None, choices=_laws(), help="law to certify (default: the scenario's)")
    parser.add_argument("--e-x", type=float, default=None, help="bound on ‖x_h − x̂_h‖ [m] (default: from the estimator)")
    parser.add_argument("--e-v", type=float, default=None, help="bound on ‖v_h − v̂_h‖ [m/s] (default: from the estimator)")
    parser.add_argument("--human-at", action="append", default=None, metavar="X,Y",
                        help="human position to verify at (repeatable; default: the start and every task)")
    parser.add_argument("--start-only", action="store_true",
                        help="verify with the human at its start only (the scope says so)")
    parser.add_argument("--all-tasks", action="store_true",
                        help="the start and every task location: the default (kept for older command lines)")
    parser.add_argument("--neighbour-tube", type=float, default=None, metavar="M",
                        help="radius [m] around its goal within which every other robot may be while a robot's "
                             "decrease is verified (default: the mean goal error the scenario's simulation "
                             "measures; 0 with --no-simulation)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the counterexample search")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    add_progress_arguments(parser)
    parser.add_argument("--no-simulation", action="store_true",
                        help="skip the closed-loop simulation whose measured values stand beside the claims")
    parser.add_argument("--synthesize", default=None, metavar="{gain,warmup}",
                        help="gain: the smallest gain k of u = v̂_h − k∇V_i that certifies the robust law's decrease "
                             "on the smallest annulus (a full sound run per k); warmup: the earliest time at which "
                             "the Kalman filter's shrinking ρ₁(t) satisfies Assumptions 3–4, and the certificate "
                             "then")
    parser.add_argument("--range", default=None, metavar="LO:HI",
                        help="search range: gains for --synthesize gain (default 1:100), times in seconds for "
                             "--synthesize warmup (default 0:duration)")


def _laws() -> tuple[str, ...]:
    from analysis.scenario import LAWS

    return LAWS


def _finite(name: str, v, lo: float, strict: bool, unit: str) -> None:
    import math

    if v is None:
        return
    if not (math.isfinite(v) and (v > lo if strict else v >= lo)):
        raise ValueError(f"{name} {v!r}: must be a finite number {'>' if strict else '≥'} {lo:g}{unit}")


def check_options(args: argparse.Namespace) -> None:
    """Every option checked before any computation; ValueError names the option, value and rule."""
    if args.law is not None and args.law not in _laws():
        raise ValueError(f"--law {args.law!r}: must be one of {', '.join(_laws())}")
    _finite("--e-x", args.e_x, 0.0, False, " m")
    _finite("--e-v", args.e_v, 0.0, False, " m/s")
    _finite("--resolution", args.resolution, 0.0, True, " m")
    _finite("--initial-cell", args.initial_cell, 0.0, True, " m")
    _finite("--neighbour-tube", args.neighbour_tube, 0.0, False, " m")
    _finite("--error-resolution", args.error_resolution, 0.0, True, " m")
    parse_max_boxes(args.max_boxes)
    if args.worst_boxes < 1:
        raise ValueError(f"--worst-boxes {args.worst_boxes}: must be an integer ≥ 1")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: must be ≥ 0")
    if args.synthesize is not None and args.synthesize not in ("gain", "warmup"):
        raise ValueError(f"--synthesize {args.synthesize!r}: must be gain or warmup")
    if args.range is not None:
        if args.synthesize is None:
            raise ValueError(f"--range {args.range!r}: only with --synthesize gain or warmup")
        parse_range(args.range, args.synthesize)
    if args.start_only and args.human_at:
        raise ValueError("--start-only with --human-at: give one of them")


def parse_max_boxes(text) -> tuple[int, Optional[int]]:
    """--max-boxes: "auto" → (the automatic start, its ceiling); an integer N ≥ 1 → (N, None)."""
    from .verify import AUTO_CEILING, AUTO_START

    if str(text).strip().lower() == "auto":
        return AUTO_START, AUTO_CEILING
    try:
        n = int(str(text))
    except ValueError:
        raise ValueError(f"--max-boxes {text!r}: must be auto or an integer ≥ 1") from None
    if n < 1:
        raise ValueError(f"--max-boxes {text}: must be auto or an integer ≥ 1")
    return n, None


# a budget this many times too small for the workspace's edge alone is refused, not run out
BUDGET_FACTOR = 100


def check_budget(resolution: float, max_boxes: int, R: float) -> None:
    """Refuse a cell size whose box count would exceed the budget by orders of magnitude.

    Theorem 1's region refines every cell that meets the edge of the workspace disc down to the
    cell size (no enclosure stays bounded there), and a circle of length 2πR meets at least
    2πR/(√2·cell) cells of side cell: that many evaluations at the least."""
    import math

    need = 2 * math.pi * R / (math.sqrt(2) * resolution)
    if need > BUDGET_FACTOR * max_boxes:
        raise ValueError(f"--resolution {resolution:g}: the workspace's edge alone (2πR = {2 * math.pi * R:.4g} m) "
                         f"meets at least {need:.3g} cells of that side, more than {BUDGET_FACTOR} × --max-boxes "
                         f"{max_boxes}: the budget would run out long before; coarsen --resolution or raise "
                         "--max-boxes")


def parse_human_at(texts: list[str], scenario) -> np.ndarray:
    """--human-at X,Y values: finite pairs inside the workspace W_c (‖x_h − x0‖ < R)."""
    import math

    x0, R = np.asarray(scenario.nominal_params().x0, float), float(scenario.R)
    out = []
    for t in texts:
        try:
            x, y = (float(v) for v in t.split(","))
        except ValueError:
            raise ValueError(f"--human-at {t!r}: expected X,Y, two numbers in metres") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"--human-at {t!r}: both coordinates must be finite numbers")
        if math.hypot(x - x0[0], y - x0[1]) >= R:
            raise ValueError(f"--human-at {t!r}: outside the workspace W_c (‖x_h − x0‖ = "
                             f"{math.hypot(x - x0[0], y - x0[1]):.4g} m ≥ R = {R:.4g} m around "
                             f"({x0[0]:g}, {x0[1]:g}))")
        out.append((x, y))
    return np.array(out, float)


def parse_range(text: str, mode: str) -> tuple[float, float]:
    """LO:HI; gains need 0 < LO < HI, times 0 ≤ LO < HI (finite)."""
    import math

    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"--range {text!r}: expected LO:HI, two numbers") from None
    positive = mode == "gain"
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and (lo > 0 if positive else lo >= 0)):
        rule = "0 < LO < HI (gains)" if positive else "0 ≤ LO < HI (seconds)"
        raise ValueError(f"--range {text!r}: must satisfy {rule}, both finite")
    return lo, hi


def run_certify(args: argparse.Namespace) -> int:
    from analysis.scenario import ScenarioError, load_scenario, parse_set

    from .certify import default_human_positions
    from .verify import Resolution

    try:
        check_options(args)
        scenario = load_scenario(args.scenario, parse_set(args.set or []))
        start, ceiling = parse_max_boxes(args.max_boxes)
        check_budget(args.resolution, ceiling or start, float(scenario.R))
        res = Resolution(cell=args.resolution, error=args.error_resolution, initial=args.initial_cell,
                         max_boxes=start, max_boxes_ceiling=ceiling)
        H, source = None, None  # certify's default: the start and every task
        if args.start_only:
            H, source = default_human_positions(scenario)[:1], "the start only (--start-only)"
        if args.human_at:
            H, source = parse_human_at(args.human_at, scenario), "given with --human-at"
    except (ScenarioError, ValueError, FileNotFoundError) as exc:
        print(f"formsafe certify: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    claim_out(args, scenario.files)  # --out checked (and --overwrite cleared) only now
    return _certify_and_write(args, scenario, res, H, source)


def _certify_and_write(args: argparse.Namespace, scenario, res, H, source) -> int:
    """Certify, synthesise if asked, write both files (also when a signal ended the run), print."""
    from .certify import certify, scope_lines
    from .report import _clean, write_certificate, write_report

    cert = certify(scenario, law=args.law, resolution=res, e_x=args.e_x, e_v=args.e_v, human_positions=H,
                   seed=args.seed, bar=progress_choice(args), measure=not args.no_simulation, human_source=source,
                   worst_budget=args.worst_boxes, neighbour_tube=args.neighbour_tube)
    if args.synthesize and not cert["interrupted"]:
        try:
            cert["synthesis"] = _synthesis(args, scenario, cert, res, np.asarray(cert["scope"]["human_positions"]))
        except KeyboardInterrupt as exc:
            from ..signals import exit_code_of
            from .certify import refresh_verdict

            cert["interrupted"] = {"signal": getattr(exc, "signal_name", "Ctrl-C"), "exit_code": exit_code_of(exc)}
            cert["synthesis"] = {"mode": args.synthesize, "interrupted": True,
                                 "statement": "interrupted before the synthesis finished", "table": []}
            refresh_verdict(cert)
    clean = _clean(cert)  # one JSON-ready copy for both files (nothing changes cert in between)
    cpath = write_certificate(cert, args.out, clean)
    rpath = write_report(cert, args.out, clean)
    for line in scope_lines(cert["scope"]):
        print(line)
    v = cert["verdict"]
    print(f"{scenario.name}: {'CERTIFIED' if v['certified'] else 'NOT CERTIFIABLE'}  ({cpath}, {rpath})")
    for r in v["reasons"]:
        print(f"  - {r}")
    if v.get("box_budget"):
        print(f"  box budget: {v['box_budget']['text']}")
    if v.get("advice"):
        print("what would pass (each with everything else as given):")
        for a in v["advice"]:
            print(f"  - {a}")
    if cert.get("synthesis"):
        print(synthesis_text(cert["synthesis"]))
    if cert["interrupted"]:
        print(f"formsafe certify: interrupted ({cert['interrupted']['signal']}); the partial certificate is in "
              f"{cpath}", file=sys.stderr)
        return int(cert["interrupted"]["exit_code"])
    return EXIT_CERTIFIED if v["certified"] else EXIT_NOT_CERTIFIABLE


def _synthesis(args: argparse.Namespace, scenario, cert: dict, res, H) -> dict:
    from .certify import ErrorBounds
    from .synthesis import synthesize_gain, synthesize_warmup

    law = cert["law"]
    b = cert["bounds"]
    eb = ErrorBounds(b["e_x"], b["e_v"], b["error_source"])
    say = (lambda m: print(f"  {m}", file=sys.stderr)) if progress_choice(args) else None
    tube = float(cert["scope"]["neighbour_tube"])  # the same scope as the certificate's regions
    if args.synthesize == "gain":
        lo, hi = parse_range(args.range, "gain") if args.range else (1.0, 100.0)
        return synthesize_gain(scenario, law, lo, hi, H, eb, res, seed=args.seed, progress=say, tube=tube)
    lo, hi = parse_range(args.range, "warmup") if args.range else (0.0, float(scenario.get("duration")))
    return synthesize_warmup(scenario, law, lo, hi, H, eb, res, seed=args.seed, progress=say, tube=tube)


def synthesis_text(syn: dict) -> str:
    """The synthesis table as printed lines."""
    lines = [f"synthesis ({syn['mode']}): {syn['statement']}"]
    for r in syn.get("table", []):
        if syn["mode"] == "gain":
            ann = r["annulus"]
            cx = r["best_counterexample"]
            what = (f"certified on {ann[0]:.3g} < ρ < {ann[1]:.3g} m" if ann else
                    "refuted" + (f" (worst counterexample: robot {cx['robot']} at ({cx['x'][0]:.2f}, {cx['x'][1]:.2f}), "
                                 f"{cx['dist_to_goal']:.3g} m from its goal, V̇ = {cx['Vdot_fd']:.3g})" if cx else
                                 " or undefined everywhere"))
            sh = r["area_share"]
            lines.append(f"  k = {r['gain']:<8.4g} proved {100 * sh['proved']:5.1f} %, refuted {100 * sh['refuted']:5.1f} %, "
                         f"law undefined {100 * sh['undefined']:5.1f} % of the area; {what}")
        else:
            lines.append(f"  t = {r['t']:<8.4g} ρ₁ = {r['rho1']:.4g}  Assumptions 3–4 "
                         f"{'hold' if r['assumptions_3_4'] else 'fail'}; failing checks: "
                         + ("; ".join(r["failing"]) or "none"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (python -m analysis.certify.cli) until analysis/cli.py wires it."""
    p = argparse.ArgumentParser(prog="formsafe certify", description=__doc__.split("\n")[0])
    add_certify_arguments(p)
    return run_certify(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
