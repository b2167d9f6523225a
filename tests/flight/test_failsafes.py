"""The failsafes the README's "Failsafes" table promises, each flown on the project's simulated
PX4 vehicles through real MAVSDK: what ends the flight, the exit code, the message, what the
log holds and where the vehicles end up (landed, disarmed).  Faults are injected where a
pilot's flight would meet them: a vehicle moved out of W_c, a human measurement on top of a
robot, a control step that raises, a command with a NaN, a vehicle that lands too slowly,
Ctrl-C; the rest of the stack is the one `formsafe fly` runs."""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
from flight_helpers import (all_on_ground, fast_configs, flight_options, fly_args, free_ports,
                            homes_at, on_ground, urls, wait_for)
from pymavlink.dialects.v20 import common as mav

from analysis.log import read_events, read_log
from analysis.stack import ControlStack
from flight.cli import run_fly
from flight.leader import parse_leader
from flight.runtime import PHASE_FORMATION, PHASE_HOLD, fly
from flight.sim_vehicle import MAIN_AUTO, SUB_AUTO_LAND


def _quiet(_s: str) -> None:
    pass


def _landed_and_disarmed(fleet, skip=()) -> None:
    """Every vehicle (but `skip`) on the ground and disarmed: PX4 disarms after touchdown."""
    wait_for(lambda: all_on_ground(fleet, skip) and not any(v.armed for i, v in enumerate(fleet.vehicles)
                                                              if i not in skip), "touchdown and disarm")


def _when_flying(out, action) -> threading.Thread:
    """Run action() once the formation's first second is on disk (the log flushes every second)."""
    def run() -> None:
        wait_for(lambda: any((out / "log" / "steps").glob("chunk-*.npz")), "the formation's first flushed second")
        action()
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _hold_rows_end_by_hold_time(a: dict, fs_t: float, hold_time: float) -> np.ndarray:
    """The HOLD rows: all after the failsafe, before its end, with a zero (brake) command."""
    hold = a["phase"] == PHASE_HOLD
    assert hold.any()
    assert np.all(a["t"][hold] >= fs_t) and np.all(a["t"][hold] < fs_t + hold_time)
    assert np.all(a["u_cmd"][hold] == 0.0) and np.all(a["phase"][a["t"] < fs_t] == PHASE_FORMATION)
    return hold


# --- leaving W_c ----------------------------------------------------------------------------------------
def _leave_w_c(scenario, fleet, vehicle: int) -> float:
    """Move the vehicle (in the air, in offboard) 0.5 m beyond R0 on its ray from x0; its radius."""
    x0, R0 = np.asarray(scenario.get("workspace.x0"), float), scenario.get("workspace.R0")
    start = scenario.initial_positions[vehicle]  # the vehicle's home is here: its NED origin
    ray = (start - x0) / np.linalg.norm(start - x0)
    out = x0 + (R0 + 0.5) * ray
    v = fleet[vehicle]
    with v.lock:
        v.place((out[1] - start[1], out[0] - start[0], v.pos[2]))  # NED: north, east, down
    return float(np.linalg.norm(out - x0))


