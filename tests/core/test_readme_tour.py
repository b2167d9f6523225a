"""The README's tour ("The command line") runs as written: every line is a complete command
that the `formsafe` parser accepts, every file it names ships with the repository or is
written by a line above it, the test vehicles run in the background and are stopped again,
and the lines that take long or end in a non-zero code say so beside them."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

import analysis.cli as cli

REPO = Path(__file__).resolve().parents[2]


def _tour() -> list[str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## The command line", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def _commands(line: str) -> list[list[str]]:
    """The formsafe invocations of one line (comment cut, `a && b` split, a trailing & dropped)."""
    code = line.split("  #", 1)[0].strip().removesuffix("&").strip()
    return [shlex.split(part) for part in code.split("&&")]


LINES = _tour()


def test_the_tour_is_not_empty_and_elides_nothing():
    assert len(LINES) >= 15
    for line in LINES:
        assert "..." not in line.split("#", 1)[0], line


@pytest.mark.parametrize("line", [ln for ln in LINES if ln.startswith("formsafe")])
def test_every_command_parses_as_written(line):
    parser = cli.build_parser()
    for argv in _commands(line):
        assert argv[0] == "formsafe", line
        try:
            parser.parse_args(argv[1:])
        except SystemExit as exc:  # argparse's refusal: an unknown option or a missing argument
            pytest.fail(f"{line!r}: the parser refused it (exit {exc.code})")


def test_every_file_the_tour_names_exists_or_is_written_above():
    written: set[str] = set()
    for line in LINES:
        for argv in _commands(line):
            for before, arg in zip(argv, argv[1:]):
                path = arg.split("=", 1)[-1].replace("$PWD/", "")
                if before == "--out":
                    written.add(path)
                elif any(path == w or path.startswith(w + "/") for w in written):
                    continue  # a result of a line above
                elif path.startswith("out/"):
                    pytest.fail(f"{line!r}: {path} is read before any line writes it")
                elif path.endswith((".toml", ".csv")):
                    assert (REPO / path).is_file(), (line, path)


def test_test_vehicles_run_in_the_background_and_are_stopped():
    starts = [i for i, ln in enumerate(LINES) if ln.startswith("formsafe sim-vehicles")]
    assert starts, "the tour starts test vehicles for fly"
    for i in starts:
        assert LINES[i].split("#", 1)[0].rstrip().endswith("&"), LINES[i]
    flies = [i for i, ln in enumerate(LINES) if ln.startswith("formsafe fly")]
    kills = [i for i, ln in enumerate(LINES) if ln.startswith("kill %1")]
    assert flies and kills and min(starts) < min(flies) and max(flies) < min(kills)


def test_long_and_non_zero_lines_say_so():
    campaign = next(ln for ln in LINES if ln.startswith("formsafe campaign") and "--trials 1000" in ln)
    assert re.search(r"~\s*\d+\s*min on 2", campaign), campaign
    certify = next(ln for ln in LINES if ln.startswith("formsafe certify"))
    assert "exit 4" in certify and "no preset certifies" in certify, certify
