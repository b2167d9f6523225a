"""Every marker and every dashed bound line a run's figures draw is named in a legend of its
figure (the snapshots' ★ × ●, the bounds ρ₁, e_x, e_v, ρ_max, the robust-disc ratio 1), and
every figure has a title: read from the figures themselves as `formsafe simulate` draws them."""

from __future__ import annotations

import matplotlib
import pytest

import analysis.plots as plots
from analysis.cli import main

matplotlib.use("Agg")


def _marked(line) -> bool:
    return line.get_marker() not in (None, "", "None", " ") or line.get_linestyle() in ("--", "dashed")


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    drawn: dict[str, dict] = {}
    original = plots.save_figure

    def capture(fig, path):
        legends = [t.get_text() for ax in fig.axes for lg in [ax.get_legend()] if lg for t in lg.get_texts()]
        legends += [t.get_text() for lg in fig.legends for t in lg.get_texts()]
        lines = [ln for ax in fig.axes for ln in ax.get_lines() if _marked(ln)]
        # a kind of mark (marker and line style) is named once: the snapshots label robot 0's ★ only
        named = {(ln.get_marker(), ln.get_linestyle()) for ln in lines if ln.get_label() in legends}
        unnamed = [(ln.axes.get_title(), ln.get_label(), ln.get_marker(), ln.get_linestyle()) for ln in lines
                   if (ln.get_marker(), ln.get_linestyle()) not in named]
        titles = [fig._suptitle.get_text() if fig._suptitle else ""] + [ax.get_title() for ax in fig.axes]
        drawn[path.name if hasattr(path, "name") else str(path)] = {"unnamed": unnamed, "titled": any(titles)}
        return original(fig, path)

    mp = pytest.MonkeyPatch()
    mp.setattr(plots, "save_figure", capture)
    out = tmp_path_factory.mktemp("legends") / "o"
    try:
        assert main(["simulate", "paper-sim", "--set", "duration=6", "--no-progress", "--out", str(out)]) == 0
    finally:
        mp.undo()
    return drawn


RUN_FIGURES = ["snapshots.png", "goal_distance.png", "critical_ratio.png", "estimation_errors.png", "distances.png",
               "commands.png"]


def test_the_run_draws_its_figures(figures):
    assert set(RUN_FIGURES) <= set(figures)


@pytest.mark.parametrize("name", RUN_FIGURES)
def test_every_marker_and_bound_line_is_in_a_legend_and_the_figure_has_a_title(figures, name):
    assert figures[name]["unnamed"] == [], figures[name]
    assert figures[name]["titled"], name
