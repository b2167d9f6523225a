"""Monte Carlo campaigns: M trials of a scenario × laws × a parameter sweep.

    from analysis.campaign import plan_campaign, run
    spec = plan_campaign(load_scenario("paper-sim-consistent"), trials=1000, laws=["nominal", "robust"],
                         sweep=[("noise.delta_p", [0.1, 0.3])], seed=0)
    result = run(spec, "out/campaign", workers=2)        # or client=distributed.Client(...)
    result.statistics[0]["safety"]               # {"k", "n", "errors", "p", "ci95", "paper", "verdict"}

Modules: `spec` (the plan and the seeds), `trial` (one trial → one row), `store` (Parquet
batches, resume), `runner` (in-process, process pool, Dask), `stats` (Clopper–Pearson,
per-group statistics), `summary` (JSON, Markdown, HTML, plots), `cli` (`formsafe campaign`),
`demo` (the demo page's section).
"""

import importlib
from typing import Any

# Names are loaded on first use: process-pool and Dask workers import only
# analysis.campaign.trial (and what a simulation needs), not scipy.stats or pyarrow.
_EXPORTS = {
    "CampaignAborted": "runner", "CampaignRun": "runner", "connect": "runner", "run": "runner",
    "CampaignError": "spec", "CampaignSpec": "spec", "TrialTask": "spec", "parse_sweep": "spec",
    "plan_campaign": "spec", "trial_seed": "spec",
    "PAPER_PROBABILITY": "stats", "clopper_pearson": "stats", "group_statistics": "stats",
    "margin_probability": "stats", "ResultStore": "store", "run_trial": "trial", "demo_section": "demo",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'analysis.campaign' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
