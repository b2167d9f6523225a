"""The demo page's campaign section: a small campaign (nominal vs robust on the consistent
variant, 10 trials each, in this process: about 10–20 s) and a link to its summary.html."""

from __future__ import annotations

import html
import shutil
from pathlib import Path

from ..scenario import load_scenario
from .runner import run
from .spec import plan_campaign

DEMO_SCENARIO, DEMO_TRIALS, DEMO_SEED, DEMO_DURATION = "paper-sim-consistent", 10, 0, 30.0
# (folder, title, own-position estimator, human estimator): the paper's architecture, then the
# same robust law on raw measurements, to show what the estimators buy.
DEMO_CAMPAIGNS = (("paper-estimators", "Kalman filter (26) + active–passive estimator (17)–(23)", None, None),
                  ("raw-measurements", "raw measurements as estimates", "measurement", "measurement"))


def demo_section(out_dir: Path, progress: bool, trials: int = DEMO_TRIALS, duration: float = DEMO_DURATION) -> str:
    """Two small campaigns of the robust law (27) into out_dir/campaign/<name>: with the
    scenario's estimators and with raw measurements; returns the HTML fragment.  ``trials`` and
    ``duration`` shrink it further for `formsafe demo --quick`."""
    parts = [f"<section><h2>Monte Carlo campaign</h2><p>{trials} trials of the robust law on {DEMO_SCENARIO} "
             f"(duration shortened to {duration:.0f} s) per estimator choice. Safe = completed with no true "
             "violation of d_s or of W_c; a run that left the barriers' domain counts as not safe. "
             "Clopper–Pearson 95 % intervals, beside the paper's 99.73 %.</p><table><tr><th>estimators</th>"
             "<th>safe</th><th>95 % CI</th><th>stopped early</th><th>margin held every step</th><th>errors</th>"
             "<th>summary</th></tr>"]
    for name, title, own, human in DEMO_CAMPAIGNS:
        folder = Path(out_dir) / "campaign" / name
        if folder.exists():
            shutil.rmtree(folder)  # the demo is rebuilt from scratch each time
        short = {"duration": duration}
        spec = plan_campaign(load_scenario(DEMO_SCENARIO, short), trials, ["robust"], seed=DEMO_SEED,
                             own_estimator=own, human_estimator=human, set_overrides=short)
        result = run(spec, folder, workers=0, progress=progress)
        link = result.files["html"].relative_to(Path(out_dir)).as_posix()
        for g in result.statistics:
            if not g["safety"]["n"]:
                continue
            parts.append(
                f"<tr><td>{html.escape(title)}</td><td>{g['safety']['k']}/{g['safety']['n']}</td>"
                f"<td>{_interval(g['safety'])}</td>"
                f"<td>{sum(g['stopped_early'].values())}</td>"
                f"<td>{g['margin_every_step']['k']}/{g['margin_every_step']['n']}</td><td>{g['errors']}</td>"
                f"<td><a href='{html.escape(link)}'>summary.html</a></td></tr>")
    parts.append(f"</table><p>A real campaign: <code>formsafe campaign {DEMO_SCENARIO} --trials 1000 --laws "
                 "nominal robust --out campaign</code></p></section>")
    return "".join(parts)


def _interval(p: dict) -> str:
    """The 95 % interval of a group, or why none is claimed (a deterministic group: one run)."""
    if p["ci95"] is None:
        return "one deterministic run: no interval"
    return f"[{p['ci95'][0]:.3f}, {p['ci95'][1]:.3f}]"
