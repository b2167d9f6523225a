"""`formsafe campaign`: Monte Carlo campaigns from the command line.

    formsafe campaign SCENARIO --trials M [--laws L ...] [--sweep key=v1,v2,...] --out DIR
                      [--workers K] [--scheduler tcp://HOST:8786] [--resume] [--seed S]

Everything is checked before the first trial runs: the scenario, every --set, every
sweep point (with the scenario's own validation), the laws, the output folder (an
existing campaign needs --resume, and must be the same campaign) and the scheduler
(no answer within --scheduler-timeout seconds is an error, not a hang).

--resume: nothing stored may be replaced or dropped.  The same scenario, --set, --seed,
--paired and estimators are needed, and at least the stored --trials, every stored law and
the same --sweep keys with every stored value (checked against DIR/campaign.json; a
difference is refused, exit 2, naming the stored and the given value).  --trials, --laws
and the sweep values may grow: trials are stored by identity (law, sweep point, index)
with a seed that depends only on it, so only the new ones run.  An unreadable results
file is named, moved to results/corrupt/ and its trials run again; an unreadable
campaign.json is written again when the results files say they belong to this campaign.

Exit codes: 0 every trial ran (whatever its safety outcome); 2 bad input; 3 the campaign
finished but some trials raised (each is recorded with its error and seed), or it stopped
early because a local worker process died or the Dask cluster failed (finished trials are
stored and summarised in a summary marked so: run again with --resume);
130 interrupted by Ctrl-C (143 SIGTERM, 129 SIGHUP): finished trials are stored and
summarised (summary.* marked interrupted), --resume computes the rest.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..cli_options import add_vehicle_model_argument, vehicle_model_overrides
from ..outdir import OutDirError, claim_out, finish_out
from ..progress import add_progress_arguments, progress_choice, wants_progress
from ..scenario import HUMAN_ESTIMATORS, OWN_ESTIMATORS, ScenarioError, load_scenario, parse_set, split_laws
from ..signals import exit_code_of, install_termination_handlers
from .runner import DEFAULT_BATCH, CampaignAborted, connect, run
from .spec import CampaignError, parse_sweep, plan_campaign

EXIT_OK, EXIT_INPUT, EXIT_FAILED_TRIALS = 0, 2, 3
MAX_WORKERS = 256  # local processes (each warms for ~2 s of CPU and holds ~200 MB)
EXIT_ABORTED = 3  # stopped early (a worker died): the command line's code for a run that stopped


def add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `formsafe campaign` (the lead's analysis/cli.py adds them to its subparser)."""
    p.add_argument("scenario", help="scenario file or preset name (see `formsafe scenarios`)")
    p.add_argument("--trials", required=True, type=int, metavar="M",
                   help="trials per law and sweep point (1 to 1000000; at most 10⁶ trials in all)")
    p.add_argument("--laws", nargs="+", metavar="LAW",
                   help="laws to compare (space- or comma-separated; default: the scenario's law)")
    p.add_argument("--sweep", action="append", metavar="KEY=V1,V2,...",
                   help="sweep a scenario key over values (repeatable: the points are the product)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key for the whole campaign (repeatable), e.g. duration=30")
    add_vehicle_model_argument(p)
    p.add_argument("--out", required=True, type=Path, help="output folder (campaign.json, results/, summary.*)")
    p.add_argument("--workers", type=int, metavar="K",
                   help=f"local worker processes (default: every core; 0: run in this process; at most {MAX_WORKERS})")
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address, e.g. tcp://HOST:8786")
    p.add_argument("--scheduler-timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the scheduler to answer (default 5)")
    p.add_argument("--resume", action="store_true",
                   help="finish the campaign in --out: compute only what is missing. --trials, --laws and --sweep "
                        "values may grow; anything that would replace or drop stored results (another scenario, "
                        "--set, --seed, --paired, estimator, fewer trials, a stored law or sweep value left out) "
                        "is refused naming the stored and the given value. Unreadable results files are moved to "
                        "results/corrupt/ and their trials run again")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0); each trial's seed derives from it")
    p.add_argument("--paired", action="store_true", help="every law sees the same noise draws (common random numbers)")
    p.add_argument("--own-estimator", choices=OWN_ESTIMATORS, help="own-position estimator for every law")
    p.add_argument("--estimator", choices=HUMAN_ESTIMATORS, help="human-state estimator for every law")
    p.add_argument("--batch-size", type=int, default=DEFAULT_BATCH, metavar="N",
                   help=f"finished trials per Parquet file (default {DEFAULT_BATCH}; also flushed every 5 s)")
    add_progress_arguments(p)


def parse_laws(values: list[str] | None) -> list[str] | None:
    """--laws as given: separate words, commas, or both (``nominal robust``, ``nominal,robust``,
    ``"nominal, robust"``), the forms `formsafe compare` takes; None when not given."""
    if not values:
        return None
    laws = split_laws(values)
    if not laws:
        raise CampaignError(f"--laws {' '.join(map(repr, values))}: no law named")
    return laws


