"""`formsafe campaign` bad input: refused before any trial runs, with a message naming it."""

from __future__ import annotations

import socket

import pytest

from analysis.campaign.cli import main

BASE = ["paper-sim-consistent", "--trials", "2", "--set", "duration=1", "--workers", "0", "--no-progress",
        "--own-estimator", "measurement", "--estimator", "measurement"]


@pytest.mark.parametrize("extra, words", [
    (["--sweep", "noise.delta_q=0.1,0.2"], ["noise.delta_q", "unknown key"]),
    (["--sweep", "noise.sigma_x2=0.1,-1"], ["noise.sigma_x2", "-1", "0 ≤ σ²"]),
    (["--sweep", "barrier.R_z=5,20"], ["barrier.R_z", "R_s"]),
    (["--laws", "nominal,fastest"], ["fastest", "must be one of"]),
    (["--set", "dt=-0.1"], ["dt", "-0.1"]),
])
def test_bad_input_is_refused_before_any_trial(tmp_path, capsys, extra, words):
    out = tmp_path / "c"
    assert main([*BASE, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("formsafe campaign: error:")
    assert all(w in err for w in words), err
    assert not out.exists()  # nothing ran, nothing was written


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "c"
    addr = f"tcp://127.0.0.1:{_free_port()}"
    base = [a for a in BASE if a not in ("--workers", "0")]
    assert main([*base, "--out", str(out), "--scheduler", addr, "--scheduler-timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert f"--scheduler {addr}: no Dask scheduler answered within 1 s" in err
    assert not out.exists()


def test_workers_and_scheduler_exclude_each_other(tmp_path, capsys):
    assert main([*BASE, "--out", str(tmp_path / "c"), "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert "exclude each other" in capsys.readouterr().err
