"""Each margin term measured against PX4's own ground truth (../shared/px4-sih).

Two kinds of recording carry the truth:

* formation flights with ``px4_truth.npz`` beside their log (PX4's ground-truth position aligned
  to every logged step): the vehicle filter of a scenario is replayed over what the flight
  measured (the reported positions) and sent (the setpoints), and its error against the truth
  is set beside that scenario's ρ₁(t); the flight's own estimates give the human-estimate error
  (the leader's true path is known) and how deep they went into the flown robust discs;
* identification runs with ``*_truth.csv`` segments (run3): at every command reversal of an axis
  (the situation ρ_track bounds: the law turns a robot round), how far the true position went
  on in the old direction — from the reversal, or with the dead-time prediction from the
  moment the new command takes effect — until the vehicle turned.

`formsafe margins SCENARIO --px4 FOLDER...` prints them beside the bounds.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

REVERSAL_MIN_SPEED = 0.2  # [m/s]: smaller commands on either side are not a reversal the law makes
REVERSAL_WINDOW = 5.0     # [s]: the longest the vehicle is followed after a reversal
FORMATION_PHASE = 0       # a flight log's "phase" field during the formation (1: a failsafe's hold)


class PX4DataError(ValueError):
    """A folder that is not a recording this module can measure (named, with why)."""


def is_truth_flight(folder: Path) -> bool:
    return (folder / "log" / "meta.json").is_file() and (folder / "px4_truth.npz").is_file()


def is_truth_run(folder: Path) -> bool:
    return folder.is_dir() and any(folder.glob("*_truth.csv"))


def flight_terms(folder: Path, scenario) -> dict[str, Any]:
    """ρ₁ (the scenario's vehicle filter replayed on the flight), e_x and the estimates' depth (as
    flown) against PX4's ground truth; see the module docstring."""
    from .log import read_log

    meta, arrays = read_log(folder / "log")
    truth = np.load(folder / "px4_truth.npz")
    x_true, t = np.asarray(truth["x_true_px4"], float), np.asarray(truth["t"], float)
    n = min(len(t), len(arrays["t"]))
    if n < 10:
        raise PX4DataError(f"{folder}: fewer than 10 steps with ground truth")
    formation = _formation_rows(arrays, n)
    means, rho, rows = _replay_own_filter(scenario, arrays, formation)
    err = np.linalg.norm(means - x_true[rows], axis=-1)
    rho = rho[:, None]
    own_flown = np.linalg.norm(arrays["x_hat"][formation] - x_true[formation], axis=-1)
    hh, ht = arrays["human_hat"][formation], arrays["human_true"][formation]
    ex = np.linalg.norm(hh - ht[:, None, :], axis=-1)
    return {"folder": str(folder), "steps": int(formation.sum()),
            "rho1_replayed_max": float(np.nanmax(err)), "rho1_replayed_held": float(np.mean(err <= rho)),
            "rho1_bound_steady": float(scenario.rho1),
            "own_error_as_flown_max": float(np.nanmax(own_flown)),
            "reported_minus_true_std": np.std(arrays["x_meas"][formation] - x_true[formation], axis=(0, 1)).tolist(),
            "e_x_as_flown_max": float(np.nanmax(ex)), "human_estimator_flown": meta.get("estimators", {}).get("human"),
            "depth_as_flown_max": _flown_depth(meta, arrays, formation)}


def _formation_rows(arrays: dict, n: int) -> NDArray[np.bool_]:
    """The steps of the formation phase (the flight's own 'phase' field), within the truth."""
    rows = np.zeros(len(arrays["t"]), bool)
    rows[:n] = True
    phase = arrays.get("phase")
    if phase is not None:
        rows &= np.asarray(phase) == FORMATION_PHASE
    if not rows.any():
        raise PX4DataError("the log holds no formation step")
    return rows


def _replay_own_filter(scenario, arrays: dict, rows: NDArray[np.bool_]) -> tuple[NDArray, NDArray, NDArray]:
    """The scenario's own-position filter run over the flight's reported positions and sent
    setpoints from the first complete sample on; returns (x̂ per step and robot, ρ₁(t) per step,
    the log rows they belong to)."""
    from .estimators import own_estimator

    idx = np.flatnonzero(rows)
    z, u, t = arrays["x_meas"][idx], arrays["u_cmd"][idx], arrays["t"][idx]
    kf = own_estimator(scenario.get("estimation.own"), scenario.data, z.shape[1], float(scenario.get("dt")))
    first = np.all(np.isfinite(z), axis=(1, 2))
    k0 = int(np.flatnonzero(first)[0])
    kf.reset(z[k0])
    means, rhos = [], []
    for k in range(k0, len(idx)):
        if k > k0:
            kf.predict(u[k - 1], float(t[k] - t[k - 1]))
            kf.update(z[k])
        means.append(kf.mean.copy())
        rhos.append(kf.rho1())
    return np.array(means), np.array(rhos), idx[k0:]


def _flown_depth(meta: dict, arrays: dict, rows: NDArray[np.bool_]) -> float:
    """The deepest the flown estimates went into the flown robust discs (ρ_track's quantity)."""
    from types import SimpleNamespace

    from .monitor import estimate_depths

    p = meta.get("params") or {}
    if not p:
        return float("nan")
    params = SimpleNamespace(d_s=p["d_s"], d_s_h=p["d_s_h"], R=p["R"], x0=meta["scenario_data"]["workspace"]["x0"])
    worst = 0.0
    for k in np.flatnonzero(rows):
        pair, human, disc = estimate_depths(arrays["x_hat"][k], arrays["human_hat"][k], params)
        worst = max(worst, float(np.max(np.concatenate([pair / 2.0, human, disc]))))
    return worst


# --- reversals in the identification runs -----------------------------------------------------
def _read_segment(csv_path: Path) -> tuple[NDArray, NDArray]:
    """(command rows t, vn, ve) and the matching truth rows (t, n, e) of one segment."""
    cmds = []
    with open(csv_path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if row["kind"] == "cmd":
                cmds.append((float(row["t"]), float(row["vn_cmd"]), float(row["ve_cmd"])))
    truth = np.loadtxt(csv_path.with_name(csv_path.stem + "_truth.csv"), delimiter=",", skiprows=1, usecols=(0, 1, 2))
    return np.array(cmds), truth


def reversal_overshoots(run: Path, delay: tuple[float, float], predicted: bool) -> list[dict[str, Any]]:
    """Every sign change of a command axis (both sides ≥ REVERSAL_MIN_SPEED) in the run's
    segments with truth: how far the true position went on in the old direction, measured from
    the reversal (or from t + θ of that axis with the prediction) until the vehicle turned, within
    the command's next change (+ θ) and REVERSAL_WINDOW.  delay: θ per world axis (east, north)."""
    out = []
    for seg in sorted(run.glob("*.csv")):
        if seg.name.endswith("_truth.csv") or not seg.with_name(seg.stem + "_truth.csv").is_file():
            continue
        cmds, truth = _read_segment(seg)
        for axis, col, tcol in (("east", 2, 2), ("north", 1, 1)):
            theta = delay[0] if axis == "east" else delay[1]
            u = cmds[:, col]
            change = np.flatnonzero(np.diff(u) != 0.0) + 1
            for j, k in enumerate(change):
                old, new = u[k - 1], u[k]
                if not (old * new < 0 and min(abs(old), abs(new)) >= REVERSAL_MIN_SPEED):
                    continue
                t_c = cmds[k, 0]
                t_next = cmds[change[j + 1], 0] if j + 1 < len(change) else np.inf
                t0 = t_c + (theta if predicted else 0.0)
                t1 = min(t_next + theta, t_c + REVERSAL_WINDOW)
                ts, xs = truth[:, 0], truth[:, tcol]
                inside = (ts >= t0) & (ts <= t1)
                if inside.sum() < 3:
                    continue
                x0 = float(np.interp(t0, ts, xs))
                travel = np.sign(old) * (xs[inside] - x0)
                out.append({"segment": seg.name, "axis": axis, "t": float(t_c), "from": float(old), "to": float(new),
                            "overshoot": float(max(travel.max(), 0.0))})
    return out


def px4_measurements(folders: list[Path], scenario) -> dict[str, Any]:
    """What `formsafe margins --px4` prints: per flight folder the flight terms, per run folder the
    reversals' largest overshoot, with and without the dead-time prediction."""
    flights, runs = [], []
    delay = tuple(float(v) for v in scenario.vehicle.axes().theta)
    for f in folders:
        f = Path(f)
        if is_truth_flight(f):
            flights.append(flight_terms(f, scenario))
        elif is_truth_run(f):
            rev = {p: reversal_overshoots(f, delay, p) for p in (False, True)}
            if not rev[False]:
                raise PX4DataError(f"{f}: no command reversal of at least {REVERSAL_MIN_SPEED} m/s on both sides")
            runs.append({"folder": str(f), "reversals": len(rev[False]),
                         "overshoot_max": max(r["overshoot"] for r in rev[False]),
                         "overshoot_predicted_max": max(r["overshoot"] for r in rev[True]),
                         "worst": max(rev[True], key=lambda r: r["overshoot"])})
        else:
            raise PX4DataError(f"{f}: neither a flight folder with px4_truth.npz nor a run folder with *_truth.csv")
    return {"flights": flights, "runs": runs}


def _names(items: list[dict]) -> str:
    return ", ".join(Path(f["folder"]).name for f in items)


def fill_budget(budget, measured: dict[str, Any], predicted: bool, scenario_human: str) -> None:
    """Put the largest PX4-measured value beside each term it bounds (e_x only when the flights
    flew this scenario's human estimator: another estimator's error says nothing of this bound)."""
    fl, runs = measured["flights"], measured["runs"]
    where: list[str] = []
    if fl:
        _set(budget, "rho1", max(f["rho1_replayed_max"] for f in fl))
        held = min(f["rho1_replayed_held"] for f in fl)
        where.append(f"ρ₁: this scenario's own-position filter replayed on {_names(fl)} (what they measured and sent) "
                     f"against PX4's ground truth, within ρ₁(t) at {held:.2%} of robot-steps or more")
        flown = sorted({str(f["human_estimator_flown"]) for f in fl})
        if flown == [scenario_human]:
            _set(budget, "e_x", max(f["e_x_as_flown_max"] for f in fl))
            where.append(f"e_x: the {scenario_human} estimator as flown against the leader's path")
        else:
            where.append(f"e_x not measured on PX4: {_names(fl)} flew the {', '.join(flown)} estimator, this scenario "
                         f"runs {scenario_human} (its error there: {max(f['e_x_as_flown_max'] for f in fl):.3f} m)")
    if runs:
        key = "overshoot_predicted_max" if predicted else "overshoot_max"
        _set(budget, "rho_track", max(r[key] for r in runs))
        where.append(f"ρ_track: the largest true overshoot after {sum(r['reversals'] for r in runs)} command reversals "
                     f"in {', '.join(Path(r['folder']).name for r in runs)}" +
                     (" (from when the new command takes effect: the dead-time prediction)" if predicted else ""))
    for t in budget.terms:
        if t.measured_px4 is not None:
            t.px4_where = "; ".join(where)


def _set(budget, name: str, value: float) -> None:
    try:
        term = budget[name]
    except KeyError:
        return
    term.measured_px4 = float(value)
