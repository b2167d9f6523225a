"""summary.json, summary.md, summary.html and the plots of a campaign folder.

The statistics are those of `analysis.campaign.stats`; the Markdown and HTML show one
row per law and sweep point, the failed trials with their error and seed, and the
command that reproduces a trial.
"""

from __future__ import annotations

import html
import math
import shlex
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from .. import __version__  # noqa: E402
from ..log import write_json_atomic  # noqa: E402
from ..log import write_text_atomic  # noqa: E402
from ..report import page  # noqa: E402
from .spec import CampaignSpec  # noqa: E402
from .stats import PAPER_PROBABILITY, group_statistics  # noqa: E402
from .trial import STATUS_ERROR  # noqa: E402

# (row column, x-axis label, plot title)
HIST_METRICS = (("min_distance", "min true distance to a robot or the human [m]", "minimum distance per trial"),
                ("max_critical_ratio", "max critical ratio d_s(law) / d (Fig. 3)", "maximum critical ratio per trial"),
                ("goal_error", "mean goal error over the last 20 % [m]", "goal error per trial"))
MAX_LISTED = 50


def write_summary(spec: CampaignSpec, rows: list[dict[str, Any]], out_dir: Path,
                  interrupted: str | None = None) -> tuple[list[dict], dict[str, Path]]:
    """Compute the statistics and write every summary file; returns (statistics, files).
    interrupted: what stopped the campaign ("Ctrl-C", "SIGTERM", ...): the summary then
    covers the finished trials only and says so."""
    out_dir = Path(out_dir)
    groups = group_statistics(spec, rows)
    files = {"json": out_dir / "summary.json", "md": out_dir / "summary.md", "html": out_dir / "summary.html"}
    plots = write_plots(spec, groups, rows, out_dir)
    failed = [_failure(r) for r in rows if r["status"] == STATUS_ERROR]
    total = spec.planned
    doc = {"formsafe_version": __version__, "campaign": {k: v for k, v in spec.to_json().items()
                                                         if k != "scenario_data"},
           "planned_trials": total, "stored_trials": len(rows), "complete": len(rows) == total,
           "interrupted": interrupted,
           "failed_trials": len(failed), "groups": groups, "failures": failed,
           "reproduce": reproduce_command(spec, "<law>", "<seed>", {}),
           "plots": {k: str(p.name) for k, p in plots.items()}}
    write_json_atomic(files["json"], doc)
    write_text_atomic(files["md"], markdown(spec, doc))
    write_text_atomic(files["html"], page(f"formsafe campaign — {spec.scenario.name}", html_body(spec, doc, plots)))
    return groups, {**files, **plots}


def _failure(r: dict[str, Any]) -> dict[str, Any]:
    return {k: r.get(k) for k in ("trial_id", "law", "point", "trial", "seed", "error_type", "error")}


def reproduce_command(spec: CampaignSpec, law: str, seed: Any, overrides: dict[str, Any]) -> str:
    """The `formsafe simulate` command that reruns one trial (with the campaign's --set too)."""
    sets = {**dict(spec.set_overrides), **overrides}
    parts = ["formsafe", "simulate", spec.scenario.source, "--law", str(law), "--seed", str(seed), "--out", "run"]
    if spec.own_estimator:
        parts += ["--own-estimator", spec.own_estimator]
    if spec.human_estimator:
        parts += ["--estimator", spec.human_estimator]
    for k, v in sets.items():
        parts += ["--set", f"{k}={_toml(v)}"]
    return " ".join(shlex.quote(p) if not p.startswith("<") else p for p in parts)


def _toml(v: Any) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return str(v).lower()
    return repr(v) if not isinstance(v, list) else "[" + ", ".join(_toml(x) for x in v) + "]"


# --- text ------------------------------------------------------------------------------
def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if math.isfinite(v) else str(v)
    return str(v)


