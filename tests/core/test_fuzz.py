"""Fuzzing the presets: whatever is done to a scenario file (a key deleted or unknown, a
value of the wrong type, NaN, inf, 0, negative, huge, robot counts that disagree, bytes
that are not UTF-8, a malformed trajectory), `formsafe simulate` ends with a documented
exit code (0 done, 2 bad input, 3 stopped early, 6 unsafe) and never a traceback.  The
same for `identify` (a broken px4-sih segment, sidecar or truth file), `report` and
`predict` (a broken log chunk or meta.json), `px4-homes` and `sim-vehicles` (bad
arguments and model files): exit 0 or 2, every case bounded."""

from __future__ import annotations

import json
import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from analysis.cli import main
from analysis.scenario import PRESET_DIR

PRESETS = ["paper-sim", "paper-sim-consistent", "paper-experiment", "paper-sim-px4"]
VALUES = ["nan", "inf", "-inf", "0", "0.0", "-1", "-1e9", "1e308", "1e-308", '"text"', "true", "[1, 2, 3]",
          "[[0.0, 0.0]]", "{ a = 1 }", "[]", '""', "3"]
KEY_LINE = re.compile(r"^(\s*)([A-Za-z_][A-Za-z0-9_]*)(\s*=\s*)(.*)$")


def _assignments(text: str) -> list[int]:
    return [k for k, line in enumerate(text.splitlines()) if KEY_LINE.match(line)]


@st.composite
def mutated(draw):
    name = draw(st.sampled_from(PRESETS))
    text = (PRESET_DIR / f"{name}.toml").read_text()
    lines = text.splitlines()
    where = _assignments(text)
    op = draw(st.sampled_from(["value", "delete", "unknown", "robots", "bytes", "trajectory", "table"]))
    csv = None
    if op == "value":
        k = draw(st.sampled_from(where))
        m = KEY_LINE.match(lines[k])
        lines[k] = f"{m.group(1)}{m.group(2)}{m.group(3)}{draw(st.sampled_from(VALUES))}"
    elif op == "delete":
        del lines[draw(st.sampled_from(where))]
    elif op == "unknown":
        k = draw(st.sampled_from(where))
        lines.insert(k + 1, f"{draw(st.sampled_from(['bogus', 'gain2', 'R00']))} = 1")
    elif op == "robots":  # one offset fewer or one robot more than the other list
        k = next(i for i, line in enumerate(lines) if line.startswith("offsets"))
        lines[k] = re.sub(r",\s*\[[^\[\]]*\]\]\s*$", "]", lines[k])
    elif op == "table":
        lines.append(draw(st.sampled_from(["[qp]\nmode = 'sideways'", "[flight]\nrate = -3", "[monitor]\nx = 1",
                                           "[vehicle]\nmodel = 'lag'\ngain = 1.0", "[estimation.kalman]\nQ = 'q'"])))
    elif op == "trajectory":
        csv = draw(st.sampled_from(["t,x,y\n0,0,0\n", "t,x,y\n0,0,0\n0,1,1\n", "t,x,y\n0,0,0\n1,nan,0\n",
                                    "0,0\n1,1,1\n", "t,x,y\n0,0,0\n1,1e12,0\n", "\xff\xfe"]))
        lines = [line for line in lines if not line.startswith("waypoints") and not line.startswith("  {")
                 and line.strip() != "]"]
        k = next(i for i, line in enumerate(lines) if line.startswith("start"))
        lines[k] = "start = [0.0, 0.0]"
        lines.insert(k + 1, 'trajectory = "walk.csv"')
    body = "\n".join(lines).encode("utf-8")
    if op == "bytes":
        at = draw(st.integers(0, len(body) - 1))
        body = body[:at] + b"\xff\xfe" + body[at:]
    return body, csv


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutated())
def test_simulate_never_ends_in_a_traceback(tmp_path_factory, capsys, case):
    body, csv = case
    folder = tmp_path_factory.mktemp("fuzz")
    scen = folder / "s.toml"
    scen.write_bytes(body)
    if csv is not None:
        (folder / "walk.csv").write_bytes(csv.encode("latin-1"))
    code = main(["simulate", str(scen), "--set", "duration=1.0", "--out", str(folder / "out"), "--no-plots"])
    err = capsys.readouterr().err
    assert code in (0, 2, 3, 6), err
    assert "Traceback" not in err
    if code == 2:
        assert "error:" in err and len(err.strip().splitlines()) == 1, err  # one line naming what is wrong


# --- the other commands: identify, report, predict, px4-homes, sim-vehicles ------------------------
# Each case is bounded: a hang raises `Hung` (not an Exception, so main cannot turn it into an
# exit code) after GENEROUS seconds, which only a hang reaches, however busy the machine.
import contextlib  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

