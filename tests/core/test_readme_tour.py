"""The README's tour ("The command line") runs as written: every line is a complete command
that the `formsafe` parser accepts, every file it names ships with the repository or is
written by a line above it, the test vehicles run in the background and are stopped again,
and the lines that take long or end in a non-zero code say so beside them.  Then the tour
is run, twice, in a temporary folder laid out like the repository (the lines marked
`[test: ARGS]` given ARGS at their end), and every Python block of the README runs as
written."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Optional

import pytest

import analysis.cli as cli
from session_runs import QUICK_DEMO_ARGS

REPO = Path(__file__).resolve().parents[2]
TOUR_PORTS = range(14540, 14544)  # the tour's vehicles, as written in it


def _tour() -> list[str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## The command line", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def _python_blocks() -> list[str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, re.S)


def _commands(line: str) -> list[list[str]]:
    """The formsafe invocations of one line (comment cut, `a && b` split, a trailing & dropped)."""
    code = line.split("  #", 1)[0].strip().removesuffix("&").strip()
    return [shlex.split(part) for part in code.split("&&")]


LINES = _tour()


def test_the_tour_starts_where_a_new_user_starts():
    assert LINES[0].split("#", 1)[0].strip() == "source .venv/bin/activate"
    for line in LINES:  # run twice: every folder a line writes may hold the first run's output
        argv = [a for cmd in _commands(line) for a in cmd]
        if "--out" in argv:
            assert "--overwrite" in argv, line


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


# --- the tour, run -------------------------------------------------------------------------
def _expected_code(line: str) -> int:
    """The exit code a line's comment announces ("exit 4: ..."), else 0."""
    comment = line.split("#", 1)[1] if "#" in line else ""
    found = re.search(r"\bexit (\d+)\b", comment)
    return int(found.group(1)) if found else 0


def _as_tested(line: str) -> str:
    """The line's code with its `[test: ARGS]` appended to its last command (before a trailing &)."""
    code, _, comment = line.partition("  #")
    code = code.strip()
    extra = re.search(r"\[test: ([^\]]+)\]", comment)
    if extra is None:
        return code
    background = code.endswith("&")
    code = code.removesuffix("&").strip() + " " + extra.group(1)
    return code + (" &" if background else "")


def _writes(line: str) -> list[str]:
    """The folders a line's commands write (their --out)."""
    return [b for cmd in _commands(line) for a, b in zip(cmd, cmd[1:]) if a == "--out"]


def _reads(line: str) -> list[str]:
    """The arguments of a line's commands that may name a file or folder."""
    return [a.split("=", 1)[-1].replace("$PWD/", "") for cmd in _commands(line) for a in cmd[1:]]


def _chains() -> list[list[int]]:
    """The tour's lines (after the first, `source`) in groups that run on their own, each in order:
    a line joins the group of every line above whose --out it reads, and the lines from a background
    start (`&`) to the `kill %1` that stops it are one group.  Groups run in parallel (each in its own
    folder), so the tour takes as long as its longest group, not as the sum of its lines."""
    group = list(range(len(LINES)))

    def root(k: int) -> int:
        while group[k] != k:
            k = group[k]
        return k

    written: dict[str, int] = {}
    background: Optional[int] = None
    for k, line in enumerate(LINES[1:], start=1):
        for path in _reads(line):
            for folder, writer in written.items():
                if path == folder or path.startswith(folder + "/"):
                    group[root(k)] = root(writer)
        if background is not None:
            group[root(k)] = root(background)
            if line.startswith("kill %1"):
                background = None
        elif _as_tested(line).endswith("&"):
            background = k
        for folder in _writes(line):
            written[folder] = k
    chains: dict[int, list[int]] = {}
    for k in range(1, len(LINES)):
        chains.setdefault(root(k), []).append(k)
    return list(chains.values())


CHAINS = _chains()


def _script(chain: list[int], again: bool) -> str:
    """The chain's lines after the tour's first as a bash script that prints each line's exit code
    (`__rc k code`) and stops the background vehicles if it ends early.  ``again``: a new user's
    second try, the lines that write an --out (and the vehicles they fly) over the first try's
    results; the lines that only read or print ran the first time."""
    out = ["set -u", "trap 'kill $(jobs -p) 2>/dev/null' EXIT", _as_tested(LINES[0])]
    for k in chain:
        code = _as_tested(LINES[k])
        if again and not (_writes(LINES[k]) or code.endswith("&") or code.startswith("kill %1")):
            continue
        out += [code, f"echo __rc {k} {0 if code.endswith('&') else '$?'}"]
    out.append("wait")
    return "\n".join(out) + "\n"


def _ports_free() -> bool:
    for port in TOUR_PORTS:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def _tour_folder(root: Path, vehicles: bool) -> Path:
    """A folder laid out like a clone beside the shared PX4 data: .venv, examples and
    scenarios linked to this checkout's, ../shared to the data the tour reads."""
    shared = REPO.parent / "shared" / "px4-sih"
    if not shared.is_dir():
        pytest.skip(f"{shared}: the PX4 SIH recordings the tour's identify line reads are not here")
    if vehicles and not _ports_free():
        pytest.skip(f"UDP ports {TOUR_PORTS.start}-{TOUR_PORTS.stop - 1} (the tour's vehicles) are in use")
    (root / "shared").symlink_to(REPO.parent / "shared")
    repo = root / "repo"
    repo.mkdir()
    (repo / ".venv").symlink_to(Path(sys.prefix))
    for name in ("examples", "scenarios"):
        (repo / name).symlink_to(REPO / name)
    return repo


