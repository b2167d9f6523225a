"""Flights through real MAVSDK connections to simulated PX4 vehicles on 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.log import read_log
from flight.cli import run_fly
from flight.leader import parse_leader
from flight.runtime import PHASE_FORMATION, PHASE_HOLD, fly
from flight.sim_vehicle import MAIN_AUTO, SUB_AUTO_LOITER
from pymavlink.dialects.v20 import common as mav

from flight_helpers import (ORIGIN, all_on_ground, fast_configs, flight_options, fly_args, free_ports, homes_at,
                            kept_copy, urls, wait_for)


def test_four_vehicles_fly_the_formation_around_a_trajectory_and_land(scenario, fleet_factory, tmp_path):
    base = free_ports(4)
    # the vehicles report their position with the scenario's σ, as `formsafe sim-vehicles --scenario` does
    noise = float(np.sqrt(scenario.get("noise.sigma_x2")))
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario), position_noise=noise))
    traj = tmp_path / "leader.csv"
    traj.write_text("t,x,y\n0,-10,0\n6,-7,0\n8,-7,0\n")
    args = fly_args(scenario, base, 4, "--leader", f"trajectory:{traj}", "--out", str(tmp_path / "out"),
                    "--duration", "9")
    assert run_fly(args) == 0
    meta, a = read_log(tmp_path / "out" / "log")
    assert meta["outcome"]["completed"] and meta["outcome"]["all_landed"] and meta["outcome"]["safe"]
    assert np.all(a["phase"] == PHASE_FORMATION)
    # the lockstep clock: every tick flown (none dropped), each after the first (whose telemetry comes from
    # the free-running take-off) on the telemetry of its instant: a message at 30 Hz is at most 1/30 s old,
    # two periods where the loopback dropped one (the clock writes a lost datagram off after 1 s); a busy
    # machine drops more of them (1.5 % of the ticks beside a full test run and two other jobs on 2 cores)
    np.testing.assert_allclose(np.diff(a["t"]), 1.0 / 20.0, rtol=1e-9)
    age = a["telemetry_age"][1:]
    assert age.max() <= 2.0 / 30.0 + 1e-9 and np.mean(age <= 1.0 / 30.0 + 1e-9) >= 0.9
    # the formation closes on the moving leader as the simulator predicts (the same start, leader path and
    # vehicle model, 16 seeds of the wander: a single 9 s flight of this vehicle may end a robot metres off,
    # as SIH's east wander of 0.29 m/s does in simulate too; the flight is one more draw, below all 16
    # simulations with chance 1/17 and 0.5 m below them far more rarely). Like with like: the lockstep clock
    # takes the machine's load out of the flight, and predict measures the simulations' distances between
    # measured positions as the flight's are (the minimum of a noisy distance lies ~0.6 m below the true one)
    from analysis.predict import predict_flight

    prediction = predict_flight(tmp_path / "out", seeds=16)
    if not prediction["predicted"]:
        kept = kept_copy(tmp_path / "out", "four-vehicles-trajectory")
        pytest.fail(f"the flight (kept in {kept}) is not what simulate predicts: "
                    f"{ {k: r for k, r in prediction['rows'].items() if r.get('predicted') is False} }")
    # telemetry is not the truth: the own-position error is not compared (the simulations' is against the truth)
    own = prediction["rows"]["max_own_estimation_error"]
    assert own["flight"] is None and "no true position" in own["not_compared"] and "predicted" not in own
    d_s = scenario.get("barrier.d_s")
    assert a["min_dist_robot"].min() > d_s and a["min_dist_human"].min() > d_s  # Problem 1 (iii)
    assert np.all(np.isfinite(a["u_cmd"])) and np.all(a["setpoint_sent"])
    assert np.all(np.linalg.norm(a["u_cmd"], axis=-1) <= 1.5 + 1e-9)
    # the altitude hold loop against the vertical wander (σ 0.17 m/s, τ 3 s: with the hold's 1/s the height
    # error is an OU process of std sqrt(σ²τ/(k(1 + kτ))) ≈ 0.15 m; without the hold PX4 SIH drifted by metres)
    err = a["altitude"][-100:] - 1.5
    assert np.abs(err.mean()) < 0.2 and err.std() < 0.3
    for v in meta["outcome"]["landing"].values():
        assert v["landed"] and v["final_altitude"] < 0.3
    assert all_on_ground(fleet)
    import json

    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text(), parse_constant=lambda c: 1 / 0)
    assert metrics["max_critical_ratio"] > 0 and metrics["max_own_estimation_error"] is None
    diff = np.linalg.norm(a["x_true"] - a["x_hat"], axis=-1).max()  # the estimate against telemetry
    assert metrics["max_own_estimate_telemetry_difference"] == diff
    from analysis.report import write_run_report  # `formsafe report` works on a flight folder

    assert write_run_report(tmp_path / "out").is_file()


def test_link_cut_mid_flight_holds_and_lands_the_others(scenario, fleet_factory):
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[2].offboard_loss = 0.5  # PX4's COM_OF_LOSS_T on the vehicle whose link is cut
    fleet = fleet_factory(configs)
    cut = {}

    def cut_link(t, z_own, z_hp, z_hv):
        if t > 2.0 and not cut:
            fleet[2].drop_link()
            cut["t"] = t
        return z_own, z_hp, z_hv

    # the failsafe ends the flight (the ROOMY telemetry timeout, or MAVSDK's own link loss); 60 s bounds it
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario, duration=60.0),
              measurement_hook=cut_link, echo=lambda s: None)
    assert res.exit_code == 5  # stopped by a failsafe, and one vehicle's landing cannot be confirmed
    assert not res.outcome["all_landed"] and res.outcome["landing"]["vehicle 2"] == {
        **res.outcome["landing"]["vehicle 2"], "landed": False, "link_lost": True}
    fs = res.outcome["failsafe"]
    assert fs["vehicle"] == 2 and fs["reason"] in ("telemetry_stale", "link_lost") and fs["t"] > cut["t"]
    a = res.arrays
    hold = a["phase"] == PHASE_HOLD
    assert hold.any() and np.all(a["u_cmd"][hold] == 0.0)  # the others brake and hold
    assert not a["setpoint_sent"][hold][:, 2].any() and a["setpoint_sent"][hold][:, [0, 1, 3]].all()
    for name in ("vehicle 0", "vehicle 1", "vehicle 3"):
        assert res.outcome["landing"][name]["landed"]
    assert all_on_ground(fleet, skip=(2,))
    # The cut vehicle never heard the land command: PX4's own offboard-loss rule holds it.
    v2 = fleet[2]
    wait_for(lambda: v2.offboard_exits >= 1, "PX4's offboard-loss hold on the cut vehicle")
    assert (v2.main_mode, v2.sub_mode) == (MAIN_AUTO, SUB_AUTO_LOITER)
    assert v2.landed_state != mav.MAV_LANDED_STATE_ON_GROUND


def test_nan_in_measurements_never_reaches_a_setpoint(scenario, fleet_factory):
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    injected = []

    def poison(t, z_own, z_hp, z_hv):
        k = len(injected)
        injected.append(t)
        z_own, z_hp, z_hv = z_own.copy(), z_hp.copy(), z_hv.copy()
        if k % 3 == 0:
            z_own[1] = np.nan
        if k % 4 == 1:
            z_hp[0, 1] = np.inf
            z_hv[2] = np.nan
        if k == 0:
            z_own[3, 0] = np.nan  # even the very first sample
        return z_own, z_hp, z_hv

    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario, duration=3.0),
              measurement_hook=poison, echo=lambda s: None)
    assert res.exit_code == 0, res.outcome
    a = res.arrays
    assert np.isnan(a["x_meas"]).any()
    assert np.all(np.isfinite(a["u_cmd"])) and np.all(a["setpoint_sent"])
    for v in fleet.vehicles:
        assert v.nonfinite_setpoints == 0 and v.offboard_exits == 0
    assert all_on_ground(fleet)


def test_vehicle_leader_rover(scenario, fleet_factory, tmp_path):
    base = free_ports(5)
    homes = homes_at(scenario) + [tuple(ORIGIN.to_geodetic(np.array([-10.0, 0.0])))]
    fleet = fleet_factory(fast_configs(5, base, homes))

    def start_rover(t, z_own, z_hp, z_hv):
        fleet[4].cfg.drive_velocity = (0.0, 0.4)  # the rover drives east at 0.4 m/s once the formation flies
        return z_own, z_hp, z_hv

    leader = parse_leader(f"vehicle:udpin://127.0.0.1:{base + 4}", scenario)
    res = fly(scenario, urls(base, 4), leader, options=flight_options(scenario, duration=5.0),
              measurement_hook=start_rover, echo=lambda s: None, out_dir=tmp_path / "out")
    assert res.exit_code == 0, res.outcome
    a = res.arrays
    assert a["human_true"][-1, 0] - a["human_true"][0, 0] > 1.0  # the leader moved east
    np.testing.assert_allclose(a["human_vel_true"][-1], [0.4, 0.0], atol=0.05)
    # the formation follows the moving rover as the simulator predicts from its recorded path
    from analysis.predict import predict_flight

    prediction = predict_flight(tmp_path / "out", seeds=16)
    if not prediction["predicted"]:
        kept = kept_copy(tmp_path / "out", "four-vehicles-trajectory")
        pytest.fail(f"the flight (kept in {kept}) is not what simulate predicts: "
                    f"{ {k: r for k, r in prediction['rows'].items() if r.get('predicted') is False} }")
    assert all_on_ground(fleet, skip=(4,))


def test_qp_law_flies_with_its_filter_logged(scenario, fleet_factory):
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), law="robust+qp",
              options=flight_options(scenario, duration=3.0), echo=lambda s: None)
    assert res.exit_code == 0, res.outcome
    a = res.arrays
    assert a["qp_fallback"].shape == a["u_cmd"].shape[:2] and not a["qp_fallback"].any()
    assert np.all(np.isfinite(a["u_cmd"])) and res.metrics["law"] == "robust+qp"
    assert res.outcome["safe"] and res.metrics["safety_violations"] == 0  # measured distances above d_s
    assert all_on_ground(fleet)


@pytest.mark.real_time  # a loop held up in real time is what it is about
def test_a_stalled_loop_propagates_the_estimates_over_the_time_that_passed(scenario, fleet_factory, monkeypatch):
    """A busy machine stalls the control loop (injected: 0.3 s, six periods, inside step 10's
    measurement): the loop drops the missed ticks, and the filter is propagated from one control
    step to the next over the time really elapsed (the log's t), not over the nominal 1/rate."""
    import time

    from analysis.stack import ControlStack

    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    calls = {"advance": [], "measure": []}
    real_advance, real_measure = ControlStack.advance, ControlStack.measure
    monkeypatch.setattr(ControlStack, "advance", lambda self, u, h: (calls["advance"].append(h),
                                                                      real_advance(self, u, h))[1])
    monkeypatch.setattr(ControlStack, "measure", lambda self, zo, zp, zv, dt: (calls["measure"].append(dt),
                                                                               real_measure(self, zo, zp, zv, dt))[1])
    steps = []

    def stall(t, z_own, z_hp, z_hv):
        steps.append(t)
        if len(steps) == 10:
            time.sleep(0.3)  # the fault: a loop held up by the machine, not a wait of the test
        return z_own, z_hp, z_hv

    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario, duration=2.0),
              measurement_hook=stall, echo=lambda s: None)
    assert res.exit_code == 0, res.outcome
    t = res.arrays["t"]
    gaps = np.diff(t)
    assert gaps[9] >= 0.3 > 3 * (1.0 / 20.0)  # the stall is in the log: ticks were dropped
    np.testing.assert_array_equal(calls["advance"], gaps)  # step k+1 propagates over t[k+1] − t[k]
    np.testing.assert_array_equal(calls["measure"], gaps)
    assert all_on_ground(fleet)