def _ci(p: dict[str, Any]) -> str:
    if not p["n"]:
        return "—"
    if p["ci95"] is None:  # a deterministic group: one run, no interval claimed
        return f"one deterministic run: {'safe' if p['k'] else 'NOT safe'} (no interval)"
    lo, hi = p["ci95"]
    if p["errors"]:  # no point estimate over a sample the errors may have biased (see stats)
        return f"not claimed: {p['errors']} error(s); [{lo:.4f}, {hi:.4f}] over their outcomes"
    return f"{p['p']:.4f} [{lo:.4f}, {hi:.4f}]"


def _cell(text: str) -> str:
    """A Markdown table cell: a trial id (law|point|index) holds the column separator."""
    return text.replace("|", "\\|")


def _count(p: dict[str, Any]) -> str:
    return f"{p['k']}/{p['n']}" + (f" ({p['errors']} error(s) among the {p['n']})" if p["errors"] else "")


def _row_cells(g: dict[str, Any]) -> list[str]:
    d = g["distributions"]
    stops = ", ".join(f"{k} {v}" for k, v in g["stopped_early"].items()) or "0"
    return [g["law"], g["label"], f"{g['estimators']['own']}/{g['estimators']['human']}",
            f"{g['runs']}/{g['planned']}", str(g["errors"]), stops,
            _count(g["safety"]), _ci(g["safety"]), g["safety"]["verdict"] or "—",
            _ci(g["margin_every_step"]), _count(g["assumptions_held"]),
            f"{_fmt(g['margin_per_step_mean'], 6)} (raw {_fmt(g['margin_per_sample_measurement'], 6)})",
            _fmt(d["min_distance"].get("q01")), _fmt(d["min_distance"].get("q00")),
            _fmt(d["max_critical_ratio"].get("q50")), _fmt(d["max_critical_ratio"].get("q99")),
            _fmt(d["goal_error"].get("q50"))]


HEADERS = ["law", "sweep point", "estimators own/human", "runs", "errors", "stopped early", "safe",
           "P(safe) [95 % CI]", f"vs {PAPER_PROBABILITY}", "P(margin every step) [95 % CI]", "assumptions held",
           "per-step margin fraction (raw-measurement probability)", "min dist q01 [m]", "min dist min [m]",
           "crit. ratio median [1]", "crit. ratio q99 [1]", "goal error median [m]"]

NOTES = [
    "Safe: the run completed and no step had a true robot-robot or robot-human distance below d_s, "
    "or a robot at ‖x_i − x0‖ ≥ R0 − r_a (no violation step). A run that stopped early "
    "(its estimates left the barriers' domain, or it became stiff) counts as NOT safe.",
    "Intervals: Clopper-Pearson (exact) 95 %. The paper's 99.73 % (Theorem 4, robust law under "
    "Assumptions 1-4): 'below' = the whole interval lies under it, 'above' = over it, else 'consistent'.",
    "Assumptions held: trials in which the runtime assurance found no breach of an assumption the robust "
    "guarantee rests on (sensing connectivity, the speed limit, ρ₁, ρ_track, e_x, e_v, the own filter's "
    "consistency; see analysis.monitor). A safe trial with a breach was safe without Theorem 4's warrant.",
    "Margin: ‖x_i − x̂_i‖ ≤ ρ₁ at every logged step of the run (Lemma 3 along a run). The raw-measurement "
    "probability is P(‖ε‖ ≤ ρ₁) for one sample ε ~ N(0, Σ_ε) in 2-D; Lemma 3's 99.73 % is per coordinate.",
]
ERROR_NOTE = ("{e} trial(s) raised an error (listed below): they have no outcome, so no P(safe) is claimed over "
              "the completed trials alone. n counts them; the interval's lower end counts every error as unsafe, "
              "its upper end every error as safe, and the verdict holds whatever they would have been. "
              "The distributions are over the completed trials only.")
