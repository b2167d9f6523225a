"""A signal whose KeyboardInterrupt Python drops still ends the run as interrupted.

Python runs a signal's handler at the next bytecode of the main thread; when that bytecode is in
a finaliser (``__del__``, run when the last reference goes), the KeyboardInterrupt it raises is
printed as "Exception ignored" and lost.  Seen beside four CPU burners: a Ctrl-C sent while
`certify` verified its regions ended in exit 4 with a complete certificate.  Here the signal is
sent from inside a finaliser, deterministically, in a real `formsafe` process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

# Every call of the patched function drops one object whose finaliser sends the process SIGINT
# (os.kill runs the handler before it returns, inside __del__): the interruption is lost there.
DROPPER = """
import os, signal, sys, importlib
import analysis.cli as cli
module, name = sys.argv[1].rsplit(".", 1)
module = importlib.import_module(module)
original = getattr(module, name)

class Dropper:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGINT)

def patched(*args, **kwargs):
    Dropper()
    return original(*args, **kwargs)

setattr(module, name, patched)
sys.exit(cli.main(sys.argv[2:]))
"""

LONE = ["paper-sim", "--set", "robots.initial=[[0, 5]]", "--set", "robots.offsets=[[0, 3]]",
        "--set", "human.waypoints=[]", "--resolution", "0.5", "--no-simulation", "--no-progress"]


def _run(target: str, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", DROPPER, target, *argv], capture_output=True, text=True,
                          timeout=600, cwd=Path(__file__).resolve().parents[2])


def test_a_dropped_ctrl_c_in_certify_marks_the_certificate_interrupted(tmp_path):
    out = tmp_path / "cert"
    r = _run("analysis.certify.certify.verify_decrease", "certify", *LONE, "--out", str(out))
    # the interruption was indeed dropped on the way, said in one line, not Python's traceback
    assert "formsafe: Ctrl-C arrived inside a finaliser" in r.stderr and "Traceback" not in r.stderr
    assert r.returncode == 130, (r.stdout, r.stderr[-2000:])
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["interrupted"] == {"signal": "Ctrl-C", "exit_code": 130}
    assert not cert["complete"] and not cert["verdict"]["certified"]
    assert "formsafe certify: interrupted (Ctrl-C)" in r.stderr


def test_a_dropped_ctrl_c_in_simulate_never_exits_0(tmp_path):
    out = tmp_path / "sim"
    r = _run("analysis.simulate.simulate", "simulate", "paper-sim", "--set", "duration=1",
             "--out", str(out), "--no-progress")
    assert "formsafe: Ctrl-C arrived inside a finaliser" in r.stderr and "Traceback" not in r.stderr
    assert r.returncode == 130, (r.stdout, r.stderr[-2000:])
    [line] = [ln for ln in r.stderr.splitlines() if ln.startswith("formsafe simulate:")]
    assert line.startswith("formsafe simulate: interrupted (Ctrl-C); the signal arrived where Python could not "
                           "raise it, so the command ran to its end (exit 0)") and str(out) in line, line
    assert (out / "metrics.json").is_file()  # what it finished is kept
