"""`formsafe identify`: recordings in, the vehicle model (a ``[vehicle]`` table) out.

Inputs (each FILE argument):

* a px4-sih segment CSV (``kind,t,vn_cmd,ve_cmd,vd_cmd,n,e,d,vn,ve,vd``; its JSON
  sidecar, when present, gives the segment's start on the host clock and its
  quality flags; a ``*_truth.csv`` beside it gives the true position);
* a run folder of such segments: they were flown back to back in one continuous
  setpoint stream, so they are stitched on the host clock into one recording (the
  slow mode's state carries from one segment to the next), split where a segment is
  flagged (e.g. ground contact) or missing;
* a formsafe flight folder (``log/meta.json`` + chunks): one recording per vehicle,
  formation phase only (``u_cmd`` sent, telemetry position ``x_true``, and telemetry
  velocity ``v_meas`` when the log has it).

Outputs in OUT: ``vehicle.toml`` (a ``[vehicle]`` table that can be appended to a
scenario file as it is), ``identify.json`` (every fit, per-segment RMS, the wander, the
own-position filter's NEES where a true position is known, and under ``check`` one entry
per ``--check`` file and axis: ``{"file", "axis": "n"|"e", "rms"}`` in m/s) and one plot
per recording of command, measured and model velocity.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from estimation.identify import (AXES, Identification, IdentificationError, Recording, Segment, check_rms,
                                 filter_along, identify, residuals)
from estimation.vehicle import VehicleModel

from .inputfile import CSV_BYTES, TOML_BYTES, UnreadableInput, csv_rows, read_text
from .log import read_log, write_json_atomic, write_text_atomic

FLIGHT_MAX_SPEED = 2.0  # [m/s] formsafe fly's default horizontal setpoint limit (flight.runtime.FlightOptions)
CSV_COLUMNS = ["kind", "t", "vn_cmd", "ve_cmd", "vd_cmd", "n", "e", "d", "vn", "ve", "vd"]


class InputFileError(ValueError):
    """A recording file that cannot be read (names the file and why)."""


# --- px4-sih CSV segments -----------------------------------------------------------------------------
# What a recorded value may be (a NaN, inf or 1e308 would reach the fits' least squares and SVD).
BOUNDS = {"t": 1e7, "v": 1e3, "p": 1e7}  # |t| [s], |velocity| [m/s], |position| [m]


def _read(path: Path, limit: int) -> str:
    """A recording file through the bounded reader (FIFOs, devices, huge and non-UTF-8 files refused)."""
    try:
        return read_text(path, limit)
    except UnreadableInput as exc:
        raise InputFileError(str(exc)) from None


def _rows(path: Path, text: str) -> list[list[str]]:
    try:
        return csv_rows(text, path)
    except UnreadableInput as exc:
        raise InputFileError(str(exc)) from None


def _value(path: Path, lineno: int, name: str, text: str, bound: float) -> float:
    """One recorded number: finite and within its bound (else a named one-line error)."""
    try:
        v = float(text)
    except ValueError:
        raise InputFileError(f"{path}: line {lineno}: {name} = {text[:40]!r} is not a number") from None
    if not (math.isfinite(v) and abs(v) <= bound):
        raise InputFileError(f"{path}: line {lineno}: {name} = {text[:40]}: must be finite, |{name}| ≤ {bound:g}")
    return v


def _read_segment_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_cmd, u (M,2) [east, north], t_tel, pos (T,2), vel (T,2)) of one segment file."""
    rows = _rows(path, _read(path, CSV_BYTES))
    if not rows or [c.strip() for c in rows[0]] != CSV_COLUMNS:
        raise InputFileError(f"{path}: expected the header {','.join(CSV_COLUMNS)}")
    cmd, tel = [], []
    kinds = {"cmd": ((1, "t"), (3, "v"), (2, "v")), "tel": ((1, "t"), (6, "p"), (5, "p"), (9, "v"), (8, "v"))}
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) != len(CSV_COLUMNS):
            raise InputFileError(f"{path}: line {lineno}: expected {len(CSV_COLUMNS)} columns")
        if row[0] not in kinds:
            raise InputFileError(f"{path}: line {lineno}: kind {row[0][:40]!r} is neither cmd nor tel")
        vals = [_value(path, lineno, CSV_COLUMNS[c], row[c], BOUNDS[b]) for c, b in kinds[row[0]]]
        (cmd if row[0] == "cmd" else tel).append(vals)
    c = np.asarray(cmd, float).reshape(-1, 3)
    t = np.asarray(tel, float).reshape(-1, 5)
    return c[:, 0], c[:, 1:], t[:, 0], t[:, 1:3], t[:, 3:5]