@pytest.mark.parametrize("action", ["hold", "land"])
def test_leaving_w_c_holds_or_lands_the_others_and_exits_6(scenario, fleet_factory, tmp_path, capsys, action):
    """README: a vehicle's telemetry position leaving W_c (‖x − x0‖ ≥ R0) is a failsafe, the
    others hold (default) or land at once (--failsafe land), then all land; exit 3, and 6
    because leaving W_c is a violation (6 wins; the event is in events.jsonl)."""
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    out = tmp_path / "out"
    hold_time = 1.0
    extra = ["--failsafe", action] if action == "land" else []
    args = fly_args(scenario, base, 4, "--out", str(out), "--duration", "60", "--set",
                    f"flight.hold_time={hold_time}", *extra)
    radius = {}
    _when_flying(out, lambda: radius.setdefault(3, _leave_w_c(scenario, fleet, 3)))
    assert run_fly(args) == 6
    err = capsys.readouterr().err
    R0 = scenario.get("workspace.R0")
    assert f"left W_c: vehicle 3 (udpin://127.0.0.1:{base + 3}): ‖x − x0‖ = " in err and f"≥ R0 = {R0}" in err
    meta, a = read_log(out / "log")
    fs = meta["outcome"]["failsafe"]
    assert fs["reason"] == "left_workspace" and fs["vehicle"] == 3 and meta["outcome"]["safe"] is False
    reported = float(fs["message"].split("= ")[1].split(" m")[0])
    # the first telemetry radius at or beyond R0: the failsafe tick's, every tick before it inside W_c
    # (how far beyond the placed 0.5 m it is depends on how long the vehicle flew on before the next
    # tick read it: PX4's reported position follows a jump with a lag, a busy machine adds to it)
    x0 = np.asarray(scenario.get("workspace.x0"), float)
    r = np.linalg.norm(a["x_meas"] - x0, axis=2)
    [k] = np.flatnonzero(a["t"] == fs["t"])
    assert np.all(r[:k] < R0) and r[k, 3] >= R0 and reported == pytest.approx(r[k, 3], abs=0.005)
    assert radius[3] > R0
    ev = [e for e in read_events(out / "log") if e["event"] == "violation" and e["kind"] == "workspace"]
    assert ev and 3 in ev[0]["robots"]
    if action == "hold":
        _hold_rows_end_by_hold_time(a, fs["t"], hold_time)
    else:  # land at once: one braked step decides that nobody must back away from the human first
        hold = a["phase"] == PHASE_HOLD
        assert hold.sum() == 1 and a["t"][hold][0] == fs["t"] and np.all(a["u_cmd"][hold] == 0.0)
        assert not a["retreat"].any()
    assert meta["outcome"]["all_landed"]
    _landed_and_disarmed(fleet)


# --- the estimates leave the barriers' domain mid-flight --------------------------------------------------
def test_estimates_leaving_the_domain_mid_flight_exit_3_naming_robot_and_constraint(scenario, fleet_factory,
                                                                                      tmp_path):
    """The human's measurement put 0.5 m east of robot 0's (a sensor fault): the estimate is
    deep inside robot 0's robust disc around the human, where (10) is undefined; the flight
    stops (exit 3) with the robot, the constraint and both numbers, holds and lands."""
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    seen = {"k": 0}

    def fault(t, z_own, z_hp, z_hv):
        seen["k"] += 1
        if seen["k"] < 10:
            return z_own, z_hp, z_hv
        seen.setdefault("t", t)
        return z_own, np.broadcast_to(z_own[0] + [0.5, 0.0], z_hp.shape).copy(), z_hv

    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), measurement_hook=fault, echo=_quiet,
              options=flight_options(scenario, duration=60.0), out_dir=tmp_path / "out")
    assert res.exit_code == 3, res.outcome
    fs = res.outcome["failsafe"]
    assert fs["reason"] == "barrier_domain" and fs["vehicle"] == 0 and fs["t"] == seen["t"]
    d_s_h = scenario.law_params("robust").d_s_h
    msg = fs["message"]
    assert msg.startswith("estimates left the barriers' domain: robot 0 and human: ")
    assert f"vs limit {d_s_h:.6g}" in msg and "(estimated); the measured positions give 0.5" in msg
    assert "outside it too" in msg  # the faulty measurement itself is inside the disc
    meta, a = read_log(tmp_path / "out" / "log")
    assert meta["outcome"]["failsafe"]["message"] == msg
    last = a["phase"] == PHASE_FORMATION
    assert a["t"][last].max() == fs["t"] and np.all(a["u_cmd"][a["t"] == fs["t"]] == 0.0)  # braked at once
    # the human's measurement stays 0.5 m from robot 0: the failsafe backs robot 0 away from it for the
    # hold and as long again (it follows the robot), the others brake and hold
    hold = a["phase"] == PHASE_HOLD
    assert np.all(a["retreat"][hold, 0]) and not a["retreat"][:, 1:].any()
    np.testing.assert_allclose(np.linalg.norm(a["u_cmd"][hold, 0], axis=1), scenario.get("flight.max_speed"))
    np.testing.assert_allclose(a["u_cmd"][hold, 0], np.broadcast_to([-1.5, 0.0], a["u_cmd"][hold, 0].shape),
                               atol=1e-12)  # west, away from a measurement put east of it
    assert np.all(a["u_cmd"][hold][:, 1:] == 0.0) and np.all(a["t"][hold] < fs["t"] + 2 * 1.0 + 1e-9)
    assert a["t"][hold].max() >= fs["t"] + 1.0  # a retreat does not end with the hold time
    assert res.outcome["all_landed"]
    _landed_and_disarmed(fleet)


