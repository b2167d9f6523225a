"""HTML reports: one run (simulation or flight log) and the demo's index page.

`write_run_report(run_dir)` works on any folder holding a log (``log/`` or the folder
itself): it recomputes the metrics from the log, draws the paper's plots next to it and
writes ``report.html``.  The same code serves simulation and flight, since both write
the format of analysis.log.
"""

from __future__ import annotations

import html
from dataclasses import dataclass

import numpy as np
from pathlib import Path
from typing import Any, Iterable

from .log import read_events, read_log, write_json_atomic, write_text_atomic
from .metrics import compute_metrics, flight_metrics
from .scenario import Scenario, validate

HEAD = """<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:system-ui,sans-serif;max-width:1320px;margin:2em auto;padding:0 1em;color:#222}}
table{{border-collapse:collapse;margin:.5em 0;display:block;max-width:100%;overflow-x:auto}}
td,th{{border:1px solid #ccc;padding:.2em .4em;text-align:left;font-size:85%;vertical-align:top}}
th{{background:#f3f3f3;font-weight:600}}img{{max-width:100%;border:1px solid #ddd;margin:.4em 0}}
.bad{{color:#b00;font-weight:bold}}.ok{{color:#070;font-weight:bold}}code{{background:#f5f5f5;padding:0 .2em}}
section{{margin-bottom:2.5em}}.grid{{display:grid;grid-template-columns:1fr 1fr;gap:.5em}}
.grid img{{margin:0}}</style></head><body>
"""


@dataclass
class RunFiles:
    """A run folder's log, scenario and metrics."""

    folder: Path
    meta: dict
    arrays: dict
    scenario: Scenario
    metrics: dict
    events: list


def find_log(folder: Path) -> Path:
    folder = Path(folder)
    for cand in (folder / "log", folder):
        if (cand / "meta.json").is_file():
            return cand
    raise FileNotFoundError(f"{folder}: no formsafe log here (expected {folder}/log/meta.json)")


def load_run(folder: Path | str) -> RunFiles:
    """Read a run folder and recompute its metrics from the log (any log: simulation or flight)."""
    folder = Path(folder)
    log_dir = find_log(folder)
    meta, arrays = read_log(log_dir)
    source = meta.get("scenario_source", "log")
    scenario = validate(meta["scenario_data"], source, Path(source).parent)
    events = read_events(log_dir) or _events_from_steps(scenario, arrays, meta)
    outcome = meta.get("outcome") or _unfinished(events)
    if meta.get("source") == "flight":  # the same metrics as `fly` wrote (every phase's distances, no truth)
        metrics = flight_metrics(scenario, meta["law"], meta["seed"], arrays, outcome)
    else:
        metrics = compute_metrics(scenario, meta["law"], meta["seed"], _formation(arrays), outcome)
    return RunFiles(folder, meta, arrays, scenario, metrics, events)


def _events_from_steps(scenario: Scenario, arrays: dict, meta: dict) -> list:
    """Violation episodes of a log written before the runtime monitor, from its per-step
    minima (steps with a true distance below d_s or a radius beyond R0 − r_a)."""
    from .metrics import violation_steps

    if not len(arrays.get("t", [])) or "outcome" in meta and "safe" in meta["outcome"]:
        return []
    p = scenario.nominal_params()
    bad = violation_steps(arrays, p.d_s, p.d_s_h, scenario.R)
    t, out = arrays["t"], []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        worst = float(np.minimum(arrays["min_dist_robot"][a:b], arrays["min_dist_human"][a:b]).min())
        msg = f"t = {t[a]:.2f}–{t[b - 1]:.2f} s: a distance below d_s (smallest {worst:.3f} m; from the log's steps)"
        out.append({"event": "violation", "phase": "end", "kind": "from steps", "robots": [], "t_start": float(t[a]),
                    "t_end": float(t[b - 1]), "worst": worst, "message": msg})
    return out


def _unfinished(events: list) -> dict:
    """The outcome of a log whose run died before writing one (killed): what its events say."""
    starts = [e for e in events if e.get("event") == "violation" and e.get("phase") == "start"]
    out = {"completed": False, "stop_reason": "unfinished log",
           "message": "the run ended without writing its outcome (killed?): this is the log up to its last flush",
           "safe": not starts, "violations": len(starts)}
    if starts:
        out["first_violation"] = starts[0].get("message")
    return out


