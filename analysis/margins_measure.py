"""`formsafe margins --measure N`: the largest value measured for each term of a margin budget.

Each term of `analysis.budget.MarginBudget` bounds something a simulation knows exactly (the
true state): ρ₁ the own-position error ‖x_i − x̂_i‖, ρ_track how deep the estimates go into a
robust disc (the overshoot after the law turns a robot, half the depth for a pair), e_x and e_v
the human-estimate errors.  The runtime-assurance watch (`analysis.monitor.AssumptionWatch`)
records them every step of every run; this module runs N seeds and writes the largest beside
each bound, with the share of robot-steps at which the bound held.
"""

from __future__ import annotations

from typing import Optional

from .budget import MarginBudget
from .progress import progress_bar


def measure_budget(budget: MarginBudget, scenario, law: Optional[str], seeds: int, progress: bool = False) -> int:
    """Simulate seeds 1..N and fill each term's ``measured``; returns the number of runs with a
    breach of an assumption or bound (then the table says so beside the term)."""
    from .simulate import simulate

    worst: dict[str, float] = {}
    held: dict[str, float] = {}
    breached = 0
    bar = progress_bar(progress, seeds, f"margins {scenario.name}", "run")
    try:
        for seed in range(1, seeds + 1):
            m = simulate(scenario, law=law, seed=seed).metrics
            breached += int(bool(m.get("assumption_breaches")) or not m.get("safe", True))
            for name, rec in (m.get("bounds") or {}).items():
                if rec.get("max_measured") is not None:
                    worst[name] = max(worst.get(name, 0.0), float(rec["max_measured"]))
                if rec.get("held_fraction") is not None:
                    held[name] = min(held.get(name, 1.0), float(rec["held_fraction"]))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    where = f"largest over {seeds} simulated run(s) of {scenario.name} ({law or scenario.get('law')}), against the truth"
    for term in budget.terms:
        if term.name in worst:
            term.measured = worst[term.name]
            term.measured_where = where + "; lowest share of robot-steps within the bound: " + ", ".join(
                f"{k} {v:.4f}" for k, v in sorted(held.items()))
    return breached