def _sidecar(path: Path) -> dict:
    side = path.with_suffix(".json")
    if not side.is_file():
        return {}
    text = _read(side, TOML_BYTES)
    try:
        meta = json.loads(text)
    except (ValueError, RecursionError):  # RecursionError: nested deeper than json reads
        raise InputFileError(f"{side}: not valid JSON") from None
    base = meta.get("time_base") or {} if isinstance(meta, dict) else None
    offset = base.get("t0_monotonic_s", 0.0) if isinstance(base, dict) else None
    if not (isinstance(offset, (int, float)) and not isinstance(offset, bool) and math.isfinite(offset)
            and abs(offset) <= BOUNDS["t"] and isinstance(meta.get("quality_flags") or [], list)):
        raise InputFileError(f"{side}: not a segment's sidecar (time_base.t0_monotonic_s a number, |t| ≤ 1e7 s; "
                             "quality_flags a list)")
    return meta


def _truth(path: Path) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """(t, [east, north]) of a ``*_truth.csv`` beside a segment (t,n,e,... rows under a header)."""
    tp = path.with_name(path.stem + "_truth.csv")
    if not tp.is_file():
        return None
    out = []
    for lineno, row in enumerate(_rows(tp, _read(tp, CSV_BYTES))[1:], start=2):
        if len(row) < 3:
            raise InputFileError(f"{tp}: line {lineno}: expected t,n,e,... (at least 3 columns)")
        out.append([_value(tp, lineno, name, row[c], BOUNDS[b]) for c, name, b in ((0, "t", "t"), (1, "n", "p"),
                                                                                  (2, "e", "p"))])
    arr = np.asarray(out, float).reshape(-1, 3)
    return arr[:, 0], arr[:, [2, 1]]  # (t, [east, north])


class _Part:
    """One segment file on the host clock."""

    def __init__(self, path: Path):
        self.path = path
        self.meta = _sidecar(path)
        self.t_cmd, self.u, self.t_tel, self.pos, self.vel = _read_segment_csv(path)
        self.offset = float(self.meta.get("time_base", {}).get("t0_monotonic_s", 0.0))
        self.flags = [str(f) for f in self.meta.get("quality_flags") or []]
        self.name = str(self.meta.get("segment", path.stem))
        self.truth = _truth(path)
        end = max([*self.t_cmd[-1:], *self.t_tel[-1:], 0.0])
        self.t1 = self.offset + end


def _stitch(parts: list[_Part], name: str) -> Recording:
    """Consecutive segments as one recording on the first segment's clock."""
    base = parts[0].offset
    segs = [Segment(p.name, p.offset - base, p.t1 - base) for p in parts]
    tc = np.concatenate([p.t_cmd + p.offset - base for p in parts])
    tt = np.concatenate([p.t_tel + p.offset - base for p in parts])
    truth = [p.truth for p in parts]
    t_truth = truth_pos = None
    if all(tr is not None for tr in truth):
        t_truth = np.concatenate([tr[0] + p.offset - base for tr, p in zip(truth, parts)])
        truth_pos = np.concatenate([tr[1] for tr in truth])
    return Recording(name, tc, np.concatenate([p.u for p in parts]), tt, np.concatenate([p.pos for p in parts]),
                     np.concatenate([p.vel for p in parts]), segs, t_truth, truth_pos)


