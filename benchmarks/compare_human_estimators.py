"""Bound against measured error of the human estimators, over seeds (prints a Markdown table).

Both estimators run the robust law (27) on the same scenario and seeds (default
paper-sim-consistent, 10 seeds, its full 110 s):
  * active-passive (17)–(23): its bound is the constant certified worst case e_x, e_v
    (`analysis.estimators.human_bounds`, what `formsafe certify` uses; Theorem 2's (24) is
    reported there too, but its premise fails at Section V's gains);
  * set-membership: its bound is the per-step certified radius e_x(t), e_v(t) of the set
    (`estimation.set_membership`); the table gives its range over the runs, the largest
    error/bound ratio over every step (≤ 1 when the set holds) and the a priori bound over a
    step while a robot senses the human (`estimation.a_priori_bounds`).
The error of a step is the largest ‖x_h − x̂_h‖ (‖v_h − v̂_h‖) of the robots' estimates at the
sample; steps before the team's first samples (no estimate yet) are left out.  The law holds
v̂_h over the step while the human's velocity jumps at the path's corners, so the velocity error
is also given between the samples (the held estimate against every velocity the human has until
the next sample): what the active–passive e_v and the set's e_v over the hold (the QP's velocity
ball) bound, and larger than at the samples by about the corner's jump.
Run: .venv/bin/python benchmarks/compare_human_estimators.py [--seeds 10] [--scenario NAME] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from analysis.estimators import human_bounds
from estimation import a_priori_bounds
from analysis.scenario import load_scenario, parse_set
from analysis.simulate import simulate


def errors(arrays: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per step, the largest error over the robots' estimates: position, velocity."""
    ex = np.linalg.norm(arrays["human_hat"] - arrays["human_true"][:, None, :], axis=2).max(axis=1)
    ev = np.linalg.norm(arrays["human_vel_hat"] - arrays["human_vel_true"][:, None, :], axis=2).max(axis=1)
    return ex, ev


def velocity_error_between_samples(arrays: dict, path, dt: float) -> np.ndarray:
    """Per step, the largest ‖v_h(t) − v̂_h‖ over t in [t_k, t_k + dt) and the robots: v̂_h as the
    law holds it, v_h at the sample and just after each knot of the path inside the step."""
    vh_hat, out = arrays["human_vel_hat"], np.full(len(arrays["t"]), np.nan)
    for k, t in enumerate(arrays["t"]):
        seen = [arrays["human_vel_true"][k]] + [path.state(float(c) + 1e-9)[1]
                                                 for c in path.times[(path.times >= t) & (path.times < t + dt)]]
        out[k] = max(float(np.linalg.norm(vh_hat[k] - v, axis=1).max()) for v in seen)
    return out


def run(scenario, seeds: range) -> list[dict]:
    """Every seed's arrays and metrics."""
    out = []
    for seed in seeds:
        r = simulate(scenario, law="robust", seed=seed)
        out.append({"arrays": r.arrays, "metrics": r.metrics})
    return out


def row_active_passive(scenario, runs: list[dict]) -> str:
    b = human_bounds(scenario.data, scenario.human_path, scenario.offsets, float(scenario.get("dt")))
    ex = np.concatenate([errors(r["arrays"])[0] for r in runs])
    ev = np.concatenate([errors(r["arrays"])[1] for r in runs])
    started = np.isfinite(ex) & np.isfinite(ev)  # steps before the team's first samples hold no estimate
    ex, ev = ex[started], ev[started]
    between = np.concatenate([velocity_error_between_samples(r["arrays"], scenario.human_path,
                                                             float(scenario.get("dt"))) for r in runs])[started]
    held = np.mean((ex <= b.e_x) & (between <= b.e_v))
    return _row("active-passive (17)–(23)", f"{b.e_x:.3f} (constant)", ex, ex.max() / b.e_x,
                f"{b.e_v:.3f} (constant)", ev, between.max() / b.e_v, held, runs,
                f"; between samples {between.max():.3f}")


def row_set_membership(scenario, runs: list[dict]) -> str:
    a_priori, _ = a_priori_bounds(scenario.get("noise.delta_p"), scenario.get("noise.delta_v"),
                                  scenario.get("human.accel_max"), scenario.get("dt"))
    ex, ev, bx, bv, bv_hold, between = [], [], [], [], [], []
    for r in runs:
        a = r["arrays"]
        ok = np.isfinite(a["human_e_x"])
        e_x, e_v = errors(a)
        ex.append(e_x[ok]), ev.append(e_v[ok]), bx.append(a["human_e_x"][ok]), bv.append(a["human_e_v"][ok])
        bv_hold.append(a["e_v_bound"][:, 0][ok])  # what the QP's velocity ball uses until the next sample
        between.append(velocity_error_between_samples(a, scenario.human_path, float(scenario.get("dt")))[ok])
    ex, ev, bx, bv, bv_hold, between = (np.concatenate(v) for v in (ex, ev, bx, bv, bv_hold, between))
    held = np.mean((ex <= bx + 1e-9) & (ev <= bv + 1e-9) & (between <= bv_hold + 1e-9))
    return _row("set-membership", f"{bx.min():.3f}–{bx.max():.3f} per step (median {np.median(bx):.3f}; "
                f"a priori {a_priori:.3f})", ex, float(np.max(ex / bx)),
                f"{bv.min():.3f}–{bv.max():.3f} per step at the sample (median {np.median(bv):.3f}), "
                f"{bv_hold.min():.3f}–{bv_hold.max():.3f} over the hold", ev,
                float(np.max(between / bv_hold)), held, runs, f"; between samples {between.max():.3f}")


def _row(name, bx, ex, rx, bv, ev, rv, held, runs, between: str = "") -> str:
    dh = min(r["metrics"]["min_human_distance"] for r in runs)
    goal = max(r["metrics"]["mean_goal_error_last_20pct"] for r in runs)
    viol = sum(r["metrics"]["safety_violations"] for r in runs)
    return (f"| {name} | {bx} | {ex.max():.3f} (mean {ex.mean():.3f}) | {rx:.3f} | {bv} | {ev.max():.3f} "
            f"(mean {ev.mean():.3f}){between} | {rv:.3f} | {100 * held:.1f} % | {dh:.2f} | {goal:.2f} | {viol} |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-sim-consistent")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    overrides = parse_set(args.set)
    seeds = range(1, args.seeds + 1)
    print(f"{args.scenario}, robust law (27), seeds {seeds.start}–{seeds.stop - 1}" +
          (f", --set {' '.join(args.set)}" if args.set else ""))
    print("| human estimator | bound e_x [m] | largest ‖x_h − x̂_h‖ [m] | error/bound | bound e_v [m/s] "
          "| largest ‖v_h − v̂_h‖ [m/s] | error/bound | steps within bound | closest robot–human [m] "
          "| goal error, last 20 % [m] | violations |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for kind, row in (("active-passive", row_active_passive), ("set-membership", row_set_membership)):
        scenario = load_scenario(args.scenario, {**overrides, "estimation.human": kind})
        print(row(scenario, run(scenario, seeds)), flush=True)


if __name__ == "__main__":
    main()
