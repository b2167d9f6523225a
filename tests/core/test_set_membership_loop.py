"""The set-membership human estimator in the closed loop: the set holds the truth at every
step, the law and the QP filter use its per-step radii, the log carries them, and a motion
bound the scenario's own path breaks is refused with the key, the value and the rule."""

import math

import numpy as np
import pytest

from analysis.cli import main
from analysis.log import read_log
from analysis.scenario import ScenarioError, load_scenario
from analysis.simulate import simulate
from analysis.stack import ControlStack, StackConfigError
from estimation.measurements import human_measurements

SM = {"estimation.human": "set-membership"}


@pytest.mark.parametrize("seed, dropout", [(1, 0.0), (2, 0.0), (3, 0.5)])
def test_set_holds_the_true_human_state_at_every_step(seed, dropout):
    """‖x_h − x̂_h‖ ≤ e_x(t) and ‖v_h − v̂_h‖ ≤ e_v(t) at every logged sample, over a run through
    the path's corners (velocity jumps of 0.5 m/s = accel_max·dt); with half the samples
    dropped some steps have no sensing robot and the set grows there, still holding."""
    s = load_scenario("paper-sim-consistent", {**SM, "duration": 35.0, "noise.dropout": dropout})
    r = simulate(s, law="robust", seed=seed)
    a = r.arrays
    assert r.metrics["completed"]
    ok = np.isfinite(a["human_e_x"])
    assert ok.sum() >= len(ok) - 2  # only steps before the team's first samples lack a set
    ex = np.linalg.norm(a["human_hat"][:, 0] - a["human_true"], axis=1)[ok]
    ev = np.linalg.norm(a["human_vel_hat"][:, 0] - a["human_vel_true"], axis=1)[ok]
    assert np.all(ex <= a["human_e_x"][ok] + 1e-9)
    assert np.all(ev <= a["human_e_v"][ok] + 1e-9)
    assert np.all(a["human_set_consistent"][ok])
    # until the next sample: the held v̂_h against the human's velocity just after every corner inside
    # the step (0.5 m/s jumps), within the e_v the QP's ball uses over the hold, not the sample's radius
    dt, knots = s.get("dt"), s.human_path.times
    for k in np.flatnonzero(ok):
        t = a["t"][k]
        for c in knots[(knots >= t) & (knots < t + dt)]:
            v_after = s.human_path.state(float(c) + 1e-9)[1]
            gap = np.linalg.norm(a["human_vel_hat"][k, 0] - v_after)
            assert gap <= a["e_v_bound"][k, 0] + 1e-9, (t, gap, a["e_v_bound"][k, 0], a["human_e_v"][k])
    # the run's own watch judges e_v there too: its largest error is a corner's, not a sample's
    assert r.metrics["bounds"]["e_v"]["max_measured"] > 0.4 > ev.max()
    assert r.metrics["assumption_breaches"] == 0
    assert ex.max() > 0.5 * a["human_e_x"][ok][np.argmax(ex)]  # errors come near the set's edge
    if dropout:
        assert a["human_e_x"][ok].max() > 1.2 * np.median(a["human_e_x"][ok])  # the unseen steps grew it
    else:  # a robot senses the human at every sample: the a priori bound (one robot's box) holds
        e_prior = math.sqrt(2) * (0.3 + 0.1 * 0.05 + 10.0 * 0.05 ** 2)
        assert np.all(a["human_e_x_hold"][ok] <= e_prior + 1e-9)


def test_law_and_qp_use_the_per_step_radii():
    """With barrier.human_margin = "estimator", after each sample the robust law's human disc is
    d_s_h + ρ₁ + ρ_track + e_x over the hold (ρ_track = 0: an integrator), and the QP filter's
    human rows use that disc and the set's e_v over the hold."""
    s = load_scenario("paper-sim-consistent", {**SM, "barrier.human_margin": "estimator"})
    stack = ControlStack(s, law="robust+qp")
    rng = np.random.default_rng(0)
    x = s.initial_positions
    nominal, robust = s.nominal_params(), s.robust_params()
    seen = []
    for k in range(30):
        xh, vh = s.human_path.state(k * s.get("dt"))
        zp, zv = human_measurements(rng, xh, vh, x, s.get("noise.delta_p"), s.get("noise.delta_v"), s.get("barrier.R_s"))
        (stack.reset(x, zp, zv) if k == 0 else stack.measure(x, zp, zv, s.get("dt")))
        e_x, e_v = stack.human.bounds()
        e_hold, _ = stack.human.hold_bounds(s.get("dt"))
        want = nominal.d_s_h + 3.0 * math.sqrt(0.1 + 0.1) + e_hold  # ρ₁ = 3·sqrt(σ_x² + σ_y²)
        assert stack.params.d_s_h == pytest.approx(want, rel=1e-12)
        assert stack.controller.params.d_s_h == pytest.approx(want, rel=1e-12)
        assert stack.qp_filter.params.d_s_h == pytest.approx(want, rel=1e-12)
        # the ball is used until the next sample: the set's velocity radius grown by a corner's a·dt
        assert stack.qp_filter.e_v == pytest.approx(stack.human.hold_bounds(s.get("dt"))[1], rel=1e-12)
        assert stack.qp_filter.e_v >= e_v + s.get("human.accel_max") * s.get("dt")
        assert stack.human_set_bounds == {"e_x": e_x, "e_v": e_v, "e_x_hold": e_hold, "consistent": True}
        out = stack.command()
        assert out.extras["human_e_x"] == e_x and out.extras["d_s_h_law"] == pytest.approx(want, rel=1e-12)
        seen.append(want)
    # the disc follows the set: smaller than the design value once several samples are fused
    assert max(seen[10:]) < robust.d_s_h and np.ptp(seen) > 0.0


