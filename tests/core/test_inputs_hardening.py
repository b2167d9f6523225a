"""Issue 21's inputs that once ended in a traceback, a hang or a wrong result, each through
the real command line: the bounded reader (FIFOs, devices, huge, deep, BOM-marked files),
the command line's own ranges, one JSON record writer, identify/report/predict on broken
recordings and logs, and recorded human paths (jittered rows, rows 1e-300 s apart)."""

from __future__ import annotations

import re

import json
import math
import os
import random
from pathlib import Path

import numpy as np
import pytest

from analysis.cli import main
from analysis.scenario import PRESET_DIR

EXIT_OK, EXIT_INPUT, EXIT_STOPPED = 0, 2, 3
PX4_RUN = Path(__file__).resolve().parents[3] / "shared" / "px4-sih" / "run1"


# A long command's progress on a non-terminal stderr: one line per stage (analysis.progress)
PROGRESS_LINE = re.compile(r"^.+: (started, .*|\d+/\d+ .*)\(\d+\.\d s\)$")


def _one_line_error(capsys, *words: str) -> str:
    err = "\n".join(line for line in capsys.readouterr().err.splitlines() if not PROGRESS_LINE.match(line))
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "error:" in err and all(w in err for w in words), err
    return err


def _strict_json(path: Path) -> dict:
    def refuse(name: str):
        raise AssertionError(f"{path}: {name} is not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def _walker(folder: Path, csv_text: str, name: str = "walk.csv") -> Path:
    """paper-sim-consistent with its waypoints replaced by a trajectory file."""
    text = (PRESET_DIR / "paper-sim-consistent.toml").read_text()
    start = next(line for line in text.splitlines() if line.startswith("start"))
    body = [line for line in text.splitlines() if not line.startswith(("waypoints", "  {")) and line.strip() != "]"]
    body.insert(body.index(start) + 1, f'trajectory = "{name}"')
    (folder / name).write_text(csv_text)
    (folder / "s.toml").write_text("\n".join(body) + "\n")
    return folder / "s.toml"


def _start() -> tuple[float, float]:
    text = (PRESET_DIR / "paper-sim-consistent.toml").read_text()
    return tuple(json.loads(next(line for line in text.splitlines() if line.startswith("start")).split("=", 1)[1]))


def _simulate(scenario: Path | str, out: Path, *extra: str) -> int:
    return main(["simulate", str(scenario), "--no-progress", "--no-plots", "--out", str(out), *extra])


# --- the bounded reader ---------------------------------------------------------------------
def test_a_utf8_byte_order_mark_is_read_and_utf16_is_named(tmp_path, capsys):
    scenario = tmp_path / "bom.toml"
    scenario.write_bytes(b"\xef\xbb\xbf" + (PRESET_DIR / "paper-sim.toml").read_bytes())
    assert _simulate(scenario, tmp_path / "o", "--set", "duration=1") == EXIT_OK
    capsys.readouterr()
    scenario.write_bytes((PRESET_DIR / "paper-sim.toml").read_text().encode("utf-16"))
    assert _simulate(scenario, tmp_path / "o2") == EXIT_INPUT
    _one_line_error(capsys, str(scenario), "UTF-16 text (byte-order mark FF FE): save it as UTF-8")


@pytest.mark.parametrize("depth", [3000, 100_000])
def test_deep_toml_is_refused_without_recursion_error(tmp_path, capsys, depth):
    scenario = tmp_path / "deep.toml"
    scenario.write_text((PRESET_DIR / "paper-sim.toml").read_text() + f"\n[qp]\nx = {'[' * depth}{']' * depth}\n")
    assert _simulate(scenario, tmp_path / "o") == EXIT_INPUT
    _one_line_error(capsys, str(scenario), "nested deeper than")
    assert _simulate("paper-sim", tmp_path / "o", "--set", f"qp.x={'[' * depth}{']' * depth}") == EXIT_INPUT
    _one_line_error(capsys, "qp.x", "nested deeper than")


def test_a_table_nested_past_the_depth_limit_is_refused_and_one_within_it_is_not(tmp_path, capsys):
    base = (PRESET_DIR / "paper-sim.toml").read_text()
    for levels, code in ((17, EXIT_INPUT), (15, None)):
        scenario = tmp_path / f"d{levels}.toml"
        scenario.write_text(base + "\n[qp]\nx = " + "[" * levels + "1" + "]" * levels + "\n")
        got = _simulate(scenario, tmp_path / f"o{levels}")
        err = capsys.readouterr().err
        if code is None:  # within the limit: read, then refused by [qp]'s own keys, not as nesting
            assert "nested deeper" not in err and "qp" in err, err
        else:
            assert got == code and "nested deeper than 16 levels" in err, err


@pytest.mark.parametrize("kind", ["fifo", "device", "proc-mem", "huge"])
def test_a_named_file_that_is_no_regular_small_file_is_refused_at_once(tmp_path, capsys, kind):
    target = {"device": "/dev/zero", "proc-mem": "/proc/self/mem"}.get(kind, str(tmp_path / "walk.csv"))
    scenario = _walker(tmp_path, "t,x,y\n0,0,0\n1,1,0\n", name="real.csv")
    scenario.write_text(scenario.read_text().replace('"real.csv"', json.dumps(target)))
    if kind == "fifo":
        os.mkfifo(target)  # no writer: a blocking read would wait for ever
    elif kind == "huge":
        with open(target, "wb") as fh:  # a sparse 1 GB file: refused on its size, not read
            fh.truncate(2**30)
    assert _simulate(scenario, tmp_path / "o") == EXIT_INPUT
    reason = {"fifo": "not a regular file", "device": "not a regular file", "proc-mem": "cannot be read",
              "huge": "1073741824 bytes, more than the 64 MiB"}[kind]
    _one_line_error(capsys, "human.trajectory", reason)


def test_a_trajectory_csv_the_csv_module_cannot_read_is_named(tmp_path, capsys):
    scenario = _walker(tmp_path, 't,x,y\n0,0,0\n"' + "1" * 200_000 + "\n")  # past csv's field limit
    assert _simulate(scenario, tmp_path / "o") == EXIT_INPUT
    _one_line_error(capsys, "walk.csv", "human.trajectory", "not a readable CSV (field larger than field limit")


# --- recorded human paths ---------------------------------------------------------------------
def _path_rows(times: list[float]) -> str:
    x, y = _start()
    return "t,x,y\n" + "".join(f"{t:.6f},{x + 0.3 * t:.6f},{y + 0.1 * math.sin(t):.6f}\n" for t in times)


def test_a_densely_recorded_jittered_path_runs_as_its_exact_grid_does(tmp_path, capsys):
    rng = random.Random(2)
    jittered = [0.0] + [k * 5e-5 + rng.uniform(-1e-5, 1e-5) for k in range(1, 100_000)]
    grid = [k * 5e-5 for k in range(100_000)]
    for name, times in (("grid", grid), ("jittered", jittered)):
        folder = tmp_path / name
        folder.mkdir()
        assert _simulate(_walker(folder, _path_rows(times)), folder / "o", "--set", "duration=4") == EXIT_OK, \
            capsys.readouterr().err
        assert _strict_json(folder / "o" / "metrics.json")["completed"] is True


def test_stiffness_is_still_stopped_where_the_barriers_ask_for_it(tmp_path, capsys):
    # κ so small that the barriers' own bound is below min_substep at the first substep
    assert _simulate("paper-sim", tmp_path / "o", "--set", "integration.kappa=1e-9",
                     "--set", "duration=1") == EXIT_STOPPED
    assert "below integration.min_substep" in capsys.readouterr().err


def test_rows_1e_300_s_apart_are_a_jump_named_with_its_speed(tmp_path, capsys):
    x, y = _start()
    scenario = _walker(tmp_path, f"t,x,y\n0,{x},{y}\n1e-300,{x + 1},{y}\n10,{x + 1},{y}\n")
    assert _simulate(scenario, tmp_path / "o") == EXIT_INPUT
    _one_line_error(capsys, "rows 1–2", "1e+300 m/s", "at most 100 m/s")
    # the bound is tight: 12.5 m in 0.125 s (100 m/s exactly) is a path, 12.501 m is refused
    scenario = _walker(tmp_path, f"t,x,y\n0,{x},{y}\n0.125,{x + 12.501},{y}\n10,{x + 12.501},{y}\n")
    assert _simulate(scenario, tmp_path / "o2") == EXIT_INPUT
    _one_line_error(capsys, "rows 1–2", "100 m/s between them")
    scenario = _walker(tmp_path, f"t,x,y\n0,{x},{y}\n0.125,{x + 12.5},{y}\n10,{x + 12.5},{y}\n")
    assert _simulate(scenario, tmp_path / "o3", "--set", "duration=1") in (EXIT_OK, EXIT_STOPPED, 6)


def test_trajectory_messages_show_numbers_not_numpy_reprs(tmp_path, capsys):
    scenario = _walker(tmp_path, "t,x,y\n0,0,0\n3,1,0\n3,2,0\n")
    assert _simulate(scenario, tmp_path / "o") == EXIT_INPUT
    err = _one_line_error(capsys, "row 3 = 3.0: times must increase strictly")
    assert "np.float64" not in err


# --- ranges that make a run finish -----------------------------------------------------------------
def test_accel_max_1e_300_is_refused_at_once_by_its_turn_round(tmp_path, capsys):
    assert _simulate("paper-sim-px4", tmp_path / "o", "--set", "vehicle.accel_max=1e-300") == EXIT_INPUT
    _one_line_error(capsys, "rho_track = inf", "turns round in about 1.96e+300 s, beyond 120 s")
    # without the lag margins nothing needs the turn-round: the vehicles barely move, the run finishes
    assert _simulate("paper-sim-px4", tmp_path / "o2", "--set", "vehicle.accel_max=1e-300",
                     "--set", "barrier.lag_margins=false", "--set", "duration=1") in (EXIT_OK, EXIT_STOPPED)


def test_min_substep_is_bounded_below_by_dt(tmp_path, capsys):
    assert _simulate("paper-sim", tmp_path / "o", "--set", "integration.min_substep=1e-12") == EXIT_INPUT
    _one_line_error(capsys, "integration.min_substep", "≥ dt/1e+07")


@pytest.mark.parametrize("argv", [
    ["compare", "paper-sim", "--seeds", "1000000000"],
    ["compare", "paper-sim", "--seeds", "0"],
    ["predict", "FLIGHT", "--seeds", "1000000000"],
])
def test_seed_counts_are_bounded(tmp_path, capsys, argv):
    argv = [str(tmp_path) if a == "FLIGHT" else a for a in argv]
    assert main([*argv, "--out", str(tmp_path / "o")]) == EXIT_INPUT
    _one_line_error(capsys, "--seeds", "between 1 and 1000")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("extra, words", [
    (["--trials", "1000000000"], ["trials = 1000000000", "from 1 to 1000000"]),
    (["--workers", "100000"], ["--workers 100000", "from 0 (in this process) to 256"]),
    (["--batch-size", "0"], ["--batch-size 0", "from 1 to 100000"]),
    (["--seed", str(2**63)], ["seed = 9223372036854775808"]),
])
def test_campaign_options_have_ranges_that_finish(tmp_path, capsys, extra, words):
    out = tmp_path / "c"
    argv = ["campaign", "paper-sim", "--trials", "2", "--workers", "0", "--no-progress", "--out", str(out)]
    assert main([*argv, *extra]) == EXIT_INPUT
    _one_line_error(capsys, *words)
    assert not out.exists()


@pytest.mark.parametrize("points, refused", [(10, False), (11, True)])
def test_a_campaign_of_more_than_a_million_trials_is_refused_and_one_of_a_million_is_not(
        tmp_path, capsys, points, refused):
    # 10⁵ trials × 1 law × `points` sweep points; nominal on paper-sim-px4 is then refused by its
    # stack (before any trial), which shows that the count let exactly 10⁶ through
    values = ",".join(f"0.{k:02d}" for k in range(1, points + 1))
    assert main(["campaign", "paper-sim-px4", "--trials", "100000", "--laws", "nominal", "--sweep",
                 f"noise.delta_p={values}", "--workers", "0", "--no-progress", "--out", str(tmp_path / "c")]) == 2
    err = _one_line_error(capsys)
    assert ("at most 1000000 in one campaign" in err) == refused and ("wander_compensation" in err) != refused, err


def test_a_campaign_whose_law_cannot_run_is_refused_before_any_trial(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", "paper-sim-px4", "--laws", "nominal", "--trials", "1000", "--workers", "0",
                 "--no-progress", "--out", str(out)]) == EXIT_INPUT
    _one_line_error(capsys, "--laws nominal", "wander_compensation", "--own-estimator kalman")
    assert not out.exists()


