"""Margin terms measured on PX4 data (analysis.px4_measure, `formsafe margins --px4`): the
reversal overshoot against a synthetic run whose truth is known in closed form, and every
bound of paper-sim-px4 against PX4's own ground truth in ../shared/px4-sih (held, and tight)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis.px4_measure import reversal_overshoots

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "px4-sih"
EXE = shutil.which("formsafe", path=str(Path(sys.executable).parent)) or "formsafe"


def _write_run(folder: Path) -> None:
    """One segment: vn = +1 until t = 2 s, then −1; the true north velocity stays 1 until 2.3 s,
    falls linearly to −1 at 3.3 s: the vehicle turns at 2.8 s, 0.55 m beyond where it was at 2 s."""
    folder.mkdir()
    rows = ["kind,t,vn_cmd,ve_cmd,vd_cmd,n,e,d,vn,ve,vd"]
    for k in range(0, 100):
        t = k * 0.05
        rows.append(f"cmd,{t:.4f},{1.0 if t < 2.0 - 1e-9 else -1.0:.4f},0.0000,0.0000,,,,,,")
    (folder / "01_rev.csv").write_text("\n".join(rows) + "\n")
    ts = np.arange(0.0, 5.0, 0.001)
    v = np.clip(np.where(ts < 2.3, 1.0, 1.0 - 2.0 * (ts - 2.3)), -1.0, 1.0)
    n = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.001)])
    truth = ["t,n_true,e_true,d_true"] + [f"{a:.4f},{b:.6f},0.0,-2.5" for a, b in zip(ts, n)]
    (folder / "01_rev_truth.csv").write_text("\n".join(truth) + "\n")


def test_reversal_overshoot_is_the_distance_gone_on_until_the_vehicle_turns(tmp_path):
    run = tmp_path / "run"
    _write_run(run)
    plain = reversal_overshoots(run, (0.2, 0.2), predicted=False)
    pred = reversal_overshoots(run, (0.2, 0.2), predicted=True)
    assert [r["axis"] for r in plain] == ["north"]
    assert plain[0]["overshoot"] == pytest.approx(0.55, abs=2e-3)
    assert pred[0]["overshoot"] == pytest.approx(0.55 - 0.2, abs=2e-3)  # from when the new command takes effect


@pytest.mark.skipif(not (SHARED / "run3").is_dir(), reason="../shared/px4-sih is not beside the repository")
def test_paper_sim_px4_bounds_hold_on_px4_ground_truth_and_are_tight():
    folders = [SHARED / "flights" / "psp4-robust", SHARED / "flights" / "psp4-robustqp", SHARED / "run3"]
    proc = subprocess.run([EXE, "margins", "paper-sim-px4", "--px4", *map(str, folders)], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    from analysis.px4_measure import px4_measurements
    from analysis.scenario import load_scenario

    s = load_scenario("paper-sim-px4")
    m = px4_measurements(folders, s)
    rho1 = max(f["rho1_replayed_max"] for f in m["flights"])
    assert all(f["rho1_replayed_held"] >= 0.997 for f in m["flights"])
    assert 0.8 * s.rho1 < rho1 <= s.rho1 * 1.05  # held on (nearly) every step, and not a wide margin
    (run,) = m["runs"]
    assert run["reversals"] >= 10
    assert run["overshoot_predicted_max"] < s.tracking_margin().rho
    assert run["overshoot_predicted_max"] < run["overshoot_max"]  # the prediction removes the dead time's share
    assert "ρ₁ own position" in proc.stdout and "PX4" in proc.stdout


def test_margins_px4_refuses_a_folder_without_truth(tmp_path):
    proc = subprocess.run([EXE, "margins", "paper-sim-px4", "--px4", str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and "neither a flight folder" in proc.stderr and "Traceback" not in proc.stderr
