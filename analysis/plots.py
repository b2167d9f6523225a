"""Plots like the paper's: snapshots with task locations (Fig. 2/5), distance to goal
over time (Fig. 5d), critical safety ratio over time (Fig. 3), estimation errors.

Every function takes the log arrays (see analysis.log) and writes one PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from .metrics import critical_ratio, goal_error  # noqa: E402

COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def save_figure(fig, path: Path) -> Path:
    """Write a figure as PNG through a temporary name and a rename, then close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{path.name}")
    fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    tmp.replace(path)
    return path


def snapshot_times(arrays: dict[str, NDArray], tasks: NDArray, count: int = 3) -> list[int]:
    """Step indices for snapshots: when the human reaches each task (Fig. 5a–c), else evenly spaced."""
    t = arrays["t"]
    idx = []
    for task in tasks[:count]:
        d = np.linalg.norm(arrays["human_true"] - task, axis=1)
        hits = np.flatnonzero(d < 0.05)
        if hits.size:
            idx.append(int(hits[0]))
    if len(idx) < count:
        idx = [int(round(f * (len(t) - 1))) for f in np.linspace(1 / count, 1, count)]
    idx[-1] = len(t) - 1
    return sorted(set(idx))


def snapshot_limits(arrays: dict[str, NDArray], tasks: NDArray, pad: float = 3.0,
                    x0: Optional[Sequence[float]] = None, R0: Optional[float] = None) -> tuple[NDArray, NDArray]:
    """Axis limits that hold every robot, the human and the tasks over the whole run (finite
    points only: a log's lost samples are NaN); with none finite, W_c (x0, R0) when given."""
    pts = np.concatenate([arrays["x_true"].reshape(-1, 2), arrays["human_true"], np.asarray(tasks).reshape(-1, 2)])
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        c, r = np.asarray(x0 if x0 is not None else (0.0, 0.0), float), float(R0 if R0 is not None else 1.0)
        pts = np.array([c - r, c + r])
    return pts.min(axis=0) - pad, pts.max(axis=0) + pad


def draw_snapshot(ax, arrays: dict[str, NDArray], k: int, tasks: NDArray, r_a: float, limits=None,
                  x0: Optional[Sequence[float]] = None, R0: Optional[float] = None, name: str = "robot",
                  position: str = "x_true", first: int = 0) -> None:
    """Trajectories up to step k, robots as discs of radius r_a, goals (×), starts (★ in each
    robot's colour), the human (●) with its path, tasks (◇) and W_c if given (Fig. 2/5).
    position: the array drawn as the robots' path ("x_true", or a flight's "x_hat"); first: the
    number of robot 0 in the legend (the paper counts from 1)."""
    x, xh, goal = arrays[position], arrays["human_true"], arrays["goal_true"]
    for i in range(x.shape[1]):
        c = COLORS[i % len(COLORS)]
        ax.plot(x[: k + 1, i, 0], x[: k + 1, i, 1], color=c, lw=1.2, label=f"{name} {i + first}")
        ax.plot(*x[0, i], marker="*", color=c, mec="k", mew=0.5, ms=11, ls="none",
                label="start (★)" if i == 0 else None)
        if np.isfinite(x[k, i]).all():  # a lost sample has no disc (a NaN patch breaks the layout)
            ax.add_patch(plt.Circle(x[k, i], r_a, color=c, alpha=0.35))
        ax.plot(*goal[k, i], marker="x", color=c, ms=7, ls="none", label="goal x_h + d_i (×)" if i == 0 else None)
    ax.plot(xh[: k + 1, 0], xh[: k + 1, 1], "k--", lw=1, label="human's path")
    ax.plot(*xh[k], marker="o", color="k", ms=7, ls="none", label="human (●)")
    if len(tasks):
        ax.plot(tasks[:, 0], tasks[:, 1], "D", color="tab:red", ms=8, mfc="none", label="task (◇)")
    if x0 is not None and R0 is not None:
        ax.add_patch(plt.Circle(x0, R0, fill=False, ls=":", color="gray"))
    lo, hi = limits if limits is not None else snapshot_limits(arrays, tasks)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (east)")
    ax.grid(alpha=0.3)