def _formation(arrays: dict) -> dict:
    """A flight's formation phase (the simulator's arrays are all formation)."""
    if "phase" not in arrays or not len(arrays.get("t", [])):
        return arrays
    keep = arrays["phase"] == 0
    return {k: v[keep] for k, v in arrays.items()}


def run_plots(run: RunFiles) -> list[Path]:
    """Draw the paper's plots for a run into its folder (and, for a flight, the vehicles'
    status and velocities); returns the PNG paths (none for a log without steps)."""
    if not len(run.arrays.get("t", [])):
        return []
    from . import plots  # matplotlib only where a plot is drawn (1.2 s of every start otherwise)

    s = run.scenario
    law_params = s.law_params(run.meta["law"])
    f, a, ev = run.folder, run.arrays, run.events
    flight = run.meta.get("source") == "flight"
    out = [
        plots.plot_snapshots(a, run.meta, s.human_path.tasks, f / "snapshots.png",
                             s.get("workspace.r_a"), s.get("workspace.x0"), s.get("workspace.R0"),
                             position="x_hat" if flight and "x_hat" in a else "x_true",
                             faint="x_true" if flight and "x_hat" in a else None),
        plots.plot_goal_distance(a, run.meta, f / "goal_distance.png", events=ev),
        plots.plot_critical_ratio(a, run.meta, f / "critical_ratio.png", law_params.d_s, events=ev,
                                  d_s_h_robust=law_params.d_s_h),
        plots.plot_estimation_errors(a, run.meta, f / "estimation_errors.png", _bounds(run)),
    ]
    if "qp_barrier_deficit" in a and "qp_intervention" in a:
        out.append(plots.plot_qp_correction(a, run.meta, f / "qp_correction.png", ev))
    nominal = s.nominal_params()
    out.append(plots.plot_distances(a, run.meta, f / "distances.png", nominal.d_s, nominal.d_s_h, law_params.d_s,
                                    law_params.d_s_h, ev))
    if "u_cmd" in a:
        out.append(plots.plot_commands(a, run.meta, f / "commands.png", s.speed_limit, ev))
    if run.meta.get("source") == "flight" and "altitude" in a:
        out += [plots.plot_flight_status(a, run.meta, f / "flight_status.png", ev),
                plots.plot_flight_velocity(a, run.meta, f / "flight_velocity.png", ev)]
    return out


def _bounds(run: RunFiles) -> dict[str, Any]:
    """e_x, e_v to draw beside the human-estimate errors: the set-membership run's per-step
    radii from its log, the active–passive estimator's certified constants, else none."""
    kind = run.meta.get("estimators", {}).get("human")
    if kind == "set-membership" and "human_e_x" in run.arrays:
        return {"e_x": run.arrays["human_e_x"], "e_v": run.arrays["human_e_v"]}
    if kind != "active-passive":
        return {}
    from .estimators import human_bounds

    s = run.scenario
    b = human_bounds(s.data, s.human_path, s.offsets, s.get("dt"))
    return {} if b is None else {"e_x": b.e_x, "e_v": b.e_v}


def metrics_table(metrics: dict[str, Any]) -> str:
    rows = []
    for k, v in metrics.items():
        cls = ""
        if k == "safety_violations":  # judged on the number: its text "0" would read as true
            cls = ' class="bad"' if v else ' class="ok"'
        if isinstance(v, list):
            v = ", ".join(_number(x) for x in v)
        elif not isinstance(v, dict):
            v = _number(v)
        rows.append(f"<tr><th>{html.escape(k)}</th><td{cls}>{html.escape(str(v))}</td></tr>")
    return "<table>" + "".join(rows) + "</table>"


def run_section(run: RunFiles, pngs: Iterable[Path], base: Path, title: str) -> str:
    """HTML fragment for one run, image links relative to `base`."""
    m = run.metrics
    status = ("<p class='ok'>completed</p>" if m.get("completed")
              else f"<p class='bad'>stopped: {html.escape(str(m.get('stop_message')))}</p>")
    if not m.get("safe", True):
        status += (f"<p class='bad'>UNSAFE: {m.get('violation_events')} violation(s) of the safety distance; first: "
                   f"{html.escape(str(m.get('first_violation')))}</p>")
    if m.get("assumption_breaches"):
        status += (f"<p class='bad'>GUARANTEE VOID: {m['assumption_breaches']} breach(es) of an assumption or bound the "
                   f"guarantee rests on; first: {html.escape(str(m.get('first_assumption_breach')))}</p>")
    tags = [f'<img src="{html.escape(str(p.relative_to(base)))}" alt="{html.escape(p.stem)}">' for p in pngs]
    if not tags:
        status += "<p class='bad'>the log holds no steps: nothing to plot</p>"
    # snapshots full width, the two time plots side by side, the three-panel estimation plot full width
    imgs = "".join(tags[:1]) + "<div class='grid'>" + "".join(tags[1:3]) + "</div>" + "".join(tags[3:])
    wall = run.meta.get("outcome", {}).get("wall_time_s")
    extra = f"<p>wall time {wall:.1f} s</p>" if isinstance(wall, (int, float)) else ""
    return (f"<section><h2>{html.escape(title)}</h2>{flight_header(run)}"
            f"<p>{html.escape(run.scenario.data.get('description', ''))}</p>"
            f"{status}{extra}{imgs}{bounds_table(m.get('bounds') or {})}{events_table(run.events)}"
            f"<details><summary>metrics.json</summary>{metrics_table(m)}</details></section>")


