"""A [qp] choice given a table or a list by --set (`qp.mode.x=1` makes mode a table): exit 2
naming the --set and the allowed values, whatever the law (the table is checked at load)."""

from __future__ import annotations

import pytest

from analysis.cli import main

EXIT_BAD_INPUT = 2


@pytest.mark.parametrize("setting, allowed", [
    ("qp.mode.x=1", "centralized, decentralized"),
    ("qp.backend.x=1", "exact, osqp, cvxpy"),
    ("qp.fallback=[1, 2]", "must be one of"),
    ("qp.mode=7", "centralized, decentralized"),
])
@pytest.mark.parametrize("law", ["robust", "robust+qp"])
def test_a_qp_choice_that_is_not_a_name_is_refused_by_its_set(tmp_path, capsys, setting, allowed, law):
    code = main(["simulate", "paper-sim-consistent", "--law", law, "--set", "duration=1", "--set", setting,
                 "--no-progress", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT
    assert f"--set {setting.split('=')[0]}=" in err and allowed in err
    assert "unhashable" not in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
