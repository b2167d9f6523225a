"""`formsafe compare`: the same scenario, seeds and noise under several laws, side by side.

    formsafe compare SCENARIO --laws robust,robust+qp,qp --seeds K --out DIR

For every law and each seed s = seed₀ … seed₀ + K − 1 (seed₀ the scenario's) one
closed-loop `simulate` run is written to DIR/<law>/seed-<s>/; then DIR/compare.json,
DIR/compare.md (one row per law, aggregated over the seeds) and DIR/compare.png (every
seed's runs overlaid, one colour per law) are written atomically.

Laws: "nominal" and "robust" are the paper's gradient laws (15)/(27); "robust+qp" filters
the robust law through `safety.QPFilter`; "qp" filters the plain goal-tracking nominal
`safety.goal_tracking_law` (u_i = v̂_h − k(x_i − x_id)).  The filter's options come from
the scenario's [qp] table (keys of `QPFilter`, plus nominal_gain for the 'qp' nominal);
defaults: centralized OSQP, e_v = √2·Δ_v (the per-coordinate bound Δ_v of Assumption 1 as a
Euclidean ball), the robot speed limit robots.max_speed if set.

Table columns (true states; violations against the true d_s of Problem 1):
min robot–robot and robot–human distance against d_s, max critical ratio
max d_s_robust/d_ij (Fig. 3), steps with a violation, mean goal error over the last 20 %,
control effort ∫‖u‖² dt, smoothness ∫‖u̇‖² dt, intervention rate (share of steps where the
filter changed some command by more than 1e-6 m/s, the speed limit's clipping included) and
mean size, barrier-active fraction and largest barrier correction (`analysis.metrics.
qp_binding_metrics`: steps where a barrier row (2)/(8), not a speed row, moves the command),
infeasible (fallback) steps, QP time per call and wall time per step.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import NDArray


from .cli_options import add_vehicle_model_argument, vehicle_model_overrides
from .log import write_json_atomic, write_text_atomic
from .metrics import qp_metrics
from .options import MAX_SEEDS, InputError, check_count
from .outdir import claim_out
from .progress import add_progress_arguments, inner, progress_bar, progress_choice, wants_progress
from .scenario import LAWS, Scenario, load_scenario, parse_set, split_laws

QP_LAWS = ("robust+qp", "qp")
COLUMNS = [
    ("completed", "completed runs"), ("min_interrobot_distance", "min d robot–robot [m]"),
    ("min_human_distance", "min d robot–human [m]"), ("max_critical_ratio", "max critical ratio"),
    ("safety_violations", "violation steps"), ("mean_goal_error_last_20pct", "goal error, last 20 % [m]"),
    ("control_effort", "∫‖u‖² dt [m²/s]"), ("smoothness", "∫‖u̇‖² dt [m²/s³]"),
    ("intervention_rate", "intervention rate"), ("mean_intervention", "mean intervention [m/s]"),
    ("qp_active_fraction", "barrier-active fraction"), ("qp_max_correction", "max barrier correction [m/s]"),
    ("infeasible_steps", "infeasible steps"), ("qp_ms_per_call", "QP ms/call"), ("ms_per_step", "wall ms/step"),
]


def run_metrics(arrays: dict[str, NDArray], dt: float) -> dict[str, Any]:
    """Effort, smoothness and the QP figures of one run (None where the run has no QP)."""
    m: dict[str, Any] = {}
    u = arrays.get("u_cmd")
    if u is None or len(u) == 0:
        return m
    m["control_effort"] = float(np.sum(u**2) * dt)
    du = np.diff(u, axis=0) / dt
    m["smoothness"] = float(np.sum(du**2) * dt) if len(du) else 0.0
    if "qp_intervention" in arrays:
        iv = np.nan_to_num(arrays["qp_intervention"], nan=0.0)
        hit = np.any(iv > 1e-6, axis=1)
        m["intervention_rate"] = float(hit.mean())
        m["mean_intervention"] = float(np.linalg.norm(iv, axis=1)[hit].mean()) if hit.any() else 0.0
        m["infeasible_steps"] = qp_metrics(arrays)["qp_fallback_steps"]
        m["qp_ms_per_call"] = float(1e3 * np.mean(arrays["qp_step_time"]))
    return m


def _aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row per law: min of minima, max of maxima, sums of counts, means of the rest."""
    def vals(k):
        return [r[k] for r in runs if r.get(k) is not None]

    row: dict[str, Any] = {"runs": len(runs), "completed": sum(bool(r.get("completed")) for r in runs)}
    for key, how in (("min_interrobot_distance", min), ("min_human_distance", min), ("max_critical_ratio", max),
                     ("safety_violations", sum), ("infeasible_steps", sum), ("qp_max_correction", max)):
        v = vals(key)
        row[key] = how(v) if v else None
    for key in ("mean_goal_error_last_20pct", "control_effort", "smoothness", "intervention_rate",
                "mean_intervention", "qp_active_fraction", "qp_ms_per_call", "ms_per_step"):
        v = vals(key)
        row[key] = float(np.mean(v)) if v else None
    row["stop_reasons"] = sorted({str(r.get("stop_reason")) for r in runs if not r.get("completed")})
    return row


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def markdown_table(result: dict[str, Any]) -> str:
    """The comparison as a Markdown table."""
    d = result["d_s"]
    lines = [f"# {result['scenario']}: {', '.join(result['laws'])}, seeds {result['seeds']}", "",
             f"d_s = {d['d_s']:.4g} m, d_s_robust = {d['d_s_robust']:.4g} m (violations count true distances < d_s).",
             "",
             "| law | " + " | ".join(title for _, title in COLUMNS) + " |",
             "|---|" + "---|" * len(COLUMNS)]
    for law in result["laws"]:
        row = result["table"][law]
        cells = [f"{row['completed']}/{row['runs']}"] + [_fmt(row[k]) for k, _ in COLUMNS[1:]]
        lines.append(f"| {law} | " + " | ".join(cells) + " |")
    stops = [(law, result["table"][law]["stop_reasons"]) for law in result["laws"] if result["table"][law]["stop_reasons"]]
    if stops:
        lines += ["", "Runs that stopped early: " + "; ".join(f"{law}: {', '.join(r)}" for law, r in stops)]
    return "\n".join(lines) + "\n"


