"""A damaged campaign folder and a --resume that does not match it, on real campaigns:
an unreadable results file is named and only its trials run again; an unreadable
campaign.json is named and written again when the results files vouch for the campaign;
anything that would replace stored results is refused naming stored and given values;
growth computes only the new trials and ends where a fresh run of the grown campaign does."""

from __future__ import annotations

import json
import re
import shutil

import pyarrow.parquet as pq
import pytest

from analysis.campaign.cli import main
from analysis.campaign.store import ResultStore

from campaign_helpers import numbers

BASE = ["paper-sim-consistent", "--set", "duration=1", "--own-estimator", "measurement", "--estimator", "measurement",
        "--workers", "0", "--no-progress", "--batch-size", "2"]
CAMPAIGN = ["--trials", "3", "--laws", "nominal", "robust", "--sweep", "noise.delta_p=0.1,0.3", "--seed", "5"]


def _campaign(out, *extra, resume=True):
    return main([*BASE, *CAMPAIGN, *extra, "--out", str(out), *(["--resume"] if resume else [])])


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A finished campaign (12 trials in 6 files), copied fresh for each test."""
    out = tmp_path_factory.mktemp("store") / "c"
    assert _campaign(out, resume=False) == 0
    return out


@pytest.fixture
def folder(stored, tmp_path):
    out = tmp_path / "c"
    shutil.copytree(stored, out)
    return out


def _computed(printed: str) -> int:
    return int(re.search(r"^(\d+) trials \((\d+) computed now", printed, re.M).group(2))


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _zero(path):
    path.write_bytes(b"")


def _garbage(path):
    path.write_bytes(b"not a parquet file\n" * 20)


@pytest.mark.parametrize("damage", [_zero, _truncate, _garbage])
def test_an_unreadable_results_file_is_named_and_only_its_trials_run_again(folder, capsys, damage):
    store = ResultStore(folder)
    before = numbers(store.read_rows())
    bad = store.files()[2]
    lost = set(pq.read_table(bad).column("trial_id").to_pylist())
    assert len(lost) == 2
    damage(bad)
    capsys.readouterr()
    assert _campaign(folder) == 0
    out, err = capsys.readouterr()
    assert f"results/{bad.name} is unreadable" in err and "moved to results/corrupt/" in err
    assert "Traceback" not in err
    assert _computed(out) == 2  # that file's trials, and nothing else
    assert (folder / "results" / "corrupt" / bad.name).is_file() and not bad.exists()
    assert numbers(store.read_rows()) == before  # the lost trials again, with the same numbers
    assert json.loads((folder / "summary.json").read_text())["complete"] is True


@pytest.mark.parametrize("damage, why", [
    (lambda p: p.write_text(p.read_text()[:40]), "is unreadable (truncated or not JSON"),
    (lambda p: p.write_bytes(b""), "is unreadable (truncated or not JSON"),
    (lambda p: p.write_text("[1, 2]"), "is not a campaign description"),
    (lambda p: p.write_bytes(b"\xff\xfe\x00garbage"), "is unreadable (truncated or not JSON"),
    (lambda p: p.unlink(), "is missing"),
])
def test_an_unreadable_campaign_json_is_named_and_written_again(folder, capsys, damage, why):
    spec_file = folder / "campaign.json"
    good = json.loads(spec_file.read_text())
    damage(spec_file)
    capsys.readouterr()
    assert _campaign(folder) == 0
    out, err = capsys.readouterr()
    assert f"campaign.json {why}" in err and "writing campaign.json again" in err
    assert _computed(out) == 0  # no trial belonged to campaign.json: nothing to run again
    assert json.loads(spec_file.read_text()) == good


def test_unreadable_campaign_json_with_results_of_unknown_origin_is_refused(folder, capsys):
    # a results file written without the campaign's identity (e.g. by hand): nothing vouches for it
    first = ResultStore(folder).files()[0]
    pq.write_table(pq.read_table(first).replace_schema_metadata(None), first)
    (folder / "campaign.json").write_text("{")
    capsys.readouterr()
    assert _campaign(folder) == 2
    err = capsys.readouterr().err
    assert "campaign.json is unreadable" in err and f"results/{first.name} does not say which campaign" in err
    assert (folder / "campaign.json").read_text() == "{"  # left as it was


def test_a_results_file_of_another_campaign_is_refused(folder, tmp_path, capsys):
    other = tmp_path / "other"
    assert main([*BASE, *CAMPAIGN[:-1], "6", "--out", str(other)]) == 0  # --seed 6
    stranger = ResultStore(other).files()[0]
    shutil.copy(stranger, folder / "results" / stranger.name)
    capsys.readouterr()
    assert _campaign(folder) == 2
    err = capsys.readouterr().err
    assert f"results/{stranger.name} belongs to another campaign: --seed: stored 6, given 5" in err


def _with(flag: str, *values: str) -> list[str]:
    """CAMPAIGN with one flag's values replaced."""
    i = CAMPAIGN.index(flag)
    j = next((k for k in range(i + 1, len(CAMPAIGN)) if CAMPAIGN[k].startswith("--")), len(CAMPAIGN))
    return [*CAMPAIGN[:i], flag, *values, *CAMPAIGN[j:]]


