"""Planning: sweep parsing and validation before any trial runs, and trial seeds that
depend only on the campaign seed and the trial's identity."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.campaign import CampaignError, parse_sweep, plan_campaign, trial_seed
from analysis.campaign.spec import PAIRED_LAW_KEY
from analysis.scenario import ScenarioError


def test_parse_sweep_reads_toml_values_and_bare_words():
    assert parse_sweep(["noise.delta_p=0.1,0.3", "robots.max_speed=1,2.5"]) == [
        ("noise.delta_p", [0.1, 0.3]), ("robots.max_speed", [1, 2.5])]
    assert parse_sweep(["estimation.own=measurement,truth"]) == [("estimation.own", ["measurement", "truth"])]
    assert parse_sweep(["workspace.x0=[0.0, 0.0],[0.1, 0.1]"]) == [("workspace.x0", [[0.0, 0.0], [0.1, 0.1]])]


@pytest.mark.parametrize("bad", ["noise.delta_p", "noise.delta_p=", "=0.1"])
def test_parse_sweep_refuses_malformed_items(bad):
    with pytest.raises(CampaignError, match="key=v1,v2"):
        parse_sweep([bad])


def test_unknown_sweep_key_is_refused_naming_it(short_scenario):
    with pytest.raises(ScenarioError, match="noise.delta_q") as info:
        plan_campaign(short_scenario, 3, ["robust"], [("noise.delta_q", [0.1])])
    assert "unknown key" in str(info.value)


def test_invalid_sweep_value_is_refused_naming_key_and_value(short_scenario):
    with pytest.raises(ScenarioError) as info:
        plan_campaign(short_scenario, 3, ["robust"], [("noise.sigma_x2", [0.1, -0.5])])
    assert info.value.key == "noise.sigma_x2" and info.value.value == -0.5 and "0 ≤ σ²" in info.value.rule


def test_sweep_value_breaking_a_scenario_rule_is_refused(short_scenario):
    # R_z must stay below R_s = 12: the scenario's cross-key rule, checked for every point
    with pytest.raises(ScenarioError, match="R_z"):
        plan_campaign(short_scenario, 3, ["robust"], [("barrier.R_z", [9.0, 13.0])])


@pytest.mark.parametrize("kwargs, match", [({"trials": 0}, "trials"), ({"laws": ["fast"]}, "law 'fast'"),
                                           ({"seed": -1}, "seed"), ({"laws": ["robust", "robust"]}, "twice"),
                                           ({"sweep": [("seed", [1, 2])]}, "own seeds"),
                                           ({"own_estimator": "oracle"}, "own estimator")])
def test_bad_campaign_inputs_are_refused(short_scenario, kwargs, match):
    args = {"trials": 2, "laws": ["robust"], **kwargs}
    with pytest.raises(CampaignError, match=match):
        plan_campaign(short_scenario, **args)


def test_equal_values_after_coercion_are_one_point(short_scenario):
    with pytest.raises(CampaignError, match="twice"):
        plan_campaign(short_scenario, 2, ["robust"], [("noise.delta_p", [1, 1.0])])


def test_points_are_the_product_of_the_sweep(short_scenario):
    spec = plan_campaign(short_scenario, 2, ["nominal", "robust"],
                         [("noise.delta_p", [0.1, 0.2]), ("noise.delta_v", [0.0, 0.05, 0.1])])
    # nominal (truth/truth, the paper's integrator) is deterministic: one trial per point
    assert len(spec.points) == 6 and len(spec.tasks()) == 6 * (1 + 2) == spec.planned
    assert spec.points[4].scenario.get("noise.delta_p") == 0.2
    assert spec.points[4].scenario.get("noise.delta_v") == 0.05


def test_seeds_depend_only_on_the_trial_identity(short_scenario):
    small = plan_campaign(short_scenario, 5, ["robust"], [("noise.delta_p", [0.1, 0.3])], seed=11)
    big = plan_campaign(short_scenario, 9, ["qp", "nominal", "robust"], [("noise.delta_p", [0.3, 0.2, 0.1])],
                        seed=11)
    seeds_big = {t.trial_id: t.seed for t in big.tasks()}
    for t in small.tasks():
        assert seeds_big[t.trial_id] == t.seed
        assert t.seed == trial_seed(11, t.law, t.point_key, t.index)
    # other campaign seed, other seeds; no collisions inside a campaign
    other = plan_campaign(short_scenario, 5, ["robust"], [("noise.delta_p", [0.1, 0.3])], seed=12)
    assert not {t.seed for t in small.tasks()} & {t.seed for t in other.tasks()}
    assert len(set(seeds_big.values())) == len(seeds_big)


def test_seed_is_the_spawned_seedsequence_child():
    ss = np.random.SeedSequence(3, spawn_key=(1, 2, 4))
    parent = np.random.SeedSequence(3)
    child = parent.spawn(2)[1].spawn(3)[2].spawn(5)[4]
    assert child.generate_state(1, np.uint64)[0] == ss.generate_state(1, np.uint64)[0]


def test_paired_campaigns_give_every_law_the_same_noise(short_scenario):
    # qp, not nominal: a deterministic law runs once (test_summary_notes), whatever the pairing
    spec = plan_campaign(short_scenario, 4, ["qp", "robust"], seed=5, paired=True)
    by_law = {law: [t.seed for t in spec.tasks() if t.law == law] for law in spec.laws}
    assert by_law["qp"] == by_law["robust"]
    assert by_law["robust"][2] == trial_seed(5, PAIRED_LAW_KEY, spec.points[0].key, 2)
    unpaired = plan_campaign(short_scenario, 4, ["qp", "robust"], seed=5)
    seeds = {law: [t.seed for t in unpaired.tasks() if t.law == law] for law in unpaired.laws}
    assert not set(seeds["qp"]) & set(seeds["robust"])
