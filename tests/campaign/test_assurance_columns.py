"""Each trial carries the runtime assurance's verdict; the summary counts the trials whose
guarantee's assumptions held.  The breaking case is paper-sim-consistent on the identified PX4
vehicle, where a robot can fall out of the human's information (Assumption 2)."""

from __future__ import annotations

import json

import pyarrow as pa
import pyarrow.parquet as pq

from analysis.campaign import plan_campaign, run
from analysis.campaign.store import COLUMNS, ResultStore
from analysis.scenario import load_scenario


def test_a_breach_is_stored_per_trial_and_counted_in_the_summary(short_scenario, tmp_path):
    broken = load_scenario("paper-sim-consistent", {"vehicle.file": "vehicles/px4-sih.toml"})
    bad = run(plan_campaign(broken, 4, ["robust"], seed=3), tmp_path / "bad", workers=0)
    breached = [r for r in bad.rows if r["assumption_breaches"]]
    assert breached, "seed 3's first trial loses a robot from the human's information at t = 106.9 s"
    assert all("Assumption 2 failed" in r["first_assumption_breach"] for r in breached)
    assert all(r["first_assumption_breach"] is None for r in bad.rows if not r["assumption_breaches"])
    assert all(r["cpu_time_s"] > 0 for r in bad.rows)
    held = bad.statistics[0]["assumptions_held"]
    assert (held["k"], held["n"]) == (4 - len(breached), 4)
    ok = run(plan_campaign(short_scenario, 3, ["robust"], seed=3), tmp_path / "ok", workers=0)
    assert [r["assumption_breaches"] for r in ok.rows] == [0, 0, 0]
    assert all(r["first_assumption_breach"] is None for r in ok.rows)
    assert (ok.statistics[0]["assumptions_held"]["k"], ok.statistics[0]["assumptions_held"]["n"]) == (3, 3)
    summary = json.loads((tmp_path / "bad" / "summary.json").read_text())
    assert summary["groups"][0]["assumptions_held"]["k"] == 4 - len(breached)
    assert "assumptions held" in (tmp_path / "bad" / "summary.md").read_text()


def test_a_batch_stored_before_the_columns_existed_still_reads(short_scenario, tmp_path):
    """Resuming a folder written by an older formsafe: its rows read with the new columns empty
    (neither unreadable nor counted as held)."""
    spec = plan_campaign(short_scenario, 2, ["robust"], seed=3)
    first = run(spec, tmp_path / "c", workers=0)
    store = ResultStore(tmp_path / "c")
    for path in store.files():
        table = pq.read_table(path)
        old = [c for c in table.column_names if c not in ("assumption_breaches", "first_assumption_breach",
                                                          "cpu_time_s")]
        pq.write_table(table.select(old).replace_schema_metadata(table.schema.metadata), path)
    assert len(pa.schema([f for f in COLUMNS if f.name in old])) == len(COLUMNS) - 3
    again = run(plan_campaign(short_scenario, 3, ["robust"], seed=3), tmp_path / "c", workers=0, resume=True)
    assert again.computed == 1 and len(again.rows) == 3
    stored = {r["trial_id"]: r for r in again.rows}
    assert sum(r["assumption_breaches"] is None for r in stored.values()) == len(first.rows)
    held = again.statistics[0]["assumptions_held"]
    assert (held["k"], held["n"]) == (1, 1)