GENEROUS = 120  # [s]
SEGMENT = Path(__file__).resolve().parents[3] / "shared" / "px4-sih" / "run1" / "02_step_n_0.5.csv"
CELLS = ["nan", "inf", "-inf", "1e308", "-1e308", "", "text", "1" * 200, "0x10", "1e-320", "--1"]


class Brief(tuple):
    """A case's files, shown as what was done to them (hypothesis prints failing cases)."""

    def __new__(cls, what: str, *parts):
        obj = super().__new__(cls, parts)
        obj.what = what
        return obj

    def __repr__(self) -> str:
        return f"<{self.what}>"


class Hung(BaseException):
    """A fuzz case that did not end."""


@contextlib.contextmanager
def bounded():
    def hung(*_):
        raise Hung(f"a case ran past {GENEROUS} s")
    old = signal.signal(signal.SIGALRM, hung)
    outer = signal.alarm(GENEROUS)  # pytest-timeout's own alarm, if any: given back below
    try:
        yield
    finally:
        left = signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        if outer:
            signal.alarm(max(1, outer - (GENEROUS - left)))


# A long command's progress on a non-terminal stderr: one line per stage (analysis.progress)
PROGRESS_LINE = re.compile(r"^.+: (started, .*|\d+/\d+ .*)\(\d+\.\d s\)$")


def _run(argv: list[str]) -> int:
    """main's exit code, argparse's own refusals (SystemExit 2) included, within GENEROUS s."""
    with bounded():
        try:
            return main(argv)
        except SystemExit as exc:
            return int(exc.code)


def _ends_cleanly(capsys, code: int, allowed: tuple[int, ...]) -> str:
    captured = capsys.readouterr()
    assert code in allowed, captured.err
    assert "Traceback" not in captured.err and "internal error" not in captured.err, captured.err
    lines = [line for line in captured.err.strip().splitlines()
             if not line.startswith(("usage:", " ")) and not PROGRESS_LINE.match(line)]
    if code == 2:  # one line naming what is wrong (argparse's follows its usage lines)
        assert len(lines) == 1 and "error:" in lines[0], captured.err
    return captured.out


@st.composite
def broken_segment(draw):
    """A px4-sih segment (CSV and sidecar) with one thing broken."""
    lines = SEGMENT.read_text().splitlines()
    side = SEGMENT.with_suffix(".json").read_text()
    truth = None
    op = draw(st.sampled_from(["cell", "columns", "truncate", "bytes", "bom", "header", "sidecar", "truth", "kind"]))
    k = draw(st.integers(1, len(lines) - 1))
    body = None
    if op == "cell":
        cells = lines[k].split(",")
        at = draw(st.sampled_from([i for i, c in enumerate(cells) if c and i > 0] or [1]))
        cells[at] = draw(st.sampled_from(CELLS))
        lines[k] = ",".join(cells)
    elif op == "columns":
        lines[k] = ",".join(lines[k].split(",")[: draw(st.integers(0, 10))])
    elif op == "header":
        lines[0] = draw(st.sampled_from(["", "kind,t", "t,x,y", lines[0].upper()]))
    elif op == "kind":
        lines[k] = draw(st.sampled_from(["cmdx", "", "tel "])) + lines[k][3:]
    elif op == "sidecar":
        side = draw(st.sampled_from(["{", "[]", "null", '{"time_base": 3}', '{"time_base": {"t0_monotonic_s": "x"}}',
                                     '{"time_base": {"t0_monotonic_s": 1e308}}', '{"quality_flags": 7}', "\xff"]))
    elif op == "truth":
        truth = draw(st.sampled_from(["t,n,e\n0,1\n", "t,n,e\n0,nan,0\n", "t,n,e\n", "\xff\xfe", "t,n,e\n0,1,1e308\n"]))
    what = f"{op} at line {k + 1}: {lines[k][:60]!r}; sidecar {side[:40]!r}; truth {truth!r}"
    text = ("\n".join(lines) + "\n").encode()
    if op == "truncate":
        body = text[: draw(st.integers(0, len(text)))]
    elif op == "bytes":
        at = draw(st.integers(0, len(text) - 1))
        body = text[:at] + draw(st.sampled_from([b"\xff\xfe", b"\x00", b'"'])) + text[at:]
    elif op == "bom":
        body = draw(st.sampled_from([b"\xef\xbb\xbf", b"\xff\xfe"])) + text
    return Brief(what, body if body is not None else text, side, truth)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(broken_segment())
def test_identify_never_ends_in_a_traceback(tmp_path_factory, capsys, case):
    body, side, truth = case
    folder = tmp_path_factory.mktemp("identify")
    (folder / SEGMENT.name).write_bytes(body)
    (folder / SEGMENT.with_suffix(".json").name).write_text(side, encoding="latin-1")
    if truth is not None:
        (folder / f"{SEGMENT.stem}_truth.csv").write_text(truth, encoding="latin-1")
    code = _run(["identify", str(folder / SEGMENT.name), "--out", str(folder / "out")])
    _ends_cleanly(capsys, code, (0, 2))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "r"
    assert main(["simulate", "paper-sim", "--set", "duration=1", "--no-progress", "--no-plots", "--out",
                 str(out)]) == 0
    return out