# --- logs: all-NaN and truncated chunks, JSON records ------------------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "r"
    assert _simulate("paper-sim", out, "--set", "duration=2") == EXIT_OK
    return out


def _rewrite_chunks(src: Path, dst: Path, change) -> Path:
    import shutil

    shutil.copytree(src / "log", dst / "log")
    for c in (dst / "log" / "steps").glob("chunk-*.npz"):
        with np.load(c) as z:
            arrays = change({k: z[k] for k in z.files})
        np.savez(c, **arrays)
    return dst


def test_a_log_of_nan_reports_with_null_metrics_and_their_reasons(run_dir, tmp_path, capsys):
    nan = _rewrite_chunks(run_dir, tmp_path / "nan", lambda a: {
        k: np.full(v.shape, np.nan) if v.dtype.kind == "f" and k != "t" else v for k, v in a.items()})
    assert main(["report", str(nan)]) == EXIT_OK, capsys.readouterr().err
    metrics = _strict_json(nan / "metrics.json")
    assert metrics["min_human_distance"] is None
    assert metrics["null_reasons"]["min_human_distance"] == "not finite (nan)"
    assert main(["predict", str(nan), "--seeds", "1", "--out", str(tmp_path / "p")]) == EXIT_INPUT
    _one_line_error(capsys, "robots.initial")


