"""The compiled blocks of `analysis.fastloop` against the general loop of `analysis.simulate`:
every logged array bit for bit, the outcome, the metrics and the events, on runs that stay in the
blocks and on runs where the general loop must take samples over (a stiff substep, the estimates
leaving the barriers' domain, true safety violations), and the set-ups that must not use them.

The reference is the general loop, which the rest of the suite pins against the paper."""

from __future__ import annotations

import numpy as np
import pytest

import analysis.fastloop as fastloop
from analysis.log import read_events, read_log
from analysis.scenario import load_scenario
from analysis.simulate import Sensors, simulate
from analysis.stack import ControlStack
from estimation.vehicle import VehicleDynamics

TIGHT = {"noise.sigma_x2": 0.3, "noise.sigma_y2": 0.3, "barrier.R_z": 3.0,
         "robots.offsets": [[0.0, 2.3], [-2.3, 0.0], [0.0, -2.3], [2.3, 0.0]],
         "robots.initial": [[0.0, 2.6], [-2.6, 0.0], [0.0, -2.6], [2.6, 0.0]]}


@pytest.fixture
def blocks(monkeypatch):
    """Counts the compiled blocks a run used and the samples they left to the general loop."""
    seen = {"blocks": 0, "handed_over": 0}
    run = fastloop.CompiledBlocks.run

    def counted(self, k0, k1):
        out = run(self, k0, k1)
        seen["blocks"] += 1
        seen["handed_over"] += out[1] == fastloop.MEASURED
        return out

    monkeypatch.setattr(fastloop.CompiledBlocks, "run", counted)
    return seen


def _same_run(a, b) -> None:
    assert sorted(a.arrays) == sorted(b.arrays)
    for key in a.arrays:
        assert a.arrays[key].dtype == b.arrays[key].dtype, key
        assert np.array_equal(a.arrays[key], b.arrays[key], equal_nan=True), key
    strip = lambda d: {k: v for k, v in d.items() if "wall" not in k and k != "real_time_factor"}  # noqa: E731
    assert repr(strip(a.outcome)) == repr(strip(b.outcome))
    assert repr(strip(a.metrics)) == repr(strip(b.metrics))


CASES = [
    ("paper-sim-consistent", {"duration": 60.0}, "robust", {}, 1),
    ("paper-sim-consistent", {"duration": 30.0, "noise.dropout": 0.3}, "robust", {}, 2),
    ("paper-sim", {"duration": 30.0}, "robust", {}, 3),
    ("paper-sim-consistent", {"duration": 30.0}, "robust", {"own": "kalman-q"}, 4),
    ("paper-sim-consistent", {"duration": 30.0, "robots.max_speed": 0.6}, "robust", {}, 5),
    ("paper-sim-consistent", {"duration": 30.0}, "nominal", {"own": "kalman", "human": "active-passive"}, 6),
]


@pytest.mark.parametrize("name, overrides, law, estimators, seed", CASES)
def test_compiled_blocks_give_the_general_loops_numbers(name, overrides, law, estimators, seed, blocks):
    s = load_scenario(name, overrides)
    general = simulate(s, law=law, seed=seed, compiled=False, **estimators)
    assert blocks["blocks"] == 0
    fast = simulate(s, law=law, seed=seed, **estimators)
    assert blocks["blocks"] >= general.metrics["steps"] // fastloop.BLOCK and blocks["handed_over"] == 0
    _same_run(general, fast)


