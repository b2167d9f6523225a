"""The campaign's statistics and its results store, on rows written here (no trial runs): every
count, interval end, verdict boundary and quantile of a group, and every rule of what the store
keeps, repairs and refuses.  Expected intervals are R's binom.test values or closed forms."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis.campaign import plan_campaign
from analysis.campaign.spec import CampaignError, trial_id
from analysis.campaign.stats import (PAPER_PROBABILITY, _once, _proportion, _quantiles, clopper_pearson,
                                     group_statistics, margin_probability, verdict)
from analysis.campaign.store import (COLUMNS, IDENTITY_KEY, ResultStore, _flat, _show, resume_differences,
                                     rows_for)

# R: binom.test(k, 10)$conf.int
CP10 = {0: (0.0, 0.3084971), 3: (0.06673951, 0.65245285), 5: (0.1870860, 0.8129140), 7: (0.3475471, 0.9332605),
        10: (0.6915029, 1.0)}


# --- intervals and verdicts --------------------------------------------------------------------------------
def test_a_proportion_without_errors_is_k_over_n_with_its_interval():
    p = _proportion(5, 10)
    assert (p["k"], p["n"], p["errors"], p["p"]) == (5, 10, 0, 0.5)
    np.testing.assert_allclose(p["ci95"], CP10[5], atol=2e-7)


def test_errors_widen_the_interval_to_every_way_they_could_have_gone():
    """3 safe of 8 completed runs and 2 errors (n = 10): no point estimate; lower end as if both
    errors were unsafe (3 of 10), upper as if both were safe (5 of 10)."""
    p = _proportion(3, 8, errors=2)
    assert (p["k"], p["n"], p["errors"], p["p"]) == (3, 10, 2, None)
    assert p["ci95"][0] == pytest.approx(CP10[3][0], abs=2e-7)
    assert p["ci95"][1] == pytest.approx(CP10[5][1], abs=2e-7)
    only_errors = _proportion(0, 0, errors=10)
    assert only_errors["ci95"] == [0.0, 1.0] and only_errors["n"] == 10 and only_errors["p"] is None


def test_nothing_recorded_is_no_proportion():
    assert _proportion(0, 0) == {"k": 0, "n": 0, "errors": 0, "p": None, "ci95": [None, None]}


def test_a_deterministic_groups_proportion_has_no_interval():
    p = _proportion(1, 1)
    assert _once(p, True) == {**p, "ci95": None}
    assert _once(p, False) is p


@pytest.mark.parametrize("level", [0.0, 1.0, -0.5, 1.5])
def test_clopper_pearson_refuses_a_level_outside_0_1(level):
    with pytest.raises(ValueError, match="level"):
        clopper_pearson(3, 10, level)


def test_clopper_pearson_at_another_level_and_numpy_counts():
    # k = 0: upper = 1 − (α/2)^(1/n); k = n: lower = (α/2)^(1/n), at 90 %: α/2 = 0.05
    assert clopper_pearson(0, 10, 0.9) == (0.0, pytest.approx(1 - 0.05 ** 0.1, rel=1e-10))
    assert clopper_pearson(10, 10, 0.9) == (pytest.approx(0.05 ** 0.1, rel=1e-10), 1.0)
    assert clopper_pearson(np.int64(7), np.int64(10)) == pytest.approx(CP10[7], abs=2e-7)
    with pytest.raises(ValueError):
        clopper_pearson(3, 10.0)


def test_verdict_boundaries_are_strict_on_both_sides():
    c = PAPER_PROBABILITY
    assert c == 0.9973
    assert verdict(0.5, c) == "consistent"  # the interval reaching up to the claim exactly: not below
    assert verdict(0.5, math.nextafter(c, 0)) == "below"
    assert verdict(c, 1.0) == "consistent"  # from the claim exactly: not above
    assert verdict(math.nextafter(c, 1), 1.0) == "above"
    assert verdict(0.2, 0.4, claim=0.5) == "below" and verdict(0.6, 0.7, claim=0.5) == "above"
    assert verdict(0.4, 0.6, claim=0.5) == "consistent"


def test_margin_probability_with_one_or_no_noisy_axis():
    # one axis without noise: P(|ε| ≤ ρ) = 2Φ(ρ/σ) − 1; σ = 0.5, ρ = 1: 2Φ(2) − 1 = 0.9544997
    assert margin_probability(0.0, 0.25, 1.0) == pytest.approx(0.9544997361, rel=1e-9)
    assert margin_probability(0.25, 0.0, 1.0) == pytest.approx(0.9544997361, rel=1e-9)
    assert margin_probability(0.0, 0.0, 0.1) == 1.0
    # equal variances: 1 − exp(−ρ²/2σ²)
    assert margin_probability(0.5, 0.5, 1.0) == pytest.approx(1 - math.exp(-1.0), rel=1e-12)
    # unequal: between the two equal-variance values, and nearer the larger variance's for a wide gap
    p = margin_probability(0.25, 1.0, 1.0)
    assert 1 - math.exp(-0.5) < p < 1 - math.exp(-2.0)


def test_quantiles_leave_out_missing_and_non_finite_values():
    values = list(range(101)) + [None, math.nan, math.inf, -math.inf]
    q = _quantiles(values)
    assert q == {"n": 101, "mean": 50.0, "q00": 0.0, "q01": 1.0, "q05": 5.0, "q50": 50.0, "q95": 95.0,
                 "q99": 99.0, "q100": 100.0}
    assert _quantiles([None, math.nan]) == {"n": 0}
    assert _quantiles([]) == {"n": 0}
    two = _quantiles([1.0, 3.0])
    assert two["q50"] == 2.0 and two["q01"] == pytest.approx(1.02) and two["mean"] == 2.0


# --- a campaign's groups ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def spec(short_scenario):
    return plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=5)


def _row(spec, law, point, i, **kw):
    p = spec.points[point]
    r = {"trial_id": trial_id(law, p.key, i), "law": law, "point": point, "point_key": p.key, "trial": i,
         "seed": i, "status": "ok", "completed": True, "stop_reason": None, "safe": True,
         "margin_held_fraction": 1.0, "margin_held_all": True, "violation_robot": False, "violation_human": False,
         "violation_region": False, "min_distance": 3.0, "max_critical_ratio": 0.5, "goal_error": 0.1,
         "max_own_estimation_error": 0.2}
    r.update(kw)
    return r


def test_groups_come_in_the_specs_order_each_with_its_own_rows(spec):
    rows = [_row(spec, "robust", 0, i) for i in range(4)] + [_row(spec, "robust", 1, i, safe=False) for i in range(4)]
    groups = group_statistics(spec, rows)
    assert [(g["law"], g["point"]) for g in groups] == [("robust", 0), ("robust", 1), ("nominal", 0), ("nominal", 1)]
    assert [g["d_s"] for g in groups] == [2.1, 2.2, 2.1, 2.2]  # each point's own scenario
    assert groups[0]["safety"]["k"] == 4 and groups[1]["safety"]["k"] == 0
    assert groups[0]["label"] == "barrier.d_s=2.1" and groups[1]["overrides"] == {"barrier.d_s": 2.2}
    assert groups[2]["recorded"] == 0 and groups[2]["safety"]["n"] == 0 and groups[2]["safety"]["verdict"] is None
    assert groups[2]["margin_per_step_mean"] is None


def test_a_group_counts_runs_errors_stops_and_violations(spec):
    rows = [_row(spec, "robust", 0, 0),
            _row(spec, "robust", 0, 1, safe=False, completed=False, stop_reason="barrier_domain",
                 violation_robot=True, margin_held_all=False, margin_held_fraction=0.5),
            _row(spec, "robust", 0, 4, safe=False, completed=False, stop_reason="barrier_domain"),
            _row(spec, "robust", 0, 5, completed=False, stop_reason=None, margin_held_fraction=None),
            _row(spec, "robust", 0, 2, completed=False, stop_reason=None, violation_human=True,
                 violation_region=True, margin_held_fraction=None),
            _row(spec, "robust", 0, 3, status="error", safe=None, completed=None, violation_robot=True)]
    g = group_statistics(spec, rows)[0]
    assert (g["planned"], g["recorded"], g["runs"], g["errors"]) == (4, 6, 5, 1)
    assert g["stopped_early"] == {"barrier_domain": 2, "unknown": 2}
    assert g["violations"] == {"robot": 1, "human": 1, "region": 1}  # the error's row is no run
    s = g["safety"]
    assert (s["k"], s["n"], s["errors"], s["p"], s["paper"]) == (3, 6, 1, None, 0.9973)
    np.testing.assert_allclose(s["ci95"], [clopper_pearson(3, 6)[0], clopper_pearson(4, 6)[1]])
    assert s["verdict"] == "below"  # even with the error safe, 4 of 6 lies under 0.9973
    m = g["margin_every_step"]
    assert (m["k"], m["n"], m["errors"]) == (4, 6, 1)
    assert g["margin_per_step_mean"] == pytest.approx(2.5 / 3)  # the runs that have one: (1 + 0.5 + 1) / 3
    assert g["distributions"]["min_distance"]["n"] == 5
    assert set(g["distributions"]) == {"min_distance", "max_critical_ratio", "goal_error", "max_own_estimation_error"}
    # the paper's per-sample probability of a raw measurement within ρ₁ (σ_x² = σ_y², ρ₁ = 3·sqrt(2σ²))
    assert g["margin_per_sample_measurement"] == pytest.approx(-math.expm1(-9.0), rel=1e-9)
    assert g["rho1"] == pytest.approx(3 * math.sqrt(0.2))


def test_a_group_all_safe_without_errors_has_its_point_estimate_and_verdict(spec):
    rows = [_row(spec, "robust", 0, i) for i in range(4)]
    s = group_statistics(spec, rows)[0]["safety"]
    assert s["p"] == 1.0 and s["ci95"][1] == 1.0 and s["ci95"][0] == pytest.approx(0.025 ** 0.25)
    assert s["verdict"] == "consistent"
    unsafe = [_row(spec, "robust", 0, i, safe=False) for i in range(4)]
    assert group_statistics(spec, unsafe)[0]["safety"]["verdict"] == "below"


def test_a_groups_estimators_are_the_campaigns(short_scenario):
    spec = plan_campaign(short_scenario, 2, ["robust"], seed=1, own_estimator="measurement",
                         human_estimator="measurement")
    g = group_statistics(spec, [])[0]
    assert g["estimators"] == {"own": "measurement", "human": "measurement"}
    default = plan_campaign(short_scenario, 2, ["robust"], seed=1)
    assert group_statistics(default, [])[0]["estimators"]["human"] != "measurement"


def test_a_deterministic_group_claims_no_interval(short_scenario):
    spec = plan_campaign(short_scenario, 3, ["nominal"], seed=1)
    g = group_statistics(spec, [_row(spec, "nominal", 0, 0)])[0]
    assert g["deterministic"] is True and g["planned"] == 1
    assert g["safety"]["ci95"] is None and g["safety"]["verdict"] is None and g["safety"]["p"] == 1.0
    assert g["margin_every_step"]["ci95"] is None
    random = plan_campaign(short_scenario, 3, ["nominal"], seed=1, own_estimator="measurement")
    g = group_statistics(random, [_row(random, "nominal", 0, i) for i in range(3)])[0]
    assert g["deterministic"] is False and g["safety"]["ci95"] is not None and g["margin_every_step"]["ci95"]


# --- the store ------------------------------------------------------------------------------------------------
def _stored(tmp_path, spec, rows, resume=False):
    store = ResultStore(tmp_path)
    store.open(spec, resume=resume)
    store.write_batch(rows)
    return store


def test_a_new_folder_gets_the_campaign_description_and_batches_carry_its_identity(tmp_path, spec):
    store = ResultStore(tmp_path / "c")
    assert store.files() == [] and not store.exists()
    store.open(spec, resume=False)
    assert json.loads((tmp_path / "c" / "campaign.json").read_text()) == json.loads(json.dumps(spec.to_json(),
                                                                                               default=str))
    assert store.exists()
    assert store.write_batch([]) is None and store.files() == []
    path = store.write_batch([_row(spec, "robust", 0, 0), _row(spec, "robust", 0, 1)])
    assert path.parent == tmp_path / "c" / "results" and path.name.startswith("batch-") and path.suffix == ".parquet"
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata
    assert json.loads(meta[IDENTITY_KEY]) == spec.identity()
    assert not list((tmp_path / "c" / "results").glob(".tmp-*"))
    rows = store.read_rows()
    assert [r["trial_id"] for r in rows] == [trial_id("robust", spec.points[0].key, i) for i in (0, 1)]
    assert set(rows[0]) == set(COLUMNS.names) and rows[0]["error"] is None  # absent columns are null
    second = store.write_batch([_row(spec, "robust", 0, 2)])
    assert store.files() == sorted([path, second]) and second.name != path.name


def test_a_folder_with_results_is_refused_without_resume(tmp_path, spec):
    _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    with pytest.raises(CampaignError, match="already holds a campaign: pass --resume"):
        ResultStore(tmp_path).open(spec, resume=False)
    (tmp_path / "campaign.json").unlink()
    assert ResultStore(tmp_path).exists()  # the batches alone make it a campaign
    with pytest.raises(CampaignError, match="already holds a campaign"):
        ResultStore(tmp_path).open(spec, resume=False)


def test_the_first_stored_row_of_a_trial_wins(tmp_path, spec):
    store = _stored(tmp_path, spec, [_row(spec, "robust", 0, 0, min_distance=1.0)])
    store.write_batch([_row(spec, "robust", 0, 0, min_distance=2.0), _row(spec, "robust", 0, 1, min_distance=3.0)])
    rows = {r["trial_id"]: r["min_distance"] for r in store.read_rows()}
    assert rows == {trial_id("robust", spec.points[0].key, 0): 1.0, trial_id("robust", spec.points[0].key, 1): 3.0}


def test_only_batch_files_are_results(tmp_path, spec):
    store = _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    (tmp_path / "results" / ".tmp-batch-x.parquet").write_bytes(b"half")
    (tmp_path / "results" / "notes.parquet").write_bytes(b"x")
    assert len(store.files()) == 1 and len(store.read_rows()) == 1


@pytest.mark.parametrize("damage, why", [(b"", "zero bytes"), (b"not parquet at all", "18 bytes, truncated or not Parquet")])
def test_an_unreadable_batch_is_moved_aside_and_named(tmp_path, spec, damage, why):
    store = _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    bad = tmp_path / "results" / "batch-00000000000000000001-1-00001.parquet"
    bad.write_bytes(damage)
    notices = []
    ResultStore(tmp_path).open(spec, resume=True, notice=notices.append)
    assert len(notices) == 1 and notices[0].startswith(f"results/{bad.name} is unreadable ({why}")
    assert notices[0].endswith("moved to results/corrupt/, its trials are computed again")
    assert (tmp_path / "results" / "corrupt" / bad.name).read_bytes() == damage and not bad.exists()
    assert len(store.read_rows()) == 1


def test_a_batch_with_other_columns_is_unreadable(tmp_path, spec):
    import pyarrow as pa
    import pyarrow.parquet as pq

    _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    other = tmp_path / "results" / "batch-00000000000000000002-1-00001.parquet"
    pq.write_table(pa.table({"x": [1]}), other)
    notices = []
    ResultStore(tmp_path).open(spec, resume=True, notice=notices.append)
    # read against the results' columns it would have given a row of nulls (a trial_id None)
    assert len(notices) == 1 and f"results/{other.name} is unreadable (" in notices[0]
    assert "bytes, not a results batch: other columns (no 'trial_id'))" in notices[0]
    assert (tmp_path / "results" / "corrupt" / other.name).is_file()


@pytest.mark.parametrize("text, why", [
    (None, "is missing"),
    ("{\"seed\": ", "is unreadable (truncated or not JSON"),
    ("[1, 2]", "is not a campaign description (no 'scenario_sha256')"),
    ("{\"scenario_sha256\": \"x\"}", "is not a campaign description (no 'seed')"),
])
def test_a_bad_campaign_json_is_named_and_written_again_when_every_batch_says_whose_it_is(tmp_path, spec, text, why):
    _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    if text is None:
        (tmp_path / "campaign.json").unlink()
    else:
        (tmp_path / "campaign.json").write_text(text)
    notices = []
    ResultStore(tmp_path).open(spec, resume=True, notice=notices.append)
    assert notices == [f"campaign.json {why}" + notices[0][len(f"campaign.json {why}"):]]
    assert notices[0].endswith("every results file carries this campaign's identity: writing campaign.json again")
    assert json.loads((tmp_path / "campaign.json").read_text())["seed"] == spec.seed


def test_a_bad_campaign_json_beside_a_batch_of_unknown_origin_is_refused(tmp_path, spec):
    store = ResultStore(tmp_path)
    store.results.mkdir(parents=True)
    store.write_batch([_row(spec, "robust", 0, 0)])  # written before open(): no identity
    (tmp_path / "campaign.json").write_text("garbage")
    with pytest.raises(CampaignError) as err:
        ResultStore(tmp_path).open(spec, resume=True, notice=lambda s: None)
    assert "campaign.json is unreadable" in str(err.value)
    assert "does not say which campaign it belongs to: not resuming an unknown campaign" in str(err.value)


def test_a_batch_of_another_campaign_is_refused_naming_the_difference(tmp_path, spec, short_scenario):
    other = plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=6)
    _stored(tmp_path / "o", other, [_row(other, "robust", 0, 0)])
    _stored(tmp_path / "s", spec, [_row(spec, "robust", 0, 0)])
    batch = ResultStore(tmp_path / "o").files()[0]
    (tmp_path / "s" / "results" / batch.name).write_bytes(batch.read_bytes())
    with pytest.raises(CampaignError, match=rf"results/{batch.name} belongs to another campaign: --seed: stored 6, "
                                            r"given 5"):
        ResultStore(tmp_path / "s").open(spec, resume=True, notice=lambda s: None)


def test_stored_trials_outside_the_campaign_are_refused(tmp_path, spec, short_scenario):
    _stored(tmp_path, spec, [_row(spec, "robust", 0, 3), _row(spec, "robust", 0, 1)])
    fewer = plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=5)
    ResultStore(tmp_path).open(fewer, resume=True, notice=lambda s: None)  # the same campaign: fine
    store = ResultStore(tmp_path)
    store.open(spec, resume=True)
    store.write_batch([{**_row(spec, "robust", 0, 0), "trial_id": "robust|{}|99"}])
    with pytest.raises(CampaignError, match=r"1 stored trial\(s\) are not part of the campaign as given "
                                            r"\(e\.g\. robust\|\{\}\|99\)"):
        ResultStore(tmp_path).open(spec, resume=True, notice=lambda s: None)


def test_growth_is_no_difference_and_shrinking_is(spec, short_scenario):
    stored = json.loads(json.dumps(spec.to_json(), default=str))
    assert resume_differences(stored, spec) == []
    grown = plan_campaign(short_scenario, 6, ["robust", "nominal", "robust+qp"],
                          [("barrier.d_s", [2.2, 2.3, 2.1])], seed=5)
    assert resume_differences(stored, grown) == []
    fewer = plan_campaign(short_scenario, 3, ["nominal"], [("barrier.d_s", [2.1])], seed=5)
    diffs = resume_differences(stored, fewer)
    assert diffs == ["--trials: stored 4, given 3 (fewer would leave stored trials out)",
                     "--laws: stored robust nominal, given nominal (leaves out robust)",
                     "--sweep: stored barrier.d_s=2.1,2.2, given barrier.d_s=2.1 (leaves out the point "
                     "barrier.d_s=2.2)"]
    other_key = plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.delta", [3.0])], seed=5)
    assert resume_differences(stored, other_key)[-1] == "--sweep keys: stored barrier.d_s, given barrier.delta"
    none = plan_campaign(short_scenario, 4, ["robust", "nominal"], seed=5)
    assert resume_differences(stored, none)[-1] == "--sweep keys: stored barrier.d_s, given none"
    assert resume_differences(json.loads(json.dumps(none.to_json(), default=str)), spec)[-1] == \
        "--sweep keys: stored none, given barrier.d_s"


def test_identity_differences_are_worded_per_field(spec, short_scenario):
    stored = json.loads(json.dumps(spec.to_json(), default=str))
    paired = plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=5,
                           paired=True, own_estimator="measurement")
    assert resume_differences(stored, paired) == ["--paired: stored off, given on",
                                                  "--own-estimator: stored (the law's default), given 'measurement'"]


def test_another_scenario_names_the_keys_that_differ(spec, short_scenario):
    stored = json.loads(json.dumps(spec.to_json(), default=str))
    changed = short_scenario.with_overrides({"duration": 6.0, "noise.delta_v": 0.2})
    other = plan_campaign(changed, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=5)
    diff = resume_differences(stored, other)
    assert len(diff) == 1 and diff[0].startswith(
        f"scenario (sha256): stored {spec.identity()['scenario_sha256'][:12]}, "
        f"given {other.identity()['scenario_sha256'][:12]} — ")
    assert "duration: stored 5.0, given 6.0" in diff[0] and "noise.delta_v: stored " in diff[0]
    # without the stored data only the digests
    bare = {k: v for k, v in stored.items() if k != "scenario_data"}
    assert resume_differences(bare, other)[0].endswith(f"given {other.identity()['scenario_sha256'][:12]}")
    # more than six keys: the first six and a count
    many = short_scenario.with_overrides({"duration": 6.0, "noise.delta_v": 0.2, "noise.delta_p": 0.2, "seed": 3,
                                          "dt": 0.04, "barrier.delta": 2.5, "control.gain": 2.0, "name": "x"})
    other = plan_campaign(many, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=5)
    d = resume_differences(stored, other)[0]
    assert d.count("stored ") == 7 and d.endswith(", and 2 more")


def test_flat_and_show():
    assert _flat({"a": {"b": 1, "c": {"d": 2}}, "e": 3}) == {"a.b": 1, "a.c.d": 2, "e": 3}
    assert _flat(5, "x") == {"x": 5}
    assert _show(None) == "(the law's default)" and _show(True) == "on" and _show(False) == "off"
    assert _show("(absent)") == "(absent)" and _show("kalman") == "'kalman'" and _show(2) == "2"


def test_rows_for_the_spec_in_its_order_with_its_point_indices(spec, short_scenario):
    regrown = plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.d_s", [2.2, 2.1])], seed=5)
    rows = [_row(spec, "robust", 0, 1), _row(spec, "robust", 1, 0), _row(spec, "robust", 0, 0),
            {**_row(spec, "robust", 0, 0), "trial_id": "not|planned|0"}]
    out = rows_for(regrown, rows)
    # regrown lists d_s = 2.2 first: the row stored at point 1 is its point 0
    assert [(r["trial_id"], r["point"]) for r in out] == [(trial_id("robust", spec.points[1].key, 0), 0),
                                                         (trial_id("robust", spec.points[0].key, 0), 1),
                                                         (trial_id("robust", spec.points[0].key, 1), 1)]
    assert rows[0]["point"] == 0  # the stored rows are not changed


def test_margin_probability_with_unequal_variances_to_its_design_tolerance():
    """The integral's own tolerance (epsrel 1e-10) is what the value carries: against the same
    probability in polar form, P = ∫₀^{2π} (1 − e^{−ρ²a(θ)/2}) / (2π σ_x σ_y a(θ)) dθ with
    a(θ) = cos²θ/σ_x² + sin²θ/σ_y², integrated by mpmath at 30 digits."""
    import mpmath

    mpmath.mp.dps = 30
    # (1e-4, 1, 0.05): a steep integrand, where quad's default tolerances (1.5e-8) are 1e-10 off
    for sx2, sy2, rho in ((0.3, 0.05, 0.9), (0.1, 0.4, 2.0), (1.0, 0.01, 0.5), (0.2, 0.2001, 1.0), (1e-4, 1.0, 0.05)):
        sx, sy = mpmath.sqrt(sx2), mpmath.sqrt(sy2)

        def integrand(t):
            a = mpmath.cos(t) ** 2 / sx2 + mpmath.sin(t) ** 2 / sy2
            return -mpmath.expm1(-rho ** 2 * a / 2) / (2 * mpmath.pi * sx * sy * a)

        exact = float(mpmath.quad(integrand, mpmath.linspace(0, 2 * mpmath.pi, 33)))
        assert margin_probability(sx2, sy2, rho) == pytest.approx(exact, rel=1e-10, abs=1e-12), (sx2, sy2, rho)


# --- the store's messages and repairs, with more than one of each ---------------------------------------------------
def test_the_refusal_without_resume_names_the_way_out(tmp_path, spec):
    _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    with pytest.raises(CampaignError) as err:
        ResultStore(tmp_path).open(spec, resume=False)
    assert str(err.value) == (f"{tmp_path} already holds a campaign: pass --resume to finish it, "
                              "or choose another --out")


def test_a_resume_that_would_replace_results_lists_every_difference(tmp_path, spec, short_scenario):
    _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    smaller = plan_campaign(short_scenario, 3, ["robust"], [("barrier.d_s", [2.1, 2.2])], seed=5)
    with pytest.raises(CampaignError) as err:
        ResultStore(tmp_path).open(smaller, resume=True, notice=lambda s: None)
    assert str(err.value) == (f"--resume {tmp_path}: the campaign as given would replace stored results: "
                              "--trials: stored 4, given 3 (fewer would leave stored trials out); "
                              "--laws: stored robust nominal, given robust (leaves out nominal) "
                              "(give the stored values, or another --out)")


def test_a_batch_of_another_campaign_names_every_identity_difference(tmp_path, spec, short_scenario):
    other = plan_campaign(short_scenario, 4, ["robust", "nominal"], [("barrier.d_s", [2.1, 2.2])], seed=6,
                          paired=True)
    _stored(tmp_path / "o", other, [_row(other, "robust", 0, 0)])
    _stored(tmp_path / "s", spec, [_row(spec, "robust", 0, 0)])
    batch = ResultStore(tmp_path / "o").files()[0]
    (tmp_path / "s" / "results" / batch.name).write_bytes(batch.read_bytes())
    with pytest.raises(CampaignError) as err:
        ResultStore(tmp_path / "s").open(spec, resume=True, notice=lambda s: None)
    assert str(err.value).endswith(f"results/{batch.name} belongs to another campaign: --seed: stored 6, given 5; "
                                   "--paired: stored on, given off")


def test_every_unreadable_batch_is_moved_aside_and_told_on_stderr(tmp_path, spec, capsys):
    import pyarrow as pa
    import pyarrow.parquet as pq

    _stored(tmp_path, spec, [_row(spec, "robust", 0, 0)])
    results = tmp_path / "results"
    (results / "batch-00000000000000000001-1-00001.parquet").write_bytes(b"")
    (results / "batch-00000000000000000002-1-00001.parquet").write_bytes(b"junk")
    # every column, one of the wrong type: not readable as results
    cols = {c: [None] for c in COLUMNS.names}
    cols["point"] = ["one"]
    pq.write_table(pa.table(cols), results / "batch-00000000000000000003-1-00001.parquet")
    ResultStore(tmp_path).open(spec, resume=True)  # the default notice: stderr
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(line.startswith("formsafe campaign: results/batch-0000000000000000000") for line in err)
    assert sorted(p.name for p in (results / "corrupt").iterdir()) == [
        "batch-00000000000000000001-1-00001.parquet", "batch-00000000000000000002-1-00001.parquet",
        "batch-00000000000000000003-1-00001.parquet"]
    assert len(ResultStore(tmp_path).files()) == 1


def test_batches_are_written_with_the_results_columns_and_numbered(tmp_path, spec):
    import pyarrow.parquet as pq

    store = ResultStore(tmp_path)
    store.open(spec, resume=False)
    a = store.write_batch([_row(spec, "robust", 0, 0)])
    b = store.write_batch([{"trial_id": "x", "law": "robust"}])  # mostly nulls: still the columns' types
    assert a.name.endswith("-00001.parquet") and b.name.endswith("-00002.parquet")
    assert pq.read_schema(a).remove_metadata().equals(COLUMNS) and pq.read_schema(b).remove_metadata().equals(COLUMNS)


def test_a_failed_write_leaves_no_temporary_and_raises_its_own_error(tmp_path, spec, monkeypatch):
    import analysis.campaign.store as store_module

    store = ResultStore(tmp_path)
    store.open(spec, resume=False)

    def fail(table, where):
        raise KeyboardInterrupt  # a signal before the file exists

    monkeypatch.setattr(store_module.pq, "write_table", fail)
    with pytest.raises(KeyboardInterrupt):
        store.write_batch([_row(spec, "robust", 0, 0)])

    def half(table, where):
        where.write_bytes(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(store_module.pq, "write_table", half)
    with pytest.raises(OSError, match="disk full"):
        store.write_batch([_row(spec, "robust", 0, 0)])
    assert list((tmp_path / "results").iterdir()) == []


def _stored_json(spec):
    return json.loads(json.dumps(spec.to_json(), default=str))


def test_scenario_differences_name_added_and_removed_keys(spec):
    stored = _stored_json(spec)
    stored["scenario_data"]["extra"] = {"key": 1}
    stored["scenario_sha256"] = "0" * 64
    d = resume_differences(stored, spec)[0]
    assert d == (f"scenario (sha256): stored 000000000000, given {spec.identity()['scenario_sha256'][:12]} — "
                 "extra.key: stored 1, given (absent)")
    added = _stored_json(spec)
    del added["scenario_data"]["duration"]
    added["scenario_sha256"] = "0" * 64
    assert resume_differences(added, spec)[0].endswith(" — duration: stored (absent), given 5.0")
    same = _stored_json(spec)
    same["scenario_sha256"] = "0" * 64  # another digest (a file beside it changed), the same data
    assert resume_differences(same, spec)[0] == (f"scenario (sha256): stored 000000000000, "
                                                 f"given {spec.identity()['scenario_sha256'][:12]}")


@pytest.mark.parametrize("n, tail", [(6, ""), (7, ", and 1 more")])
def test_at_most_six_scenario_keys_are_shown(spec, n, tail):
    stored = _stored_json(spec)
    stored["scenario_sha256"] = "0" * 64
    for k in range(n):
        stored["scenario_data"][f"k{k}"] = k
    d = resume_differences(stored, spec)[0]
    shown = ", ".join(f"k{k}: stored {k}, given (absent)" for k in range(6))
    assert d.endswith(" — " + shown + tail)


def test_sweep_and_law_differences_with_several_of_each(short_scenario):
    spec = plan_campaign(short_scenario, 2, ["robust", "nominal", "robust+qp"],
                         [("barrier.d_s", [2.1, 2.2]), ("barrier.delta", [3.0, 2.5])], seed=5)
    stored = _stored_json(spec)
    fewer = plan_campaign(short_scenario, 2, ["nominal"], [("barrier.d_s", [2.1]), ("barrier.delta", [3.0, 2.5])],
                          seed=5)
    d = resume_differences(stored, fewer)
    assert d[0] == "--laws: stored robust nominal robust+qp, given nominal (leaves out robust, robust+qp)"
    assert d[1] == ("--sweep: stored barrier.d_s=2.1,2.2 barrier.delta=3.0,2.5, given barrier.d_s=2.1 "
                    "barrier.delta=3.0,2.5 (leaves out the point barrier.d_s=2.2, barrier.delta=3.0)")
    two = plan_campaign(short_scenario, 2, ["nominal", "robust+qp"],
                        [("barrier.d_s", [2.1, 2.2]), ("barrier.delta", [3.0, 2.5])], seed=5)
    assert resume_differences(stored, two) == ["--laws: stored robust nominal robust+qp, given nominal robust+qp "
                                               "(leaves out robust)"]
    other = plan_campaign(short_scenario, 2, ["robust", "nominal", "robust+qp"],
                          [("barrier.delta", [3.0]), ("noise.delta_v", [0.1])], seed=5)
    assert resume_differences(stored, other)[-1] == ("--sweep keys: stored barrier.d_s, barrier.delta, "
                                                     "given barrier.delta, noise.delta_v")
    unswept = {k: v for k, v in _stored_json(plan_campaign(short_scenario, 2, ["robust"], seed=5)).items()
               if k != "sweep"}
    assert resume_differences(unswept, plan_campaign(short_scenario, 2, ["robust"], seed=5)) == []