STYLES = {"nominal": ("tab:gray", "-"), "robust": ("tab:blue", "-"), "robust+qp": ("tab:orange", "--"),
          "qp": ("tab:green", ":")}  # robust and robust+qp often overlap: dashed over solid stays readable


def plot_overlay(runs: dict[str, list[dict[str, NDArray]]], d_s: float, d_s_robust: float, path: Path,
                 scenario: str = "", seeds: Sequence[int] = ()) -> Path:
    """Distance to the nearest robot and to the human, goal error, command norm and the QP's
    barrier correction over time: one colour per law, one line per seed (the first seed
    drawn strongest)."""
    import matplotlib  # here, not at the top: every CLI command imports this module

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import save_figure

    fig, axes = plt.subplots(5, 1, figsize=(8, 12), sharex=True)
    for law, seed_runs in runs.items():
        colour, ls = STYLES.get(law, (None, "-"))
        for k, a in enumerate(seed_runs):
            if len(a.get("t", [])) == 0:
                continue
            kw = {"label": law if k == 0 else None, "color": colour, "ls": ls,
                  "lw": (1.6 if ls != "-" else 1.2) if k == 0 else 0.8, "alpha": 1.0 if k == 0 else 0.45}
            _overlay_lines(axes, a, kw)
    seed_text = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}–{seeds[-1]}, one line each"
    fig.suptitle(f"{scenario}: the laws on the same noise ({seed_text})" if seeds else f"{scenario}: the laws")
    for ax in axes[:2]:
        ax.axhline(d_s, color="k", ls="--", lw=1, label="d_s")
        ax.axhline(d_s_robust, color="gray", ls=":", lw=1, label="d_s_robust")
    axes[0].set_ylabel("to the nearest robot [m]")
    axes[1].set_ylabel("to the human [m]")
    axes[2].set_ylabel("mean goal error [m]")
    axes[3].set_ylabel("max ‖u_i‖ [m/s]")
    axes[4].set_ylabel("barrier correction [m/s]")
    axes[4].set_xlabel("t [s]")
    axes[0].set_title("nearest distance, true positions, min over the robots", fontsize=9)
    axes[4].set_title("the QP's barrier-forced change of the command (0 where no barrier row binds)", fontsize=9)
    axes[0].legend(loc="best", fontsize=8)  # one legend names every line of both distance panels
    return save_figure(fig, path)


def _overlay_lines(axes, a: dict[str, NDArray], kw: dict) -> None:
    """One run's five lines on the overlay's axes."""
    from .metrics import qp_binding

    t = a["t"]
    axes[0].plot(t, a["min_dist_robot"].min(axis=1), **kw)
    axes[1].plot(t, a["min_dist_human"].min(axis=1), **kw)
    axes[2].plot(t, np.linalg.norm(a["x_true"] - a["goal_true"], axis=-1).mean(axis=1), **kw)
    axes[3].plot(t, np.linalg.norm(a["u_cmd"], axis=-1).max(axis=1), **kw)
    if "qp_barrier_deficit" in a:
        axes[4].plot(t, qp_binding(a), **kw)