def load_segments(paths: Sequence[Path], label: str) -> tuple[list[Recording], list[str]]:
    """Segment files → recordings: consecutive unflagged segments (gaps < 0.5 s) are one
    recording; a flagged segment is left out and ends the recording before it."""
    parts = sorted((_Part(p) for p in paths), key=lambda p: p.offset)
    notes, recs, run = [], [], []
    for p in parts:
        if p.flags:
            notes.append(f"{p.path.name}: left out ({'; '.join(p.flags)})")
        contiguous = run and abs(p.offset - run[-1].t1) < 0.5
        if run and (p.flags or not contiguous):
            recs.append(_stitch(run, f"{label}[{run[0].name}..{run[-1].name}]"))
            run = []
        if not p.flags:
            run.append(p)
    if run:
        recs.append(_stitch(run, f"{label}[{run[0].name}..{run[-1].name}]"))
    return recs, notes


# --- formsafe flight logs -------------------------------------------------------------------------------
def load_flight_log(folder: Path) -> list[Recording]:
    """One recording per vehicle from a formsafe flight log (formation phase)."""
    log = folder / "log" if (folder / "log" / "meta.json").is_file() else folder
    try:
        meta, a = read_log(log)
    except (ValueError, OSError) as exc:
        raise InputFileError(f"{folder}: not a readable formsafe log ({exc})") from None
    if not a or "u_cmd" not in a or "x_true" not in a:
        raise InputFileError(f"{folder}: the log holds no commands (u_cmd) or no telemetry (x_true)")
    for name, bound in (("u_cmd", BOUNDS["v"]), ("v_meas", BOUNDS["v"]), ("x_true", BOUNDS["p"]),
                        ("telemetry_age", BOUNDS["t"])):
        _check_log_values(folder, name, a.get(name), bound)
    keep = a["phase"] == 0 if "phase" in a else np.ones(len(a["t"]), bool)
    t = a["t"][keep]
    age = a["telemetry_age"][keep] if "telemetry_age" in a else np.zeros((len(t), a["x_true"].shape[1]))
    sent = a["setpoint_sent"][keep] if "setpoint_sent" in a else np.ones_like(age, bool)
    recs = []
    for i in range(a["x_true"].shape[1]):
        ok = sent[:, i] & np.isfinite(a["u_cmd"][keep][:, i]).all(axis=1)
        t_tel = t - np.nan_to_num(age[:, i])
        order = np.argsort(t_tel)
        vel = a["v_meas"][keep][:, i] if "v_meas" in a else np.full((len(t), 2), np.nan)
        recs.append(Recording(f"{folder.name}:vehicle {i}", t[ok], a["u_cmd"][keep][ok, i], t_tel[order],
                              a["x_true"][keep][order, i], vel[order], []))
    return recs


def _check_log_values(folder: Path, name: str, values: Optional[np.ndarray], bound: float) -> None:
    """A logged array is a lost sample (NaN) or a number within its bound (inf, 1e308: corrupt)."""
    if values is None:
        return
    bad = np.isinf(values) | (np.abs(np.nan_to_num(values)) > bound)
    if bad.any():
        k = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputFileError(f"{folder}: log array {name}{list(k)} = {float(values[k])!r}: must be finite (NaN for "
                             f"a lost sample), |{name}| ≤ {bound:g}")


def load_inputs(paths: Sequence[str | Path]) -> tuple[list[Recording], list[str]]:
    """Every FILE argument → recordings (see the module docstring) and notes."""
    recs, notes = [], []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise InputFileError(f"{p}: no such file or folder")
        if p.is_dir() and ((p / "meta.json").is_file() or (p / "log" / "meta.json").is_file()):
            recs += load_flight_log(p)
        elif p.is_dir():
            segs = sorted(q for q in p.glob("*.csv") if not q.stem.endswith("_truth") and q.name != "clock.csv")
            if not segs:
                raise InputFileError(f"{p}: no segment CSV files and no formsafe log here")
            r, n = load_segments(segs, p.name)
            recs += r
            notes += n
        elif p.suffix == ".csv":
            r, n = load_segments([p], p.stem)
            recs += r
            notes += n
        else:
            raise InputFileError(f"{p}: expected a segment .csv, a run folder or a formsafe flight folder")
    return recs, notes


