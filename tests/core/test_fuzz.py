"""Fuzzing the presets: whatever is done to a scenario file (a key deleted or unknown, a
value of the wrong type, NaN, inf, 0, negative, huge, robot counts that disagree, bytes
that are not UTF-8, a malformed trajectory), `formsafe simulate` ends with a documented
exit code (0 done, 2 bad input, 3 stopped early, 6 unsafe) and never a traceback."""

from __future__ import annotations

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