def _plan(args: argparse.Namespace):
    overrides = {**parse_set(args.set or []), **vehicle_model_overrides(args)}
    scenario = load_scenario(args.scenario, overrides)
    spec = plan_campaign(scenario, args.trials, parse_laws(args.laws), parse_sweep(args.sweep or []), args.seed,
                         args.paired, args.own_estimator, args.estimator, overrides)
    if args.scheduler and args.workers is not None:
        raise CampaignError("--workers and --scheduler exclude each other (the cluster has its own workers)")
    if not 0 < args.scheduler_timeout <= 3600:
        raise CampaignError(f"--scheduler-timeout {args.scheduler_timeout}: must be > 0 and ≤ 3600 s")
    if args.workers is not None and not 0 <= args.workers <= MAX_WORKERS:
        raise CampaignError(f"--workers {args.workers}: must be from 0 (in this process) to {MAX_WORKERS}")
    if not 1 <= args.batch_size <= 100_000:
        raise CampaignError(f"--batch-size {args.batch_size}: must be from 1 to 100000")
    return spec


def run_campaign(args: argparse.Namespace) -> int:
    """Run `formsafe campaign`; returns the exit code (see the module docstring)."""
    err = sys.stderr
    client = None
    try:
        spec = _plan(args)
        client = connect(args.scheduler, args.scheduler_timeout) if args.scheduler else None
        claim_out(args, spec.scenario.files)  # --out checked (and --overwrite cleared) only now
    except (ScenarioError, CampaignError, FileNotFoundError, OutDirError) as exc:
        if client is not None:
            client.close()
        print(f"formsafe campaign: error: {exc}", file=err)
        return EXIT_INPUT
    try:
        result = run(spec, args.out, workers=args.workers, client=client, resume=args.resume,
                     progress=progress_choice(args, err), batch_size=args.batch_size)
    except CampaignError as exc:
        print(f"formsafe campaign: error: {exc}", file=err)
        return EXIT_INPUT
    except CampaignAborted as exc:
        print(f"formsafe campaign: stopped early: {exc}; a partial summary of them is in {args.out}/summary.md",
              file=err)
        return EXIT_ABORTED
    except KeyboardInterrupt as exc:
        print(f"formsafe campaign: interrupted ({getattr(exc, 'signal_name', 'Ctrl-C')}); finished trials are "
              f"stored in {args.out}/results and summarised in {args.out}/summary.md (partial: run again with "
              "--resume to finish)", file=err)
        return exit_code_of(exc)
    finally:
        if client is not None:
            client.close()
    _print(result)
    if result.failed:
        print(f"formsafe campaign: {result.failed} trial(s) raised; see {args.out}/summary.md", file=err)
        return EXIT_FAILED_TRIALS
    return EXIT_OK


def _print(result) -> None:
    print(f"{len(result.rows)} trials ({result.computed} computed now, {result.failed} failed)")
    for g in result.statistics:
        s, m = g["safety"], g["margin_every_step"]
        where = "" if g["label"] == "(base)" else f" @ {g['label']}"
        if not g["runs"]:
            print(f"  {g['law']}{where}: no completed runs ({g['errors']} errors)")
            continue
        if g["deterministic"]:  # one run whatever the seed: say what it did, claim no interval
            print(f"  {g['law']}{where}: deterministic (no random draw reaches the law): ran once, "
                  f"{'safe' if s['k'] else 'NOT safe'}; no P(safe) interval claimed; margin held every step "
                  f"{m['k']}/{m['n']}; stopped early {sum(g['stopped_early'].values())}")
            continue
        lo, hi = s["ci95"]
        p = (f"{s['k']}/{s['n']} = {s['p']:.4f}" if s["p"] is not None
             else f"not claimed ({s['k']} safe of {s['n']}, {s['errors']} errors)")
        a = g["assumptions_held"]
        print(f"  {g['law']}{where}: P(safe) = {p} [{lo:.4f}, {hi:.4f}] ({s['verdict']} vs paper {s['paper']}); "
              f"margin held every step {m['k']}/{m['n']}; assumptions held {a['k']}/{a['n']}; "
              f"stopped early {sum(g['stopped_early'].values())}")
    print(f"wrote {result.files['html']}, {result.files['md'].name}, {result.files['json'].name}")


def main(argv: list[str] | None = None) -> int:
    """`python -m analysis.campaign ...` (the same arguments as `formsafe campaign`)."""
    parser = argparse.ArgumentParser(prog="python -m analysis.campaign", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_campaign_arguments(parser)
    args = parser.parse_args(argv)
    install_termination_handlers()  # SIGTERM and SIGHUP end a campaign the way Ctrl-C does
    try:
        return run_campaign(args)
    finally:
        finish_out(args)
