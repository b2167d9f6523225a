"""What the reports say: a flight's header (a flight, its vehicles, URLs, system ids, origin,
predict's verdict linked), trajectories from the filtered estimate, cells rounded, booleans
in words, and an own-position error beyond ρ₁ flagged."""

from __future__ import annotations

import html
import json
import shutil
from pathlib import Path

import pytest

from analysis.cli import main
from analysis.report import RunFiles, summary_table
from analysis.scenario import load_scenario

FLIGHT = Path(__file__).resolve().parents[3] / "shared" / "px4-sih" / "flights" / "robust1"


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    if not (FLIGHT / "log" / "meta.json").is_file():
        pytest.skip(f"{FLIGHT}: the shared PX4 SIH flight recordings are not here")
    folder = tmp_path_factory.mktemp("flight") / "robust1"
    shutil.copytree(FLIGHT / "log", folder / "log")
    return folder


def test_a_flight_report_says_it_is_a_flight_and_which_vehicles(flight, capsys):
    assert main(["predict", str(flight), "--seeds", "1", "--no-progress"]) == 0
    verdict = json.loads((flight / "predict.json").read_text())["predicted"]
    assert main(["report", str(flight), "--no-progress"]) == 0
    page = html.unescape((flight / "report.html").read_text())
    meta = json.loads((flight / "log" / "meta.json").read_text())
    assert "A flight (formsafe fly), not a simulation: 4 vehicles" in page
    for i, v in enumerate(meta["vehicles"]):
        assert f"robot {i}: system id {v['system_id']} at {v['url']}" in page
    lat, lon, alt = meta["flight_options"]["origin"]
    assert f"origin {lat:g}, {lon:g}, {alt:g}" in page
    assert f"<b>{'yes' if verdict else 'no'}</b>" in page and "href='predict.md'" in page
    assert "filtered estimates" in page


def test_summary_cells_are_rounded_in_words_and_flag_an_error_beyond_rho1():
    scenario = load_scenario("paper-sim")
    rho1 = scenario.rho1
    run = RunFiles(Path("."), {}, {}, scenario, {"completed": True, "min_interrobot_distance": 4.783281572999748,
                                                  "max_own_estimation_error": 3 * rho1}, [])
    table = html.unescape(summary_table([("r", run)]))
    assert ">yes<" in table and "True" not in table
    assert ">4.783<" in table and "4.78328" not in table
    assert f"{3 * rho1:.4g} > ρ₁ = {rho1:.3g}" in table
    fine = RunFiles(Path("."), {}, {}, scenario, {"max_own_estimation_error": 0.5 * rho1}, [])
    assert "> ρ₁" not in html.unescape(summary_table([("r", fine)]))


@pytest.mark.parametrize("violations, marked", [(0, "ok"), (3, "bad")])
def test_the_metrics_table_marks_violation_steps_by_their_number(violations, marked):
    """No violation step is marked good, any is marked bad (the text "0" once read as true: every
    safe run's report showed its 0 violation steps in red)."""
    from analysis.report import metrics_table

    page = metrics_table({"safe": violations == 0, "safety_violations": violations, "steps": 2200})
    assert f'<th>safety_violations</th><td class="{marked}">{violations}</td>' in page
