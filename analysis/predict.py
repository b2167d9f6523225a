"""Does the simulator predict a flight?  `formsafe predict FLIGHT_DIR`.

The simulator's job is to predict the flight (DESIGN.md): when it does not, the model
is wrong, not the vehicle.  `predict_flight` re-runs a flight log's scenario in
`simulate` as it was flown: the same law and estimators, the vehicles starting where
telemetry put them when the formation began, the leader on the path it really took
(the log's ``human_true``, as a t,x,y trajectory), for the formation's duration, with
several seeds (the wander and the noise are random), and puts the flight's headline
numbers beside the simulations':

* minimum robot–robot and robot–leader distances: predicted when the flight's value is
  within ``distance_tol`` (0.5 m) of the simulations' range; the simulations' distances
  are taken between positions with the white noise the flight's telemetry shows (a flight
  has no true position, and a noisy distance's minimum lies below the true one);
* goal error over the last 20 %: predicted when the flight's is within a factor
  ``goal_factor`` (2) of the simulations' range;
* violations of d_s, and the largest own-position error.

A vehicle model may be given (``vehicle``: a TOML file with a [vehicle] table) for a
log flown before the scenario had one; the own-position filter is then kept as flown:
a log without a [vehicle] table ran (26) as printed, so ``estimation.kalman.prediction``
is set to "command".
"""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .log import read_log
from .report import find_log
from .scenario import Scenario, validate

KEYS = ("min_interrobot_distance", "min_human_distance", "mean_goal_error_last_20pct", "safety_violations",
        "max_own_estimation_error")


def flown_scenario_data(meta: dict, arrays: dict, vehicle: Optional[Path], folder: Path) -> dict:
    """The log's scenario with the flight's start, leader path and duration (see the module docstring)."""
    data = copy.deepcopy(meta["scenario_data"])
    keep = arrays["phase"] == 0 if "phase" in arrays else np.ones(len(arrays["t"]), bool)
    t, xh = arrays["t"][keep], arrays["human_true"][keep]
    order = np.concatenate([[True], np.diff(t) > 1e-9])
    t, xh = t[order] - t[order][0], xh[order]
    path = folder / "leader.csv"
    path.write_text("t,x,y\n" + "".join(f"{a!r},{b!r},{c!r}\n" for a, (b, c) in zip(t.tolist(), xh.tolist())))
    data["human"] = {"start": [float(v) for v in xh[0]], "trajectory": str(path)}
    data["robots"]["initial"] = arrays["x_true"][keep][0].tolist()
    data["duration"] = float(t[-1] + data["dt"])
    data["seed"] = int(meta.get("seed", 0))
    data["law"] = meta["law"]
    est = meta.get("estimators", {})
    data.setdefault("estimation", {})
    data["estimation"]["own"], data["estimation"]["human"] = est.get("own", "kalman"), est.get("human", "measurement")
    if vehicle is not None:
        had_model = bool(data.get("vehicle"))
        data["vehicle"] = {"file": str(Path(vehicle).resolve())}
        if not had_model and data["estimation"]["own"] in ("kalman", "kalman-q"):
            data["estimation"].setdefault("kalman", {})["prediction"] = "command"  # what that flight ran
    return data


def predict_flight(flight_dir: Path | str, vehicle: Optional[Path | str] = None, seeds: int = 5,
                   distance_tol: float = 0.5, goal_factor: float = 2.0,
                   log: Optional[tuple[dict, dict]] = None, progress: Any = False) -> dict[str, Any]:
    """Simulate the flight `seeds` times and compare (returns the comparison as a dict);
    `log`: the flight's (meta, arrays) when already read; progress (`analysis.progress`): a bar
    or a line per simulation."""
    from .metrics import compute_metrics, without_truth
    from .progress import inner, progress_bar
    from .simulate import simulate

    log_dir = find_log(Path(flight_dir))
    meta, arrays = log if log is not None else read_log(log_dir)
    if not arrays:
        raise ValueError(f"{flight_dir}: the flight log holds no steps")
    # the formation phase, as simulated; the own-position error only where both sides have a truth
    flight = compute_metrics(_scenario(meta, log_dir), meta["law"], meta.get("seed", 0), _formation(arrays),
                             meta.get("outcome", {}))
    if meta.get("source") == "flight":
        flight = without_truth(flight)
    with tempfile.TemporaryDirectory() as tmp:
        data = flown_scenario_data(meta, arrays, Path(vehicle) if vehicle else None, Path(tmp))
        scenario = validate(data, f"{flight_dir} (as flown)", Path(tmp))
        sigma = telemetry_noise(_formation(arrays)["x_true"])
        bar = progress_bar(progress, seeds, f"predict {scenario.name}", "simulation")
        sims = []
        for k in range(seeds):
            seed = int(data["seed"]) + k
            sims.append(_measured_like_a_flight(simulate(scenario, seed=seed, progress=inner(progress)), sigma, seed))
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
    return compare(flight, sims, distance_tol, goal_factor) | {"scenario": scenario.name, "law": meta["law"],
                                                                 "vehicle": scenario.vehicle.to_table(), "seeds": seeds}