def test_a_truncated_array_or_nan_times_are_named(run_dir, tmp_path, capsys):
    short = _rewrite_chunks(run_dir, tmp_path / "short", lambda a: {**a, "u_cmd": a["u_cmd"][:3]})
    for argv in (["report", str(short)], ["predict", str(short), "--out", str(tmp_path / "p")],
                 ["identify", str(short), "--out", str(tmp_path / "i")]):
        assert main(argv) == EXIT_INPUT
        _one_line_error(capsys, "chunk-00000.npz", "'u_cmd' holds 3 steps")
    bad_t = _rewrite_chunks(run_dir, tmp_path / "t", lambda a: {**a, "t": np.full(a["t"].shape, np.nan)})
    assert main(["report", str(bad_t)]) == EXIT_INPUT
    _one_line_error(capsys, "t[0] = nan", "finite and never decrease")


def test_every_json_record_refuses_non_finite_numbers(tmp_path):
    from analysis.log import read_events, write_json_atomic

    write_json_atomic(tmp_path / "m.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64("-inf"),
                                            "d": 2.5})
    doc = _strict_json(tmp_path / "m.json")
    assert doc == {"a": None, "b": [1.0, None], "c": None, "d": 2.5,
                   "null_reasons": {"a": "not finite (nan)", "b[1]": "not finite (inf)", "c": "not finite (-inf)"}}
    from analysis.log import LogWriter

    log = LogWriter(tmp_path / "log", {"scenario_data": {}, "law": "robust"})
    log.event({"event": "violation", "worst": float("nan")})
    line = (tmp_path / "log" / "events.jsonl").read_text()
    assert "NaN" not in line and read_events(tmp_path / "log")[0]["worst"] is None