def test_on_the_lockstep_clock_a_stalled_loop_loses_no_tick(scenario, fleet_factory, clock):
    """The same stall as above (0.3 s of real time inside step 10) on the lockstep clock: the
    vehicles wait for the loop, so no tick is dropped, the telemetry is as fresh as ever and the
    filter is propagated over exactly 1/rate: what a flight does does not depend on the machine's load."""
    import time

    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    steps = []

    def stall(t, z_own, z_hp, z_hv):
        steps.append((t, fleet[0].clock.now()))
        if len(steps) == 10:
            time.sleep(0.3)  # the machine holds the loop up
        return z_own, z_hp, z_hv

    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario, duration=2.0),
              measurement_hook=stall, echo=lambda s: None)
    assert res.exit_code == 0, res.outcome
    a = res.arrays
    assert len(a["t"]) == 40
    np.testing.assert_allclose(np.diff(a["t"]), 1.0 / 20.0, rtol=1e-9)
    # the vehicles' time stood still while the loop computed: each step saw the instant it was for
    t_vehicles = np.array([v for _, v in steps])
    np.testing.assert_allclose(np.diff(t_vehicles), 1.0 / 20.0, rtol=1e-9)
    age = a["telemetry_age"][1:]
    assert age.max() <= 2.0 / 30.0 + 1e-9 and np.mean(age <= 1.0 / 30.0 + 1e-9) >= 0.95
    assert clock.late_deliveries <= 1, clock.late  # the stall itself waits for nothing: at most a lost datagram
    assert all_on_ground(fleet)
