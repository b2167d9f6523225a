"""formsafe identify: known parameters recovered from data the model itself generated, one
real PX4 SIH run predicting the other, the own-position filter consistent against the
simulator's true position, and bad recordings refused per file and segment."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from analysis.cli import main
from analysis.identify import load_inputs
from analysis.scenario import load_scenario
from estimation.identify import Recording, Segment, check_rms, filter_along, identify
from estimation.vehicle import VehicleDynamics, VehicleModel

# ../shared/px4-sih beside the repository (found from a copy of the tests too: `make mutation` runs them
# from build/mutation/<module>/mutants/tests)
SHARED = next((p / "shared" / "px4-sih" for p in Path(__file__).resolve().parents
               if (p / "shared" / "px4-sih").is_dir()), Path(__file__).resolve().parents[3] / "shared" / "px4-sih")
TRUE = VehicleModel(model="lag", gain=[0.95, 1.02], delay=[0.12, 0.21], tau_fast=[0.3, 0.45], tau_slow=[4.0, 7.0],
                    alpha=[0.7, 0.6], wander_std=[0.2, 0.1], wander_tau=[3.0, 2.0], velocity_noise=0.01)


def synthetic_recording(model: VehicleModel, seconds: float, seed: int) -> Recording:
    """Random holds (0.5–3 s, |u| ≤ 1 m/s) sent at 20 Hz, telemetry at 50 Hz: what the model
    reports (the response plus its white velocity noise) and where it really is."""
    rng = np.random.default_rng(seed)
    dyn = VehicleDynamics(model, np.zeros((1, 2)), rng)
    t_cmd, u_cmd, t_tel, pos, vel = [], [], [], [], []
    t, u, next_change = 0.0, np.zeros(2), 2.0
    while t < seconds:
        if t >= next_change:
            u, next_change = rng.uniform(-1, 1, 2), t + rng.uniform(0.5, 3.0)
        dyn.command(u[None])
        t_cmd.append(t)
        u_cmd.append(u.copy())
        for _ in range(5):  # 10 ms of dynamics, a telemetry sample every other one
            dyn.advance(0.01)
            t += 0.01
            if round(t / 0.01) % 2 == 0:
                p, v = dyn.sample_telemetry()
                t_tel.append(t)
                pos.append(p[0])
                vel.append(v[0])
    return Recording("synthetic", np.array(t_cmd), np.array(u_cmd), np.array(t_tel), np.array(pos), np.array(vel),
                     [Segment("all", 0.0, seconds)])


def test_recovers_the_parameters_of_data_the_model_generated():
    rec = synthetic_recording(TRUE, 240.0, seed=2)
    fit = identify([rec]).model.axes()
    true = TRUE.axes()
    np.testing.assert_allclose(fit.K, true.K, rtol=0.03)
    np.testing.assert_allclose(fit.theta, true.theta, atol=0.015)
    np.testing.assert_allclose(fit.tau_f, true.tau_f, rtol=0.1)
    np.testing.assert_allclose(fit.alpha, true.alpha, atol=0.05)
    # the slow mode and the wander are seen through 240 s of one realisation: looser
    np.testing.assert_allclose(fit.tau_s, true.tau_s, rtol=0.35)
    np.testing.assert_allclose(fit.sigma_w, true.sigma_w, rtol=0.35)
    np.testing.assert_allclose(fit.sigma_v, true.sigma_v, rtol=0.2)


@pytest.fixture(scope="module")
def run3_fit():
    recs, notes = load_inputs([SHARED / "run3"])
    return identify(recs, "run3"), recs, notes


def test_one_shared_run_predicts_the_other(run3_fit):
    """Fitted on run3 (every segment), checked on run1 (not used): velocity RMS per axis within
    what the fits on the data reach themselves (fit.json's two-mode RMS 0.084 e / 0.042 n, and a
    first-order fit's 0.096 / 0.079 on run3)."""
    ident, _, _ = run3_fit
    recs1, notes1 = load_inputs([SHARED / "run1"])
    assert any("07_diag_1.0.csv: left out" in n for n in notes1)  # the flagged ground contact
    for rec in recs1:
        rms = check_rms(ident.model, rec)
        assert rms["e"] < 0.095 and rms["n"] < 0.045, (rec.name, rms)
    fo = {f.axis: f.rms for f in ident.first_order}
    lag = {f.axis: f.rms for f in ident.axes}
    assert lag["n"] < 0.7 * fo["n"]  # the two modes matter: north halves its error


def test_the_vehicle_filter_is_consistent_against_the_true_position(run3_fit):
    """run3 carries the simulator's true position: the vehicle-model filter, fed the commands and
    the reported positions, has NEES ≈ 2 (χ²₂) and its 99.73 % bound holds ≈ 99.73 % of the time;
    the paper's (26) (x̂̇ = u, no process noise) on the same data does not."""
    ident, recs, _ = run3_fit
    check = filter_along(recs[0], ident.model)
    assert 1.5 < check.nees_mean < 3.5 and check.within_9973 > 0.97
    integrator = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=1e-3)  # ≈ x̂̇ = u, nothing else
    paper = filter_along(recs[0], integrator)
    assert paper.nees_mean > 20 * check.nees_mean and paper.max_error > 2 * check.max_error


