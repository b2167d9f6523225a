"""The command line's promises beyond the happy path: --help on every subcommand names every option
and exits 0; an unexpected exception anywhere is exit 1 with a message that says it is a bug."""

from __future__ import annotations

import argparse

import pytest

import analysis.cli as cli

NAMES = [c[0] for c in cli.commands()]


def test_every_command_is_listed():
    assert {"simulate", "scenarios", "demo", "report", "compare", "certify", "campaign", "identify", "predict",
            "fly", "sim-vehicles", "px4-homes"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_help_exits_0_and_names_every_option(name, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([name, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: formsafe {name}")
    assert "Exit codes" in text
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    options = [s for a in sub._actions for s in a.option_strings]
    assert options, name
    for opt in options:
        assert opt in text, (name, opt)


def test_an_internal_error_is_exit_1_with_a_message(monkeypatch, capsys):
    """A bug deep in a command (here the preset listing of `formsafe scenarios`) ends in exit 1,
    the documented code, naming the command and the exception, not in an uncaught traceback exit."""
    def broken():
        raise RuntimeError("injected failure")

    monkeypatch.setattr(cli, "preset_names", broken)
    assert cli.main(["scenarios"]) == cli.EXIT_INTERNAL == 1
    err = capsys.readouterr().err
    assert "formsafe scenarios: internal error: RuntimeError: injected failure" in err
    assert "a bug" in err and "Traceback" in err   # the traceback is kept for the bug report


def test_bad_input_is_still_exit_2_not_1(capsys):
    assert cli.main(["simulate", "no-such-preset", "--out", "o"]) == cli.EXIT_INPUT
    assert "no such file and no such preset" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["sim-vehicles", "2", "--duration", "-5"], "--duration -5.0: must be a positive number of seconds"),
    (["sim-vehicles", "0"], "need at least one vehicle"),
    (["simulate", "paper-sim", "--set", "qp.mode=centralized", "--set", "qp.mode.x=1", "--out", "{out}"],
     "--set qp.mode.x=1: qp.mode.x = 1: qp.mode is a value"),
    (["simulate", "paper-sim", "--set", "flight.bogus=1", "--out", "{out}"],
     "--set flight.bogus=1: flight.bogus = 1: unknown key"),
    (["report", "{out}"], "no formsafe log here"),
    (["compare", "paper-sim", "--laws", "robust,foo", "--out", "{out}"], "each must be one of nominal, robust"),
    (["campaign", "paper-sim", "--laws", "robust foo", "--trials", "2", "--out", "{out}"], "law 'foo': must be one of"),
])
def test_the_command_lines_of_the_hardening_round_are_exit_2_naming_the_argument(argv, words, tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main([a.replace("{out}", str(out)) for a in argv]) == cli.EXIT_INPUT
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err, err
    assert not out.exists() or not any(out.iterdir())  # refused before anything was written