# --- a failed control step ---------------------------------------------------------------------------------
def test_a_failed_control_step_brakes_holds_and_lands(scenario, fleet_factory, monkeypatch, tmp_path):
    """README: "the control step fails": the same reaction as a domain error; the message
    carries the exception.  The 15th evaluation of the real stack raises what a numerical
    routine raises when it breaks."""
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    real, calls = ControlStack.command, {"n": 0}

    def breaks(self, tau=0.0):
        calls["n"] += 1
        if calls["n"] == 15:
            raise np.linalg.LinAlgError("SVD did not converge")
        return real(self, tau)

    monkeypatch.setattr(ControlStack, "command", breaks)
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), echo=_quiet,
              options=flight_options(scenario, duration=60.0), out_dir=tmp_path / "out")
    assert res.exit_code == 3, res.outcome
    fs = res.outcome["failsafe"]
    assert fs == {**fs, "reason": "control_error", "vehicle": None,
                  "message": "control step failed: LinAlgError: SVD did not converge"}
    a = res.arrays
    assert (a["phase"] == PHASE_FORMATION).sum() == 15 and calls["n"] == 15  # no step after the failure
    assert np.all(a["u_cmd"][14] == 0.0) and np.all(np.isnan(a["u_law"][14]))
    # metrics.json is JSON (no NaN from the failed step's missing estimate), the 14 steps before it kept
    import json

    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"metrics.json holds {c}"))
    before = np.linalg.norm(a["x_true"][:14] - a["x_hat"][:14], axis=-1).max()
    assert np.isfinite(before) and metrics["max_own_estimate_telemetry_difference"] == before
    _hold_rows_end_by_hold_time(a, fs["t"], 1.0)
    assert res.outcome["all_landed"]
    _landed_and_disarmed(fleet)


# --- command replacement logging --------------------------------------------------------------------------
def test_replaced_and_saturated_commands_are_logged(scenario, fleet_factory, monkeypatch):
    """README: a non-finite command is replaced by a brake, logged as command_replaced; a
    setpoint is never NaN/inf and always within the speed limit.  Every 4th evaluation puts
    a NaN into robot 1's command, every 4th (shifted) multiplies robot 2's by 100: the log
    marks exactly those rows (replaced, resp. saturated at the limit), the vehicles never see
    a non-finite setpoint."""
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    real, calls = ControlStack.command, {"n": 0}

    def faulty(self, tau=0.0):
        out = real(self, tau)
        k, calls["n"] = calls["n"], calls["n"] + 1
        if k % 4 == 1:
            out.u_cmd = out.u_cmd.copy()
            out.u_cmd[1, 0] = np.nan
        if k % 4 == 3:
            out.u_cmd = out.u_cmd.copy()
            out.u_cmd[2] = 100.0 * out.u_cmd[2] + [100.0, 0.0]  # far beyond the limit, whatever u was
        return out

    monkeypatch.setattr(ControlStack, "command", faulty)
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), echo=_quiet,
              options=flight_options(scenario, duration=2.0))
    assert res.exit_code == 0, res.outcome
    a = res.arrays
    k = np.arange(len(a["t"]))
    assert len(k) == calls["n"] >= 8
    np.testing.assert_array_equal(a["command_replaced"][:, 1], k % 4 == 1)
    assert not a["command_replaced"][:, [0, 2, 3]].any()
    assert np.all(a["u_cmd"][k % 4 == 1, 1] == 0.0)  # the brake
    limit = scenario.get("flight.max_speed")
    assert np.all(a["saturated"][k % 4 == 3, 2])
    np.testing.assert_allclose(np.linalg.norm(a["u_cmd"][k % 4 == 3, 2], axis=1), limit, rtol=1e-12)
    assert np.all(np.isfinite(a["u_cmd"])) and np.all(np.linalg.norm(a["u_cmd"], axis=-1) <= limit * (1 + 1e-12))
    assert np.all(a["setpoint_sent"])
    assert all(v.nonfinite_setpoints == 0 for v in fleet.vehicles)
    _landed_and_disarmed(fleet)


