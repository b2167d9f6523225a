"""Simulator dynamics and PX4 rules, frames, and the command/altitude failsafes."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from flight_helpers import ROOMY, WAIT, free_ports, wait_for
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from analysis.scenario import load_scenario
from flight.failsafe import altitude_command, preflight_checks, sanitize_command
from flight.frames import FrameError, GeodeticOrigin, homes_for_positions, parse_offsets, world_velocity_to_ned
from flight.runtime import FlightOptions
from estimation.vehicle import VehicleModel
from flight.sim_vehicle import (MAIN_AUTO, MAIN_OFFBOARD, SUB_AUTO_LOITER, SimFleet, SimVehicle, VehicleConfig,
                                default_vehicle_model, fleet_configs)


STILL_VERTICAL = VehicleModel(model="lag", gain=1.0, delay=0.0, tau_fast=0.1)  # no wander: a steady height


def _offboard_vehicle(**kw) -> SimVehicle:
    kw.setdefault("vertical", STILL_VERTICAL)
    v = SimVehicle(VehicleConfig(port=9, **kw))
    v.armed, v.landed_state = True, mav.MAV_LANDED_STATE_IN_AIR
    v.place((0.0, 0.0, -2.0))
    v.main_mode, v.sub_mode = MAIN_OFFBOARD, 0
    return v


def test_velocity_follows_the_identified_two_mode_lag():
    """After a 1 m/s north step from rest, the PX4 SIH model's north response is
    K[α(1 − e^{−(t−θ)/τ_f}) + (1 − α)(1 − e^{−(t−θ)/τ_s})] for t > θ and 0 before
    (the transfer function of the px4-sih README, written out here), without its wander."""
    import tomllib
    from dataclasses import replace

    from flight.sim_vehicle import DEFAULT_MODEL_FILE

    table = tomllib.loads(DEFAULT_MODEL_FILE.read_text())["vehicle"]
    K, th, tf, ts, al = (table[k][1] for k in ("gain", "delay", "tau_fast", "tau_slow", "alpha"))  # [east, north]
    model = replace(default_vehicle_model(), wander_std=0.0, position_error_std=0.0, velocity_noise=0.0)
    v, dt = _offboard_vehicle(model=model), 0.01
    try:
        seen = []
        for k in range(1, 301):
            now = k * dt
            v.last_setpoint, v.v_cmd_offboard = now, np.array([1.0, 0.0, 0.0])
            v.step(now, dt)
            seen.append((now, v.vel[0]))
        for t, vel in seen:
            s = t - th
            want = 0.0 if s <= 0 else K * (al * (1 - math.exp(-s / tf)) + (1 - al) * (1 - math.exp(-s / ts)))
            assert vel == pytest.approx(want, abs=1e-9)
        assert 0.62 < seen[-1][1] < 0.85  # about two thirds after 3 s: the slow mode still creeping
    finally:
        v.close()


def test_wander_moves_a_vehicle_under_a_zero_command():
    """PX4 regulates its estimated velocity: the true position drifts by the wander's integral
    (σ_w ≈ 0.14–0.29 m/s, τ_w ≈ 2.5 s: a std of sqrt(2σ²τ(T − τ(1 − e^{−T/τ}))) ≈ 1.3 m east
    after 15 s), while the vehicle reports itself at rest."""
    drifts = []
    for seed in range(12):
        v = _offboard_vehicle(seed=seed)
        try:  # 0.1 s steps: the wander and its integral are stepped exactly (OUProcess), whatever the step
            for k in range(1, 151):
                v.last_setpoint, v.v_cmd_offboard = k * 0.1, np.zeros(3)
                v.step(k * 0.1, 0.1)
            drifts.append(v.pos[1])  # east
            assert np.abs(v.reported()[1][:2]).max() < 0.05  # it says it stands still
        finally:
            v.close()
    sigma, tau, T = 0.285, 2.689, 15.0
    expected = math.sqrt(2 * sigma ** 2 * tau * (T - tau * (1 - math.exp(-T / tau))))
    assert 0.5 * expected < float(np.std(drifts)) < 1.6 * expected


def test_sink_rate_makes_zero_down_velocity_sink():
    v = _offboard_vehicle(sink_rate=0.2)
    try:
        for k in range(1, 301):
            v.last_setpoint, v.v_cmd_offboard = k * 0.01, np.zeros(3)
            v.step(k * 0.01, 0.01)
        assert v.pos[2] > -2.0 + 0.3  # lost altitude although commanded vz = 0
    finally:
        v.close()


def test_setpoint_loss_drops_offboard_to_hold():
    v = _offboard_vehicle()
    try:
        v.last_setpoint, v.v_cmd_offboard = 0.0, np.array([1.0, 0.0, 0.0])
        v.step(0.4, 0.01)
        assert v.in_offboard
        v.step(0.51, 0.01)
        assert (v.main_mode, v.sub_mode) == (MAIN_AUTO, SUB_AUTO_LOITER) and v.offboard_exits == 1
    finally:
        v.close()


def test_px4_offboard_rules_over_mavlink():
    """Offboard is refused without a setpoint stream, accepted with one, and left for hold
    when the stream stops (seen through HEARTBEAT custom modes by a plain pymavlink client)."""
    port = free_ports(1)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
    # PX4's rule with room for a busy machine: the stream counts as lost after ROOMY s without a
    # setpoint (the 0.5 s value itself: test_setpoint_loss_drops_offboard_to_hold, on its own clock)
    with SimFleet(fleet_configs(1, port, offboard_loss=ROOMY)) as fleet:
        try:
            assert gcs.wait_heartbeat(timeout=WAIT) is not None
            offboard = (mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_OFFBOARD, 0, 0, 0, 0, 0)

            def command(*c):
                gcs.mav.command_long_send(1, 1, c[0], c[1], *c[2:])
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=WAIT)
                assert ack is not None and ack.command == c[0]
                return ack.result

            assert command(*offboard) == mav.MAV_RESULT_DENIED
            assert command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
            def setpoint():
                gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b0000110111000111,
                                                           0, 0, 0, 0.0, 0.0, -0.5, 0, 0, 0, 0, 0)

            def main_mode_becomes(want: int, streaming: bool) -> int:
                deadline = time.monotonic() + WAIT  # a bound on the wait, not a speed requirement
                while time.monotonic() < deadline:
                    if streaming:
                        setpoint()
                    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
                    if hb is not None and (hb.custom_mode >> 16) & 0xFF == want:
                        return hb.custom_mode
                return -1

            def received_setpoints() -> int:
                with fleet[0].lock:
                    return fleet[0].received.get("SET_POSITION_TARGET_LOCAL_NED", 0)

            # a stream the vehicle has seen, however slowly it reads
            wait_for(lambda: (setpoint(), received_setpoints() >= 5)[1], "five setpoints received")
            assert command(*offboard) == mav.MAV_RESULT_ACCEPTED
            assert main_mode_becomes(MAIN_OFFBOARD, streaming=True) > 0
            # PX4's own 0.5 s from here, written as its parameter (the stream has stopped already)
            gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, mav.MAV_PARAM_TYPE_REAL32)
            echo = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=WAIT)
            assert echo is not None and echo.param_id == "COM_OF_LOSS_T" and echo.param_value == 0.5
            mode = main_mode_becomes(MAIN_AUTO, streaming=False)
            assert mode > 0 and (mode >> 24) == SUB_AUTO_LOITER
            assert fleet[0].offboard_exits == 1
        finally:
            gcs.close()


def test_fleet_refuses_shared_ports_and_ids():
    with pytest.raises(ValueError, match="own port"):
        SimFleet([VehicleConfig(port=24001, system_id=1), VehicleConfig(port=24001, system_id=2)])
    with pytest.raises(ValueError, match="system id"):
        SimFleet([VehicleConfig(port=24001, system_id=1), VehicleConfig(port=24002, system_id=1)])
    with pytest.raises(ValueError, match="homes: got 2 homes for 3"):
        fleet_configs(3, 24001, [(0, 0, 0), (0, 0, 0)])
    with pytest.raises(ValueError, match="position_noise"):
        VehicleConfig(port=24001, position_noise=-1.0)


@settings(max_examples=50, deadline=None)
@given(st.floats(-60, 60), st.floats(-60, 60))
def test_geodetic_round_trip_and_homes(x, y):
    o = GeodeticOrigin(42.2936, -83.7101, 270.0)
    g = o.to_geodetic(np.array([x, y]))
    np.testing.assert_allclose(o.to_world(*g), [x, y], atol=1e-6)
    home = homes_for_positions(o, [[x, y]])[0]
    np.testing.assert_allclose(o.to_world(*home), [x, y], atol=1e-6)


def test_frame_inputs_are_checked():
    assert world_velocity_to_ned([1.0, 2.0]) == (2.0, 1.0)  # x east → NED east, y north → NED north
    with pytest.raises(FrameError, match="three numbers"):
        GeodeticOrigin.parse("42.0,-83.0")
    with pytest.raises(FrameError, match="latitude"):
        GeodeticOrigin(95.0, 0.0, 0.0)
    with pytest.raises(FrameError, match="one per vehicle"):
        parse_offsets([[0, 0]], 2)
    with pytest.raises(ValueError, match="flight.frame"):
        FlightOptions(frame="ned")
    with pytest.raises(ValueError, match="flight.rate = 0"):
        FlightOptions(rate=0)


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(finite_or_not, finite_or_not), min_size=1, max_size=8), st.floats(0.1, 5.0))
def test_sanitized_command_is_finite_saturated_and_keeps_direction(rows, vmax):
    u = np.array(rows, float)
    safe, replaced = sanitize_command(u, vmax)
    assert np.all(np.isfinite(safe))
    assert np.all(np.linalg.norm(safe, axis=1) <= vmax * (1 + 1e-12))
    bad = ~np.all(np.isfinite(u), axis=1)
    np.testing.assert_array_equal(replaced, bad)
    assert np.all(safe[bad] == 0.0)
    ok = ~bad & (np.abs(np.where(np.isfinite(u), u, 0)).max(axis=1) > 1e-6)
    for a, b in zip(u[ok] / np.abs(u[ok]).max(axis=1, keepdims=True), safe[ok]):  # scaled: no overflow
        b = b / max(np.abs(b).max(), 1e-300)
        assert np.dot(a, b) > 0.0 and abs(a[0] * b[1] - a[1] * b[0]) <= 1e-9  # same direction


def test_altitude_hold_points_back_to_z_h():
    vz = altitude_command(2.0, np.array([1.0, 2.0, 3.0, np.nan, 50.0]), gain=1.0, vz_max=1.0)
    np.testing.assert_allclose(vz, [-1.0, 0.0, 1.0, 0.0, 1.0])  # NED: negative is up


def test_preflight_checks_report_numbers():
    s = load_scenario("paper-experiment")  # the printed noise: d_s + 2ρ₁ = 4.78 > d_s_robust = 2.5
    rep = preflight_checks(s, "robust", s.initial_positions, s.human_path)
    fails = rep.failures()
    assert any("Assumption 3" in f for f in fails) and not any(f.startswith("measured") for f in fails)
    assert "2.5 >= 4.78" in rep.text()
    # the nominal law has no Assumption 3 to fail; what is left is that paper-experiment models
    # its vehicles as the paper's integrators, which a PX4 vehicle is not
    nominal = preflight_checks(s, "nominal", s.initial_positions, s.human_path).failures()
    assert len(nominal) == 1 and "PX4 under offboard velocity control is not a single integrator" in nominal[0]
    far = s.initial_positions.copy()
    far[0] = [40.0, 0.0]
    assert "measured: vehicles start inside the law's disc (Assumption 2, (2))" in \
        preflight_checks(s, "nominal", far, s.human_path).failures()
    lag = load_scenario("paper-sim-consistent", {"vehicle.file": "vehicles/px4-sih.toml"})
    fails = preflight_checks(lag, "robust", lag.initial_positions, lag.human_path).failures()
    assert any("Assumption 3′" in f for f in fails) and not any("not a single integrator" in f for f in fails)
    ok = load_scenario("paper-sim-px4")
    assert preflight_checks(ok, "robust", ok.initial_positions, ok.human_path).ok
    exact = ok.with_overrides({"estimation.kalman.prediction": "command",  # (26) as printed on a lag vehicle
                               "control.wander_compensation": False})
    rep = preflight_checks(exact, "robust", exact.initial_positions, exact.human_path)
    assert rep.failures() == ["scenario: own-position filter predicts with the vehicle model "
                              "((26) assumes ẋ_i = u_i; estimation.kalman.VehicleKalmanFilter)"]
    assert 'use prediction = "vehicle"' in rep.text()


def test_flight_table_is_validated():
    """At load, whatever the command: a typo in [flight] must not wait for the first flight."""
    from analysis.scenario import ScenarioError
    from flight.runtime import options_from_scenario

    s = load_scenario("paper-experiment")
    with pytest.raises(ScenarioError, match="flight.rat = 20.0: unknown key"):
        s.with_overrides({"flight.rat": 20.0})
    with pytest.raises(ScenarioError, match="flight.rate = 'fast': must be a finite number"):
        s.with_overrides({"flight.rate": "fast"})
    with pytest.raises(ScenarioError, match="flight.on_violation"):
        s.with_overrides({"flight.on_violation": "panic"})
    o = options_from_scenario(s.with_overrides({"flight.origin": [42.0, -83.0, 10.0]}), rate=10.0, altitude=None)
    assert o.rate == 10.0 and o.altitude == 2.5 and (o.origin.lat, o.origin.alt) == (42.0, 10.0)

def test_xdist_workers_get_disjoint_port_bands(monkeypatch):
    """Under pytest-xdist every worker (PYTEST_XDIST_WORKER = gwN) probes its own band of
    ports: no two workers can hand out the same vehicle port, none reaches PX4 SITL's
    14540–14549 or the kernel's ephemeral ports (32768 and up) the vehicles bind."""
    import flight_helpers

    bands = []
    for n in range(10):
        monkeypatch.setenv("PYTEST_XDIST_WORKER", f"gw{n}")
        cycle = flight_helpers._band_bases()
        bases = [next(cycle) for _ in range(flight_helpers.PORT_BAND // flight_helpers.PORT_STRIDE + 1)]
        ports = {b + k for b in bases for k in range(flight_helpers.PORT_STRIDE)}
        assert min(ports) > 14549 and max(ports) < 32768
        bands.append(ports)
    for i in range(10):
        for j in range(i):
            assert not bands[i] & bands[j], (i, j)
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw10")
    with pytest.raises(RuntimeError, match="more xdist workers than port bands"):
        flight_helpers._band_bases()
    monkeypatch.delenv("PYTEST_XDIST_WORKER")  # a run without xdist: the first band
    assert next(flight_helpers._band_bases()) == flight_helpers.PORT_LOW


def test_the_test_vehicles_geodetic_positions_agree_with_pymap3d():
    """The vehicles' closed-form NED → geodetic against pymap3d's (the library the runtime maps
    telemetry back with), from the poles to the date line, up to 10 km from home."""
    import pymap3d

    from flight.sim_vehicle import ned_to_geodetic

    rng = np.random.default_rng(3)
    for _ in range(2000):
        home = (rng.uniform(-89.5, 89.5), rng.uniform(-180.0, 180.0), rng.uniform(-100.0, 3000.0))
        n, e, d = rng.uniform(-10_000.0, 10_000.0, 3) * rng.choice([1e-3, 1.0], 3)
        lat, lon, alt = ned_to_geodetic(home, n, e, d)
        ref = pymap3d.ned2geodetic(n, e, d, *home)
        assert abs(lat - ref[0]) < 1e-10 and abs((lon - ref[1] + 180.0) % 360.0 - 180.0) < 1e-10 / max(
            math.cos(math.radians(ref[0])), 1e-3)
        assert abs(alt - ref[2]) < 1e-5  # 1e-10° is 11 µm: far below MAVLink's 1e-7° steps
