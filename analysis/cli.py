"""The `formsafe` command line: the only layer that knows every part of formsafe.

Exit codes (every command):
  0  success
  1  unexpected internal error (a bug: please report it with the command)
  2  bad input: usage, an unknown or invalid scenario value, a missing file
  3  a simulation or flight stopped early (left the barriers' domain, stiff, a failsafe)
  4  certification: the scenario is not certifiable (reasons printed);
     fly: the pre-flight assumption checks failed, nothing armed
  5  fly: landing not confirmed for some vehicle
  6  unsafe: a true (simulation) or measured (flight) distance fell below d_s, or a robot
     left W_c; the events are in LOG/events.jsonl (6 wins over every other code)
  130 interrupted (Ctrl-C; 143 SIGTERM, 129 SIGHUP end the same way); what was finished
     is on disk (fly: every vehicle commanded to land)
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
from pathlib import Path
from typing import Callable, Optional, Sequence

from . import __version__
from .cli_options import add_vehicle_model_argument
from .options import MAX_SEEDS, InputError, check_count
from .outdir import claim_out
from .progress import add_progress_arguments, progress_choice
from .scenario import HUMAN_ESTIMATORS, LAWS, OWN_ESTIMATORS, ScenarioError, load_scenario, parse_set, \
    preset_names, schema_text

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_STOPPED, EXIT_NOT_CERTIFIED, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
EXIT_UNSAFE = 6
EXIT_ASSUMPTION = 7  # a guarantee's assumption or bound failed while it ran
EPILOG = __doc__.split("\n\n", 1)[1]




def _scenario_from_args(args: argparse.Namespace):
    from .cli_options import vehicle_model_overrides

    overrides = {**parse_set(getattr(args, "set", None) or []), **vehicle_model_overrides(args)}
    return load_scenario(args.scenario, overrides)


# --- simulate -----------------------------------------------------------------------
def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario file or preset name (see `formsafe scenarios`)")
    p.add_argument("--out", required=True, type=Path, help="output folder (log/, metrics.json, plots, report.html)")
    p.add_argument("--law", choices=LAWS, help="override the scenario's law")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--estimator", choices=sorted(set(HUMAN_ESTIMATORS)),
                   help="human-state estimator (default: the scenario's; 'truth' for the nominal law)")
    p.add_argument("--own-estimator", choices=OWN_ESTIMATORS, help="own-position estimator")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    add_vehicle_model_argument(p)
    p.add_argument("--no-plots", action="store_true", help="write the log and metrics only")
    add_progress_arguments(p)


def run_simulate(args: argparse.Namespace) -> int:
    from .log import record_json
    from .report import write_run_report
    from .simulate import simulate
    from .stack import check_stack

    scenario = _scenario_from_args(args)
    if args.seed is not None and not 0 <= args.seed < 2**63:  # the scenario's own seed rule
        raise InputError(f"--seed {args.seed}: must be ≥ 0 and < 2⁶³")
    check_stack(scenario, args.law, args.own_estimator, args.estimator)  # before --out is touched
    claim_out(args, scenario.files)
    result = simulate(scenario, law=args.law, seed=args.seed, out_dir=args.out, own=args.own_estimator,
                      human=args.estimator, progress=progress_choice(args))
    if not args.no_plots:
        write_run_report(args.out)
    m = result.metrics
    keys = ("completed", "min_interrobot_distance", "min_human_distance", "max_critical_ratio",
            "mean_goal_error_last_20pct", "safety_violations", "wall_time_s")
    print(record_json({k: m.get(k) for k in keys}, indent=2))
    print(f"wrote {args.out}/metrics.json" + ("" if args.no_plots else f" and {args.out}/report.html"))
    for msg in result.outcome.get("stuck") or []:
        print(f"warning: deadlock: {msg}", file=sys.stderr)
    _say_if_seed_is_moot(scenario, result.meta, args.seed)
    if not result.outcome.get("safe", True):
        print(f"UNSAFE: {result.outcome.get('violations')} safety-distance violation(s); first: "
              f"{result.outcome.get('first_violation')} (events in {args.out}/log/events.jsonl)", file=sys.stderr)
    if result.outcome.get("assumption_breaches"):
        print(f"GUARANTEE VOID: {result.outcome['assumption_breaches']} breach(es) of an assumption or bound the "
              f"guarantee rests on; first: {result.outcome.get('first_assumption_breach')} (events in "
              f"{args.out}/log/events.jsonl)", file=sys.stderr)
    if not result.completed:
        print(f"stopped early: {result.outcome.get('message')}", file=sys.stderr)
    return run_exit_code(result.outcome)


def _say_if_seed_is_moot(scenario, meta: dict, seed: Optional[int]) -> None:
    """A --seed that changes nothing (no random draw reaches the law: truth/truth estimates
    and a noise-free vehicle) is said, so that seed 7 equal to seed 1 is no surprise."""
    from .campaign.spec import deterministic

    est = meta.get("estimators", {})
    if seed is not None and deterministic(scenario, est.get("own"), est.get("human")):
        print(f"note: --seed {seed} changes nothing here: law {meta.get('law')} with {est.get('own')}/"
              f"{est.get('human')} estimates and a noise-free vehicle draws no random number, so every seed "
              "gives this same run", file=sys.stderr)


def run_exit_code(outcome: dict) -> int:
    """6 for any violation of Problem 1 (whatever else happened), then 7 for a breach of an
    assumption a guarantee rests on (`analysis.monitor.AssumptionWatch`), then 130/143/129 for a
    signal, 3 for a run that stopped early, 0 for a safe, complete run."""
    if not outcome.get("safe", True):
        return EXIT_UNSAFE
    if outcome.get("assumption_breaches"):
        return EXIT_ASSUMPTION
    if outcome.get("stop_reason") == "interrupted":
        return int(outcome.get("exit_code", EXIT_INTERRUPTED))
    return EXIT_OK if outcome.get("completed") else EXIT_STOPPED


# --- scenarios ------------------------------------------------------------------------
def add_scenarios_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--schema", action="store_true", help="print the scenario schema")
    p.add_argument("--show", metavar="NAME", help="print a preset's TOML")


def run_scenarios(args: argparse.Namespace) -> int:
    from .scenario import resolve

    if args.schema:
        print(schema_text())
        return EXIT_OK
    if args.show:
        print(resolve(args.show).read_text())
        return EXIT_OK
    for name in preset_names():
        s = load_scenario(name)
        print(f"{name:<24} {s.n_robots} robots, law {s.get('law'):<9} {s.data.get('description', '')}")
    return EXIT_OK


# --- demo and report ------------------------------------------------------------------
def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder (default: demo-out)")
    p.add_argument("--quick", action="store_true",
                   help="the same sections on short runs (6 s each, one comparison seed, 2 campaign trials, "
                        "paper-sim-consistent alone certified on 1-m cells): a smoke test of the page, "
                        "not the paper's numbers")
    add_progress_arguments(p)


def run_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo as demo

    claim_out(args)
    index, failed = demo(args.out, progress=progress_choice(args), quick=args.quick)
    print(f"wrote {index}")
    if failed:
        print(f"sections that failed: {', '.join(failed)} (see the page)", file=sys.stderr)
        return EXIT_INTERNAL
    return EXIT_OK


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logdir", type=Path, help="a run or flight folder (holding log/) or a log folder")
    p.add_argument("--out", type=Path, help="write metrics.json, the plots and report.html here (default: LOGDIR)")
    add_progress_arguments(p)


def run_report(args: argparse.Namespace) -> int:
    from .report import ReadOnlyFolder, check_writable, load_run, write_run_report

    run = load_run(args.logdir)  # the log read and checked before --out is touched
    try:
        if args.out is None:
            check_writable(run.folder)
        claim_out(args, [args.logdir], folder=args.out or run.folder, fresh=args.out is not None)
        print(f"wrote {write_run_report(run, args.out, progress=progress_choice(args))}")
    except ReadOnlyFolder as exc:
        raise InputError(str(exc)) from None
    return EXIT_OK


# --- identify --------------------------------------------------------------------------
def add_identify_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="px4-sih segment CSV, a run folder of them, or a formsafe flight folder")
    p.add_argument("--out", required=True, type=Path, help="output folder (vehicle.toml, identify.json, plots/)")
    p.add_argument("--check", nargs="+", default=[], metavar="FILE",
                   help="recordings not used in the fit, on which the fitted model is checked")
    add_progress_arguments(p)


def run_identify(args: argparse.Namespace) -> int:
    from estimation.identify import IdentificationError

    from .identify import InputFileError, run

    try:
        run(args.files, args.out, args.check, ready=lambda: claim_out(args, [*args.files, *args.check]),
            progress=progress_choice(args))
    except (InputFileError, IdentificationError) as exc:
        raise InputError(str(exc)) from None
    print(f"wrote {args.out}/vehicle.toml, {args.out}/identify.json and {args.out}/plots/")
    return EXIT_OK


# --- predict ------------------------------------------------------------------------------
def add_predict_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("flight", type=Path, help="a flight folder (holding log/) written by formsafe fly")
    p.add_argument("--vehicle-model", type=Path, metavar="FILE",
                   help="a TOML file with a [vehicle] table to simulate with (default: the flight's scenario's)")
    p.add_argument("--seeds", type=int, default=5,
                   help=f"simulations with seeds seed, seed+1, ... (1 to {MAX_SEEDS}, default 5)")
    p.add_argument("--out", type=Path, help="write predict.json and predict.md here (default: the flight folder)")
    add_progress_arguments(p)


def run_predict(args: argparse.Namespace) -> int:
    from .log import LogError, read_log, write_json_atomic, write_text_atomic
    from .predict import markdown, predict_flight
    from .report import ReadOnlyFolder, check_writable, find_log

    check_count("--seeds", args.seeds, MAX_SEEDS)
    if args.vehicle_model is not None and not args.vehicle_model.is_file():
        raise InputError(f"--vehicle-model {args.vehicle_model}: no such file")
    try:
        log_dir = find_log(args.flight)  # the flight first: nothing is created for a folder that holds no log
        log = read_log(log_dir)
    except FileNotFoundError as exc:
        raise InputError(str(exc)) from None
    out = args.out or args.flight
    try:
        if args.out is None:
            check_writable(out)
        claim_out(args, [log_dir, args.vehicle_model], folder=out, fresh=args.out is not None)
        result = predict_flight(args.flight, args.vehicle_model, args.seeds, log=log, progress=progress_choice(args))
    except (ReadOnlyFolder, LogError) as exc:
        raise InputError(str(exc)) from None
    except ValueError as exc:
        raise InputError(str(exc)) from None
    write_json_atomic(out / "predict.json", result)
    write_text_atomic(out / "predict.md", markdown(result))
    print(markdown(result))
    print(f"wrote {out}/predict.json and {out}/predict.md")
    return EXIT_OK


# --- margins -------------------------------------------------------------------------------
def add_margins_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario file or preset name")
    p.add_argument("--law", choices=LAWS, help="override the scenario's law")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    p.add_argument("--measure", type=int, metavar="N", default=0,
                   help="simulate N seeds (1..N) and put the largest value measured beside each bound")
    p.add_argument("--px4", type=Path, nargs="+", metavar="FOLDER",
                   help="PX4 recordings with ground truth to measure the terms on: formation flights holding "
                        "px4_truth.npz (ρ₁ replayed, e_x, depth) and identification runs holding *_truth.csv "
                        "(ρ_track from the true overshoot after command reversals), e.g. ../shared/px4-sih/run3")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the budget as JSON")
    add_progress_arguments(p)


MAX_MEASURE_SEEDS = 1000


def run_margins(args: argparse.Namespace) -> int:
    from .budget import margin_budget
    from .log import write_json_atomic

    if not 0 <= args.measure <= MAX_MEASURE_SEEDS:
        raise InputError(f"--measure {args.measure}: must be in 0..{MAX_MEASURE_SEEDS}")
    scenario = _scenario_from_args(args)
    budget = margin_budget(scenario, args.law)
    breaches = 0
    if args.measure:
        from .margins_measure import measure_budget

        breaches = measure_budget(budget, scenario, args.law, args.measure, progress_choice(args))
    if args.px4:
        from .px4_measure import PX4DataError, fill_budget, px4_measurements

        try:
            measured = px4_measurements(args.px4, scenario)
        except (PX4DataError, OSError, KeyError, ValueError) as exc:
            raise InputError(f"--px4: {exc}") from None
        fill_budget(budget, measured, bool(scenario.get("control.predict")), scenario.get("estimation.human"))
    print(budget.table())
    if args.json is not None:
        write_json_atomic(args.json, budget.to_dict())
        print(f"wrote {args.json}")
    return EXIT_ASSUMPTION if breaches else EXIT_OK


Command = tuple[str, str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]


def _lazy(module: str, name: str) -> Callable:
    """``module.name``, imported when first called: a command's module (campaign's runner and its
    Parquet store, compare's metrics, the flight stack) is loaded only when that command's parser or
    run is needed, so `formsafe certify` does not pay for every other command's imports at start."""
    def call(*args, **kwargs):
        import importlib

        return getattr(importlib.import_module(module), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"{module}.{name}, imported on first call."
    return call


def commands() -> list[Command]:
    """(name, help, add_arguments, run) for every subcommand."""
    return [
        ("simulate", "run one closed-loop simulation", add_simulate_arguments, run_simulate),
        ("scenarios", "list the presets (a preset name works wherever a path does)", add_scenarios_arguments,
         run_scenarios),
        ("demo", "the paper's figures reproduced (OUT/paper/fig2.png ... fig8.png), simulations of the paper "
         "presets, PX4-vehicle runs, the QP comparison on crossing, certification and a small campaign, with an "
         "index.html (~4 min; --quick ~1 min)", add_demo_arguments, run_demo),
        ("report", "metrics, plots and report.html for a simulation or flight log", add_report_arguments,
         run_report),
        ("compare", "the same scenario and seeds under several laws, side by side",
         _lazy("analysis.compare", "add_compare_arguments"), _lazy("analysis.compare", "run_compare")),
        ("certify", "check every assumption, compute the bounds, verify the decrease regions soundly",
         _lazy("analysis.certify.cli", "add_certify_arguments"), _lazy("analysis.certify.cli", "run_certify")),
        ("campaign", "Monte Carlo campaigns: scenario × laws × sweep × M trials, local or on Dask, resumable",
         _lazy("analysis.campaign.cli", "add_campaign_arguments"), _lazy("analysis.campaign.cli", "run_campaign")),
        ("identify", "fit the vehicle model (a [vehicle] table) to recorded commands and telemetry",
         add_identify_arguments, run_identify),
        ("predict", "simulate a flight as it was flown and compare: does the simulator predict it?",
         add_predict_arguments, run_predict),
        ("margins", "the margin budget: every term of the robust margins, its source and (--measure) the largest "
         "value measured", add_margins_arguments, run_margins),
        ("fly", "fly the formation on PX4 vehicles through MAVSDK offboard velocity control",
         _lazy("flight.cli", "add_fly_arguments"), _lazy("flight.cli", "run_fly")),
        ("sim-vehicles", "start N simulated MAVLink vehicles (PX4-like) on 127.0.0.1 for dry runs",
         _lazy("flight.cli", "add_sim_vehicles_arguments"), _lazy("flight.cli", "run_sim_vehicles")),
        ("px4-homes", "PX4_HOME_LAT/LON/ALT that put each PX4 SITL instance at the scenario's start",
         _lazy("flight.cli", "add_px4_homes_arguments"), _lazy("flight.cli", "run_px4_homes")),
    ]


# commands with an --out (report and predict write beside their input without one)
OUT_COMMANDS = ("simulate", "demo", "report", "compare", "certify", "campaign", "identify", "predict", "fly")


class Parser(argparse.ArgumentParser):
    """argparse with a did-you-mean: an unknown option or command is refused (exit 2) with
    the closest names the command does take."""

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            sub = self._subparsers._group_actions[0].choices.get(getattr(ns, "command", None)) \
                if self._subparsers is not None else None
            target = sub or self
            known = [o for a in target._actions for o in a.option_strings]
            hints = [f"{x} (did you mean {', '.join(close)}?)" if (close := difflib.get_close_matches(
                x.split("=", 1)[0], known, n=2, cutoff=0.6)) else x for x in extras]
            target.error(f"unrecognized arguments: {' '.join(hints)}")
        return ns

    def error(self, message: str):  # type: ignore[override]
        bad = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if bad:
            choices = re.findall(r"'([^']*)'", bad.group(2))
            close = difflib.get_close_matches(bad.group(1), choices, n=2, cutoff=0.6)
            if close:
                message += f" (did you mean {', '.join(close)}?)"
        super().error(message)


def build_parser(only: Optional[str] = None) -> argparse.ArgumentParser:
    """The `formsafe` parser: every subcommand with its help and options.  only: the one subcommand
    whose options are added (its module imported); the others are listed with their help alone,
    which is all argparse needs to run that one (main passes the command it was given, or "" for
    none: the top-level help and a mistyped command need only the names)."""
    parser = Parser(prog="formsafe", description="Robust leader-follower formation control "
                    "around a human leader.", epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"formsafe {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text, add, run in commands():
        p = sub.add_parser(name, help=help_text, description=help_text, epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        if only is not None and name != only:
            continue  # listed (its name and help), its options not built: this run does not parse them
        add(p)
        if name in OUT_COMMANDS:
            p.add_argument("--overwrite", action="store_true",
                           help="--out may hold an earlier run: delete first the files formsafe wrote there "
                                "(refused if it holds anything else; inputs are kept)")
        p.set_defaults(func=run)
    return parser


def _command_of(argv: Sequence[str]) -> Optional[str]:
    """The subcommand named by argv when its first word is one (the top level takes no option but
    --help and --version, which come first); None otherwise (help, a typo: the whole parser)."""
    names = {c[0] for c in commands()}
    return argv[0] if argv and argv[0] in names else None


def main(argv: Optional[Sequence[str]] = None) -> int:
    from .signals import exit_code_of, forget_signals, install_termination_handlers

    # without a command (`formsafe --help`, a typo) only the commands' names and help are needed
    parser = build_parser(_command_of(sys.argv[1:] if argv is None else argv) or "")
    args = parser.parse_args(argv)
    install_termination_handlers()
    from safety import ParameterError

    from .log import LogError
    from .options import StackConfigError
    from .outdir import OutDirError, finish_out

    try:
        code = int(args.func(args))  # each command claims its --out once its inputs are validated
        return _lost_signal_code(args, code)
    except (ScenarioError, InputError, FileNotFoundError, OutDirError, LogError, ParameterError,
            StackConfigError) as exc:
        print(f"formsafe {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # e.g. `formsafe px4-homes ... | head`: the reader has gone, nothing to report
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except KeyboardInterrupt as exc:
        claim = getattr(args, "out_claim", None)  # None: stopped while its inputs were read, nothing written
        where = f"finished results are in {claim.folder}" if claim is not None else "nothing was written"
        print(f"formsafe {args.command}: interrupted ({getattr(exc, 'signal_name', 'Ctrl-C')}); {where}",
              file=sys.stderr)
        return exit_code_of(exc)
    except Exception as exc:  # noqa: BLE001 - a bug: exit 1 as documented, with what a report needs
        import traceback

        traceback.print_exc(file=sys.stderr)
        print(f"formsafe {args.command}: internal error: {type(exc).__name__}: {exc} (a bug: please report it "
              "with the command and the lines above)", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        finish_out(args)  # what the command wrote in its folder, for a later --overwrite
        forget_signals()


def _lost_signal_code(args: argparse.Namespace, code: int) -> int:
    """The command's exit code, or the signal's when a signal arrived that the command never saw
    (`analysis.signals.lost_interruption`): a Ctrl-C never ends in exit 0."""
    from .signals import lost_interruption

    lost = lost_interruption()
    if lost is None or code == lost.exit_code:  # none, or the command ended as the signal asked
        return code
    claim = getattr(args, "out_claim", None)
    where = f"its results are in {claim.folder}" if claim is not None else "it wrote nothing"
    print(f"formsafe {args.command}: interrupted ({lost.signal_name}); the signal arrived where Python could not "
          f"raise it, so the command ran to its end (exit {code}); {where}", file=sys.stderr)
    return lost.exit_code


if __name__ == "__main__":
    sys.exit(main())