# --- exit 5: landing not confirmed ------------------------------------------------------------------------
@pytest.mark.real_time  # land_timeout is real time: on the lockstep clock's free-running 4× the wander lands it
def test_a_landing_not_confirmed_in_time_exits_5(scenario, fleet_factory, tmp_path, capsys):
    """Vehicle 1 descends at 2 cm/s (75 s from 1.5 m) against a land_timeout of 3 s: the
    flight completed, but its landing is not confirmed, exit 5; it was commanded to land
    (PX4's AUTO.LAND, still descending) and the others touch down and disarm."""
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[1].land_speed = 0.02
    fleet = fleet_factory(configs)
    out = tmp_path / "out"
    assert run_fly(fly_args(scenario, base, 4, "--out", str(out), "--duration", "1", "--set",
                            "flight.land_timeout=3")) == 5
    printed = capsys.readouterr()
    assert "vehicle 1 NOT confirmed" in printed.out
    meta, _ = read_log(out / "log")
    o = meta["outcome"]
    assert o["completed"] and o["stop_reason"] == "duration" and not o["all_landed"]
    assert o["landing"]["vehicle 1"]["commanded"] and not o["landing"]["vehicle 1"]["landed"]
    v1 = fleet[1]
    assert (v1.main_mode, v1.sub_mode) == (MAIN_AUTO, SUB_AUTO_LAND) and not on_ground(v1) and v1.armed
    _landed_and_disarmed(fleet, skip=(1,))


# --- Ctrl-C ------------------------------------------------------------------------------------------------
def test_ctrl_c_mid_flight_lands_every_vehicle_and_exits_130(scenario, fleet_factory, tmp_path):
    """SIGINT (Ctrl-C) to the flying process at the 10th step: the loop ends at its next
    tick, every vehicle lands, the log's outcome says interrupted, exit 130."""
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    steps = []

    def ctrl_c(t, z_own, z_hp, z_hv):
        steps.append(t)
        if len(steps) == 10:
            os.kill(os.getpid(), signal.SIGINT)
        return z_own, z_hp, z_hv

    said = []
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), measurement_hook=ctrl_c, echo=said.append,
              options=flight_options(scenario, duration=60.0), out_dir=tmp_path / "out")
    assert res.exit_code == 130, res.outcome
    assert "interrupted (Ctrl-C): landing every vehicle" in said
    meta, a = read_log(tmp_path / "out" / "log")
    o = meta["outcome"]
    assert o["stop_reason"] == "interrupted" and not o["completed"] and o["all_landed"] and "failsafe" not in o
    assert o["message"] == "interrupted (Ctrl-C); every vehicle was commanded to land"
    assert len(a["t"]) == len(steps) == 10  # the tick after the signal flew no step
    assert all(v["commanded"] for v in o["landing"].values())
    _landed_and_disarmed(fleet)