def test_the_paper_human_margin_keeps_the_papers_disc_and_the_sets_e_v():
    """barrier.human_margin = "paper" (the default): the human's disc stays d_s_h + 2ρ₁ whatever the
    set says (Theorem 4 (iii)'s reading); the QP still takes the set's e_v over the hold."""
    s = load_scenario("paper-sim-consistent", SM)
    stack = ControlStack(s, law="robust+qp")
    rng = np.random.default_rng(1)
    x = s.initial_positions
    for k in range(15):
        xh, vh = s.human_path.state(k * s.get("dt"))
        zp, zv = human_measurements(rng, xh, vh, x, s.get("noise.delta_p"), s.get("noise.delta_v"), s.get("barrier.R_s"))
        (stack.reset(x, zp, zv) if k == 0 else stack.measure(x, zp, zv, s.get("dt")))
        assert stack.params.d_s_h == pytest.approx(2.1 + 2 * 3.0 * math.sqrt(0.2), rel=1e-12)
        assert stack.qp_filter.e_v == pytest.approx(stack.human.hold_bounds(s.get("dt"))[1], rel=1e-12)


def test_log_on_disk_carries_the_radii(tmp_path):
    s = load_scenario("paper-sim-consistent", {**SM, "duration": 2.0})
    simulate(s, law="robust", seed=1, out_dir=tmp_path)
    meta, a = read_log(tmp_path / "log")
    assert meta["estimators"]["human"] == "set-membership"
    for key in ("human_e_x", "human_e_v", "human_e_x_hold", "human_set_consistent", "d_s_h_law"):
        assert key in a and len(a[key]) == len(a["t"])
    assert np.all(a["human_e_x_hold"][1:] >= a["human_e_x"][1:])


@pytest.mark.parametrize("value, rule", [(0.0, "0 < a ≤ 100"), (-2.0, "0 < a ≤ 100"), (150.0, "0 < a ≤ 100"),
                                         ("fast", "expected float")])
def test_non_physical_accel_max_is_refused_at_load(value, rule):
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-sim-consistent", {"human.accel_max": value})
    assert err.value.key == "human.accel_max" and rule in str(err.value)


def test_a_path_faster_than_the_bound_is_refused_at_load_and_on_the_command_line(capsys, tmp_path):
    """The presets' corners change the velocity by 0.5 m/s within one dt = 0.05 s: 10 m/s²."""
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-sim-consistent", {**SM, "human.accel_max": 9.0})
    assert err.value.key == "human.accel_max" and err.value.value == 9.0
    assert "needs accel_max ≥ 10 m/s²" in str(err.value)
    s = load_scenario("paper-sim-consistent", {"human.accel_max": 9.0})  # active-passive: not used
    with pytest.raises(StackConfigError, match="human.accel_max = 9.0"):
        ControlStack(s, law="robust", human="set-membership")
    code = main(["simulate", "paper-sim-consistent", "--estimator", "set-membership", "--set", "human.accel_max=9",
                 "--out", str(tmp_path / "out"), "--no-plots", "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "human.accel_max" in lines[0] and "needs accel_max ≥ 10" in lines[0]
    assert not (tmp_path / "out" / "log").exists()  # refused before anything ran


def test_a_given_qp_e_v_is_refused_with_the_set_membership_estimator():
    """The set replaces the QP's velocity ball every step: a given qp.e_v would be overridden
    silently, so it is refused (at load, and when the estimator comes from the command line)."""
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-sim-consistent", {**SM, "qp.e_v": 0.2})
    assert err.value.key == "qp.e_v" and "set-membership" in str(err.value)
    s = load_scenario("paper-sim-consistent", {"qp.e_v": 0.2})
    with pytest.raises(StackConfigError, match="qp.e_v = 0.2"):
        ControlStack(s, law="robust+qp", human="set-membership")


def test_a_campaign_with_the_estimator_is_refused_before_any_trial():
    from analysis.campaign.spec import CampaignError, plan_campaign

    s = load_scenario("paper-sim-consistent", {"human.accel_max": 9.0, "duration": 2.0})
    with pytest.raises(CampaignError, match="human.accel_max = 9.0.*needs accel_max ≥ 10"):
        plan_campaign(s, 1, human_estimator="set-membership")
    assert plan_campaign(s, 1, human_estimator="active-passive").trials == 1