# (the campaign's arguments, more arguments: argparse keeps the last of a repeated flag,
# and the later --set of a key holds)
@pytest.mark.parametrize("args, extra, words", [
    (_with("--trials", "2"), [], "--trials: stored 3, given 2"),
    (_with("--laws", "robust"), [], "--laws: stored nominal robust, given robust (leaves out nominal)"),
    (_with("--seed", "7"), [], "--seed: stored 5, given 7"),
    (CAMPAIGN, ["--set", "duration=2"], "duration: stored 1.0, given 2.0"),
    (CAMPAIGN, ["--paired"], "--paired: stored off, given on"),
    (CAMPAIGN, ["--own-estimator", "kalman"], "--own-estimator: stored 'measurement', given 'kalman'"),
    (_with("--sweep", "noise.delta_p=0.1"), [],
     "--sweep: stored noise.delta_p=0.1,0.3, given noise.delta_p=0.1 (leaves out the point noise.delta_p=0.3)"),
    (_with("--sweep", "noise.delta_v=0.0,0.1"), [], "--sweep keys: stored noise.delta_p, given noise.delta_v"),
])
def test_a_resume_that_would_replace_stored_results_is_refused_naming_the_difference(folder, capsys, args, extra,
                                                                                     words):
    def state():
        return {p.name: p.read_bytes() for p in [*ResultStore(folder).files(), folder / "campaign.json"]}

    before = state()
    capsys.readouterr()
    assert main([*BASE, *args, *extra, "--out", str(folder), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("formsafe campaign: error: --resume") and words in err, err
    assert "would replace stored results" in err
    assert state() == before  # nothing computed, nothing rewritten


def test_growth_computes_only_the_new_trials_and_equals_a_fresh_run(folder, tmp_path, capsys):
    store = ResultStore(folder)
    before = numbers(store.read_rows())
    grown = ["--trials", "4", "--laws", "robust", "qp", "nominal", "--sweep", "noise.delta_p=0.5,0.3,0.1", "--seed", "5"]
    capsys.readouterr()
    assert main([*BASE, *grown, "--out", str(folder), "--resume"]) == 0
    assert _computed(capsys.readouterr().out) == 4 * 3 * 3 - 12  # only the trials not stored
    after = numbers(store.read_rows())
    assert all(after[k] == v for k, v in before.items())
    fresh = tmp_path / "fresh"
    assert main([*BASE, *grown, "--out", str(fresh)]) == 0

    def unindexed(rows):  # a stored row keeps the point index it was stored with (0.1 was first)
        return {k: {c: v for c, v in r.items() if c != "point"} for k, r in rows.items()}

    assert unindexed(after) == unindexed(numbers(ResultStore(fresh).read_rows()))
    # and the summaries agree, the reordered sweep's point indices included
    resumed, scratch = (json.loads((d / "summary.json").read_text())["groups"] for d in (folder, fresh))
    assert resumed == scratch