@pytest.mark.real_time  # a signal racing the take-off requests' real-time answers
def test_ctrl_c_during_take_off_lands_every_vehicle_and_exits_130(scenario, fleet_factory):
    """Before the formation a signal cuts the stage short: every vehicle is told to land.  The
    signal comes as the first take-off command arrives, while the take-off requests are still
    under way (the vehicles climb at once but answer 0.3 s later) and telemetry still says "on
    the ground" (the landed state every 5 s, as a loaded link delivers it late): a vehicle
    asked to take off is landed, not disarmed (PX4 refuses to disarm a vehicle in the air,
    which would then hover at the take-off altitude)."""
    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario), max_climb=0.3, ack_delay=0.3)  # a slow climb to interrupt
    for c in configs:
        c.rates["EXTENDED_SYS_STATE"] = 0.2
    fleet = fleet_factory(configs)

    def interrupt() -> None:
        wait_for(lambda: any(mav.MAV_CMD_NAV_TAKEOFF in v.commands for v in fleet.vehicles), "a take-off command")
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt, daemon=True).start()
    res = fly(scenario, urls(base, 4), parse_leader(None, scenario), echo=_quiet,
              options=flight_options(scenario, duration=60.0))
    assert res.exit_code == 130, res.outcome
    assert res.outcome["message"] == "interrupted (Ctrl-C) during arming/take-off"
    assert all(v["commanded"] and v["landed"] for v in res.outcome["landing"].values()), res.outcome["landing"]
    assert not any(v.in_offboard for v in fleet.vehicles)
    _landed_and_disarmed(fleet)


# --- --force -----------------------------------------------------------------------------------------------
def test_force_flies_a_scenario_failing_a_preflight_check(scenario, fleet_factory, tmp_path, capsys):
    """d_s_robust = 5 m < d_s + 2ρ₁ + 2ρ_track = 6.29 m fails Assumption 3′ and nothing else:
    without --force nothing arms (exit 4, the check named); with --force the flight flies,
    lands, and its log records the failed check it flew with."""
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    weak = ("--set", "barrier.d_s_robust=5.0", "--duration", "1")
    assert run_fly(fly_args(scenario, base, 4, *weak)) == 4
    err = capsys.readouterr().err
    assert err.count("pre-flight checks failed") == 1 and "Assumption 3′" in err and "--force" in err, err
    assert not any(v.armed for v in fleet.vehicles) and all(v.commands.count(400) == 0 for v in fleet.vehicles)
    out = tmp_path / "out"
    assert run_fly(fly_args(scenario, base, 4, *weak, "--force", "--out", str(out))) == 0
    printed = capsys.readouterr().out
    assert "[FAIL] scenario: robust safety distance covers the estimation error and the tracking lag" in printed
    meta, a = read_log(out / "log")
    failed = [c["name"] for c in meta["preflight"] if not c["ok"]]
    assert len(failed) == 1 and "Assumption 3′" in failed[0]
    assert meta["outcome"]["completed"] and meta["outcome"]["all_landed"] and len(a["t"]) > 0
    assert all(v.commands.count(400) >= 1 for v in fleet.vehicles)  # armed this time
    _landed_and_disarmed(fleet)


