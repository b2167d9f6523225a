"""--max-boxes auto (verify.Resolution's max_boxes_ceiling): a region whose budget runs out while its
queued boxes fit in twice the budget gets twice the budget, up to the ceiling; the result is the
fixed-budget run at the budget it reached, box for box; a region whose queue does not fit stops
with its budget exhausted; the certificate and the verdict say which budget was used."""

import numpy as np
import pytest

from analysis.certify.certify import box_budget
from analysis.certify.cli import EXIT_BAD_INPUT, parse_max_boxes
from analysis.certify.verify import AUTO_CEILING, AUTO_START, Resolution, Setting, verify_decrease
from safety.params import BarrierParams

P = BarrierParams(R=29.0, x0=(0.0, 0.0), d_s=2.1)
LONE = Setting(params_V=P, params_law=P, offset=(0.0, 3.0), human=(0.0, 0.0))  # Theorem 1 at rest


def test_auto_doubles_until_the_region_completes_and_equals_the_fixed_run_at_that_budget():
    fixed = verify_decrease(LONE, Resolution(max_boxes=2000, batch=512))
    assert fixed.budget_exhausted
    auto = verify_decrease(LONE, Resolution(max_boxes=2000, max_boxes_ceiling=64_000, batch=512))
    assert not auto.budget_exhausted and auto.budget in (4000, 8000, 16000, 32000, 64000)
    assert auto.budget >= auto.n_evaluated > auto.budget // 2  # the last doubling was needed
    same = verify_decrease(LONE, Resolution(max_boxes=auto.budget, batch=512))
    assert not same.budget_exhausted and same.n_evaluated == auto.n_evaluated
    assert np.array_equal(same.boxes, auto.boxes) and np.array_equal(same.status, auto.status)
    s = auto.summary()["box_budget"]
    assert s == {"start": 2000, "used": auto.budget, "ceiling": 64_000, "ran_out": False}


def test_auto_stops_at_the_ceiling_or_when_the_queue_does_not_fit():
    capped = verify_decrease(LONE, Resolution(max_boxes=2000, max_boxes_ceiling=4000, batch=512))
    assert capped.budget_exhausted and capped.budget == 4000
    assert capped.summary()["box_budget"]["ran_out"] is True
    # after 1000 boxes the queue is larger than 1000 more: no doubling
    early = verify_decrease(LONE, Resolution(max_boxes=1000, max_boxes_ceiling=64_000, batch=512))
    assert early.budget_exhausted and early.budget == 1000


def test_the_verdict_states_the_budget():
    e = lambda used, out: {"box_budget": {"used": used}, "budget_exhausted": out}  # noqa: E731
    cert = {"resolution": {"max_boxes": 15000, "max_boxes_ceiling": 120000}, "decrease": [e(15000, False),
                                                                                          e(30000, False),
                                                                                          e(120000, True)]}
    b = box_budget(cert)
    assert (b["mode"], b["largest_used"], b["regions_raised"], b["regions_ran_out"]) == ("auto", 120000, 2, 1)
    assert "not complete" in b["text"] and "120000" in b["text"]
    cert["resolution"]["max_boxes_ceiling"] = None
    assert box_budget(cert)["mode"] == "fixed"


def test_the_budget_line_tells_the_budget_from_the_boxes_a_region_evaluated():
    """A region that finished with 502 of its 2000 boxes used 502, not 2000: the line says both."""
    e = lambda n: {"box_budget": {"used": 2000}, "budget_exhausted": False, "boxes_evaluated": n}  # noqa: E731
    b = box_budget({"resolution": {"max_boxes": 2000, "max_boxes_ceiling": None}, "decrease": [e(502), e(516)]})
    assert b["text"] == ("fixed: 2000 per region; the largest budget a region reached 2000 (the most boxes one "
                         "evaluated: 516), 0 of 2 region(s) raised, 0 ran out")


@pytest.mark.parametrize("text, want", [("auto", (AUTO_START, AUTO_CEILING)), ("AUTO", (AUTO_START, AUTO_CEILING)),
                                        ("4000", (4000, None))])
def test_max_boxes_parses(text, want):
    assert parse_max_boxes(text) == want


@pytest.mark.parametrize("value", ["0", "-3", "lots", "1.5"])
def test_bad_max_boxes_is_refused_with_exit_2(tmp_path, capsys, value):
    import argparse

    from analysis.certify.cli import add_certify_arguments, run_certify

    p = argparse.ArgumentParser()
    add_certify_arguments(p)
    out = tmp_path / "o"
    assert run_certify(p.parse_args(["paper-sim", "--out", str(out), f"--max-boxes={value}"])) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "--max-boxes" in err and "auto or an integer ≥ 1" in err and "Traceback" not in err
    assert not out.exists()
