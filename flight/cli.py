"""`formsafe fly` and `formsafe sim-vehicles`: argument definitions and runners, wired
into the `formsafe` CLI by analysis/cli.py (the only layer that imports flight).

Exit codes of `fly` (same meanings as the rest of the CLI):
  0  flight completed and every vehicle landed; or --dry-run: connected, healthy, checks pass
  2  bad input, nothing armed: scenario, --leader file, --vehicle count, options
  3  stopped early: a failsafe (lost link, stale telemetry, left W_c, estimates out of the
     barriers' domain) or a vehicle that failed to connect, become healthy, arm, take off
     or start offboard (the message names the vehicle and the reason; the others landed)
  4  pre-flight assumption checks failed (printed) and --force was not given; nothing armed
  5  landing not confirmed for some vehicle within the landing timeout (a vehicle whose
     link was lost is never confirmed)
  6  unsafe: a measured distance fell below d_s (robot–robot or robot–leader) or a vehicle
     left W_c; the events are in OUT/log/events.jsonl; 6 wins over every other code
  7  a guarantee's assumption failed while it flew (runtime assurance: sensing connectivity,
     the speed limit, e_x(t)/e_v(t) against the leader, ρ_track, the own filter's
     consistency), over 0 and 3; [flight] on_violation says whether the flight went on
  130 interrupted (Ctrl-C): every vehicle was commanded to land; SIGTERM (143) and SIGHUP
     (129) end the flight the same way
`sim-vehicles` returns 0 after Ctrl-C, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import time
from pathlib import Path

from analysis.outdir import claim_out
from analysis.progress import add_progress_arguments, wants_progress

EXIT_OK, EXIT_INPUT, EXIT_STOPPED, EXIT_PREFLIGHT, EXIT_NOT_LANDED, EXIT_INTERRUPTED = 0, 2, 3, 4, 5, 130
EXIT_UNSAFE = 6
EXIT_ASSUMPTION = 7  # a guarantee's assumption failed while it flew
LAW_CHOICES = ("nominal", "robust", "robust+qp", "qp")


# "-33.86,151.2,0" is a value, not an option: argparse takes a word starting with "-" for an option
# unless it is one number, so a southern or western --origin/--homes would need "--origin=..."
_NEGATIVE_VALUE = re.compile(r"^-\d+$|^-\d*\.\d+$|^-?\d*\.?\d+(?:[eE][-+]?\d+)?(?:[,;]-?\d*\.?\d+(?:[eE][-+]?\d+)?)+$")


def allow_negative_values(p: argparse.ArgumentParser) -> None:
    """Let option values such as ``-33.86,151.2,0`` (lat,lon,alt lists) start with a minus."""
    p._negative_number_matcher = _NEGATIVE_VALUE  # argparse's own hook for what counts as a negative number


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    allow_negative_values(p)
    p.add_argument("scenario", help="scenario file or preset name")
    p.add_argument("--vehicle", action="append", required=True, metavar="URL",
                   help="MAVSDK URL of one vehicle, in robot order (repeat; PX4 SITL instance k: "
                        "udpin://127.0.0.1:<14540+k>)")
    p.add_argument("--leader", metavar="trajectory:FILE|vehicle:URL",
                   help="the leader: a t,x,y CSV in the world frame, or a MAVLink vehicle (default: the "
                        "scenario's human path)")
    p.add_argument("--rate", type=float, help="control rate in Hz (default 20)")
    p.add_argument("--law", choices=LAW_CHOICES, help="override the scenario's law")
    p.add_argument("--out", type=Path, help="output folder (log/ and metrics.json; `formsafe report` reads it)")
    p.add_argument("--dry-run", action="store_true", help="connect, check health and assumptions, print the plan; "
                                                          "do not arm")
    p.add_argument("--force", action="store_true", help="fly even if the pre-flight assumption checks fail")
    p.add_argument("--duration", type=float, help="formation time in seconds (default: the scenario's duration)")
    p.add_argument("--altitude", type=float, help="formation altitude z_h above home in metres (default 2.5)")
    p.add_argument("--max-speed", type=float, help="horizontal speed limit in m/s (default 2)")
    p.add_argument("--origin", metavar="LAT,LON,ALT", help="geodetic world origin (default: vehicle 0's home)")
    p.add_argument("--failsafe-action", "--failsafe", dest="failsafe", choices=("hold", "land"),
                   help="the scenario's [flight] failsafe_action (--failsafe: the old spelling, kept for one "
                        "release): after a failsafe brake and hold, then land "
                                                                 "(default), or land at once")
    p.add_argument("--seed", type=int, help="seed of the measurement noise (default: the scenario's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    add_progress_arguments(p)


def run_fly(args: argparse.Namespace) -> int:
    from analysis.scenario import ScenarioError, load_scenario, parse_set

    from .leader import LeaderSpecError, parse_leader
    from .runtime import fly, options_from_scenario

    try:
        scenario = load_scenario(args.scenario, parse_set(args.set or []))
        leader = parse_leader(args.leader, scenario)  # refused here, before anything connects
        opts = options_from_scenario(scenario, rate=args.rate, duration=args.duration, altitude=args.altitude,
                                     max_speed=args.max_speed, origin=args.origin, failsafe_action=args.failsafe)
        if args.seed is not None and args.seed < 0:
            raise ValueError(f"--seed {args.seed}: must be ≥ 0")
    except (ScenarioError, LeaderSpecError, ValueError, FileNotFoundError) as exc:
        print(f"formsafe fly: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    _name_weakening_sets(args)
    if args.out is not None and not args.dry_run:  # --out checked (and --overwrite cleared) only now
        args.out_created = not Path(args.out).exists()  # a fly that writes nothing removes it again
        claim_out(args, scenario.files)
    result = fly(scenario, args.vehicle, leader, law=args.law, options=opts, out_dir=args.out,
                 dry_run=args.dry_run, force=args.force, seed=args.seed, progress=wants_progress(args))
    out = result.outcome
    if result.log_dir is None:
        _remove_if_created_empty(args)
    if result.exit_code not in (0,):
        print(f"formsafe fly: {STOP_WORDS.get(out.get('stop_reason'), 'stopped')}: {out.get('message', '')}",
              file=sys.stderr)
    elif args.dry_run:
        print(f"dry run passed: {len(args.vehicle)} vehicles connected and healthy, every pre-flight check holds; "
              "nothing armed (run without --dry-run to fly)")
    if result.metrics:
        keys = ("completed", "safe", "violation_events", "min_interrobot_distance", "min_human_distance",
                "max_critical_ratio", "mean_goal_error_last_20pct", "safety_violations", "stuck_robots")
        print(json.dumps({k: result.metrics.get(k) for k in keys}, indent=2))
    if "landing" in out:
        print("landing: " + ", ".join(f"{k} {'landed' if v.get('landed') else 'NOT confirmed'}"
                                      for k, v in out["landing"].items()))
    if result.log_dir is not None:
        print(f"wrote {result.log_dir} (formsafe report {args.out})")
    return _exit_code(result.exit_code)


def _name_weakening_sets(args: argparse.Namespace) -> None:
    """Each --set that makes a margin term smaller than the scenario's own (a fitted vehicle
    term, the noise) is allowed, and named before anything connects (`analysis.budget`)."""
    if not args.set:
        return
    from analysis.budget import weakened_terms
    from analysis.scenario import load_scenario, parse_set

    for line in weakened_terms(load_scenario(args.scenario), parse_set(args.set), args.law):
        print(f"formsafe fly: warning: {line}", file=sys.stderr)


def _remove_if_created_empty(args: argparse.Namespace) -> None:
    """A fly that wrote nothing leaves no --out behind: the folder the CLI created for it
    (``args.out_created``, set before it was made) is removed when it is still empty; a
    folder that existed before, or holds anything, is left as it is."""
    out = getattr(args, "out", None)
    if out is None or not getattr(args, "out_created", False):
        return
    try:
        Path(out).rmdir()  # fails (and is left) unless empty
    except OSError:
        pass


# how a flight ended, in words (the outcome's stop_reason is for programs)
STOP_WORDS = {"bad_input": "bad input", "setup": "setup failed", "preflight": "pre-flight checks failed",
              "dry_run": "dry run", "interrupted": "interrupted", "duration": "completed", "link_lost": "link lost",
              "telemetry_stale": "telemetry stale", "left_workspace": "left W_c", "barrier_domain": "stopped",
              "control_error": "control step failed", "violation": "safety distance violated",
              "assumption": "a guarantee's assumption failed", "internal_error": "internal error"}


def _exit_code(code: int) -> int:
    """Runtime codes → CLI codes (flight.runtime.EXIT_CODES and this module's docstring agree)."""
    return {0: EXIT_OK, 2: EXIT_INPUT, 3: EXIT_STOPPED, 4: EXIT_PREFLIGHT, 5: EXIT_NOT_LANDED, 6: EXIT_UNSAFE,
            7: EXIT_ASSUMPTION, 129: 129, 130: EXIT_INTERRUPTED, 143: 143}.get(code, EXIT_STOPPED)


# --- sim-vehicles ------------------------------------------------------------------------
def add_sim_vehicles_arguments(p: argparse.ArgumentParser) -> None:
    allow_negative_values(p)
    p.add_argument("n", type=int, help="number of simulated vehicles")
    p.add_argument("scenario_pos", nargs="?", metavar="SCENARIO",
                   help="place the vehicles at this scenario's robots.initial around --origin (and fly its "
                        "[vehicle], its noise), as every other command takes a scenario")
    p.add_argument("--base-port", type=int, default=14540,
                   help="vehicle k sends to 127.0.0.1:<base+k>, system id k+1 (default 14540, like PX4 SITL)")
    p.add_argument("--homes", metavar="LAT,LON,ALT[;LAT,LON,ALT...]",
                   help="one home for all, or one per vehicle separated by ';'")
    p.add_argument("--scenario", help="the same as the positional SCENARIO (the old spelling, kept for one release)")
    p.add_argument("--origin", metavar="LAT,LON,ALT", default="42.2936,-83.7101,270.0",
                   help="world origin used with --scenario (default: 42.2936,-83.7101,270)")
    p.add_argument("--vehicle-model", "--model", dest="model", metavar="FILE",
                   help="(--model: the old spelling, kept for one release) a TOML file with a [vehicle] table (formsafe identify's vehicle.toml, or a scenario); "
                        "default: the scenario's [vehicle] with --scenario when it has one, else the model "
                        "identified from real PX4 SIH data (scenarios/vehicles/px4-sih.toml)")
    p.add_argument("--ideal", action="store_true", help="ideal vehicles: velocity = setpoint at once, no wander")
    p.add_argument("--seed", type=int, default=0, help="seed of the vehicles' wander and noise (default 0)")
    p.add_argument("--sink-rate", type=float, default=0.0, help="altitude drift in m/s, positive down (default 0)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")


def run_sim_vehicles(args: argparse.Namespace) -> int:
    from .frames import FrameError, homes_for_positions
    from .sim_vehicle import SimFleet, fleet_configs

    try:
        if args.n < 1:
            raise ValueError(f"N = {args.n}: need at least one vehicle")
        if not (1 <= args.base_port and args.base_port + args.n - 1 <= 65535):
            raise ValueError(f"--base-port {args.base_port}: ports base..base+N−1 must be within 1..65535")
        if not 0 <= args.seed < 2**63:  # numpy's seeds: a negative one was a traceback
            raise ValueError(f"--seed {args.seed}: must be ≥ 0 and < 2⁶³ (a numpy.random.Generator seed)")
        if args.duration is not None and not (args.duration > 0 and args.duration < 1e7):
            raise ValueError(f"--duration {args.duration}: must be a positive number of seconds")
        homes, scenario = None, None
        if args.scenario_pos and args.scenario and args.scenario_pos != args.scenario:
            raise ValueError(f"SCENARIO {args.scenario_pos} and --scenario {args.scenario}: give one")
        args.scenario = args.scenario or args.scenario_pos
        if args.homes and args.scenario:
            raise ValueError("give --homes or --scenario, not both")
        if args.homes:
            homes = [tuple(_origin_arg(h, "--homes").__dict__.values()) for h in args.homes.split(";")]
        elif args.scenario:
            from analysis.scenario import load_scenario

            scenario = load_scenario(args.scenario)
            if scenario.n_robots != args.n:
                raise ValueError(f"--scenario {args.scenario} has {scenario.n_robots} robots, N = {args.n}")
            homes = homes_for_positions(_origin_arg(args.origin, "--origin"), scenario.initial_positions)
        model, noise = _sim_model(args, scenario)
        configs = fleet_configs(args.n, args.base_port, homes, model=model, sink_rate=args.sink_rate,
                                position_noise=noise, seed=args.seed)
    except (ValueError, FrameError) as exc:
        print(f"formsafe sim-vehicles: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    with SimFleet(configs):
        print(f"model: {configs[0].model.model} ({configs[0].model.source or 'given'}); "
              f"reported-position noise σ = {configs[0].position_noise:g} m", flush=True)
        for c in configs:
            print(f"vehicle {c.system_id - 1}: system {c.system_id}, connect with --vehicle udpin://127.0.0.1:{c.port}"
                  f" (home {c.home[0]:.7f}, {c.home[1]:.7f}, {c.home[2]:.1f})", flush=True)
        try:
            if args.duration is not None:
                time.sleep(args.duration)
            else:
                while True:
                    time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return EXIT_OK


def _sim_model(args: argparse.Namespace, scenario) -> tuple:
    """(horizontal model, reported-position noise σ) of the test vehicles (see --model)."""
    import math

    from estimation.vehicle import VehicleModel

    from .sim_vehicle import default_vehicle_model

    noise = math.sqrt(max(scenario.get("noise.sigma_x2"), scenario.get("noise.sigma_y2"))) if scenario else 0.0
    if args.ideal:
        return VehicleModel(), noise
    if args.model:
        import tomllib
        from pathlib import Path

        path = Path(args.model)
        if not path.is_file():
            raise ValueError(f"--model {path}: no such file")
        from analysis.inputfile import TOML_BYTES, UnreadableInput, parse_toml, read_text

        try:  # the bounded reader: a FIFO, /proc/self/mem, a huge or deep file is refused, not read
            table = parse_toml(read_text(path, TOML_BYTES), path).get("vehicle")
        except (UnreadableInput, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"--model {path}: cannot read it as TOML ({exc})") from None
        if not isinstance(table, dict):
            raise ValueError(f"--model {path}: no [vehicle] table")
        if "file" in table:
            from analysis.scenario import load_scenario

            return load_scenario(path).vehicle, noise
        from estimation import ConfigError

        try:
            return VehicleModel.from_dict(table), noise
        except ConfigError as exc:
            raise ValueError(f"--model {path}: {exc}") from None
    if scenario is not None and scenario.data.get("vehicle"):
        return scenario.vehicle, noise
    return default_vehicle_model(), noise


# --- px4-homes ------------------------------------------------------------------------------
def add_px4_homes_arguments(p: argparse.ArgumentParser) -> None:
    allow_negative_values(p)
    p.add_argument("scenario", help="scenario file or preset name: one PX4 instance per robot, at robots.initial")
    p.add_argument("--origin", required=True, metavar="LAT,LON,ALT",
                   help="the world origin (the same --origin as formsafe fly's)")
    p.add_argument("--build", metavar="DIR",
                   help="a PX4 build folder (e.g. PX4-Autopilot/build/px4_sitl_sih): print a script that starts "
                        "the instances there and records their PIDs")
    p.add_argument("--sim-model", "--model", dest="model", default="sihsim_quadx",
                   help="PX4_SIM_MODEL of the instances (default sihsim_quadx; --model: the old spelling, kept for "
                        "one release; not a [vehicle] model)")
    p.add_argument("--pids", default="formsafe-px4.pids", help="file the script appends the PIDs to")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key (repeatable), as for the fly that follows")


def run_px4_homes(args: argparse.Namespace) -> int:
    """PX4_HOME_LAT/LON/ALT per instance (and, with --build, the commands that start them)."""
    import shlex

    from analysis.scenario import ScenarioError, load_scenario, parse_set

    from .frames import FrameError, homes_for_positions

    try:
        scenario = load_scenario(args.scenario, parse_set(args.set or []))
        origin = _origin_arg(args.origin, "--origin")
        if args.build is not None:
            _check_px4_build(Path(args.build))
        homes = homes_for_positions(origin, scenario.initial_positions)
    except (ScenarioError, FrameError, ValueError) as exc:
        print(f"formsafe px4-homes: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    print(f"# {scenario.name}: {len(homes)} PX4 instances at robots.initial around the origin "
          f"{origin.lat},{origin.lon},{origin.alt}; instance k is MAV_SYS_ID k+1 at udpin://127.0.0.1:<14540+k>")
    for k, ((lat, lon, alt), x) in enumerate(zip(homes, scenario.initial_positions)):
        env = f"PX4_HOME_LAT={lat:.9f} PX4_HOME_LON={lon:.9f} PX4_HOME_ALT={alt:.3f}"
        print(f"# instance {k}: robot {k} at x = ({x[0]:.2f}, {x[1]:.2f}) m")
        if args.build is None:
            print(env)
            continue
        build = shlex.quote(str(Path(args.build).resolve()))
        work = f"{build}/instance_{k}"
        print(f"mkdir -p {work} && (cd {work} && PX4_SIM_MODEL={shlex.quote(args.model)} {env} "
              f"exec {build}/bin/px4 -i {k} -d {build}/etc > out.log 2> err.log) & echo $! >> {shlex.quote(args.pids)}")
    if args.build is not None:
        print(f"# stop exactly these instances (and no other px4): kill $(cat {shlex.quote(args.pids)}) && "
              f"rm {shlex.quote(args.pids)}")
    return EXIT_OK


def _origin_arg(text: str, flag: str):
    """A geodetic point given on the command line; a bad one is refused naming the flag."""
    from .frames import FrameError, GeodeticOrigin

    try:
        return GeodeticOrigin.parse(text)
    except FrameError as exc:
        raise ValueError(f"{flag} {text}: {exc}") from None


def _check_px4_build(build: Path) -> None:
    """--build must be a PX4 SITL build folder: the script runs its bin/px4 with its etc/."""
    if not build.is_dir():
        raise ValueError(f"--build {build}: no such folder (PX4 at b765769f builds into "
                         "PX4-Autopilot/build/px4_sitl_default with `make px4_sitl sihsim_quadx`)")
    for part in ("bin/px4", "etc"):
        if not (build / part).exists():
            raise ValueError(f"--build {build}: no {part} in it: not a PX4 SITL build folder (build it first: "
                             "`make px4_sitl sihsim_quadx` in PX4-Autopilot)")
