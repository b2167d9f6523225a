"""`formsafe demo` end to end in its quick mode (the session fixture `quick_demo` of tests/conftest.py):
every section present and not failed, every link of index.html resolves, and the simulation
summary's numbers are those of each run's metrics.json."""

from __future__ import annotations

import html
import json
import re

import pytest

SECTIONS = ("Closed-loop simulations", "PX4 vehicles", "QP safety filter against the gradient law",
            "Offline certification", "Monte Carlo campaign")


def test_demo_quick_writes_every_section(quick_demo):
    proc, out = quick_demo
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out / 'index.html'}" in proc.stdout
    page = (out / "index.html").read_text()
    for title in SECTIONS:
        assert f"<h2>{title}" in page, title
    assert "failed:" not in page and "Traceback" not in page
    assert "1 seed" in page                                          # the quick comparison
    assert "2 trials of the robust law" in page and "shortened to 6 s" in page   # the quick campaign


def test_every_link_of_the_page_resolves(quick_demo):
    _, out = quick_demo
    page = (out / "index.html").read_text()
    links = set(re.findall(r"(?:href|src)='([^':#]+)'", page)) | set(re.findall(r'(?:href|src)="([^":#]+)"', page))
    links = {ln for ln in links if not ln.startswith(("http", "data"))}
    assert len(links) >= 10
    missing = [ln for ln in links if not (out / html.unescape(ln)).is_file()]
    assert not missing, missing


def test_simulation_summary_equals_the_runs_metrics(quick_demo):
    """The first table of the page: one row per (scenario, law), cells at 4 significant digits."""
    _, out = quick_demo
    page = (out / "index.html").read_text()
    table = page[page.index("<h2>Closed-loop simulations</h2>"):]
    table = table[:table.index("</table>")]
    head = re.findall(r"<th>([^<]*)</th>", table)
    assert head[0] == "run"
    rows = re.findall(r"<tr><td>([^<]*)</td>(.*?)</tr>", table)
    assert len(rows) == 6                       # three scenarios × (nominal, the scenario's law)
    for title, cells_html in rows:
        name, law = html.unescape(title).split(" — ")
        metrics = json.loads((out / name / law / "metrics.json").read_text())
        assert metrics["steps"] == 120          # 6 s at dt = 0.05 s: the quick duration
        cells = [html.unescape(c) for c in re.findall(r"<td[^>]*>([^<]*)</td>", cells_html)]
        for key, cell in zip(head[1:], cells):
            v = metrics.get(key)
            if isinstance(v, float) and v == v:
                assert float(cell) == pytest.approx(v, rel=5e-4), (title, key, cell, v)
            elif isinstance(v, float):
                assert cell == "nan", (title, key, cell)
            else:
                assert cell == str(v), (title, key, cell, v)



