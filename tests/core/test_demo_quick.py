"""`formsafe demo` end to end in its quick mode (the session fixture `quick_demo` of tests/conftest.py):
every section present and not failed, every link of index.html resolves, and the simulation
summary's numbers are those of each run's metrics.json."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess

import pytest

SECTIONS = ("The paper's figures, reproduced", "Closed-loop simulations", "PX4 vehicles", "QP safety filter against the gradient law",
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


def test_the_paper_figures_are_written_by_the_papers_numbers_with_its_claims(quick_demo):
    """OUT/paper/: Fig. 2, 3, 5, 6, 7, 8 as PNGs, the paper's captions on the page, and the
    table's numbers those of the runs' own metrics.json."""
    _, out = quick_demo
    paper = out / "paper"
    for n in (2, 3, 5, 6, 7, 8):
        assert (paper / f"fig{n}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", n
    page = html.unescape((out / "index.html").read_text())
    assert "Fig. 3: Critical distances to assess safety" in page
    assert "Fig. 8: Critical distances to assess safety in experiments" in page
    assert "not from a flight" in page  # says where the experiment figures come from
    table = (paper / "figures.md").read_text()
    for name, row in (("paper-sim", "| Fig. 3 |"), ("paper-experiment", "| Fig. 8 |")):
        metrics = json.loads((paper / "runs" / name / "metrics.json").read_text())
        line = next(ln for ln in table.splitlines() if ln.startswith(row))
        assert f"max {metrics['max_critical_ratio']:.2f} (" in line, (line, metrics["max_critical_ratio"])
        assert metrics["steps"] == 120  # the quick duration


def test_simulation_summary_equals_the_runs_metrics(quick_demo):
    """The first table of the page: one row per (scenario, law), cells at 4 significant digits."""
    _, out = quick_demo
    page = (out / "index.html").read_text()
    table = page[page.index("<h2>Closed-loop simulations</h2>"):]
    table = table[:table.index("</table>")]
    assert re.search(r"<tr><th>run</th>", table)
    keys = re.findall(r'<th data-key="([^"]*)">[^<]+</th>', table)     # the title a reader sees, the key behind it
    assert len(keys) >= 10 and "min_interrobot_distance" in keys and "safety_violations" in keys
    rows = re.findall(r"<tr><td>([^<]*)</td>(.*?)</tr>", table)
    assert len(rows) == 6                       # three scenarios × (nominal, the scenario's law)
    for title, cells_html in rows:
        name, law = html.unescape(title).split(" — ")
        metrics = json.loads((out / name / law / "metrics.json").read_text())
        assert metrics["steps"] == 120          # 6 s at dt = 0.05 s: the quick duration
        cells = [html.unescape(c) for c in re.findall(r"<td[^>]*>([^<]*)</td>", cells_html)]
        assert len(cells) == len(keys)
        for key, cell in zip(keys, cells):
            v = metrics.get(key)
            if isinstance(v, bool):
                assert cell == ("yes" if v else "no"), (title, key, cell, v)
            elif isinstance(v, float) and v == v:
                number, _, flag = cell.partition(" > ρ₁ = ")  # an own-position error beyond ρ₁ is flagged
                assert float(number) == pytest.approx(v, rel=5e-4), (title, key, cell, v)
                assert bool(flag) == (key == "max_own_estimation_error" and v > float(flag or "inf")), cell
            elif isinstance(v, float):
                assert cell == "nan", (title, key, cell)
            else:
                assert cell == ("—" if v is None else str(v)), (title, key, cell, v)




# Measures the laid-out page in the browser: the document's width, and every table's
# scrollable width against its box (a table that scrolls hides columns from the reader).
_WIDTH_PROBE = """<script>window.addEventListener('load', () => {
  const wide = [...document.querySelectorAll('table')].filter(t => t.scrollWidth > t.clientWidth + 1)
    .map(t => t.textContent.slice(0, 40).replace(/\\s+/g, ' ') + ': ' + t.scrollWidth + ' > ' + t.clientWidth);
  document.body.setAttribute('data-probe', document.documentElement.scrollWidth + '|' + innerWidth + '|' + wide.join(' ;; '));
});</script>"""


def _laid_out_width(page, tmp_path) -> tuple[int, int, str]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "headless Chromium is needed: apt-get install -y chromium"
    # in this test's own folder (the demo's is shared with other tests and is never written to),
    # its images and links resolved against the page's folder by a <base>
    probe = tmp_path / ("_probe_" + page.name)
    base = f'<base href="{page.parent.as_uri()}/">'
    assert "<head>" in page.read_text(), page
    probe.write_text(page.read_text().replace("<head>", "<head>" + base, 1).replace("</body>", _WIDTH_PROBE + "</body>"))
    res = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                          f"--user-data-dir={tmp_path / 'ud'}", "--window-size=1400,900",
                          "--hide-scrollbars", "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=180)
    m = re.search(r'data-probe="(\d+)\|(\d+)\|([^"]*)"', res.stdout)
    assert m, res.stderr[-2000:]
    return int(m.group(1)), int(m.group(2)), html.unescape(m.group(3))


def test_every_page_fits_a_1400_px_window(quick_demo, tmp_path):
    _, out = quick_demo
    pages = sorted(out.rglob("*.html"))
    assert len(pages) >= 4            # index, certification reports, campaign summaries
    for page in pages:
        width, window, wide_tables = _laid_out_width(page, tmp_path)
        assert window == 1400, page
        assert width <= window, (page, width)
        assert not wide_tables, (page, wide_tables)
