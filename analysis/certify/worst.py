"""The worst case of V̇_i over a region, with a certified upper bound (`decrease[].worst`).

For one robot's `verify.Setting`, W(z) = −k g·ĝ + v_max‖s‖ + e_v‖g‖ (closed_loop's doc) is the
exact maximum of V̇_i over the human's velocity and the velocity error at fixed positions and
position errors z = (x_i, e_i, e_h, e_Y).  This module maximises W over

    x_i in the region R_m,  ‖e_i‖ ≤ ρ₁,  ‖e_h‖ ≤ e_x  (the neighbours' shared estimates enclosed)

by branch and bound: every box carries the sound interval upper bound of `verify._Evaluator`
(natural ∩ mean-value forms, outward rounding), the best point comes from the projected gradient
ascent of `refute.ascend` on the same boxes, and boxes whose bound is below the best point are
dropped; the rest are split, largest bound first, until the gap closes (``tol``) or the box
budget runs out.  ``found`` is W at a point (plain floats; ``confirmed`` is V̇ there by the
central difference of safety.barriers' V_i, `refute.confirm`), ``upper_bound`` ≥ W on all of
R_m, so the true worst case lies in [found, upper_bound].

V̇_i grows without bound toward the edge of the law's domain (an estimate at R_robust or at
d_s_robust of the estimated human: the barrier's logarithms diverge) and toward the edge of
V_i's own domain, so the worst case is stated at margins m from both: R_m is the union of
boxes none of whose points lies within m of where the law may be undefined (`verify.law_undefined`
with every reach grown by m) or of the edge of V_i's domain (the workspace circle, the safety
discs); boxes are split down to the side h = max(res.cell, 0.5 m)/2 where they are near an edge, so R_m holds
every point at least m + √2·h from those edges.  The ball of radius ρ_min around the goal that
the decrease verification leaves out is left out the same way (V̇_i → 0 there).  All margins are
searched by one branch and bound (`worst_at_margins`): each box knows the margins whose region
holds it, and the ``budget`` is shared.

The bounds stay finite: the interval function is V_i with every logarithm's argument clamped
below by its bound over the admissible (disc) errors (`verify._Evaluator.lower_bounds`,
closed_loop's clamps): the squares that cover the error discs reach past a barrier's singularity
at their corners (e.g. the estimated goal x̂_h + d_i within d_s_robust of a neighbour's estimate,
or x̂_i beyond R_robust) where no admissible estimate goes, and without the clamp those boxes'
bounds were +inf however far their errors were split.  An upper bound that is still +inf (null in
the JSON) would be said, not hidden.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from .refute import ascend, confirm
from .verify import (BoxDistances, Resolution, Setting, _Evaluator, _annulus_meets, _initial_boxes, _outside,
                     _split, _split_x, _unique_rows, law_undefined)

MARGINS = (0.05, 0.15, 0.5)
WORST_CELL = 0.5  # the finest cell the regions R_m are built from (h = cell/2 = 0.25 m: R_m holds every point
# at least m + 0.354 m from the edges; at 0.25 m the first pass had twice the boxes for 1 % more area)


@dataclass
class WorstCase:
    """The worst case at one margin: W at ``at`` with its errors, its confirmation, and the bound."""

    margin: float
    found: Optional[float]
    confirmed: Optional[float]
    at: Optional[list[float]]
    errors: Optional[dict]
    upper_bound: float
    gap: Optional[float]
    boxes: int
    complete: bool
    region_area: float

    def to_dict(self) -> dict:
        return asdict(self)


def near_edges(st: Setting, lo: NDArray, hi: NDArray, m: float, d: Optional[BoxDistances] = None) -> NDArray:
    """x-boxes (rows lo, hi) with a point within m of where the law may be undefined or of the edge
    of V_i's domain (module doc).  d: the boxes' distances (`verify.BoxDistances`), shared by the margins."""
    d = BoxDistances(lo, hi) if d is None else d
    grown = replace(st, rho1=st.rho1 + m, neighbour_error=st.ne)
    out = law_undefined(grown, lo, hi, d=d)
    p = st.params_V
    out |= _annulus_meets(lo, hi, np.asarray(p.x0, float), p.R - m, p.R, closed_outer=False, d=d)
    out |= d.near(st.human) < p.d_s_h + m
    for y in np.asarray(st.neighbours, float).reshape(st.K, 2):
        out |= d.near(y) < p.d_s + st.neighbour_tube + m
    return out


def _region_boxes(st: Setting, res: Resolution, margins, cell: float) -> tuple[NDArray, NDArray, NDArray]:
    """The boxes of R_m for every margin at once (x-boxes with their full error boxes) and each box's
    level: the number of margins (sorted) whose R_m holds it.  A box is split in x down to ``cell``
    while it is near an edge at the largest margin, dropped at that size if near at the smallest,
    so that R_m — the boxes of level > the margin's index — is the union of boxes none of whose
    points lies within m of an edge, and holds every point at least m + √2·cell from them."""
    ms = sorted(margins)
    lo, hi = _initial_boxes(st, res)
    keep_lo, keep_hi, keep_lv = [], [], []
    while len(lo):
        o = _outside(st, lo, hi)
        lo, hi = lo[~o], hi[~o]
        x_lo, x_hi = lo[:, 0:2], hi[:, 0:2]
        d = BoxDistances(x_lo, x_hi)  # the same distances at every margin
        goal = d.near(st.goal) < res.inner
        level = np.zeros(len(lo), np.int64)
        for m in ms:  # near_edges grows with m: the margins a box is far enough for are a prefix
            level += ~(near_edges(st, x_lo, x_hi, m, d) | goal)
        wide = (hi[:, 0:2] - lo[:, 0:2]).max(axis=1) > cell
        keep = (level == len(ms)) | ((level > 0) & ~wide)
        keep_lo.append(lo[keep])
        keep_hi.append(hi[keep])
        keep_lv.append(level[keep])
        lo, hi = _split_x(lo[~keep & wide], hi[~keep & wide])
    return np.vstack(keep_lo), np.vstack(keep_hi), np.concatenate(keep_lv)


def worst_case(st: Setting, res: Resolution, margin: float, rng: np.random.Generator,
               budget: int = 4000, rtol: float = 0.02, atol: float = 1e-4, refine: int = 16) -> WorstCase:
    """The worst case at one margin (`worst_at_margins` with that margin alone)."""
    return worst_at_margins(st, res, (margin,), rng, budget, rtol, atol, refine)[0]


def worst_at_margins(st: Setting, res: Resolution, margins, rng: np.random.Generator, budget: int = 4000,
                     rtol: float = 0.02, atol: float = 1e-4, refine: int = 16) -> list[WorstCase]:
    """Branch-and-bound maximisation of W over R_m and every admissible error for every margin m
    at once (module doc): the regions' boxes (built at the side res.cell/2, each with the margins it
    belongs to), then ``budget`` more evaluations of their children, shared by the margins, split
    down to res.cell/refine (position) and 1/16 of the smaller error radius (errors).  A box is
    dropped when its bound is below the best point found for the largest margin it belongs to (the
    smallest best of its margins); the search stops when every margin's gap is closed or the budget
    is spent.  Per margin: the best point in its region, and the largest bound over its boxes."""
    ms = sorted(float(m) for m in margins)
    M = len(ms)
    radii = [r for r in (st.rho1, st.e_x) if r > 0]
    err = min(radii) / 16 if radii else None
    # the regions are built at h = cell/2 with cell = max(res.cell, WORST_CELL): a finer decrease
    # resolution does not make the worst case's regions finer (it would only cost boxes)
    base = replace(res, cell=max(res.cell, WORST_CELL), initial=max(res.initial, WORST_CELL), rho_min=res.inner)
    fine = replace(base, cell=base.cell / refine, error=err)
    loose = replace(base, cell=base.cell, error=err)
    new_lo, new_hi, new_lv = _region_boxes(st, base, ms, base.cell / 2)
    budget += len(new_lo)  # the regions' first pass, then the refinements
    a = np.prod(new_hi[:, 0:2] - new_lo[:, 0:2], axis=1) if len(new_lo) else np.zeros(0)
    areas = [float(a[new_lv > k].sum()) for k in range(M)]
    if not len(new_lo):
        return [WorstCase(m, None, None, None, None, -np.inf, None, 0, True, 0.0) for m in ms]
    ev = _Evaluator(st)
    best = [_Best() for _ in ms]
    lo, hi, U, lv = new_lo[:0], new_hi[:0], np.zeros(0), np.zeros(0, np.int64)
    n_eval = 0
    final_U = np.full(M, -np.inf)  # per margin: the largest bound of boxes too small to split

    def best_W() -> NDArray:
        return np.array([b.W for b in best])

    def top() -> NDArray:
        return np.array([max(final_U[k], float(U[lv > k].max(initial=-np.inf))) for k in range(M)])

    while True:
        if len(new_lo):
            n_eval += len(new_lo)
            Un, _ = ev.upper_bound(new_lo, new_hi)
            Un = np.where(np.isnan(Un), np.inf, Un)
            z, W, zl = _ascend(ev, new_lo, new_hi, Un, new_lv, M, rng)
            for k in range(M):  # the ascent's points count for the margins of the box they are in
                best[k].offer(z[zl > k], W[zl > k])
            for k in range(M - 2, -1, -1):  # R_m shrinks with m: a point of a larger margin's region counts
                best[k].take(best[k + 1])
            lo, hi = np.vstack([lo, new_lo]), np.vstack([hi, new_hi])
            U, lv = np.concatenate([U, Un]), np.concatenate([lv, new_lv])
        bw = best_W()
        alive = U > bw[lv - 1]  # below the best of its largest margin: it holds no margin's worst case
        lo, hi, U, lv = lo[alive], hi[alive], U[alive], lv[alive]
        t = top()
        done = t - bw <= atol + rtol * np.abs(bw)
        if not len(U) or done.all() or n_eval >= budget:
            break
        pick = np.argsort(-U)[:512]  # the largest bounds first
        rest = np.ones(len(U), bool)
        rest[pick] = False
        # an unbounded box: split its errors (the discs stay inside the law's domain by the margin)
        inf = ~np.isfinite(U[pick])
        parts, lvs = [], []
        for m_, r in ((~inf, fine), (inf, loose)):
            plo, phi, plv, pU = lo[pick][m_], hi[pick][m_], lv[pick][m_], U[pick][m_]
            clo, chi, final, parent = _split(plo, phi, st, r, parents=True)
            for k in range(M):
                sel = final & (plv > k)
                final_U[k] = max(final_U[k], float(pU[sel].max(initial=-np.inf)))
            parts.append((clo, chi))
            lvs.append(plv[~final][parent])  # each child inherits the level of the box it was split from
        new_lo, new_hi = np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])
        new_lv = np.concatenate(lvs)
        lo, hi, U, lv = lo[rest], hi[rest], U[rest], lv[rest]
    t, bw = top(), best_W()
    out = []
    for k, m in enumerate(ms):
        upper = max(bw[k], t[k])
        out.append(best[k].result(st, m, upper, n_eval, bool(upper - bw[k] <= atol + rtol * abs(bw[k])), areas[k]))
    return out


def _ascend(ev: _Evaluator, lo: NDArray, hi: NDArray, U: NDArray, lv: NDArray, M: int,
            rng: np.random.Generator, per_call: int = 256) -> tuple[NDArray, NDArray, NDArray]:
    """Projected gradient ascent (refute.ascend) over the x-boxes with the largest bounds (for each
    margin, the most promising of its own boxes); the error boxes are the full discs, which the
    ascent searches anyway.  Returns the points, W there and the level of their x-box."""
    xb, inv = _unique_rows(np.hstack([lo[:, 0:2], hi[:, 0:2]]))  # np.unique of the rows (axis 0)
    key = np.full(len(xb), -np.inf)
    np.maximum.at(key, inv, U)
    xl = np.zeros(len(xb), np.int64)
    np.maximum.at(xl, inv, lv)
    if len(xb) > per_call:
        pick = np.zeros(len(xb), bool)
        for k in range(M):  # the largest bounds among the boxes of each margin
            cand = np.flatnonzero(xl > k)
            pick[cand[np.argsort(-key[cand])[:max(1, per_call // M)]]] = True
        xb, xl = xb[pick], xl[pick]
    z, W = ascend(ev.pm, xb[:, 0:2], xb[:, 2:4], rng, starts=3, iters=8)
    return z, W, xl


class _Best:
    """The best point found so far (W finite), with its errors."""

    def __init__(self) -> None:
        self.W = -np.inf
        self.z: Optional[NDArray] = None

    def take(self, other: "_Best") -> None:
        if other.W > self.W:
            self.W, self.z = other.W, None if other.z is None else other.z.copy()

    def offer(self, z: NDArray, W: NDArray) -> None:
        ok = np.isfinite(W)
        if ok.any() and W[ok].max() > self.W:
            j = np.flatnonzero(ok)[np.argmax(W[ok])]
            self.W, self.z = float(W[j]), z[j].copy()

    def result(self, st: Setting, margin: float, upper: float, n: int, done: bool, area: float) -> WorstCase:
        if self.z is None:
            return WorstCase(margin, None, None, None, None, float(upper), None, n, done, area)
        z = self.z[None]
        W, vh, epsv = _Evaluator(st).pm.worst_velocities(z)
        fd = float(confirm(st, z, vh, epsv)[0])
        errors = {"e_i": z[0, 2:4].tolist(), "e_h": z[0, 4:6].tolist(), "e_Y": z[0, 6:].reshape(-1, 2).tolist(),
                  "v_h": vh[0].tolist(), "eps_v": epsv[0].tolist()}
        return WorstCase(margin, float(W[0]), fd, z[0, 0:2].tolist(), errors, float(upper), float(upper - W[0]), n,
                         done, area)


def worst_cases(st: Setting, res: Resolution, rng: np.random.Generator, margins=MARGINS,
                budget: int = 1000) -> dict:
    """`decrease[].worst`: the worst case at each margin (the smallest first, its numbers also at the
    top level), and a sentence on how it grows toward the edge."""
    rows = [w.to_dict() for w in worst_at_margins(st, res, margins, rng, budget=budget)]
    top = rows[0]
    found = [r["found"] for r in rows]
    grows = all(a is not None and b is not None and a > b for a, b in zip(found, found[1:]))
    trend = ("grows as the margin from the edge of the law's domain shrinks (" +
             ", ".join(f"{r['found']:.4g} at {r['margin']:g} m" for r in rows) +
             "): V̇_i is unbounded toward that edge" if grows else
             "does not grow monotonically toward the edge at these margins")
    return {"found": top["found"], "at": top["at"], "errors": top["errors"], "upper_bound": top["upper_bound"],
            "gap": top["gap"], "margin": top["margin"], "confirmed": top["confirmed"], "complete": top["complete"],
            "by_margin": rows, "toward_edge": trend}