# --- a human inside a robot's safety distance: the failsafe backs the robot away ------------------------
def test_the_failsafe_backs_a_robot_away_from_a_human_inside_its_safety_distance(scenario, fleet_factory, tmp_path):
    """The leader runs at 4.2 m/s at robot 0 and stops 1 m short of robot 0's start, while robot 0 is
    held up (PX4's speed limit 0.05 m/s) until t = 3.5 s: the failsafe (the estimates leave the
    barriers' domain, or the violation) brakes the others, and robot 0, with the human inside the
    law's robust distance d_s_h, is sent straight away from the human's measurement at the speed
    limit until it is outside d_s_h, then holds; everyone lands and disarms.  The records: every
    step below d_s counts, the failsafe's too; metrics.json is JSON (no NaN); disarmed is PX4's."""
    import json

    from estimation.vehicle import VehicleModel

    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[0].model = VehicleModel()  # no wander: robot 0 is where the leader's path expects it at the start
    fleet = fleet_factory(configs)
    start, human0 = scenario.initial_positions[0], np.array([-10.0, 0.0])
    stop = start - 1.0 * (start - human0) / np.linalg.norm(start - human0)
    traj = tmp_path / "run.csv"
    traj.write_text(f"t,x,y\n0,{human0[0]},{human0[1]}\n1,{human0[0]},{human0[1]}\n3,{stop[0]:.4f},{stop[1]:.4f}\n"
                    f"60,{stop[0]:.4f},{stop[1]:.4f}\n")

    def held_up_until_3_5_s(t, z_own, z_hp, z_hv):
        fleet[0].cfg.max_speed = 0.05 if t < 3.5 else 5.0
        return z_own, z_hp, z_hv

    limit, hold_time = scenario.get("flight.max_speed"), 6.0
    res = fly(scenario, urls(base, 4), parse_leader(f"trajectory:{traj}", scenario), force=True, echo=_quiet,
              measurement_hook=held_up_until_3_5_s, out_dir=tmp_path / "out",
              options=flight_options(scenario, duration=60.0, hold_time=hold_time, on_violation="hold"))
    assert res.exit_code == 6, res.outcome  # a distance fell below d_s
    fs = res.outcome["failsafe"]
    # whichever the runtime sees first: the estimates leaving the domain, the violation, or a guarantee's
    # assumption broken as the human walks in (runtime assurance, met as on_violation says)
    assert fs["reason"] in ("barrier_domain", "violation", "assumption")
    assert fs["vehicle"] == 0 or fs["reason"] == "assumption"
    meta, a = read_log(tmp_path / "out" / "log")
    hold = a["phase"] == PHASE_HOLD
    away = a["x_true"][:, 0] - a["human_true"]
    dist = np.linalg.norm(away, axis=1)
    d_s_h = scenario.law_params("robust").d_s_h
    back = hold & a["retreat"][:, 0]
    assert back.any() and not a["retreat"][:, 1:].any() and not a["retreat"][~hold].any()
    # at the speed limit, straight away from the human (its measurement is within ±Δ_p = 0.05 m of the truth)
    np.testing.assert_allclose(np.linalg.norm(a["u_cmd"][back, 0], axis=1), limit, rtol=1e-12)
    cos = np.sum(a["u_cmd"][back, 0] * away[back], axis=1) / (limit * dist[back])
    assert cos.min() > 0.98
    assert np.all(a["u_cmd"][hold][:, 1:] == 0.0)  # the others brake and hold
    # inside d_s_h (by more than the measurement's error) it retreats, and it retreats until it is outside
    assert np.all(a["retreat"][hold & (dist < d_s_h - 0.1), 0])
    held = hold & ~a["retreat"][:, 0] & (a["t"] > a["t"][back].max())
    assert held.any() and np.all(a["u_cmd"][held, 0] == 0.0) and dist[held].min() > d_s_h - 0.1
    assert dist[hold].min() < scenario.get("barrier.d_s")  # the human did reach it: the failsafe phase is unsafe
    # the records: every step below d_s counts, whatever the phase
    below = ((a["min_dist_human"] < scenario.get("barrier.d_s")) | (a["min_dist_robot"] < scenario.get("barrier.d_s")))
    text = (tmp_path / "out" / "metrics.json").read_text()
    metrics = json.loads(text, parse_constant=lambda c: pytest.fail(f"metrics.json holds {c}"))
    assert metrics["safety_violations"] == int(below.any(axis=1).sum()) > int(below[~hold].any(axis=1).sum())
    assert meta["outcome"]["all_landed"]
    for name, v in meta["outcome"]["landing"].items():
        assert v["landed"] and v["disarmed"] and v["time_to_disarm"] >= v["time_to_land"], (name, v)
    _landed_and_disarmed(fleet)