def flight_header(run: RunFiles) -> str:
    """What a flight's report says first: that it is a flight, which vehicles (URL, system id),
    the origin of the world frame, the leader, and predict's verdict when `predict` ran."""
    meta = run.meta
    if meta.get("source") != "flight":
        return ""
    opts = meta.get("flight_options") or {}
    vehicles = "; ".join(f"robot {i}: system id {v.get('system_id')} at {v.get('url')}"
                         for i, v in enumerate(meta.get("vehicles") or []))
    origin = opts.get("origin")
    where = (f"origin {', '.join(f'{x:g}' for x in origin)} (lat, lon, alt)" if origin
             else f"frame {opts.get('frame', '?')} (origin: vehicle 0's home)")
    parts = [f"<p class='ok'>A flight (formsafe fly), not a simulation: {len(meta.get('vehicles') or [])} vehicles "
             f"— {html.escape(vehicles)}; {html.escape(where)}; leader {html.escape(str(meta.get('leader')))}. "
             "Trajectories are the filtered estimates, the raw telemetry faint beneath them.</p>"]
    predict = run.folder / "predict.json"
    if predict.is_file():
        import json

        verdict = json.loads(predict.read_text()).get("predicted")
        parts.append(f"<p>Does the simulator predict this flight? <b>{'yes' if verdict else 'no'}</b> "
                     "(<a href='predict.md'>predict.md</a>, <a href='predict.json'>predict.json</a>)</p>")
    return "".join(parts)


def bounds_table(bounds: dict[str, Any]) -> str:
    """Each bound the run's guarantee rests on beside the largest value measured for what it bounds
    (analysis.monitor.AssumptionWatch): the share of steps it held, the worst ratio, breached or not."""
    if not bounds:
        return ""
    rows = []
    for name, b in bounds.items():
        bad = b.get("breached")
        held = b.get("held_fraction")
        rows.append(f"<tr><td>{html.escape(name)}</td><td>{html.escape(str(b.get('what')))}</td>"
                    f"<td>{_number(b.get('max_measured'))}</td><td>{_number(b.get('bound_at_max'))}</td>"
                    f"<td>{html.escape(str(b.get('unit')))}</td>"
                    f"<td>{'—' if held is None else f'{held:.2%}'}</td>"
                    f"<td class='{'bad' if bad else 'ok'}'>{'breached' if bad else 'held'}</td></tr>")
    return ("<h3>bounds beside what they bound</h3><table><tr><th>bound</th><th>what</th><th>largest measured</th>"
            "<th>bound then</th><th>unit</th><th>steps within</th><th>verdict</th></tr>" + "".join(rows) + "</table>")


def events_table(events: list) -> str:
    """The run's events (violations with what the estimates said, assumption breaches, deadlocks,
    failsafes)."""
    rows = []
    for e in events:
        if e.get("event") in ("violation", "assumption") and e.get("phase") == "start":
            continue  # an episode shows once, when it ended (with its worst value)
        kind = e.get("kind") or e.get("bound") or e.get("event")
        rows.append(f"<tr><td>{html.escape(str(e.get('event')))}</td><td>{html.escape(str(kind))}</td>"
                    f"<td>{html.escape(str(e.get('message', '')))}</td></tr>")
    open_ = [e for e in events if e.get("event") == "violation" and e.get("phase") == "start" and not any(
        f.get("phase") == "end" and f.get("t_start") == e.get("t_start") and f.get("robots") == e.get("robots")
        for f in events)]
    rows += [f"<tr><td>violation</td><td>{html.escape(str(e.get('kind')))}</td>"
             f"<td>{html.escape(str(e.get('message', '')))} (episode still open when the log ends)</td></tr>"
             for e in open_]
    if not rows:
        return "<p class='ok'>no events: no violation of d_s or W_c, no assumption breach, no deadlock</p>"
    return ("<h3>events</h3><table><tr><th>event</th><th>kind</th><th>what</th></tr>" + "".join(rows)
            + "</table>")