# --- outputs -------------------------------------------------------------------------------------------------
def unidentified_keys(ident: Identification) -> tuple[str, ...]:
    """Keys of the model the recordings could not identify: without a true position (a flight
    folder, a segment without *_truth.csv) the reported position's own error is unknown, and a
    table saying 0.0 would claim it was measured."""
    if all(p is None for p in ident.position_error):
        return ("position_error_std", "position_error_tau")
    return ()


def vehicle_toml(model: VehicleModel, header: Sequence[str] = (), omit: Sequence[str] = ()) -> str:
    """The ``[vehicle]`` table as TOML text (appendable to a scenario file as it is)."""
    def fmt(v: Any) -> str:
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return repr(float(v))

    lines = [f"# {h}" for h in header] + ["[vehicle]"]
    lines += [f"{k} = {fmt(v)}" for k, v in model.to_table().items() if k not in omit]
    return "\n".join(lines) + "\n"


def _fit_dict(f) -> dict:
    return {"axis": f.axis, "K": f.K, "delay": f.theta, "tau_fast": f.tau_f, "tau_slow": f.tau_s, "alpha": f.alpha,
            "rms": f.rms, "fit_pct": f.fit_pct, "n_samples": f.n_samples, "target": f.target,
            "segments_rms": f.segments}


def summary(ident: Identification, checks: list[dict], filters: list) -> dict:
    """identify.json's content."""
    return {"model": {k: v for k, v in ident.model.to_table().items() if k not in unidentified_keys(ident)},
            "fits": [_fit_dict(f) for f in ident.axes],
            "first_order_fits": [_fit_dict(f) for f in ident.first_order],
            "wander": [{"axis": w.axis, "sigma_w": w.sigma_w, "tau_w": w.tau_w, "sigma_p": w.sigma_p,
                        "lags": w.lags, "D": w.D, "D_model": w.D_model} for w in ident.wander],
            "position_error": [None if p is None else {"axis": p.axis, "sigma_b": p.sigma_b, "tau_b": p.tau_b,
                                                       "mean": p.mean, "n_samples": p.n_samples}
                               for p in ident.position_error],
            "filter_nees": [vars(f) for f in filters if f is not None],
            "check": checks, "notes": ident.notes}


def plot_recording(rec: Recording, model: VehicleModel, folder: Path) -> list[Path]:
    """Per segment (or the whole recording): command, measured and model velocity per axis."""
    from .plots import plt, save_figure

    p = model.axes()
    parts = [residuals(rec, a, (p.K[a], p.theta[a], p.tau_f[a], p.tau_s[a], p.alpha[a])) for a in range(2)]
    segs = rec.segments or [Segment("all", -math.inf, math.inf)]
    out = []
    for seg in segs:
        fig, axes = plt.subplots(1, 2, figsize=(12, 3.2), squeeze=False)
        for a, ax in enumerate(axes[0]):
            t, model_v, meas, target = parts[a]
            sel = (t >= seg.t0) & (t < seg.t1)
            cs = (rec.t_cmd >= seg.t0) & (rec.t_cmd < seg.t1)
            if not sel.any():
                continue
            t0 = t[sel][0]
            ax.step(rec.t_cmd[cs] - t0, rec.u_cmd[cs, a], where="post", color="0.6", lw=1, label="command")
            ax.plot(t[sel] - t0, meas[sel], color="tab:blue", lw=0.8, label=f"measured ({target})")
            ax.plot(t[sel] - t0, model_v[sel], color="tab:red", lw=1.0, ls="--", label="model")
            rms = float(np.sqrt(np.mean((model_v[sel] - meas[sel]) ** 2)))
            ax.set_title(f"{seg.name}, axis {AXES[a]} ({'east' if a == 0 else 'north'}): RMS {rms:.3f} m/s",
                         fontsize=9)
            ax.set_xlabel("t [s] from the segment start")
            ax.set_ylabel("velocity [m/s]")
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=7, loc="best")
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in f"{rec.name}-{seg.name}")
        out.append(save_figure(fig, folder / f"{safe}.png"))
    return out