DETERMINISTIC_NOTE = ("{groups}: estimators truth/truth and a vehicle without wander or noise, so no random draw "
                      "reaches the law: every trial would be the same run, so it ran once (n = 1) and no "
                      "interval or verdict against the paper's 99.73 % is claimed for it.")


def notes(doc: dict[str, Any]) -> list[str]:
    """The notes under the table: the fixed ones, and those that hold for this campaign only."""
    out = list(NOTES)
    errors = sum(g["errors"] for g in doc["groups"])
    if errors:
        out.append(ERROR_NOTE.format(e=errors))
    same = [g["law"] + ("" if g["label"] == "(base)" else f" @ {g['label']}") for g in doc["groups"]
            if g["deterministic"]]
    if same:
        out.append(DETERMINISTIC_NOTE.format(groups="Law " + "; ".join(same)))
    return out


def markdown(spec: CampaignSpec, doc: dict[str, Any]) -> str:
    lines = [f"# formsafe campaign — {spec.scenario.name}", "",
             f"- scenario: `{spec.scenario.source}` (sha256 {spec.scenario.digest()[:12]}), formsafe {__version__}",
             f"- laws: {', '.join(spec.laws)}; trials per law and point: {spec.trials} (a deterministic group: 1); "
             f"campaign seed {spec.seed}"
             f"{' (paired: every law sees the same noise)' if spec.paired else ''}",
             f"- sweep: {', '.join(f'{k} = {list(v)}' for k, v in spec.sweep) or 'none'}",
             f"- stored {doc['stored_trials']} of {doc['planned_trials']} trials"
             f"{'' if doc['complete'] else ' (INCOMPLETE: run again with --resume)'}, "
             f"failed {doc['failed_trials']}"
             + (f"; INTERRUPTED ({doc['interrupted']}): a partial summary of the finished trials"
                if doc.get("interrupted") else ""), "",
             "| " + " | ".join(HEADERS) + " |", "|" + "---|" * len(HEADERS)]
    lines += ["| " + " | ".join(_row_cells(g)) + " |" for g in doc["groups"]]
    lines += ["", "## Notes", ""] + [f"- {n}" for n in notes(doc)]
    if doc["failures"]:
        lines += ["", f"## Failed trials ({len(doc['failures'])})", "", "| trial | seed | error |", "|---|---|---|"]
        lines += [f"| {_cell(f['trial_id'])} | {f['seed']} | {f['error_type']}: "
                  f"{_cell((f['error'] or '').splitlines()[0][:200])} |"
                  for f in doc["failures"][:MAX_LISTED]]
    lines += ["", "Reproduce a trial: `" + doc["reproduce"] + "` (seed and law from the results store; add the "
              "sweep point's keys with --set)", ""]
    return "\n".join(lines)


def html_body(spec: CampaignSpec, doc: dict[str, Any], plots: dict[str, Path]) -> str:
    md = markdown(spec, doc).split("\n")
    intro = "".join(f"<li>{html.escape(x[2:])}</li>" for x in md[2:7] if x.startswith("- "))
    head = "".join(f"<th>{html.escape(h)}</th>" for h in HEADERS)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in _row_cells(g)) + "</tr>"
                   for g in doc["groups"])
    items = "".join(f"<li>{html.escape(n)}</li>" for n in notes(doc))
    imgs = "".join(f'<img src="{html.escape(p.name)}" alt="{html.escape(k)}">' for k, p in plots.items())
    fails = ""
    if doc["failures"]:
        frows = "".join(f"<tr><td>{html.escape(f['trial_id'])}</td><td>{f['seed']}</td><td>"
                        f"{html.escape(str(f['error_type']))}: {html.escape((f['error'] or '')[:300])}</td></tr>"
                        for f in doc["failures"][:MAX_LISTED])
        fails = (f"<h2 class='bad'>Failed trials ({len(doc['failures'])})</h2><table><tr><th>trial</th>"
                 f"<th>seed</th><th>error</th></tr>{frows}</table>")
    return (f"<ul>{intro}</ul><table><tr>{head}</tr>{body}</table><ul>{items}</ul>{imgs}{fails}"
            f"<p>Reproduce a trial: <code>{html.escape(doc['reproduce'])}</code>; results: "
            f"<code>results/*.parquet</code>, <a href='summary.json'>summary.json</a>, "
            f"<a href='summary.md'>summary.md</a>.</p>")


