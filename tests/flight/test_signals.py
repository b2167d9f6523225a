"""`formsafe fly` as a process: SIGTERM and SIGHUP end a flight like Ctrl-C (every vehicle
lands, exit 143/129), the log survives a kill up to its last second, a second Ctrl-C during
the landing keeps the log, and a measured distance below d_s exits 6 with its event."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from flight_helpers import ORIGIN, ROOMY_FLAGS, WAIT, all_on_ground, fast_configs, free_ports, homes_at

from analysis.log import read_events, read_log
from analysis.report import write_run_report

# `formsafe fly` in its own process against this process's vehicles: real time on both sides
pytestmark = pytest.mark.real_time

def _fly(scenario, base: int, out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "analysis.cli", "fly", str(scenario.source), "--out", str(out),
           "--origin", f"{ORIGIN.lat},{ORIGIN.lon},{ORIGIN.alt}", "--altitude", "1.5", *ROOMY_FLAGS, *extra]
    cmd += sum((["--vehicle", f"udpin://127.0.0.1:{base + k}"] for k in range(4)), [])
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=Path(__file__).resolve().parents[2])


def _wait_for(predicate, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + WAIT
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"fly ended (exit {proc.returncode}) before {what}: {proc.stdout.read()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no {what} within {WAIT:g} s")
        time.sleep(0.05)


def _flying_steps(out: Path) -> int:
    """Chunks of the formation on disk (the log flushes at least every second)."""
    return len(list((out / "log" / "steps").glob("chunk-*.npz"))) if (out / "log" / "steps").is_dir() else 0


def _flushed_rows(out: Path) -> int:
    """Rows in the chunks on disk now (published whole: a chunk appears complete or not at all);
    how many a second holds depends on how busy the machine is, so the tests compare with this."""
    return sum(len(np.load(p)["t"]) for p in (out / "log" / "steps").glob("chunk-*.npz"))


def test_sigint_sigterm_and_sighup_reach_the_flight_loop_alike():
    """One handler for the three (analysis.signals.StopFlag): the first sets the flag the loop
    reads and fixes the exit code (128 + signum), later ones only count (they end the landing wait)."""
    from analysis.signals import StopFlag

    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)):
        with StopFlag() as stop:
            os.kill(os.getpid(), sig)
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.requested == sig and stop.count == 2 and stop.exit_code == code
    assert signal.getsignal(signal.SIGTERM) is not None  # the previous handlers are back


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143)])
def test_a_signal_mid_flight_lands_every_vehicle_and_keeps_the_log(scenario, fleet_factory, tmp_path, sig, code):
    base = free_ports(4)
    fleet = fleet_factory(fast_configs(4, base, homes_at(scenario)))
    out = tmp_path / "out"
    proc = _fly(scenario, base, out, "--duration", "60")
    _wait_for(lambda: _flying_steps(out) >= 1, proc, "a flushed chunk of the formation")
    flushed = _flushed_rows(out)
    proc.send_signal(sig)
    assert proc.wait(timeout=WAIT) == code
    text = proc.stdout.read()
    assert f"interrupted ({signal.Signals(sig).name})" in text
    assert all_on_ground(fleet)
    meta, a = read_log(out / "log")
    assert meta["outcome"]["stop_reason"] == "interrupted" and meta["outcome"]["all_landed"]
    assert len(a["t"]) >= flushed > 0  # at least what was flushed before the signal
    assert write_run_report(out).is_file()


def test_a_killed_fly_leaves_a_log_report_reads(scenario, fleet_factory, tmp_path):
    """SIGKILL: no handler runs; the log holds every whole second flushed before it."""
    base = free_ports(4)
    fleet_factory(fast_configs(4, base, homes_at(scenario)))
    out = tmp_path / "out"
    proc = _fly(scenario, base, out, "--duration", "60")
    _wait_for(lambda: _flying_steps(out) >= 2, proc, "two flushed chunks")  # read_log joins chunks
    flushed = _flushed_rows(out)
    proc.kill()
    proc.wait(timeout=WAIT)
    meta, a = read_log(out / "log")
    assert "outcome" not in meta and len(a["t"]) >= flushed
    html = write_run_report(out).read_text()
    assert "without writing its outcome" in html


def test_a_second_ctrl_c_during_the_landing_keeps_the_log(scenario, fleet_factory, tmp_path):
    base = free_ports(4)
    fleet_factory(fast_configs(4, base, homes_at(scenario), land_speed=0.3))  # a slow landing to interrupt
    out = tmp_path / "out"
    proc = _fly(scenario, base, out, "--duration", "60")
    _wait_for(lambda: _flying_steps(out) >= 1, proc, "a flushed chunk")
    flushed = _flushed_rows(out)
    proc.send_signal(signal.SIGINT)

    def landing_started() -> bool:
        try:
            return json.loads((out / "log" / "meta.json").read_text()).get("outcome", {}).get(
                "landing_state") == "in progress"
        except ValueError:
            return False
    _wait_for(landing_started, proc, "the outcome written before the landing")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=WAIT) == 130
    meta, a = read_log(out / "log")
    landing = meta["outcome"]["landing"]
    assert all(v["commanded"] for v in landing.values())  # everyone was told to land before the wait
    assert any(v.get("wait_interrupted") for v in landing.values())
    assert len(a["t"]) >= flushed > 0 and write_run_report(out).is_file()


def test_a_leader_walking_into_a_robot_exits_6_with_the_event(scenario, fleet_factory, tmp_path):
    """The leader walks at 1.5 m/s straight at robot 0's start (8.4 m away, 20° east of north) and
    on: the measured distance drops below d_s (whatever failsafe the estimates trigger on the way:
    a hold only leaves the robot in the way), the event is logged, every vehicle lands and the
    flight exits 6 (--force: the path takes the goals out of the law's disc, which the pre-flight
    refuses).  Vehicle 0 cannot get out of the way (PX4's speed limit 0.05 m/s, no wander): where
    the others would have dodged depends on how fast a busy machine runs the loop, and the hold
    (7 s) outlasts the leader's passage.  At 3 m/s a loop starved for 0.77 s (beside mutation
    testing on 2 cores) crossed the 1.25 m tracking band between two ticks: the first tick saw the
    estimate already deeper than the band, the documented stop (exit 3) came before any distance
    below d_s; at 1.5 m/s the band takes 0.83 s to cross."""
    from estimation.vehicle import VehicleModel

    base = free_ports(4)
    configs = fast_configs(4, base, homes_at(scenario))
    configs[0].max_speed, configs[0].model = 0.05, VehicleModel()
    fleet = fleet_factory(configs)
    traj = tmp_path / "run.csv"
    x0, robot0 = np.array([-10.0, 0.0]), scenario.initial_positions[0]
    far = x0 + 2.5 * (robot0 - x0)  # through robot 0's start and beyond, 21 m in 14 s
    traj.write_text(f"t,x,y\n0,{x0[0]},{x0[1]}\n1,{x0[0]},{x0[1]}\n15,{far[0]:.3f},{far[1]:.3f}\n")
    out = tmp_path / "out"
    proc = _fly(scenario, base, out, "--duration", "16", "--leader", f"trajectory:{traj}", "--force",
                "--set", "flight.hold_time=7")
    code, text = proc.wait(timeout=WAIT), proc.stdout.read()
    assert code == 6, text
    assert "SAFETY DISTANCE VIOLATED" in text
    events = read_events(out / "log")
    v = next(e for e in events if e["event"] == "violation")
    assert v["kind"] == "robot-human" and v["worst"] < scenario.get("barrier.d_s")
    meta, _ = read_log(out / "log")
    assert meta["outcome"]["safe"] is False and meta["outcome"]["all_landed"]
    assert all_on_ground(fleet)