def plot_snapshots(arrays: dict[str, NDArray], meta: dict, tasks: NDArray, path: Path,
                   r_a: float, x0: Sequence[float], R0: float, position: str = "x_true",
                   faint: Optional[str] = None) -> Path:
    """Trajectories up to each snapshot, robots as discs of radius r_a, goals, tasks (Fig. 2/5).
    position: the path drawn (a flight's filtered estimate "x_hat"); faint: another drawn
    thin beneath it (a flight's raw telemetry), so that the estimate reads and the raw stays seen."""
    snaps = snapshot_times(arrays, tasks)
    fig, axes = plt.subplots(1, len(snaps), figsize=(4.6 * len(snaps), 4.6), squeeze=False)
    limits = snapshot_limits(arrays, tasks, x0=x0, R0=R0)
    for ax, k in zip(axes[0], snaps):
        if faint is not None:
            for i in range(arrays[faint].shape[1]):
                ax.plot(arrays[faint][: k + 1, i, 0], arrays[faint][: k + 1, i, 1], color=COLORS[i % len(COLORS)],
                        lw=0.5, alpha=0.3, label="raw telemetry (faint)" if i == 0 else None)
        draw_snapshot(ax, arrays, k, tasks, r_a, limits, x0, R0, position=position)
        ax.set_title(f"t = {arrays['t'][k]:.1f} s")
    axes[0][0].set_ylabel("y [m] (north)")
    axes[0][-1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7)  # beside the map, over no robot
    what = "filtered estimates x̂_i" if position == "x_hat" else "robots"
    fig.suptitle(f"{meta.get('scenario')} — law {meta.get('law')}: {what} (discs of r_a), goals (×), human (●), "
                 "start (★), tasks (◇)")
    return save_figure(fig, path)


def mark_events(ax, events: Sequence[dict], outcome: Optional[dict] = None) -> None:
    """Violations as red spans, deadlocks as orange lines, a failsafe as a black dashed line."""
    labelled = set()

    def label(name: str) -> Optional[str]:
        if name in labelled:
            return None
        labelled.add(name)
        return name

    for e in events:
        if e.get("event") == "violation" and e.get("phase") == "end":
            ax.axvspan(e["t_start"], max(e.get("t_end") or e["t_start"], e["t_start"] + 0.05), color="tab:red",
                       alpha=0.25, lw=0, label=label("violation of d_s / W_c"))
        elif e.get("event") == "violation" and e.get("phase") == "start" and not any(
                f.get("event") == "violation" and f.get("phase") == "end" and f.get("t_start") == e["t_start"]
                and f.get("robots") == e.get("robots") for f in events):
            ax.axvline(e["t_start"], color="tab:red", lw=1.5, label=label("violation of d_s / W_c"))
        elif e.get("event") == "stuck":
            ax.axvline(e["t"], color="tab:orange", lw=1.2, ls=":", label=label("deadlock (robot at rest)"))
        elif e.get("event") == "assumption" and e.get("phase") != "start":
            ax.axvspan(e["t_start"], max(e.get("t_end") or e["t_start"], e["t_start"] + 0.05), color="tab:purple",
                       alpha=0.15, lw=0, label=label("assumption or bound breached"))
    fs = (outcome or {}).get("failsafe")
    if fs:
        ax.axvline(fs["t"], color="k", lw=1.2, ls="--", label=label(f"failsafe: {fs['reason']}"))