def _run_chain(folder: Path, chain: list[int], again: bool) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV",)}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if not p.startswith(str(Path(sys.prefix))))  # the tour's first line adds it
    script = _script(chain, again)
    proc = subprocess.run(["bash", "-c", script], cwd=folder, env=env, capture_output=True, text=True,
                          timeout=1500)
    codes = {int(k): int(c) for k, c in re.findall(r"^__rc (\d+) (\d+)$", proc.stdout, re.M)}
    assert len(codes) == script.count("echo __rc"), proc.stdout[-3000:] + proc.stderr[-3000:]
    wrong = {LINES[k]: (c, _expected_code(LINES[k])) for k, c in codes.items() if c != _expected_code(LINES[k])}
    assert not wrong, f"{wrong}\n{proc.stderr[-4000:]}"


def _quick_demo_line(k: int) -> bool:
    """Whether tour line k, as tested, is the session's quick demo (`conftest.QUICK_DEMO_ARGS`)
    with an --out of its own."""
    commands = _commands(_as_tested(LINES[k]))
    if len(commands) != 1:
        return False
    argv = commands[0]
    return (argv[:2] == ["formsafe", "demo"] and _writes(LINES[k]) != []
            and sorted(a for a in argv[1:] if a not in ("--out", *_writes(LINES[k]))) == sorted(QUICK_DEMO_ARGS))


def _first_run_is_the_sessions_quick_demo(quick_demo, k: int, folder: Path) -> None:
    """The tour's demo line's first run is the session's `formsafe demo --quick` (the same command,
    which tests/core/test_demo_quick.py checks section by section: ≈ 40 s of CPU once, not twice):
    its exit code is the line's, and its folder, copied with every file's time (which the
    manifest records), is the first run's results that the second run writes over."""
    proc, out = quick_demo
    assert proc.returncode == _expected_code(LINES[k]), proc.stderr[-3000:]
    [target] = _writes(LINES[k])
    shutil.copytree(out, folder / target, symlinks=True)


def test_the_tours_demo_line_is_the_sessions_quick_demo():
    demos = [k for k, ln in enumerate(LINES) if ln.startswith("formsafe demo")]
    assert demos and all(_quick_demo_line(k) for k in demos)
    assert [c for c in CHAINS if demos[0] in c] == [[demos[0]]]  # a chain of its own: nothing reads it


def _newest(folder: Path) -> int:
    return max(p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file())


def test_the_chains_hold_every_line_once_in_order():
    assert sorted(k for chain in CHAINS for k in chain) == list(range(1, len(LINES)))
    assert all(chain == sorted(chain) for chain in CHAINS)
    [vehicles] = [c for c in CHAINS if any(LINES[k].startswith("formsafe sim-vehicles") for k in c)]
    assert {k for k, ln in enumerate(LINES) if ln.startswith(("formsafe fly", "kill %1"))} <= set(vehicles)
    report = next(k for k, ln in enumerate(LINES) if ln.startswith("formsafe report out/sim"))
    simulate = next(k for k, ln in enumerate(LINES) if "--out out/sim " in ln)
    assert any({report, simulate} <= set(c) for c in CHAINS)  # a line that reads a result runs after it


@pytest.mark.timeout(1600)
@pytest.mark.parametrize("chain", CHAINS, ids=["+".join(dict.fromkeys(LINES[k].split()[1] if LINES[k].startswith(
    "formsafe") else LINES[k].split()[0] for k in c)) for c in CHAINS])
def test_the_tour_runs_as_written_and_again_over_its_own_results(chain, tmp_path, request):
    """Each chain of the tour in its own folder, then again over its own results: a new user's
    second try, every --out holding the first run's files (rewritten, not refused)."""
    vehicles = any(_as_tested(LINES[k]).endswith("&") for k in chain)
    folder = _tour_folder(tmp_path, vehicles)
    if [_quick_demo_line(k) for k in chain] == [True]:
        _first_run_is_the_sessions_quick_demo(request.getfixturevalue("quick_demo"), chain[0], folder)
    else:
        _run_chain(folder, chain, again=False)
    outs = [folder / f for k in chain for f in _writes(LINES[k])]
    for out in outs:
        assert out.is_dir() and any(out.iterdir()), out
    if any("formsafe predict out/flight" in LINES[k] for k in chain):
        assert (folder / "out" / "flight" / "predict.json").is_file()
    if any(LINES[k].startswith("formsafe demo") for k in chain):
        assert (folder / "out" / "demo" / "paper" / "fig8.png").is_file()
    before = {out: _newest(out) for out in outs}
    _run_chain(folder, chain, again=True)
    for out in outs:
        assert _newest(out) > before[out], f"{out} was not written again"


@pytest.mark.parametrize("k", range(len(_python_blocks())))
def test_every_python_block_runs_as_written(k):
    block = _python_blocks()[k]
    proc = subprocess.run([sys.executable, "-c", block], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"README python block {k}:\n{block}\n{proc.stderr[-3000:]}"