def measured_min_distances(x: np.ndarray, xh: np.ndarray) -> dict[str, Optional[float]]:
    """Minimum robot–robot and robot–leader distances of positions x (T, N, 2) and the
    leader's xh (T, 2), over the steps where they are finite."""
    diff = x[:, :, None, :] - x[:, None, :, :]
    d = np.sqrt(np.einsum("tijk,tijk->tij", diff, diff))
    d[:, np.arange(x.shape[1]), np.arange(x.shape[1])] = np.inf
    h = np.linalg.norm(x - xh[:, None, :], axis=-1)
    fin = lambda v: float(v[np.isfinite(v)].min()) if np.isfinite(v).any() else None  # noqa: E731
    return {"min_interrobot_distance": fin(d), "min_human_distance": fin(h)}


def telemetry_noise(x: np.ndarray) -> float:
    """The white noise σ of logged positions x (T, N, 2), from their second differences
    (x[k+1] − 2x[k] + x[k−1] = a·dt² + noise of std √6·σ; a·dt² is millimetres at 20 Hz),
    through the median absolute deviation (a manoeuvre's few large values do not count)."""
    d2 = (x[2:] - 2.0 * x[1:-1] + x[:-2]).ravel()
    d2 = d2[np.isfinite(d2)]
    if d2.size < 10:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def _measured_like_a_flight(sim: Any, sigma: float, seed: int) -> dict:
    """A simulation's metrics with its distances taken as a flight's are: between positions
    carrying the white noise σ of the flight's telemetry (`telemetry_noise`: the project's
    vehicles add the scenario's σ, PX4's estimate has next to none), not between true ones,
    since the minimum of a noisy distance lies below the true minimum and a flight has no
    other.  (The reported position's slow error σ_b is left out on both sides' account.)"""
    x = sim.arrays["x_true"]
    noisy = x + np.random.default_rng(seed).standard_normal(x.shape) * sigma
    return sim.metrics | measured_min_distances(noisy, sim.arrays["human_true"])


def _scenario(meta: dict, log_dir: Path) -> Scenario:
    src = meta.get("scenario_source", "log")
    return validate(meta["scenario_data"], src, Path(src).parent)


def _formation(arrays: dict) -> dict:
    keep = arrays["phase"] == 0 if "phase" in arrays else slice(None)
    return {k: v[keep] for k, v in arrays.items()}


def compare(flight: dict, sims: list[dict], distance_tol: float, goal_factor: float) -> dict[str, Any]:
    """The flight's numbers against the simulations' range, with a verdict per number."""
    rows = {}
    for key in KEYS:
        values = [s.get(key) for s in sims if s.get(key) is not None]
        f = flight.get(key)
        lo, hi = (min(values), max(values)) if values else (None, None)
        row: dict[str, Any] = {"flight": f, "sim_min": lo, "sim_max": hi,
                               "sim_mean": float(np.mean(values)) if values else None}
        if f is None and key in flight.get("null_reasons", {}):
            row["not_compared"] = flight["null_reasons"][key]  # said, not left to look like a missing number
        if f is not None and lo is not None:
            if key.startswith("min_"):
                row["predicted"] = bool(lo - distance_tol <= f <= hi + distance_tol)
                row["rule"] = f"within {distance_tol:g} m of the simulations' range"
            elif key.startswith("mean_goal"):
                row["predicted"] = bool(lo / goal_factor <= f <= hi * goal_factor)
                row["rule"] = f"within a factor {goal_factor:g} of the simulations' range"
        rows[key] = row
    verdicts = [r["predicted"] for r in rows.values() if "predicted" in r]
    return {"rows": rows, "predicted": bool(verdicts) and all(verdicts),
            "flight_completed": flight.get("completed"), "sims_completed": [s.get("completed") for s in sims]}


def markdown(result: dict) -> str:
    """The comparison as a Markdown table."""
    lines = [f"# Does the simulator predict the flight? {'yes' if result['predicted'] else 'no'}", "",
             f"scenario {result['scenario']}, law {result['law']}, {result['seeds']} simulations", "",
             "| quantity | flight | simulations (min – max) | predicted |", "|---|---|---|---|"]
    for key, r in result["rows"].items():
        fmt = (lambda v: "—" if v is None else f"{v:.3g}")
        verdict = {True: "yes", False: "**no**"}.get(r.get("predicted"), "")
        if "not_compared" in r:
            verdict = "not compared"
        lines.append(f"| {key} | {fmt(r['flight'])} | {fmt(r['sim_min'])} – {fmt(r['sim_max'])} | {verdict} |")
    notes = sorted({r["not_compared"] for r in result["rows"].values() if "not_compared" in r})
    return "\n".join(lines + [""] + [f"Not compared: {n}." for n in notes]) + "\n"