def compare(scenario: Scenario, laws: Sequence[str], seeds: Sequence[int], out_dir: Path | str,
            qp_overrides: Optional[dict] = None, plots: bool = True, progress: bool | str = False) -> dict[str, Any]:
    """Run `simulate` for every law on the same seeds; write compare.json/.md/.png in out_dir.

    Returns the JSON content: {"scenario", "laws", "seeds", "d_s", "table": {law: row},
    "runs": {law: [per-run metrics]}}.
    """
    from .simulate import simulate

    bad = [law for law in laws if law not in LAWS]
    if bad or not laws:
        raise ValueError(f"laws {list(laws)}: each must be one of {', '.join(LAWS)}")
    if not seeds or any(int(s) < 0 for s in seeds):
        raise ValueError(f"seeds {list(seeds)}: need at least one seed, each ≥ 0")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dt = float(scenario.get("dt"))
    per_law: dict[str, list[dict[str, Any]]] = {}
    arrays: dict[str, list[dict[str, NDArray]]] = {}
    law_scenario = scenario.with_overrides({f"qp.{k}": v for k, v in (qp_overrides or {}).items()})
    bar = progress_bar(progress, len(laws) * len(seeds), f"compare {scenario.name}", "run", leave=True)
    for law in laws:
        per_law[law], arrays[law] = [], []
        for seed in seeds:
            if bar is not None:
                bar.set_postfix_str(f"{law}, seed {seed}")
            res = simulate(law_scenario, law=law, seed=int(seed), out_dir=out / law / f"seed-{seed}",
                           progress=inner(progress))
            if bar is not None:
                bar.update(1)
            m = {**res.metrics, **run_metrics(res.arrays, dt)}
            steps = m.get("steps") or 0
            m["ms_per_step"] = 1e3 * m["wall_time_s"] / steps if steps and m.get("wall_time_s") else None
            per_law[law].append(m)
            arrays[law].append(res.arrays)
    if bar is not None:
        bar.close()
    nominal = scenario.nominal_params()
    result = {"scenario": scenario.name, "scenario_sha256": scenario.digest(), "laws": list(laws),
              "seeds": [int(s) for s in seeds],
              "d_s": {"d_s": nominal.d_s, "d_s_h": nominal.d_s_h, "d_s_robust": scenario.robust_params().d_s},
              "table": {law: _aggregate(per_law[law]) for law in laws}, "runs": per_law}
    write_json_atomic(out / "compare.json", result)
    write_text_atomic(out / "compare.md", markdown_table(result))
    if plots:
        plot_overlay(arrays, nominal.d_s, scenario.robust_params().d_s, out / "compare.png", scenario.name,
                     [int(s) for s in seeds])
    return result


def add_compare_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of `formsafe compare`."""
    p.add_argument("scenario", help="scenario file or preset name")
    p.add_argument("--laws", nargs="+", default=["robust,robust+qp,qp"],
                   help=f"laws among {', '.join(LAWS)}, comma- or space-separated (default robust,robust+qp,qp)")
    p.add_argument("--seeds", type=int, default=1, metavar="K", help=f"number of seeds, from the scenario's (1 to {MAX_SEEDS})")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    add_vehicle_model_argument(p)
    p.add_argument("--no-plots", action="store_true", help="tables only")
    add_progress_arguments(p)


def run_compare(args: argparse.Namespace) -> int:
    """`formsafe compare`: exit 0 when every run completed, 3 when some stopped early, 2 on bad input."""
    laws = split_laws(args.laws)
    bad = [law for law in laws if law not in LAWS]
    if bad or not laws:
        print(f"formsafe compare: error: --laws {' '.join(args.laws)!r}: each must be one of {', '.join(LAWS)}",
              file=sys.stderr)
        return 2
    try:
        check_count("--seeds", args.seeds, MAX_SEEDS)
    except InputError as exc:
        print(f"formsafe compare: error: {exc}", file=sys.stderr)
        return 2
    scenario = load_scenario(args.scenario, {**parse_set(args.set or []), **vehicle_model_overrides(args)})
    from .stack import check_stack  # here: the solvers' modules load only for a command that runs

    for law in laws:  # every run's stack builds, before --out is touched
        check_stack(scenario, law)
    claim_out(args, scenario.files)
    base = int(scenario.get("seed"))
    result = compare(scenario, laws, list(range(base, base + args.seeds)), args.out, plots=not args.no_plots,
                     progress=progress_choice(args))
    print(markdown_table(result), end="")
    print(f"wrote {args.out}/compare.json, compare.md" + ("" if args.no_plots else ", compare.png"))
    done = all(row["completed"] == row["runs"] for row in result["table"].values())
    return 0 if done else 3