# --- identify on broken recordings -----------------------------------------------------------------
def _segment_copy(tmp_path: Path, line5: str | None = None) -> Path:
    import shutil

    folder = tmp_path / "run1"
    shutil.copytree(PX4_RUN, folder)
    os.chmod(folder, 0o755)
    for p in folder.iterdir():
        os.chmod(p, 0o644)
    if line5 is not None:
        lines = (folder / "01_hold.csv").read_text().splitlines()
        lines[4] = line5
        (folder / "01_hold.csv").write_text("\n".join(lines) + "\n")
    return folder


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e308"])
def test_identify_refuses_non_finite_and_absurd_values_naming_the_line(tmp_path, capsys, value):
    folder = _segment_copy(tmp_path, f"tel,0.05,,,,{value},1,1,1,1,1")
    assert main(["identify", str(folder), "--out", str(tmp_path / "o")]) == EXIT_INPUT
    _one_line_error(capsys, "01_hold.csv: line 5: n = " + value, "must be finite")


@pytest.mark.parametrize("kind", ["fifo", "huge", "truth", "long-field", "sidecar"])
def test_identify_refuses_unreadable_recordings(tmp_path, capsys, kind):
    folder = _segment_copy(tmp_path)
    arg, words = str(folder), []
    if kind == "fifo":
        arg = str(tmp_path / "seg.csv")
        os.mkfifo(arg)
        words = ["not a regular file"]
    elif kind == "huge":
        with open(folder / "01_hold.csv", "r+b") as fh:
            fh.truncate(2**30)
        words = ["01_hold.csv", "bytes, more than the 64 MiB"]
    elif kind == "truth":
        (folder / "01_hold_truth.csv").write_bytes(b"t,n,e\n0,1,\xff\n")
        words = ["01_hold_truth.csv", "not UTF-8 text (byte 10)"]
    elif kind == "long-field":
        (folder / "01_hold.csv").write_text("kind,t,vn_cmd,ve_cmd,vd_cmd,n,e,d,vn,ve,vd\n\"" + "x" * 200_000 + "\n")
        words = ["01_hold.csv", "not a readable CSV"]
    elif kind == "sidecar":
        (folder / "01_hold.json").write_text('{"time_base": {"t0_monotonic_s": 1e308}}')
        words = ["01_hold.json", "not a segment's sidecar"]
    assert main(["identify", arg, "--out", str(tmp_path / "o")]) == EXIT_INPUT
    _one_line_error(capsys, *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("kind", ["deep", "huge"])
def test_a_deep_or_huge_meta_json_is_named(run_dir, tmp_path, capsys, kind):
    import shutil

    shutil.copytree(run_dir / "log", tmp_path / "r" / "log")
    meta = tmp_path / "r" / "log" / "meta.json"
    if kind == "deep":
        meta.write_text("[" * 100_000 + "]" * 100_000)
    else:
        with open(meta, "r+b") as fh:  # 1 GB, sparse: refused on its size, not parsed
            fh.truncate(2**30)
    assert main(["report", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == EXIT_INPUT
    _one_line_error(capsys, str(meta), "not valid JSON", "RecursionError" if kind == "deep" else "1073741824 bytes")
