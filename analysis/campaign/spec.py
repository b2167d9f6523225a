"""What a campaign runs: scenario × laws × sweep points × M trials, and each trial's seed.

A sweep is a set of scenario keys, each with a list of values; the sweep points are the
Cartesian product of those lists (one key: one point per value).  Every point is
validated with `Scenario.with_overrides` when the campaign is planned, so an unknown key
or a value that breaks a scenario rule is refused before any trial runs.

Seeds.  Trial i of law L at sweep point P draws its noise from
``numpy.random.SeedSequence(campaign_seed, spawn_key=(h(L), h(P), i))``, the child that
spawning along the path (h(L), h(P), i) from the campaign's SeedSequence gives; h is the
first 32 bits of the SHA-256 of the law name and of the point's canonical JSON.  The seed
depends on nothing but the campaign seed and the trial's identity, so a trial's result
never depends on the worker that ran it, on the order, or on which other laws, points or
trial counts the campaign holds (adding a sweep value leaves every other trial's seed as
it was).  With ``paired=True`` the law is left out of the key: every law sees the same
noise draws (common random numbers, for paired comparisons of laws).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..scenario import HUMAN_ESTIMATORS, LAWS, OWN_ESTIMATORS, Scenario, ScenarioError

PAIRED_LAW_KEY = "*"  # the law component of the seed key when every law shares the noise


class CampaignError(ValueError):
    """Bad campaign input or an unusable output folder / scheduler; the message names it."""


@dataclass(frozen=True)
class SweepPoint:
    """One point of the sweep: its index, its overrides and the scenario they give."""

    index: int
    overrides: dict[str, Any]
    scenario: Scenario

    @property
    def key(self) -> str:
        """Canonical JSON of the overrides (the point's identity in seeds and in the store)."""
        return json.dumps(self.overrides, sort_keys=True, separators=(",", ":"))

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.overrides.items()) or "(base)"