@pytest.mark.parametrize("overrides, law, estimators, seed, stop", [
    ({"duration": 40.0, "robots.max_speed": 0.3}, "robust", {}, 1, "stiff"),
    ({"duration": 40.0, "robots.max_speed": 0.2}, "robust", {}, 3, "barrier_domain"),
    ({"duration": 40.0, **TIGHT}, "nominal", {"own": "kalman", "human": "active-passive"}, 1, "barrier_domain"),
])
def test_samples_the_general_loop_must_judge_are_handed_over(overrides, law, estimators, seed, stop, blocks, tmp_path):
    """Stiff, out of the domain, true violations: the block stops at the measured sample, the
    general loop integrates it (and stops, or records the episode), the blocks take over again."""
    s = load_scenario("paper-sim-consistent", overrides)
    general = simulate(s, law=law, seed=seed, compiled=False, out_dir=tmp_path / "general", **estimators)
    fast = simulate(s, law=law, seed=seed, out_dir=tmp_path / "fast", **estimators)
    assert blocks["handed_over"] >= 1 and fast.outcome["stop_reason"] == stop
    _same_run(general, fast)
    events = [read_events(tmp_path / w / "log") for w in ("general", "fast")]
    assert events[0] == events[1] and (law != "nominal" or events[0])  # the tight nominal run has violations
    on_disk = [read_log(tmp_path / w / "log")[1] for w in ("general", "fast")]
    assert sorted(on_disk[0]) == sorted(on_disk[1])
    assert all(np.array_equal(on_disk[0][k], on_disk[1][k], equal_nan=True) for k in on_disk[0])


def test_violations_recorded_inside_a_run_match(blocks):
    """Episodes of true violations (robots 2.3 m from the human under the nominal law with noisy
    estimates): the same episodes, and the blocks resume after each."""
    s = load_scenario("paper-sim-consistent", {"duration": 40.0, **TIGHT})
    general = simulate(s, law="nominal", seed=1, compiled=False, own="kalman", human="active-passive")
    fast = simulate(s, law="nominal", seed=1, own="kalman", human="active-passive")
    assert general.outcome["violations"] >= 3 and blocks["handed_over"] > general.outcome["violations"] // 2
    assert blocks["blocks"] > blocks["handed_over"] - 1
    _same_run(general, fast)


def _eligible(name: str, law: str, overrides: dict | None = None, **estimators) -> bool:
    s = load_scenario(name, overrides or {})
    stack = ControlStack(s, law, estimators.get("own"), estimators.get("human"))
    vehicles = VehicleDynamics(s.vehicle, s.initial_positions, np.random.default_rng(0))
    return fastloop.eligible(s, stack, Sensors(s, stack.noise_free), vehicles)


def test_only_the_set_ups_the_blocks_reproduce_use_them():
    assert _eligible("paper-sim-consistent", "robust")
    assert _eligible("paper-sim-consistent", "nominal", own="kalman", human="active-passive")
    assert not _eligible("paper-sim-consistent", "nominal")  # perfect knowledge: no estimators to run
    assert not _eligible("paper-sim-consistent", "robust+qp")  # the QP filter
    assert not _eligible("paper-sim-px4", "robust")  # a lag vehicle, the vehicle filter, prediction
    assert not _eligible("paper-sim-consistent", "robust", human="set-membership")
    assert not _eligible("paper-sim-consistent", "robust", human="lowpass")


def test_ctrl_c_between_blocks_ends_the_run_as_interrupted_with_every_logged_step(tmp_path, monkeypatch):
    """A Ctrl-C that surfaces from a compiled block (wrapped in a SystemError, as Numba hands it
    back) ends the run as Ctrl-C: exit 130, the blocks before it logged and counted."""
    run, calls = fastloop.CompiledBlocks.run, {"n": 0}

    def then_ctrl_c(self, k0, k1):
        calls["n"] += 1
        if calls["n"] == 3:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as ki:
                raise SystemError("<built-in function> returned a result with an exception set") from ki
        return run(self, k0, k1)

    monkeypatch.setattr(fastloop.CompiledBlocks, "run", then_ctrl_c)
    r = simulate(load_scenario("paper-sim-consistent", {"duration": 20.0}), law="robust", out_dir=tmp_path)
    assert r.outcome["stop_reason"] == "interrupted" and r.outcome["exit_code"] == 130
    _, arrays = read_log(tmp_path / "log")
    assert len(arrays["t"]) == r.outcome["steps"] == 1 + 2 * fastloop.BLOCK
