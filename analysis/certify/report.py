"""certificate.json and a self-contained report.html (plots inline as base64 PNG)."""

from __future__ import annotations

import base64
import html
import io
import json
import math
import re
import textwrap
from pathlib import Path
from typing import Optional

import numpy as np

from analysis.log import write_text_atomic

from .certify import scope_lines, where_certified

COLOURS = {0: "#4caf50", 1: "#e53935", 2: "#ffb300", 3: "#8e24aa", 4: "#9e9e9e"}
LABELS = {0: "proved V̇ < 0", 1: "refuted (counterexample)", 2: "undecided", 3: "law may be undefined",
          4: "edge of V's domain"}


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def write_certificate(cert: dict, out: Path, clean: Optional[dict] = None) -> Path:
    """certificate.json.  clean: `_clean(cert)` when the caller has it already (it writes the report
    from the same dict: the whole certificate walked once, not twice)."""
    path = Path(out) / "certificate.json"
    write_text_atomic(path, _dumps(_clean(cert) if clean is None else clean))
    return path


def _numeric(v) -> bool:
    return isinstance(v, (int, float)) or (isinstance(v, list) and all(isinstance(u, (int, float)) for u in v))


def _dumps(obj) -> str:
    """JSON indented one space a level, except that a list of numbers or of lists of numbers (the cells
    and boxes, most of the file, and every point, enclosure, interval) is written on one line.  Those lists go through
    json's C encoder, which `indent` turns off for the whole document: the same values, parsed back
    equal, at a fraction of the time and half the size."""
    big: list = []

    def swap(o):
        if isinstance(o, dict):
            return {k: swap(v) for k, v in o.items()}
        if isinstance(o, list):
            if o and all(_numeric(v) for v in o):
                big.append(o)
                return f"\0{len(big) - 1}\0"
            return [swap(v) for v in o]
        return o

    text = json.dumps(swap(obj), indent=1, allow_nan=False)
    parts = re.split(r'"\\u0000(\d+)\\u0000"', text)
    if len(parts) != 2 * len(big) + 1:  # a string of the certificate that looks like a marker: no shortcut
        return json.dumps(obj, indent=1, allow_nan=False)
    parts[1::2] = [json.dumps(big[int(k)], allow_nan=False) for k in parts[1::2]]
    return "".join(parts)


def _png(fig) -> str:
    """The figure as base64 PNG, drawn once: each figure sets its own margins (`_margins`) instead of
    bbox_inches="tight", which lays out and draws the whole figure a second time to measure it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _margins(fig, left: float, bottom: float, right: float, top: float, **kw) -> None:
    """Margins in inches (room for the tick and axis labels, the title) as figure fractions."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, bottom=bottom / h, right=1 - right / w, top=1 - top / h, **kw)


MARKERS = {"minimum": ("o", "#d50000", "certified spurious minimum (deadlock)"),
           "saddle": ("X", "#6a1b9a", "certified saddle"), "maximum": ("^", "#0277bd", "certified maximum"),
           "undetermined": ("d", "k", "certified critical point, type undetermined")}


def _critical_on_map(ax, cert: dict, entry: dict) -> list:
    """Mark the critical points of the map's field (law for Theorem 4, V otherwise); legend handles."""
    from matplotlib.lines import Line2D

    field = "law" if entry["theorem"] == 4 else "V"
    same = lambda c: c["robot"] == entry["robot"] and c["field"] == field and c["human"] == entry["human"]  # noqa: E731
    handles = []
    for kind, (m, col, label) in MARKERS.items():
        pts = np.asarray([c["centre"] for c in cert.get("critical_points", []) if same(c) and c["type"] == kind])
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], m, color=col, mec="k", ms=9, zorder=5)
            handles.append(Line2D([], [], marker=m, color=col, mec="k", ls="none", label=label))
    cand = np.asarray([c["centre"] for c in cert.get("critical_candidates", []) if same(c)])
    if len(cand):
        ax.plot(cand[:, 0], cand[:, 1], "o", mfc="none", mec="k", ms=7, zorder=5)
        handles.append(Line2D([], [], marker="o", mfc="none", mec="k", ls="none",
                              label="nearly critical, not certified"))
    return handles


