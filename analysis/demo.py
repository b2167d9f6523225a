"""`formsafe demo`: the paper's figures reproduced (OUT/paper/, `analysis.paper_figures`), the
paper's scenarios and the consistent variant, PX4-vehicle runs, the QP comparison on the
crossing preset, certification and a small campaign, with an index.html that shows them.  Other parts of formsafe add sections
(see `SECTIONS`): each is a function (out_dir, progress, quick) -> HTML fragment, and a section
that fails is shown as failed instead of hiding the rest of the page.

``quick`` (`formsafe demo --quick`) runs the same sections, the same code paths, on shorter
runs: QUICK_DURATION seconds of simulated time per run, one comparison seed, QUICK_TRIALS
campaign trials, and the certification of paper-sim-consistent alone on 1-m cells.  A smoke test of the whole
page (the tests run it once per session); its numbers are not the paper's.
"""

from __future__ import annotations

import html
import os
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

from .log import write_text_atomic
from .progress import progress_bar
from .report import load_run, page, run_plots, run_section, summary_table
from .scenario import load_scenario
from .simulate import simulate

DEMO_SCENARIOS = ("paper-sim", "paper-sim-consistent", "paper-experiment")
SHOWN_REASONS = 6     # certification reasons on the index page; the rest are counted and linked
COMPARE_SCENARIO = "crossing"  # the preset where the QP filter's barrier rows bind
Section = Callable[[Path, bool, bool], str]
QUICK_DURATION = 6.0   # s of simulated time per run with --quick
QUICK_TRIALS = 2       # campaign trials per estimator choice with --quick


def _short(quick: bool) -> dict:
    """Scenario overrides of the quick mode (none otherwise)."""
    return {"duration": QUICK_DURATION} if quick else {}


def simulation_section(out_dir: Path, progress: bool, quick: bool = False) -> str:
    """Both scenarios under the nominal law (15) (perfect knowledge) and the robust law (27)."""
    parts, runs = [], []
    for name in DEMO_SCENARIOS:
        scenario = load_scenario(name, _short(quick))
        for law in ("nominal", scenario.get("law")):
            run_dir = out_dir / name / law
            simulate(scenario, law=law, out_dir=run_dir, progress=progress)
            run = load_run(run_dir)
            runs.append((f"{name} — {law}", run))
            parts.append(run_section(run, run_plots(run), out_dir, f"{name} — law {law}"))
    return "<h2>Closed-loop simulations</h2>" + summary_table(runs) + "".join(parts)


def vehicle_section(out_dir: Path, progress: bool, quick: bool = False) -> str:
    """PX4 vehicles (the model identified from PX4 SIH data): the paper's filter (26) against
    the vehicle-model filter on paper-sim-consistent, and paper-sim-px4 built for that vehicle."""
    px4 = {"vehicle.file": "vehicles/px4-sih.toml"}
    cases = [("paper-sim-consistent, PX4 vehicle, (26) as printed", "paper-sim-consistent",
              {**px4, "estimation.kalman.prediction": "command"}),
             ("paper-sim-consistent, PX4 vehicle, vehicle-model filter", "paper-sim-consistent", px4),
             ("paper-sim-px4 (lag-aware margins, gain 5)", "paper-sim-px4", {})]
    runs, parts = [], []
    for k, (title, name, over) in enumerate(cases):
        run_dir = out_dir / "px4" / f"case{k}"
        simulate(load_scenario(name, {**over, **_short(quick)}), out_dir=run_dir, progress=progress)
        run = load_run(run_dir)
        runs.append((title, run))
        if k == len(cases) - 1:
            parts.append(run_section(run, run_plots(run), out_dir, title))
    return ("<section><h2>PX4 vehicles: the model identified from PX4 SIH data</h2><p>The vehicle lags its "
            "setpoint (dead time 0.17–0.20 s, a fast and a slow mode) and PX4's velocity estimate wanders "
            "(0.14–0.29 m/s): the paper's filter, which assumes the robot executes its command, drifts by metres; "
            "the vehicle-model filter stays within its bound.</p>" + summary_table(runs) + "</section>"
            + "".join(parts))


def compare_section(out_dir: Path, progress: bool, quick: bool = False) -> str:
    """The robust gradient law against the QP-filtered laws on the same seeds (formsafe compare)."""
    from .compare import compare, markdown_table

    scenario = load_scenario(COMPARE_SCENARIO, _short(quick))
    base = int(scenario.get("seed"))
    folder = out_dir / "compare"
    seeds = [base] if quick else [base, base + 1]
    result = compare(scenario, ["robust", "robust+qp", "qp"], seeds, folder, progress=progress)
    rows = markdown_table(result)
    return (f"<section><h2>QP safety filter against the gradient law ({COMPARE_SCENARIO}, {len(seeds)} "
            f"seed{'s' if len(seeds) > 1 else ''})</h2><p>{html.escape(scenario.data.get('description', ''))}: "
            "on the paper presets no barrier row of the filter ever binds (robust+qp equals robust), so the "
            "comparison runs where it does; 'barrier-active fraction' counts the steps where a barrier row, not "
            "the speed limit, changes the command.</p>"
            f"{markdown_to_html(rows)}<img src='compare/compare.png' alt='compare'>"
            "<p><a href='compare/compare.json'>compare.json</a> · <a href='compare/compare.md'>compare.md</a></p>"
            "</section>")