# The headline metrics of a run (metrics.json keys) with the column titles a reader sees.
SUMMARY_COLUMNS = (
    ("completed", "completed"), ("min_interrobot_distance", "min d robot–robot [m]"),
    ("min_human_distance", "min d robot–human [m]"), ("max_critical_ratio", "max critical ratio"),
    ("max_radius", "max ‖x_i − x0‖ [m]"), ("mean_goal_error_last_20pct", "goal error, last 20 % [m]"),
    ("safety_violations", "violation steps"), ("max_own_estimation_error", "max own-position error [m]"),
    ("max_human_position_error", "max e_x [m]"), ("max_human_velocity_error", "max e_v [m/s]"),
    ("margin_held_fraction", "margin held (share of steps)"), ("assumption_breaches", "assumption breaches"),
    ("real_time_factor", "× real time"))
SUMMARY_KEYS = tuple(key for key, _ in SUMMARY_COLUMNS)


def summary_table(runs: list[tuple[str, RunFiles]]) -> str:
    """One row per run with the headline metrics."""
    # data-key: the metrics.json key behind each column, for tools that read the page
    head = "<th>run</th>" + "".join(f'<th data-key="{k}">{html.escape(label)}</th>' for k, label in SUMMARY_COLUMNS)
    rows = []
    for title, run in runs:
        cells = []
        rho1 = run.scenario.rho1
        for k in SUMMARY_KEYS:
            v = run.metrics.get(k)
            text = _number(v)
            bad = (k == "safety_violations" and v) or (k == "completed" and not v)
            if k == "max_own_estimation_error" and isinstance(v, float) and v > rho1:
                bad, text = True, f"{text} > ρ₁ = {rho1:.3g}"  # the own-position margin did not hold
            cells.append(f"<td{' class=bad' if bad else ''}>{html.escape(text)}</td>")
        rows.append(f"<tr><td>{html.escape(title)}</td>{''.join(cells)}</tr>")
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def _number(v: Any) -> str:
    """A cell: floats at 4 significant digits, booleans as yes/no, None as a dash."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "—" if v is None else str(v)


def page(title: str, body: str) -> str:
    return HEAD.format(title=html.escape(title)) + f"<h1>{html.escape(title)}</h1>" + body + "</body></html>"


def write_run_report(folder: Path | str | RunFiles, out_dir: Path | str | None = None, progress: Any = False) -> Path:
    """metrics.json, the plots and report.html for a run or flight log folder (or a run
    already loaded), written into the folder itself or into out_dir (a read-only folder,
    e.g. shared recordings, is refused).  progress (`analysis.progress`): a bar or a line per
    stage (log and metrics, plots, page)."""
    from .progress import progress_bar, stage as _stage

    bar = progress_bar(progress, 3, f"report {Path(getattr(folder, 'folder', folder))}", "stage")
    run = folder if isinstance(folder, RunFiles) else load_run(folder)
    if out_dir is not None:
        run.folder = Path(out_dir)
        run.folder.mkdir(parents=True, exist_ok=True)
    check_writable(run.folder)
    _stage(bar, "log read, metrics computed")
    pngs = run_plots(run)
    _stage(bar, f"{len(pngs)} plots drawn")
    write_json_atomic(run.folder / "metrics.json", run.metrics)
    out = run.folder / "report.html"
    title = f"formsafe report — {run.scenario.name}, law {run.meta['law']}"
    write_text_atomic(out, page(title, run_section(run, pngs, run.folder, f"{run.scenario.name} ({run.meta['law']})")))
    _stage(bar, "report.html written")
    if bar is not None:
        bar.close()
    return out



class ReadOnlyFolder(ValueError):
    """Results would be written into a folder marked read-only (names it; use --out)."""


def check_writable(folder: Path) -> None:
    """Refuse a folder whose mode has no owner-write bit, even for root (who could write
    anyway): recordings handed out read-only must not get metrics.json rewritten."""
    import stat

    mode = Path(folder).stat().st_mode
    if not mode & stat.S_IWUSR:
        raise ReadOnlyFolder(f"{folder} is read-only: give --out DIR")