def run(paths: Sequence[str | Path], out: Path, check_paths: Sequence[str | Path] = (),
        echo=print, ready: Callable[[], Any] = lambda: None, progress: Any = False) -> dict:
    """The whole of `formsafe identify`; returns identify.json's content.  `ready` is called
    once the inputs are read and fitted, before anything is written (the CLI claims OUT).
    progress (`analysis.progress`): a bar or a line per stage (read, fit, checks, plots)."""
    from .progress import progress_bar, stage as _stage

    bar = progress_bar(progress, 4, "identify", "stage")
    recs, notes = load_inputs(paths)
    checks_in = [(str(c), load_inputs([c])[0]) for c in check_paths]
    _stage(bar, f"{len(recs) + len(checks_in)} recording(s) read")
    source = "formsafe identify " + " ".join(str(p) for p in paths)
    ident = identify(recs, source)
    _stage(bar, "model fitted")
    # Not identified: the bound on the setpoints this vehicle is flown with (the tracking margin
    # and the escape band are computed at it); formsafe fly's default, as in the recordings.
    ident.model = replace(ident.model, max_speed=FLIGHT_MAX_SPEED)
    ident.notes[:0] = notes
    checks = [{"file": name, "recording": r.name, "axis": axis, "rms": rms}
              for name, rs in checks_in for r in rs for axis, rms in check_rms(ident.model, r).items()]
    filters = [filter_along(r, ident.model) for r in recs + [r for _, rs in checks_in for r in rs]]
    result = summary(ident, checks, filters)
    ready()
    _stage(bar, "checked and filtered")
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "vehicle.toml", vehicle_toml(ident.model, [
        "The vehicle model identified by formsafe identify (see identify.json): append this table to a",
        "scenario file, e.g.  cat scenarios/paper-sim-consistent.toml vehicle.toml > px4.toml",
        "With it, estimation.own = \"kalman\" runs the Kalman filter of this model (estimation.kalman).",
        f"max_speed is not identified: it is formsafe fly's default setpoint limit ({FLIGHT_MAX_SPEED:g} m/s)."]
        + (["position_error_std/tau are left out: no true position in the recordings to measure them against."]
           if unidentified_keys(ident) else []), omit=unidentified_keys(ident)))
    write_json_atomic(out / "identify.json", result)
    plots = []
    for r in recs + [r for _, rs in checks_in for r in rs]:
        plots += plot_recording(r, ident.model, out / "plots")
    result["plots"] = [str(p.relative_to(out)) for p in plots]
    write_json_atomic(out / "identify.json", result)
    _stage(bar, f"{len(plots)} plots drawn")
    if bar is not None:
        bar.close()
    _print(ident, checks, filters, echo)
    return result



def _print(ident: Identification, checks: list[dict], filters: list, echo) -> None:
    for f, fo in zip(ident.axes, ident.first_order):
        echo(f"axis {f.axis}: K = {f.K:.4g}, delay = {f.theta:.4g} s, tau_fast = {f.tau_f:.4g} s, "
             f"tau_slow = {f.tau_s:.4g} s, alpha = {f.alpha:.4g}: {f.target} RMS {f.rms:.4f} m/s "
             f"(fit {f.fit_pct:.1f} %, {f.n_samples} samples); first order: RMS {fo.rms:.4f} m/s")
    for w in ident.wander:
        echo(f"axis {w.axis}: wander sigma_w = {w.sigma_w:.4g} m/s, tau_w = {w.tau_w:.4g} s")
    for p in ident.position_error:
        if p is not None:
            echo(f"axis {p.axis}: reported position error sigma_b = {p.sigma_b:.4g} m, tau_b = {p.tau_b:.4g} s")
    for c in checks:
        echo(f"check {c['recording']} axis {c['axis']}: RMS {c['rms']:.4f} m/s")
    for f in filters:
        if f is not None:
            echo(f"filter on {f.name}: NEES mean {f.nees_mean:.3f} (2 if consistent), "
                 f"{100 * f.within_9973:.2f} % within the 99.73 % bound, max error {f.max_error:.3f} m")
    flat = [n for n in ident.notes if "too little excitation" in n]
    for n in ident.notes:
        if n not in flat:
            echo(f"note: {n}")
    if flat:
        echo(f"note: {len(flat)} segment(s) carry no command on one axis (listed in identify.json notes)")