def _certified_circle(entry: dict) -> float | None:
    """The radius a region's map draws as "certified ρ", or None: a radius at or beyond the
    workspace's reach certifies nowhere (the map's title says so), and neither it nor an infinite
    one is drawn."""
    rc = entry["rho_certified"]
    if rc is None or not math.isfinite(rc) or rc >= min(100.0, entry.get("workspace_reach", math.inf)):
        return None
    return float(rc)


def _map_figure(entry: dict, title: str, cert: dict | None = None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Circle, Patch

    # the title wrapped to the figure's width (9 pt, ≈ 80 characters in 6 in), every word of it shown
    lines = textwrap.wrap(title, 80) or [""]
    top = 0.12 + 0.16 * len(lines)
    fig, ax = plt.subplots(figsize=(6, 5.6 + top))
    _margins(fig, 0.65, 0.5, 0.15, top)
    cells = np.asarray(entry["cells"], float).reshape(-1, 5)
    for st in (0, 4, 3, 2, 1):
        c = cells[cells[:, 4] == st]
        if len(c):
            polys = np.stack([c[:, [0, 1]], c[:, [2, 1]], c[:, [2, 3]], c[:, [0, 3]]], axis=1)  # (n, 4, 2) corners
            # the limits are set below from the cells: no data limits to compute from thousands of paths
            ax.add_collection(PolyCollection(polys, facecolors=COLOURS[st], edgecolors="none"), autolim=False)
    from matplotlib.lines import Line2D

    marks = []
    cx = np.asarray([c["x"] for c in entry["counterexamples"]]).reshape(-1, 2)
    if len(cx):  # stored worst first: the five worst numbered
        ax.plot(cx[:, 0], cx[:, 1], "kx", ms=5)
        for n, (x, y) in enumerate(cx[:5], 1):
            ax.annotate(str(n), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        marks.append(Line2D([], [], marker="x", color="k", ls="none",
                            label="counterexamples (1 = worst V̇, …)"))
    g, h = entry["goal"], entry["human"]
    ax.plot(*h, "b^", ms=8)
    ax.plot(*g, "k*", ms=10)
    marks += [Line2D([], [], marker="^", color="b", ls="none", label="human"),
              Line2D([], [], marker="*", color="k", ls="none", ms=10, label="goal x_id")]
    rc = _certified_circle(entry)
    if rc is not None:
        ax.add_patch(Circle(g, rc, fill=False, ls="--", color="k"))
        marks.append(Line2D([], [], ls="--", color="k", label=f"certified ρ = {rc:.3g} m"))
    if entry.get("rho_max_paper"):
        ax.add_patch(Circle(g, entry["rho_max_paper"], fill=False, ls=":", color="b"))
        marks.append(Line2D([], [], ls=":", color="b", label=f"ρ_max (32) = {entry['rho_max_paper']:.3g} m"))
    if len(cells):
        ax.set_xlim(cells[:, 0].min(), cells[:, 2].max())
        ax.set_ylim(cells[:, 1].min(), cells[:, 3].max())
    ax.set_aspect("equal")
    ax.set_title("\n".join(lines), fontsize=9)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    extra = _critical_on_map(ax, cert, entry) if cert else []
    ax.legend(handles=[Patch(color=COLOURS[k], label=LABELS[k]) for k in COLOURS] + marks + extra, fontsize=7,
              loc="lower left")
    return _png(fig)


def _sphere_figure(spheres: list[dict]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    _margins(fig, 0.75, 0.5, 0.1, 0.1, wspace=0.3)
    for s in spheres:
        if "radii" not in s:
            continue
        a1.plot(s["radii"], s["min_V"], label=f"robot {s['robot']}")
        a2.semilogy(s["radii"], np.maximum(np.asarray(s["min_ratio"], float), 1e-12), label=f"robot {s['robot']}")
    a1.set_xlabel("ρ [m]")
    a1.set_ylabel("min over sphere of V_i")
    a2.set_xlabel("ρ [m]")
    a2.set_ylabel("min over sphere of ‖∇V_i‖ / V_i")
    a1.legend(fontsize=7)
    return _png(fig)


def _table(rows: list[list], head: list[str]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{x}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _num(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.5g}"
    return html.escape(str(v))


def _measured_table(measured: dict | None) -> str:
    """Claimed bounds and the values one simulation of the scenario measured, side by side."""
    if not measured:
        return ""
    if "error" in measured:
        return f"<h3>Claimed and measured</h3><p class='bad'>simulation failed: {html.escape(measured['error'])}</p>"
    rows = []
    for r in measured["rows"]:
        v, b = r["measured"], r["bound"]
        if v is None:
            held = "—"
        elif r["kind"] == "min":
            held = v > b
        elif r["kind"] == "fraction":
            held = v >= b
        else:
            held = v <= b
        mark = held if held == "—" else ("<span class='ok'>holds</span>" if held else "<span class='bad'>exceeded</span>")
        rows.append([html.escape(r["quantity"]), html.escape(r["claim"]), _num(b), _num(v), mark])
    run = (f"law {html.escape(str(measured['law']))}, seed {measured['seed']}, "
           + ("completed" if measured["completed"] else f"stopped: {html.escape(str(measured['stop']))}"))
    return ("<h3>Claimed and measured (one closed-loop simulation)</h3>"
            f"<p>{run}; mean goal error over the last 20 %: {_num(measured['mean_goal_error_last_20pct'])} m</p>"
            + _table(rows, ["quantity", "claim", "bound", "measured", ""]))


def _dense_table(entries: list[dict]) -> str:
    """Cross-check of each region against dense plain sampling of V̇_i."""
    rows = []
    for e in entries:
        d = e.get("dense_check")
        if not d or not d.get("samples"):
            continue
        sound = d["nonneg_in_proved_cells"] == 0
        rows.append([e["theorem"], e["robot"], d["samples"], d["nonneg"], _num(d["closest_nonneg"]),
                     _num(d["farthest_nonneg"]), _num(e.get("rho_refuted")), d["nonneg_beyond_certified_rho"],
                     "<span class='ok'>0 (none found: consistent, not a proof)</span>" if sound else
                     f"<span class='bad'>{d['nonneg_in_proved_cells']} (UNSOUND)</span>"])
    if not rows:
        return ""
    return ("<h3>Cross-check against dense sampling (plain evaluation of the worst-case V̇_i)</h3>"
            + _table(rows, ["theorem", "robot", "samples", "V̇ ≥ 0", "closest V̇ ≥ 0 to the goal [m]",
                            "farthest [m]", "farthest counterexample (B&B) [m]", "V̇ ≥ 0 beyond the certified ρ",
                            "V̇ ≥ 0 in proved cells"]))


def _worst_table(entries: list[dict]) -> str:
    """The worst V̇_i of each region at each margin from the edge of the law's domain: the point found
    (plain floats) and the sound upper bound (worst.py)."""
    rows = []
    for e in entries:
        w = e.get("worst")
        if not w:
            continue
        for r in w["by_margin"]:
            at = "—" if r["at"] is None else f"({r['at'][0]:.3f}, {r['at'][1]:.3f})"
            rows.append([e["theorem"], e["robot"], _num(e["human"]), _num(r["margin"]), _num(r["found"]),
                         _num(r["confirmed"]), at, _num(r["upper_bound"]), _num(r["gap"]),
                         "closed" if r["complete"] else "budget reached"])
        rows.append(["", "", "", "", html.escape(w["toward_edge"]), "", "", "", "", ""])
    if not rows:
        return ""
    return ("<h3>Worst case of V̇_i (branch and bound over position and every admissible error)</h3>"
            "<p>At each margin m from where the law may be undefined and from the edge of V_i's domain: the largest "
            "V̇_i found (closed-loop formula, and by central difference of safety.barriers' V_i), where, and a sound "
            "upper bound over the whole region; the true worst case lies between them.</p>"
            + _table(rows, ["theorem", "robot", "human at", "margin [m]", "worst V̇ found", "confirmed (FD)", "at",
                            "upper bound", "gap", "search"]))


def _choices(c: dict) -> str:
    """Parameter choices the scenario makes against the paper's own assumptions, said in words."""
    notes = c.get("choices") or []
    return "".join(f"<p class='bad'><b>Parameter choice:</b> {html.escape(n)}</p>" for n in notes)


def _synthesis_figure(syn: dict) -> str:
    """k → certified annulus and area shares (gain), or t → ρ₁(t) (warmup)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    if syn["mode"] == "gain":
        t = syn["table"]
        k = [r["gain"] for r in t]
        for key, col in (("proved", "#4caf50"), ("refuted", "#e53935"), ("undecided", "#ffb300"),
                         ("undefined", "#8e24aa")):
            a1.semilogx(k, [100 * r["area_share"][key] for r in t], "o-", color=col, label=key)
        a1.set_xlabel("gain k")
        a1.set_ylabel("share of the verified area [%]")
        a1.legend(fontsize=7)
        for r in t:
            if r["annulus"]:
                a2.semilogx([r["gain"]] * 2, r["annulus"], "g-", lw=4)
            else:
                a2.semilogx([r["gain"]], [0.0], "rx")
        if not any(r["annulus"] for r in t):
            a2.text(0.5, 0.6, "no certified annulus\nat any gain (x: refuted)", transform=a2.transAxes, ha="center")
        a2.set_xlabel("gain k")
        a2.set_ylabel("certified annulus [m]")
    else:
        t = syn.get("table", [])
        a1.plot([r["t"] for r in t], [r["rho1"] for r in t], "o-")
        a1.set_xlabel("t [s]")
        a1.set_ylabel("ρ₁(t) [m]")
        a2.plot([r["t"] for r in t], [len(r["failing"]) for r in t], "o-")
        a2.set_xlabel("t [s]")
        a2.set_ylabel("failing checks")
    fig.tight_layout()
    return _png(fig)


def _synthesis_section(c: dict) -> str:
    syn = c.get("synthesis")
    if not syn:
        return ""
    out = [f"<h2>Synthesis ({html.escape(syn['mode'])})</h2>", f"<p>{html.escape(syn['statement'])}</p>"]
    if syn["mode"] == "gain":
        rows = []
        for r in syn["table"]:
            cx = r["best_counterexample"]
            rows.append([_num(r["gain"]), _num(r["annulus"]) if r["annulus"] else "refuted",
                         _num(100 * r["area_share"]["proved"]), _num(100 * r["area_share"]["refuted"]),
                         _num(100 * r["area_share"]["undefined"]),
                         "—" if not cx else html.escape(f"robot {cx['robot']} at ({cx['x'][0]:.2f}, {cx['x'][1]:.2f}), "
                                                        f"{cx['dist_to_goal']:.3g} m from its goal, V̇ = {cx['Vdot_fd']:.3g}, "
                                                        f"e_i = {np.round(cx['e_i'], 3).tolist()}, "
                                                        f"e_h = {np.round(cx['e_h'], 3).tolist()}")])
        out.append(_table(rows, ["gain k", "certified annulus [m]", "proved [% area]", "refuted [%]",
                                 "law undefined [%]", "worst counterexample"]))
    elif syn.get("table"):
        out.append(_table([[_num(r["t"]), _num(r["rho1"]), "hold" if r["assumptions_3_4"] else "fail",
                            html.escape("; ".join(r["failing"]) or "none")] for r in syn["table"]],
                          ["t [s]", "ρ₁(t)", "Assumptions 3–4", "failing checks"]))
    if syn.get("table"):
        out.append(f"<img alt='synthesis' src='data:image/png;base64,{_synthesis_figure(syn)}'>")
    return "".join(out)


def _critical_section(c: dict) -> str:
    """Certified critical points and uncertified nearly critical points, one table each."""
    pts = c.get("critical_points")
    if pts is None:
        return ""
    out = ["<h2>Critical points and equilibria (human at rest, the others at their goals)</h2>",
           "<p>Zeros of ∇<sub>x_i</sub>V_i, each certified unique in its enclosure by the Krawczyk test, or, where "
           "V_i is mirror-symmetric (x0, the goal, the human and every neighbour exactly on one line) and no "
           "Krawczyk box passes (a Hessian singular to double precision), certified to <i>exist</i> on the line "
           "by a sign change of the gradient along it (uniqueness off the line and the type not proved); field "
           "<b>V</b>: V_i with the nominal R, d_s (the Lyapunov function; the equilibria of (15)), field <b>law</b>: "
           "with the law's R_robust, d_s_robust (the equilibria of (27) at zero estimation error). The goal is the "
           "only admissible minimum: any other minimum of the field that moves the robot is a deadlock.</p>"]
    rows = [[p["robot"], html.escape(p["field"]), _num(p["human"]), html.escape(p["type"]),
             f"({p['centre'][0]:.4f}, {p['centre'][1]:.4f})", _num(p["distance_to_goal"]), _num(p["distance_to_human"]),
             f"{max(p['enclosure'][2] - p['enclosure'][0], p['enclosure'][3] - p['enclosure'][1]):.2g}",
             f"[{p['det'][0]:.3g}, {p['det'][1]:.3g}]",
             "unique (Krawczyk)" if p.get("certificate", "").startswith("unique") else
             html.escape(p.get("certificate", "") + (": " + p["note"].split("; ", 1)[-1] if p.get("note") else ""))]
            for p in pts]
    out.append(_table(rows, ["robot", "field", "human at", "type", "centre", "to goal [m]", "to human [m]",
                             "enclosure side [m]", "det H", "certificate"]) if rows else "<p>none certified</p>")
    searches = [x for x in c.get("critical_search") or [] if "error" not in x]
    if searches:
        def where(w):
            return "—" if not w else (f"{w['area']:.3g} m², {w['distance_to_human'][0]:.3g}–"
                                      f"{w['distance_to_human'][1]:.3g} m from the human")
        out.append("<p>Is the list complete? The decrease region's proved cells hold no zero; every other cell "
                   "was searched exhaustively (interval exclusion and Krawczyk) down to a side of 1/256 m. "
                   "Complete only when no box is left:</p>")
        out.append(_table([[x["robot"], html.escape(x["field"]), _num(x["human"]),
                            "yes" if x.get("complete") else "<span class='bad'>no</span>",
                            html.escape(where(x.get("unresolved_where"))),
                            html.escape(where(x.get("unresolved_edge_band"))),
                            "budget reached" if x.get("budget_exhausted") else ""] for x in searches],
                          ["robot", "field", "human at", "complete", "unresolved (interior)",
                           "unresolved (edge band of the domain)", ""]))
    cand = c.get("critical_candidates") or []
    if cand:
        out.append("<p>Nearly critical points that no box certifies (Hessian nearly singular: a ring or ridge of "
                   "almost-stationary V_i; they may hold zeros of any type):</p>")
        out.append(_table([[k["robot"], html.escape(k["field"]), html.escape(k["type_float"]),
                            f"({k['centre'][0]:.3f}, {k['centre'][1]:.3f})", _num(k["distance_to_goal"]), k["count"],
                            _num(k["gradient_norm"]), _num(min(k["eigenvalues_float"], key=abs))] for k in cand],
                          ["robot", "field", "type (floats)", "centre", "to goal [m]", "points in cluster", "‖∇V‖",
                           "smallest |eigenvalue|"]))
    return "".join(out)


def _scope_section(c: dict) -> str:
    """What was verified, before what was proved (certify.scope)."""
    sc = c.get("scope")
    if not sc:
        return ""
    lines = scope_lines(sc)
    items = "".join(f"<li>{html.escape(x.strip())}</li>" for x in lines[1:])
    extra = ""
    if c.get("interrupted"):
        extra = (f"<p class='bad'><b>Interrupted</b> by {html.escape(c['interrupted']['signal'])}: a partial "
                 "certificate, only the regions below were verified.</p>")
    return f"<h2>Scope</h2><p>{html.escape(lines[0])}</p><ul>{items}</ul>{extra}"


def _same_map(a: dict, b: dict) -> bool:
    """Two decrease entries whose maps are the same picture but for the title: the same robot, human and
    goal, the same cells, counterexamples and circles, and the same field's critical points (law for
    Theorem 4, V otherwise) — Theorem 1 and Theorem 1 at rest when the human never moves."""
    keys = ("robot", "human", "goal", "rho_certified", "rho_max_paper", "cells", "counterexamples")
    return (a["theorem"] == 4) == (b["theorem"] == 4) and all(a.get(k) == b.get(k) for k in keys) \
        and where_certified(a) == where_certified(b)


def render_html(cert: dict, clean: Optional[dict] = None) -> str:
    c = _clean(cert) if clean is None else clean
    v = c["verdict"]
    parts = [f"<h1>Certification of {html.escape(c['scenario'])}</h1>",
             f"<p>formsafe {html.escape(str(c['formsafe_version']))}, law <b>{html.escape(c['law'])}</b>, "
             f"scenario SHA-256 <code>{c['scenario_sha256'][:16]}…</code>, source {html.escape(c['scenario_source'])}</p>",
             _scope_section(c),
             f"<p class='{'ok' if v['certified'] else 'bad'}'>Verdict: "
             f"<b>{'CERTIFIED' if v['certified'] else 'NOT CERTIFIABLE'}</b></p>"]
    if v["reasons"]:
        parts.append("<ul>" + "".join(f"<li>{html.escape(r)}</li>" for r in v["reasons"]) + "</ul>")
    if v.get("box_budget"):
        parts.append(f"<p>Box budget: {html.escape(v['box_budget']['text'])}.</p>")
    if v.get("advice"):
        parts.append("<p>What would pass (each with everything else as given):</p><ul>"
                     + "".join(f"<li>{html.escape(a)}</li>" for a in v["advice"]) + "</ul>")
    parts.append("<h2>Assumptions and standing conditions</h2>")
    parts.append(_choices(c))
    parts.append(_table([[("n/a" if not k.get("applicable", True) else
                           "<span class='ok'>pass</span>" if k["passed"] else "<span class='bad'>fail</span>"),
                          html.escape(k["name"]), _num(k["lhs"]), html.escape(k["relation"]), _num(k["rhs"]),
                          html.escape(k["reference"]), html.escape(k["detail"])] for k in c["checks"]],
                        ["", "check", "value", "", "limit", "needed by", "detail"]))
    b = c["bounds"]
    r1 = b["rho1"]
    parts.append("<h2>Bounds</h2>")
    parts.append(_table([
        ["ρ₁ = 3·sqrt(σ_x² + σ_y²)", _num(r1["rho1"]), "Assumption 3, Lemma 3"],
        ["P(‖x_i − x̂_i‖ ≤ ρ₁) in 2-D, one instant", _num(r1["p_disc"]), f"paper claims {r1['p_claimed']}"],
        ["P(|e_x| ≤ 3σ_x and |e_y| ≤ 3σ_y)", _num(r1["p_box"]), "Lemma 3 read per coordinate"],
        ["e_x", _num(b["e_x"]), html.escape(b["error_source"])],
        ["e_v", _num(b["e_v"]), html.escape(b["error_source"])],
        ["v_max (human speed bound)", _num(b["v_max"]), "scenario path"],
    ], ["quantity", "value", "source"]))
    parts.append(_measured_table(c.get("measured")))
    rows = []
    for s in c["sphere"]:
        if "error" in s:
            rows.append([s["robot"], "—", "—", "—", "—", html.escape(s["error"])])
        else:
            rows.append([s["robot"], _num(s["lam"]), _num(s["rho2"]), _num(s["rho_max"]), _num(s["rho_direct"]),
                         html.escape("; ".join(s["notes"]))])
    parts.append("<h3>λ, ρ₂, ρ_max of (30)–(32) (ipopt over spheres, human at the start)</h3>")
    parts.append(_table(rows, ["robot", "λ [1/m]", "ρ₂ [m]", "ρ_max [m]",
                               "largest ρ [m] with min k‖∇V_i‖ ≤ e_v + e_track (k‖∇V_i‖ and e_v in m/s)",
                               "notes"]))
    parts.append(f"<img alt='sphere bounds' src='data:image/png;base64,{_sphere_figure(c['sphere'])}'>")
    it = c.get("identity")
    if it and "names" in it:
        parts.append("<h2>The identity ∇<sub>x_id</sub>V_i = −∇<sub>x_i</sub>V_i of (16), (28)</h2>")
        parts.append(_table([[html.escape(n), _num(m), _num(md), "holds" if h else "fails"]
                             for n, m, md, h in zip(it["names"], it["max_rel"], it["median_rel"], it["holds"])],
                            ["term", "max relative residual", "median", ""]))
        parts.append("<p>Where it fails, (16) and (28) drop the term (∇<sub>x_i</sub>V + ∇<sub>x_h</sub>V + "
                     "Σ∇<sub>x_j</sub>V)·v_h; the verifier below keeps every term.</p>")
    parts.append("<h2>Decrease regions (sound: interval branch and bound)</h2>")
    parts.append(f"<p>{html.escape(c['placement'])}</p>")
    rows = []
    for e in c["decrease"]:
        if "error" in e:
            rows.append([e["theorem"], e["robot"], _num(e["human"]), "—", "—", "—", "—", "—", html.escape(e["error"])])
            continue
        cnt, ar = e["counts"], e["areas"]
        rows.append([e["theorem"], e["robot"], _num(e["human"]), html.escape(where_certified(e)),
                     _num(e.get("rho_certified_off_edge")), _num(e["rho_refuted"]), _num(e.get("rho_max_paper")),
                     " / ".join(f"{cnt[k]} ({ar[k]:.3g} m²)" for k in ("proved", "refuted", "undecided", "undefined",
                                                                       "edge")),
                     ("<span class='bad'>budget exhausted: not complete</span>" if e["budget_exhausted"] else "")
                     + (f" budget {e['box_budget']['used']}, {e['boxes_evaluated']} evaluated" if "box_budget" in e
                        else "")])
    parts.append(_table(rows, ["theorem", "robot", "human at", "certified", "ρ without the edge cells [m]",
                               "farthest counterexample [m]", "ρ_max (32) [m]",
                               "cells (area) proved / refuted / undecided / undefined / edge", ""]))
    parts.append(_worst_table(c["decrease"]))
    parts.append(_dense_table(c["decrease"]))
    parts.append(_critical_section(c))
    parts.append(_synthesis_section(c))
    shown, maps = set(), []
    for e in c["decrease"]:
        if "error" in e or (e["theorem"], e["robot"]) in shown:
            continue
        shown.add((e["theorem"], e["robot"]))
        same = next((m for m in maps if _same_map(m[0], e)), None)
        if same is None:
            maps.append([e])
        else:  # one region answering two theorems (the human never moves): one map, both named
            same.append(e)
    for m in maps:
        e = m[0]
        title = (f"{' and '.join('Theorem ' + str(x['theorem']) for x in m)}, robot {e['robot']}, human at {e['human']}: "
                 f"{where_certified(e)}")
        parts.append(f"<figure><img alt='{html.escape(title)}' src='data:image/png;base64,{_map_figure(e, title, c)}'>"
                     f"<figcaption>{html.escape(title)}</figcaption></figure>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}table{border-collapse:collapse;"
             "margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}.ok{color:#2e7d32}"
             ".bad{color:#c62828}figure{display:inline-block;margin:4px}img{max-width:100%}")
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>formsafe certificate: "
            f"{html.escape(c['scenario'])}</title><style>{style}</style><script>{_SELF_CHECK}</script></head>"
            f"<body>{''.join(parts)}</body></html>")


# Records on <body> how many figures decoded and how many script errors occurred, so a
# headless browser's DOM dump shows whether the page rendered whole.
_SELF_CHECK = (
    "var formsafeErrors=0;window.addEventListener('error',function(){formsafeErrors++;});"
    "var ce=console.error;console.error=function(){formsafeErrors++;ce.apply(console,arguments);};"
    "window.addEventListener('load',function(){var im=document.images,ok=0;"
    "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)ok++;}"
    "document.body.setAttribute('data-figures',ok+'/'+im.length);"
    "document.body.setAttribute('data-errors',String(formsafeErrors));});"
)


def write_report(cert: dict, out: Path, clean: Optional[dict] = None) -> Path:
    """report.html (clean: as for `write_certificate`)."""
    path = Path(out) / "report.html"
    write_text_atomic(path, render_html(cert, clean))
    return path