# --- plots -----------------------------------------------------------------------------
def _save(fig: Any, path: Path) -> Path:
    tmp = path.with_name(f".tmp-{path.name}")
    fig.savefig(tmp, dpi=100, bbox_inches="tight", format="png")
    plt.close(fig)
    tmp.replace(path)
    return path


def write_plots(spec: CampaignSpec, groups: list[dict], rows: list[dict], out_dir: Path) -> dict[str, Path]:
    setup = estimator_setup(groups)
    out = {"p_safe": _plot_p_safe(spec, groups, setup, out_dir / "p_safe.png")}
    for name, label, title in HIST_METRICS:
        out[name] = _plot_hist(spec, rows, name, label, f"{spec.scenario.name}: {title}\n{setup}",
                               out_dir / f"{name}.png")
        out[f"{name}_cdf"] = _plot_cdf(spec, rows, name, label, f"{spec.scenario.name}: {title}\n{setup}",
                                       out_dir / f"{name}_cdf.png")
    return out


def estimator_setup(groups: list[dict]) -> str:
    """Which estimators each law ran with, e.g. "estimators (own/human): nominal truth/truth,
    robust kalman/active_passive" (two campaigns of one law differ here, so their plots do)."""
    per_law: dict[str, set[str]] = {}
    for g in groups:
        per_law.setdefault(g["law"], set()).add(f"{g['estimators']['own']}/{g['estimators']['human']}")
    return "estimators (own/human): " + ", ".join(f"{law} {' | '.join(sorted(v))}" for law, v in per_law.items())


def _numeric_sweep(spec: CampaignSpec) -> bool:
    return len(spec.sweep) == 1 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                        for v in spec.sweep[0][1])


def _span(spec: CampaignSpec) -> float:
    values = [float(v) for v in spec.sweep[0][1]]
    return (max(values) - min(values)) or 1.0


def _plot_p_safe(spec: CampaignSpec, groups: list[dict], setup: str, path: Path) -> Path:
    """P(safe) with its Clopper–Pearson interval against each sweep value (or point), one
    colour per law; a deterministic group is its one run (a hollow marker, no interval);
    the axis zoomed to the data and the paper's 99.73 %."""
    fig, ax = plt.subplots(figsize=(7, 3.8))
    numeric = _numeric_sweep(spec)
    shown: list[float] = [PAPER_PROBABILITY, 1.0]
    for j, law in enumerate(spec.laws):
        gs = [g for g in groups if g["law"] == law and g["safety"]["n"]]
        if not gs:
            continue
        # laws side by side, not on top of each other (equal probabilities would hide one)
        shift = j - (len(spec.laws) - 1) / 2
        x = (np.array([g["overrides"][spec.sweep[0][0]] for g in gs], float) + 0.015 * _span(spec) * shift
             if numeric else np.array([g["point"] for g in gs], float) + 0.12 * shift)
        once = np.array([g["safety"]["ci95"] is None for g in gs])
        k_n = np.array([g["safety"]["k"] / g["safety"]["n"] for g in gs])
        lo = np.array([k if o else g["safety"]["ci95"][0] for g, k, o in zip(gs, k_n, once)])
        hi = np.array([k if o else g["safety"]["ci95"][1] for g, k, o in zip(gs, k_n, once)])
        p = np.array([np.nan if g["safety"]["p"] is None else g["safety"]["p"] for g in gs])
        color, claimed = f"C{j}", ~np.isnan(p) & ~once
        shown += list(lo) + list(hi)
        if numeric:
            ax.plot(x, np.where(np.isnan(p), (lo + hi) / 2, p), "-", color=color, lw=1)
        if claimed.any():
            ax.errorbar(x[claimed], p[claimed], yerr=[(p - lo)[claimed], (hi - p)[claimed]], fmt="o", capsize=4,
                        color=color, label=law)
        if once.any():
            ax.plot(x[once], k_n[once], "o", mfc="none", color=color, ms=8,
                    label=f"{law}: deterministic, one run (no interval)")
        errs = np.isnan(p) & ~once
        if errs.any():  # errors: only the interval over their outcomes, no point (see stats)
            ax.vlines(x[errs], lo[errs], hi[errs], colors=color, linestyles=":", lw=2,
                      label=f"{law}: interval only (trials with errors)")
    ax.axhline(PAPER_PROBABILITY, color="k", ls="--", lw=1, label="paper 99.73 %")
    if numeric:
        ax.set_xlabel(spec.sweep[0][0])
    else:
        ax.set_xticks(range(len(spec.points)), [p.label for p in spec.points], rotation=20, ha="right", fontsize=8)
        ax.set_xlim(-0.5, len(spec.points) - 0.5)
    ax.set_ylabel("P(safe), Clopper-Pearson 95 %")
    bottom = min(shown)
    pad = max(0.002, 0.08 * (1.0 - bottom))  # zoomed to the data: the range near 1 is where it matters
    ax.set_ylim(max(-0.02, bottom - pad), 1.0 + pad / 2)
    ax.legend(fontsize=8)
    ax.set_title(f"{spec.scenario.name}: probability of safety\n{setup}", fontsize=10)
    return _save(fig, path)