def markdown_to_html(text: str) -> str:
    """A Markdown table (compare.md) as an HTML table; other lines as paragraphs."""
    out, rows = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(set(c) <= set("-: ") for c in cells):
                rows.append(cells)
            continue
        if rows:
            out.append(_table(rows))
            rows = []
        if line.strip():
            out.append(f"<p>{html.escape(line.lstrip('# '))}</p>")
    if rows:
        out.append(_table(rows))
    return "".join(out)


def _table(rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c.replace('**', ''))}</td>" for c in r) + "</tr>"
                   for r in rows[1:])
    return f"<table><tr>{head}</tr>{body}</table>"


def paper_section(out_dir: Path, progress: bool, quick: bool = False) -> str:
    """The paper's Section V figures (Fig. 2, 3, 5–8) reproduced in OUT/paper/, beside its claims."""
    from .paper_figures import write_paper_figures

    return write_paper_figures(out_dir, quick, progress)


def certify_section(out_dir: Path, progress: bool, quick: bool = False) -> str:
    """`formsafe certify` of the paper scenario and the consistent variant."""
    from .certify.certify import certify, default_human_positions
    from .certify.report import write_certificate, write_report
    from .certify.verify import Resolution

    # quick: 1-m cells and a small budget (the certificate's grid is coarse, its logic the same)
    resolution = Resolution(cell=1.0, initial=2.0, max_boxes=2000) if quick else Resolution()

    parts = ["<section><h2>Offline certification</h2><table><tr><th>scenario</th><th>verdict</th>"
             "<th>reasons</th><th>files</th></tr>"]
    # quick: the consistent variant alone (each certification costs ~15 s even on the coarse grid,
    # most of it the critical-point search from the unproved cells)
    for name in ("paper-sim-consistent",) if quick else DEMO_SCENARIOS:
        scenario = load_scenario(name, _short(quick))
        # as `formsafe certify --start-only`: the human at its start (the certificate's scope says so)
        cert = certify(scenario, resolution=resolution, human_positions=default_human_positions(scenario)[:1],
                       bar=progress, human_source="the start only (the demo's scope)")
        folder = out_dir / "certify" / name
        write_certificate(cert, folder)
        write_report(cert, folder)
        v = cert["verdict"]
        verdict = "<span class='ok'>CERTIFIED</span>" if v["certified"] else "<span class='bad'>NOT CERTIFIABLE</span>"
        shown = v["reasons"][:SHOWN_REASONS]
        more = len(v["reasons"]) - len(shown)
        reasons = "<br>".join(html.escape(r) for r in shown) + (
            f"<br>… {more} more (<a href='certify/{name}/report.html'>report.html</a>)" if more else "")
        parts.append(f"<tr><td>{name}</td><td>{verdict}</td><td>{reasons}</td><td>"
                     f"<a href='certify/{name}/report.html'>report.html</a> · "
                     f"<a href='certify/{name}/certificate.json'>certificate.json</a></td></tr>")
    return "".join(parts) + "</table></section>"


def campaign_section(out_dir: Path, progress: bool, quick: bool = False) -> str:
    """A small Monte Carlo campaign (formsafe campaign) with its summary page."""
    from .campaign import demo_section

    if quick:
        return demo_section(out_dir, progress, trials=QUICK_TRIALS, duration=QUICK_DURATION)
    return demo_section(out_dir, progress)


SECTIONS: list[tuple[str, Section]] = [("paper", paper_section), ("simulation", simulation_section),
                                       ("vehicle", vehicle_section),
                                       ("compare", compare_section), ("certify", certify_section),
                                       ("campaign", campaign_section)]


def run_demo(out_dir: Path | str, progress: bool = True, workers: int | None = None,
             quick: bool = False) -> tuple[Path, list[str]]:
    """Run every section and write out_dir/index.html, rewritten as each section finishes (so
    finished sections survive an interruption).  Sections run in parallel processes (one
    per core by default); a failed section is shown as failed.  ``quick``: the short runs of
    the module docstring.  Returns the page and the names of the failed sections."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    workers = workers or min(len(SECTIONS), os.cpu_count() or 1)
    bodies: dict[str, str] = {}
    failed: list[str] = []
    bar = progress_bar(progress, len(SECTIONS), "demo", "section", leave=True)
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_run_section, name, out_dir, quick): name for name, _ in SECTIONS}
        for future in as_completed(futures):
            name = futures[future]
            ok, body = future.result()
            bodies[name] = body
            if not ok:
                failed.append(name)
            if bar is not None:
                bar.set_postfix_str(f"{name} {'done' if ok else 'FAILED'}")
                bar.update(1)
            ordered = "".join(bodies[n] for n, _ in SECTIONS if n in bodies)
            write_text_atomic(out_dir / "index.html", page("formsafe demo", _intro() + ordered))
    if bar is not None:
        bar.close()
    return out_dir / "index.html", failed


def _run_section(name: str, out_dir: Path, quick: bool = False) -> tuple[bool, str]:
    section = dict(SECTIONS)[name]
    try:
        return True, section(out_dir, False, quick)
    except Exception as exc:  # a failed section is reported on the page, the rest still runs
        return False, (f"<section><h2>{html.escape(name)}</h2><p class='bad'>failed: {html.escape(str(exc))}</p>"
                       f"<pre>{html.escape(traceback.format_exc())}</pre></section>")


def _intro() -> str:
    return ("<p>Robust leader–follower formation control around a human leader "
            "(the paper's Sections III–V). First the paper's own figures reproduced (OUT/paper/fig2.png … "
            "fig8.png, with the paper's captions and a table of its claims beside our numbers); then each run: "
            "snapshots with task locations, distance to goal, critical safety ratio, estimation errors, "
            "metrics.</p>")
