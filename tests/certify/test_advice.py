"""What would pass: each advised value, applied to the scenario with everything else as given, makes
the failed check pass, and the same value pushed the other way keeps it failing (tight)."""

import numpy as np
import pytest

from analysis.certify.advice import check_advice
from analysis.certify.certify import human_error_bounds
from analysis.certify.checks import check_scenario
from analysis.scenario import load_scenario


def _check(sc, name, e_x):
    return next(c for c in check_scenario(sc, "robust", e_x=e_x) if c.name.startswith(name))


@pytest.mark.parametrize("name", ["goal clear of the human's robust zone", "goals clear of each other's robust zone"])
def test_the_smallest_offsets_that_pass_are_tight(name):
    sc = load_scenario("paper-sim")  # both checks fail there
    e_x = human_error_bounds(sc).e_x
    c = _check(sc, name, e_x)
    assert not c.passed
    [a] = [a for a in check_advice(c, sc, e_x) if a["quantity"].startswith("‖d_i")]
    need = a["would_pass"]
    d = np.asarray(sc.offsets)
    # the smallest goal distance (or spacing) is what the check compares: scale every offset onto it
    for f, passes in ((1 + 1e-6, True), (1 - 1e-6, False)):
        scaled = (d * (need * f / c.lhs)).tolist()
        assert _check(sc.with_overrides({"robots.offsets": scaled}), name, e_x).passed == passes


def test_the_largest_e_x_is_tight_or_said_impossible():
    sc = load_scenario("paper-sim-consistent")
    e_x = human_error_bounds(sc).e_x
    name = "goal clear of the human's robust zone"
    c = _check(sc, name, e_x)
    [a] = [a for a in check_advice(c, sc, e_x) if a["quantity"] == "e_x"]
    bound = a["would_pass"]
    assert bound == pytest.approx(c.lhs - sc.law_params("robust").d_s_h - sc.rho1, rel=1e-12)
    if bound > 0:
        assert _check(sc, name, bound * (1 - 1e-6)).passed and not _check(sc, name, bound * (1 + 1e-6)).passed
    else:  # ‖d_i‖ ≤ d_s,robust + ρ₁: no e_x passes, and the advice says so
        assert not a["possible"] and "no e_x ≥ 0 passes" in a["text"] and not _check(sc, name, 0.0).passed


def test_assumption_3_advice_gives_d_s_robust_and_the_warm_up():
    sc = load_scenario("paper-sim")
    c = next(c for c in check_scenario(sc, "robust") if c.name.startswith("robust safety distance"))
    assert not c.passed
    adv = {a["quantity"]: a for a in check_advice(c, sc, 0.0)}
    ds = adv["barrier.d_s_robust"]["would_pass"]
    for f, passes in ((1.0, True), (1 - 1e-6, False)):
        c2 = next(c for c in check_scenario(sc.with_overrides({"barrier.d_s_robust": ds * f}), "robust")
                  if c.name.startswith("robust safety distance"))
        assert c2.passed == passes
    r_max = adv["ρ₁"]["would_pass"]
    assert r_max == pytest.approx((sc.data["barrier"]["d_s_robust"] - sc.data["barrier"]["d_s"]) / 2)
    if sc.get("estimation.own") == "kalman":
        t = float(adv["ρ₁"]["text"].split("after t = ")[1].split(" s")[0])
        # reference: the discrete filter's Σ_k = Σ_ε/(k + 1), ρ₁ = 3·sqrt(tr Σ_k)
        assert sc.rho1 / np.sqrt(1 + t / float(sc.get("dt"))) == pytest.approx(r_max, rel=1e-3)
