"""`formsafe report` on a damaged log folder: exit 2 naming the damaged file, never a traceback.

The run is a real 1-second simulation; each test damages one file the way a full disk, a
copy cut short or a foreign file would."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from analysis.cli import main

EXIT_BAD_INPUT = 2


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "sim"
    code = main(["simulate", "paper-sim", "--set", "duration=1", "--no-progress", "--out", str(out)])
    assert code == 0
    return out


@pytest.fixture
def damaged_copy(finished_run, tmp_path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    return copy


def _report(folder: Path, capsys) -> tuple[int, str]:
    code = main(["report", str(folder)])
    err = capsys.readouterr().err
    return code, err


def test_the_undamaged_copy_reports(damaged_copy, capsys):
    code, err = _report(damaged_copy, capsys)
    assert code == 0, err
    assert (damaged_copy / "report.html").is_file()


@pytest.mark.parametrize("size", [0, 100])
def test_truncated_chunk_is_named(damaged_copy, capsys, size):
    chunk = sorted((damaged_copy / "log" / "steps").glob("chunk-*.npz"))[0]
    with open(chunk, "r+b") as f:
        f.truncate(size)
    code, err = _report(damaged_copy, capsys)
    assert code == EXIT_BAD_INPUT
    assert str(chunk) in err and "not a readable log chunk" in err
    assert "Traceback" not in err


def test_foreign_chunk_is_named(damaged_copy, capsys):
    chunk = sorted((damaged_copy / "log" / "steps").glob("chunk-*.npz"))[0]
    chunk.write_text("not a numpy archive")
    code, err = _report(damaged_copy, capsys)
    assert code == EXIT_BAD_INPUT and str(chunk) in err


@pytest.mark.parametrize("text, rule", [("{bad", "not valid JSON"), (json.dumps([1, 2]), "no scenario_data or law"),
                                        (b"\xff\xfe\x00".decode("latin-1"), "not valid JSON")])
def test_corrupt_meta_is_named(damaged_copy, capsys, text, rule):
    meta = damaged_copy / "log" / "meta.json"
    meta.write_bytes(text.encode("latin-1"))
    code, err = _report(damaged_copy, capsys)
    assert code == EXIT_BAD_INPUT
    assert str(meta) in err and rule in err