def test_position_error_is_identified_only_with_a_true_position(run3_fit):
    ident, _, _ = run3_fit
    sb = ident.model.axes().sigma_b
    assert 0.15 < sb[0] < 0.3 and 0.08 < sb[1] < 0.17  # east worse than north (the data's README)
    recs1, _ = load_inputs([SHARED / "run1"])
    no_truth = identify(recs1[:1])
    assert np.all(no_truth.model.axes().sigma_b == 0.0)
    assert any("cannot be identified" in n for n in no_truth.notes)


def test_cli_writes_an_appendable_table_and_the_checks(tmp_path, capsys):
    seg = tmp_path / "rec"
    seg.mkdir()
    for name in ("03_step_n_1.0", "04_step_e_1.0", "12_prbs"):
        for suffix in (".csv", ".json"):
            (seg / (name + suffix)).write_bytes((SHARED / "run3" / (name + suffix)).read_bytes())
    out = tmp_path / "id"
    assert main(["identify", str(seg), "--out", str(out), "--check", str(SHARED / "run1" / "10_sine_0.2.csv")]) == 0
    result = json.loads((out / "identify.json").read_text())
    checks = result["check"]
    assert {c["axis"] for c in checks} == {"n", "e"}
    assert all(set(c) >= {"file", "axis", "rms"} and c["rms"] > 0 for c in checks)
    assert next(c for c in checks if c["axis"] == "n")["rms"] < 0.06  # sine 0.2 Hz north, unseen
    scenario = tmp_path / "px4.toml"
    scenario.write_text((load_scenario("paper-sim-consistent").source and
                         Path(load_scenario("paper-sim-consistent").source).read_text())
                        + "\n" + (out / "vehicle.toml").read_text())
    s = load_scenario(scenario)
    assert s.vehicle.model == "lag" and s.vehicle.max_speed == 2.0
    assert tomllib.loads((out / "vehicle.toml").read_text())["vehicle"]["gain"][1] == pytest.approx(
        result["model"]["gain"][1])
    assert list((out / "plots").glob("*.png"))
    assert "velocity RMS" in capsys.readouterr().out


def test_bad_recordings_are_refused_with_the_reason(tmp_path, capsys):
    empty = tmp_path / "empty.csv"
    empty.write_text("kind,t,vn_cmd,ve_cmd,vd_cmd,n,e,d,vn,ve,vd\n")
    assert main(["identify", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "no velocity commands" in capsys.readouterr().err
    flat = tmp_path / "flat.csv"
    rows = ["kind,t,vn_cmd,ve_cmd,vd_cmd,n,e,d,vn,ve,vd"]
    for k in range(400):
        rows.append(f"cmd,{0.05 * k:.3f},0,0,0,,,,,,")
        rows.append(f"tel,{0.05 * k + 0.01:.3f},,,,0,0,-2,0,0,0")
    flat.write_text("\n".join(rows) + "\n")
    assert main(["identify", str(flat), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert "too little excitation" in err and "axis e" in err
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"kind,t\n\xff\xfe")
    assert main(["identify", str(bad), "--out", str(tmp_path / "o3")]) == 2
    assert "not UTF-8" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "missing"), "--out", str(tmp_path / "o4")]) == 2


def test_the_shipped_model_predicts_both_shared_runs():
    """scenarios/vehicles/px4-sih.toml (formsafe identify on run1 and run3) against every
    recording: the RMS its identify.json reported (e ≈ 0.083, n ≈ 0.037 m/s) within 20 %."""
    from flight.sim_vehicle import default_vehicle_model

    model = default_vehicle_model()
    for run in ("run1", "run3"):
        for rec in load_inputs([SHARED / run])[0]:
            rms = check_rms(model, rec)
            assert rms["e"] < 1.2 * 0.083 and rms["n"] < 1.2 * 0.037, (rec.name, rms)
    assert math.isclose(float(model.axes().sigma_w[0]), 0.285, rel_tol=1e-3)


def test_without_a_true_position_the_table_leaves_the_position_error_out(tmp_path):
    """Recordings without a true position (run1's segments, a flight folder's telemetry) cannot
    measure the reported position's own error: vehicle.toml and identify.json leave
    position_error_std/tau out instead of claiming 0.0."""
    seg = tmp_path / "rec"
    seg.mkdir()
    for name in ("03_step_n_1.0", "04_step_e_1.0"):
        for suffix in (".csv", ".json"):
            (seg / (name + suffix)).write_bytes((SHARED / "run1" / (name + suffix)).read_bytes())
    assert not list(seg.glob("*_truth.csv"))
    out = tmp_path / "id"
    assert main(["identify", str(seg), "--out", str(out)]) == 0
    table = tomllib.loads((out / "vehicle.toml").read_text())["vehicle"]
    assert "gain" in table and "position_error_std" not in table and "position_error_tau" not in table
    model = json.loads((out / "identify.json").read_text())["model"]
    assert "gain" in model and "position_error_std" not in model
