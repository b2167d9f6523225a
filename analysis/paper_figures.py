"""The paper's figures of Section V, reproduced: `OUT/paper/fig2.png` … `fig8.png`, named by
the paper's numbers, with the paper's axes and captions, and a table of what the paper
prints beside what we measure (`OUT/paper/figures.md`, and the demo's section).

The paper numbers its figures in two ways: the captions say Fig. 2 (simulation snapshots
and convergence), Fig. 3 (simulation critical distances), Fig. 5 (experiment snapshots),
Fig. 6 (experiment trajectories), Fig. 7 (experiment convergence) and Fig. 8 (experiment
critical distances), while Section V-A's text calls the simulation snapshots "Fig. 5(a)–(d)".
The files follow the captions.

Sources: Fig. 2–3 from the preset `paper-sim` (Section V-A, the robust law (27) with the
paper's estimators); Fig. 5–8 from the preset `paper-experiment` (Section V-B) simulated
with the PX4 vehicle model identified from PX4 SIH data (`scenarios/vehicles/px4-sih.toml`:
dead time, two modes, wander), not from a flight: a flight of the test vehicles runs in
real time (75 s plus take-off), too slow for `demo`.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .log import write_text_atomic
from .metrics import critical_ratio, goal_error
from .report import load_run
from .scenario import load_scenario
from .simulate import simulate

CAPTIONS = {
    2: "Snapshots of robots' and human's trajectories and convergence of the actual states to their desired states",
    3: "Critical distances to assess safety",
    5: "Snapshots of the configurations of quadrotors around the human during the experiment",
    6: "The trajectories of the quadrotors and the human",
    7: "Convergence of actual state to their desired states in experiments",
    8: "Critical distances to assess safety in experiments",
}
FIG5_PANELS = ("(a) Human and the quadrotors at t=0", "(b) After human reached task 1 location",
               "(c) After human reached task 2 location")
PX4_MODEL = {"vehicle.file": "vehicles/px4-sih.toml"}


def _snapshot_steps(arrays: dict[str, NDArray], tasks: NDArray) -> list[int]:
    """The step at which the human first reaches each task (the last step if it never does)."""
    last = len(arrays["t"]) - 1
    steps = []
    for task in tasks:
        hits = np.flatnonzero(np.linalg.norm(arrays["human_true"] - task, axis=1) < 0.05)
        steps.append(int(hits[0]) if hits.size else last)
    return steps


def _caption(fig, number: int, source: str) -> None:
    fig.text(0.5, -0.02, f"Fig. {number}: {CAPTIONS[number]}\n(ours: {source})", ha="center", va="top", fontsize=9)


def _per_robot(ax, t: NDArray, values: NDArray, name: str) -> None:
    from .plots import COLORS

    for i in range(values.shape[1]):
        ax.plot(t, values[:, i], color=COLORS[i % len(COLORS)], lw=1.2, label=f"{name} {i + 1}")


def _convergence_axes(ax, arrays: dict[str, NDArray], name: str) -> None:
    """‖x_i − x_id‖ against time, the paper's Fig. 2(d) and Fig. 7."""
    _per_robot(ax, arrays["t"], goal_error(arrays), name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("‖x_i − x_id‖ [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _critical_axes(ax, arrays: dict[str, NDArray], d_s_robust: float, name: str) -> None:
    """max_{j≠i} d_s,robust / d_ij against time with the safety limit 1 (Fig. 3, Fig. 8)."""
    cr = critical_ratio(arrays, d_s_robust)
    _per_robot(ax, arrays["t"], cr, name)
    ax.axhline(1.0, color="tab:red", ls="--", lw=1, label="1: safety limit")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$\max_{j \neq i}\ d_{s,robust}\,/\,d_{ij}$")
    ax.set_ylim(0, max(1.1, float(np.nanmax(cr)) * 1.05))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _snapshots(axes, run, steps: list[int], titles: list[str], name: str) -> None:
    from .plots import draw_snapshot, snapshot_limits

    a, s = run.arrays, run.scenario
    tasks = s.human_path.tasks
    limits = snapshot_limits(a, tasks)
    for ax, k, title in zip(axes, steps, titles):
        draw_snapshot(ax, a, k, tasks, s.get("workspace.r_a"), limits, name=name, first=1)
        ax.set_title(f"{title} (t = {a['t'][k]:.1f} s)", fontsize=9)
    axes[0].set_ylabel("y [m] (north)")
    axes[0].legend(fontsize=6, loc="best")


def figure2(run, path: Path, source: str) -> Path:
    """Fig. 2: (a)–(c) snapshots until the human visits tasks 1–3, (d) distance to goal."""
    import matplotlib.pyplot as plt

    from .plots import save_figure

    steps = _snapshot_steps(run.arrays, run.scenario.human_path.tasks)[:3]
    fig, axes = plt.subplots(1, len(steps) + 1, figsize=(4.4 * (len(steps) + 1), 4.4))
    _snapshots(axes[:-1], run, steps, [f"({'abc'[k]}) until task {k + 1}" for k in range(len(steps))], "robot")
    _convergence_axes(axes[-1], run.arrays, "robot")
    axes[-1].set_title(f"({'abcd'[len(steps)]}) distance to the desired state", fontsize=9)
    _caption(fig, 2, source)
    return save_figure(fig, path)


def figure_time(number: int, run, path: Path, source: str, name: str) -> Path:
    """Fig. 3 / Fig. 8 (critical distances) or Fig. 7 (convergence): one panel against time."""
    import matplotlib.pyplot as plt

    from .plots import save_figure

    fig, ax = plt.subplots(figsize=(7, 3.8))
    if number == 7:
        _convergence_axes(ax, run.arrays, name)
    else:
        _critical_axes(ax, run.arrays, run.scenario.law_params(run.meta["law"]).d_s, name)
    ax.set_title(CAPTIONS[number], fontsize=10)
    _caption(fig, number, source)
    return save_figure(fig, path)


def figure5(run, path: Path, source: str) -> Path:
    """Fig. 5: the quadrotors around the human at t = 0, at task 1 and at task 2."""
    import matplotlib.pyplot as plt

    from .plots import save_figure

    steps = [0] + _snapshot_steps(run.arrays, run.scenario.human_path.tasks)[:2]
    fig, axes = plt.subplots(1, len(steps), figsize=(4.4 * len(steps), 4.4))
    _snapshots(axes, run, steps, list(FIG5_PANELS[:len(steps)]), "quadrotor")
    _caption(fig, 5, source)
    return save_figure(fig, path)


def figure6(run, path: Path, source: str) -> Path:
    """Fig. 6: the whole trajectories of the quadrotors and the human."""
    import matplotlib.pyplot as plt

    from .plots import draw_snapshot, save_figure

    fig, ax = plt.subplots(figsize=(6.5, 5))
    a = run.arrays
    draw_snapshot(ax, a, len(a["t"]) - 1, run.scenario.human_path.tasks, run.scenario.get("workspace.r_a"),
                  name="quadrotor", first=1)
    ax.set_ylabel("y [m] (north)")
    ax.set_title(CAPTIONS[6], fontsize=10)
    ax.legend(fontsize=7, loc="best")
    _caption(fig, 6, source)
    return save_figure(fig, path)


def _numbers(run) -> dict[str, Any]:
    """What the table compares: the largest critical ratio and the goal errors."""
    a = run.arrays
    cr = critical_ratio(a, run.scenario.law_params(run.meta["law"]).d_s)
    ge = goal_error(a)
    last = max(1, int(round(0.2 * len(ge))))
    k, i = np.unravel_index(np.nanargmax(cr), cr.shape)
    return {"max_ratio": float(cr[k, i]), "ratio_robot": int(i) + 1, "ratio_t": float(a["t"][k]),
            "final": ge[-1], "last20": float(ge[-last:].mean()), "duration": float(a["t"][-1])}


def table_rows(sim: dict[str, Any], exp: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(figure, what the paper prints, ours) for every reproduced figure."""
    def final(n):
        return ", ".join(f"{v:.2f}" for v in n["final"]) + " m"

    def ratio(n):
        verdict = "below 1" if n["max_ratio"] < 1 else "NOT below 1"
        return f"max {n['max_ratio']:.2f} ({verdict}; robot {n['ratio_robot']} at t = {n['ratio_t']:.1f} s)"

    return [
        ("Fig. 2 (a)–(c)", "4 robots from the blue stars converge close to their formation around the human, "
         "who visits 3 tasks; d_i = 3 m, R_s = 6, R_z = 3", f"final distance to goal per robot {final(sim)}"),
        ("Fig. 2 (d)", "distances to the desired states converge close to 0",
         f"mean over the last 20 % {sim['last20']:.2f} m ({sim['duration']:.0f} s run)"),
        ("Fig. 3", "max over j ≠ i of d_s,robust / d_ij < 1 for all robots (no collision)", ratio(sim)),
        ("Fig. 5–6", "4 quadrotors (PixHawk, RTK GPS) around a predefined human path with one turn; d_i = 4 m",
         f"PX4 vehicle model, simulated; final distance to goal {final(exp)}"),
        ("Fig. 7", "converge close to the desired trajectories with bounded error",
         f"mean over the last 20 % {exp['last20']:.2f} m ({exp['duration']:.0f} s run)"),
        ("Fig. 8", "critical safety distances stay below 1", ratio(exp)),
    ]


def write_paper_figures(out_dir: Path | str, quick: bool = False, progress: bool = False) -> str:
    """Simulate Section V's two scenarios, write OUT/paper/fig{2,3,5,6,7,8}.png and
    figures.md; return the demo's HTML section.  quick: 6-s runs (the figures' code, not the
    paper's numbers)."""
    out = Path(out_dir) / "paper"
    short = {"duration": 6.0} if quick else {}
    sim_dir, exp_dir = out / "runs" / "paper-sim", out / "runs" / "paper-experiment"
    simulate(load_scenario("paper-sim", short), law="robust", out_dir=sim_dir, progress=progress)
    simulate(load_scenario("paper-experiment", {**PX4_MODEL, **short}), out_dir=exp_dir, progress=progress)
    sim, exp = load_run(sim_dir), load_run(exp_dir)
    src_sim = "preset paper-sim, robust law (27), Kalman filter (26) and active–passive estimator, seed " \
              f"{sim.meta['seed']}"
    src_exp = f"preset paper-experiment simulated with the PX4 SIH vehicle model (no flight), seed {exp.meta['seed']}"
    figure2(sim, out / "fig2.png", src_sim)
    figure_time(3, sim, out / "fig3.png", src_sim, "robot")
    figure5(exp, out / "fig5.png", src_exp)
    figure6(exp, out / "fig6.png", src_exp)
    figure_time(7, exp, out / "fig7.png", src_exp, "quadrotor")
    figure_time(8, exp, out / "fig8.png", src_exp, "quadrotor")
    rows = table_rows(_numbers(sim), _numbers(exp))
    md = ["# The paper's Section V figures beside ours", "", "| figure | the paper | ours |", "|---|---|---|"]
    md += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    write_text_atomic(out / "figures.md", "\n".join(md) + "\n")
    return _section(rows, quick)


def _section(rows: list[tuple[str, str, str]], quick: bool) -> str:
    body = "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td><td>{html.escape(c)}</td></tr>"
                   for a, b, c in rows)
    imgs = "".join(f"<figure><img src='paper/fig{n}.png' alt='fig{n}'><figcaption>Fig. {n}: "
                   f"{html.escape(CAPTIONS[n])}</figcaption></figure>" for n in CAPTIONS)
    note = " (quick: 6-s runs, not the paper's numbers)" if quick else ""
    return (f"<section><h2>The paper's figures, reproduced{note}</h2><p>Named by the paper's captions "
            "(Section V-A's text calls the simulation snapshots Fig. 5(a)–(d)). Fig. 5–8 come from the "
            "experiment's scenario simulated with the PX4 vehicle model identified from PX4 SIH data, not "
            "from a flight.</p><table><tr><th>figure</th><th>the paper</th><th>ours</th></tr>"
            f"{body}</table>{imgs}<p><a href='paper/figures.md'>figures.md</a></p></section>")