@dataclass(frozen=True)
class TrialTask:
    """Everything one trial needs, picklable (it travels to process-pool and Dask workers)."""

    trial_id: str
    law: str
    point: int
    point_key: str
    index: int
    seed: int
    scenario: Scenario
    own_estimator: Optional[str] = None
    human_estimator: Optional[str] = None


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign: build it with `plan_campaign`."""

    scenario: Scenario
    trials: int
    laws: tuple[str, ...]
    sweep: tuple[tuple[str, tuple[Any, ...]], ...]
    seed: int
    points: tuple[SweepPoint, ...] = field(repr=False)
    paired: bool = False
    own_estimator: Optional[str] = None
    human_estimator: Optional[str] = None
    set_overrides: tuple[tuple[str, Any], ...] = ()  # the --set already applied to `scenario` (for display)

    def tasks(self) -> list[TrialTask]:
        """Every trial of the campaign, ordered law, point, index (the order does not matter);
        a deterministic group (no random draw reaches its law) has one trial, not `trials`."""
        return [TrialTask(trial_id(law, p.key, i), law, p.index, p.key, i,
                          trial_seed(self.seed, PAIRED_LAW_KEY if self.paired else law, p.key, i),
                          p.scenario, self.own_estimator, self.human_estimator)
                for law in self.laws for p in self.points for i in range(self.group_trials(law, p))]

    def is_deterministic(self, law: str, point: "SweepPoint") -> bool:
        """True when no random draw reaches this law at this point (see `deterministic`)."""
        from ..stack import estimator_kinds

        own, human = estimator_kinds(point.scenario, law, self.own_estimator, self.human_estimator)
        return deterministic(point.scenario, own, human)

    def group_trials(self, law: str, point: "SweepPoint") -> int:
        """Trials of one (law, point) group: `trials`, or 1 for a deterministic group, whose
        every trial would be the same run whatever its seed (a count of copies is no statistic)."""
        return 1 if self.is_deterministic(law, point) else self.trials

    @property
    def planned(self) -> int:
        """Trials of the whole campaign (deterministic groups counted once)."""
        return sum(self.group_trials(law, p) for law in self.laws for p in self.points)

    def identity(self) -> dict[str, Any]:
        """What must match for a stored result to belong to this campaign (checked on --resume)."""
        return {"scenario_sha256": self.scenario.digest(), "seed": self.seed, "paired": self.paired,
                "own_estimator": self.own_estimator, "human_estimator": self.human_estimator}

    def to_json(self) -> dict[str, Any]:
        return {**self.identity(), "scenario": self.scenario.name, "scenario_source": self.scenario.source,
                "scenario_data": self.scenario.data, "trials": self.trials, "laws": list(self.laws),
                "sweep": {k: list(v) for k, v in self.sweep}, "set": dict(self.set_overrides),
                "points": [{"index": p.index, "overrides": p.overrides, "key": p.key} for p in self.points]}


# The vehicle model's own random processes (estimation.vehicle): wander and velocity noise
# move the true robots; the reported position's error is left out of truth estimates, but
# counted here too so that "deterministic" is never claimed for a random run.
VEHICLE_NOISE = ("sigma_w", "sigma_v", "sigma_b")


def deterministic(scenario: Scenario, own: str, human: str) -> bool:
    """No random draw reaches the law: exact estimates (truth/truth: no measurement noise,
    no dropout) and a vehicle without wander, velocity noise or position error.  Then every
    trial of the group is the same run, whatever its seed."""
    axes = scenario.vehicle.axes()
    return own == "truth" and human == "truth" and not any(np.any(getattr(axes, k) > 0) for k in VEHICLE_NOISE)


def trial_id(law: str, point_key: str, index: int) -> str:
    return f"{law}|{point_key}|{index}"


def _key32(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def trial_seed(campaign_seed: int, law: str, point_key: str, index: int) -> int:
    """The seed of one trial (see the module docstring): a 63-bit integer for `simulate`."""
    ss = np.random.SeedSequence(campaign_seed, spawn_key=(_key32(law), _key32(point_key), index))
    return int(ss.generate_state(1, np.uint64)[0]) & (2**63 - 1)


def parse_sweep(items: list[str]) -> list[tuple[str, list[Any]]]:
    """``key=v1,v2,...`` strings -> [(key, [values])]; each value is read as TOML (a bare word
    is a string), so ``noise.sigma_x2=0.05,0.1`` gives floats and ``law=robust,nominal`` strings."""
    out: list[tuple[str, list[Any]]] = []
    for item in items:
        if "=" not in item:
            raise CampaignError(f"--sweep {item!r}: expected key=v1,v2,...")
        key, raw = (s.strip() for s in item.split("=", 1))
        if not key or not raw:
            raise CampaignError(f"--sweep {item!r}: expected key=v1,v2,... with at least one value")
        try:
            values = tomllib.loads(f"v = [{raw}]")["v"]
        except tomllib.TOMLDecodeError:
            values = [_toml_or_word(v.strip()) for v in raw.split(",")]
        if any(k == key for k, _ in out):
            raise CampaignError(f"--sweep {key}: given twice (put every value in one --sweep)")
        out.append((key, values))
    return out


def _toml_or_word(raw: str) -> Any:
    if not raw:
        raise CampaignError("--sweep: an empty value (two commas in a row?)")
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


MAX_TRIALS = 1_000_000  # per law and sweep point
MAX_CAMPAIGN = 1_000_000  # trials in all: every one is planned (~300 B) and its row held in memory


def plan_campaign(scenario: Scenario, trials: int, laws: Optional[list[str]] = None,
                  sweep: Optional[list[tuple[str, list[Any]]]] = None, seed: int = 0, paired: bool = False,
                  own_estimator: Optional[str] = None, human_estimator: Optional[str] = None,
                  set_overrides: Optional[dict[str, Any]] = None) -> CampaignSpec:
    """Check every input and every sweep point; return the campaign.  Raises `CampaignError`
    (or `ScenarioError` for a sweep value that breaks a scenario rule) before anything runs.

    set_overrides: the ``--set`` overrides already applied to `scenario`, kept only to print
    the command that reproduces a trial.
    """
    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= MAX_TRIALS:
        raise CampaignError(f"trials = {trials!r}: must be an integer from 1 to {MAX_TRIALS}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise CampaignError(f"seed = {seed!r}: must be an integer, 0 ≤ seed < 2⁶³")
    laws = list(laws) if laws else [scenario.get("law")]
    for law in laws:
        if law not in LAWS:
            raise CampaignError(f"law {law!r}: must be one of {', '.join(LAWS)}")
    if len(set(laws)) != len(laws):
        raise CampaignError(f"laws {laws}: a law is given twice")
    if own_estimator is not None and own_estimator not in OWN_ESTIMATORS:
        raise CampaignError(f"own estimator {own_estimator!r}: must be one of {', '.join(OWN_ESTIMATORS)}")
    if human_estimator is not None and human_estimator not in HUMAN_ESTIMATORS:
        raise CampaignError(f"human estimator {human_estimator!r}: must be one of {', '.join(HUMAN_ESTIMATORS)}")
    sweep = [(k, list(v)) for k, v in (sweep or [])]
    for key, values in sweep:
        if key == "seed":
            raise CampaignError("--sweep seed: trials already draw their own seeds (use --trials and --seed)")
        if not values:
            raise CampaignError(f"--sweep {key}: no values")
    size = trials * len(laws) * math.prod(len(v) for _, v in sweep)
    if size > MAX_CAMPAIGN:  # before the points are built: a sweep's product can be astronomical
        raise CampaignError(f"{size} trials (--trials × laws × sweep points): at most {MAX_CAMPAIGN} in one campaign")
    points = _points(scenario, sweep)
    if human_estimator == "set-membership":
        _check_set_membership(points)
    _check_stacks(points, laws, own_estimator, human_estimator)
    return CampaignSpec(scenario, trials, tuple(laws), tuple((k, tuple(v)) for k, v in sweep), seed,
                        tuple(points), paired, own_estimator, human_estimator,
                        tuple((set_overrides or {}).items()))


def _check_set_membership(points: list[SweepPoint]) -> None:
    """--estimator set-membership: what it needs of each point's scenario, before any trial runs
    (a scenario naming it is checked at load already)."""
    from estimation import ConfigError

    from ..estimators import check_set_membership

    for p in points:
        try:
            check_set_membership(p.scenario.data, p.scenario.human_path, float(p.scenario.get("dt")))
        except ConfigError as err:
            raise CampaignError(f"--estimator set-membership{'' if not p.overrides else ' at ' + p.label}: "
                                f"{err}") from None


def _check_stacks(points: list["SweepPoint"], laws: list[str], own: Optional[str], human: Optional[str]) -> None:
    """Every law at every sweep point builds a stack (as `simulate` checks at start): a
    campaign never runs a thousand trials into an error its first trial would raise."""
    from ..stack import StackConfigError, check_stack

    for p in points:
        for law in laws:
            try:
                check_stack(p.scenario, law, own, human)
            except StackConfigError as exc:
                where = "" if p.label == "(base)" else f" at {p.label}"
                raise CampaignError(f"--laws {law}{where}: {exc}") from None


def _points(scenario: Scenario, sweep: list[tuple[str, list[Any]]]) -> list[SweepPoint]:
    keys = [k for k, _ in sweep]
    points, seen = [], set()
    for combo in itertools.product(*(v for _, v in sweep)):
        raw = dict(zip(keys, combo))
        try:
            s = scenario.with_overrides(raw)
        except ScenarioError as exc:
            raise ScenarioError(f"--sweep ({scenario.source})", exc.key, exc.value, exc.rule) from None
        # the validated (coerced) values, so 1 and 1.0 are one point with one seed
        overrides = {k: s.get(k) for k in keys}
        p = SweepPoint(len(points), overrides, s)
        if p.key in seen:
            raise CampaignError(f"--sweep: the point {p.label} appears twice")
        seen.add(p.key)
        points.append(p)
    return points