def plot_goal_distance(arrays: dict[str, NDArray], meta: dict, path: Path,
                       rho_max: Optional[float] = None, events: Sequence[dict] = ()) -> Path:
    """‖x_i − x_id‖ over time for every robot (Fig. 5d / Fig. 7)."""
    ge = goal_error(arrays)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    mark_events(ax, events, meta.get("outcome"))
    for i in range(ge.shape[1]):
        ax.plot(arrays["t"], ge[:, i], color=COLORS[i % len(COLORS)], label=f"robot {i}")
    if rho_max is not None:
        ax.axhline(rho_max, color="k", ls="--", lw=1, label=f"ρ_max = {rho_max:.2f} m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖x_i − x_id‖ [m]")
    ax.set_title("distance to goal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_critical_ratio(arrays: dict[str, NDArray], meta: dict, path: Path, d_s_robust: float,
                        events: Sequence[dict] = (), d_s_h_robust: Optional[float] = None) -> Path:
    """max_{j≠i} d_s_robust / d_ij over time (Fig. 3 / Fig. 8), the human's distance against its
    own robust distance when it differs; safe below 1."""
    cr = critical_ratio(arrays, d_s_robust, d_s_h_robust)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    mark_events(ax, events, meta.get("outcome"))
    for i in range(cr.shape[1]):
        ax.plot(arrays["t"], cr[:, i], color=COLORS[i % len(COLORS)], label=f"robot {i}")
    ax.axhline(1.0, color="tab:red", ls="--", lw=1, label="1 (contact with the robust disc)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("max_j d_s,robust / d_ij")
    human = "" if d_s_h_robust is None or abs(d_s_h_robust - d_s_robust) < 1e-9 else \
        f", d_s,h,robust = {d_s_h_robust:.3g} m for the human"
    ax.set_title(f"critical safety ratio (d_s,robust = {d_s_robust:.3g} m{human}; robots and human)", fontsize=10)
    finite = cr[np.isfinite(cr)]
    ax.set_ylim(0, max(1.1, float(finite.max()) * 1.05 if finite.size else 1.1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_estimation_errors(arrays: dict[str, NDArray], meta: dict, path: Path,
                           bounds: Optional[dict[str, Any]] = None) -> Path:
    """‖x_i − x̂_i‖ against ρ₁, ‖x_h − x̂_h‖ and ‖v_h − v̂_h‖ against e_x, e_v where known
    (a number, or one value per step: the set-membership estimator's e_x(t), e_v(t))."""
    bounds = bounds or {}
    t = arrays["t"]
    own = np.linalg.norm(arrays["x_true"] - arrays["x_hat"], axis=-1)
    hp = np.linalg.norm(arrays["human_hat"] - arrays["human_true"][:, None, :], axis=-1)
    hv = np.linalg.norm(arrays["human_vel_hat"] - arrays["human_vel_true"][:, None, :], axis=-1)
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    for ax, err, title, bound_line in (
        (axes[0], own, "own position ‖x_i − x̂_i‖ [m]", ("ρ₁", arrays["rho1"].max(axis=1))),
        (axes[1], hp, "human position ‖x_h − x̂_h‖ [m]", ("e_x", bounds.get("e_x"))),
        (axes[2], hv, "human velocity ‖v_h − v̂_h‖ [m/s]", ("e_v", bounds.get("e_v"))),
    ):
        for i in range(err.shape[1]):
            ax.plot(t, err[:, i], color=COLORS[i % len(COLORS)], lw=0.8, label=f"robot {i}")
        name, b = bound_line
        if b is not None:
            ax.plot(t, np.broadcast_to(b, t.shape), "k--", lw=1, label=f"{name} (bound)")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)  # every panel: its bound (ρ₁, e_x, e_v) is a dashed line of its own
    fig.suptitle(f"{meta.get('scenario')} — law {meta.get('law')}: estimation errors against their bounds "
                 f"(own {meta.get('estimators', {}).get('own', '?')}, human {meta.get('estimators', {}).get('human', '?')})")
    return save_figure(fig, path)


def plot_qp_correction(arrays: dict[str, NDArray], meta: dict, path: Path, events: Sequence[dict] = ()) -> Path:
    """The QP filter's change of the command over time: ‖u_filtered,i − u_law,i‖ per robot
    (speed-limit clipping included, thin) and the barrier-forced part, the law's violation of
    the robot's worst barrier row (2)/(8) (thick): where it is 0 no barrier row binds."""
    from .metrics import BINDING_TOL

    t = arrays["t"]
    iv = np.nan_to_num(np.asarray(arrays["qp_intervention"], float), nan=0.0)
    deficit = np.nan_to_num(np.asarray(arrays["qp_barrier_deficit"], float), nan=0.0)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    mark_events(ax, events, meta.get("outcome"))
    for i in range(iv.shape[1]):
        c = COLORS[i % len(COLORS)]
        ax.plot(t, iv[:, i], color=c, lw=0.6, alpha=0.5, label=f"robot {i}: ‖u − u_law‖" if i == 0 else None)
        ax.plot(t, deficit[:, i], color=c, lw=1.4, label=f"robot {i}: barrier-forced")
    share = float((deficit.max(axis=1) > BINDING_TOL).mean())
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m/s]")
    ax.set_title(f"QP filter's correction (a barrier row binds on {100 * share:.1f} % of the steps)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def plot_distances(arrays: dict[str, NDArray], meta: dict, path: Path, d_s: float, d_s_h: float,
                   d_s_robust: float, d_s_h_robust: float, events: Sequence[dict] = ()) -> Path:
    """Each robot's true distance to its nearest neighbour and to the human over time (the interval
    minima over substeps), with Problem 1's d_s (solid) and the law's robust distances (dashed)."""
    t = arrays["t"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharex=True)
    for ax, key, limit, robust, what in ((axes[0], "min_dist_robot", d_s, d_s_robust, "to the nearest robot"),
                                         (axes[1], "min_dist_human", d_s_h, d_s_h_robust, "to the human")):
        mark_events(ax, events, meta.get("outcome"))
        d = np.asarray(arrays[key], float)
        for i in range(d.shape[1]):
            ax.plot(t, d[:, i], color=COLORS[i % len(COLORS)], lw=1.1, label=f"robot {i}")
        ax.axhline(limit, color="k", lw=1.4, label=f"d_s = {limit:.3g} m (Problem 1)")
        if abs(robust - limit) > 1e-9:
            ax.axhline(robust, color="tab:orange", ls="--", lw=1.2, label=f"robust distance of the law = {robust:.3g} m")
        finite = d[np.isfinite(d)]
        top = max(float(finite.max()) if finite.size else robust, robust) * 1.1
        ax.set_ylim(0, top)
        ax.set_title(f"true distance {what}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("[m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def plot_commands(arrays: dict[str, NDArray], meta: dict, path: Path, speed_limit: Optional[float],
                  events: Sequence[dict] = ()) -> Path:
    """‖u_i‖ sent over time per robot (the law's ‖u_law,i‖ thin beneath), the speed limit, and the
    steps at which the command was cut to it (saturation) marked."""
    t = arrays["t"]
    u = np.linalg.norm(np.asarray(arrays["u_cmd"], float), axis=-1)
    law = np.linalg.norm(np.asarray(arrays["u_law"], float), axis=-1) if "u_law" in arrays else None
    sat = np.asarray(arrays["saturated"], bool) if "saturated" in arrays else np.zeros_like(u, bool)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    mark_events(ax, events, meta.get("outcome"))
    for i in range(u.shape[1]):
        c = COLORS[i % len(COLORS)]
        if law is not None:
            ax.plot(t, law[:, i], color=c, lw=0.5, alpha=0.4, label="‖u_law‖ (before the filter and the limit)"
                    if i == 0 else None)
        ax.plot(t, u[:, i], color=c, lw=1.1, label=f"robot {i}: ‖u‖ sent")
        if sat[:, i].any():
            ax.plot(t[sat[:, i]], u[sat[:, i], i], ls="none", marker=".", ms=3, color=c,
                    label="saturated (cut to the limit)" if not any(sat[:, :i].any(axis=0)) else None)
    if speed_limit is not None:
        ax.axhline(speed_limit, color="k", ls="--", lw=1, label=f"speed limit {speed_limit:g} m/s")
        ax.set_ylim(0, speed_limit * 1.6)
    ax.set_title(f"commands (saturated on {100 * float(sat.any(axis=1).mean()):.1f} % of the steps)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def plot_flight_status(arrays: dict[str, NDArray], meta: dict, path: Path, events: Sequence[dict] = ()) -> Path:
    """A flight's vehicles: altitude against z_h, telemetry age and setpoint latency, flight
    modes over time; violations, deadlocks and the failsafe marked."""
    t = arrays["t"]
    z_h = float((meta.get("flight_options") or {}).get("altitude", np.nan))
    names = {int(k): v for k, v in (meta.get("flight_mode_names") or {}).items()}
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.4), sharex=True)
    n = arrays["altitude"].shape[1]
    for i in range(n):
        c = COLORS[i % len(COLORS)]
        axes[0].plot(t, arrays["altitude"][:, i], color=c, lw=1, label=f"vehicle {i}")
        axes[1].plot(t, 1e3 * arrays["telemetry_age"][:, i], color=c, lw=0.8, label=f"telemetry age, vehicle {i}")
        if "latency" in arrays:
            axes[1].plot(t, 1e3 * arrays["latency"][:, i], color=c, lw=0.8, ls=":",
                         label=f"setpoint latency, vehicle {i}")
    _mode_timeline(axes[2], t, arrays["flight_mode"], names)
    if np.isfinite(z_h):
        axes[0].axhline(z_h, color="k", ls="--", lw=1, label=f"z_h = {z_h:g} m")
    axes[0].set_ylabel("altitude [m]")
    axes[0].set_title("altitude hold against z_h")
    axes[1].set_ylabel("[ms]")
    axes[1].set_title("telemetry age at the step (solid) and telemetry → setpoint latency (dotted)")
    axes[2].set_title("flight mode per vehicle")
    axes[2].set_xlabel("t [s] from the start of the formation")
    for ax in axes:
        mark_events(ax, events, meta.get("outcome"))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best", ncol=3)
    axes[1].legend(fontsize=7, loc="upper right", ncol=2)
    return save_figure(fig, path)


# MAVSDK's telemetry FlightMode values, for logs written before the names were stored in meta.json
MAVSDK_FLIGHT_MODES = {0: "UNKNOWN", 1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RETURN_TO_LAUNCH",
                       6: "LAND", 7: "OFFBOARD", 8: "FOLLOW_ME", 9: "MANUAL", 10: "ALTCTL", 11: "POSCTL",
                       12: "ACRO", 13: "STABILIZED", 14: "RATTITUDE"}


def _mode_timeline(ax, t: NDArray, modes: NDArray, names: dict[int, str]) -> None:
    """One row per vehicle, coloured by flight mode, with a legend of the modes seen."""
    names = names or MAVSDK_FLIGHT_MODES
    seen = sorted(set(np.unique(modes).astype(int).tolist()))
    colour = {m: COLORS[(k + 2) % len(COLORS)] for k, m in enumerate(seen)}
    end = t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.05)
    for i in range(modes.shape[1]):
        change = np.flatnonzero(np.diff(modes[:, i]) != 0) + 1
        starts = np.concatenate([[0], change])
        for a, b in zip(starts, np.concatenate([change, [len(t)]])):
            t1 = t[b] if b < len(t) else end
            ax.broken_barh([(t[a], t1 - t[a])], (i - 0.35, 0.7), color=colour[int(modes[a, i])])
    ax.set_yticks(range(modes.shape[1]), [f"vehicle {i}" for i in range(modes.shape[1])])
    for m in seen:
        ax.plot([], [], lw=6, color=colour[m], label=names.get(m, str(m)))
    ax.legend(fontsize=7, loc="upper right", ncol=len(seen))


def plot_flight_velocity(arrays: dict[str, NDArray], meta: dict, path: Path, events: Sequence[dict] = ()) -> Path:
    """Setpoint against measured (telemetry) velocity per vehicle and axis: the lag, the
    dead time and the wander of a real vehicle, seen in the log."""
    t, u = arrays["t"], arrays["u_cmd"]
    v = arrays.get("v_meas")
    n = u.shape[1]
    fig, axes = plt.subplots(n, 2, figsize=(12, 2.3 * n), sharex=True, squeeze=False)
    for i in range(n):
        for a, name in ((0, "east"), (1, "north")):
            ax = axes[i][a]
            ax.step(t, u[:, i, a], where="post", color="0.45", lw=1, label="setpoint")
            if v is not None:
                ax.plot(t, v[:, i, a], color=COLORS[i % len(COLORS)], lw=1, label="measured (telemetry)")
            mark_events(ax, events, meta.get("outcome"))
            ax.set_ylabel(f"vehicle {i}\n{name} [m/s]", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    axes[0][0].set_title("east velocity")
    axes[0][1].set_title("north velocity")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if v is None:
        fig.suptitle("(this log has no telemetry velocity: logged since formsafe 0.2)")
    return save_figure(fig, path)
