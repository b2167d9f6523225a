"""Bad input and failing vehicles: a clear error naming the vehicle and the reason, within
the configured bounds, and every other vehicle landed (or never armed).

The failing vehicle is vehicle 0 where a stage waits for everyone: the stages report the
first vehicle still failing in robot order, so on a busy machine a healthy vehicle 0 that is
merely slow would be named instead; with vehicle 0 the failing one, the short timeout under
test is the only wait, and the others get the ROOMY bounds of flight_options."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from flight_helpers import fast_configs, flight_options, fly_args, free_ports, homes_at, urls, wait_for
from pymavlink.dialects.v20 import common as mav

from analysis.scenario import load_scenario
from estimation.vehicle import VehicleModel
from flight.clock import RealClock
from flight.cli import add_fly_arguments, run_fly
from flight.leader import LeaderSpecError, parse_leader
from flight.runtime import fly


def _quiet(_s: str) -> None:
    pass


def test_unreachable_url_names_the_vehicle(scenario, fleet_factory):
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(3, base + 1, homes_at(scenario)[1:]))  # nothing sends to base
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario),
              options=flight_options(scenario, connect_timeout=1.5), echo=_quiet)
    assert res.exit_code == 3
    msg = res.outcome["message"]
    assert msg.startswith(f"vehicle 0 (udpin://127.0.0.1:{base}): connect:") and "heartbeat within 1.5 s" in msg
    assert not any(v.armed for v in fleet.vehicles)


def test_two_vehicles_sending_to_one_url_are_refused_naming_url_and_ids(scenario, fleet_factory):
    """Another program's vehicle (system 7) sends to vehicle 1's port beside it: `fly` refuses
    that URL at connect, naming it and both ids, and nothing arms."""
    base = free_ports(4)
    ours = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    stranger = fast_configs(1, base + 1, homes_at(scenario)[1:2])[0]
    stranger.system_id = 7
    theirs = fleet_factory([stranger], own_clock=RealClock())  # another program's: its own time
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario), echo=_quiet)
    assert res.exit_code == 3, res.outcome
    msg = res.outcome["message"]
    assert msg.startswith(f"vehicle 1 (udpin://127.0.0.1:{base + 1}): connect: more than one MAVLink system speaks "
                          "on this URL (system ids 2, 7)"), msg
    assert not any(v.armed for v in ours.vehicles + theirs.vehicles)


def test_a_system_id_other_than_the_expected_one_is_refused(scenario, fleet_factory):
    """Vehicle 2's port answers with system id 9 (PX4 SITL instance 2 is system 3): refused at
    connect naming the URL and both ids; flight.system_ids names the ids a team really has."""
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[2].system_id = 9
    fleet = fleet_factory(configs)
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario), echo=_quiet)
    assert res.exit_code == 3, res.outcome
    assert res.outcome["message"].startswith(f"vehicle 2 (udpin://127.0.0.1:{base + 2}): connect: system id 9 "
                                             "answered, expected 3"), res.outcome["message"]
    assert not any(v.armed for v in fleet.vehicles)
    named = fly(scenario, urls(base, 4), parse_leader(None, scenario), dry_run=True, echo=_quiet,
                options=flight_options(scenario, system_ids=[1, 2, 9, 4]))
    assert named.exit_code == 0, named.outcome


@pytest.mark.parametrize("url,rule", [("udpin://127.0.0.1:notaport", "HOST:PORT"), ("bogus://x", "schemes"),
                                      ("127.0.0.1:14540", "schemes"), ("serial://", "DEVICE")])
def test_malformed_url_is_refused_before_connecting(scenario, url, rule):
    res = fly(scenario, [url] + [f"udpin://127.0.0.1:{p}" for p in (15901, 15902, 15903)],
              parse_leader(None, scenario), options=flight_options(scenario, connect_timeout=1.0), echo=_quiet)
    assert res.exit_code == 2 and res.outcome["message"].startswith("vehicle 0: ") and rule in res.outcome["message"]


def test_never_healthy_vehicle_names_the_missing_flags(scenario, fleet_factory):
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[0].healthy = False
    fleet = fleet_factory(configs)
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario),
              options=flight_options(scenario, health_timeout=2.0), echo=_quiet)
    assert res.exit_code == 3
    msg = res.outcome["message"]
    assert msg.startswith(f"vehicle 0 (udpin://127.0.0.1:{base}): health: not healthy:") and "is_armable" in msg
    assert not any(v.armed for v in fleet.vehicles)


def test_rejected_arm_disarms_the_others(scenario, fleet_factory):
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[0].accept_arm = False
    fleet = fleet_factory(configs)
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario), echo=_quiet)
    assert res.exit_code == 3
    assert res.outcome["message"].startswith(f"vehicle 0 (udpin://127.0.0.1:{base}): arm rejected: COMMAND_DENIED")
    assert all(v["landed"] for v in res.outcome["landing"].values())
    # the armed ones are disarmed (by the runtime, else by PX4's own disarm on the ground): wait for that
    wait_for(lambda: not any(v.armed for v in fleet.vehicles), "every vehicle disarmed")
    assert all(mav.MAV_CMD_NAV_TAKEOFF not in v.commands for v in fleet.vehicles)


def test_rejected_offboard_lands_the_others(scenario, fleet_factory):
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[0].accept_offboard = False
    fleet = fleet_factory(configs)
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario), echo=_quiet)
    assert res.exit_code == 3
    assert res.outcome["message"].startswith(f"vehicle 0 (udpin://127.0.0.1:{base}): offboard start rejected")
    assert all(v["landed"] for v in res.outcome["landing"].values())
    assert all(v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and v.pos[2] > -0.05 for v in fleet.vehicles)


def test_preflight_refuses_a_scenario_failing_assumption_3(fleet_factory):
    s = load_scenario("paper-experiment")  # d_s_robust = 2.5 < d_s + 2ρ₁ = 4.78
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(s)))
    res = fly(s, urls(base, 4), parse_leader(None, s), options=flight_options(s), echo=_quiet)
    assert res.exit_code == 4 and res.outcome["stop_reason"] == "preflight"
    assert "Assumption 3" in res.outcome["message"] and "--force" in res.outcome["message"]
    assert not any(v.armed for v in fleet.vehicles)
    dry = fly(s, urls(base, 4), parse_leader(None, s), options=flight_options(s), dry_run=True, echo=_quiet)
    assert dry.exit_code == 4 and "[FAIL] scenario: robust safety distance covers the own-position error" in dry.plan


def test_dry_run_prints_the_plan_without_arming(scenario, fleet_factory, capsys, tmp_path):
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    assert run_fly(fly_args(scenario, base, 4, "--dry-run")) == 0
    out = capsys.readouterr().out
    assert "pre-flight checks:" in out and "FAIL" not in out and f"udpin://127.0.0.1:{base + 2}" in out
    assert out.rstrip().splitlines()[-1].startswith("dry run passed: 4 vehicles connected and healthy")
    # a leader file faster than the followers can keep up with (10.5 m in 3 s: 3.5 m/s) is a failing check
    jump = tmp_path / "jump.csv"
    jump.write_text("t,x,y\n0,-10,0\n3,-10,0\n6,0.5,0\n9,0.5,0\n")
    assert run_fly(fly_args(scenario, base, 4, "--dry-run", "--leader", f"trajectory:{jump}")) == 4
    printed = capsys.readouterr()
    assert "[FAIL] leader path no faster than the speed limit" in printed.out and "(3.5 m/s)" in printed.out
    assert "dry run passed" not in printed.out and "leader path no faster" in printed.err
    assert not any(v.armed for v in fleet.vehicles) and not any(v.commands.count(400) for v in fleet.vehicles)


@pytest.mark.parametrize("content, rule", [
    ("t,x,y\n0,0,0\n", "at least two rows"),
    ("t,x,y\n0,0,0\n1,nan,0\n", "finite"),
    ("t,x,y\n0,0,0\n0,1,0\n", "increase strictly"),
    ("t,x,y\n0,0\n1,1,1\n", "three"),
])
def test_malformed_leader_trajectory_is_refused_before_connecting(scenario, tmp_path, capsys, content, rule):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    parser = argparse.ArgumentParser()
    add_fly_arguments(parser)
    # The port has no vehicle: the refusal must come before any connection is tried.
    args = parser.parse_args([str(scenario.source), "--leader", f"trajectory:{f}"]
                             + ["--vehicle", "udpin://127.0.0.1:24999"] * 4)
    assert run_fly(args) == 2
    assert rule in capsys.readouterr().err


def test_bad_leader_kind_and_vehicle_count(scenario):
    with pytest.raises(LeaderSpecError, match="trajectory:FILE or vehicle:URL"):
        parse_leader("rover", scenario)
    with pytest.raises(LeaderSpecError, match="must be 'trajectory' or 'vehicle'"):
        parse_leader("boat:udpin://x", scenario)
    res = fly(scenario, ["udpin://127.0.0.1:24998"] * 3, parse_leader(None, scenario), echo=_quiet)
    assert res.exit_code == 2 and "3 --vehicle URL(s) for a scenario of 4 robots" in res.outcome["message"]


def test_different_homes_map_into_one_world_frame(scenario, fleet_factory):
    """Vehicles 40–60 m apart each start at their own local NED origin; the geodetic frame
    puts them where the homes say, and the offsets frame with the same offsets agrees."""
    base = free_ports(4)
    world = scenario.initial_positions
    # ideal vehicles: the identified model's reported-position error (σ_b ≈ 0.2 m) is not what this is about
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario), model=VehicleModel()))
    assert all(np.allclose(v.pos, 0.0) for v in fleet.vehicles)  # every local frame says (0, 0)
    geo = fly(scenario, urls(base, 4), parse_leader(None, scenario), options=flight_options(scenario),
              dry_run=True, echo=_quiet)
    np.testing.assert_allclose(geo.x_start, world, atol=0.03)  # GLOBAL_POSITION_INT carries 1e-7 deg
    off = fly(scenario, urls(base, 4), parse_leader(None, scenario),
              options=flight_options(scenario, frame="offsets", offsets=world.tolist()), dry_run=True, echo=_quiet)
    np.testing.assert_allclose(off.x_start, geo.x_start, atol=0.03)
