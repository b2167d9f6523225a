"""`make mutation`: mutmut over the safety-critical modules, one module at a time.

Each module of `mutation/modules.toml` gets its own working directory under build/mutation/
(mutmut works in the current directory: it copies the packages into ./mutants and keeps its
results there), with a generated pyproject.toml that names that module and its covering tests.
So the modules do not share a cache: changing one module's tests does not make mutmut redo
another's, and a rerun tests again only what survived (see `run`; --fresh starts over).

    python mutation/run.py                      # every module, then the table
    python mutation/run.py analysis/monitor.py  # one module
    python mutation/run.py --table              # the table of the results kept so far
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tomllib
from collections import Counter
from datetime import date
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "build" / "mutation"
PACKAGES = ["analysis", "safety", "estimation", "flight"]
DATA = ["scenarios", "examples"]  # read by the tests through paths relative to tests/


def modules() -> list[dict]:
    """The [[module]] tables of modules.toml (path, tests, deselect)."""
    return tomllib.loads((REPO / "mutation" / "modules.toml").read_text())["module"]


def workdir(module: dict) -> Path:
    return WORK / module["path"].removesuffix(".py").replace("/", ".")


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def prepare(module: dict, fresh: bool) -> Path:
    """The module's working directory: links to the sources, its own [tool.mutmut]."""
    wd = workdir(module)
    if fresh and wd.exists():
        shutil.rmtree(wd)
    wd.mkdir(parents=True, exist_ok=True)
    for name in PACKAGES + DATA + ["tests"]:
        link = wd / name
        if not link.exists():
            link.symlink_to(REPO / name)
    selection = list(module["tests"])
    for node in module.get("deselect", []):
        selection += ["--deselect", node]
    (wd / "pyproject.toml").write_text(
        "[tool.mutmut]\n"
        f"source_paths = {_toml_list(PACKAGES)}\n"
        f"only_mutate = {_toml_list([module['path']])}\n"
        f"also_copy = {_toml_list(DATA)}\n"
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]\n'
        f"pytest_add_cli_args_test_selection = {_toml_list(selection)}\n"
        "use_git_change_detection = false\n"
        # Each mutant in a process forked from one that has only collected the tests, not run them:
        # forked from mutmut's main process (which ran them all for its statistics) a mutant would
        # inherit its caches (the margin budget's e_x, the tracking margins) and never run.
        'process_isolation = "forkserver"\n')
    # Tests and data are copied into mutants/ (not linked): refresh them, so that a rerun sees new tests.
    for name in DATA + ["tests"]:
        shutil.rmtree(wd / "mutants" / name, ignore_errors=True)
    return wd


KILLED = {"killed", "caught by type check"}


def run(module: dict, jobs: int, fresh: bool, only: str | None = None) -> int:
    """mutmut on one module.  With results kept from an earlier run, only the mutants not killed
    then are tested again (named explicitly: mutmut keeps any result it has otherwise), with the
    statistics recorded afresh, so that new and changed tests are judged on what survived; a killed mutant stays killed while its function is
    unchanged (mutmut regenerates, and retests, the mutants of a function whose source changed)."""
    wd = prepare(module, fresh)
    mutmut = Path(sys.executable).with_name("mutmut")
    print(f"== {module['path']} (in {wd.relative_to(REPO)})", flush=True)
    if only is not None:  # a sample (fnmatch pattern over the mutants' names), e.g. "*__mutmut_*5"
        return subprocess.call([str(mutmut), "run", "--max-children", str(jobs), only], cwd=wd)
    kept = results(module)
    again = [name for name, status in kept.items() if status not in KILLED | {"timeout"}]
    if kept and not again:
        return 0
    # mutmut adds the statistics of new tests but keeps what it recorded for a changed one: record
    # again which tests run which function, so that a test changed since the last run is counted.
    (wd / "mutants" / "mutmut-stats.json").unlink(missing_ok=True)
    return subprocess.call([str(mutmut), "run", "--max-children", str(jobs), *again], cwd=wd)


def results(module: dict) -> dict[str, str]:
    """Each mutant of the module and its status (mutmut results --all), empty before a first run."""
    wd = workdir(module)
    if not (wd / "mutants" / (module["path"] + ".meta")).exists():
        return {}
    mutmut = Path(sys.executable).with_name("mutmut")
    out = subprocess.run([str(mutmut), "results", "--all", "true"], cwd=wd, capture_output=True, text=True,
                         check=True).stdout
    return dict(line.strip().rsplit(": ", 1) for line in out.splitlines() if ": " in line)


def equivalent() -> set[str]:
    """Mutants listed as equivalent in tests/mutation_equivalent.md: lines "- `<mutant>` — why"."""
    path = REPO / "tests" / "mutation_equivalent.md"
    if not path.exists():
        return set()
    return {line.split("`")[1] for line in path.read_text().splitlines()
            if line.startswith("- `") and "__mutmut_" in line}


def table() -> str:
    """Per module: killed / total, the rest by status, and the score: (killed + timeouts) over the
    mutants that are not listed as equivalent."""
    import mutmut

    eq = equivalent()
    rows = [f"mutmut {mutmut.__version__ if hasattr(mutmut, '__version__') else ''}, {date.today()}",
            "| module | killed / total | survived | no tests | timeout | equivalent | score |",
            "|---|---|---|---|---|---|---|"]
    for m in modules():
        found = results(m)
        c = Counter(found.values())
        total = sum(c.values())
        if not total:
            rows.append(f"| {m['path']} | not run | | | | | |")
            continue
        killed = sum(c[k] for k in KILLED)
        n_eq = sum(1 for name, status in found.items() if name in eq and status not in KILLED)
        # a timeout is a mutant the tests do not let finish (an endless loop): detected, as by pytest-timeout
        score = (killed + c["timeout"]) / max(total - n_eq, 1)
        rows.append(f"| {m['path']} | {killed} / {total} | {c['survived']} | {c['no tests']} | "
                    f"{c['timeout']} | {n_eq} | {100 * score:.1f} % |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", help="modules to run (default: every module of mutation/modules.toml)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="mutants tested at once")
    ap.add_argument("--fresh", action="store_true", help="forget the results kept from earlier runs")
    ap.add_argument("--table", action="store_true", help="only print the table of the results kept")
    ap.add_argument("--only", metavar="PATTERN",
                    help="test only the mutants whose name matches this fnmatch pattern, e.g. '*__mutmut_*5' (a "
                         "tenth of them, spread over every function): a sample, for a first figure when the "
                         "covering tests are slow")
    args = ap.parse_args(argv)
    chosen = [m for m in modules() if not args.paths or m["path"] in args.paths]
    unknown = set(args.paths) - {m["path"] for m in chosen}
    if unknown:
        ap.error(f"not in mutation/modules.toml: {', '.join(sorted(unknown))}")
    if not args.table:
        for m in chosen:
            if run(m, args.jobs, args.fresh, args.only) != 0:
                print(f"mutmut failed on {m['path']}", file=sys.stderr)
                return 1
    print(table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