@st.composite
def broken_log(draw):
    """What is done to a copy of a run's log: (op, array name, value)."""
    op = draw(st.sampled_from(["nan", "inf", "truncate", "drop", "text", "shape", "empty", "zero-bytes", "meta",
                               "meta-key", "no-chunk"]))
    name = draw(st.sampled_from(["t", "x_true", "u_cmd", "human_true", "x_hat", "min_dist_human", "V"]))
    value = draw(st.sampled_from(["{", "[]", '{"law": "robust"}', "\xff", '{"scenario_data": 1, "law": "robust"}']))
    return op, name, value


def _break_log(log: Path, op: str, name: str, value: str) -> None:
    chunk = sorted((log / "steps").glob("chunk-*.npz"))[0]
    if op == "zero-bytes":
        chunk.write_bytes(b"")
    elif op == "no-chunk":
        chunk.unlink()
    elif op == "meta":
        (log / "meta.json").write_text(value, encoding="latin-1")
    elif op == "meta-key":
        meta = json.loads((log / "meta.json").read_text())
        meta["scenario_data"]["dt"] = value
        (log / "meta.json").write_text(json.dumps(meta))
    else:
        with np.load(chunk) as z:
            arrays = {k: z[k] for k in z.files}
        a = arrays[name]
        arrays[name] = {"nan": lambda: np.full(a.shape, np.nan), "inf": lambda: np.full(a.shape, np.inf),
                        "truncate": lambda: a[: len(a) // 2], "text": lambda: np.full(a.shape, "x"),
                        "shape": lambda: a.reshape(len(a), -1)[:, :1], "empty": lambda: a[:0],
                        "drop": lambda: None}[op]()
        if arrays[name] is None:
            del arrays[name]
        np.savez(chunk, **arrays)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(broken_log(), st.sampled_from(["report", "predict"]))
def test_report_and_predict_never_end_in_a_traceback(tmp_path_factory, capsys, short_run, case, command):
    folder = tmp_path_factory.mktemp("log")
    shutil.copytree(short_run / "log", folder / "log")
    _break_log(folder / "log", *case)
    argv = [command, str(folder), "--out", str(folder / "out")] + (["--seeds", "1"] if command == "predict" else [])
    _ends_cleanly(capsys, _run(argv), (0, 2))


ORIGINS = ["47.397742,8.545594,488", "-33.86,151.2,0", "nan,0,0", "0,inf,0", "47,8,1e308", "91,0,0", "0,181,0",
           "1,2", "a,b,c", "", "0,0,-1e9", "1e-320,0,0"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(PRESETS + ["no-such-preset"]), st.sampled_from(ORIGINS),
       st.sampled_from([None, "/nonexistent/build", "."]), st.sampled_from(["sihsim_quadx", "", "a b;rm -rf /"]))
def test_px4_homes_never_ends_in_a_traceback(capsys, scenario, origin, build, model):
    argv = ["px4-homes", scenario, f"--origin={origin}", "--model", model] + (["--build", build] if build else [])
    code = _run(argv)
    out = _ends_cleanly(capsys, code, (0, 2))
    if code == 0:
        assert "nan" not in out.lower() and "PX4_HOME_LAT" in out


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["1", "2", "0", "-1", "100000"]), st.sampled_from(["0", "-1", "1", str(2**64), "99999999999", "x"]),
       st.sampled_from(["0.01", "0", "-1", "nan", "inf", "1e308"]), st.sampled_from(["0", "nan", "inf", "-1e308"]),
       st.sampled_from([None, "47,8,500", "nan,0,0", "47,8,1e308;1,2,3", "x"]),
       st.sampled_from([None, "fifo", "garbage", "deep", "/proc/self/mem"]))
def test_sim_vehicles_never_ends_in_a_traceback(tmp_path_factory, capsys, n, seed, duration, sink, homes, model):
    folder = tmp_path_factory.mktemp("sim")
    # far from 14540 (where PX4 and the flight tests listen): these vehicles send to nobody
    argv = ["sim-vehicles", n, "--base-port", str(47000 + os.getpid() % 1000 * 10), "--seed", str(seed),
            "--duration", duration, "--sink-rate", sink]
    if homes is not None:
        argv += ["--homes", homes]
    if model is not None:
        path = model if model.startswith("/") else str(folder / "m.toml")
        if model == "fifo":
            os.mkfifo(path)
        elif model == "garbage":
            Path(path).write_bytes(b"[vehicle\n\xff")
        elif model == "deep":
            Path(path).write_text("[vehicle]\nx = " + "[" * 5000 + "]" * 5000 + "\n")
        argv += ["--model", path]
    _ends_cleanly(capsys, _run(argv), (0, 2))