def _group_values(spec: CampaignSpec, rows: list[dict], name: str):
    """(label, finite values of `name`) per (law, point) group with any."""
    for law in spec.laws:
        for p in spec.points:
            v = np.array([r[name] for r in rows if r["law"] == law and r["point_key"] == p.key
                          and r["status"] == "ok" and r.get(name) is not None], float)
            v = v[np.isfinite(v)]
            if v.size:
                yield (law if len(spec.points) == 1 else f"{law} @ {p.label}"), v


def _bounds_lines(ax: Any, spec: CampaignSpec, name: str) -> None:
    if name == "min_distance":
        ax.axvline(spec.scenario.get("barrier.d_s"), color="r", ls="--", lw=1, label="d_s")
    if name == "max_critical_ratio":
        ax.axvline(1.0, color="r", ls="--", lw=1, label="ratio 1")


def _plot_hist(spec: CampaignSpec, rows: list[dict], name: str, label: str, title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for tag, v in _group_values(spec, rows, name):
        if np.ptp(v) == 0:  # one run, or identical runs: a bar at the value, not bins around it
            ax.bar([v[0]], [v.size], width=0.01 * max(abs(v[0]), 1.0), label=f"{tag} ({v.size} run(s), all {v[0]:.3g})")
        else:
            ax.hist(v, bins=min(40, max(5, int(np.sqrt(v.size)))), histtype="step", lw=1.4, label=tag)
    _bounds_lines(ax, spec, name)
    ax.set_xlabel(label)
    ax.set_ylabel("trials")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # a count: whole trials only
    ax.set_title(title, fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _save(fig, path)


def _plot_cdf(spec: CampaignSpec, rows: list[dict], name: str, label: str, title: str, path: Path) -> Path:
    """Empirical CDF per group: the share of trials at or below each value (the tail that
    decides safety is read off directly, where a histogram's bins blur it)."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for tag, v in _group_values(spec, rows, name):
        v = np.sort(v)
        ax.step(np.concatenate([[v[0]], v]), np.arange(v.size + 1) / v.size, where="post", lw=1.4,
                label=f"{tag} (n = {v.size})")
    _bounds_lines(ax, spec, name)
    ax.set_xlabel(label)
    ax.set_ylabel("share of trials ≤ x")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title + " (empirical CDF)", fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _save(fig, path)
